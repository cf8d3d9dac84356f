"""Kind `fl-dob-hgo`: feedback linearisation with a PID-form disturbance observer and a
high-gain state observer for an n-link arm measured in position only (Merabet, "Estimated
feedback linearization controller with disturbance compensator for robotic applications").

docs/merabet.md has the derivation with the paper's equation numbers. In short, for the arm
D0(q) qdd + C0(q, qd) qd + G0(q) = u + eta (4), eta the lumped uncertainty (5):

    u    = D0(qh) vh + C0(qh, qhd) qhd + G0(qh) - eta_h                        (31)
    vh   = qdd_r - K2 (qhd - qd_r) - K1 (qh - q_r)                              (11), (31)
    eta_h = P ((qhd - qd_r) + K2 (qh - q_r) + K1 int (qh - q_r) dt)             (17), (31)
    xh1' = xh2 + H1 (y - xh1),  xh2' = f(xh) + g(xh1)(u + eta_h) + H2 (y - xh1)  (24)

with H1 = h1 I, H2 = h2 I, P = diag(p). The observer error e~ = x - xh obeys
e~' = H e~ + W delta (38), H = [[-H1, I], [-H2, 0]] (29), W = [0; I].

What this module synthesises and certifies, per joint (every matrix is a Kronecker product
with I_n, so a 2 x 2 problem per joint suffices):

1. The error poles of s^2 + K2 s + K1 (12), given (the paper's K1 = diag(400, 80),
   K2 = diag(800, 150)) or designed by an LMI: the poles placed in the region
   {Re s <= -decay, damping >= zeta_min, |s| <= radius} (Chilali-Gahinet) while the
   H-infinity gain from an acceleration disturbance to the position error is minimised.
2. The observer gains h1, h2, given (the paper's 10^4, 10^8) or designed by an LMI: the
   tolerated Lipschitz constant gamma of delta is maximised, an LMI in (P, Y = P L, gamma^2)
   by the S-procedure on V = e~'P e~ (the bounded real lemma of (H, W, I)), with the observer
   poles in a region of the same kind.
3. The paper's certificate (40)-(46): P from the Lyapunov equation H'P + PH = -Q with Q = I,
   and the admissible bound gamma_46 = lambda_min(Q) / (2 lambda_max(P)); the best bound over
   all quadratic V, gamma_lmi (the analysis LMI at the given gains), and the exact
   1 / ||(sI - H)^{-1} W||_inf it approaches.
4. The tracking-error Lyapunov matrix P_bar of (47): A'P_bar + P_bar A = -I, A = [[0, I], [-K1, -K2]].

The LMIs are written once for cvxpy and PICOS and are solved in coordinates whose time is
scaled by the region's radius (or sqrt(h2)): the observer's numbers span 1 to 10^8 otherwise.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np
from scipy import linalg as sla

from synth import lmi
from synth import spec as S
from synth.backends import SolveOptions, SolverReport, check_backend
from synth.errors import SpecError
from synth.kinds import Kind, Synthesis
from synth.lmi import NUMPY, Route, Statement, bounded_real
from synth.lti import hinf_norm
from synth.proof import Margin, Proof, at_most, negative_definite, positive_definite
from synth.rigid_body import Arm, arm_from_spec, refuse_unshipped_arm
from synth.status import Status

STRICT = 1e-6              # strict LMIs posed as <= -STRICT I (in the scaled coordinates, data of order 1)
BACKOFF_REL = 1e-4         # a published optimum is backed off by this much, so its LMI holds strictly
LYAPUNOV_RTOL = 1e-6       # residual of (40) and of the tracking Lyapunov equation, relative
MAX_GAIN = 1e12
A0 = np.array([[0.0, 1.0], [0.0, 0.0]])        # one joint's double integrator
B0 = np.array([[0.0], [1.0]])                   # = W of (38) for one joint
C0 = np.array([[1.0, 0.0]])                     # position measured


# --- the specification ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Region:
    """{s : Re s <= -decay, cos(arg(-s)) >= damping_min, |s| <= radius}."""
    radius_rad_s: float
    damping_min: float
    decay_rad_s: float

    def contains(self, poles: np.ndarray, tol: float = 1e-9) -> float:
        """The worst violation (<= 0 inside): max over poles of the three region inequalities."""
        worst = -math.inf
        for s in np.atleast_1d(poles):
            damping = -s.real / abs(s) if abs(s) > 0 else 1.0
            worst = max(worst, s.real + self.decay_rad_s, abs(s) - self.radius_rad_s,
                        (self.damping_min - damping) * abs(s))
        return worst


@dataclasses.dataclass(frozen=True)
class FlDobHgoSpec:
    arm: str
    arm_sha256: str
    p: np.ndarray                              # DOB gains, P = diag(p)             (15), (17)
    K1: np.ndarray | None = None               # given error gains                  (11)
    K2: np.ndarray | None = None
    controller_region: Region | None = None    # or designed
    h1: float | None = None                    # given observer gains               (29)
    h2: float | None = None
    observer_region: Region | None = None      # or designed

    @property
    def n(self) -> int:
        return len(self.p)


def _region(raw, field: str) -> Region:
    S.check_fields(raw, field, {"radius_rad_s", "damping_min", "decay_rad_s"})
    radius = S.number(raw["radius_rad_s"], f"{field}.radius_rad_s", low=0.0, low_open=True, high=1e7)
    damping = S.number(raw["damping_min"], f"{field}.damping_min", low=0.0, high=1.0)
    decay = S.number(raw["decay_rad_s"], f"{field}.decay_rad_s", low=0.0, low_open=True)
    if decay >= radius * damping:
        raise SpecError(f"{field}.decay_rad_s", f"must be below radius x damping_min = {radius * damping:g} "
                                                "(the region would be empty or a single point)")
    return Region(radius, damping, decay)


def _gains(raw, field: str, n: int) -> np.ndarray:
    v = S.vector(raw, field, length=n)
    if np.any(v <= 0) or np.any(v > MAX_GAIN):
        raise SpecError(field, f"every gain must be in (0, {MAX_GAIN:g}]")
    return v


REQUIRED = {"kind", "arm", "p"}
OPTIONAL = {"arm_sha256", "K1", "K2", "controller_region", "h1", "h2", "observer_region"}


def parse_spec(raw: Mapping) -> FlDobHgoSpec:
    S.check_fields(raw, "", REQUIRED, OPTIONAL)
    # the normalised form writes an absent optional field as null; a null required field stays (and is refused)
    raw = {k: v for k, v in raw.items() if v is not None or k in REQUIRED}
    arm = arm_from_spec(raw)
    n = arm.n
    p = _gains(raw["p"], "p", n)
    given_k = "K1" in raw or "K2" in raw
    if given_k == ("controller_region" in raw):
        raise SpecError("controller_region", "give either K1 and K2 or controller_region (to design them)")
    k1 = k2 = c_region = None
    if given_k:
        if "K1" not in raw or "K2" not in raw:
            raise SpecError("K2" if "K1" in raw else "K1", "K1 and K2 come together")
        k1, k2 = _gains(raw["K1"], "K1", n), _gains(raw["K2"], "K2", n)
    else:
        c_region = _region(raw["controller_region"], "controller_region")
    given_h = "h1" in raw or "h2" in raw
    if given_h == ("observer_region" in raw):
        raise SpecError("observer_region", "give either h1 and h2 or observer_region (to design them)")
    h1 = h2 = o_region = None
    if given_h:
        if "h1" not in raw or "h2" not in raw:
            raise SpecError("h2" if "h1" in raw else "h1", "h1 and h2 come together")
        h1 = S.number(raw["h1"], "h1", low=0.0, low_open=True, high=MAX_GAIN)
        h2 = S.number(raw["h2"], "h2", low=0.0, low_open=True, high=MAX_GAIN)
    else:
        o_region = _region(raw["observer_region"], "observer_region")
    return FlDobHgoSpec(raw["arm"], arm.sha256, p, k1, k2, c_region, h1, h2, o_region)


# --- per-joint error and observer matrices -------------------------------------------------------

def error_matrix(k1: float, k2: float) -> np.ndarray:
    """One joint's tracking-error matrix [[0, 1], [-k1, -k2]] (34): poles of s^2 + k2 s + k1 (12)."""
    return np.array([[0.0, 1.0], [-k1, -k2]])


