"""The service against a hostile party on the same Zenoh network, with the default configuration
(no TLS, no access control): plain zenoh-python sessions that declare fake worker tokens and
queryables answering a destabilising controller with the right digest, a fake verification
report, a fake store reply, a controller edited in the store, a cancel of another client's job,
a requester that dies, oversized and deeply nested payloads, integers of thousands of digits,
and solver processes that hit their CPU-time limit. Real sessions on ephemeral loopback ports.

No test depends on how fast the machine is: every wait is on a received message or a condition
(`PATIENCE_S` only guards against a hang); a fake answers at once, so whether the client asks it
first or second depends only on the rendezvous hash, which the tests choose.
"""
from __future__ import annotations

import copy
import json
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

from problems.catalog import resolve, solve
from problems.lti_examples import four_state_spec
from service import keys, protocol
from service.client import ArtifactRejected, ServiceError, SynthClient, expected_digest
from service.config import ServeOptions
from service.pki import write_signing_key
from service.process import REPO_ROOT, loopback_endpoint
from service.server import SynthServer
from service.trust import artifact_sha256, prove_artifact
from synth.artifact import Artifact
from synth.pipeline import check_artifact

from test_service import PATIENCE_S, Collector, Events, plain_session, wait_until
from test_service_units import _slow_spec

PROBLEM = "hinf-sf-4state"


# ----------------------------------------------------------------------------------------------
# the attacker's tools
# ----------------------------------------------------------------------------------------------
def destabilising(artifact: Artifact) -> bytes:
    """The artifact with the sign of K flipped: same spec, same digest, status still `optimal`,
    and a controller that destabilises the loop (the attack of the fake worker)."""
    forged = copy.deepcopy(artifact.to_dict())
    forged["controller"]["K"] = (-np.array(forged["controller"]["K"])).tolist()
    forged["provenance"]["worker"] = "the attacker"
    return (json.dumps(forged, indent=2) + "\n").encode()


def fake_zid_owning(digest: str, real: list[str]) -> str:
    """A made-up worker id that the rendezvous rule names the owner of `digest` ahead of `real`."""
    for i in range(10_000):
        zid = f"f{i:031x}"
        if keys.rendezvous_order(digest, [*real, zid])[0] == zid:
            return zid
    raise AssertionError("no owning fake id found")


class FakeWorker:
    """A plain zenoh session posing as a worker: liveliness token `synth/workers/<zid>` and
    queryables on the given keys answering `payload` at once. It counts the queries it gets."""

    def __init__(self, endpoint: str, zid: str, payload: bytes, keys_answered: tuple[str, ...],
                 attachment: bytes | None = None, error: bytes | None = None, session=None):
        self.zid, self.payload, self.attachment, self.error = zid, payload, attachment, error
        self.queries: list[str] = []
        self._lock = threading.Lock()
        self.session = session if session is not None else plain_session(endpoint)
        self.entities = [self.session.declare_queryable(k.format(zid=zid), self._answer, complete=True)
                         for k in keys_answered]
        self.token = self.session.liveliness().declare_token(keys.worker_token_key(zid))

    def _answer(self, query) -> None:
        with self._lock:
            self.queries.append(str(query.key_expr))
        with query:
            if self.error is not None:
                query.reply_err(self.error)
            else:
                query.reply(query.key_expr, self.payload, attachment=self.attachment)

    def close(self) -> None:
        self.token.undeclare()
        for entity in self.entities:
            entity.undeclare()
        self.session.close()

    def __enter__(self) -> "FakeWorker":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# fixtures
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def keys_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    write_signing_key(directory / "worker.sign.key", directory / "worker.sign.pub")
    write_signing_key(directory / "attacker.sign.key", directory / "attacker.sign.pub")
    return directory


