"""Service parts that need no network: keys, store, worker choice, Zenoh configuration, the
process pool, and the promise that `synth solve` never loads zenoh."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from problems.lti_examples import four_state_spec
from service import keys
from service.client import rendezvous_order, request_digest
from service.store import ArtifactStore
from synth.errors import SpecError
from problems.catalog import resolve, solve
from synth.pipeline import normalise
from synth.artifact import spec_digest

ROOT = Path(__file__).resolve().parents[1]
PATIENCE_S = 300.0   # a hang guard, never a bound on how fast work is done


# -- keys ----------------------------------------------------------------------------------------
def test_keys_follow_design():
    d = "a" * 64
    assert keys.solve_key("zasadzinski-2dof") == "synth/solve/zasadzinski-2dof"
    assert keys.controller_key("p", d) == f"synth/controllers/p/{d}"
    assert keys.progress_key("j1") == "synth/jobs/j1/progress"
    assert keys.verify_key("p", d) == f"synth/verify/p/{d}"
    assert keys.worker_token_key("abc") == "synth/workers/abc"
    assert keys.problem_of_solve_key("synth/solve/custom") == "custom"
    assert keys.problem_of_solve_key("synth/workers/abc/solve/p1") == "p1"
    assert keys.artifact_key_of(f"synth/verify/p/{d}", "verify") == keys.ArtifactKey("p", d)


@pytest.mark.parametrize("key", ["synth/solve/**", "synth/solve/*", "synth/solve/a/b", "synth/solve/$*x",
                                 "synth/solve/@admin", "other/solve/x"])
def test_solve_key_must_name_one_problem(key):
    with pytest.raises(SpecError) as info:
        keys.problem_of_solve_key(key)
    assert info.value.field in ("problem", "key_expr")


@pytest.mark.parametrize("value", ["", "a/b", "a*", "@x", "a b", "x" * 129, 7, None])
def test_unsafe_chunks_are_refused(value):
    with pytest.raises(SpecError) as info:
        keys.check_chunk(value, "job")
    assert info.value.field == "job"


# -- store ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def artifact_json():
    return solve("hinf-sf-4state").to_json() + "\n"


def test_store_writes_one_file_per_digest_and_reloads(tmp_path, artifact_json):
    store = ArtifactStore(tmp_path)
    first = store.put(artifact_json)
    entry = first.entry
    assert first.is_new and entry.key == f"synth/controllers/hinf-sf-4state/{entry.digest}"
    again = store.put(artifact_json)
    assert not again.is_new and again.entry is entry
    path = tmp_path / f"{entry.digest}.json"
    assert path.read_text() == artifact_json == entry.payload.decode()
    assert [p.name for p in tmp_path.iterdir() if p.is_file()] == [path.name]   # no temp file left
    reloaded = ArtifactStore(tmp_path)
    assert reloaded.get(entry.digest).payload == entry.payload and not reloaded.rejected


def test_store_ignores_damaged_and_temporary_files(tmp_path, artifact_json):
    digest = json.loads(artifact_json)["digest"]
    (tmp_path / f".{digest}.json.x1.tmp").write_text(artifact_json[:100])      # interrupted write
    (tmp_path / ("0" * 64 + ".json")).write_text(artifact_json)               # wrong file name
    (tmp_path / ("1" * 64 + ".json")).write_text(artifact_json[:-30])         # truncated
    tampered = json.loads(artifact_json)
    tampered["spec"]["A"][0][0] = 5.0                                          # digest no longer matches
    (tmp_path / f"{digest}.json").write_text(json.dumps(tampered))
    store = ArtifactStore(tmp_path)
    assert len(store) == 0 and len(store.rejected) == 3
    assert len(list((tmp_path / "quarantine").iterdir())) == 3 and not list(tmp_path.glob("?*.json"))
    with pytest.raises(SpecError):
        store.put(artifact_json[:-30])


def test_a_controller_edited_in_the_store_is_quarantined_not_served(tmp_path, artifact_json):
    """The digest covers the spec, not the controller: flipping the sign of one entry of K keeps
    the file's digest right, and only the certificate re-check at load tells."""
    store = ArtifactStore(tmp_path)
    entry = store.put(artifact_json).entry
    store.put_report(entry.digest, json.dumps({"digest": entry.digest, "passed": True,
                                               "artifact_sha256": entry.sha256}))
    edited = json.loads(artifact_json)
    edited["controller"]["K"][0][0] = -edited["controller"]["K"][0][0]
    (tmp_path / f"{entry.digest}.json").write_text(json.dumps(edited, indent=2) + "\n")
    reloaded = ArtifactStore(tmp_path)
    assert reloaded.get(entry.digest) is None and reloaded.report(entry.digest) is None
    assert "certificate does not hold" in reloaded.rejected[0].reason
    assert sorted(p.name.split(".")[0] for p in (tmp_path / "quarantine").iterdir()) == [
        f"{tmp_path.name}-{entry.digest}"]


