"""`zasadzinski-2dof`: reduced-order output feedback by the Riccati inequalities (44)-(45) of
Zasadzinski, Richard, Khelfi, Darouach, "Disturbance attenuation and trajectory tracking via a
reduced-order output feedback controller for robot manipulators".

Reference values: the closed form of the infimum of (44) (gamma -> nu / sqrt(1 - nu^2) when
B1 = B2 = D and C1'D12 = 0, docs/zasadzinski.md), scipy's Riccati-equation solver for the extremal
solutions P1 and P2 the SDPs must return, the paper's constants kappa1 = 8.1, kappa2 = 5.4 and its
(gamma = 2, eps = 0.0009) design point. Properties: both inequalities and the full (22a) re-checked
here in numpy with formulas written independently of synth/robot_ofb.py, cvxpy vs PICOS, the
threshold holding at the certified gamma and failing just below it, the kind's own `check`
failing on a perturbed controller, the numpy evaluation of each SDP (written once) equal to the
solver's own constraint matrix on both routes, closed-loop simulation on the catalog's scenario.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from reference import assert_numpy_equals_solver, solver_constraint_matrix
import scipy.linalg
import scipy.optimize

from problems import catalog, robot2dof
from problems.catalog import load_spec, solve
from synth import cli, lmi, robot_ofb
from synth.artifact import Artifact
from synth.backends import SolveOptions, check_backend
from synth.errors import SpecError
from synth.pipeline import check_artifact, normalise
from synth.status import certified_status
from verify import robot_ofb as verify_robot
from verify import verify_artifact

NU = 0.4


@pytest.fixture(scope="module")
def progress_events():
    return []


@pytest.fixture(scope="module")
def solved(progress_events):
    options = SolveOptions("cvxpy", None, lambda stage, done, total: progress_events.append((stage, done, total)))
    return solve("zasadzinski-2dof", options=options).to_dict()


@pytest.fixture(scope="module")
def solved_picos():
    return solve("zasadzinski-2dof", options=SolveOptions("picos")).to_dict()


def arrays(artifact):
    c, cert, spec = artifact["controller"], artifact["certificate"], artifact["spec"]
    a = {k: np.array(v, dtype=float) for k, v in c.items()}
    a.update({k: np.array(cert[k], dtype=float) for k in ("P1", "P2")})
    a["C1"], a["D12"] = np.array(spec["C1"], dtype=float), float(spec["nu"]) * np.array(spec["D12"], dtype=float)
    return a


def structure(n=2):
    eye, zero = np.eye(n), np.zeros((n, n))
    return np.block([[zero, eye], [zero, zero]]), np.vstack([zero, eye]), np.hstack([eye, zero])


def lhs44(p1, gamma, mu, cert, c1, d12):
    """(44) written out: (A - B2 R^-1 D12'C1)'P1 + P1(.) + (kappa1^2 + mu^2)[0 0; 0 I]
    + C1'(I - D12 R^-1 D12')C1 + P1(gamma^-2 B1B1' + DD' - B2 R^-1 B2')P1, R = D12'D12."""
    a, b, _ = structure()
    r = d12.T @ d12
    at = a - b @ np.linalg.solve(r, d12.T @ c1)
    vel = np.diag([0.0, 0.0, 1.0, 1.0])
    proj = np.eye(c1.shape[0]) - d12 @ np.linalg.solve(r, d12.T)
    w1 = (gamma ** -2 + 1.0) * b @ b.T - b @ np.linalg.solve(r, b.T)
    return at.T @ p1 + p1 @ at + (cert["kappa1"] ** 2 + mu ** 2) * vel + c1.T @ proj @ c1 + p1 @ w1 @ p1


def lhs45(q2, p1, gamma, mu, eps, cert, c1, d12, r1=np.zeros((2, 2)), r2=np.eye(2)):
    """(45) written out with M = [0; R2^-1], A_gamma = A + gamma^-2 B1B1'P1, Psi = R A_gamma M,
    Omega = C2 A_gamma M."""
    a, b, c2 = structure()
    r = d12.T @ d12
    m = np.vstack([np.zeros((2, 2)), np.linalg.inv(r2)])
    a_g = a + gamma ** -2 * b @ b.T @ p1
    psi = np.hstack([r1, r2]) @ a_g @ m
    omega = c2 @ a_g @ m
    coupling = (p1 @ b + c1.T @ d12) @ np.linalg.solve(r, b.T @ p1 + d12.T @ c1)
    kappa_e = cert["kappa"] ** 2 + cert["kappa2"] ** 2 + (cert["kappa1"] * cert["kappa2"] / mu) ** 2
    w2 = m.T @ coupling @ m + kappa_e * m.T @ m - omega.T @ omega / eps
    return q2 @ w2 @ q2 + q2 @ psi.T + psi @ q2 + (gamma ** -2 + 1.0) * r2 @ r2.T


def lhs22a(x, cert):
    """(22a) from the closed loop (15) of the returned controller, P = diag(P1, P2)."""
    a, b, c2 = structure()
    k, m, th = x["K"], x["M"], x["Theta"]
    gamma, mu = cert["gamma"], cert["mu"]
    a_cl = np.block([[a + b @ k, b @ k @ m],
                     [x["N"] @ th + x["L"] @ c2 + x["F"] @ k - th @ a - th @ b @ k, x["N"] + (x["F"] - th @ b) @ k @ m]])
    b_cl = np.vstack([b, -th @ b])
    c_cl = np.hstack([x["C1"] + x["D12"] @ k, x["D12"] @ k @ m])
    p = scipy.linalg.block_diag(x["P1"], x["P2"])
    kappa_e = cert["kappa"] ** 2 + cert["kappa2"] ** 2 + (cert["kappa1"] * cert["kappa2"] / mu) ** 2
    extra = scipy.linalg.block_diag(x["P1"] @ b @ b.T @ x["P1"] + (cert["kappa1"] ** 2 + mu ** 2) * np.diag([0, 0, 1, 1]),
                                    x["P2"] @ th @ b @ b.T @ th.T @ x["P2"] + kappa_e * m.T @ m)
    return a_cl.T @ p + p @ a_cl + c_cl.T @ c_cl + p @ b_cl @ b_cl.T @ p / gamma ** 2 + extra


def max_eig(m):
    return float(np.linalg.eigvalsh(0.5 * (m + m.T))[-1])


# --- the design and its certificate -----------------------------------------------------------------

def test_status_and_gamma_well_below_the_papers(solved):
    cert = solved["certificate"]
    assert solved["status"] == "optimal"
    assert cert["gamma"] < 0.5 < 2.0
    assert cert["gamma_infimum"] < cert["gamma_at_epsilon_min"] < cert["gamma"]
    assert cert["gamma"] == pytest.approx(cert["gamma_at_epsilon_min"] * (1 + cert["gamma_margin_rel"]), rel=1e-12)
    assert cert["margins"]["(44) on P1"] < 0 and cert["margins"]["(45) on Q2 = P2^-1"] < 0
    assert cert["margin"] == max(cert["margins"].values())
    assert set(solved["controller"]) == {"K", "N", "L", "F", "M", "E", "Theta", "phi"}


def test_paper_constants(solved):
    cert = solved["certificate"]
    assert cert["kappa1"] == pytest.approx(8.1, rel=1e-12)
    assert cert["kappa2"] == pytest.approx(5.4, rel=1e-12)
    # (42a) with the estimate's velocity ball (41b): 6 (1.35 + 1.8) instead of the printed 2 * 8.1.
    assert cert["kappa"] == pytest.approx(18.9, rel=1e-12)
    assert cert["mu_opt"] == pytest.approx(math.sqrt(8.1 * 5.4), rel=1e-12)
    assert cert["nu"] == NU and cert["epsilon"] == 9e-4


def test_backends_agree(solved, solved_picos):
    assert solved_picos["status"] == "optimal"
    g_c, g_p = solved["certificate"]["gamma"], solved_picos["certificate"]["gamma"]
    assert abs(g_c - g_p) / g_c < 1e-4
    assert solved_picos["certificate"]["margin"] < 0


def test_infimum_matches_closed_form(solved):
    # B1 = B2 = D, C1'D12 = 0: W1 = (gamma^-2 + 1 - nu^-2) BB', so (44) has a solution iff
    # gamma^-2 < nu^-2 - 1 (the (1,1) block of (44) is >= I otherwise).
    assert solved["certificate"]["gamma_infimum"] == pytest.approx(NU / math.sqrt(1 - NU ** 2), rel=1e-6)


def test_margins_rechecked_independently(solved):
    cert, x = solved["certificate"], arrays(solved)
    assert np.linalg.eigvalsh(x["P1"])[0] > 0 and np.linalg.eigvalsh(x["P2"])[0] > 0
    m44 = max_eig(lhs44(x["P1"], cert["gamma"], cert["mu"], cert, x["C1"], x["D12"]))
    m45 = max_eig(lhs45(np.linalg.inv(x["P2"]), x["P1"], cert["gamma"], cert["mu"], cert["epsilon"], cert,
                        x["C1"], x["D12"]))
    assert m44 < 0 and m45 < 0
    assert m44 == pytest.approx(cert["margins"]["(44) on P1"], rel=1e-6)
    assert m45 == pytest.approx(cert["margins"]["(45) on Q2 = P2^-1"], rel=1e-6)
    # The whole of (22a) from the returned controller matrices, with Q12 = 0 built in (47c-47e).
    q = lhs22a(x, cert)
    assert max_eig(q) < 0
    assert np.abs(q[:4, 4:]).max() < 1e-8 * np.abs(q).max()


def test_gains_follow_47(solved):
    cert, x = solved["certificate"], arrays(solved)
    _, b, c2 = structure()
    k = -np.linalg.solve(x["D12"].T @ x["D12"], b.T @ x["P1"] + x["D12"].T @ x["C1"])
    np.testing.assert_allclose(x["K"], k, rtol=1e-10, atol=1e-12)
    theta_c2 = np.vstack([x["Theta"], c2])
    np.testing.assert_allclose(np.hstack([x["M"], x["E"]]) @ theta_c2, np.eye(4), atol=1e-10)   # (11)
    np.testing.assert_allclose(x["F"], x["Theta"] @ b, atol=1e-12)                              # Z = 0
    assert max(np.linalg.eigvals(x["N"]).real) < 0          # A22 = N is the observer error dynamics


def test_extremal_riccati_solutions_match_scipy(solved):
    """SDP44 returns the least P1 of (44) with its margin (the stabilising Riccati solution), SDP45
    the largest P2 of (45); scipy's ARE solver gives both independently."""
    cert, x, spec = solved["certificate"], arrays(solved), solved["spec"]
    a, b, c2 = structure()
    gamma, mu, delta = cert["gamma"], cert["mu"], spec["lmi_margin"]
    c1, d12 = x["C1"], x["D12"]
    r = d12.T @ d12
    at = a - b @ np.linalg.solve(r, d12.T @ c1)
    w3 = (cert["kappa1"] ** 2 + mu ** 2) * np.diag([0.0, 0, 1, 1]) + c1.T @ c1
    w1 = (gamma ** -2 + 1.0) * b @ b.T - b @ np.linalg.solve(r, b.T)
    # Q1 form: At Q + Q At' + (W1 + delta I) + Q W3 Q = 0, the maximal Q; in P form
    # At'P + P At + W3 + P (W1 + delta I) P = 0 -> scipy with b = I, r = -(W1 + delta I)^-1.
    p1 = scipy.linalg.solve_continuous_are(at, np.eye(4), w3, -np.linalg.inv(w1 + delta * np.eye(4)))
    np.testing.assert_allclose(x["P1"], p1, rtol=1e-5, atol=1e-6 * np.abs(p1).max())
    # (45), Q2 form with the margin: Psi Q + Q Psi' - Q N Q + (gamma^-2 + 1) I = 0, N = -(W2 + delta I).
    q2_sdp = np.linalg.inv(x["P2"])
    w2_plus = lhs45(np.eye(2), x["P1"], gamma, mu, cert["epsilon"], cert, c1, d12)  # = W2 + Psi + Psi' + G
    a_g = a + gamma ** -2 * b @ b.T @ x["P1"]
    psi = np.hstack([np.zeros((2, 2)), np.eye(2)]) @ a_g @ np.vstack([np.zeros((2, 2)), np.eye(2)])
    w2 = w2_plus - psi - psi.T - (gamma ** -2 + 1.0) * np.eye(2)
    q2 = scipy.linalg.solve_continuous_are(psi.T, np.eye(2), (gamma ** -2 + 1.0) * np.eye(2),
                                           np.linalg.inv(-(w2 + delta * np.eye(2))))
    np.testing.assert_allclose(q2_sdp, q2, rtol=1e-5, atol=1e-9)


def test_progress_reported(progress_events):
    stages = {stage for stage, _, _ in progress_events}
    assert {"outer search: Riccati predictor, rounds", "SDP corrector", "design"} <= stages
    assert all(0 <= done <= total for _, done, total in progress_events)


def test_reproducible(solved):
    again = solve("zasadzinski-2dof", options=SolveOptions("cvxpy")).to_dict()
    assert again["certificate"]["gamma"] == solved["certificate"]["gamma"]
    assert again["digest"] == solved["digest"]


def test_gamma_grows_with_the_epsilon_floor(solved):
    """(45) is monotone in eps, so the best eps is the floor: raising the floor costs gamma, and
    past 1/lambda_max(W2 without eps) at gamma -> infinity (about 1.8e-3 here) nothing is feasible."""
    raised = solve("zasadzinski-2dof", {"epsilon_min": 1.5 * 9e-4}, SolveOptions("cvxpy")).to_dict()
    assert raised["status"] == "optimal"
    assert raised["certificate"]["gamma_at_epsilon_min"] > solved["certificate"]["gamma_at_epsilon_min"] * 1.01
    too_high = solve("zasadzinski-2dof", {"epsilon_min": 2 * 9e-4}, SolveOptions("cvxpy")).to_dict()
    assert too_high["status"] == "infeasible"


# --- fixed gamma: the threshold holds at the certified gamma and fails just below -----------------

def _solve_cli(tmp_path, overrides, capsys=None):
    out = tmp_path / "z.json"
    code = cli.main(["solve", "zasadzinski-2dof", "--set", json.dumps(overrides), "--out", str(out)])
    return code, (json.loads(out.read_text()) if out.exists() else None)


def test_fixed_gamma_at_certified_level_is_feasible(solved, tmp_path):
    code, artifact = _solve_cli(tmp_path, {"gamma": solved["certificate"]["gamma"]})
    assert code == 0 and artifact["status"] == "optimal" and artifact["certificate"]["margin"] < 0


@pytest.mark.parametrize("factor", [0.99, 0.8])
def test_gamma_forced_below_achievable_is_infeasible(solved, tmp_path, factor):
    # 0.99: between the infimum over eps and the boundary at eps_min, (45) fails; 0.8: below the
    # infimum, (44) itself fails.
    gamma = solved["certificate"]["gamma_at_epsilon_min"] * factor
    code, artifact = _solve_cli(tmp_path, {"gamma": gamma})
    assert code == 2
    assert artifact["status"] == "infeasible"


def test_papers_design_point(tmp_path):
    """gamma = 2 at the paper's eps read as 0.0009 is feasible; read as 0.009 it is not."""
    code, artifact = _solve_cli(tmp_path, {"gamma": 2.0})
    assert code == 0 and artifact["status"] == "optimal"
    code, artifact = _solve_cli(tmp_path, {"gamma": 2.0, "epsilon_min": 9e-3})
    assert code == 2 and artifact["status"] == "infeasible"


# --- malformed specs ----------------------------------------------------------------------------------

@pytest.mark.parametrize("overrides, field", [
    ({"C1": [[1.0, 0.0, 0.0]]}, "C1"),                                  # wrong shape
    ({"D12": [[1.0, 0.0], [0.0, 1.0]]}, "D12"),                          # rows do not match C1
    ({"nu": float("nan")}, "nu"),                                        # NaN
    ({"R2": [[1.0, 0.0], [0.0, float("inf")]]}, "R2[1][1]"),             # inf inside a matrix
    ({"R2": [[1.0, 2.0], [0.5, 1.0]]}, "R2"),                            # singular
    ({"epsilon_min": -1e-3}, "epsilon_min"),                             # out of range
    ({"gain": 1.0}, "gain"),                                             # unknown field
    ({"n_links": 21}, "n_links"),                                        # size limit
    ({"C1": [[0.0] * 4] * 201}, "C1"),                                   # size limit on the outputs
])
def test_malformed_spec_exit_1_names_field(tmp_path, capsys, overrides, field):
    out = tmp_path / "bad.json"
    code = cli.main(["solve", "zasadzinski-2dof", "--set", json.dumps(overrides), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1
    assert field in err
    assert not out.exists()


def test_missing_field_in_spec_file(tmp_path, capsys):
    spec = load_spec("zasadzinski-2dof")
    del spec["R1"]
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    assert cli.main(["solve", str(path), "--out", str(tmp_path / "o.json")]) == 1
    assert "R1" in capsys.readouterr().err


# --- the margin check can fail ---------------------------------------------------------------------

def test_perturbed_numbers_fail_the_recheck(solved):
    cert, x = solved["certificate"], arrays(solved)
    gamma, mu, eps = cert["gamma"], cert["mu"], cert["epsilon"]
    q2 = np.linalg.inv(x["P2"])
    # P1 is the least solution of (44): shrinking it by 2 % breaks (44).
    assert max_eig(lhs44(0.98 * x["P1"], gamma, mu, cert, x["C1"], x["D12"])) > 0
    # Q2 is the least solution of (45): shrinking it breaks (45).
    assert max_eig(lhs45(0.9 * q2, x["P1"], gamma, mu, eps, cert, x["C1"], x["D12"])) > 0
    # A gamma 2 % below the boundary at eps_min breaks (45) for the same P1, P2.
    assert max_eig(lhs45(q2, x["P1"], cert["gamma_at_epsilon_min"] * 0.98, mu, eps, cert, x["C1"], x["D12"])) > 0
    # A wrong controller breaks (22a): observer gain halved.
    broken = dict(x)
    broken["N"] = x["N"] * 0.5
    assert max_eig(lhs22a(broken, cert)) > 0
    # And the status table turns such a solver "optimal" into "inaccurate".
    assert certified_status("optimal", False) == "inaccurate"


def test_the_kinds_check_fails_on_a_perturbed_controller_and_below_the_certified_gamma(solved):
    """`check` is the only proof: on the published numbers it holds, with (22a) the worst margin;
    a perturbed controller or a gamma below the certified one is not proven."""
    proof = check_artifact(solved)
    assert proof.proven and proof.margins == solved["certificate"]["margins"]
    assert proof.worst() == "(22a) from the controller"
    spec = normalise(solved["spec"]).spec
    cert = solved["certificate"]
    lemma1 = robot_ofb.LEMMA1
    assert -1.0 <= cert["margins"][lemma1] < -0.99          # (11) holds to far below rounding
    for name, factor, failing in (("N", 0.99, "(22a) from the controller"), ("K", 1.01, "(22a) from the controller"),
                                  ("L", 1.01, "(22a) from the controller"), ("E", 1.0 + 1e-6, lemma1)):
        broken = json.loads(json.dumps(solved["controller"]))
        broken[name] = (factor * np.array(broken[name])).tolist()
        perturbed = robot_ofb.check(spec, broken, cert)
        assert not perturbed.proven, name
        assert perturbed.margins[failing] > 0, name
        assert perturbed.margins["(44) on P1"] == cert["margins"]["(44) on P1"]     # (44) reads no controller
    lower = dict(cert, gamma=cert["gamma_at_epsilon_min"] * 0.98)
    below = robot_ofb.check(spec, solved["controller"], lower)
    assert not below.proven and below.margins["(45) on Q2 = P2^-1"] > 0
    tampered = json.loads(json.dumps(solved))
    tampered["controller"]["N"] = (0.5 * np.array(tampered["controller"]["N"])).tolist()
    assert not check_artifact(tampered).proven


# --- each SDP written once: numpy sees what the solver constrained ---------------------------------

@pytest.fixture(scope="module")
def design_data(solved):
    """The data of the four SDPs at the certified design point."""
    spec = normalise(solved["spec"]).spec
    cert = solved["certificate"]
    em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
    a44 = robot_ofb.ari44(em)
    t, sk = cert["gamma"] ** -2, robot_ofb.sk_of(kap, cert["mu"])
    a45 = robot_ofb.ari45(em, a44, kap, cert["mu"], t, np.array(cert["P1"]))
    return spec, a44, a45, t, sk


SDPS = {
    "SDP44": lambda spec, a44, a45, t, sk: (robot_ofb.sdp44(a44, spec.lmi_margin), robot_ofb.params44(t, sk)),
    "SDP44sup": lambda spec, a44, a45, t, sk: (robot_ofb.sdp44_sup(a44), {"sk": sk}),
    "SDP45s": lambda spec, a44, a45, t, sk: (robot_ofb.sdp45_s(spec.n, spec.lmi_margin), robot_ofb.params45_s(a45)),
    "SDP45": lambda spec, a44, a45, t, sk: (robot_ofb.sdp45(spec.n, spec.lmi_margin),
                                            robot_ofb.params45(a45, 1.0 / spec.epsilon_min)),
}


@pytest.mark.parametrize("backend", ["cvxpy", "picos"])
@pytest.mark.parametrize("sdp", sorted(SDPS))
def test_numpy_evaluation_equals_the_solvers_constraint_matrix(design_data, backend, sdp):
    build, params = SDPS[sdp](*design_data)
    solver = check_backend(SolveOptions(backend), robot_ofb.KIND.backends, robot_ofb.KIND.name)
    program = lmi.program(backend, build, solver)
    options = robot_ofb.PICOS_CVXOPT_OPTIONS if backend == "picos" else {}
    solution = program.solve(params, **options)
    assert solution.report.status == "optimal" and solution.values is not None
    numpy_matrices = assert_numpy_equals_solver(program, build, solution.values, backend, params)
    for c in program.statement.constraints:
        scale = max(1.0, float(np.abs(solver_constraint_matrix(c, backend)).max()))
        assert max_eig(numpy_matrices[c.name]) <= 1e-6 * scale, c.name        # and it holds there


def test_the_lmis_are_the_printed_inequalities_after_congruence(solved, design_data):
    """The Schur complement of (LMI-44) at Q1 = P1^-1 is Q1 ((44) + delta P1 P1) Q1, that of
    (LMI-45) at P2 is P2 ((45) + delta Q2 Q2) P2: the SDPs and the proof state the same inequalities."""
    spec, a44, a45, t, sk = design_data
    cert, delta, n = solved["certificate"], spec.lmi_margin, spec.n
    p1, p2 = np.array(cert["P1"]), np.array(cert["P2"])
    q1, q2 = np.linalg.inv(p1), np.linalg.inv(p2)

    def schur(block, k):
        a, b, d = block[:k, :k], block[:k, k:], block[k:, k:]
        return a - b @ np.linalg.solve(d, b.T)

    lmi44 = robot_ofb.lmi44(lmi.NUMPY, a44, q1, t, sk, delta)
    np.testing.assert_allclose(schur(lmi44, 2 * n), q1 @ (a44.lhs(p1, t, sk) + delta * p1 @ p1) @ q1,
                               atol=1e-9 * np.abs(lmi44).max())
    s = 1.0 / spec.epsilon_min
    lmi45 = robot_ofb.lmi45(lmi.NUMPY, a45.w2(s), a45.Psi, a45.g_r2, p2, delta)
    np.testing.assert_allclose(schur(lmi45, n), p2 @ (a45.lhs(q2, s) + delta * q2 @ q2) @ p2,
                               atol=1e-9 * np.abs(lmi45).max())


# --- the arm ----------------------------------------------------------------------------------------

def test_arm_bounds_and_design_bounds():
    arm = robot2dof.arm("pelican")
    own = arm.bounds()
    rng = np.random.default_rng(7)
    qs = rng.uniform(-math.pi, math.pi, size=(2000, 2))
    eig = np.array([np.linalg.eigvalsh(arm.inertia(q)) for q in qs])
    assert own.h1_kg_m2 <= eig[:, 0].min() + 1e-12 and eig[:, 1].max() <= own.h2_kg_m2 + 1e-12
    xs = rng.normal(size=(2000, 2))
    ratios = [np.linalg.norm(arm.coriolis(q, x), 2) / np.linalg.norm(x) for q, x in zip(qs, xs)]
    assert max(ratios) <= own.rho_kg_m2 * (1 + 1e-9)
    assert max(ratios) >= 0.95 * own.rho_kg_m2
    design = robot2dof.design_bounds(arm)
    assert design["h1_kg_m2"] <= own.h1_kg_m2 and design["rho_kg_m2"] >= own.rho_kg_m2
    assert design["rho_kg_m2"] / design["h1_kg_m2"] == pytest.approx(6.0)
    assert own.rho_kg_m2 / own.h1_kg_m2 == pytest.approx(1.84, abs=0.01)


def test_arm_model_properties():
    """(2b) C(q, x) y = C(q, y) x, and Hdot - 2C skew-symmetric (C from Christoffel symbols)."""
    arm = robot2dof.arm("pelican")
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, qdot, x, y = rng.normal(size=(4, 2))
        np.testing.assert_allclose(arm.coriolis(q, x) @ y, arm.coriolis(q, y) @ x, atol=1e-14)
        h = 1e-6
        h_dot = (arm.inertia(q + h * qdot) - arm.inertia(q - h * qdot)) / (2 * h)
        skew = h_dot - 2 * arm.coriolis(q, qdot)
        np.testing.assert_allclose(skew, -skew.T, atol=1e-8)


# --- verification ------------------------------------------------------------------------------------

def test_verification_passes(solved, tmp_path):
    report = verify_artifact(solved, plots_dir=tmp_path)
    failed = [c.to_dict() for c in report.checks if not c.passed]
    assert report.passed, failed
    names = " | ".join(c.name for c in report.checks)
    for needle in ("empirical L2 gain", "stays in D", "velocity estimate converges", "decays"):
        assert needle in names
    gain = next(c for c in report.checks if "empirical L2 gain" in c.name)
    assert 0.5 * solved["certificate"]["gamma"] < gain.value <= solved["certificate"]["gamma"]
    assert len(report.plots) == 2 and all(p.endswith(".png") for p in report.plots)


def test_verification_reads_the_catalogs_scenario(solved):
    """What is simulated is the catalog entry's scenario: the Pelican arm, the pulses sized by the
    budget (A = 6.9 mN m at 80 %), x(0) at V(X(0)) = V_max / 2; another budget scales A by its root."""
    artifact = Artifact.from_dict(solved)
    raw = catalog.scenario("zasadzinski-2dof")
    sc = verify_robot.parse_scenario(raw)
    assert sc.arm is robot2dof.ARMS["pelican"] and sc.arm.table is robot2dof.PELICAN
    ctrl = robot_ofb.Controller.from_dict(artifact.controller)
    cert = verify_robot.Certified.from_artifact(artifact, normalise(solved["spec"]).spec)
    perturbations, initial = verify_robot.cases(sc, ctrl, cert)
    assert perturbations.pulses.amplitude_n_m == pytest.approx(6.9e-3, rel=0.02)
    assert initial.pulses.amplitude_n_m == 0.0
    e0 = verify_robot.initial_estimation_error(ctrl, initial.x0)
    assert cert.lyapunov(initial.x0[None], e0[None])[0] == pytest.approx(0.5 * cert.v_max, rel=1e-12)
    raw["perturbations"]["budget"] = 0.2
    quarter, _ = verify_robot.cases(verify_robot.parse_scenario(raw), ctrl, cert)
    assert quarter.pulses.amplitude_n_m == pytest.approx(0.5 * perturbations.pulses.amplitude_n_m, rel=1e-12)


@pytest.mark.parametrize("path, value, field", [
    (("arm",), "puma", "scenario.arm"),
    (("perturbations", "width_s"), -1.0, "scenario.perturbations.width_s"),
    (("perturbations", "budget"), 1.5, "scenario.perturbations.budget"),
    (("perturbations", "horizon_s"), 5.0, "scenario.perturbations.horizon_s"),     # ends before the pulses do
    (("reference", "omega_rad_s"), [1.0], "scenario.reference.omega_rad_s"),
    (("initial_error", "direction"), [0.0, 0.0, 0.0, 0.0], "scenario.initial_error.direction"),
    (("dt_s",), float("nan"), "scenario.dt_s"),
])
def test_malformed_scenario_names_its_field(solved, path, value, field):
    raw = catalog.scenario("zasadzinski-2dof")
    target = raw
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(SpecError) as err:
        verify_robot.verify(Artifact.from_dict(solved), raw, None)
    assert err.value.field == field


def test_a_custom_spec_is_verified_on_the_default_scenario(solved):
    """A spec that is not a catalog problem gets the scenario of zasadzinski-2dof (documented):
    the same runs, the same measured values."""
    custom = json.loads(json.dumps(solved))
    custom["problem"] = "custom"
    assert catalog.scenario("custom") == {}
    report, reference = verify_artifact(custom), verify_artifact(solved)
    assert report.passed
    assert [(c.name, c.value) for c in report.checks] == [(c.name, c.value) for c in reference.checks]


def test_an_arm_with_other_joints_than_the_spec_has_links_fails_its_check(solved):
    spec = load_spec("zasadzinski-2dof")
    spec.update(n_links=3, C1=np.vstack([np.eye(6), np.zeros((3, 6))]).tolist(),
                D12=np.vstack([np.zeros((6, 3)), np.eye(3)]).tolist(), R1=np.zeros((3, 3)).tolist(),
                R2=np.eye(3).tolist())
    artifact = dataclasses.replace(Artifact.from_dict(solved), spec=spec)
    outcome = verify_robot.verify(artifact, {}, None)
    assert [(c.value, c.bound, c.passed) for c in outcome.checks] == [(2, 3, False)]


def test_verification_catches_a_gamma_the_loop_does_not_meet(solved):
    """The dissipation inequality is checked at every t: a certificate claiming 0.7 gamma fails it."""
    tampered = json.loads(json.dumps(solved))
    tampered["certificate"]["gamma"] *= 0.7
    report = verify_artifact(tampered)
    assert not report.passed
    failed = [c.name for c in report.checks if not c.passed]
    assert any("perturbations: dissipation" in n for n in failed)
    assert any("empirical L2 gain" in n for n in failed)


def test_cli_verify_of_the_picos_artifact(solved_picos, tmp_path, capsys):
    path = tmp_path / "zp.json"
    path.write_text(json.dumps(solved_picos))
    assert cli.main(["verify", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] is True and all(c["passed"] for c in report["checks"])


def _boundary_by_riccati_equations(cert, spec, mu):
    """gamma*(mu) at eps_min without any SDP: P1 from scipy's ARE (with the margin delta), and,
    because every block here is a multiple of I2 and Psi = gamma^-2 (P1)_22 > 0, the least s = 1/eps
    of (LMI-45) is reached at P2 = delta I: s* = lambda(W2t) + delta + 2 delta psi + (gamma^-2 + 1) delta^2."""
    a, b, _ = structure()
    c1 = np.array(spec["C1"], dtype=float)
    d12 = spec["nu"] * np.array(spec["D12"], dtype=float)
    r = d12.T @ d12
    delta, eps = spec["lmi_margin"], spec["epsilon_min"]
    w3 = (cert["kappa1"] ** 2 + mu ** 2) * np.diag([0.0, 0, 1, 1]) + c1.T @ c1
    kappa_e = cert["kappa"] ** 2 + cert["kappa2"] ** 2 + (cert["kappa1"] * cert["kappa2"] / mu) ** 2

    def excess(gamma):
        t = gamma ** -2
        w1 = (t + 1.0) * b @ b.T - b @ np.linalg.solve(r, b.T)
        p1 = scipy.linalg.solve_continuous_are(a, np.eye(4), w3, -np.linalg.inv(w1 + delta * np.eye(4)))
        p22 = p1[2, 2]
        w2t = p22 ** 2 / spec["nu"] ** 2 + kappa_e          # M'(P1B2)Rn^-1(B2'P1)M + kappa_e, per link
        s_star = w2t + delta + 2 * delta * t * p22 + (t + 1.0) * delta ** 2
        return math.log(s_star * eps)

    return scipy.optimize.brentq(excess, 0.44, 2.0, xtol=1e-14, rtol=1e-12)


def test_search_result_against_riccati_equations(solved):
    cert, spec = solved["certificate"], solved["spec"]
    mu = cert["mu"]
    reference = _boundary_by_riccati_equations(cert, spec, mu)
    assert cert["gamma_at_epsilon_min"] == pytest.approx(reference, rel=1e-7)
    # ... and the searched mu is a minimiser of gamma*(mu).
    for factor in (0.9, 1.1):
        assert _boundary_by_riccati_equations(cert, spec, mu * factor) > reference


# --- the Riccati-equation predictor: what the SDPs return, without an SDP ---------------------------

def _parsed(overrides=None):
    raw = load_spec("zasadzinski-2dof")
    raw.update(overrides or {})
    return robot_ofb.parse_spec(raw)


def _sdps(spec, backend="cvxpy"):
    em = robot_ofb.error_model(spec)
    solver = check_backend(SolveOptions(backend), robot_ofb.KIND.backends, robot_ofb.KIND.name)
    return robot_ofb.InnerSdps(robot_ofb.ari44(em), spec.n, spec.lmi_margin, backend, solver)


def test_the_search_makes_five_sdp_solves(solved, solved_picos):
    """SDP44sup (the infimum), one SDP44 + SDP45s confirming the predicted boundary, SDP44 + SDP45 for
    the design: the corrector agreed on its first step (the predictor is exact for this problem)."""
    assert solved["certificate"]["sdp_solves"] == 5
    assert solved_picos["certificate"]["sdp_solves"] == 5
    assert solved["certificate"]["predictor_evaluations"] > 20          # the search itself ran in numpy


def test_riccati44_is_the_least_solution_sdp44_returns(solved):
    spec, cert = normalise(solved["spec"]).spec, solved["certificate"]
    em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
    a44 = robot_ofb.ari44(em)
    t, sk = cert["gamma"] ** -2, robot_ofb.sk_of(kap, cert["mu"])
    p1 = robot_ofb.riccati44(a44, t, sk, spec.lmi_margin)
    np.testing.assert_allclose(p1, np.array(cert["P1"]), rtol=1e-6, atol=1e-7)     # the SDP's answer
    reference = scipy.linalg.solve_continuous_are(a44.a_tilde, np.eye(4), a44.w3(sk),
                                                  -np.linalg.inv(t * a44.b1b1 + a44.w1_0 + spec.lmi_margin * np.eye(4)))
    np.testing.assert_allclose(p1, reference, rtol=1e-10, atol=1e-10)            # scipy's ARE solver
    # at the infimum (44) has no solution with its margin, and the Hamiltonian says so
    assert robot_ofb.riccati44(a44, cert["gamma_infimum"] ** -2, sk, spec.lmi_margin) is None


def test_the_ray_gives_sdp45s_here_and_an_upper_bound_elsewhere(solved):
    """On the catalog problem every block of (45) is a multiple of I, so SDP45s's optimum lies on
    the ray P2 = y (R2 R2')^-1 (docs): the ray's least 1/eps equals the SDP's. With a per-link
    weighting in C1 and a non-scalar R2 it does not, and the ray is then a sound upper bound."""
    for overrides, exact in (({}, True),
                             ({"C1": np.vstack([np.diag([1.0, 4.0, 1.0, 0.3]), np.zeros((2, 4))]).tolist(),
                               "R2": [[1.0, 0.3], [0.0, 2.0]], "delta_e_rad_s": 0.9}, False)):
        spec = _parsed(overrides)
        em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
        a44 = robot_ofb.ari44(em)
        gamma, mu = 0.5, 4.0
        p1 = robot_ofb.riccati44(a44, gamma ** -2, robot_ofb.sk_of(kap, mu), spec.lmi_margin)
        a45 = robot_ofb.ari45(em, a44, kap, mu, gamma ** -2, p1)
        s_ray, y = robot_ofb.ray45(a45, em, spec.lmi_margin).least_s()
        report, s_sdp = _sdps(spec).s_of_45(a45)
        assert report.status == "optimal"
        if exact:
            assert s_ray == pytest.approx(s_sdp, rel=1e-7)
        else:
            assert s_sdp <= s_ray * (1 + 1e-8) and s_sdp < s_ray * (1 - 1e-6)
        # the ray's point is a solution of (LMI-45) at that s: the inequality written once says so
        pi = np.linalg.inv(em.R2 @ em.R2.T)
        matrix = robot_ofb.lmi45(lmi.NUMPY, a45.w2(s_ray * (1 + 1e-9)), a45.Psi, a45.g_r2, y * pi, spec.lmi_margin)
        assert max_eig(matrix) <= 1e-9 * np.abs(matrix).max()


def test_gamma_star_of_mu_is_unimodal_on_a_fine_grid():
    """gamma*(mu) has one local minimum on the admissible interval (docs: quasi-convex by the closed
    form of the delta -> 0 problem), and the searched mu is its minimiser."""
    spec = _parsed()
    em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
    pred = robot_ofb.Predictor(spec, em, robot_ofb.ari44(em), kap, NU / math.sqrt(1 - NU ** 2))
    mus = np.exp(np.linspace(math.log(1.8), math.log(23.0), 120))
    roots = np.array([pred.boundary(m) for m in mus])
    interior = (roots[1:-1] < roots[:-2]) & (roots[1:-1] < roots[2:])
    assert interior.sum() == 1
    slope_changes = np.diff(np.sign(np.diff(roots)))
    assert np.count_nonzero(slope_changes) == 1
    # outside the admissible interval (45) cannot hold at eps_min for any gamma
    assert pred.boundary(1.6) is None and pred.boundary(25.0) is None
    found = robot_ofb._predicted_boundary(spec, pred, lambda *_: None)
    i = int(np.argmin(roots))
    assert mus[i - 1] < found[1] < mus[i + 1] and found[0] <= roots.min()


def test_closed_form_optimum_without_margin():
    """With delta -> 0 the catalog problem has a closed form (docs): p22^2 = r (1 + kappa1^2 + mu^2 +
    2 sqrt r), r = 1 / (nu^-2 - 1 - gamma^-2), s* = p22^2 / nu^2 + kappa_e, so the best mu is
    sqrt(nu kappa1 kappa2) r^(-1/4) and sqrt(r) solves a cubic."""
    spec = _parsed({"lmi_margin": 1e-10})
    em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
    pred = robot_ofb.Predictor(spec, em, robot_ofb.ari44(em), kap, NU / math.sqrt(1 - NU ** 2))
    gamma, mu = robot_ofb._predicted_boundary(spec, pred, lambda *_: None)
    k1, k2, k = kap.kappa1, kap.kappa2, kap.kappa
    cubic = [2 / NU ** 2, (1 + k1 ** 2) / NU ** 2, 2 * k1 * k2 / NU, k ** 2 + k2 ** 2 - 1 / spec.epsilon_min]
    root = max(x.real for x in np.roots(cubic) if abs(x.imag) < 1e-12)
    r = root ** 2
    assert gamma == pytest.approx((NU ** -2 - 1 - 1 / r) ** -0.5, rel=1e-7)
    assert mu == pytest.approx(math.sqrt(NU * k1 * k2) * r ** -0.25, rel=1e-5)


def test_an_observer_weight_that_relaxes_45_is_not_read_as_infeasible():
    """R1 = -100 I gives (45) room of its own (Psi - 100 I): the least 1/eps can be small or negative,
    which the search used to read as 'no solution' (and designed at gamma = 1000)."""
    artifact = solve("zasadzinski-2dof", {"R1": [[-100.0, 0.0], [0.0, -100.0]]}, SolveOptions("cvxpy")).to_dict()
    cert = artifact["certificate"]
    assert artifact["status"] == "optimal" and cert["margin"] < 0
    assert cert["gamma_infimum"] < cert["gamma_at_epsilon_min"] < 0.47
    np.testing.assert_allclose(cert["R1"], -100.0 * np.eye(2))


# --- which weights are free -------------------------------------------------------------------------

def test_z_leaves_the_closed_loop_and_the_certificate_unchanged(solved):
    """F = Theta B2 + Z, N = Theta A_g M - Z K M, L = Theta A_g E - Z K E (47c-e): the closed loop (15)
    and hence (22a) do not depend on Z (docs, "Which weights are free")."""
    spec, cert = normalise(solved["spec"]).spec, solved["certificate"]
    em = robot_ofb.error_model(spec)
    ctrl = robot_ofb.Controller.from_dict(solved["controller"])
    z = np.random.default_rng(5).normal(scale=50.0, size=(2, 2))
    with_z = dataclasses.replace(ctrl, F=ctrl.F + z, N=ctrl.N - z @ ctrl.K @ ctrl.M, L=ctrl.L - z @ ctrl.K @ ctrl.E)
    a, b = robot_ofb.closed_loop(em, ctrl), robot_ofb.closed_loop(em, with_z)
    np.testing.assert_allclose(b.A, a.A, atol=1e-9 * np.abs(a.A).max())
    proof = robot_ofb.check(spec, with_z.to_dict(), cert)
    assert proof.proven
    assert proof.margins["(22a) from the controller"] == pytest.approx(cert["margins"]["(22a) from the controller"],
                                                                      rel=1e-6)


def test_r2_scales_the_domain_not_gamma(solved):
    """R2 = r I with delta_e scaled by r keeps the physical domain |qhat_dot - qdot| <= delta_e / r and
    kappa; only the margin delta of (LMI-45) scales (by r^2), so gamma*(mu) moves by ~1e-5. With
    delta_e kept, R2 = 2 I halves the velocity-estimate ball: kappa falls, so does gamma, and V_max."""
    same = solve("zasadzinski-2dof", {"R2": [[2.0, 0.0], [0.0, 2.0]], "delta_e_rad_s": 0.9},
                 SolveOptions("cvxpy")).to_dict()["certificate"]
    base = solved["certificate"]
    assert same["kappa"] == pytest.approx(base["kappa"], rel=1e-12)
    assert same["gamma_at_epsilon_min"] == pytest.approx(base["gamma_at_epsilon_min"], rel=1e-4)
    assert same["V_max"] == pytest.approx(base["V_max"], rel=1e-2)          # P2 moves with the margin
    smaller = solve("zasadzinski-2dof", {"R2": [[2.0, 0.0], [0.0, 2.0]]}, SolveOptions("cvxpy")).to_dict()["certificate"]
    assert smaller["kappa"] < base["kappa"]
    assert smaller["gamma_at_epsilon_min"] < base["gamma_at_epsilon_min"] * 0.995
    assert smaller["V_max"] < 0.5 * base["V_max"]


# --- the weights search and the tuned catalog problem ----------------------------------------------

@pytest.fixture(scope="module")
def solved_tuned():
    return solve("zasadzinski-2dof-tuned", options=SolveOptions("cvxpy")).to_dict()


def test_tuned_design_within_five_percent_of_the_floor(solved_tuned, solved):
    cert, spec = solved_tuned["certificate"], solved_tuned["spec"]
    assert solved_tuned["status"] == "optimal" and cert["margin"] < 0
    assert spec["search"] == "weights" and spec["bandwidth_max_rad_s"] == 150.0
    floor = NU / math.sqrt(1 - NU ** 2)
    assert cert["gamma"] / floor - 1 == pytest.approx(0.0259, abs=5e-4)             # docs table
    assert cert["gamma"] < 1.05 * floor < solved["certificate"]["gamma"]
    # the closed loop no faster than the bound, and the whole observer gain in R1 (phi = 0)
    assert cert["bandwidth_rad_s"] <= 150.0
    assert cert["margins"][robot_ofb.BANDWIDTH] == pytest.approx(cert["bandwidth_rad_s"] - 150.0)
    assert cert["epsilon"] is None and cert["epsilon_inverse"] == 0.0
    np.testing.assert_array_equal(solved_tuned["controller"]["phi"], np.zeros((2, 2)))
    np.testing.assert_allclose(cert["R1"], -cert["observer_gain_extra"] * np.eye(2))
    # same meaning as zasadzinski-2dof: the performance output and the design bounds are the catalog's
    base = solved["spec"]
    for field in ("C1", "D12", "nu", "h1_kg_m2", "rho_kg_m2", "v_max_rad_s", "delta_v_rad_s", "delta_e_rad_s", "R2"):
        assert spec[field] == base[field], field
    # better conditioned than the paper's structure on every count but ||K||
    paper = solved["certificate"]
    assert cert["bandwidth_rad_s"] < paper["bandwidth_rad_s"] / 5
    assert cert["conditioning"]["L_norm"] < paper["conditioning"]["L_norm"] / 20
    assert cert["conditioning"]["observer_gain_norm"] < paper["conditioning"]["observer_gain_norm"] / 3
    assert cert["conditioning"]["P1"] < 2.5 and cert["conditioning"]["P2"] < 1.0001
    assert cert["V_max"] > 10 * paper["V_max"]


def test_tuned_check_fails_when_perturbed_or_over_its_bound(solved_tuned):
    spec, cert = normalise(solved_tuned["spec"]).spec, solved_tuned["certificate"]
    assert check_artifact(solved_tuned).proven
    for name, factor in (("K", 1.02), ("N", 0.98), ("Theta", 1.0 + 1e-6)):
        broken = json.loads(json.dumps(solved_tuned["controller"]))
        broken[name] = (factor * np.array(broken[name])).tolist()
        assert not robot_ofb.check(spec, broken, cert).proven, name
    tighter = dataclasses.replace(spec, bandwidth_max_rad_s=0.99 * cert["bandwidth_rad_s"])
    proof = robot_ofb.check(tighter, solved_tuned["controller"], cert)
    assert not proof.proven and proof.worst() == robot_ofb.BANDWIDTH
    # (45) is checked at the design's R1: read at the spec's R1 = 0 it fails (phi = 0 has no room)
    at_spec_r1 = {k: v for k, v in cert.items() if k != "R1"}
    assert robot_ofb.check(spec, solved_tuned["controller"], at_spec_r1).margins["(45) on Q2 = P2^-1"] > 0


def test_tuned_backends_agree(solved_tuned):
    picos = solve("zasadzinski-2dof-tuned", options=SolveOptions("picos")).to_dict()
    assert picos["status"] == "optimal"
    assert picos["certificate"]["gamma"] == pytest.approx(solved_tuned["certificate"]["gamma"], rel=1e-8)
    assert picos["certificate"]["sdp_solves"] == solved_tuned["certificate"]["sdp_solves"] == 3


def test_weights_search_trades_bandwidth_for_gamma(solved_tuned):
    slower = solve("zasadzinski-2dof", {"search": "weights", "bandwidth_max_rad_s": 100.0},
                   SolveOptions("cvxpy")).to_dict()["certificate"]
    assert slower["bandwidth_rad_s"] <= 100.0
    assert slower["gamma"] > solved_tuned["certificate"]["gamma"] * 1.03
    assert slower["conditioning"]["K_norm"] < solved_tuned["certificate"]["conditioning"]["K_norm"]


def test_weights_search_at_a_fixed_gamma_and_an_impossible_bound(tmp_path, capsys):
    fixed = solve("zasadzinski-2dof", {"search": "weights", "gamma": 0.45}, SolveOptions("cvxpy")).to_dict()
    assert fixed["status"] == "optimal" and fixed["certificate"]["gamma"] == 0.45
    assert fixed["certificate"]["bandwidth_rad_s"] < 150.0          # the mu of the slowest loop at 0.45
    code, artifact = _solve_cli(tmp_path, {"search": "weights", "bandwidth_max_rad_s": 20.0})
    assert code == 2 and artifact["status"] == "infeasible"
    assert "bandwidth_max_rad_s" in artifact["solver"]["status_raw"]


@pytest.mark.parametrize("overrides, field", [
    ({"search": "global"}, "search"),
    ({"search": "weights"}, "bandwidth_max_rad_s"),
    ({"search": "weights", "bandwidth_max_rad_s": -5.0}, "bandwidth_max_rad_s"),
])
def test_malformed_search_fields_name_the_field(tmp_path, capsys, overrides, field):
    out = tmp_path / "bad.json"
    code = cli.main(["solve", "zasadzinski-2dof", "--set", json.dumps(overrides), "--out", str(out)])
    assert code == 1 and field in capsys.readouterr().err and not out.exists()


def test_tuned_verification_passes(solved_tuned):
    """The tuned design on the nonlinear arm, the catalog's scenario (the same as zasadzinski-2dof's)."""
    report = verify_artifact(solved_tuned)
    assert report.passed, [c.to_dict() for c in report.checks if not c.passed]
    gain = next(c for c in report.checks if "empirical L2 gain" in c.name)
    assert gain.value <= solved_tuned["certificate"]["gamma"]


def test_the_observer_weight_shifts_psi_by_a_times_identity():
    """R1 -> R1 - a R2 changes (45) only through Psi = R A_g M, by -a I (the top block of A_g M is
    R2^-1), for any R1 and R2: what the weights search uses when it moves a."""
    spec = _parsed({"R1": [[1.0, 2.0], [3.0, 4.0]], "R2": [[1.0, 0.3], [0.0, 2.0]], "delta_e_rad_s": 0.9})
    em, kap = robot_ofb.error_model(spec), robot_ofb.lipschitz_bounds(spec)
    a44 = robot_ofb.ari44(em)
    p1 = robot_ofb.riccati44(a44, 0.25, robot_ofb.sk_of(kap, 4.0), spec.lmi_margin)
    before = robot_ofb.ari45(em, a44, kap, 4.0, 0.25, p1)
    after = robot_ofb.ari45(robot_ofb.with_observer_gain(em, 7.0), a44, kap, 4.0, 0.25, p1)
    np.testing.assert_allclose(after.Psi, before.Psi - 7.0 * np.eye(2), atol=1e-13)
    np.testing.assert_array_equal(after.w2_tilde, before.w2_tilde)
    np.testing.assert_array_equal(after.Omega, before.Omega)


def test_tuned_p2_is_inside_45_not_on_its_margin(solved_tuned):
    """phi = 0, so P2 only proves (45): SDP45 is posed at half the design's room (s = s_least / 2 < 0),
    and (45) at eps = infinity then holds with a margin far beyond delta lambda_min(Q2)^2 ~ 1.7e-6."""
    margins = solved_tuned["certificate"]["margins"]
    assert margins["(45) on Q2 = P2^-1"] < -1e-2
    assert margins["(22a) from the controller"] < -1e-2
    assert solved_tuned["certificate"]["margin"] == margins[robot_ofb.BANDWIDTH]