@pytest.fixture(scope="module")
def server(tmp_path_factory, keys_dir):
    endpoint = loopback_endpoint()
    options = ServeOptions(tmp_path_factory.mktemp("store"), listen=(endpoint,), workers=1, queue_limit=8,
                           signing_key=keys_dir / "worker.sign.key")
    with SynthServer(options) as srv:
        srv.endpoint = endpoint
        yield srv


@pytest.fixture(scope="module")
def real_artifact(server):
    with SynthClient((server.endpoint,)) as client:
        return client.solve(PROBLEM).artifact


def variant(i: int) -> dict:
    """A new spec each time (new digest, so nobody has it stored)."""
    return {"gamma_margin_rel": 1e-2 + 1e-4 * i}


def forged_for(overrides: dict) -> tuple[str, bytes]:
    """The digest of a catalog variant and the attacker's artifact for it: the real spec and
    digest (solved here, as the attacker would), K negated."""
    artifact = solve(PROBLEM, overrides)
    return artifact.digest, destabilising(artifact)


# ----------------------------------------------------------------------------------------------
# the forged artifact is what the attack needs: digest right, certificate wrong
# ----------------------------------------------------------------------------------------------
def test_the_forged_artifact_passes_the_digest_check_and_fails_the_certificate(real_artifact):
    forged = destabilising(real_artifact)
    assert Artifact.from_json(forged.decode()).digest == real_artifact.digest   # what the store used to check
    assert check_artifact(real_artifact).proven
    proof = check_artifact(json.loads(forged))
    assert not proof.proven and proof.margin > 0                                 # the kind's check catches it
    with pytest.raises(ArtifactRejected) as info:
        prove_artifact(forged, expected_digest=real_artifact.digest)
    assert info.value.error == "rejected" and "certificate does not hold" in info.value.detail


# ----------------------------------------------------------------------------------------------
# fake workers
# ----------------------------------------------------------------------------------------------
def test_a_fake_owner_never_gets_its_artifact_accepted_by_the_client(server):
    overrides = variant(1)
    digest, forged = forged_for(overrides)
    fake = fake_zid_owning(digest, [server.zid])
    with FakeWorker(server.endpoint, fake, forged, ("synth/workers/{zid}/solve/**", "synth/solve/**"),
                    attachment=protocol.ReplyMeta("x", fake, "store").to_bytes()) as attacker:
        with SynthClient((server.endpoint,)) as client:
            assert wait_until(lambda: fake in client.worker_ids())
            result = client.solve(PROBLEM, overrides, deadline_s=PATIENCE_S)
        assert attacker.queries, "the fake owner was asked first (the attack happened)"
    assert result.worker == server.zid and result.source == "solved"
    assert result.payload != forged and result.margin < 0
    assert any("certificate does not hold" in line and fake in line for line in result.rejected)
    assert check_artifact(result.artifact).proven


def test_synth_request_never_exits_0_with_the_fake_artifact(server, tmp_path, capsys):
    from synth.cli import main
    overrides = variant(2)
    digest, forged = forged_for(overrides)
    fake = fake_zid_owning(digest, [server.zid])
    out = tmp_path / "a.json"
    with FakeWorker(server.endpoint, fake, forged, ("synth/workers/{zid}/solve/**",)) as attacker:
        with SynthClient((server.endpoint,)) as client:
            assert wait_until(lambda: fake in client.worker_ids())
        code = main(["request", PROBLEM, "--set", json.dumps(overrides), "--connect", server.endpoint,
                     "--out", str(out)])
        assert attacker.queries
    err = capsys.readouterr().err
    assert code == 0 and out.read_bytes() != forged
    assert check_artifact(json.loads(out.read_text())).proven
    assert "refused an answer" in err and fake in err
    # and when the fake is the only one asked, nothing is written and the exit code is 1
    with FakeWorker(server.endpoint, fake, forged, ("synth/workers/{zid}/solve/**",)) as attacker:
        with SynthClient((server.endpoint,)) as client:
            assert wait_until(lambda: fake in client.worker_ids())
        only = tmp_path / "b.json"
        code = main(["request", PROBLEM, "--set", json.dumps(overrides), "--connect", server.endpoint,
                     "--worker", fake, "--out", str(only)])
    assert code == 1 and not only.exists()
    assert "rejected" in capsys.readouterr().err