def test_store_keeps_reports_of_stored_artifacts_only(tmp_path, artifact_json):
    store = ArtifactStore(tmp_path)
    digest = store.put(artifact_json).entry.digest
    with pytest.raises(SpecError):
        store.put_report("f" * 64, json.dumps({"digest": "f" * 64}))
    with pytest.raises(SpecError):
        store.put_report(digest, json.dumps({"digest": "e" * 64}))
    with pytest.raises(SpecError):    # not bound to the artifact's bytes
        store.put_report(digest, json.dumps({"digest": digest, "passed": True}))
    with pytest.raises(SpecError):
        store.put_report(digest, json.dumps({"digest": digest, "passed": True, "artifact_sha256": "0" * 64}))
    sha256 = store.get(digest).sha256
    store.put_report(digest, json.dumps({"digest": digest, "passed": True, "artifact_sha256": sha256}))
    assert json.loads(ArtifactStore(tmp_path).report(digest))["passed"] is True
    # a report file of other bytes (left from before, or edited) is quarantined at load
    (tmp_path / "reports" / f"{digest}.json").write_text(json.dumps({"digest": digest, "passed": True}))
    reloaded = ArtifactStore(tmp_path)
    assert reloaded.report(digest) is None and reloaded.get(digest) is not None


# -- choice of worker ------------------------------------------------------------------------------
def test_rendezvous_is_stable_and_spreads():
    zids = ["a1", "b2", "c3"]
    firsts = [rendezvous_order(f"d{i}", zids)[0] for i in range(300)]
    assert set(firsts) == set(zids)
    assert all(firsts.count(z) > 60 for z in zids)                  # roughly a third each
    assert rendezvous_order("d7", zids) == rendezvous_order("d7", list(reversed(zids)))
    # removing a worker moves only the specs it had
    for i in range(300):
        order = rendezvous_order(f"d{i}", zids)
        if order[0] != "b2":
            assert rendezvous_order(f"d{i}", ["a1", "c3"])[0] == order[0]


def test_request_digest_is_the_service_digest():
    _, raw = resolve("hinf-sf-4state", {"gamma_margin_rel": 1e-3})
    assert request_digest("hinf-sf-4state", {"gamma_margin_rel": 1e-3}) == spec_digest(normalise(raw).spec_dict)
    assert request_digest("custom", four_state_spec()) == request_digest("hinf-sf-4state", None)


# -- zenoh configuration ---------------------------------------------------------------------------
def test_router_listens_on_loopback_only_by_default():
    from service.config import zenoh_config
    config = zenoh_config()
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    joined = zenoh_config(connect=("tcp/127.0.0.1:1",))
    assert json.loads(joined.get_json("mode")) == "client"
    assert json.loads(joined.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]


def test_zenoh_config_file_is_passed_through_and_flags_override_it(tmp_path):
    from service.config import zenoh_config
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:2"] }, '
                    'scouting: { multicast: { enabled: false } }, /* comment */ }')
    config = zenoh_config(config_file=path)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:2"]
    assert json.loads(zenoh_config(("tcp/127.0.0.1:3",), config_file=path).get_json("listen/endpoints")) \
        == ["tcp/127.0.0.1:3"]


