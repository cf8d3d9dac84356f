"""PDC state feedback for T-S models (kind ts-pdc-state-feedback).

References: the LTI state-feedback H-infinity optimum from a bisection on scipy's Riccati solver
(r = 1, and each vertex as a lower bound), the relaxation ordering none >= tanaka-wang >= tuan,
the two backends against each other, thresholds that hold just below and fail just above, the
numpy evaluation of each written-once program equal to the solver's own constraint matrices, and
the nonlinear closed loop simulated in the catalog's scenario.
"""
import copy

import numpy as np
import pytest
from reference import are_feasible as riccati_feasible, are_gamma_bisection
from reference import assert_numpy_equals_solver

from problems.catalog import scenario as catalog_scenario, solve
from problems.zerar_pdc import eq31_model, pdc_example_spec
from synth import lmi, ts_model, ts_pdc
from synth.artifact import Artifact
from synth.backends import SolveOptions, check_backend
from synth.errors import SpecError
from synth.pipeline import check_artifact
from synth.ts_model import Premise, model_to_dict, sector_model
from synth.ts_pdc import SIMPLEX_MARGIN, lmi_proof, parse_spec, relaxed_conditions
from verify import verify_artifact
from verify import ts_pdc as verify_pdc

# Certified gammas on eq. 31 with the matched-disturbance channel (docs/fuzzy-pdc.md, table 1),
# gamma = optimum * (1 + 1e-3).
EQ31_GAMMA = {"none": 0.285215, "tanaka-wang": 0.203257, "tuan": 0.147844}


# --- reference: LTI H-infinity state feedback by the Riccati equation (tests/reference.py) ------

def riccati_gamma(a, b1, b2, c1, d12):
    return are_gamma_bisection(a, b1, b2, c1, d12, low=1e-4, high=1e3)


def lti_spec(rule, margin=1e-5):
    model = {"premises": [], "rules": [{k: np.asarray(v).tolist() for k, v in rule.items()}]}
    return {"kind": "ts-pdc-state-feedback", "model": model, "objective": "hinf",
            "relaxation": "tuan", "gamma_margin_rel": margin}


# --- r = 1 is the LTI problem -------------------------------------------------------------------

@pytest.mark.parametrize("vertex", [0, 1])
def test_single_rule_gamma_equals_riccati_optimum(vertex):
    rule = eq31_model().rules[vertex]
    # An unmatched channel (w on x2, v = [x; u]) whose optimum is attained by a finite gain.
    lti = {"A": rule.A, "B": rule.B, "C": rule.C, "B1": np.array([[0.0], [1.0]]),
           "C1": np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), "D12": np.array([[0.0], [0.0], [1.0]])}
    reference = riccati_gamma(lti["A"], lti["B1"], lti["B"], lti["C1"], lti["D12"])
    artifact = solve(lti_spec(lti)).to_dict()
    assert artifact["status"] == "optimal"
    assert artifact["certificate"]["gamma"] == pytest.approx(reference, rel=1e-3)
    assert artifact["certificate"]["margin"] < 0
    # the certified gamma is an upper bound of the true optimum: just above it, never below
    assert artifact["certificate"]["gamma"] >= reference * (1 - 1e-6)


def test_below_the_riccati_optimum_no_certificate_exists():
    rule = eq31_model().rules[0]
    a, b, b1 = rule.A, rule.B, np.array([[0.0], [1.0]])
    c1, d12 = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [0.0], [1.0]])
    reference = riccati_gamma(a, b1, b, c1, d12)
    assert riccati_feasible(a, b1, b, c1, d12, reference * 1.001)
    assert not riccati_feasible(a, b1, b, c1, d12, reference * 0.999)
    # the synthesised controller, tested at a gamma below the optimum, violates its LMI
    artifact = solve(lti_spec({"A": a, "B": b, "C": rule.C, "B1": b1, "C1": c1, "D12": d12})).to_dict()
    model = parse_spec(artifact["spec"]).model
    gains = [np.array(f) for f in artifact["controller"]["F"]]
    p = np.array(artifact["certificate"]["P"])
    assert lmi_proof(model, gains, p, artifact["certificate"]["gamma"], 0.0, "tuan", 0, 0).proven
    assert not lmi_proof(model, gains, p, reference * 0.99, 0.0, "tuan", 0, 0).proven