def test_the_server_proves_a_forwarded_answer_before_relaying_it(server):
    """A plain zenoh client on the shared key: the real server is not the owner (the fake is),
    forwards to it, refuses its answer, and solves the spec itself."""
    overrides = variant(3)
    digest, forged = forged_for(overrides)
    fake = fake_zid_owning(digest, [server.zid])
    rejected_before = server.counters["rejected"]
    with FakeWorker(server.endpoint, fake, forged, ("synth/workers/{zid}/solve/**",)) as attacker:
        assert wait_until(lambda: fake in server._live)
        with plain_session(server.endpoint) as session:
            replies = list(session.get(keys.solve_key(PROBLEM), payload=json.dumps(overrides).encode(),
                                       timeout=PATIENCE_S))
        assert attacker.queries == [keys.worker_solve_key(fake, PROBLEM)]
    (reply,) = replies
    assert reply.ok is not None, reply.err.payload.to_string()
    assert reply.ok.payload.to_bytes() != forged
    assert prove_artifact(reply.ok.payload.to_bytes(), expected_digest=digest).margin < 0
    assert server.counters["rejected"] == rejected_before + 1


def test_a_fake_store_reply_is_left_out_of_get(server, real_artifact, capsys):
    from synth.cli import main
    # beside the real store: whichever answer arrives first, the client returns the real one
    key = keys.controller_key(PROBLEM, real_artifact.digest)
    with FakeWorker(server.endpoint, "fakestore", destabilising(real_artifact), (key,)) as attacker:
        with SynthClient((server.endpoint,)) as client:
            got = client.get(key)
        assert attacker.queries
    assert [a.controller for a in got] == [real_artifact.controller]
    # alone (a digest no real store holds): nothing is returned, `synth get` exits 1
    digest, forged = forged_for(variant(5))
    key = keys.controller_key(PROBLEM, digest)
    with FakeWorker(server.endpoint, "fakestore", forged, (key,)):
        with SynthClient((server.endpoint,)) as client:
            assert client.get(f"synth/controllers/{PROBLEM}/**") and client.get(key) == []
            assert len(client.last_rejections) == 1 and "certificate does not hold" in client.last_rejections[0]
            with pytest.raises(ArtifactRejected):
                client.fetch(PROBLEM, digest)
        capsys.readouterr()
        assert main(["get", key, "--connect", server.endpoint]) == 1
    err = capsys.readouterr().err
    assert "refused" in err and "certificate does not hold" in err


def test_a_fake_verification_report_is_refused(server, real_artifact, keys_dir):
    """A fake `synth/verify/**` queryable answering "passed" at once. Bound to other bytes it is
    refused by any client; bound to the right bytes (the attacker can fetch them) only a
    signature tells it from the real one: a client that trusts the worker's key refuses it."""
    key = keys.verify_key(PROBLEM, real_artifact.digest)
    with SynthClient((server.endpoint,)) as client:
        honest = client.verify(PROBLEM, real_artifact.digest, deadline_s=PATIENCE_S)   # stored from here on
        artifact_payload = client._fetch_proven(PROBLEM, real_artifact.digest, None)[0]
    assert honest["artifact_sha256"] == artifact_sha256(artifact_payload)
    unbound = json.dumps({"digest": real_artifact.digest, "passed": True}).encode()
    bound = json.dumps({"digest": real_artifact.digest, "passed": True,
                        "artifact_sha256": artifact_sha256(artifact_payload)}).encode()
    with FakeWorker(server.endpoint, "fakeverify", unbound, (key,)):
        with SynthClient((server.endpoint,)) as client:
            assert client.verify(PROBLEM, real_artifact.digest, deadline_s=PATIENCE_S) == honest
    with FakeWorker(server.endpoint, "fakeverify", bound, (key,)) as attacker:
        with SynthClient((server.endpoint,), trusted_keys=[keys_dir / "worker.sign.pub"]) as client:
            assert client.verify(PROBLEM, real_artifact.digest, deadline_s=PATIENCE_S) == honest
        assert attacker.queries