def test_synth_solve_never_imports_zenoh(tmp_path):
    code = ("import sys; from synth.cli import main; rc = main(['solve', 'hinf-sf-4state', '--out', "
            f"{str(tmp_path / 'a.json')!r}]); assert rc == 0, rc; "
            "print('zenoh' in sys.modules, 'service.server' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         timeout=PATIENCE_S)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["False", "False"]


# -- the process pool ------------------------------------------------------------------------------
def test_pool_runs_tasks_and_stops_a_running_one():
    """A running solve is stopped by killing its process; the pool starts a new one and goes on."""
    from service.pool import SOLVE, Task, WorkerPool
    outcomes, started = {}, threading.Event()
    done = threading.Condition()

    def on_outcome(outcome):
        with done:
            outcomes[outcome.task_id] = outcome
            done.notify_all()

    pool = WorkerPool(1, on_outcome=on_outcome, on_start=lambda task: started.set())
    pool.start()
    try:
        long_spec = _slow_spec()
        pool.submit(Task("long", SOLVE, {"target": long_spec, "overrides": None}))
        pool.submit(Task("short", SOLVE, {"target": "hinf-sf-4state", "overrides": None}))
        assert started.wait(PATIENCE_S)
        assert pool.queue_length() == 1 and pool.running() == ["long"]
        assert pool.cancel("long") == "running"
        with done:
            assert done.wait_for(lambda: "short" in outcomes, timeout=PATIENCE_S)
        assert outcomes["long"].error == "cancelled" and not outcomes["long"].ok
        assert outcomes["short"].ok and json.loads(outcomes["short"].text)["status"] == "optimal"
        assert pool.processes_started == 2 and pool.stopped == {"pending": 0, "running": 1}
        assert pool.cancel("nothing") is None
    finally:
        pool.close()


def _slow_spec(n: int = 40, seed: int = 0) -> dict:
    """A 40-state H-infinity plant: a real LMI that takes ~20 s here (long enough to be caught
    running, queued behind, cancelled or timed out)."""
    import numpy as np
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n)) / np.sqrt(n) - 0.5 * np.eye(n)
    return {"kind": "hinf-state-feedback", "A": a.tolist(),
            "B1": rng.standard_normal((n, 2)).tolist(), "B2": rng.standard_normal((n, 2)).tolist(),
            "C1": np.vstack([np.eye(n)[:3], np.zeros((2, n))]).tolist(),
            "D12": np.vstack([np.zeros((3, 2)), 0.5 * np.eye(2)]).tolist()}


# -- security parts without a network -----------------------------------------------------------
def test_signatures_verify_only_the_exact_bytes_by_a_trusted_key(tmp_path):
    from service.pki import write_signing_key
    from service.signing import ARTIFACT, REPORT, SignatureRefused, Signer, TrustedKeys
    for name in ("a", "b"):
        write_signing_key(tmp_path / f"{name}.key", tmp_path / f"{name}.pub")
    signer = Signer.from_file(tmp_path / "a.key")
    trusted = TrustedKeys.from_files([tmp_path / "a.pub"])
    payload = b'{"schema": "synth.controller/1"}\n'
    signature = signer.sign(ARTIFACT, payload)
    assert trusted.check(ARTIFACT, payload, signature) == signer.public_key_hex
    for what, data, sig in ((ARTIFACT, payload + b" ", signature),          # other bytes
                            (REPORT, payload, signature),                   # another kind of object
                            (ARTIFACT, payload, None),                      # unsigned
                            (ARTIFACT, payload, Signer.from_file(tmp_path / "b.key").sign(ARTIFACT, payload)),
                            (ARTIFACT, payload, {**signature, "sig": "00" * 64}),
                            (ARTIFACT, payload, {**signature, "alg": "rsa"})):
        with pytest.raises(SignatureRefused):
            trusted.check(what, data, sig)
    with pytest.raises(SpecError) as info:
        Signer.from_file(tmp_path / "a.pub")
    assert info.value.field == "signing_key"


def test_the_intake_pool_takes_clients_in_turn_and_bounds_each():
    from service.intake import FairIntake
    intake = FairIntake(threads=1, per_client=3, total=5)
    gate, order, done = threading.Event(), [], threading.Semaphore(0)

    def item(name):
        def run():
            order.append(name)
            done.release()
        return run
    try:
        assert intake.submit("x", gate.wait)                 # holds the one thread
        assert all(intake.submit("flood", item(f"f{i}")) for i in range(3))
        assert not intake.submit("flood", item("f3"))        # its share is full
        assert intake.submit("honest", item("h0"))
        assert not intake.submit("other", item("o0"))        # the pool is full (5 waiting)
        gate.set()
        for _ in range(4):
            assert done.acquire(timeout=PATIENCE_S)
        assert order == ["f0", "h0", "f1", "f2"] and intake.refused == 2
    finally:
        gate.set()
        intake.close()