# --- eq. 31: relaxations, backends, vertex bound --------------------------------------------------

@pytest.fixture(scope="module")
def eq31_all():
    return {backend: solve(pdc_example_spec(), {"relaxation": "all"}, SolveOptions(backend)).to_dict()
            for backend in ("cvxpy", "picos")}


def test_relaxations_are_ordered_and_match_the_table(eq31_all):
    for backend, artifact in eq31_all.items():
        table = artifact["certificate"]["relaxations"]
        gammas = {name: row["gamma"] for name, row in table.items()}
        assert all(row["status"] == "optimal" and row["margin"] < 0 for row in table.values()), backend
        assert gammas["none"] >= gammas["tanaka-wang"] >= gammas["tuan"]
        for name, value in EQ31_GAMMA.items():
            assert gammas[name] == pytest.approx(value, rel=1e-4), (backend, name)
        # the controller published is the best certified one
        assert artifact["certificate"]["relaxation"] == "tuan"
        assert artifact["certificate"]["gamma"] == gammas["tuan"]


def test_backends_agree(eq31_all):
    cvx, pic = (eq31_all[b]["certificate"]["relaxations"] for b in ("cvxpy", "picos"))
    for name in EQ31_GAMMA:
        assert cvx[name]["gamma"] == pytest.approx(pic[name]["gamma"], rel=1e-3)


def test_fuzzy_gamma_is_never_below_any_vertex_optimum(eq31_all):
    # At h = e_i the blended LMI is the LTI bounded-real LMI of rule i, so gamma >= vertex optimum.
    vertex = [riccati_gamma(r.A, r.B1, r.B, r.C1, r.D12) for r in eq31_model().rules]
    assert vertex == pytest.approx([0.1, 0.1], rel=1e-5)   # rho: w cancelled by u = -w, not attained
    for artifact in eq31_all.values():
        assert artifact["certificate"]["gamma"] >= max(vertex)


def test_certificate_margins_cover_every_lmi_and_the_simplex(eq31_all):
    cert = eq31_all["cvxpy"]["certificate"]
    names = {c.name for c in relaxed_conditions(2, "tuan")} | {"P > 0", SIMPLEX_MARGIN}
    assert set(cert["margins"]) == names
    assert cert["margin"] == max(cert["margins"].values()) < 0
    # the pipeline's margins are the kind's check on the artifact's own JSON
    assert check_artifact(eq31_all["cvxpy"]).margins == cert["margins"]
    # recompute in numpy from the artifact's own numbers, with other simplex samples
    spec = parse_spec(eq31_all["cvxpy"]["spec"])
    again = lmi_proof(spec.model, [np.array(f) for f in eq31_all["cvxpy"]["controller"]["F"]],
                      np.array(cert["P"]), cert["gamma"], 0.0, "tuan", 500, 1)
    assert again.proven and again.margin == pytest.approx(cert["margin"], rel=1e-6)


def test_recheck_catches_a_point_that_violates_the_lmis(eq31_all):
    artifact = eq31_all["cvxpy"]
    spec = parse_spec(artifact["spec"])
    gains = [np.array(f) for f in artifact["controller"]["F"]]
    p = np.array(artifact["certificate"]["P"])
    gamma = artifact["certificate"]["gamma"]
    # the tuan certificate does not satisfy the stricter "none" conditions
    assert not lmi_proof(spec.model, gains, p, gamma, 0.0, "none", 0, 0).proven
    # a gain 10 % off breaks the certificate: the kind's check on the published form fails
    perturbed = copy.deepcopy(artifact["controller"])
    perturbed["F"] = [(0.9 * g).tolist() for g in gains]
    proof = ts_pdc.check(spec, perturbed, artifact["certificate"])
    assert not proof.proven and proof.margin > 0
    assert ts_pdc.check(spec, artifact["controller"], artifact["certificate"]).proven


