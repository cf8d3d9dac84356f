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