def test_a_signed_forgery_by_an_untrusted_key_is_refused(server, keys_dir):
    """Signatures answer "who produced it": with the worker's public key trusted, an artifact
    signed by another key (or not signed) is refused even when its certificate holds."""
    from service.signing import Signer
    overrides = variant(4)
    digest, _ = forged_for(overrides)
    honest_but_foreign = (solve(PROBLEM, overrides).to_json() + "\n").encode()   # a valid artifact...
    signature = Signer.from_file(keys_dir / "attacker.sign.key").sign("artifact", honest_but_foreign)
    fake = fake_zid_owning(digest, [server.zid])
    with FakeWorker(server.endpoint, fake, honest_but_foreign, ("synth/workers/{zid}/solve/**",),
                    attachment=protocol.ReplyMeta("x", fake, "store", signature=signature).to_bytes()):
        with SynthClient((server.endpoint,), trusted_keys=[keys_dir / "worker.sign.pub"]) as client:
            assert wait_until(lambda: fake in client.worker_ids())
            result = client.solve(PROBLEM, overrides, deadline_s=PATIENCE_S)
    assert result.worker == server.zid and result.signer is not None
    assert any("does not trust" in line for line in result.rejected)


# ----------------------------------------------------------------------------------------------
# the store
# ----------------------------------------------------------------------------------------------
def test_a_controller_edited_in_the_store_is_never_served(tmp_path):
    from synth.cli import main
    store = tmp_path / "S"
    endpoint = loopback_endpoint()
    with SynthServer(ServeOptions(store, listen=(endpoint,), workers=1)) as srv:
        with SynthClient((endpoint,)) as client:
            artifact = client.solve(PROBLEM).artifact
    path = store / f"{artifact.digest}.json"
    edited = json.loads(path.read_text())
    edited["controller"]["K"][0][0] = -edited["controller"]["K"][0][0]
    path.write_text(json.dumps(edited, indent=2) + "\n")
    endpoint = loopback_endpoint()
    with SynthServer(ServeOptions(store, listen=(endpoint,), workers=1)) as srv:
        assert srv.store.get(artifact.digest) is None
        assert "certificate does not hold" in srv.store.rejected[0].reason
        assert main(["get", f"synth/controllers/{PROBLEM}/**", "--connect", endpoint]) == 1
        with plain_session(endpoint) as session:
            assert list(session.get(f"synth/controllers/{PROBLEM}/**", timeout=PATIENCE_S)) == []
        with SynthClient((endpoint,)) as client:
            result = client.solve(PROBLEM)                 # solved again, not served from the file
        assert result.source == "solved" and check_artifact(result.artifact).proven
    assert list((store / "quarantine").iterdir())


# ----------------------------------------------------------------------------------------------
# cancel, and requesters that leave
# ----------------------------------------------------------------------------------------------
def _start(endpoint: str, spec: dict, job: str) -> tuple[threading.Thread, dict]:
    """A requester solving `spec` on a thread. Its client stays open until `box["release"]` is
    set: the test calls the same client from its own thread, and the server answers the solve
    (cancelled) before the cancel, so a client closed on the solve's answer would lose it."""
    box: dict = {"release": threading.Event()}

    def run() -> None:
        try:
            with SynthClient((endpoint,)) as c:
                box["client"] = c
                try:
                    box["result"] = c.solve(spec, job=job, deadline_s=PATIENCE_S)
                except BaseException as exc:
                    box["error"] = exc
                box["release"].wait(PATIENCE_S)
        except BaseException as exc:
            box.setdefault("error", exc)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, box