# --- decay rate ---------------------------------------------------------------------------------

def test_max_decay_rate_holds_below_and_fails_above():
    artifact = solve(pdc_example_spec(), {"objective": "max-decay-rate", "relaxation": "tuan"}).to_dict()
    alpha = artifact["certificate"]["decay_rate"]
    assert artifact["status"] == "optimal" and artifact["certificate"]["margin"] < 0
    assert alpha == pytest.approx(1.0, abs=2e-3)   # measured: the structural limit of eq. 31
    above = solve(pdc_example_spec(), {"objective": "decay-rate", "decay_rate": alpha + 0.01}).to_dict()
    assert above["status"] == "infeasible"
    below = solve(pdc_example_spec(), {"objective": "decay-rate", "decay_rate": alpha - 0.01},
                  SolveOptions("picos")).to_dict()
    assert below["status"] == "optimal"
    report = verify_artifact(artifact)
    assert report.passed, report.format()


# --- the nonlinear closed loop --------------------------------------------------------------------

def test_closed_loop_on_eq31_converges_and_gain_is_below_gamma(eq31_all):
    report = verify_artifact(eq31_all["picos"])
    assert report.passed, report.format()
    names = [c.name for c in report.checks]
    assert any("x(0) = [1.0, -1.0]: |x(T)|" in n for n in names)
    assert sum("||v||_2 / ||w||_2" in n for n in names) == 3


def test_verification_fails_on_a_tampered_artifact(eq31_all):
    tampered = copy.deepcopy(eq31_all["cvxpy"])
    tampered["certificate"]["gamma"] = 0.05          # below the measured gain (about 0.102)
    # the catalog's scenario, without its initial-state runs (they do not depend on gamma)
    scenario = {**catalog_scenario("zerar-pdc-hinf"), "initial_states": [[1.0, -1.0]]}
    outcome = verify_pdc.verify(Artifact.from_dict(tampered), scenario, None)
    gains = [c for c in outcome.checks if "||v||_2" in c.name]
    assert len(gains) == 3 and not any(c.passed for c in gains)
    open_loop = copy.deepcopy(eq31_all["cvxpy"])
    open_loop["controller"]["F"] = [[[0.0, 0.0]], [[0.0, 0.0]]]   # eq. 31 is open-loop unstable
    scenario = {"plant": "zerar-eq31", "initial_states": [[1.0, -1.0]], "disturbances": []}
    outcome = verify_pdc.verify(Artifact.from_dict(open_loop), scenario, None)
    final = [c for c in outcome.checks if "|x(T)|" in c.name]
    assert len(final) == 1 and not final[0].passed


# --- a user's model with two premises -------------------------------------------------------------

def pendulum_model():
    """x1' = x2 + w, x2' = 9.8 sin(x1) - 0.2 x2 + (1 + 0.5 cos^2 x2) u, v = [x1, x2, 0.1 u]:
    sin(x1) = sinc(x1) x1 with sinc in [-0.2172, 1], cos^2 in [0, 1] -- exact everywhere. The
    disturbance is not matched with u, so the optimum needs no unbounded gain."""
    z1 = Premise("z1", "sinc", 0, -0.21723362821122166, 1.0)
    z2 = Premise("z2", "cos2", 1, 0.0, 1.0)
    constant = {"A": [[0, 1], [0, -0.2]], "B": [[0], [1]], "C": [[1, 0]], "B1": [[1], [0]],
                "C1": [[1, 0], [0, 1], [0, 0]], "D12": [[0], [0], [0.1]]}
    return sector_model(constant, [{"A": [[0, 0], [9.8, 0]]}, {"B": [[0], [0.5]]}], [z1, z2])


