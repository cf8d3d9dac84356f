"""The service over real Zenoh sessions on ephemeral loopback ports (one server in this process,
its solver processes spawned): request = solve, publication, 8 x 25 concurrent requests, bad
input, de-duplication, verification, progress, busy / deadline / cancel, zero replies, shutdown.

No test depends on how fast the machine is: every wait is on a received message or a
condition, with a timeout (`PATIENCE_S`) that only guards against a hang; Zenoh query timeouts
are as generous (a get ends when its replies are in, so a long timeout costs nothing); no test
bounds the wall time of work from above. The job logic itself (coalescing, queue limit,
deadlines, cancel) is proven with a fake clock in tests/test_jobs.py; the tests here check the
contract a client sees over real sessions.
"""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from problems.lti_examples import four_state_spec
from service import keys
from service.client import NoLiveWorkerError, ServiceError, SynthClient
from service.config import ServeOptions, zenoh_config
from service.process import loopback_endpoint
from service.server import SynthServer
from synth.artifact import Artifact, spec_digest
from problems.catalog import resolve, solve
from synth.pipeline import normalise

from test_service_units import _slow_spec

PROBLEM = "hinf-sf-4state"
PATIENCE_S = 300.0   # how long a wait may last before the test calls it a hang (never a speed bound)


def plain_session(endpoint: str):
    """A zenoh-python client session that knows nothing of the project."""
    import zenoh
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def digest_of(overrides: dict | None) -> str:
    return spec_digest(normalise(resolve(PROBLEM, overrides)[1]).spec_dict)


class Collector:
    """Samples of a subscription, with a wait on a predicate (no sleeps)."""

    def __init__(self):
        self.samples: list[tuple[str, bytes, str]] = []
        self._cond = threading.Condition()

    def __call__(self, sample) -> None:
        with self._cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float = PATIENCE_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.samples), timeout=timeout_s)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    endpoint = loopback_endpoint()
    store_dir = tmp_path_factory.mktemp("store")
    with SynthServer(ServeOptions(store_dir, listen=(endpoint,), workers=2, queue_limit=32)) as srv:
        srv.endpoint = endpoint
        yield srv


@pytest.fixture
def client(server):
    with SynthClient((server.endpoint,)) as c:
        yield c


# -- request = solve -------------------------------------------------------------------------------
def test_request_artifact_equals_solve_artifact(client):
    served = client.solve(PROBLEM)
    local = solve(PROBLEM)
    assert served.artifact.digest == local.digest
    assert served.artifact.status == local.status == "optimal"
    for block in ("spec", "controller", "certificate"):
        a, b = served.artifact.to_dict()[block], local.to_dict()[block]
        assert a.keys() == b.keys()
        for name in a:
            if isinstance(a[name], str) or (isinstance(a[name], list) and all(isinstance(x, str) for x in a[name])):
                assert a[name] == b[name]   # names, warnings
            elif isinstance(a[name], dict):
                assert a[name].keys() == b[name].keys()
                np.testing.assert_allclose([a[name][k] for k in a[name]], [b[name][k] for k in a[name]],
                                           rtol=1e-9, atol=1e-12, err_msg=f"{block}.{name}")
            else:
                np.testing.assert_allclose(np.array(a[name], dtype=float), np.array(b[name], dtype=float),
                                           rtol=1e-9, atol=1e-12, err_msg=f"{block}.{name}")
    assert served.artifact.certificate["gamma"] == pytest.approx(1.33788, rel=1e-5)   # docs/riccati.md
    assert served.artifact.certificate["margin"] < 0                                   # numpy re-check proved it


# -- publication -----------------------------------------------------------------------------------
def test_subscriber_sees_every_new_artifact(server, client):
    overrides = {"gamma_margin_rel": 2e-3}
    collector = Collector()
    with plain_session(server.endpoint) as session:
        subscriber = session.declare_subscriber("synth/controllers/**", collector)
        try:
            result = client.solve(PROBLEM, overrides)
            key = keys.controller_key(PROBLEM, digest_of(overrides))
            assert collector.wait_for(lambda s: any(k == key for k, _, _ in s))
        finally:
            subscriber.undeclare()
    (k, payload, encoding), = [s for s in collector.samples if s[0] == key]
    assert payload == result.payload and encoding.startswith("application/json")
    assert Artifact.from_json(payload.decode()).digest == result.artifact.digest