def observer_matrix(h1: float, h2: float) -> np.ndarray:
    """One joint's observer-error matrix [[-h1, 1], [-h2, 0]] (29)."""
    return np.array([[-h1, 1.0], [-h2, 0.0]])


def stacked(m_joint: list[np.ndarray]) -> np.ndarray:
    """The 2n x 2n matrix in the paper's ordering [positions; velocities] from per-joint 2 x 2 blocks."""
    n = len(m_joint)
    out = np.zeros((2 * n, 2 * n))
    for i, m in enumerate(m_joint):
        idx = [i, n + i]
        out[np.ix_(idx, idx)] = m
    return out


def poles(m: np.ndarray) -> np.ndarray:
    """Eigenvalues, slowest first (largest real part), upper half-plane first."""
    return np.array(sorted(np.linalg.eigvals(m), key=lambda z: (-z.real, -z.imag)))


# --- the inequalities, written once -----------------------------------------------------------------
#
# Chilali-Gahinet regions for a pair (X, AX) (X = P^{-1} with AX = A X for state feedback; for
# the observer X = P with AX = H'P, the eigenvalues of H' being those of H):
#   decay    he(AX) + 2 alpha X < 0
#   disk     [[-r X, AX], [(AX)', -r X]] < 0
#   cone     [[sin t he(AX), cos t (AX - (AX)')], [cos t ((AX)' - AX), sin t he(AX)]] < 0,  cos t = zeta_min

