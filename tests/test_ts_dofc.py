"""Tests of kind ts-hinf-dofc (Zerar's fuzzy H-infinity DOFC, docs/fuzzy.md).

Reference values: python-control's hinfsyn (slycot SB10AD) on each vertex with r = 1, the
structural bound gamma >= ||W_e||_inf when the controller is fed y, the vertex lower bound, and
backend agreement (cvxpy + Clarabel against PICOS + CVXOPT). Properties: every numpy margin
negative, feasible at gamma_min and not provable just below, a corrupted point and a perturbed
published controller are caught, and the numpy evaluation of the written-once program equals
the solver's own constraint matrices on both routes.
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
import math

import numpy as np
import pytest
from reference import solver_constraint_matrix as native_matrix

from problems import zerar
from problems.catalog import scenario as catalog_scenario, solve
from synth import lmi, ts_dofc
from synth.backends import INACCURATE, OPTIMAL, SolveOptions
from synth.errors import SpecError
from synth.status import certified_status

# cvxpy warns on Clarabel's "almost solved" attempts; the numpy re-check decides, not the warning.
pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate")


@pytest.fixture(scope="module")
def artifacts():
    return {name: solve(f"zerar-ts-{name}", options=SolveOptions("cvxpy")).to_dict() for name in ("case1", "case2")}


@pytest.fixture(scope="module")
def picos_artifacts():
    return {name: solve(f"zerar-ts-{name}", options=SolveOptions("picos")).to_dict() for name in ("case1", "case2")}


def _vertex_spec(raw: dict, rule: ts_dofc.PlantRule, bound: float) -> ts_dofc.DofcSpec:
    one = copy.deepcopy(raw)
    one["model"] = {"premises": [], "rules": [{"A": rule.A.tolist(), "B": rule.B.tolist(), "C": rule.C.tolist()}]}
    one["lyapunov_bound"] = bound
    return ts_dofc.parse_spec(one)


def _hinfsyn_gamma(spec: ts_dofc.DofcSpec) -> float:
    control = pytest.importorskip("control")
    e = ts_dofc.extended_rules(spec)[0]
    plant = control.ss(e.A, np.hstack([e.B1, e.B2]), np.vstack([e.C1, e.C2]),
                       np.block([[e.D11, e.D12], [e.D21, np.zeros((e.C2.shape[0], e.B2.shape[1]))]]))
    _, _, gamma, _ = control.hinfsyn(plant, e.C2.shape[0], e.B2.shape[1])
    return float(gamma)


# --- model, spec ---------------------------------------------------------------------------------

def test_rule_order_matches_eq31_and_the_swap_in_the_paper():
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    # rule 0 is the vertex sin^2 x1 = 1, rule 1 the vertex sin^2 x1 = 0
    assert spec.rules[0].vertex == {"z1": 1.0} and spec.rules[1].vertex == {"z1": 0.0}
    np.testing.assert_allclose(spec.rules[0].A, [[1, 3], [1, 1]])
    np.testing.assert_allclose(spec.rules[0].B, [[2], [1]])
    np.testing.assert_allclose(spec.rules[1].A, [[0, 3], [1, 1]])
    np.testing.assert_allclose(spec.rules[1].B, [[1], [1]])
    # the blended model equals eq. 31 at any state
    for x in ([0.3, -2.0], [2.1, 0.5], [-1.0, 1.0]):
        x = np.array(x)
        np.testing.assert_allclose(spec.ts_model.a(x), zerar.plant_a(x), atol=1e-14)
        np.testing.assert_allclose(spec.ts_model.b(x), zerar.plant_b(x), atol=1e-14)


@pytest.mark.parametrize("mutate, field", [
    (lambda s: s.update(relaxation="tuan"), "relaxation"),
    (lambda s: s.update(controller_input="x"), "controller_input"),
    (lambda s: s.update(gamma_margin_rel=0.0), "gamma_margin_rel"),
    (lambda s: s["weight_e"].update(A=[[0.5]]), "weight_e.A"),
    (lambda s: s["weight_u"].update(B=[[1.0, 2.0]]), "weight_u.B"),
    (lambda s: s["model"]["rules"][1].update(A=[[1.0, 2.0]]), "model.rules[1].A"),
    (lambda s: s["model"]["rules"][0].update(B1=[[1.0], [0.0]]), "model.rules"),
    (lambda s: s.update(colour="red"), "colour"),
    (lambda s: s.pop("weight_u"), "weight_u"),
    (lambda s: s.update(rules=[]), "rules"),
    (lambda s: s.update(weight_u={"A": (-np.eye(14)).tolist(), "B": np.ones((14, 1)).tolist(),
                                  "C": np.ones((1, 14)).tolist(), "D": [[1.0]]}), "model"),   # 17 extended states > 16
    (lambda s: s.update(gamma_backoff_rel=0.01), "gamma_backoff_rel"),
])
def test_bad_specs_name_the_field(mutate, field):
    raw = zerar.case1_spec()
    mutate(raw)
    with pytest.raises(SpecError) as err:
        ts_dofc.parse_spec(raw)
    assert err.value.field.startswith(field)


def test_normalised_spec_reparses_to_the_same_spec(artifacts):
    again = ts_dofc.parse_spec(artifacts["case1"]["spec"])
    assert again.rules[0].membership == "(sin2(x[0]) - 0)/1"
    assert artifacts["case1"]["spec"]["rules"][1]["vertex"] == {"z1": 0.0}


# --- relaxations --------------------------------------------------------------------------------

@pytest.mark.parametrize("relaxation", ["none", "zerar", "permutation"])
def test_each_relaxation_covers_the_triple_sum_with_equal_weights(relaxation):
    """Every (i, j, k) appears exactly once, and within a condition all terms share h_i h_j h_k."""
    for r in (1, 2, 4):
        conditions = ts_dofc.relaxation_conditions(r, relaxation)
        seen = [t for c in conditions for _, t in c.terms]
        assert sorted(seen) == sorted(set(seen)) and len(seen) == r ** 3
        for c in conditions:
            assert {w for w, _ in c.terms} == {1.0}
            assert len({tuple(sorted(t)) for _, t in c.terms}) == 1


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_polya_conditions_rebuild_the_triple_sum(degree):
    """sum_alpha h^alpha total_alpha sum_terms w U_I = (sum h)^d sum_ijk h_i h_j h_k U_ijk on random
    scalars U and memberships (not normalised to the simplex: the identity is homogeneous)."""
    from synth.ts_model import polya_terms
    rng = np.random.default_rng(degree)
    for r in (2, 3):
        u = {t: rng.normal() for t in itertools.product(range(r), repeat=3)}
        h = rng.uniform(0.1, 1.0, r)
        triple = sum(h[i] * h[j] * h[k] * u[i, j, k] for i, j, k in u)
        rebuilt = sum(np.prod(h ** np.array(alpha)) * total * sum(w * u[index] for w, index in terms)
                      for alpha, total, terms in polya_terms(r, 3, degree))
        assert rebuilt == pytest.approx(h.sum() ** degree * triple, rel=1e-12)
        conditions = ts_dofc.relaxation_conditions(r, "polya", degree)
        assert all(c.weight == pytest.approx(1.0) for c in conditions)
        assert len(conditions) == math.comb(r + 2 + degree, r - 1)


def test_printed_theorem_1_pairs_terms_of_different_weights():
    # eq. 29 pairs U_ijj with U_jii, whose weights h_i h_j^2 and h_j h_i^2 differ: the printed
    # conditions do not bound the triple sum (docs/fuzzy.md section 4).
    conditions = ts_dofc.printed_conditions(2)
    pairs = [tuple(t for _, t in c.terms) for c in conditions]
    assert ((1, 0, 0), (0, 1, 1)) in pairs
    assert any(len({tuple(sorted(t)) for t in g}) > 1 for g in pairs)


# --- the reference values -------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["case1", "case2"])
def test_r1_equals_hinfsyn_on_each_vertex(case):
    raw = getattr(zerar, f"{case}_spec")()
    for rule in ts_dofc.parse_spec(raw).rules:
        # The infimum is not attained: gamma_min is the smallest gamma whose LMIs numpy proved
        # (a solver point, or a convex combination of solver points, docs/fuzzy.md section 7),
        # with X, Y <= R I, R = 1e7 here. Measured 1.0e-4 .. 3.0e-4 above hinfsyn's optimum
        # (docs/fuzzy.md section 10); never below it.
        spec = _vertex_spec(raw, rule, 1e7)
        result = ts_dofc.synthesize(spec, SolveOptions("cvxpy"))
        reference = _hinfsyn_gamma(spec)
        assert result.status == OPTIMAL
        assert result.certificate["gamma_min"] >= reference * (1 - 1e-6)   # never below the optimum
        assert result.certificate["gamma_min"] == pytest.approx(reference, rel=1e-3)
        assert result.certificate["gamma_min_from"] in ("solver point", "convex combination of solver points")
        # two programs, Clarabel's settings tried in turn; at R = 1e7 min gamma^2 can fail on all
        # of them (measured on case 1's second vertex): the bisection then decides
        assert (result.certificate["solves"] <= 6
                or result.certificate["gamma_method"] == "bisection on gamma, then centre")


def test_fed_y_the_controller_cannot_beat_the_error_weight():
    raw = zerar.case1_spec()
    raw["controller_input"] = "y"
    result = ts_dofc.synthesize(ts_dofc.parse_spec(raw), SolveOptions("cvxpy"))
    w_e_peak = 0.9   # W_e = 0.45 / (s + 0.5): its H-inf norm is the DC gain
    assert result.certificate["gamma_min"] >= w_e_peak * (1 - 1e-6)
    assert result.certificate["gamma_min"] == pytest.approx(w_e_peak, rel=1e-3)
    assert result.controller["input"] == "y"


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_fuzzy_gamma_is_not_below_the_vertex_optima(artifacts, case):
    raw = getattr(zerar, f"{case}_spec")()
    spec = ts_dofc.parse_spec(raw)
    vertex = [_hinfsyn_gamma(_vertex_spec(raw, rule, 1e5)) for rule in spec.rules]
    cert = artifacts[case]["certificate"]
    assert cert["gamma_min"] >= max(vertex)
    # designed at (1 + margin) x the solver's optimum of min gamma^2; the proven gamma_min lies
    # on the segment from the design point down to that optimum
    assert cert["gamma_method"] == "minimise gamma^2, then centre"
    assert cert["gamma"] == pytest.approx((1 + spec.gamma_margin_rel) * cert["gamma_solver_optimum"], rel=1e-12)
    assert cert["gamma_solver_optimum"] <= cert["gamma_min"] < cert["gamma"]


# --- certificates -------------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["case1", "case2"])
def test_status_optimal_and_every_margin_negative(artifacts, case):
    art = artifacts[case]
    assert art["status"] == "optimal"
    cert = art["certificate"]
    assert cert["margins"] and all(v < 0 for v in cert["margins"].values())
    assert cert["margin"] == max(cert["margins"].values()) < 0
    ctrl = art["controller"]
    assert ctrl["input"] == "e"
    assert np.array(ctrl["Ac"]).shape == (2, 2, 2, 4, 4)
    assert np.array(ctrl["Bc"]).shape == (2, 2, 4, 1)
    assert np.array(ctrl["Cc"]).shape == (2, 2, 1, 4)
    assert np.array(ctrl["Dc"]).shape == (2, 1, 1)
    # the closed loop of the T-S model is Hurwitz at every membership on a grid
    spec = ts_dofc.parse_spec(art["spec"])
    controller = ts_dofc.FuzzyController.from_json(ctrl)
    for w in np.linspace(0, 1, 11):
        a_cl = ts_dofc.closed_loop(ts_dofc.extended_rules(spec), controller, np.array([w, 1 - w]))[0]
        assert np.max(np.linalg.eigvals(a_cl).real) < 0


def test_check_fails_on_a_perturbed_published_controller(artifacts):
    art = artifacts["case1"]
    spec = ts_dofc.parse_spec(art["spec"])
    assert ts_dofc.check(spec, art["controller"], art["certificate"]).proven
    perturbed = copy.deepcopy(art["controller"])
    perturbed["Dc"] = [(np.array(d) + 0.05).tolist() for d in perturbed["Dc"]]   # feedthrough 0.05 off
    proof = ts_dofc.check(spec, perturbed, art["certificate"])
    assert not proof.proven and proof.margin > 0
    low = {**art["certificate"], "gamma": 0.95 * art["certificate"]["gamma_min"]}   # a gamma below the optimum
    assert not ts_dofc.check(spec, art["controller"], low).proven


def _programs(spec, relaxation=None, backend="cvxpy", solver="CLARABEL", compile="affine"):
    lmis = ts_dofc.lmis_of(spec, relaxation)
    return lmis, ts_dofc.Programs(backend, solver, lmis, compile)


@pytest.mark.parametrize("compile", ["affine", "atoms"])
def test_feasible_at_gamma_min_not_provable_just_below(compile):
    """The bisection (the fallback) on either cvxpy program: gamma_min is the level of a point
    numpy passed (it may be a combination of solver points), and at 0.99 gamma_min the solver's
    best point fails."""
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    lmis, programs = _programs(spec, compile=compile)
    search = ts_dofc.search_gamma(programs, lmis, 1e-3, SolveOptions())
    at = search.point
    assert ts_dofc.lmis_hold(lmis, at)
    assert at.eta <= search.gamma_min ** 2 * (1 + 1e-12)
    _, below = programs.centre((0.99 * search.gamma_min) ** 2)
    assert not ts_dofc.lmis_hold(lmis, below)
    assert max(m.value for m in ts_dofc.lmi_margins(lmis, below)) > 0


def test_minimising_gamma_matches_the_bisection_in_two_solves():
    """min gamma^2 then the design point: the proven gamma_min agrees with the bisection's to its
    tolerance (1e-4) and is not worse; the progress has a known total from the start."""
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    heard = []
    options = SolveOptions(progress=lambda stage, done, total: heard.append((stage, done, total)))
    lmis, programs = _programs(spec)
    outcome = ts_dofc.minimise_then_centre(programs, spec, options)
    assert outcome is not None and programs.solves == 2
    assert ts_dofc.lmis_hold(lmis, outcome.point)
    assert {total for _, _, total in heard} == {2} and [done for _, done, _ in heard] == [0, 1, 2]
    lmis, programs = _programs(spec)
    search = ts_dofc.search_gamma(programs, lmis, spec.gamma_rel_tol, SolveOptions())
    assert outcome.gamma_min <= search.gamma_min * (1 + spec.gamma_rel_tol)
    assert outcome.gamma_min == pytest.approx(search.gamma_min, rel=2 * spec.gamma_rel_tol)


def test_bisection_progress_never_raises_its_total():
    spec = ts_dofc.parse_spec(zerar.case2_spec())
    heard = []
    lmis, programs = _programs(spec)
    ts_dofc.search_gamma(programs, lmis, 1e-3, SolveOptions(progress=lambda *a: heard.append(a)))
    bisection = [(done, total) for stage, done, total in heard if stage == "gamma bisection"]
    assert bisection and all(done <= total for done, total in bisection)
    totals = [total for _, total in bisection]
    assert totals == sorted(totals, reverse=True) and bisection[-1][0] == bisection[-1][1]


def test_a_convex_combination_is_proven_from_its_own_numbers():
    """The LMIs are affine in (variables, eta) jointly: between a proven point and an unproven
    one, lower_by_combination returns a point below the proven level that numpy proves itself,
    and nothing when the unproven point lies above."""
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    lmis, programs = _programs(spec)
    _, good = programs.centre(0.75 ** 2)
    _, bad = programs.centre(0.70 ** 2)          # below gamma_min: not provable
    assert ts_dofc.lmis_hold(lmis, good) and not ts_dofc.lmis_hold(lmis, bad)
    matrices = lambda p: list(ts_dofc.lmi_matrices(lmis, p).values())  # noqa: E731
    proven_points = [(good, matrices(good))]
    point = ts_dofc.lower_by_combination(lmis, proven_points, [bad], good.eta)
    assert point is not None and bad.eta < point.eta < good.eta
    assert ts_dofc.lmis_hold(lmis, point)
    mid = ts_dofc.combine_points(good, bad, 0.5)
    np.testing.assert_allclose(sum(matrices(p)[0] for p in (good, bad)) / 2,
                               matrices(mid)[0], rtol=1e-9, atol=1e-9)
    assert ts_dofc.lower_by_combination(lmis, proven_points, [good], good.eta) is None


def test_numpy_recheck_catches_a_point_that_violates_the_lmis():
    """A solver that says 'optimal' on a point violating the LMIs must not be called proven."""
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    lmis, programs = _programs(spec)
    report, point = programs.centre(0.75 ** 2)
    assert ts_dofc.lmis_hold(lmis, point)
    bad = dataclasses.replace(point, Dh=[d + 0.5 for d in point.Dh])   # a wrong controller feedthrough
    worst = max(m.value for m in ts_dofc.lmi_margins(lmis, bad))
    assert worst > 0
    assert certified_status(OPTIMAL, worst < 0) == INACCURATE
    bad_eta = dataclasses.replace(point, eta=0.5 ** 2)                  # a gamma below the optimum
    assert not ts_dofc.lmis_hold(lmis, bad_eta)


def test_inverse_change_of_variables_reproduces_the_lmi():
    """diag(Pi1, I)' BRL(h) diag(Pi1, I) with the recovered controller equals sum hhh Upsilon."""
    spec = ts_dofc.parse_spec(zerar.case2_spec())
    lmis, programs = _programs(spec, "none")
    rules = lmis.rules
    _, point = programs.centre(0.8 ** 2)
    controller, P, pi1 = ts_dofc.recover_controller(rules, point)
    for w in (0.0, 0.3, 1.0):
        h = np.array([w, 1 - w])
        a_cl, b_cl, c_cl, d_cl = ts_dofc.closed_loop(rules, controller, h)
        lhs = pi1.T @ (a_cl.T @ P + P @ a_cl) @ pi1
        ups = sum(h[i] * h[j] * h[k] * ts_dofc.upsilon(lmi.NUMPY, rules, point, i, j, k)
                  for i in range(2) for j in range(2) for k in range(2))
        n2 = pi1.shape[0]
        np.testing.assert_allclose(lhs, ups[:n2, :n2], rtol=1e-6, atol=1e-6 * np.abs(ups[:n2, :n2]).max())