# -- concurrency -----------------------------------------------------------------------------------
def test_eight_clients_times_25_requests_all_answered_once(server):
    """8 plain sessions x 25 solve requests over 5 specs (so most join a solve in flight or hit
    the store): every request gets exactly one reply, with the right digest, and each new spec
    is solved once (no duplicate work)."""
    # (margins far enough above the infimum that the certificate is provable in double precision)
    variants = [{"gamma_margin_rel": m} for m in (3e-4, 6e-4, 8e-4, 2e-3)] + [None]
    expected = [digest_of(v) for v in variants]
    new_specs = sum(server.store.get(d) is None for d in expected)
    solved_before = server.counters["solved"]
    results: dict[tuple[int, int], list] = {}
    errors: list[BaseException] = []

    def run(client_index: int) -> None:
        try:
            with plain_session(server.endpoint) as session:
                for i in range(25):
                    variant = (client_index + i) % len(variants)
                    payload = json.dumps(variants[variant]).encode() if variants[variant] else None
                    replies = list(session.get(keys.solve_key(PROBLEM), payload=payload, timeout=PATIENCE_S))
                    results[(client_index, i)] = [variant, replies]
        except BaseException as exc:   # surfaced below: a thread must not swallow a failure
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(c,)) for c in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(PATIENCE_S)
    assert not errors, errors
    assert len(results) == 200
    for (c, i), (variant, replies) in results.items():
        assert len(replies) == 1, f"client {c} request {i}: {len(replies)} replies"
        assert replies[0].ok is not None, replies[0].err.payload.to_string()
        body = json.loads(replies[0].ok.payload.to_bytes())
        assert body["digest"] == expected[variant] and body["status"] == "optimal"
    assert server.counters["solved"] - solved_before == new_specs


# -- bad input -------------------------------------------------------------------------------------
def _bad_spec_b1():
    spec = four_state_spec()
    spec["B1"] = [[0.0], [1.0]]
    return spec


@pytest.mark.parametrize("problem, payload, error, field", [
    ("custom", b"{not json", "bad_request", "payload"),
    ("custom", b"[1, 2, 3]", "bad_request", "payload"),
    ("custom", b"", "bad_request", "payload"),
    ("no-such-problem", b"", "unknown_problem", "problem"),
    ("custom", json.dumps(_bad_spec_b1()).encode(), "bad_request", "B1"),
    ("custom", json.dumps({**four_state_spec(), "kind": "nope"}).encode(), "bad_request", "kind"),
    (PROBLEM, b'{"gamma": -1}', "bad_request", "gamma"),
    (PROBLEM, b'{"Q": [[1]]}', "bad_request", "Q"),
    (PROBLEM, b'"text"', "bad_request", "payload"),
    ("lakdja-ieee57-tcsc", b'{"case": "/etc/passwd"}', "bad_request", "case"),   # no local paths
    ("custom", b'{"kind": "hinf-state-feedback", "A": [[' + b"0.0, " * 220_000 + b'0.0]]}', "too_large", None),
])
def test_bad_input_gets_an_error_reply_and_harms_nothing(server, problem, payload, error, field):
    with plain_session(server.endpoint) as session:      # the good request below is then a store hit
        assert list(session.get(keys.solve_key(PROBLEM), timeout=PATIENCE_S))[0].ok is not None
    stored_before, published_before = len(server.store), server.counters["published"]
    collector = Collector()
    with plain_session(server.endpoint) as session:
        subscriber = session.declare_subscriber("synth/controllers/**", collector)
        try:
            replies = list(session.get(f"synth/solve/{problem}", payload=payload or None, timeout=PATIENCE_S))
            assert len(replies) == 1 and replies[0].err is not None
            body = json.loads(replies[0].err.payload.to_string())
            assert body["error"] == error and body["detail"]
            if field is not None:
                assert body["field"] == field
            if error == "too_large":
                assert body["size"] > body["limit"] == 1 << 20
            # the server goes on answering, and nothing was stored or published for the bad one
            good = list(session.get(keys.solve_key(PROBLEM), timeout=PATIENCE_S))
            assert good[0].ok is not None
        finally:
            subscriber.undeclare()
    assert len(server.store) == stored_before
    assert server.counters["published"] == published_before
    assert collector.samples == []


