"""Benchmark: a stored-artifact `get` through the service against a plain Zenoh `get`.

    python -m bench.bench_service [--queries 2000] [--threads 8] [--json]

Setup, all on loopback with ephemeral ports:
- a helper process runs a `SynthServer` (embedded router, 1 solver process) and, on the SAME
  Zenoh session, a trivial queryable `bench/plain/<digest>` that replies the same bytes;
  both are router-resident, so the only difference between the two paths is the service's own
  callback (index look-up, wildcard matching);
- this process asks the service to solve `hinf-sf-4state` once (so it is stored), then measures
  round trips of `get` on three keys, interleaved in blocks of 100 so that machine noise falls
  on all of them alike:
    plain     bench/plain/<digest>                          (trivial queryable)
    exact     synth/controllers/hinf-sf-4state/<digest>     (service, exact key)
    wildcard  synth/controllers/hinf-sf-4state/**           (service, selector)
- throughput: `--threads` threads sharing one client session, each doing gets for a fixed time
  (`--seconds` per path, taken as 6 windows per path in turn).

Reported: medians and p90 in microseconds, the ratio service/plain of the medians (target:
<= 1.5), and queries per second.

Flood (`--flood-rounds`, default 6): a second helper process floods the service as one client
would, with bursts of 40 distinct new specs every 0.14 s (placement specs on the IEEE 57-bus grid,
the costliest to read: each is validated against the loaded grid, ~10 ms; the server must read
and queue each, and refuses most `busy` once that client's share of the queue and of the intake
pool is used), while this process, another client, measures its own store hits: a solve request
for a stored spec on the worker's own key (answered from the store) and a stored `get`. Rounds
without and with the flood alternate, so machine noise falls on both. Reported: the medians and
the ratio flood / no flood (target: <= 2), and the same against a server without the client share
and with one first-in first-out intake queue, for comparison.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from service.process import free_port

PROBLEM = "hinf-sf-4state"


# ----------------------------------------------------------------------------------------------
# the helper process: service + trivial queryable on one session
# ----------------------------------------------------------------------------------------------
def helper(endpoint: str, store_dir: str, unprotected: bool = False) -> int:
    import signal

    from service.config import ServeOptions
    from service.intake import FairIntake
    from service.server import SWITCH_INTERVAL_S, SynthServer

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    options = ServeOptions(Path(store_dir), listen=(endpoint,), workers=1,
                           **({"client_share": None} if unprotected else {}))
    sys.setswitchinterval(SWITCH_INTERVAL_S)   # as `synth serve` does
    with SynthServer(options) as server:
        if unprotected:
            # The comparison: no share of the queue, and one first-in first-out intake queue that
            # any client may fill (what a server without per-client fairness does).
            fair, server.intake = server.intake, FairIntake(2, 1 << 20, 1 << 20, fair=False)
            fair.close()
        plain_payload: dict[str, bytes] = {}

        def on_plain(query) -> None:   # what "a trivial queryable" does: reply stored bytes
            payload = plain_payload.get(str(query.key_expr))
            if payload is not None:
                query.reply(query.key_expr, payload)
            query.drop()

        def on_publish(sample) -> None:   # learn the artifact's bytes from the publication
            key = str(sample.key_expr)
            plain_payload["bench/plain/" + key.split("/")[-1]] = sample.payload.to_bytes()

        plain = server.session.declare_queryable("bench/plain/*", on_plain, complete=True)
        subscriber = server.session.declare_subscriber("synth/controllers/**", on_publish)
        for entry in server.store.entries():
            plain_payload["bench/plain/" + entry.digest] = entry.payload
        print("ready", flush=True)
        while not stop.wait(0.2):
            pass
        subscriber.undeclare()
        plain.undeclare()
    return 0


FLOOD_PROBLEM = "lakdja-ieee57-tcsc"   # the costliest spec to read: the grid is loaded and checked (~10 ms)


def flooder(endpoint: str, zid: str) -> int:
    """Flood `synth/workers/<zid>/solve/<FLOOD_PROBLEM>` with distinct specs until stdin closes:
    bursts of 40 queries every 0.14 s, none awaited (replies are counted and dropped)."""
    import zenoh

    from service import keys, protocol
    from service.config import zenoh_config

    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    answered = {"ok": 0, "err": 0}

    def on_reply(reply) -> None:
        answered["ok" if reply.ok is not None else "err"] += 1

    key = keys.worker_solve_key(zid, FLOOD_PROBLEM)
    attachment = protocol.RequestAttachment.to_bytes("flood", None, False)
    sent = 0
    with zenoh.open(zenoh_config((), (endpoint,), default_mode="client")) as session:
        print("ready", flush=True)
        while not stop.is_set():
            for _ in range(40):
                sent += 1
                payload = json.dumps({"x_l_pu": 0.3 + 1e-9 * sent}).encode()   # a new spec each time
                session.get(key, zenoh.handlers.Callback(on_reply), payload=payload, attachment=attachment,
                            timeout=30.0)
            stop.wait(0.14)
        print(json.dumps({"sent": sent, **answered}), flush=True)
    return 0


# ----------------------------------------------------------------------------------------------
# measurement
# ----------------------------------------------------------------------------------------------
def _one_get(session, key: str) -> float:
    start = time.perf_counter()
    replies = list(session.get(key, timeout=5.0))
    elapsed = time.perf_counter() - start
    if len(replies) != 1 or replies[0].ok is None:
        raise RuntimeError(f"get {key}: expected one reply, got {len(replies)}")
    return elapsed


def latency(session, keys: dict[str, str], queries: int, block: int = 100) -> dict[str, list[float]]:
    samples = {name: [] for name in keys}
    for name, key in keys.items():          # warm-up: routes, key declarations, caches
        for _ in range(50):
            _one_get(session, key)
    done = 0
    while done < queries:
        n = min(block, queries - done)
        for name, key in keys.items():
            samples[name].extend(_one_get(session, key) for _ in range(n))
        done += n
    return samples


def _window(session, key: str, threads: int, seconds: float) -> tuple[int, float]:
    """(queries answered, seconds) of `threads` threads doing gets on one key for a window."""
    counts = [0] * threads
    stop = threading.Event()

    def run(i: int) -> None:
        while not stop.is_set():
            _one_get(session, key)
            counts[i] += 1

    workers = [threading.Thread(target=run, args=(i,)) for i in range(threads)]
    start = time.perf_counter()
    for w in workers:
        w.start()
    time.sleep(seconds)   # a measurement window, not synchronisation
    stop.set()
    for w in workers:
        w.join()
    return sum(counts), time.perf_counter() - start


def throughput(session, keys: dict[str, str], threads: int, seconds: float, rounds: int = 6) -> dict[str, float]:
    """Queries per second per key, from `rounds` windows per key taken in turn (so that a burst
    of load from elsewhere on the machine falls on every key alike)."""
    done = {name: 0 for name in keys}
    spent = {name: 0.0 for name in keys}
    for _ in range(rounds):
        for name, key in keys.items():
            n, t = _window(session, key, threads, seconds / rounds)
            done[name] += n
            spent[name] += t
    return {name: done[name] / spent[name] for name in keys}


def _one_solve_hit(session, key: str, attachment: bytes) -> float:
    start = time.perf_counter()
    replies = list(session.get(key, attachment=attachment, timeout=30.0))
    elapsed = time.perf_counter() - start
    if len(replies) != 1 or replies[0].ok is None:
        raise RuntimeError(f"solve {key}: expected one reply, got "
                           f"{[r.err.payload.to_string() if r.err else 'ok' for r in replies]}")
    return elapsed


def flood(session, endpoint: str, zid: str, digest: str, rounds: int, per_round: int) -> dict:
    """Store hits of this client, without and with another client's flood (rounds alternate)."""
    from service import keys, protocol

    solve_key = keys.worker_solve_key(zid, PROBLEM)
    get_key = f"synth/controllers/{PROBLEM}/{digest}"
    attachment = protocol.RequestAttachment.to_bytes("honest", None, False)
    samples = {(mode, path): [] for mode in ("quiet", "flood") for path in ("solve_hit", "get")}
    for _ in range(20):   # warm-up (the digest cache learns the request)
        _one_solve_hit(session, solve_key, attachment)
    floods = []
    for _ in range(rounds):
        for mode in ("quiet", "flood"):
            proc = None
            if mode == "flood":
                proc = subprocess.Popen([sys.executable, "-m", "bench.bench_service", "--flooder", endpoint, zid],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                        cwd=Path(__file__).resolve().parents[1])
                if proc.stdout.readline().strip() != "ready":
                    raise RuntimeError("flooder did not start")
                time.sleep(1.0)   # let the flood fill the queue and the intake share (a load, not a wait)
            try:
                for _ in range(per_round):
                    samples[(mode, "solve_hit")].append(_one_solve_hit(session, solve_key, attachment))
                    samples[(mode, "get")].append(_one_get(session, get_key))
            finally:
                if proc is not None:
                    proc.stdin.close()
                    floods.append(json.loads(proc.stdout.readline()))
                    proc.wait(30)
    out = {f"{mode}_{path}": _summary(values) for (mode, path), values in samples.items()}
    out["ratio_solve_hit"] = out["flood_solve_hit"]["median_us"] / out["quiet_solve_hit"]["median_us"]
    out["ratio_get"] = out["flood_get"]["median_us"] / out["quiet_get"]["median_us"]
    out["flood_queries"] = {k: sum(f[k] for f in floods) for k in ("sent", "ok", "err")}
    return out