def region_lmis(r: Route, tag: str, x, ax, region: Region, scale: float) -> list[tuple[str, object]]:
    """The three region matrices (each < 0) in coordinates whose time is scaled by `scale`."""
    theta = math.acos(region.damping_min)
    radius = region.radius_rad_s / scale
    skew = ax - r.t(ax)
    return [
        (f"{tag}: decay", r.he(ax) + (2.0 * region.decay_rad_s / scale) * x),
        (f"{tag}: disk", r.block([[-radius * x, ax], [r.t(ax), -radius * x]])),
        (f"{tag}: damping cone", r.block([[math.sin(theta) * r.he(ax), math.cos(theta) * skew],
                                          [-math.cos(theta) * skew, math.sin(theta) * r.he(ax)]])),
    ]


def observer_brl(r: Route, p, ph, g, c_out: np.ndarray):
    """V = e~'P e~ decreases for every |delta| <= gamma |e~| iff (S-procedure)
    [[he(PH) + gamma^2 C'C, P W], [W'P, -I]] < 0  (g = gamma^2; C the scaled output)."""
    pw = r.mm(p, B0)
    return r.block([[r.he(ph) + g * (c_out.T @ c_out), pw], [r.t(pw), -r.eye(1)]])


def controller_brl(r: Route, x, ax, g):
    """||(s^2 + k2 s + k1)^{-1}||_inf < g: the bounded real lemma of (A - B K, B, C) in X form."""
    return bounded_real(r, r.he(ax), B0, r.mm(C0, x), np.zeros((1, 1)), g, g)


def observer_output(scale: float) -> np.ndarray:
    """In time scaled by w (tau = w t, z1 = w e~1, z2 = e~2): (sI - H)^{-1}W = diag(1/w^2, 1/w)
    (s~I - H~)^{-1}W, so |delta| <= gamma |e~| becomes the BRL of (H~, W, diag(1/w, 1)) at
    gamma~ = gamma / w."""
    return np.diag([1.0 / scale, 1.0])


def observer_design_statement(region: Region):
    scale = region.radius_rad_s

    def build(r: Route) -> Statement:
        p = r.symmetric("P", 2)
        y = r.matrix("Y", (2, 1))
        g = r.scalar("g")
        ph = r.mm(p, A0) - r.mm(y, C0)                     # P H = P A0 - (P L) C
        cons = [r.le("observer BRL", observer_brl(r, p, ph, g, observer_output(scale)), -STRICT * r.eye(3)),
                r.ge("P > 0", p, STRICT * r.eye(2))]
        for name, m in region_lmis(r, "observer", p, r.t(ph), region, scale):
            cons.append(r.le(name, m, -STRICT * r.eye(m.shape[0])))
        return Statement("max", g, cons)
    return build


def observer_analysis_statement(h1: float, h2: float):
    scale = math.sqrt(h2)
    h_scaled = observer_matrix(h1 / scale, h2 / scale ** 2)

    def build(r: Route) -> Statement:
        p = r.symmetric("P", 2)
        g = r.scalar("g")
        return Statement("max", g, [
            r.le("observer BRL", observer_brl(r, p, r.mm(p, h_scaled), g, observer_output(scale)), -STRICT * r.eye(3)),
            r.ge("P > 0", p, STRICT * r.eye(2))])
    return build


