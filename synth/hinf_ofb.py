"""Kind `hinf-output-feedback`: full-order H-infinity dynamic output feedback for any LTI plant.

Plant (the inputs and outputs of python-control's `hinfsyn`: P with ncon controls, nmeas
measurements, the last ones of each):

    xdot = A x + B1 w + B2 u,    z = C1 x + D11 w + D12 u,    y = C2 x + D21 w + D22 u,

controller  xc_dot = Ac xc + Bc y,  u = Cc xc + Dc y  (order n = dim x). docs/hinf-output-feedback.md
has the derivation; in short:

1. Loop shifting. With D22 != 0, design for y~ = y - D22 u = C2 x + D21 w (a plant with D22 = 0)
   and apply K0 to y - D22 u: with E = (I + Dc0 D22)^{-1}, the controller on y is
   Ac = Ac0 - Bc0 D22 E Cc0, Bc = Bc0 (I - D22 E Dc0), Cc = E Cc0, Dc = E Dc0 (well posed when
   I + Dc0 D22 is invertible). The closed loops are identical.
2. The bounded real lemma of the closed loop, after the congruence with Pi1 and the change of
   variables of synth/output_feedback.py, is an LMI U(X, Y, Ah, Bh, Ch, Dh, gamma) < 0 with
   [[Y, I], [I, X]] > 0, affine in gamma jointly (the gamma-scaled lemma): minimise gamma in one
   SDP -> gamma_infimum.
3. The infimum is approached as X, Y become unbounded or I - XY singular, so design at
   gamma = gamma_infimum (1 + gamma_margin_rel) the most interior point: maximise t with
   U <= -t I, [[Y, I], [I, X]] >= t I, X, Y <= R I (R = 10 x the largest eigenvalue of step 2's
   X and Y). Then the inverse change of variables gives (Ac0, Bc0, Cc0, Dc0), and step 1 the
   controller.

No rank or imaginary-axis-zero assumption is needed (those are the Riccati solution's, checked by
`hinfsyn`): only (A, B2) stabilisable and (C2, A) detectable, diagnosed before any solve with the
offending mode named. The check (numpy, on the published numbers): the linearised LMI and the
coupling at the point the published controller defines, and the closed loop's H-infinity norm
(Hamiltonian method, synth.lti) at most gamma.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from synth import lmi
from synth import output_feedback as of
from synth import spec as S
from synth.backends import SolveOptions, SolverReport, check_backend
from synth.errors import SpecError
from synth.kinds import Kind, Synthesis, diagnosed_infeasible
from synth.lmi import Route, Statement, spectral_abscissa
from synth.lti import format_mode, hinf_norm, parse_plant, uncontrollable_modes, unobservable_modes
from synth.proof import Proof, at_most, negative_definite, positive_definite
from synth.spec import to_jsonable
from synth.status import Status

STRICT = 1e-7               # strict LMIs are posed as <= -STRICT I
GAMMA_FLOOR = 1e3 * STRICT  # levels closer to zero than this are not resolved (the -gamma I blocks vs STRICT)
MAX_CHANNELS = 60           # inputs w, u and outputs z, y each
MAX_STATES = 60             # an SDP with (2n + w + z)^2 entries: refuse larger plants at parse time
DEFAULT_GAMMA_MARGIN_REL = 5e-4
WELL_POSED_RCOND = 1e-12    # I + Dc0 D22 must be invertible


@dataclasses.dataclass(frozen=True)
class HinfOutputFeedbackSpec:
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray = dataclasses.field(metadata={"when_omitted": "zero matrix"})
    D12: np.ndarray = dataclasses.field()
    D21: np.ndarray = dataclasses.field()
    D22: np.ndarray = dataclasses.field(metadata={"when_omitted": "zero matrix"})
    gamma: float | None = None
    gamma_margin_rel: float = DEFAULT_GAMMA_MARGIN_REL

    @property
    def plant(self) -> of.GeneralizedPlant:
        """The plant with D22 = 0 that the LMIs are written for (loop shifting, step 1)."""
        return of.GeneralizedPlant(self.A, self.B1, self.B2, self.C1, self.C2, self.D11, self.D12, self.D21)


MATRICES = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")


def parse_spec(raw: dict) -> HinfOutputFeedbackSpec:
    """The nine blocks (D11, D22 zero when omitted), or `plant` {A, B, C, D} with `ncon` and
    `nmeas` as hinfsyn takes them (synth.lti.parse_plant), and the design knobs."""
    m = parse_plant(raw, measured=True, max_states=MAX_STATES, max_channels=MAX_CHANNELS, knobs={"gamma", "gamma_margin_rel"})
    gamma = S.number(raw["gamma"], "gamma", low=0.0, low_open=True) if raw.get("gamma") is not None else None
    margin = S.number(raw.get("gamma_margin_rel", DEFAULT_GAMMA_MARGIN_REL), "gamma_margin_rel",
                      low=0.0, high=0.5, low_open=True)
    return HinfOutputFeedbackSpec(*(m[name] for name in MATRICES), gamma, margin)


# --- diagnoses before solving -----------------------------------------------------------------------

def diagnose(spec: HinfOutputFeedbackSpec) -> str | None:
    """Why no stabilising controller can exist, or None: (A, B2) must be stabilisable and (C2, A)
    detectable (PBH test, synth.lti), whatever gamma."""
    bad = uncontrollable_modes(spec.A, spec.B2)
    if bad:
        return (f"(A, B2) is not stabilisable: the mode at {format_mode(bad[0])} is uncontrollable "
                f"from u, so no controller can stabilise the plant")
    bad = unobservable_modes(spec.A, spec.C2)
    if bad:
        return (f"(C2, A) is not detectable: the mode at {format_mode(bad[0])} is unobservable "
                f"from y, so no controller can stabilise the plant")
    return None


# --- the SDPs, written once ----------------------------------------------------------------------

def statement(spec: HinfOutputFeedbackSpec, gamma_fixed: float | None, bound: float | None):
    """min gamma (gamma_fixed None) or, at gamma_fixed, the most interior point (module docstring)."""
    plant = spec.plant
    n, nu, ny = spec.A.shape[0], spec.B2.shape[1], spec.C2.shape[0]

    def build(r: Route) -> Statement:
        x, y = r.symmetric("X", n), r.symmetric("Y", n)
        ah, bh = r.matrix("Ah", (n, n)), r.matrix("Bh", (n, ny))
        ch, dh = r.matrix("Ch", (nu, n)), r.matrix("Dh", (nu, ny))
        if gamma_fixed is None:
            gamma = r.scalar("gamma")
            u = of.bounded_real_ofb(r, plant, plant.B2, x, y, ah, bh, ch, dh, gamma, gamma)
            return Statement("min", gamma, [
                r.le("bounded real lemma", u, -STRICT * r.eye(u.shape[0])),
                r.ge("[[Y, I], [I, X]] > 0", of.coupling(r, x, y), STRICT * r.eye(2 * n))])
        t = r.scalar("t")
        u = of.bounded_real_ofb(r, plant, plant.B2, x, y, ah, bh, ch, dh, gamma_fixed, gamma_fixed)
        return Statement("max", t, [
            r.le("bounded real lemma", u, -t * r.eye(u.shape[0])),
            r.ge("[[Y, I], [I, X]] > 0", of.coupling(r, x, y), t * r.eye(2 * n)),
            r.le("X <= R I", x, bound * r.eye(n)), r.le("Y <= R I", y, bound * r.eye(n)),
            r.le("t <= 1", t, 1.0)])
    return build


# --- loop shifting (step 1) -------------------------------------------------------------------------

def shift_loop(d22: np.ndarray, ac, bc, cc, dc) -> tuple[np.ndarray, ...]:
    """The controller on y of a controller K0 designed on y - D22 u (module docstring, step 1)."""
    if not np.any(d22):
        return ac, bc, cc, dc
    e = _well_posed_inverse(np.eye(dc.shape[0]) + dc @ d22, "I + Dc0 D22")
    return ac - bc @ d22 @ e @ cc, bc @ (np.eye(d22.shape[0]) - d22 @ e @ dc), e @ cc, e @ dc


def unshift_loop(d22: np.ndarray, ac, bc, cc, dc) -> tuple[np.ndarray, ...]:
    """The inverse of `shift_loop`: K0 of a published controller K (F = (I - Dc D22)^-1)."""
    if not np.any(d22):
        return ac, bc, cc, dc
    f = _well_posed_inverse(np.eye(dc.shape[0]) - dc @ d22, "I - Dc D22")
    return ac + bc @ d22 @ f @ cc, bc @ (np.eye(d22.shape[0]) + d22 @ f @ dc), f @ cc, f @ dc


def _well_posed_inverse(m: np.ndarray, name: str) -> np.ndarray:
    if np.linalg.cond(m) > 1.0 / WELL_POSED_RCOND:
        raise SpecError("controller", f"the loop is not well posed: {name} is singular")
    return np.linalg.inv(m)


def closed_loop(spec: HinfOutputFeedbackSpec, ac, bc, cc, dc) -> tuple[np.ndarray, ...]:
    """The closed loop of the plant (D22 included) with the controller on y."""
    return of.closed_loop(spec.plant, *unshift_loop(spec.D22, ac, bc, cc, dc))


# --- the check on published numbers ------------------------------------------------------------------

def check(spec: HinfOutputFeedbackSpec, controller: dict, certificate: dict) -> Proof:
    """The linearised bounded real lemma and the coupling at the point the published controller
    and X, Y define (they prove the closed loop is stable with L2 gain below gamma), and the
    closed-loop H-infinity norm computed independently at most gamma."""
    ac, bc, cc, dc = (np.array(controller[k], dtype=float) for k in ("Ac", "Bc", "Cc", "Dc"))
    x, y = np.array(certificate["X"], dtype=float), np.array(certificate["Y"], dtype=float)
    gamma = float(certificate["gamma"])
    n = spec.A.shape[0]
    if ac.shape != (n, n) or x.shape != (n, n) or y.shape != (n, n) or np.shape(certificate["M"]) != (n, n):
        raise SpecError("controller.Ac", f"a full-order controller and X, Y of size {n} are expected")
    m = np.array(certificate["M"], dtype=float)
    # N from N M' = I - X Y: exact to rounding by construction, so P = Pi2 Pi1^-1 is symmetric.
    n_factor = np.linalg.solve(m, (np.eye(n) - x @ y).T).T
    plant = spec.plant
    point = dict(zip(("Ah", "Bh", "Ch", "Dh"),
                     of.linearise(plant, plant.B2, x, y, *unshift_loop(spec.D22, ac, bc, cc, dc), m, n_factor)))
    u = of.bounded_real_ofb(lmi.NUMPY, plant, plant.B2, x, y, point["Ah"], point["Bh"], point["Ch"],
                            point["Dh"], gamma, gamma)
    a_cl, b_cl, c_cl, d_cl = closed_loop(spec, ac, bc, cc, dc)
    return Proof.of([negative_definite("bounded real lemma (linearised, published controller)", u),
                     positive_definite("[[Y, I], [I, X]] > 0", of.coupling(lmi.NUMPY, x, y)),
                     at_most("closed-loop H-inf norm <= gamma", hinf_norm(a_cl, b_cl, c_cl, d_cl), gamma)])


# --- synthesize ----------------------------------------------------------------------------------------

# Solver settings tried in turn at the design level until the numpy check proves the recovered
# controller (the objective t only centres the point; the proof is the check, so trying several
# settings cannot make a wrong claim). Clarabel's default equilibration misjudges badly scaled
# plants (docs/hinf-output-feedback.md); CVXOPT through PICOS with its LDL KKT solver.
SETTINGS_ATTEMPTS = {
    "CLARABEL": ({}, {"equilibrate_enable": False},
                 {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}),
    "cvxopt": ({}, {"cvxopt_kktsolver": "ldl"}),
}


def _design(spec: HinfOutputFeedbackSpec, backend: str, solver: str, gamma_design: float, bound: float):
    """The most interior point at gamma_design, the recovered controller and its check; the
    first settings whose controller the check proves, else the last answer."""
    program = lmi.program(backend, statement(spec, gamma_design, bound), solver)
    reports, outcome = [], None
    for settings in SETTINGS_ATTEMPTS.get(solver, ({},)):
        solution = program.solve(**settings)
        reports.append(solution.report)
        if solution.report.status in (Status.INFEASIBLE, Status.ERROR) or solution.values is None:
            outcome = (solution, None, None)
            continue
        v = solution.values
        m, n_factor = of.balanced_factors(v["X"], v["Y"])
        plant = spec.plant
        try:
            controller0 = of.recover(plant, plant.B2, v["X"], v["Y"], v["Ah"], v["Bh"], v["Ch"], v["Dh"],
                                     m, n_factor)
            controller = dict(zip(("Ac", "Bc", "Cc", "Dc"), shift_loop(spec.D22, *controller0)))
        except (np.linalg.LinAlgError, SpecError):
            outcome = (solution, None, None)
            continue
        certificate = {"gamma": gamma_design, "X": v["X"], "Y": v["Y"], "M": m}
        proof = check(spec, to_jsonable(controller), to_jsonable(certificate))
        outcome = (solution, controller, certificate)
        if proof.proven:
            break
    return outcome, reports


def synthesize(spec: HinfOutputFeedbackSpec, options: SolveOptions) -> Synthesis:
    solver = check_backend(options, KIND.backends, KIND.name)
    backend = options.backend or KIND.default_backend
    reason = diagnose(spec)
    if reason is not None:
        return diagnosed_infeasible(backend, solver, reason)
    first_reports, gamma_infimum = [], None
    if spec.gamma is None:
        options.report("minimise gamma", 0, 2)
        program = lmi.program(backend, statement(spec, None, None), solver)
        for settings in SETTINGS_ATTEMPTS.get(solver, ({},)):
            solution = program.solve(**settings)
            first_reports.append(solution.report)
            if solution.report.status in (Status.OPTIMAL, Status.INFEASIBLE) and solution.values is not None:
                break
        if solution.report.status not in (Status.OPTIMAL, Status.INACCURATE) or solution.values is None:
            return Synthesis(solution.report.status, {}, {}, solution.report)
        gamma_infimum = solution.values["gamma"]
        gamma_design = max(gamma_infimum * (1.0 + spec.gamma_margin_rel), gamma_infimum + GAMMA_FLOOR)
        bound = 10.0 * max(1.0, *(float(np.linalg.eigvalsh(solution.values[v])[-1]) for v in ("X", "Y")))
    else:
        gamma_design, bound = spec.gamma, 1e6
    options.report("interior point at design gamma", 1, 2)
    (solution, controller, certificate), reports = _design(spec, backend, solver, gamma_design, bound)
    reports = first_reports + reports
    last = solution.report
    report = SolverReport(backend, last.solver, sum(r.solve_s for r in reports),
                          sum(r.iterations or 0 for r in reports),
                          f"{last.status_raw} ({len(reports)} solves)", last.status)
    if controller is None:
        status = last.status if last.status in (Status.INFEASIBLE, Status.ERROR) else Status.ERROR
        return Synthesis(status, {}, {"gamma": gamma_design}, dataclasses.replace(report, status=status))
    t = solution.values["t"]
    if last.status == Status.OPTIMAL and t <= STRICT:
        report = dataclasses.replace(report, status=Status.INFEASIBLE,
                                     status_raw=f"{report.status_raw}; max interior margin t* = {t:.3g} <= 0")
        return Synthesis(Status.INFEASIBLE, {}, {"gamma": gamma_design, "interior_margin": t}, report)
    a_cl, b_cl, c_cl, d_cl = closed_loop(spec, *(controller[k] for k in ("Ac", "Bc", "Cc", "Dc")))
    certificate.update({"gamma_infimum": gamma_infimum, "interior_margin": t,
                        "closed_loop_hinf_norm": hinf_norm(a_cl, b_cl, c_cl, d_cl),
                        "closed_loop_spectral_abscissa": spectral_abscissa(a_cl)})
    options.report("done", 2, 2)
    controller["law"] = "xc' = Ac xc + Bc y,  u = Cc xc + Dc y"
    return Synthesis(last.status, controller, certificate, report)


KIND = Kind(
    name="hinf-output-feedback",
    summary="full-order H-infinity dynamic output feedback for any LTI plant (LMI, gamma minimised)",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check, spec_type=HinfOutputFeedbackSpec,
)