def test_two_premise_model_solves_orders_relaxations_and_verifies():
    model = pendulum_model()
    rng = np.random.default_rng(5)
    for x in rng.uniform(-6, 6, size=(50, 2)):
        np.testing.assert_allclose(model.a(x) @ x, [x[1], 9.8 * np.sin(x[0]) - 0.2 * x[1]], atol=1e-12)
    spec = {"kind": "ts-pdc-state-feedback", "model": model_to_dict(model), "relaxation": "all",
            "gamma_margin_rel": 0.02}  # the optimum needs a high gain: back off for a moderate one
    artifact = solve(spec).to_dict()
    assert artifact["status"] == "optimal"
    gammas = {k: v["gamma"] for k, v in artifact["certificate"]["relaxations"].items()}
    # here the relaxations tie (within solver accuracy): ordered up to 1e-6
    assert gammas["none"] >= gammas["tanaka-wang"] * (1 - 1e-6)
    assert gammas["tanaka-wang"] >= gammas["tuan"] * (1 - 1e-6)
    table = artifact["certificate"]
    assert table["gamma_solver_optimum"] == pytest.approx(1.017922, rel=1e-4)
    assert table["gamma"] == pytest.approx(1.02 * table["gamma_solver_optimum"], rel=1e-12)
    assert len(artifact["controller"]["F"]) == 4
    # a custom spec has no catalog scenario: verification simulates the exact T-S model
    scenario = {"initial_states": [[2.5, 0.0]], "horizon_s": 10.0,
                "disturbances": [{"shape": "pulse", "amplitude": 1.0, "duration_s": 0.5}]}
    outcome = verify_pdc.verify(Artifact.from_dict(artifact), scenario, None)
    assert outcome.checks and all(c.passed for c in outcome.checks), outcome.checks
    assert not any("plant" in c.name for c in outcome.checks)


# --- spec validation -------------------------------------------------------------------------------

@pytest.mark.parametrize("change, field", [
    ({"relaxation": "sos"}, "relaxation"),
    ({"objective": "h2"}, "objective"),
    ({"decay_rate": -1}, "decay_rate"),
    ({"gamma_margin_rel": 0}, "gamma_margin_rel"),
    ({"gamma_backoff_rel": 1e-3}, "gamma_backoff_rel"),     # one spelling: gamma_margin_rel
    ({"plant": "zerar-eq31"}, "plant"),                     # verification data: the catalog's scenario
    ({"scenario": {"horizon_s": 20.0}}, "scenario"),
    ({"performance": {"B1": [[1], [0]], "C1": [[1, 0]], "D12": [[0]]}}, "performance.B1"),
    ({"extra": 1}, "extra"),
])
def test_spec_errors_name_the_field(change, field):
    raw = {**pdc_example_spec(), **change}
    with pytest.raises(SpecError) as err:
        parse_spec(raw)
    assert err.value.field == field


def test_size_limits_are_refused_at_parse_time():
    n = ts_model.MAX_STATES + 1
    model = {"premises": [], "rules": [{"A": (-np.eye(n)).tolist(), "B": np.ones((n, 1)).tolist(),
                                        "C": np.ones((1, n)).tolist()}]}
    with pytest.raises(SpecError) as err:
        parse_spec({"kind": "ts-pdc-state-feedback", "model": model, "objective": "decay-rate"})
    assert err.value.field == "model.rules[0].A" and f"limit of {ts_model.MAX_STATES}" in str(err.value)