# --- backends, verification -------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["case1", "case2"])
def test_cvxpy_and_picos_certify_the_same_gamma(artifacts, picos_artifacts, case):
    a, b = artifacts[case], picos_artifacts[case]
    assert b["status"] in ("optimal", "feasible")
    assert all(v < 0 for v in b["certificate"]["margins"].values())
    assert b["certificate"]["gamma"] == pytest.approx(a["certificate"]["gamma"], rel=1e-3)
    assert b["solver"]["backend"] == "picos" and b["solver"]["solver"] == "cvxopt"


def test_verify_passes_for_case1_and_case1_stabilises_better(artifacts, tmp_path):
    from verify import verify_artifact
    from verify.ts_dofc import compare_cases
    report = verify_artifact(artifacts["case1"], plots_dir=tmp_path)
    assert report.passed, report.format()
    names = [c.name for c in report.checks]
    assert names[0] == "the scenario's plant zerar-eq31 fits the model"        # the catalog names the plant
    assert any("x(0) = [1, -1] on the plant zerar-eq31" in n for n in names)
    assert any(n.startswith("T-S model = plant zerar-eq31") for n in names)
    assert report.plots and all(p.endswith(".png") for p in report.plots)
    comparison = compare_cases(artifacts["case1"], artifacts["case2"], catalog_scenario("zerar-ts-case1"),
                               plots_dir=tmp_path)
    assert comparison.settling_time_s[0] < comparison.settling_time_s[1]
    assert comparison.control_l2[0] < comparison.control_l2[1]
    assert comparison.plot is not None and comparison.plot.exists()


