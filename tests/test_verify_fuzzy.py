"""verify.ts_dofc beyond Zerar's plant: the premise must be read from y, a plant the scenario
names must fit the model, and a user's T-S model of another size is simulated as the exact
blended model with inputs of its own dimensions."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from problems import zerar
from problems.catalog import solve
from synth.artifact import spec_digest
from synth.ts_model import Premise, model_to_dict, parse_model, sector_model
from verify import verify_artifact
from verify import ts_dofc as verify_dofc
from verify.ts_dofc import default_initial_state, premise_readout


def three_state_model(c=((1.0, 0.0, 0.0),), state_bounds=None):
    """x1' = (-1 + sin^2 x1) x1 + x2, x2' = x3, x3' = -x2 - x3 + (1 + 0.5 sin^2 x1) u, y = C x."""
    z1 = Premise("z1", "sin2", state=0, min=0.0, max=1.0)
    constant = {"A": np.array([[-1.0, 1, 0], [0, 0, 1], [0, -1, -1]]), "B": np.array([[0.0], [0], [1]]),
                "C": np.array(c)}
    slope = {"A": np.array([[1.0, 0, 0], [0, 0, 0], [0, 0, 0]]), "B": np.array([[0.0], [0], [0.5]])}
    return sector_model(constant, [slope], [z1], state_bounds)


def test_premise_readout_finds_the_row_of_c_that_reads_the_premise_state():
    assert premise_readout(zerar.ts_model()).rows == {0: (0, 1.0)}
    scaled = premise_readout(three_state_model(((0.0, 1.0, 0.0), (2.0, 0.0, 0.0))))
    assert scaled.measured and scaled.rows == {0: (1, 2.0)}
    np.testing.assert_allclose(scaled.premise_states(np.array([0.3, 1.4]), 3), [0.7, 0.0, 0.0])
    for c in (((0.0, 1.0, 0.0),), ((1.0, 1.0, 0.0),)):          # x1 not measured / mixed with x2
        readout = premise_readout(three_state_model(c))
        assert not readout.measured and readout.unmeasured == (0,)
    # a row that reads x1 in one rule and not in the other is no measurement of x1
    raw = model_to_dict(three_state_model())
    raw["rules"][1]["C"] = [[0.5, 0.5, 0.0]]
    assert not premise_readout(parse_model(raw)).measured


def test_default_initial_state():
    np.testing.assert_array_equal(default_initial_state(three_state_model()), [1.0, -1.0, 1.0])
    bounded = three_state_model(state_bounds=np.array([[-2.0, 4.0], [-3.0, 3.0], [-1.0, 0.5]]))
    np.testing.assert_array_equal(default_initial_state(bounded), [2.0, -1.5, 0.25])


@pytest.fixture(scope="module")
def case1():
    return solve("zerar-ts-case1").to_dict()


def test_a_premise_the_controller_cannot_measure_fails_verification(case1):
    art = copy.deepcopy(case1)
    art["spec"]["model"] = model_to_dict(parse_model({**art["spec"]["model"], "rules": [
        {**rule, "C": [[0.0, 1.0]]} for rule in art["spec"]["model"]["rules"]]}))   # y = x2, premise on x1
    del art["spec"]["rules"]
    art["digest"] = spec_digest(art["spec"])
    report = verify_artifact(art)        # in the catalog's scenario: plant eq. 31 (it fits: 2 states)
    assert not report.passed
    assert [(c.name, c.passed) for c in report.checks] == [
        ("the scenario's plant zerar-eq31 fits the model", True),
        ("the controller's premises are measured (read from y by a row of C)", False)]
    assert report.checks[1].value == "x1 not measured"


def test_a_three_state_user_model_verifies_on_its_exact_ts_model(tmp_path):
    spec = zerar.case1_spec()
    spec["model"] = model_to_dict(three_state_model())
    artifact = solve(spec)
    assert artifact.status == "optimal"
    report = verify_artifact(artifact, plots_dir=tmp_path)
    assert report.passed, report.format()
    names = " | ".join(c.name for c in report.checks)
    assert "x(0) = [1, -1, 1] on the exact T-S model" in names
    gain = next(c for c in report.checks if c.name.startswith("||v||_2/||w||_2"))
    assert 0.5 * artifact.certificate["gamma"] < gain.value <= artifact.certificate["gamma"]
    assert len(report.plots) == 1 and report.plots[0].endswith("-responses.png")   # regulation and disturbance panels
    # a scenario naming Zerar's plant (2 states) for this 3-state model: one failing check, no simulation
    outcome = verify_dofc.verify(artifact, {"plant": "zerar-eq31"}, None)
    assert [c.passed for c in outcome.checks] == [False]
    assert outcome.checks[0].value == ("the model has (states, inputs, outputs) = (3, 1, 1), "
                                       "plant zerar-eq31 has (2, 1, 1)")