@pytest.mark.parametrize("change, field", [
    ({"plant": "pendulum"}, "scenario.plant"),
    ({"initial_states": [[1.0]]}, "scenario.initial_states[0]"),
    ({"disturbances": [{"shape": "sine", "amplitude": 1, "duration_s": 1}]},
     "scenario.disturbances[0].frequency_rad_s"),
    ({"horizon": 3}, "scenario.horizon"),
])
def test_scenario_errors_name_the_field(change, field):
    with pytest.raises(SpecError) as err:
        verify_pdc.parse_scenario({**catalog_scenario("zerar-pdc-hinf"), **change}, eq31_model())
    assert err.value.field == field


def test_the_catalog_scenario_names_the_plant_and_the_spec_holds_none_of_it():
    scene = verify_pdc.parse_scenario(catalog_scenario("zerar-pdc-hinf"), eq31_model())
    assert scene.plant.name == "zerar-eq31" and scene.initial_states.shape == (3, 2)
    assert not {"plant", "scenario"} & set(pdc_example_spec())
    default = verify_pdc.parse_scenario({}, eq31_model())       # a custom spec: the T-S model itself
    assert default.plant is None and default.initial_states.tolist() == [[1.0, -1.0]]


def test_a_named_plant_that_does_not_fit_the_model_fails_verification():
    three = {"A": -np.eye(3), "B": [[0.0], [0.0], [1.0]], "C": [[1.0, 0.0, 0.0]], "B1": [[1.0], [0.0], [0.0]],
             "C1": np.eye(3), "D12": [[0.0], [0.0], [1.0]]}
    artifact = solve(lti_spec(three, margin=1e-3))
    assert artifact.status == "optimal"
    outcome = verify_pdc.verify(artifact, {"plant": "zerar-eq31"}, None)
    assert [c.passed for c in outcome.checks] == [False]
    assert "zerar-eq31" in outcome.checks[0].name and "(3, 1, 1)" in outcome.checks[0].value


# --- each inequality written once: numpy sees what the solver constrained ----------------------

@pytest.mark.parametrize("backend", ["cvxpy", "picos"])
@pytest.mark.parametrize("program", ["min-gamma", "centred hinf", "centred decay"])
def test_numpy_evaluation_equals_the_solvers_constraint_matrices(backend, program):
    model = parse_spec(pdc_example_spec()).model
    if program == "min-gamma":
        build, params = ts_pdc.min_gamma_statement(model, "tuan"), {"alpha": 0.1}
    elif program == "centred hinf":
        build, params = ts_pdc.centred_statement(model, "tuan", hinf=True), {"alpha": 0.1, "gamma": 0.5}
    else:
        build, params = ts_pdc.centred_statement(model, "tanaka-wang", hinf=False), {"alpha": 0.5}
    solver = check_backend(SolveOptions(backend), ts_pdc.KIND.backends, ts_pdc.KIND.name)
    prog = lmi.program(backend, build, solver)
    solution = prog.solve(params)
    assert solution.report.status == "optimal" and solution.values is not None
    assert_numpy_equals_solver(prog, build, solution.values, backend, params)
    if program == "min-gamma":
        return      # X may be near singular at the infimum: the congruence below needs X^-1
    # and the re-check's Upsilon (P-form) is the program's (X-form) under diag(P, I, I)
    x = solution.values["X"]
    p = np.linalg.inv(x)
    gains = [solution.values[f"M{j}"] @ p for j in range(2)]
    gamma = params.get("gamma")
    for i in range(2):
        for j in range(2):
            u_x = ts_pdc.upsilon(lmi.NUMPY, model.rules[i], x, solution.values[f"M{j}"], params["alpha"], gamma)
            u_p = ts_pdc.upsilon(lmi.NUMPY, model.rules[i], np.eye(2), gains[j], params["alpha"], gamma, q=p)
            t = np.eye(u_x.shape[0])
            t[:2, :2] = p
            np.testing.assert_allclose(t @ u_x @ t, u_p, rtol=1e-9, atol=1e-9 * np.abs(u_p).max())