# --- the program written once: numpy sees what the solver constrained ---------------------------

@pytest.mark.parametrize("backend, compile", [("cvxpy", "affine"), ("cvxpy", "atoms"), ("picos", "atoms")])
def test_numpy_evaluation_equals_the_solvers_constraint_matrices(backend, compile):
    """On every route (the affine maps compiled by cvxpy, synth.lmi's cvxpy route, PICOS) the
    numpy evaluation of the statement at the solver's answer equals the matrix the solver
    constrained, and the re-check's matrices are the same functions without the slack t."""
    spec = ts_dofc.parse_spec(zerar.case1_spec())
    solver = {"cvxpy": "CLARABEL", "picos": "cvxopt"}[backend]
    lmis, programs = _programs(spec, backend=backend, solver=solver, compile=compile)
    eta = 0.75 ** 2
    solution = programs._solve("centre", eta, ts_dofc.solver_attempts(backend, solver)[0])
    assert solution.values is not None and solution.report.status in ("optimal", "inaccurate")
    if programs.affine:
        build, params, program = ts_dofc.statement(lmis, "variable"), None, programs._program("affine")
    else:
        build, params, program = ts_dofc.statement(lmis, "parameter"), {"eta": eta}, programs._program("centre")
    numpy_matrices = lmi.evaluate(build, solution.values, params)
    constraints = program.statement.constraints
    assert [c.name for c in constraints] == list(numpy_matrices)
    assert len(constraints) == len(lmis.conditions) + 3
    for c in constraints:
        native = native_matrix(c, backend)
        scale = max(1.0, float(np.abs(native).max()))
        assert np.allclose(numpy_matrices[c.name], native, rtol=0, atol=1e-9 * scale), c.name
    level = solution.values["eta"] if programs.affine else eta
    point = ts_dofc.declare_point(lmi.NumpyRoute(solution.values), lmis, level)
    t = solution.values["t"]
    recheck = ts_dofc.lmi_matrices(lmis, point)
    for cond in lmis.conditions:
        np.testing.assert_allclose(recheck[cond.name] + t * np.eye(len(recheck[cond.name])), numpy_matrices[cond.name],
                                   rtol=0, atol=1e-9 * max(1.0, np.abs(recheck[cond.name]).max()))