def _summary(values: list[float]) -> dict:
    ordered = sorted(values)
    return {"median_us": statistics.median(ordered) * 1e6,
            "p90_us": ordered[int(0.9 * (len(ordered) - 1))] * 1e6, "n": len(ordered)}


@contextlib.contextmanager
def _helper_process(unprotected: bool = False):
    """A helper process (`helper`) on a fresh port and store; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory(prefix="synth-bench-") as store_dir:
        proc = subprocess.Popen([sys.executable, "-m", "bench.bench_service", "--helper", endpoint, store_dir,
                                 *(["--unprotected"] if unprotected else [])],
                                stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])
        try:
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError("benchmark helper did not start")
            yield endpoint
        finally:
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _flood_against(unprotected: bool, rounds: int, per_round: int) -> dict:
    import zenoh

    from service.client import SynthClient
    from service.config import zenoh_config

    with _helper_process(unprotected) as endpoint:
        with SynthClient((endpoint,)) as client:
            digest = client.solve(PROBLEM, deadline_s=120).artifact.digest
            (zid,) = client.worker_ids()
        with zenoh.open(zenoh_config((), (endpoint,), default_mode="client")) as session:
            return flood(session, endpoint, zid, digest, rounds, per_round)


def run(queries: int, threads: int, seconds: float, flood_rounds: int = 6, flood_per_round: int = 200) -> dict:
    import zenoh

    from service.client import SynthClient
    from service.config import zenoh_config

    with _helper_process() as endpoint:
        with SynthClient((endpoint,)) as client:
            digest = client.solve(PROBLEM, deadline_s=120).artifact.digest
        keys = {"plain": f"bench/plain/{digest}",
                "exact": f"synth/controllers/{PROBLEM}/{digest}",
                "wildcard": f"synth/controllers/{PROBLEM}/**"}
        with zenoh.open(zenoh_config((), (endpoint,), default_mode="client")) as session:
            payload_bytes = len(list(session.get(keys["exact"], timeout=5))[0].ok.payload.to_bytes())
            samples = latency(session, keys, queries)
            rates = throughput(session, keys, threads, seconds)
    flooded = _flood_against(False, flood_rounds, flood_per_round) if flood_rounds else None
    unprotected = _flood_against(True, flood_rounds, flood_per_round) if flood_rounds else None
    stats = {name: _summary(values) for name, values in samples.items()}
    plain = stats["plain"]["median_us"]
    return {
        "payload_bytes": payload_bytes, "queries": queries, "threads": threads,
        "latency": stats,
        "ratio_exact_vs_plain": stats["exact"]["median_us"] / plain,
        "ratio_wildcard_vs_plain": stats["wildcard"]["median_us"] / plain,
        "throughput_qps": rates,
        "throughput_ratio_exact_vs_plain": rates["exact"] / rates["plain"],
        "flood": flooded, "flood_unprotected": unprotected,
        "cpu_count": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_service", description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=2000, help="gets per path for the medians (>= 1000)")
    parser.add_argument("--threads", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=3.0, help="throughput window per path")
    parser.add_argument("--flood-rounds", type=int, default=6, help="rounds without and with a flood (0: none)")
    parser.add_argument("--flood-per-round", type=int, default=200, help="store hits measured per round")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--helper", nargs=2, metavar=("ENDPOINT", "STORE"), help=argparse.SUPPRESS)
    parser.add_argument("--unprotected", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--flooder", nargs=2, metavar=("ENDPOINT", "ZID"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.helper:
        return helper(*args.helper, unprotected=args.unprotected)
    if args.flooder:
        return flooder(*args.flooder)
    result = run(args.queries, args.threads, args.seconds, args.flood_rounds, args.flood_per_round)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    lat = result["latency"]
    print(f"stored-artifact get, {result['payload_bytes']} B payload, {result['queries']} queries per path "
          f"(cpus={result['cpu_count']}, load={result['load_average_1min']:.2f})")
    for name in ("plain", "exact", "wildcard"):
        print(f"  {name:<9} median {lat[name]['median_us']:8.1f} us   p90 {lat[name]['p90_us']:8.1f} us   "
              f"{result['throughput_qps'][name]:8.0f} q/s with {result['threads']} threads")
    print(f"  ratio service/plain (medians): exact {result['ratio_exact_vs_plain']:.3f}, "
          f"wildcard {result['ratio_wildcard_vs_plain']:.3f} (target <= 1.5)")
    print(f"  throughput ratio service/plain: {result['throughput_ratio_exact_vs_plain']:.3f}")
    for label, flooded in (("", result["flood"]),
                           (" [comparison: no client share, one FIFO intake queue]", result["flood_unprotected"])):
        if not flooded:
            continue
        print(f"store hits of one client while another floods{label} ({flooded['flood_queries']['sent']} flood "
              f"queries, {flooded['flood_queries']['err']} refused or failed):")
        for path in ("solve_hit", "get"):
            print(f"  {path:<9} median quiet {flooded[f'quiet_{path}']['median_us']:8.1f} us   "
                  f"flood {flooded[f'flood_{path}']['median_us']:8.1f} us   "
                  f"p90 flood {flooded[f'flood_{path}']['p90_us']:8.1f} us   ratio {flooded[f'ratio_{path}']:.2f}"
                  + (" (target <= 2)" if not label else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