# -- de-duplication, store, verification, progress ----------------------------------------------
def test_same_digest_in_flight_is_solved_once(server):
    overrides = {"gamma_margin_rel": 5e-3}
    assert server.store.get(digest_of(overrides)) is None
    solved_before = server.counters["solved"]
    sources, errors = [], []

    def ask() -> None:
        try:
            with SynthClient((server.endpoint,)) as c:
                sources.append(c.solve(PROBLEM, overrides).source)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=ask) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(PATIENCE_S)
    assert not errors, errors
    assert server.counters["solved"] - solved_before == 1
    assert sources.count("solved") == 1 and len(sources) == 3
    with SynthClient((server.endpoint,)) as c:
        assert c.solve(PROBLEM, overrides).source == "store"


def test_verify_through_the_service(server, client):
    artifact = client.solve(PROBLEM).artifact
    report = client.verify(artifact.problem, artifact.digest)
    assert report["digest"] == artifact.digest and report["passed"] is True
    assert report["checks"] and all(c["passed"] for c in report["checks"])
    assert (server.options.store_dir / "reports" / f"{artifact.digest}.json").is_file()
    assert client.verify(artifact.problem, artifact.digest) == report      # now from the store
    with pytest.raises(ServiceError) as info:
        client.verify(PROBLEM, "0" * 64)
    assert info.value.error == "not_found"


def test_get_and_list_answer_from_the_store(server, client):
    artifact = client.solve(PROBLEM).artifact
    found = client.get(keys.controllers_of(PROBLEM))
    assert artifact.digest in {a.digest for a in found}
    assert client.fetch(PROBLEM, artifact.digest).to_dict() == artifact.to_dict()
    summaries = client.list()
    assert {s.digest for s in summaries} == {e.digest for e in server.store.entries()}
    assert client.get("synth/controllers/no-such-problem/**") == []


def test_progress_is_published_as_stage_done_total(server, client):
    events = []
    result = client.solve(PROBLEM, {"gamma_margin_rel": 7e-3}, job="progress-test-1", progress=events.append)
    assert result.job == "progress-test-1" and result.source == "solved"
    stages = [e.stage for e in events]
    assert stages[0] == "queued" and "solving" in stages
    assert all(e.job == "progress-test-1" and 0 <= e.done <= e.total for e in events)
    # the wire format is exactly {stage, done, total}
    collector = Collector()
    with plain_session(server.endpoint) as session:
        subscriber = session.declare_subscriber("synth/jobs/progress-test-2/progress", collector)
        try:
            list(session.get(keys.solve_key(PROBLEM) + "?job=progress-test-2",
                             payload=b'{"gamma_margin_rel": 9e-3}', timeout=PATIENCE_S))
            assert collector.wait_for(lambda s: len(s) >= 2)
        finally:
            subscriber.undeclare()
    assert all(set(json.loads(p)) == {"stage", "done", "total"} for _, p, _ in collector.samples)


def test_workers_are_discovered_by_liveliness(server, client):
    (worker,) = client.workers()
    assert worker.zid == server.zid and worker.status.workers == 2
    assert worker.status.queue_limit == 32 and worker.status.stored == len(server.store)


# -- limits: busy, deadline, cancel (a 1-process server with room for 1 waiting task) -------------
@pytest.fixture(scope="module")
def small_server(tmp_path_factory):
    endpoint = loopback_endpoint()
    with SynthServer(ServeOptions(tmp_path_factory.mktemp("small"), listen=(endpoint,), workers=1,
                                  queue_limit=1)) as srv:
        srv.endpoint = endpoint
        yield srv


