"""Kind `hinf-state-feedback`: H-infinity state feedback by the bounded-real-lemma Riccati inequality.

Plant (any LTI plant a user supplies; docs/riccati.md has the derivation):

    xdot = A x + B1 w + B2 u,     z = C1 x + D11 w + D12 u,     u = K x.

Bounded real lemma: the closed loop (A + B2 K, B1, C1 + D12 K, D11) is internally stable with
||T_wz||_inf < gamma iff there is P > 0 with the Riccati inequality

    (A+B2K)'P + P(A+B2K) + (P B1 + Ccl'D11)(gamma^2 I - D11'D11)^{-1}(B1'P + D11'Ccl) + Ccl'Ccl < 0,

equivalently (Schur complement, scaled by gamma) the LMI in P:

    [[Acl'P + P Acl,  P B1,    Ccl'  ],
     [B1'P,           -gamma I, D11' ],                               (BRL-P)
     [Ccl,            D11,     -gamma I]] < 0.

It is bilinear in (P, K). The congruence diag(X, I, I) with X = P^{-1} and the change of
variables Y = K X make it linear in (X, Y, gamma):

    [[A X + X A' + B2 Y + Y'B2',  B1,       (C1 X + D12 Y)'],
     [B1',                        -gamma I,  D11'          ],         (BRL-X)
     [C1 X + D12 Y,               D11,       -gamma I      ]] < 0,   X > 0.

Before any solve the plant is diagnosed: (A, B2) must be stabilisable (PBH test, the offending
mode named) and D12 of full column rank unless a gain bound is given (with D12 rank deficient the
control is free in z, the infimum is approached with unbounded gain). Either failure is an
`infeasible` verdict with the reason.

Optional gain bound ||K||_2 <= kappa (`gain_bound`): with X >= s I and [[kappa^2 s X, Y'], [Y, I]]
>= 0, Y'Y <= kappa^2 s X <= kappa^2 X^2, i.e. K'K = X^-1 Y'Y X^-1 <= kappa^2 I (sufficient, not
necessary); gamma is minimised over the scale s by a bounded scalar search (docs/riccati.md).

Design: (1) minimise gamma subject to (BRL-X) -> gamma_infimum; the infimum is approached as X
becomes singular, so (2) fix gamma = gamma_infimum (1 + gamma_margin_rel) and find the most
interior (X, Y) at that level (maximise t with (BRL-X) <= -t I, t I <= X <= x_max I);
K = Y X^{-1}, P = X^{-1}. (BRL-P) is then re-checked in numpy on the returned K, P, gamma, and
the closed-loop H-infinity norm is computed independently (synth.lti.hinf_norm).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize

from synth import lmi
from synth import spec as S
from synth.backends import SolveOptions, SolverReport, check_backend
from synth.errors import SpecError
from synth.kinds import Kind, Synthesis, diagnosed_infeasible
from synth.lmi import NUMPY, Route, Statement, bounded_real, spectral_abscissa
from synth.lti import format_mode, hinf_norm, parse_plant, uncontrollable_modes
from synth.proof import Proof, at_most, negative_definite, positive_definite
from synth.status import Status

STRICT = 1e-7           # strict LMIs are posed as <= -STRICT I (scaled by the data)
# Size limits, checked at parse time: the SDP has n(n+1)/2 + n m unknowns and an LMI of size
# n + w + z, and Clarabel's memory grows about as n^4 (measured: 60 states 1.1 GB resident; 100 and
# 150 states over 4 GiB, an allocation failing there). The service also bounds each solver
# process's memory; these limits refuse the spec before anything is solved.
MAX_STATES = 80
MAX_CHANNELS = 80       # columns of B1 and B2, rows of C1, each
GAIN_WARNING = 1e3      # ||K||_2 above this is reported as impractical (docs/riccati.md)
SCALE_SEARCH_LOG10 = 6.0    # the gain bound's scale s is searched on [1e-6, 1e6] x ||X_opt||


@dataclasses.dataclass(frozen=True)
class HinfStateFeedbackSpec:
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D12: np.ndarray
    D11: np.ndarray = dataclasses.field(metadata={"when_omitted": "zero matrix"})
    gamma: float | None = None          # fixed level: feasibility only (no minimisation)
    gamma_margin_rel: float = 5e-4      # design this far above the infimum (docs/riccati.md: gain vs margin)
    gain_bound: float | None = S.added_field(None)   # ||K||_2 <= gain_bound (optional)

    @property
    def n(self) -> int:
        return self.A.shape[0]


def parse_spec(raw: dict) -> HinfStateFeedbackSpec:
    """The blocks A, B1, B2, C1, D12 (D11 zero when omitted) or python-control's `plant` with
    `ncon` (synth.lti.parse_plant), and the design knobs."""
    m = parse_plant(raw, measured=False, max_states=MAX_STATES, max_channels=MAX_CHANNELS,
                    knobs={"gamma", "gamma_margin_rel", "gain_bound"})
    gamma = S.number(raw["gamma"], "gamma", low=0.0, low_open=True) if raw.get("gamma") is not None else None
    margin = S.number(raw.get("gamma_margin_rel", 5e-4), "gamma_margin_rel", low=0.0, high=0.1)
    if gamma is not None and gamma <= np.linalg.norm(m["D11"], 2):
        raise SpecError("gamma", f"must exceed ||D11|| = {np.linalg.norm(m['D11'], 2):.6g}")
    gain_bound = (S.number(raw["gain_bound"], "gain_bound", low=0.0, low_open=True)
                  if raw.get("gain_bound") is not None else None)
    return HinfStateFeedbackSpec(m["A"], m["B1"], m["B2"], m["C1"], m["D12"], m["D11"], gamma, margin, gain_bound)


def diagnose(spec: HinfStateFeedbackSpec) -> str | None:
    """Why the design cannot succeed, before any solve (module docstring), or None."""
    bad = uncontrollable_modes(spec.A, spec.B2)
    if bad:
        return (f"(A, B2) is not stabilisable: the mode at {format_mode(bad[0])} is uncontrollable "
                f"from u, so no state feedback can stabilise the plant")
    rank = np.linalg.matrix_rank(spec.D12)
    if spec.gain_bound is None and rank < spec.D12.shape[1]:
        return (f"D12 must have full column rank (rank {rank} < {spec.D12.shape[1]} inputs): the control "
                f"is not penalised in z, so gamma can be lowered only by unbounded gain; weight u in "
                f"C1/D12 or give gain_bound")
    return None


# --- the inequalities, written once ---------------------------------------------------------------

def brl_x(r: Route, spec: HinfStateFeedbackSpec, x, y, gamma):
    """(BRL-X): the bounded real lemma after the congruence diag(X, I, I), X = P^{-1}, Y = K X."""
    return bounded_real(r, r.he(r.mm(spec.A, x) + r.mm(spec.B2, y)), spec.B1,
                        r.mm(spec.C1, x) + r.mm(spec.D12, y), spec.D11, gamma, gamma)


def brl_p(spec: HinfStateFeedbackSpec, k: np.ndarray, p: np.ndarray, gamma: float) -> np.ndarray:
    """(BRL-P) on published numbers: the bounded real lemma of the closed loop (A + B2 K, B1,
    C1 + D12 K, D11) with the Lyapunov matrix P."""
    a_cl = spec.A + spec.B2 @ k
    return bounded_real(NUMPY, NUMPY.he(p @ a_cl), p @ spec.B1, spec.C1 + spec.D12 @ k, spec.D11, gamma, gamma)


def gain_bound_lmis(r: Route, x, y, kappa: float, scale: float) -> list:
    """X >= s I and [[kappa^2 s X, Y'], [Y, I]] >= 0: together ||Y X^-1||_2 <= kappa."""
    n, nu = x.shape[0], y.shape[0]
    return [r.ge("X >= s I", x, scale * r.eye(n)),
            r.ge("[[kappa^2 s X, Y'], [Y, I]] >= 0", r.block([[kappa ** 2 * scale * x, r.t(y)], [y, r.eye(nu)]]),
                 0.0 * r.eye(n + nu))]


def statement(spec: HinfStateFeedbackSpec, gamma_fixed: float | None, x_max: float | None,
              gain_bounded: bool = False):
    """The SDP in (X, Y): minimise gamma (gamma_fixed None), or at gamma_fixed the most interior
    point (maximise t with (BRL-X) <= -t I, t I <= X <= x_max I); with `gain_bounded`, the LMIs of
    ||K||_2 <= gain_bound at the scale given by the parameter "s".

    At a fixed gamma the program is always feasible (t is bounded by X <= x_max I): the LMIs are
    feasible at that gamma exactly when t* > 0, so an infeasibility verdict rests on a solved
    problem, not on an infeasibility certificate at a knife edge."""
    n, nu = spec.n, spec.B2.shape[1]

    def build(r: Route) -> Statement:
        x = r.symmetric("X", n)
        y = r.matrix("Y", (nu, n))
        # the gain bound's scale s is a parameter: one compiled program serves the whole s search
        bounded = gain_bound_lmis(r, x, y, spec.gain_bound, r.parameter("s", nonneg=True)) if gain_bounded else []
        if gamma_fixed is None:
            gamma = r.scalar("gamma")
            brl = brl_x(r, spec, x, y, gamma)
            return Statement("min", gamma, [r.le("BRL-X", brl, -STRICT * r.eye(brl.shape[0])),
                                            r.ge("X > 0", x, STRICT * r.eye(n))] + bounded)
        t = r.scalar("t")
        brl = brl_x(r, spec, x, y, gamma_fixed)
        return Statement("max", t, [r.le("BRL-X", brl, -t * r.eye(brl.shape[0])),
                                    r.ge("X >= t I", x, t * r.eye(n)),
                                    r.le("X <= x_max I", x, x_max * r.eye(n))] + bounded)
    return build


# --- the numpy re-check on the published numbers --------------------------------------------------

def check(spec: HinfStateFeedbackSpec, controller: dict, certificate: dict) -> Proof:
    """(BRL-P) < 0 and P > 0 on the published K, P, gamma prove internal stability and
    ||T_wz||_inf < gamma; the closed-loop norm computed independently (synth.lti.hinf_norm, the
    Hamiltonian method) must not exceed gamma either."""
    k = np.array(controller["K"], dtype=float)
    p = np.array(certificate["P"], dtype=float)
    gamma = float(certificate["gamma"])
    if k.shape != (spec.B2.shape[1], spec.n) or p.shape != (spec.n, spec.n):
        raise SpecError("controller.K", f"K must be {spec.B2.shape[1]}x{spec.n} and P {spec.n}x{spec.n}")
    a_cl = spec.A + spec.B2 @ k
    norm = hinf_norm(a_cl, spec.B1, spec.C1 + spec.D12 @ k, spec.D11)
    margins = [negative_definite("BRL-P < 0", brl_p(spec, k, p, gamma)),
               positive_definite("P > 0", p),
               at_most("closed-loop H-inf norm <= gamma", norm, gamma)]
    if spec.gain_bound is not None:
        margins.append(at_most("||K||_2 <= gain_bound", float(np.linalg.norm(k, 2)), spec.gain_bound))
    return Proof.of(margins)


# --- synthesize -----------------------------------------------------------------------------------

def _best_gain_scale(spec, backend, solver, x_scale: float, reports: list) -> float | None:
    """The scale s of the gain-bound LMIs that gives the smallest gamma: a log grid, then bounded
    Brent on log s around its best point."""
    program = lmi.program(backend, statement(spec, None, None, gain_bounded=True), solver)

    def gamma_of(log_s: float) -> float:
        solution = program.solve({"s": math.exp(log_s)})
        reports.append(solution.report)
        if solution.report.status not in (Status.OPTIMAL, Status.INACCURATE) or solution.values is None:
            return 1e12
        return solution.values["gamma"]
    centre = math.log(x_scale)
    span = SCALE_SEARCH_LOG10 * math.log(10.0)
    grid = np.linspace(centre - span, centre + span, 13)
    values = [gamma_of(g) for g in grid]
    best = int(np.argmin(values))
    if values[best] >= 1e12:
        return None
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    result = optimize.minimize_scalar(gamma_of, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    return math.exp(result.x if result.fun <= values[best] else grid[best])


def synthesize(spec: HinfStateFeedbackSpec, options: SolveOptions) -> Synthesis:
    solver = check_backend(options, KIND.backends, KIND.name)
    backend = options.backend or KIND.default_backend
    reason = diagnose(spec)
    if reason is not None:
        return diagnosed_infeasible(backend, solver, reason)
    reports: list[SolverReport] = []
    gamma_infimum, gain_scale = None, None
    if spec.gain_bound is not None:
        options.report("gain-bound scale search", 0, 2)
        solution = lmi.program(backend, statement(spec, None, None), solver).solve()
        reports.append(solution.report)
        x_scale = 1.0 if solution.values is None else max(1e-9, float(np.linalg.eigvalsh(solution.values["X"])[-1]))
        gain_scale = _best_gain_scale(spec, backend, solver, x_scale, reports)
        if gain_scale is None:
            report = _combined(reports, Status.INFEASIBLE, f"no gamma meets ||K||_2 <= {spec.gain_bound:g} "
                                                          f"with the sufficient LMI of docs/riccati.md")
            return Synthesis(Status.INFEASIBLE, {}, {"gain_bound": spec.gain_bound}, report)
    if spec.gamma is None:
        options.report("minimise gamma", 0, 2)
        solution = lmi.program(backend, statement(spec, None, None, gain_scale is not None), solver).solve(
            {} if gain_scale is None else {"s": gain_scale})
        reports.append(solution.report)
        if solution.report.status not in (Status.OPTIMAL, Status.INACCURATE) or solution.values is None:
            return Synthesis(solution.report.status, {}, {}, _combined(reports, solution.report.status))
        x_opt, gamma_infimum = solution.values["X"], solution.values["gamma"]
        gamma_design = gamma_infimum * (1.0 + spec.gamma_margin_rel)
        x_max = 10.0 * max(1.0, float(np.linalg.eigvalsh(x_opt)[-1]))
    else:
        gamma_design = spec.gamma
        x_max = 1e6
    options.report("interior point at design gamma", 1, 2)
    solution = lmi.program(backend, statement(spec, gamma_design, x_max, gain_scale is not None), solver).solve(
        {} if gain_scale is None else {"s": gain_scale})
    reports.append(solution.report)
    report = _combined(reports, solution.report.status)
    if report.status in (Status.INFEASIBLE, Status.ERROR) or solution.values is None:
        return Synthesis(report.status, {}, {"gamma": gamma_design}, report)
    t = solution.values["t"]
    if report.status == Status.OPTIMAL and t <= STRICT:
        # The largest interior margin is not positive: no (X, Y) satisfies (BRL-X) at this gamma.
        report = dataclasses.replace(report, status=Status.INFEASIBLE,
                                     status_raw=f"{report.status_raw}; max interior margin t* = {t:.3g} <= 0")
        return Synthesis(Status.INFEASIBLE, {}, {"gamma": gamma_design, "interior_margin": t}, report)
    x, y = solution.values["X"], solution.values["Y"]
    p = lmi.sym(np.linalg.inv(lmi.sym(x)))
    k = y @ np.linalg.inv(x)
    a_cl = spec.A + spec.B2 @ k
    gain_norm = float(np.linalg.norm(k, 2))
    certificate = {
        "gamma": gamma_design, "gamma_infimum": gamma_infimum, "P": p,
        "closed_loop_hinf_norm": hinf_norm(a_cl, spec.B1, spec.C1 + spec.D12 @ k, spec.D11),
        "closed_loop_spectral_abscissa": spectral_abscissa(a_cl),
        "gain_norm": gain_norm,
    }
    if gain_scale is not None:
        certificate["gain_bound_scale"] = gain_scale
    if gain_norm > GAIN_WARNING:
        certificate["warnings"] = [f"||K||_2 = {gain_norm:.3g} exceeds {GAIN_WARNING:g}: the design sits close to "
                                   f"the infimum; raise gamma_margin_rel or give gain_bound"]
    options.report("done", 2, 2)
    return Synthesis(report.status, {"K": k, "law": "u = K x"}, certificate, report)


def _combined(reports: list[SolverReport], status: Status, extra: str = "") -> SolverReport:
    """One report for several solves: total time and iterations, the last solve's raw status."""
    last = reports[-1]
    raw = last.status_raw + (f" ({len(reports)} solves)" if len(reports) > 1 else "") + (f"; {extra}" if extra else "")
    return SolverReport(last.backend, last.solver, sum(r.solve_s for r in reports),
                        sum(r.iterations or 0 for r in reports), raw, status)


KIND = Kind(
    name="hinf-state-feedback",
    summary="H-infinity state feedback u = K x, gamma minimised (bounded real lemma LMI)",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check, spec_type=HinfStateFeedbackSpec,
)
