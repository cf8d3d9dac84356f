"""The service as separate processes, the way it is run: `synth serve` subprocesses, the `synth`
CLI as a client, a plain zenoh-python client, SIGKILL and restart, two workers on one router,
clean shutdown on SIGTERM and SIGINT. Every server started here is stopped in a `finally`.
Timeouts only guard against a hang (`PATIENCE_S`); no test bounds the wall time of work.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from service import keys
from service.client import SynthClient, rendezvous_order, request_digest
from service.config import zenoh_config
from service.process import REPO_ROOT, ServeProcess, loopback_endpoint

from test_service import PATIENCE_S, plain_session, wait_until

PROBLEM = "hinf-sf-4state"
SYNTH = str(Path(sys.executable).parent / "synth")   # the console script itself


def synth(*args: str, timeout_s: float = PATIENCE_S) -> subprocess.CompletedProcess:
    return subprocess.run([SYNTH, *args], capture_output=True, text=True, timeout=timeout_s, cwd=REPO_ROOT)


def solver_pids(pid: int) -> set[int]:
    """The solver processes of a server (Linux /proc): its children that name themselves
    `synth-solver` (`service.pool.name_process`; not its spec readers, nor multiprocessing's
    resource tracker)."""
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            if Path(f"/proc/{child}/comm").read_text().strip() == "synth-solver":
                found.add(int(child))
    return found


def _comparable(artifact: dict) -> dict:
    """An artifact without what differs run to run (creation time, wall-clock solve time)."""
    out = json.loads(json.dumps(artifact))
    out.pop("provenance")
    out["solver"].pop("solve_s")
    return out


def what_must_be_shown(problem: str, tmp_path: Path) -> None:
    """The service's promises end to end for one catalog problem: request = solve, a plain
    Zenoh get, restart after SIGKILL on the same store, a malformed request answered, the CLI."""
    endpoint = loopback_endpoint()
    store = tmp_path / "S"
    server = ServeProcess(store, listen=(endpoint,), command=(SYNTH,)).start()
    try:
        # synth request == synth solve: same digest and numbers
        served = synth("request", problem, "--connect", endpoint, "--out", str(tmp_path / "a.json"))
        assert served.returncode == 0, served.stderr
        local = synth("solve", problem, "--out", str(tmp_path / "b.json"))
        assert local.returncode == 0, local.stderr
        a = json.loads((tmp_path / "a.json").read_text())
        b = json.loads((tmp_path / "b.json").read_text())
        assert a["digest"] == b["digest"] and _comparable(a) == _comparable(b)

        # a plain zenoh-python client receives the artifact as JSON
        def plain_get() -> list[dict]:
            with plain_session(endpoint) as session:
                replies = list(session.get(f"synth/controllers/{problem}/**", timeout=PATIENCE_S))
            assert all(r.ok is not None for r in replies)
            assert all(str(r.ok.encoding).startswith("application/json") for r in replies)
            return [json.loads(r.ok.payload.to_bytes()) for r in replies]

        assert [x["digest"] for x in plain_get()] == [a["digest"]]

        # kill -9, restart on the same store: the same get still returns it
        server.kill()
        assert server.process.returncode == -signal.SIGKILL
        server.close()
        server = ServeProcess(store, listen=(endpoint,), command=(SYNTH,)).start()
        assert "artifacts=1" in server.ready_line
        again = plain_get()
        assert [x["digest"] for x in again] == [a["digest"]] and again[0] == a

        # a malformed payload to synth/solve/custom gets an error reply; the next good request is answered
        with plain_session(endpoint) as session:
            (bad,) = list(session.get("synth/solve/custom", payload=b"{this is not json", timeout=PATIENCE_S))
            assert bad.err is not None and json.loads(bad.err.payload.to_string())["error"] == "bad_request"
            (good,) = list(session.get(f"synth/solve/{problem}", timeout=PATIENCE_S))
            assert good.ok is not None and json.loads(good.ok.payload.to_bytes())["digest"] == a["digest"]

        # the CLI's get and workers against the restarted server
        listed = synth("get", f"synth/controllers/{problem}/**", "--connect", endpoint, "--json")
        assert listed.returncode == 0 and json.loads(listed.stdout)[0]["digest"] == a["digest"]
        workers = synth("workers", "--connect", endpoint)
        assert workers.returncode == 0 and server.zid in workers.stdout

        # SIGTERM: a clean exit
        assert server.stop(signal.SIGTERM, timeout_s=PATIENCE_S) == 0
    finally:
        server.close()


def test_what_must_be_shown_with_the_fast_problem(tmp_path):
    what_must_be_shown(PROBLEM, tmp_path)


def _solvable(problem: str) -> str | None:
    """None if this tree can solve the problem, else why not (another engineer's work in progress)."""
    try:
        from problems.catalog import resolve
        from synth.pipeline import normalise
        normalise(resolve(problem)[1])
        return None
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"


@pytest.mark.slow
def test_what_must_be_shown_with_zasadzinski_2dof(tmp_path):
    assert _solvable("zasadzinski-2dof") is None       # the headline problem must solve, never skip
    what_must_be_shown("zasadzinski-2dof", tmp_path)


def test_two_workers_share_the_load_one_solve_per_request(tmp_path):
    """Two `synth serve --connect` workers behind one plain Zenoh router (this process):
    each request is solved by exactly one worker, the one the client's rendezvous choice named,
    and both workers get work."""
    import zenoh
    endpoint = loopback_endpoint()
    with zenoh.open(zenoh_config((endpoint,))) as router:      # an ordinary router, no synth
        workers = [ServeProcess(tmp_path / f"w{i}", connect=(endpoint,), command=(SYNTH,)) for i in range(2)]
        try:
            for w in workers:
                w.start()
            zids = sorted(w.zid for w in workers)
            # pick 6 specs, 3 for each worker by the client's own choice rule
            chosen: dict[str, list[dict]] = {z: [] for z in zids}
            margin = 1e-4
            while min(len(v) for v in chosen.values()) < 3:
                overrides = {"gamma_margin_rel": round(margin, 6)}
                owner = rendezvous_order(request_digest(PROBLEM, overrides), zids)[0]
                if len(chosen[owner]) < 3:
                    chosen[owner].append(overrides)
                margin += 1e-4
            with SynthClient((endpoint,)) as client:
                assert wait_until(lambda: client.worker_ids() == zids)   # tokens propagate asynchronously
                answered_by = {}
                for zid, variants in chosen.items():
                    for overrides in variants:
                        result = client.solve(PROBLEM, overrides, deadline_s=120)
                        assert result.source == "solved"
                        answered_by[result.artifact.digest] = result.worker
                        assert result.worker == zid
                # a repeat goes to the same worker and is answered from its store
                again = client.solve(PROBLEM, chosen[zids[0]][0])
                assert again.source == "store" and again.worker == zids[0]
                # a get with target ALL sees both stores
                assert {a.digest for a in client.get(keys.controllers_of(PROBLEM))} == set(answered_by)
            # every digest was stored by exactly one worker: nothing was solved twice
            stores = {w.zid: {p.stem for p in w.store_dir.glob("*.json")} for w in workers}
            assert stores[zids[0]].isdisjoint(stores[zids[1]])
            assert stores[zids[0]] | stores[zids[1]] == set(answered_by)
            assert all(len(s) == 3 for s in stores.values())
            # a plain client on the shared key: Zenoh delivers to one worker (BEST_MATCHING over
            # complete queryables), which forwards to the digest's owner unless it is the owner:
            # each spec is solved once, by its owner, and both workers get plain clients' work
            # (specs picked so that each worker owns some: the zids are random, and six fixed
            # specs all land on one worker once in 32 runs)
            plain: dict[str, list[float]] = {z: [] for z in zids}
            margin = 0.05
            while min(len(v) for v in plain.values()) < 2:
                owner = rendezvous_order(request_digest(PROBLEM, {"gamma_margin_rel": margin}), zids)[0]
                if len(plain[owner]) < 2:
                    plain[owner].append(margin)
                margin = round(margin + 0.001, 6)
            owners = set()
            with plain_session(endpoint) as session:
                for margin in sorted(m for v in plain.values() for m in v):
                    overrides = {"gamma_margin_rel": margin}
                    replies = list(session.get(keys.solve_key(PROBLEM), payload=json.dumps(overrides).encode(),
                                               timeout=PATIENCE_S))
                    assert len(replies) == 1 and replies[0].ok is not None
                    digest = json.loads(replies[0].ok.payload.to_bytes())["digest"]
                    owner = rendezvous_order(digest, zids)[0]
                    holders = [w.zid for w in workers if (w.store_dir / f"{digest}.json").is_file()]
                    assert holders == [owner]
                    assert json.loads(replies[0].ok.attachment.to_bytes())["worker"] == owner
                    owners.add(owner)
            assert owners == set(zids)
            for w in workers:
                assert w.stop(signal.SIGINT, timeout_s=PATIENCE_S) == 0      # Ctrl-C is a clean stop too
        finally:
            for w in workers:
                w.close()


def test_workers_behind_two_routers(tmp_path):
    """Two "hosts": router A (this process) with a worker as its client, and a worker that is
    itself router B joined to A (`synth serve --listen B --connect A`). A client of either
    router sees both workers, reaches each through the router hop, and a plain query with the
    default target is solved once, by the digest's owner."""
    import zenoh
    a, b = loopback_endpoint(), loopback_endpoint()
    with zenoh.open(zenoh_config((a,))):
        near_a = ServeProcess(tmp_path / "a", connect=(a,), command=(SYNTH,))
        router_b = ServeProcess(tmp_path / "b", listen=(b,), connect=(a,), command=(SYNTH,))
        try:
            near_a.start(), router_b.start()
            zids = sorted([near_a.zid, router_b.zid])
            for endpoint, margin in ((a, 0.011), (b, 0.012)):
                with SynthClient((endpoint,)) as client:
                    assert wait_until(lambda: client.worker_ids() == zids)   # tokens propagate asynchronously
                    for zid in zids:   # addressed through the other router too
                        result = client.solve(PROBLEM, {"gamma_margin_rel": margin}, worker=zid, deadline_s=120)
                        assert result.worker == zid and result.source == "solved"
            for endpoint, margin in ((a, 0.021), (b, 0.022)):
                with plain_session(endpoint) as session:
                    replies = list(session.get(keys.solve_key(PROBLEM), timeout=PATIENCE_S,
                                               payload=json.dumps({"gamma_margin_rel": margin}).encode()))
                # across routers Zenoh delivers the query to both workers; the non-owner forwards
                # it to the owner, who solves it once (the other request joins it); Zenoh's
                # default consolidation hands the client one reply
                assert len(replies) == 1 and replies[0].ok is not None
                digest = json.loads(replies[0].ok.payload.to_bytes())["digest"]
                holders = [w.zid for w in (near_a, router_b) if (w.store_dir / f"{digest}.json").is_file()]
                assert holders == [rendezvous_order(digest, zids)[0]]
                assert json.loads(replies[0].ok.attachment.to_bytes())["worker"] == holders[0]
        finally:
            near_a.close(), router_b.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, uses prctl")
def test_sigkill_mid_solve_leaves_no_orphan_solver(tmp_path):
    """A server SIGKILLed while its process solves a long LMI takes the solver process with it.

    The check runs in a helper process that is a child subreaper (PR_SET_CHILD_SUBREAPER): the
    solver, orphaned when its server dies, becomes the helper's child, so the helper waits for
    it and reads how it ended. With PR_SET_PDEATHSIG the kernel kills it with SIGKILL when its
    server dies; without, it would go on solving and end later with an exit code (a broken
    pipe), not a signal. No clock is read: how it ended is the evidence, not how fast.
    """
    code = ("import sys; sys.path.insert(0, '.'); import test_service_processes as t; "
            f"t.orphan_check({str(tmp_path / 'S')!r})")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=PATIENCE_S, cwd=Path(__file__).parent)
    assert out.returncode == 0, out.stderr
    assert "solver ended by signal 9" in out.stdout, out.stdout + out.stderr


