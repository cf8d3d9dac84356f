"""`make demo`: the whole service on one machine, through Zenoh.

    python -m service.demo [--workers N] [--store DIR] [--problems a,b] [--deadline-s S]

1. starts `synth serve` (embedded router on a free loopback port, a temporary store unless
   `--store` is given) as a child process and waits for its `ready` line;
2. requests every catalog problem with the client (all at once: the server's process pool
   solves them in parallel and queues the rest);
3. verifies each solved artifact through `synth/verify/<problem>/<digest>`;
4. prints one table (verify.summary) and stops the server with SIGTERM, waiting for its clean
   exit. A problem that fails is a `failed` row, not a crash; the exit code is 1 if any problem
   failed to solve, was not proven (status other than optimal/feasible) or failed verification.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import shutil
import sys
import tempfile
import time
from pathlib import Path


def run_problem(client, problem: str, deadline_s: float) -> tuple[dict, bool]:
    """(summary row, ok) of one problem: solve, then verify, through the service."""
    from verify.summary import summary_row

    start = time.monotonic()
    try:
        result = client.solve(problem, deadline_s=deadline_s)
    except Exception as exc:   # the row says why; the demo goes on
        return summary_row(None, None, problem=problem, error=f"{type(exc).__name__}: {exc}"), False
    artifact = result.artifact.to_dict()
    report, report_error = None, None
    if artifact["status"] in ("optimal", "feasible"):
        try:
            report = client.verify(problem, artifact["digest"], deadline_s=deadline_s)
        except Exception as exc:
            report_error = f"{type(exc).__name__}: {exc}"
    row = summary_row(artifact, report)
    print(f"  {problem}: {artifact['status']} ({result.source} by worker {result.worker}, "
          f"{time.monotonic() - start:.1f} s wall)", flush=True)
    if report_error:
        row["verified"] = "error"
        print(f"  {problem}: verification failed to run: {report_error}", file=sys.stderr)
    ok = artifact["status"] in ("optimal", "feasible") and report is not None and bool(report.get("passed"))
    return row, ok


def main(argv: list[str] | None = None) -> int:
    from problems import catalog
    from service.client import SynthClient
    from service.config import DEFAULT_CLIENT_SHARE
    from service.process import ServeProcess, loopback_endpoint
    from verify.summary import format_table

    parser = argparse.ArgumentParser(prog="python -m service.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="solver processes of the server")
    parser.add_argument("--store", default=None, metavar="DIR", help="keep the store here (default: temporary)")
    parser.add_argument("--problems", default=None, help="comma-separated subset of the catalog")
    parser.add_argument("--deadline-s", type=float, default=900.0, help="per request, queue included")
    args = parser.parse_args(argv)

    problems = args.problems.split(",") if args.problems else catalog.names()
    temporary = None if args.store else tempfile.mkdtemp(prefix="synth-demo-store-")
    store = Path(args.store or temporary)
    endpoint = loopback_endpoint()
    print(f"starting synth serve on {endpoint} (store {store}, {args.workers} solver processes)", flush=True)
    server = ServeProcess(store, listen=(endpoint,), workers=args.workers)
    rows: dict[str, dict] = {}
    failed: list[str] = []
    try:
        server.start()
        print(f"  {server.ready_line}", flush=True)
        with SynthClient((endpoint,)) as client:
            # one task (a solve, then its verification) per thread: never more waiting than one
            # client's share of the server's queue, which would be answered `busy`
            in_flight = min(len(problems), DEFAULT_CLIENT_SHARE)
            with concurrent.futures.ThreadPoolExecutor(max_workers=in_flight) as threads:
                futures = {threads.submit(run_problem, client, p, args.deadline_s): p for p in problems}
                for future in concurrent.futures.as_completed(futures):
                    problem = futures[future]
                    rows[problem], ok = future.result()
                    if not ok:
                        failed.append(problem)
                    print(f"  {problem}: {rows[problem]['status']} {rows[problem]['key figure']} "
                          f"verified={rows[problem]['verified']}", flush=True)
    except Exception as exc:
        print(f"demo: the service failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        for problem in problems:
            if problem not in rows:
                from verify.summary import summary_row
                rows[problem] = summary_row(None, None, problem=problem, error=str(exc))
                failed.append(problem)
    finally:
        try:
            code = server.stop(timeout_s=30)
            print(f"synth serve stopped (exit code {code})", flush=True)
        except Exception as exc:
            print(f"demo: stopping the server: {exc}", file=sys.stderr)
        server.close()
        if temporary:
            shutil.rmtree(temporary, ignore_errors=True)
    print()
    print(format_table([rows[p] for p in problems if p in rows]))
    if failed:
        print(f"\n{len(failed)} of {len(problems)} problem(s) failed: {', '.join(sorted(failed))}")
        return 1
    print(f"\nall {len(problems)} problems solved, proven and verified through the service")
    return 0


if __name__ == "__main__":
    sys.exit(main())