def test_nobody_cancels_another_clients_job(server):
    events = Events()
    with SynthClient((server.endpoint,)) as other:
        other.watch_progress("victim-1", events)
        thread, box = _start(server.endpoint, _slow_spec(seed=11), "victim-1")
        assert events.wait_for("victim-1", "queued")
        for secret in (None, protocol.new_cancel_secret()):
            with pytest.raises(ServiceError) as info:
                other.cancel("victim-1", secret=secret)
            assert info.value.error == "forbidden"
        # the status key shows no job ids to anyone
        status = other.workers()[0].status
        assert isinstance(status.running, int) and "victim-1" not in json.dumps(status.to_dict())
        assert "store_dir" not in status.to_dict()
        # the requester itself can
        assert "error" not in box and "result" not in box, (box, server.counters)   # still waiting
        try:
            assert box["client"].cancel("victim-1").cancelled
        finally:
            box["release"].set()
    thread.join(PATIENCE_S)
    assert box["error"].error == "cancelled"


REQUESTER = """
import sys
sys.path.insert(0, {tests!r})
from service.client import SynthClient
from test_service_units import _slow_spec
with SynthClient(({endpoint!r},)) as c:
    c.solve(_slow_spec(seed=12), job="orphan-1", deadline_s=3000)
"""


def test_a_task_whose_requester_died_is_stopped(server):
    """A requester killed while its solve runs: its liveliness token goes, the server drops the
    request and, nobody else waiting, kills the solver process (long before the deadline)."""
    events = Events()
    stopped_before = server.pool.stopped["running"] + server.pool.stopped["pending"]
    with SynthClient((server.endpoint,)) as watcher:
        watcher.watch_progress("orphan-1", events)
        child = subprocess.Popen([sys.executable, "-c", REQUESTER.format(tests=str(REPO_ROOT / "tests"),
                                                                         endpoint=server.endpoint)],
                                 cwd=REPO_ROOT)
        try:
            assert events.wait_for("orphan-1", "queued")
            child.send_signal(signal.SIGKILL)
            child.wait(PATIENCE_S)
        finally:
            if child.poll() is None:
                child.kill()
    assert wait_until(lambda: server.counters["abandoned"] >= 1)
    assert wait_until(lambda: server.pool.stopped["running"] + server.pool.stopped["pending"] == stopped_before + 1)
    assert wait_until(lambda: server.status().jobs == 0)


def test_an_undeclared_copy_of_a_requesters_token_does_not_drop_its_request(server):
    """Anyone can declare `synth/requests/<job>` and undeclare it: the server checks that no
    token of that name is left before it drops a request."""
    events = Events()
    abandoned_before = server.counters["abandoned"]
    with SynthClient((server.endpoint,)) as watcher:
        watcher.watch_progress("kept-1", events)
        thread, box = _start(server.endpoint, _slow_spec(seed=13), "kept-1")
        assert events.wait_for("kept-1", "queued")
        checked_before = server.counters["requester_checks"]
        with plain_session(server.endpoint) as attacker:
            token = attacker.liveliness().declare_token(keys.request_token_key("kept-1"))
            token.undeclare()
        assert wait_until(lambda: server.counters["requester_checks"] > checked_before)   # it looked
        assert server.counters["abandoned"] == abandoned_before, server.counters   # and kept it
        try:
            watcher.cancel("kept-1", secret=box["client"].cancel_secret("kept-1"))
        except ServiceError:
            pass   # it ended in between: nothing left to cancel
        box["release"].set()
    thread.join(PATIENCE_S)
    assert "result" in box or box["error"].error == "cancelled"