def test_hinf_needs_performance_matrices_and_accepts_them_in_common():
    raw = pdc_example_spec()
    for rule in raw["model"]["rules"]:
        for name in ("B1", "C1", "D11", "D12"):
            rule.pop(name)
    with pytest.raises(SpecError) as err:
        parse_spec(raw)
    assert err.value.field == "model.rules[0].B1"
    raw["performance"] = {"B1": [[0], [1]], "C1": [[1, 0]], "D12": [[0]]}
    spec = parse_spec(raw)
    assert spec.model.has("D11") and spec.model.rules[1].B1.tolist() == [[0], [1]]


def test_docs_carry_the_relaxation_table():
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "docs" / "fuzzy-pdc.md").read_text(encoding="utf-8")
    for name, value in EQ31_GAMMA.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
        assert f"{value:.6f}" in row, (name, row)


def test_hinf_with_a_decay_rate_costs_gamma_and_backends_agree(eq31_all):
    gammas = [solve(pdc_example_spec(), {"decay_rate": 0.5}, SolveOptions(b)).to_dict()["certificate"]["gamma"]
              for b in ("cvxpy", "picos")]
    assert gammas[0] == pytest.approx(gammas[1], rel=1e-3)
    assert gammas[0] == pytest.approx(0.348996, rel=1e-4)
    assert gammas[0] > eq31_all["cvxpy"]["certificate"]["gamma"]   # a decay rate is a constraint more


def test_burst_follows_the_worst_input_direction():
    from synth.lti import sigma_max, worst_input_direction
    from verify.ts_pdc import Disturbance, disturbance_signal

    rng = np.random.default_rng(7)
    a = rng.normal(size=(3, 3)) - 3 * np.eye(3)
    b, c, d = rng.normal(size=(3, 2)), rng.normal(size=(2, 3)), np.zeros((2, 2))
    v = worst_input_direction(a, b, c, d, 1.3)
    g = c @ np.linalg.solve(1.3j * np.eye(3) - a, b) + d
    assert np.linalg.norm(g @ v) == pytest.approx(sigma_max(a, b, c, d, 1.3), rel=1e-12)
    w = disturbance_signal(Disturbance("sine", 2.0, 10.0, 1.3), 2, v)
    np.testing.assert_allclose(w(0.7), 2.0 * np.abs(v) * np.sin(1.3 * 0.7 + np.angle(v)))
    assert not np.any(w(10.5))                                   # off after the burst


def test_polya_relaxation_is_certified_no_worse_than_none_and_fails_perturbed(eq31_all):
    """Polya's conditions of degree d are implied by degree 0 (= none, scaled), so gamma_polya <=
    gamma_none up to solver accuracy; the certificate is numpy's, and fails on perturbed gains."""
    art = solve(pdc_example_spec(), {"relaxation": "polya", "polya_degree": 4}, SolveOptions("cvxpy")).to_dict()
    assert art["status"] == "optimal" and all(v < 0 for v in art["certificate"]["margins"].values())
    assert any(name.startswith("Polya4[") for name in art["certificate"]["margins"])
    gamma_none = eq31_all["cvxpy"]["certificate"]["relaxations"]["none"]["gamma"]
    assert art["certificate"]["gamma"] <= gamma_none * (1 + 1e-4)
    spec = ts_pdc.parse_spec(art["spec"])
    assert ts_pdc.check(spec, art["controller"], art["certificate"]).proven
    perturbed = copy.deepcopy(art["controller"])
    perturbed["F"] = [(np.array(k) * 1.5).tolist() for k in perturbed["F"]]
    assert not ts_pdc.check(spec, perturbed, art["certificate"]).proven


def test_hinf_progress_has_a_known_total():
    heard = []
    options = SolveOptions("cvxpy", progress=lambda stage, done, total: heard.append((stage, done, total)))
    ts_pdc.synthesize(ts_pdc.parse_spec(pdc_example_spec()), options)
    design = [(done, total) for stage, done, total in heard if stage.startswith("min gamma")]
    assert design == [(0, 2), (1, 2), (2, 2)]