def test_the_catalog_scenario_names_the_plant():
    from verify.ts_dofc import parse_scenario
    model = ts_dofc.parse_spec(zerar.case1_spec()).ts_model
    scene = parse_scenario(catalog_scenario("zerar-ts-case1"), model)
    assert scene.plant is zerar.EQ31 and scene.initial_state.tolist() == [1.0, -1.0]
    assert parse_scenario({}, model).plant is None                  # a custom spec: the exact T-S model
    with pytest.raises(SpecError) as err:
        parse_scenario({"plant": "eq31"}, model)
    assert err.value.field == "scenario.plant"
    with pytest.raises(SpecError) as err:
        parse_scenario({"initial_state": [1.0, 2.0, 3.0]}, model)
    assert err.value.field == "scenario.initial_state"


# --- membership-dependent (fuzzy) Lyapunov function, Polya's relaxation (docs/fuzzy.md section 13) ---

FUZZY_FIELDS = {"relaxation": "polya", "polya_degree": 6, "lyapunov": "fuzzy", "membership_rate_bound": 0.1}
COMMON_CASE1_GAMMA_MIN = 0.70404     # the common-quadratic design of case 1 (zerar relaxation), rounded down


@pytest.fixture(scope="module")
def fuzzy_artifact():
    return solve("zerar-ts-case1", FUZZY_FIELDS, options=SolveOptions("cvxpy")).to_dict()