def _ask_async(endpoint: str, spec: dict, job: str, deadline_s: float = PATIENCE_S):
    """Start a solve on a thread; returns (thread, box) where box gets the result or the error."""
    box: dict = {}

    def run() -> None:
        try:
            with SynthClient((endpoint,)) as c:
                box["client"] = c      # its cancel secret, for a test that cancels on its behalf
                box["result"] = c.solve(spec, job=job, deadline_s=deadline_s)
        except BaseException as exc:
            box["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    return thread, box


class Events:
    """Progress events of a client's watches, with a wait on a predicate (no sleeps)."""

    def __init__(self):
        self.events = []
        self._cond = threading.Condition()

    def __call__(self, event) -> None:
        with self._cond:
            self.events.append(event)
            self._cond.notify_all()

    def wait_for(self, job: str, stage: str, timeout_s: float = PATIENCE_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: any(e.job == job and e.stage == stage for e in self.events),
                                       timeout=timeout_s)


def wait_until(predicate, timeout_s: float = PATIENCE_S) -> bool:
    """Poll a condition of the server's state; the timeout only guards against a hang."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_full_queue_is_busy_and_cancel_stops_a_running_solve(small_server):
    pool = small_server.pool
    with SynthClient((small_server.endpoint,)) as client:
        assert client.solve(PROBLEM).source in ("solved", "store")
        events = Events()
        client.watch_progress("long-1", events)
        client.watch_progress("long-2", events)
        first, first_box = _ask_async(small_server.endpoint, _slow_spec(seed=1), "long-1")
        assert events.wait_for("long-1", "solving")
        # long-1 runs in the one process: that process is counted, and none is being replaced
        processes_before = pool.processes_started
        second, second_box = _ask_async(small_server.endpoint, _slow_spec(seed=2), "long-2")
        assert events.wait_for("long-2", "queued")
        # one running, one waiting, limit 1: a third distinct spec is refused (busy, not queued)
        with pytest.raises(ServiceError) as info:
            client.solve(_slow_spec(seed=3), deadline_s=PATIENCE_S)
        assert info.value.error == "busy" and info.value.extra == {"queue_length": 1, "queue_limit": 1}
        # a stored spec is still answered while busy
        assert client.solve(PROBLEM).artifact.status == "optimal"
        # another client cannot cancel them: the secret stays with the requester
        for job in ("long-1", "long-2"):
            with pytest.raises(ServiceError) as info:
                client.cancel(job)
            assert info.value.error == "forbidden"
        # with the requester's secret: the waiting one leaves the queue, the running one's process is killed
        assert client.cancel("long-2", secret=second_box["client"].cancel_secret("long-2")).stopped == "pending"
        cancelled = client.cancel("long-1", secret=first_box["client"].cancel_secret("long-1"))
        assert cancelled.stopped == "running" and cancelled.state == "solving"
        assert cancelled.worker == small_server.zid
        first.join(PATIENCE_S), second.join(PATIENCE_S)
    for box in (first_box, second_box):
        assert isinstance(box.get("error"), ServiceError) and box["error"].error == "cancelled"
    assert wait_until(lambda: pool.processes_started == processes_before + 1)   # a fresh process


def test_deadline_ends_a_request_and_its_solve(small_server):
    """What a client sees of a deadline: the error `deadline` (never before the deadline), the
    task stopped once (its process killed if it was running, or taken off the queue if it was
    still waiting, whichever it was on this machine at that moment), and the next request
    answered. The rules themselves, with a fake clock, are in tests/test_jobs.py."""
    pool = small_server.pool
    with SynthClient((small_server.endpoint,)) as client:
        stopped_before = dict(pool.stopped)
        start = time.monotonic()
        with pytest.raises(ServiceError) as info:
            client.solve(_slow_spec(seed=4), job="deadline-1", deadline_s=2.0)
        waited = time.monotonic() - start
        assert info.value.error == "deadline" and info.value.extra == {"job": "deadline-1"}
        assert waited >= 2.0   # the deadline runs from the server's receipt, after our start
        # the stop happened before the reply was sent (JobTable.expire: ReplyError, StopTask)
        assert sum(pool.stopped.values()) == sum(stopped_before.values()) + 1
        assert wait_until(lambda: pool.running() == [] and pool.queue_length() == 0)
        # nobody waits any more, nothing is left in the table; the next new spec is solved
        assert small_server.status().jobs == 0
        result = client.solve(PROBLEM, {"gamma_margin_rel": 4e-3}, deadline_s=PATIENCE_S)
        assert result.artifact.status == "optimal" and result.source == "solved"


# -- zero replies, shutdown ------------------------------------------------------------------------
def test_zero_replies_are_reported_as_no_live_worker():
    import zenoh
    endpoint = loopback_endpoint()
    with zenoh.open(zenoh_config((endpoint,))) as router:   # a router with no synth server behind it
        with SynthClient((endpoint,)) as client:
            for call in (lambda: client.solve(PROBLEM, deadline_s=5), lambda: client.get(),
                         lambda: client.verify(PROBLEM, "0" * 64), lambda: client.cancel("job1")):
                with pytest.raises(NoLiveWorkerError) as info:
                    call()
                assert "no live synth worker" in str(info.value) and "access denied" in str(info.value)
            assert client.workers() == []


def test_close_answers_waiters_and_returns(tmp_path):
    endpoint = loopback_endpoint()
    srv = SynthServer(ServeOptions(tmp_path, listen=(endpoint,), workers=1)).start()
    try:
        with SynthClient((endpoint,)) as client:
            events = Events()
            client.watch_progress("closing-1", events)
            thread, box = _ask_async(endpoint, _slow_spec(seed=5), "closing-1")
            assert events.wait_for("closing-1", "solving")
            srv.close()          # returns (a hang would be caught by pytest-timeout)
            thread.join(PATIENCE_S)
            assert not thread.is_alive()
        assert srv.pool.running() == [] and srv.session is None
        assert isinstance(box.get("error"), ServiceError)
        assert box["error"].error in ("unavailable", "no_live_worker")
    finally:
        srv.close()


def test_browsing_selector_gets_artifacts_not_errors(server, client):
    """`synth/**` reaches every queryable of the service; only the store (and the status of the
    worker) answer it, the solve/verify/cancel queryables stay silent."""
    client.solve(PROBLEM)
    with plain_session(server.endpoint) as session:
        replies = list(session.get("synth/**", timeout=PATIENCE_S))
        assert replies and all(r.ok is not None for r in replies)
        got = {str(r.ok.key_expr) for r in replies}
        assert {e.key for e in server.store.entries()} <= got
        assert got - {e.key for e in server.store.entries()} == {keys.worker_status_key(server.zid)}
        (wild,) = list(session.get("synth/solve/*", timeout=PATIENCE_S))
        assert json.loads(wild.err.payload.to_string())["error"] == "bad_request"


def test_request_cli_exit_codes_and_spec_files(server, tmp_path, capsys):
    from synth.cli import main
    ep = ["--connect", server.endpoint]
    # a spec file posing the catalog problem's spec: same digest as the catalog name
    spec_file = tmp_path / "four.json"
    spec_file.write_text(json.dumps(four_state_spec()))
    assert main(["request", str(spec_file), *ep, "--out", str(tmp_path / "f.json")]) == 0
    assert json.loads((tmp_path / "f.json").read_text())["digest"] == digest_of(None)
    # infeasible (gamma fixed below the infimum 1.33788): exit 2, artifact still written and stored
    assert main(["request", PROBLEM, "--set", '{"gamma": 1.2}', *ep, "--out", str(tmp_path / "i.json")]) == 2
    infeasible = json.loads((tmp_path / "i.json").read_text())
    assert infeasible["status"] == "infeasible" and server.store.get(infeasible["digest"]) is not None
    # an unknown problem: exit 1 with the reason on one line. The client computes the digest of
    # what it asks for (it accepts only that), so it refuses before sending; the service's own
    # `unknown_problem` is in test_bad_input_gets_an_error_reply_and_harms_nothing.
    capsys.readouterr()
    assert main(["request", "no-such-problem", *ep, "--out", str(tmp_path / "x.json")]) == 1
    err = capsys.readouterr().err
    assert "no-such-problem" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.json").exists()


def test_taken_port_and_unreachable_router_are_one_line_errors(server, tmp_path):
    from service.server import ServeError
    taken = SynthServer(ServeOptions(tmp_path, listen=(server.endpoint,), workers=1))
    with pytest.raises(ServeError) as info:
        taken.start()
    assert "Address already in use" in str(info.value) and "\n" not in str(info.value)
    assert taken.pool is None          # the session failed first: no solver process was started
    with pytest.raises(ServiceError) as info:
        SynthClient(("tcp/127.0.0.1:1",))
    assert info.value.error == "unreachable" and "tcp/127.0.0.1:1" in str(info.value)


def test_client_takes_its_endpoints_from_a_zenoh_config_file(server, tmp_path):
    config = tmp_path / "client.json5"
    config.write_text(f'{{ mode: "client", connect: {{ endpoints: ["{server.endpoint}"] }}, '
                      'scouting: { multicast: { enabled: false } } }')
    with SynthClient((), zenoh_config_file=config) as c:
        assert c.worker_ids() == [server.zid]