def test_the_solver_pool_takes_the_client_with_the_fewest_running_first():
    from service.pool import SOLVE, Task, WorkerPool, _Slot
    pool = WorkerPool(2, on_outcome=lambda outcome: None)
    pool._slots = [_Slot(0, task=Task("r1", SOLVE, {}, "flood")), _Slot(1)]
    pool._pending.extend([Task("f2", SOLVE, {}, "flood"), Task("f3", SOLVE, {}, "flood"), Task("h1", SOLVE, {}, "honest")])
    assert pool._fair_next().task_id == "h1"
    pool._slots[1].task = Task("h1", SOLVE, {}, "honest")
    pool._pending.remove(pool._pending[2])
    assert pool._fair_next().task_id == "f2"


def test_process_exits_are_described_with_their_signal_and_limit():
    from service.pool import ProcessLimits, describe_exit
    limits = ProcessLimits(memory_mib=1024, cpu_s_per_task=2.0)
    assert "SIGXCPU" in describe_exit(-24, limits) and "CPU-time limit of 2 s" in describe_exit(-24, limits)
    assert "SIGABRT" in describe_exit(-6, limits) and "memory limit of 1024 MiB" in describe_exit(-6, limits)
    assert "exited with code 3" in describe_exit(3, limits) and "could not be read" in describe_exit(None, limits)


def test_access_control_admits_only_the_named_workers_and_tls_is_mutual(tmp_path):
    from service.config import TlsFiles, access_control, is_loopback_endpoint, listen_warnings, zenoh_config
    from service.pki import make_test_pki
    acl = access_control(["w1", "w2"])
    assert acl["enabled"] and acl["default_permission"] == "deny"
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["workers"]["cert_common_names"] == ["w1", "w2"]
    rules = {r["id"]: r for r in acl["rules"]}
    client_rules = next(p["rules"] for p in acl["policies"] if p["subjects"] == ["clients"])
    for rule in client_rules:   # clients never declare queryables or worker tokens, never put
        assert not {"declare_queryable", "put", "delete"} & set(rules[rule]["messages"]) or \
            rules[rule]["flows"] == ["egress"]
        if "liveliness_token" in rules[rule]["messages"] and rules[rule]["flows"] == ["ingress"]:
            assert rules[rule]["key_exprs"] == ["synth/requests/*"]
    pki = make_test_pki(tmp_path, workers=("w1",), clients=(), intruders=())
    tls = TlsFiles(pki.ca, pki.router.certificate, pki.router.private_key)
    config = zenoh_config(tls=tls, authorised_workers=("w1",))
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(config.get_json("access_control/enabled")) is True
    assert is_loopback_endpoint("tcp/127.0.0.1:7447") and is_loopback_endpoint("tls/[::1]:1")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447") and not is_loopback_endpoint("tcp/[::]:7447")
    assert listen_warnings(("tcp/127.0.0.1:7447",), None, None, ()) == []
    assert "without TLS" in listen_warnings(("tcp/0.0.0.0:7447",), None, None, ())[0]
    assert "no access control" in listen_warnings(("tls/0.0.0.0:7447",), tls, None, ())[0]
    assert listen_warnings(("tls/0.0.0.0:7447",), tls, None, ("w1",)) == []


def test_serve_warns_when_it_listens_beyond_loopback_without_tls(tmp_path):
    """The warning is printed before the server starts (here it then fails on purpose: an
    address it cannot bind, so nothing listens anywhere)."""
    out = subprocess.run([sys.executable, "-m", "synth.cli", "serve", "--store", str(tmp_path), "--workers", "1",
                          "--listen", "tcp/192.0.2.1:7447"], capture_output=True, text=True,
                         timeout=PATIENCE_S, cwd=ROOT)
    assert "warning: listening beyond loopback on tcp/192.0.2.1:7447 without TLS" in out.stderr
    assert out.returncode != 0