def test_fuzzy_lyapunov_design_is_certified_clearly_below_the_common_level(fuzzy_artifact):
    art = fuzzy_artifact
    assert art["status"] == "optimal"
    cert = art["certificate"]
    assert cert["margins"] and all(v < 0 for v in cert["margins"].values())
    # numpy's own proof on the published numbers, at every rate vertex hdot = +-phi
    spec = ts_dofc.parse_spec(art["spec"])
    proof = ts_dofc.check(spec, art["controller"], cert)
    assert proof.proven
    assert any("hdot = (+0.1, -0.1)" in name for name in proof.margins)
    assert any("hdot = (-0.1, +0.1)" in name for name in proof.margins)
    assert ts_dofc.REGION_MARGIN in proof.margins
    # measured 0.67442; the vertex optima (hinfsyn) 0.4587 / 0.6238 bound every design from below
    assert cert["gamma_min"] < 0.97 * COMMON_CASE1_GAMMA_MIN
    vertex = [_hinfsyn_gamma(_vertex_spec(zerar.case1_spec(), rule, 1e5)) for rule in spec.rules]
    assert cert["gamma_min"] >= max(vertex)
    region = cert["region"]
    assert region["membership_rate_bound"] == 0.1 and region["level"] > 0
    assert region["disturbance_energy_bound"] == pytest.approx(region["level"] / cert["gamma"] ** 2)
    assert art["controller"]["form"] == "fuzzy-lyapunov"