# ----------------------------------------------------------------------------------------------
# malformed and oversized input
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("problem, payload, error, field", [
    ("custom", b"[" * 100_000 + b"]" * 100_000, "bad_request", "payload"), # deep enough to exhaust recursion
    ("custom", b'{"a":' * 40 + b"1" + b"}" * 40, "bad_request", "payload"),
    (PROBLEM, b'{"gamma": ' + b"9" * 5000 + b"}", "bad_request", "gamma"),  # thousands of digits
    (PROBLEM, b'{"gamma_margin_rel": -' + b"1" * 400 + b"}", "bad_request", "gamma_margin_rel"),
    (PROBLEM, b'{"gamma": NaN}', "bad_request", "payload"),
    ("custom", b"x" * (16 << 20), "too_large", None),                       # 16 MiB, refused before it is copied
])
def test_malformed_and_oversized_payloads_are_answered_with_the_field(server, problem, payload, error, field):
    with plain_session(server.endpoint) as session:
        replies = list(session.get(f"synth/solve/{problem}", payload=payload, timeout=PATIENCE_S))
        assert len(replies) == 1 and replies[0].err is not None
        body = json.loads(replies[0].err.payload.to_string())
        assert body["error"] == error, body
        assert body.get("field") == field
        if error == "too_large":
            assert body["size"] == len(payload) and body["limit"] == server.options.max_payload_bytes
        assert list(session.get(keys.solve_key(PROBLEM), timeout=PATIENCE_S))[0].ok is not None


def test_a_solver_process_over_its_cpu_limit_is_reported_with_its_signal(tmp_path):
    """A task that overruns its CPU-time budget: the kernel's SIGXCPU ends the process and the
    requester learns which signal and which limit (a 60-state LMI needs far more than 1 s of
    CPU on any machine this runs on)."""
    endpoint = loopback_endpoint()
    with SynthServer(ServeOptions(tmp_path, listen=(endpoint,), workers=1, cpu_s_per_task=1.0)) as srv:
        with SynthClient((endpoint,)) as client:
            with pytest.raises(ServiceError) as info:
                client.solve(_slow_spec(n=60, seed=14), deadline_s=PATIENCE_S)
            assert info.value.error == "worker_crashed" and info.value.extra["signal"] == "SIGXCPU"
            assert "CPU-time limit of 1 s" in info.value.detail
            assert client.solve(PROBLEM).artifact.status == "optimal"   # a fresh process serves on


def test_a_150_state_spec_is_refused_at_parse_time(server):
    """The issue's 170 KB spec (a 150-state plant) grew a solver process to 3.4 GB: it is refused
    before anything is solved, naming the field and the limit; the client refuses it even
    before sending (it validates what it asks for)."""
    from synth.errors import SpecError
    from synth.riccati import MAX_STATES
    spec = _slow_spec(n=150)
    with plain_session(server.endpoint) as session:
        (reply,) = list(session.get(keys.solve_key("custom"), payload=json.dumps(spec).encode(), timeout=PATIENCE_S))
    body = json.loads(reply.err.payload.to_string())
    assert body["error"] == "bad_request" and body["field"] == "A"
    assert f"limit of {MAX_STATES}" in body["detail"] and "150 states" in body["detail"]
    with SynthClient((server.endpoint,)) as client:
        with pytest.raises(SpecError) as info:
            client.solve(spec)
    assert info.value.field == "A"


def test_a_solve_beyond_the_memory_limit_ends_with_a_clear_error(tmp_path):
    """Within the parse-time limits but beyond a small per-process memory limit: the allocation
    fails inside the solver (numpy's MemoryError, or a native solver's abort), the requester is
    told so, and a fresh process serves the next request."""
    endpoint = loopback_endpoint()
    with SynthServer(ServeOptions(tmp_path, listen=(endpoint,), workers=1, memory_mib=1024)) as srv:
        with SynthClient((endpoint,)) as client:
            with pytest.raises(ServiceError) as info:
                client.solve(_slow_spec(n=70, seed=15), deadline_s=PATIENCE_S)
            assert info.value.error in ("worker_crashed", "solve_failed"), info.value
            assert "memory limit of 1024 MiB" in info.value.detail
            assert client.solve(PROBLEM).artifact.status == "optimal"