def orphan_check(store_dir: str) -> None:
    """The helper of the test above (runs in its own process)."""
    import ctypes
    import os
    import threading

    from test_service_units import _slow_spec
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(36, 1, 0, 0, 0) != 0:   # PR_SET_CHILD_SUBREAPER = 36
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_CHILD_SUBREAPER)")
    endpoint = loopback_endpoint()
    server = ServeProcess(store_dir, listen=(endpoint,)).start()
    try:
        (solver,) = solver_pids(server.process.pid)
        solving = threading.Event()
        with SynthClient((endpoint,)) as client:
            # the kind's own first stage ("minimise gamma") comes just before its long LMI solve
            client.watch_progress("orphan-1", lambda e: e.stage not in ("queued", "solving") and solving.set())
            asker = threading.Thread(target=_ignore, args=(client.solve, _slow_spec(seed=6)),
                                     kwargs={"job": "orphan-1"}, daemon=True)
            asker.start()
            if not solving.wait(PATIENCE_S):
                raise RuntimeError("the solve never started")
            server.kill()                       # SIGKILL, and wait for the server's end
            _, status = os.waitpid(solver, 0)   # the orphan is our child now
            if os.WIFSIGNALED(status):
                print(f"solver ended by signal {os.WTERMSIG(status)}", flush=True)
            else:
                print(f"solver ended with exit code {os.WEXITSTATUS(status)}", flush=True)
            # The asker is not waited for: its query to the dead server usually ends at once with
            # zero replies, but once in a CI run it stayed pending until Zenoh's own timeout
            # (deadline + 5 s, longer than this helper's patience). Closing the session (the
            # `with`) ends it; the asker is a daemon thread and proves nothing either way.
    finally:
        server.close()


def _ignore(call, *args, **kwargs) -> None:
    try:
        call(*args, **kwargs)
    except Exception:
        pass   # the server was killed under it: zero replies is the expected end


def test_demo_prints_the_table_and_exits_cleanly():
    """`python -m service.demo` on a subset: a good problem is solved and verified through the
    service, a failing one is a `failed` row (not a crash), exit 1 because one failed, and the
    demo ends (no hang at exit)."""
    out = subprocess.run([sys.executable, "-m", "service.demo", "--problems", f"{PROBLEM},no-such-problem",
                          "--workers", "1"], capture_output=True, text=True, timeout=PATIENCE_S, cwd=REPO_ROOT)
    assert out.returncode == 1, out.stderr
    lines = out.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("problem"))
    rows = {line.split()[0]: line.split() for line in lines[header + 2:] if line.strip() and not line.startswith("1 of")}
    assert rows[PROBLEM][1] == "optimal" and rows[PROBLEM][2] == "gamma=1.33788" and "passed" in rows[PROBLEM]
    assert rows["no-such-problem"][1] == "failed"
    assert "synth serve stopped (exit code 0)" in out.stdout
    assert "1 of 2 problem(s) failed: no-such-problem" in out.stdout