def controller_design_statement(region: Region):
    scale = region.radius_rad_s

    def build(r: Route) -> Statement:
        x = r.symmetric("X", 2)
        y = r.matrix("Y", (1, 2))
        g = r.scalar("g")
        ax = r.mm(A0, x) - r.mm(B0, y)                     # (A - B K) X, Y = K X
        cons = [r.le("controller BRL", controller_brl(r, x, ax, g), -STRICT * r.eye(4)),
                r.ge("X > 0", x, STRICT * r.eye(2))]
        for name, m in region_lmis(r, "controller", x, ax, region, scale):
            cons.append(r.le(name, m, -STRICT * r.eye(m.shape[0])))
        return Statement("min", g, cons)
    return build


# --- the paper's certificate (40)-(46) and (47) ------------------------------------------------------

def lyapunov_40(h1: float, h2: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """P of (40) for Q = I_2n, in the paper's coordinates: H'P + PH = -Q."""
    h = stacked([observer_matrix(h1, h2)] * n)
    q = np.eye(2 * n)
    return sla.solve_continuous_lyapunov(h.T, -q), q


def gamma_46(p: np.ndarray, q: np.ndarray) -> float:
    """The admissible Lipschitz bound of (46): gamma < lambda_min(Q) / (2 lambda_max(P))."""
    return float(np.linalg.eigvalsh(q)[0] / (2.0 * np.linalg.eigvalsh(lmi.sym(p))[-1]))


def gamma_exact(h1: float, h2: float) -> float:
    """1 / ||(sI - H)^{-1} W||_inf: no quadratic V tolerates a larger Lipschitz constant."""
    return 1.0 / hinf_norm(observer_matrix(h1, h2), B0, np.eye(2), np.zeros((2, 1)))


def tracking_lyapunov(k1: np.ndarray, k2: np.ndarray) -> np.ndarray:
    """P_bar of (47): A'P_bar + P_bar A = -I for A = [[0, I], [-K1, -K2]] (34)."""
    a = stacked([error_matrix(a_, b_) for a_, b_ in zip(k1, k2)])
    return sla.solve_continuous_lyapunov(a.T, -np.eye(a.shape[0]))


def _residual(a: np.ndarray, p: np.ndarray) -> float:
    q = np.eye(a.shape[0])
    return float(np.linalg.norm(a.T @ p + p @ a + q, 2) / (np.linalg.norm(a, 2) * np.linalg.norm(p, 2) + 1.0))


# --- the numpy re-check ---------------------------------------------------------------------------------

def check(spec: FlDobHgoSpec, controller: Mapping, certificate: Mapping) -> Proof:
    """Re-prove on the published numbers: (40) solved (residual) with P > 0, gamma_46 as (46)
    says, the observer BRL at gamma_lmi with P_obs, gamma_lmi below the exact bound, the tracking
    Lyapunov equation (47) with P_bar > 0, and for designed gains their region LMIs and BRL."""
    n = spec.n
    k1, k2 = np.asarray(controller["K1"], float), np.asarray(controller["K2"], float)
    h1, h2 = float(controller["h1"]), float(controller["h2"])
    margins: list[Margin] = []
    h = stacked([observer_matrix(h1, h2)] * n)
    p40 = np.asarray(certificate["P_40"], float)
    margins.append(at_most("(40) residual |H'P + PH + Q| relative", _residual(h, p40), LYAPUNOV_RTOL))
    margins.append(positive_definite("(40) P > 0", p40))
    g46 = gamma_46(p40, np.eye(2 * n))
    margins.append(at_most("(46) gamma_46 = lambda_min(Q)/(2 lambda_max(P)), relative error",
                           abs(float(certificate["gamma_46"]) - g46) / g46, 1e-9))

    scale = float(certificate["observer_scale_rad_s"])
    p_obs = np.asarray(certificate["P_obs"], float)
    gamma_lmi = float(certificate["gamma_obs_lmi"])
    h_scaled = observer_matrix(h1 / scale, h2 / scale ** 2)
    margins.append(negative_definite("observer BRL < 0 at gamma_obs_lmi",
                                     observer_brl(NUMPY, p_obs, p_obs @ h_scaled, (gamma_lmi / scale) ** 2,
                                                  observer_output(scale))))
    margins.append(positive_definite("observer P_obs > 0", p_obs))
    margins.append(at_most("gamma_obs_lmi <= exact 1/||(sI - H)^-1 W||", gamma_lmi, gamma_exact(h1, h2) * (1 + 1e-6)))
    margins.append(at_most("gamma (the headline) = gamma_obs_lmi, relative error",
                           abs(float(certificate.get("gamma", math.nan)) - gamma_lmi) / gamma_lmi, 1e-12))

    a = stacked([error_matrix(a_, b_) for a_, b_ in zip(k1, k2)])
    p_bar = np.asarray(certificate["P_bar"], float)
    margins.append(at_most("(47) residual |A'P + PA + I| relative", _residual(a, p_bar), LYAPUNOV_RTOL))
    margins.append(positive_definite("(47) P_bar > 0", p_bar))

    if spec.observer_region is not None:
        for name, m in region_lmis(NUMPY, "observer", p_obs, (p_obs @ h_scaled).T, spec.observer_region, scale):
            margins.append(negative_definite(name, m))
        margins.append(at_most("observer poles in the region", spec.observer_region.contains(
            poles(observer_matrix(h1, h2))) / spec.observer_region.radius_rad_s, 1e-9))
    if spec.controller_region is not None:
        c_scale = spec.controller_region.radius_rad_s
        x = np.asarray(certificate["X_ctrl"], float)
        k_scaled = np.array([[k1[0] / c_scale ** 2, k2[0] / c_scale]])
        ax = (A0 - B0 @ k_scaled) @ x
        margins.append(negative_definite("controller BRL < 0", controller_brl(
            NUMPY, x, ax, float(certificate["gamma_ctrl"]) * c_scale ** 2)))
        margins.append(positive_definite("controller X > 0", x))
        for name, m in region_lmis(NUMPY, "controller", x, ax, spec.controller_region, c_scale):
            margins.append(negative_definite(name, m))
        margins.append(at_most("error poles in the region", max(
            spec.controller_region.contains(poles(error_matrix(a_, b_))) for a_, b_ in zip(k1, k2))
            / c_scale, 1e-9))
        margins.append(at_most("designed K1, K2 equal on every joint",
                               float(np.ptp(k1) / k1[0] + np.ptp(k2) / k2[0]), 1e-12))
    return Proof.of(margins)


# --- synthesize ---------------------------------------------------------------------------------------

def _joined(a: SolverReport | None, b: SolverReport) -> SolverReport:
    if a is None:
        return b
    worst = b.status if b.status != Status.OPTIMAL else a.status
    return SolverReport(b.backend, b.solver, a.solve_s + b.solve_s, (a.iterations or 0) + (b.iterations or 0),
                        f"{a.status_raw}; {b.status_raw}", worst)


def synthesize(spec: FlDobHgoSpec, options: SolveOptions) -> Synthesis:
    solver = check_backend(options, KIND.backends, KIND.name)
    backend = options.backend or KIND.default_backend
    report: SolverReport | None = None
    certificate: dict = {}

    # 1. error gains (12): given or placed in the region by the LMI
    if spec.controller_region is None:
        k1, k2 = spec.K1, spec.K2
    else:
        options.report("controller LMI", 0, 3)
        solution = lmi.program(backend, controller_design_statement(spec.controller_region), solver).solve()
        report = _joined(report, solution.report)
        if solution.values is None:
            return Synthesis(report.status, {}, {}, report)
        c_scale = spec.controller_region.radius_rad_s
        x, y = solution.values["X"], solution.values["Y"]
        k_scaled = (y @ np.linalg.inv(x)).ravel()
        k1 = np.full(spec.n, k_scaled[0] * c_scale ** 2)
        k2 = np.full(spec.n, k_scaled[1] * c_scale)
        certificate.update(X_ctrl=lmi.sym(x),
                           gamma_ctrl=solution.values["g"] * (1 + BACKOFF_REL) / c_scale ** 2)

    # 2. observer gains (29): given or designed by maximising the tolerated Lipschitz constant
    options.report("observer LMI", 1, 3)
    if spec.observer_region is None:
        h1, h2 = spec.h1, spec.h2
        solution = lmi.program(backend, observer_analysis_statement(h1, h2), solver).solve()
        scale = math.sqrt(h2)
    else:
        solution = lmi.program(backend, observer_design_statement(spec.observer_region), solver).solve()
        scale = spec.observer_region.radius_rad_s
    report = _joined(report, solution.report)
    if solution.values is None or solution.values["g"] <= 0:
        return Synthesis(report.status if solution.values is None else Status.INFEASIBLE, {}, certificate, report)
    if spec.observer_region is not None:
        gain = np.linalg.solve(solution.values["P"], solution.values["Y"]).ravel()
        h1, h2 = float(gain[0] * scale), float(gain[1] * scale ** 2)
    gamma_lmi = scale * math.sqrt(solution.values["g"] * (1 - BACKOFF_REL))

    # 3. the paper's (40), (46) and the exact bound; 4. (47)
    options.report("Lyapunov equations", 2, 3)
    p40, q40 = lyapunov_40(h1, h2, spec.n)
    error_poles = [poles(error_matrix(a_, b_)) for a_, b_ in zip(k1, k2)]
    certificate.update(
        P_40=p40, Q_40=q40, gamma_46=gamma_46(p40, q40),
        P_obs=lmi.sym(solution.values["P"]), observer_scale_rad_s=scale, gamma_obs_lmi=gamma_lmi, gamma=gamma_lmi,
        gamma_obs_exact=gamma_exact(h1, h2),
        observer_poles_rad_s=[[z.real, z.imag] for z in poles(observer_matrix(h1, h2))],
        P_bar=tracking_lyapunov(k1, k2),
        error_poles_rad_s=[[[z.real, z.imag] for z in ps] for ps in error_poles],
        error_damping=[float(b_ / (2 * math.sqrt(a_))) for a_, b_ in zip(k1, k2)],
        error_slowest_pole_rad_s=[float(-max(z.real for z in ps)) for ps in error_poles],
    )
    controller = {"arm": spec.arm, "arm_sha256": spec.arm_sha256, "K1": k1, "K2": k2, "p": spec.p,
                  "h1": h1, "h2": h2}
    options.report("done", 3, 3)
    return Synthesis(report.status, controller, certificate, report)


# --- the controller at run time (what verification and a user run) -----------------------------------

@dataclasses.dataclass(frozen=True)
class Gains:
    K1: np.ndarray
    K2: np.ndarray
    p: np.ndarray
    h1: float
    h2: float

    @classmethod
    def of(cls, controller: Mapping) -> "Gains":
        return cls(np.asarray(controller["K1"], float), np.asarray(controller["K2"], float),
                   np.asarray(controller["p"], float), float(controller["h1"]), float(controller["h2"]))


def estimated_control(arm: Arm, gains: Gains, xh1, xh2, error_integral, q_r, qd_r, qdd_r,
                      compensate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(u, eta_h) of (31): feedback linearisation on the estimates, minus the PID-form
    disturbance estimate (17) when `compensate` (without it: the controller of Fig. 3)."""
    e, ed = xh1 - q_r, xh2 - qd_r
    k2e = gains.K2 * e
    v = qdd_r - gains.K2 * ed - gains.K1 * e
    # D0(qh) vh + C0(qh, qhd) qhd + G0(qh) is one inverse-dynamics pass at (qh, qhd, vh)
    u = arm.inverse_dynamics(xh1, xh2, v)
    if not compensate:
        return u, np.zeros_like(e)
    eta = gains.p * (ed + k2e + gains.K1 * error_integral)
    return u - eta, eta


def observer_rates(arm: Arm, gains: Gains, y, xh1, xh2, torque, eta) -> tuple[np.ndarray, np.ndarray]:
    """(24): xh1' = xh2 + H1 (y - xh1),  xh2' = D0(xh1)^{-1}(u + eta_h - C0 xh2 - G0) + H2 (y - xh1)."""
    innovation = y - xh1
    return (xh2 + gains.h1 * innovation,
            arm.forward_dynamics(xh1, xh2, torque + eta) + gains.h2 * innovation)


KIND = Kind(
    name="fl-dob-hgo",
    summary="feedback linearisation + PID disturbance observer + high-gain observer (Merabet): "
            "gains given or LMI-designed, Lyapunov (40)/(46) certificate",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check, refuse_local_files=refuse_unshipped_arm,
)