def test_fuzzy_check_fails_on_a_perturbed_controller_or_region(fuzzy_artifact):
    art = fuzzy_artifact
    spec = ts_dofc.parse_spec(art["spec"])
    perturbed = copy.deepcopy(art["controller"])
    perturbed["Dh"] = [(np.array(d) + 0.05).tolist() for d in perturbed["Dh"]]
    proof = ts_dofc.check(spec, perturbed, art["certificate"])
    assert not proof.proven and proof.margin > 0
    # a region 100 times larger than published: the membership rates there exceed phi
    wide = copy.deepcopy(art["certificate"])
    wide["region"]["level"] *= 100.0
    proof = ts_dofc.check(spec, art["controller"], wide)
    assert not proof.proven
    assert proof.margins[ts_dofc.REGION_MARGIN] > 0
    # the common-Lyapunov form is refused for a fuzzy spec
    with pytest.raises(SpecError):
        ts_dofc.check(spec, {**art["controller"], "form": "common"}, art["certificate"])


def test_fuzzy_design_verifies_on_the_nonlinear_plant_from_inside_its_region(fuzzy_artifact, tmp_path):
    from verify import verify_artifact
    report = verify_artifact(fuzzy_artifact, plots_dir=tmp_path)
    assert report.passed, report.format()
    names = [c.name for c in report.checks]
    assert any("on the plant zerar-eq31" in n and "into the certificate's region" in n for n in names)
    for run in ("regulation", "L2-gain run"):
        assert any(n.startswith(f"{run} stays in the region") for n in names)
        assert any(n.startswith(f"{run} stays where the rate bound holds") for n in names)
    assert report.plots and report.plots[0].endswith("-responses.png")


@pytest.mark.parametrize("fields, field", [
    ({"lyapunov": "fuzzy"}, "membership_rate_bound"),
    ({"membership_rate_bound": 0.1}, "membership_rate_bound"),
    ({"lyapunov": "fuzzy", "membership_rate_bound": -1.0}, "membership_rate_bound"),
    ({"lyapunov": "quartic"}, "lyapunov"),
    ({"relaxation": "polya", "polya_degree": 99}, "polya_degree"),
])
def test_bad_fuzzy_lyapunov_specs_name_the_field(fields, field):
    raw = zerar.case1_spec()
    raw.update(fields)
    with pytest.raises(SpecError) as err:
        ts_dofc.parse_spec(raw)
    assert err.value.field == field


def test_interop_refuses_rule_matrices_of_a_fuzzy_lyapunov_controller(fuzzy_artifact):
    from synth import interop
    with pytest.raises(ValueError, match="FuzzyLyapunovController"):
        interop.ts_dofc_controller(fuzzy_artifact)
