"""Kind `robot-reduced-order-ofb`: reduced-order output feedback for an n-link rigid robot with
L2-gain disturbance attenuation.

Source: M. Zasadzinski, E. Richard, M.F. Khelfi, M. Darouach, "Disturbance attenuation and
trajectory tracking via a reduced-order output feedback controller for robot manipulators";
equation numbers (n) are the paper's. The derivation, with every reinterpretation of the printed
text, is docs/zasadzinski.md; this module follows it top to bottom.

With x = [q~; q~dot] (tracking errors), u = H^{-1}(q) Gamma_r, w~ = H^{-1}(q) w and only q measured:

    xdot = A x + B1 w~ + B2 u + D (alpha(x + x_d) - Phi(xhat + x_d, x_d, y)),          (4a)
    v = C1 x + nu D12 u,     y = C2 x,                                                  (4b-c)
    zdot = N z + L y + g(z, x_d, y) + F u,   xhat = M z + E y,   u = K xhat.            (9)

With e = z - Theta x the closed loop (14) has L2-gain <= gamma from w~ to v if (22a) holds
(Lemma 2); with Q12 = 0 it splits (Lemma 3) into two Riccati inequalities, solved one after the other:

    (44)  At'P1 + P1 At + W3 + P1 W1 P1 < 0,
          At = A - B2 Rn^{-1} (nu D12)'C1,  Rn = nu^2 D12'D12,
          W1 = gamma^-2 B1B1' + DD' - B2 Rn^{-1} B2',
          W3 = (kappa1^2 + mu^2) S'S + C1'(I - nu D12 Rn^{-1} nu D12')C1,  S = [0 I];
    (45)  Q2 W2 Q2 + Q2 Psi' + Psi Q2 + (gamma^-2 + 1) R2 R2' < 0,   Q2 = P2^{-1},
          W2 = M'(P1B2 + C1'nu D12) Rn^{-1} (B2'P1 + nu D12'C1) M + kappa_e M'M - Omega'Omega / eps,
          kappa_e = kappa^2 + kappa2^2 + kappa1^2 kappa2^2 / mu^2,
          Psi = R A_g M,  Omega = C2 A_g M,  A_g = A + gamma^-2 B1 B1' P1.

Both are of the form  X G G' X + Lin(X) < 0  with Lin affine in X, so each is written once as the
Schur-complement LMI [[Lin(X), X G], [G'X, -I]] <= 0 (`schur_of_quadratic`): (LMI-44) in
Q1 = P1^{-1} (congruence by Q1), (LMI-45) in P2 (congruence by P2). One text for each serves the
cvxpy route (compiled once, with Parameters), the PICOS route (rebuilt per solve) and numpy
(synth.lmi). The certificate is re-checked (`check`) on the paper's own forms (44) in P1, (45) in
Q2 and the whole (22a) rebuilt from the published controller. Gains (47):
K = -Rn^{-1}(B2'P1 + nu D12'C1), phi = Q2 Omega'/(2 eps), Theta = R - phi C2 (18a),
[M E] = [Theta; C2]^{-1} (18b-c), N = Theta A_g M, L = Theta A_g E, F = Theta B2 (Z = 0).

Design (docs/zasadzinski.md, "The outer search"): (45) is monotone in eps, so the best eps is the
conditioning bound eps_min; gamma is then minimised over mu (quasi-convex here: a grid, then
bounded Brent, in coordinate rounds with a Brent root in gamma). Every inner problem has a unique
optimum, an extremal Riccati solution, so the search runs on a numpy predictor of what the SDPs
return -- (44) by its Riccati equation (`riccati44`), (45) along the ray P2 = y (R2 R2')^{-1}
(`Ray45`), exact when every block is a multiple of I -- and the SDPs confirm the predicted boundary
(the corrector) and make the design: 5 SDPs for the catalog problem, the same on both routes.

`search: "weights"` (docs, "The weights search") also tunes the observer weight R1 -> R1 - a R2 of
Lemma 1 with phi = 0 (eps = infinity), for the least gamma whose closed loop (15) has no mode
faster than `bandwidth_max_rad_s`. Z (47e) is left at 0: the closed loop does not depend on it.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import scipy.linalg
from scipy import optimize

from synth import lmi
from synth import spec as S
from synth.backends import INACCURATE, OPTIMAL, SolveOptions, SolverReport, check_backend
from synth.errors import SolverError, SpecError
from synth.kinds import Kind, Synthesis
from synth.lmi import Route, Statement, StatementFn, min_eig, spectral_abscissa, sym
from synth.proof import PROOF_RTOL, Margin, Proof, at_most, negative_definite, positive_definite
from synth.status import Status, worst

DEFAULTS = {"gamma": None, "mu": None, "gamma_margin_rel": 1e-2, "lmi_margin": 1e-3, "search": "mu",
            "bandwidth_max_rad_s": None}
SEARCHES = ("mu", "weights")
REQUIRED = {"kind", "n_links", "h1_kg_m2", "rho_kg_m2", "fv_norm_kg_m2_s", "v_max_rad_s", "delta_v_rad_s",
            "delta_e_rad_s", "C1", "D12", "nu", "R1", "R2", "epsilon_min"}
MAX_LINKS = 20
MAX_PERFORMANCE_OUTPUTS = 200    # rows of C1 (the LMI-44 block grows with them)

# Outer search settings (docs/zasadzinski.md, "The outer search"): mu is searched on
# [mu_opt / MU_RANGE, mu_opt * MU_RANGE], first on a grid of MU_GRID points in log mu.
MU_RANGE = 20.0
MU_GRID = 13
MU_LOCAL = 1.25              # later rounds search mu within this factor of the last one
MU_XATOL_LOG = 1e-7          # Brent tolerance on log(mu) (predictor: numpy, cheap)
MAX_ROUNDS = 8               # coordinate rounds (mu, then gamma) on the predictor
ROUND_RTOL = 1e-13           # stop when a round lowers gamma by less than this (relative)
GAMMA_RTOL = 1e-13           # root-finder tolerance on gamma (relative)
BRACKET_REL = 0.05           # the root at a new mu is bracketed within 5 % below the last gamma first
GAMMA_HI_MAX = 1e3           # largest gamma tried before declaring (45) infeasible at eps_min
INFEASIBLE_LOG = 60.0        # stand-in for log(s* eps_min) where (44) or (45) has no solution
CORRECTOR_STEPS = 6          # SDP confirmations of the predicted boundary, at most
CORRECTOR_TOL = 1e-7         # predictor and SDPs agree when their log(s eps_min) differ by less
BANDWIDTH_SLACK_REL = 1e-4   # the weights search aims this far (relative) below bandwidth_max_rad_s
WEIGHTS_GAMMA_RTOL = 1e-10   # root-finder tolerance on gamma in the weights search
NO_DESIGN_RAD_S = 1e12       # the bandwidth the weights search's root-finder sees where (44) fails
BANDWIDTH_MU_XATOL_LOG = 1e-5  # the bandwidth has a kink in mu (two modes meet): Brent is linear there
WEIGHTS_BUDGET = 16          # typical number of gamma levels of a weights search (progress total)

# PICOS first tries CVXOPT's CHOL KKT solver and falls back to LDL when that ends "unknown"; on
# SDP45s CHOL stalls near the optimum for the whole iteration budget, so these small problems go
# to LDL directly (same answers, a tenth of the time).
PICOS_CVXOPT_OPTIONS = {"cvxopt_kktsolver": "ldl"}


# --- the specification ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RobotOfbSpec:
    """Plant bounds (2a-2c), the domain D (35-36), the performance output (4b) and the design knobs."""
    n_links: int
    h1_kg_m2: float            # h1 I <= H(q)                                      (2a)
    rho_kg_m2: float           # ||C(q, x)|| <= rho ||x||                          (2c)
    fv_norm_kg_m2_s: float     # ||Fv||, viscous friction                          (1)
    v_max_rad_s: float         # V_M: ||qdot_d|| <= V_M                            (35a)
    delta_v_rad_s: float       # delta_v: ||q~dot|| <= delta_v inside D            (40a)
    delta_e_rad_s: float       # delta_e: ||e|| <= delta_e inside D                (40b)
    C1: np.ndarray             # v = C1 x + nu D12 u                               (4b)
    D12: np.ndarray
    nu: float                  # control weight, Remark 3 (paper: 0.4)
    R1: np.ndarray             # R = [R1 R2], det R2 != 0                          (Lemma 1)
    R2: np.ndarray
    epsilon_min: float         # lower bound on eps (conditioning of the observer gain phi, 47b)
    gamma: float | None = None             # fixed level: no minimisation
    mu: float | None = None                # fixed mu (31); None: searched
    gamma_margin_rel: float = 1e-2         # design this far inside the boundary of (45)
    lmi_margin: float = 1e-3               # both Riccati inequalities posed as <= -lmi_margin I
    # "mu": the paper's structure (R1 as given, eps = eps_min), gamma minimised over mu;
    # "weights": also the observer weight R1 = R1 - a R2 and eps (docs, "The weights search").
    search: str = S.added_field("mu")
    bandwidth_max_rad_s: float | None = S.added_field(None)   # bound on the closed loop's spectral radius

    @property
    def n(self) -> int:
        return self.n_links


def _optional_number(raw: Mapping, name: str, **bounds) -> float | None:
    value = raw.get(name, DEFAULTS[name])
    return None if value is None else S.number(value, name, **bounds)


def parse_spec(raw: Mapping) -> RobotOfbSpec:
    """Validate a raw `robot-reduced-order-ofb` spec.

    Parameters
    ----------
    raw : mapping
        The JSON spec: `n_links` (at most MAX_LINKS), the bounds `h1_kg_m2`, `rho_kg_m2`,
        `fv_norm_kg_m2_s` (2a, 2c), the domain `v_max_rad_s`, `delta_v_rad_s`, `delta_e_rad_s`
        (35-36), `C1` (p x 2n, p <= MAX_PERFORMANCE_OUTPUTS), `D12` (p x n, full column rank),
        `nu`, `R1`, `R2` (n x n, R2 non-singular), `epsilon_min`; optional `gamma`, `mu`,
        `gamma_margin_rel`, `lmi_margin`, `search` ("mu" or "weights") and
        `bandwidth_max_rad_s` (required by the weights search unless `gamma` is fixed).

    Returns
    -------
    RobotOfbSpec

    Raises
    ------
    SpecError
        Naming the field that is missing, unknown, malformed, non-finite or out of range.
    """
    S.check_fields(raw, "", REQUIRED, set(DEFAULTS))
    n = S.number(raw["n_links"], "n_links", low=1, high=MAX_LINKS, integer=True)
    positive = dict(low=0.0, low_open=True)
    h1 = S.number(raw["h1_kg_m2"], "h1_kg_m2", **positive)
    rho = S.number(raw["rho_kg_m2"], "rho_kg_m2", low=0.0)
    fv = S.number(raw["fv_norm_kg_m2_s"], "fv_norm_kg_m2_s", low=0.0)
    v_max = S.number(raw["v_max_rad_s"], "v_max_rad_s", **positive)
    delta_v = S.number(raw["delta_v_rad_s"], "delta_v_rad_s", **positive)
    delta_e = S.number(raw["delta_e_rad_s"], "delta_e_rad_s", **positive)
    c1 = S.matrix(raw["C1"], "C1", cols=2 * n)
    if c1.shape[0] > MAX_PERFORMANCE_OUTPUTS:
        raise SpecError("C1", f"at most {MAX_PERFORMANCE_OUTPUTS} performance outputs (rows), got {c1.shape[0]}")
    d12 = S.matrix(raw["D12"], "D12", rows=c1.shape[0], cols=n)
    nu = S.number(raw["nu"], "nu", **positive)
    if np.linalg.matrix_rank(d12) < n:
        raise SpecError("D12", f"must have full column rank {n} (D12'D12 is inverted in (44) and (47a))")
    r1 = S.matrix(raw["R1"], "R1", rows=n, cols=n)
    r2 = S.matrix(raw["R2"], "R2", rows=n, cols=n)
    if np.linalg.cond(r2) > 1e12:
        raise SpecError("R2", "must be non-singular ([R; C2] invertible, Lemma 1)")
    eps_min = S.number(raw["epsilon_min"], "epsilon_min", **positive)
    gamma = _optional_number(raw, "gamma", **positive)
    mu = _optional_number(raw, "mu", **positive)
    margin = S.number(raw.get("gamma_margin_rel", DEFAULTS["gamma_margin_rel"]), "gamma_margin_rel",
                      low=0.0, low_open=True, high=1.0)
    lmi_margin = S.number(raw.get("lmi_margin", DEFAULTS["lmi_margin"]), "lmi_margin",
                          low=0.0, low_open=True, high=1.0)
    search = S.choice(raw.get("search", DEFAULTS["search"]), "search", SEARCHES)
    bandwidth = _optional_number(raw, "bandwidth_max_rad_s", **positive)
    if search == "weights" and gamma is None and bandwidth is None:
        raise SpecError("bandwidth_max_rad_s", "the weights search needs a bound on the closed-loop "
                        "bandwidth (without one gamma goes to the infimum of (44) and the gains without bound)")
    return RobotOfbSpec(n, h1, rho, fv, v_max, delta_v, delta_e, c1, d12, nu, r1, r2, eps_min, gamma, mu,
                        margin, lmi_margin, search, bandwidth)


# --- step 1: the structure of the error model (4) ------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ErrorModel:
    """A, B1 = B2 = D, C2 of (4) for n links, S = [0 I] picks the velocity error, and the
    performance data with nu folded in."""
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    D: np.ndarray
    C2: np.ndarray
    S: np.ndarray
    C1: np.ndarray
    D12: np.ndarray            # nu * spec.D12
    R: np.ndarray              # [R1 R2]
    R2: np.ndarray


def error_model(spec: RobotOfbSpec) -> ErrorModel:
    """The linear part of the error model (4): A = [[0, I], [0, 0]], B1 = B2 = D = [0; I],
    C2 = [I 0], S = [0 I], with D12 scaled by nu (Remark 3).

    Parameters
    ----------
    spec : RobotOfbSpec

    Returns
    -------
    ErrorModel
    """
    n = spec.n
    eye, zero = np.eye(n), np.zeros((n, n))
    a = np.block([[zero, eye], [zero, zero]])
    b = np.vstack([zero, eye])
    c2 = np.hstack([eye, zero])
    return ErrorModel(a, b, b.copy(), b.copy(), c2, np.hstack([zero, eye]), spec.C1, spec.nu * spec.D12,
                      np.hstack([spec.R1, spec.R2]), spec.R2)


def with_observer_gain(em: ErrorModel, gain: float) -> ErrorModel:
    """The error model with R1 replaced by R1 - gain R2 (the weights search, docs "The weights search").

    With R = [R1 R2], the velocity-estimate error obeys A22 = N = (R1 - phi) R2^{-1} + R2 (A_g M)_2
    (46a, 47c), so R1 - a R2 adds the gain a I to the observer outside (47b): Psi -> Psi - a I.

    Parameters
    ----------
    em : ErrorModel
    gain : float
        a, in 1/s.

    Returns
    -------
    ErrorModel
    """
    n = em.R2.shape[0]
    return dataclasses.replace(em, R=np.hstack([em.R[:, :n] - gain * em.R2, em.R2]))


def lemma1_mE(em: ErrorModel, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Theta = R - phi C2 (18a) and [M E] = [Theta; C2]^{-1} (18b-c).

    In closed form M = [0; R2^{-1}] and E = [I; -R2^{-1}(R1 - phi)]; computed here by the
    inverse itself so that (11), [M E][Theta; C2] = I, holds to rounding.

    Parameters
    ----------
    em : ErrorModel
    phi : ndarray (n, n)
        The observer gain (47b).

    Returns
    -------
    (Theta, M, E) : tuple of ndarray
    """
    theta = em.R - phi @ em.C2
    inverse = np.linalg.inv(np.vstack([theta, em.C2]))
    n = em.R2.shape[0]
    return theta, inverse[:, :n], inverse[:, n:]


# --- step 2: the Lipschitz constants (42) and mu_opt (33) ----------------------------------------

@dataclasses.dataclass(frozen=True)
class LipschitzBounds:
    kappa: float     # ||alpha(q, eta1) - alpha(q, eta2)|| <= kappa ||eta1 - eta2||   (6, 42a)
    kappa1: float    # ||H^{-1}(C(q, qdot) + Fv)|| <= kappa1                          (7, 42b)
    kappa2: float    # ||H^{-1} C(q, qdot_d)|| <= kappa2                               (8, 42c)
    mu_opt: float    # minimiser of the sum (32): sqrt(kappa1 kappa2)                  (33)
    eta_true_rad_s: float   # ||qdot|| <= delta_v + V_M                                (41a)
    eta_hat_rad_s: float    # ||qhat_dot|| <= ||R2^{-1}|| delta_e + delta_v + V_M      (41b)


def lipschitz_bounds(spec: RobotOfbSpec) -> LipschitzBounds:
    """The constants (42a-c) from h1, rho, ||Fv|| and the domain D.

    alpha(q, eta) = -H^{-1}(q)(C(q, eta) eta + Fv eta). With C(q, a) b = C(q, b) a (2b),
    alpha(q, eta1) - alpha(q, eta2) = -H^{-1}(C(q, eta1) + C(q, eta2) + Fv)(eta1 - eta2), and the
    two arguments are the true velocity (41a) and the estimated one (41b), so

        kappa  = (rho (eta_true + eta_hat) + ||Fv||) / h1,
        kappa1 = (rho eta_true + ||Fv||) / h1,     kappa2 = rho V_M / h1.

    Only the velocity argument differs because qhat = q exactly (18b). The paper prints
    kappa = 2 kappa1, i.e. both in the ball (41a); docs/zasadzinski.md explains why we keep the
    larger, sound value.

    Parameters
    ----------
    spec : RobotOfbSpec

    Returns
    -------
    LipschitzBounds
    """
    r2_inv_norm = float(np.linalg.norm(np.linalg.inv(spec.R2), 2))
    eta_true = spec.delta_v_rad_s + spec.v_max_rad_s
    eta_hat = r2_inv_norm * spec.delta_e_rad_s + eta_true
    kappa = (spec.rho_kg_m2 * (eta_true + eta_hat) + spec.fv_norm_kg_m2_s) / spec.h1_kg_m2
    kappa1 = (spec.rho_kg_m2 * eta_true + spec.fv_norm_kg_m2_s) / spec.h1_kg_m2
    kappa2 = spec.rho_kg_m2 * spec.v_max_rad_s / spec.h1_kg_m2
    mu_opt = math.sqrt(kappa1 * kappa2) if kappa1 * kappa2 > 0 else 1.0
    return LipschitzBounds(kappa, kappa1, kappa2, mu_opt, eta_true, eta_hat)


def kappa_e(kap: LipschitzBounds, mu: float) -> float:
    """The coefficient of M'M in (22a) and (45).

    Parameters
    ----------
    kap : LipschitzBounds
    mu : float
        The Young parameter of (31).

    Returns
    -------
    float
        kappa_e = kappa^2 + kappa2^2 + kappa1^2 kappa2^2 / mu^2.
    """
    return kap.kappa ** 2 + kap.kappa2 ** 2 + (kap.kappa1 * kap.kappa2 / mu) ** 2


def sk_of(kap: LipschitzBounds, mu: float) -> float:
    """The velocity weight of (44).

    Parameters
    ----------
    kap : LipschitzBounds
    mu : float

    Returns
    -------
    float
        sk = sqrt(kappa1^2 + mu^2), so that W3 = sk^2 S'S + Pc'Pc.
    """
    return math.sqrt(kap.kappa1 ** 2 + mu ** 2)


# --- the Schur complement both inequalities use ---------------------------------------------------

def schur_of_quadratic(r: Route, linear, x, g):
    """The LMI form of a Riccati inequality  Lin + X G G' X <= 0:

        [[Lin,   X G],
         [G' X,  -I ]] <= 0,

    equivalent to it by the Schur complement (the (2,2) block -I is negative definite). Linear in
    X when Lin is affine in X.

    Parameters
    ----------
    r : Route
        The algebra (synth.lmi): cvxpy, PICOS or numpy.
    linear : route expression (k, k)
    x : route expression (k, k), symmetric
    g : route expression (k, j)

    Returns
    -------
    The (k + j) x (k + j) block matrix, in the route's algebra.
    """
    xg = r.mm(x, g)
    return r.block([[linear, xg], [r.t(xg), -r.eye(xg.shape[1])]])


# --- (44): the state-feedback Riccati inequality --------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Ari44:
    """The data of (44): At, B1B1', W1_0 = DD' - B2 Rn^{-1} B2' (W1 = t B1B1' + W1_0 with
    t = gamma^-2), S, Pc = (I - D12 Rn^{-1} D12')C1 (so C1'(I - ...)C1 = Pc'Pc, the projector is
    idempotent) and Rn = (nu D12)'(nu D12)."""
    a_tilde: np.ndarray
    b1b1: np.ndarray
    w1_0: np.ndarray
    s: np.ndarray
    pc: np.ndarray
    rn: np.ndarray

    def w3(self, sk: float) -> np.ndarray:
        """W3 = sk^2 S'S + Pc'Pc."""
        return sk ** 2 * self.s.T @ self.s + self.pc.T @ self.pc

    def lhs(self, p1: np.ndarray, t: float, sk: float) -> np.ndarray:
        """The left-hand side of (44) as printed, on numbers: At'P1 + P1 At + W3 + P1 W1 P1."""
        return (self.a_tilde.T @ p1 + p1 @ self.a_tilde + self.w3(sk)
                + p1 @ (t * self.b1b1 + self.w1_0) @ p1)


def ari44(em: ErrorModel) -> Ari44:
    """The data of (44) from the error model (completing the square in K, Lemma 3).

    Parameters
    ----------
    em : ErrorModel

    Returns
    -------
    Ari44
    """
    rn = em.D12.T @ em.D12
    a_tilde = em.A - em.B2 @ np.linalg.solve(rn, em.D12.T @ em.C1)
    projector = np.eye(em.D12.shape[0]) - em.D12 @ np.linalg.solve(rn, em.D12.T)
    w1_0 = em.D @ em.D.T - em.B2 @ np.linalg.solve(rn, em.B2.T)
    return Ari44(a_tilde, em.B1 @ em.B1.T, w1_0, em.S, projector @ em.C1, rn)


def lmi44(r: Route, a44: Ari44, q1, t, sk, delta: float):
    """(LMI-44): the congruence of (44) by Q1 = P1^{-1} and its Schur complement,

        [[At Q1 + Q1 At' + t B1B1' + W1_0 + delta I,  Q1 L3],
         [L3' Q1,                                      -I   ]] <= 0,    L3 = [sk S', Pc'],

    which is  At Q1 + Q1 At' + W1 + Q1 W3 Q1 + delta I <= 0  with W3 = L3 L3'. Linear in Q1 and
    in t = gamma^-2; delta (the spec's lmi_margin) makes (44) strict.

    Parameters
    ----------
    r : Route
    a44 : Ari44
    q1 : route expression (2n, 2n), symmetric
    t, sk : scalars of the route (numbers, cvxpy Parameters or variables)
    delta : float

    Returns
    -------
    The block matrix of (LMI-44) in the route's algebra.
    """
    m = a44.a_tilde.shape[0]
    linear = r.he(r.mm(a44.a_tilde, q1)) + t * a44.b1b1 + a44.w1_0 + delta * r.eye(m)
    l3 = r.block([[sk * a44.s.T, a44.pc.T]])
    return schur_of_quadratic(r, linear, q1, l3)


def riccati44(a44: Ari44, t: float, sk: float, delta: float) -> np.ndarray | None:
    """The least P1 of (44) with margin delta, by its Riccati equation: what SDP44 returns.

    The maximal Q1 of (LMI-44) (SDP44) is, in P1 = Q1^{-1}, the stabilising solution of

        At'P + P At + W3 + P Wd P = 0,     Wd = t B1B1' + W1_0 + delta I,

    (docs, section 5; the least P of the inequality is the stabilising root, as for the scalar
    2 a p + w3 + wd p^2 <= 0). With H = [[At, Wd], [-W3, -At']], the stable invariant subspace
    [U1; U2] of H (ordered real Schur form) gives P = U2 U1^{-1}, and At + Wd P is then Hurwitz.
    Wd is indefinite (delta I in the position block), so this is not an LQR equation and the
    Schur method is used rather than a solver that assumes R > 0.

    Parameters
    ----------
    a44 : Ari44
    t, sk : float
        gamma^-2 and sqrt(kappa1^2 + mu^2).
    delta : float
        The spec's lmi_margin.

    Returns
    -------
    ndarray (2n, 2n) or None
        None when H has eigenvalues on the imaginary axis or the root is not positive definite
        (then (LMI-44) has no solution at this margin: gamma is at or below its infimum).
    """
    m = a44.a_tilde.shape[0]
    wd = t * a44.b1b1 + a44.w1_0 + delta * np.eye(m)
    hamiltonian = np.block([[a44.a_tilde, wd], [-a44.w3(sk), -a44.a_tilde.T]])
    try:
        _, z, stable = scipy.linalg.schur(hamiltonian, output="real", sort="lhp")
    except np.linalg.LinAlgError:          # eigenvalues on the imaginary axis to rounding
        return None
    u1, u2 = z[:m, :m], z[m:, :m]
    if stable != m or np.linalg.cond(u1) > 1e12:
        return None
    p1 = sym(np.linalg.solve(u1.T, u2.T).T)
    return p1 if min_eig(p1) > 0.0 else None


# --- steps 6-7: from P1 to the data of (45) --------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Ari45:
    """The data of (45) at one P1: the gains that P1 fixes and W2 = W2t - s Omega'Omega, s = 1/eps
    (s = 0, eps = infinity, is the observer without the gain (47b), phi = 0)."""
    K: np.ndarray              # (47a)
    A_gamma: np.ndarray        # (46c)
    M: np.ndarray              # (18b), independent of phi
    Psi: np.ndarray            # (46a)
    Omega: np.ndarray          # (46b)
    w2_tilde: np.ndarray       # W2 without the -Omega'Omega/eps term
    g_r2: np.ndarray           # sqrt(t + 1) R2, so (t + 1) R2R2' = g_r2 g_r2'

    def w2(self, s: float) -> np.ndarray:
        """W2 of (45) at s = 1/eps."""
        return self.w2_tilde - s * self.Omega.T @ self.Omega

    def lhs(self, q2: np.ndarray, s: float) -> np.ndarray:
        """The left-hand side of (45) as printed, on numbers, at s = 1/eps:
        Q2 W2 Q2 + Q2 Psi' + Psi Q2 + (gamma^-2 + 1) R2R2'."""
        return q2 @ self.w2(s) @ q2 + q2 @ self.Psi.T + self.Psi @ q2 + self.g_r2 @ self.g_r2.T


def ari45(em: ErrorModel, a44: Ari44, kap: LipschitzBounds, mu: float, t: float, p1: np.ndarray) -> Ari45:
    """The data of (45) once (44) has given P1: K (47a), A_g (46c), M (18b), Psi, Omega (46a-b),
    W2 without its eps term, and sqrt(t + 1) R2 (t = gamma^-2).

    Parameters
    ----------
    em : ErrorModel
    a44 : Ari44
    kap : LipschitzBounds
    mu : float
        The Young parameter of (31).
    t : float
        gamma^-2.
    p1 : ndarray (2n, 2n)
        A solution of (44).

    Returns
    -------
    Ari45
    """
    coupling = em.B2.T @ p1 + em.D12.T @ em.C1                     # B2'P1 + D12'C1
    k = -np.linalg.solve(a44.rn, coupling)                          # (47a)
    a_gamma = em.A + t * em.B1 @ em.B1.T @ p1                       # (46c)
    m = np.vstack([np.zeros_like(em.R2), np.linalg.inv(em.R2)])     # (18b)
    psi = em.R @ a_gamma @ m                                        # (46a)
    omega = em.C2 @ a_gamma @ m                                     # (46b)
    cm = coupling @ m
    w2_tilde = sym(cm.T @ np.linalg.solve(a44.rn, cm) + kappa_e(kap, mu) * m.T @ m)
    return Ari45(k, a_gamma, m, psi, omega, w2_tilde, math.sqrt(t + 1.0) * em.R2)


def lmi45(r: Route, w2, psi, g_r2, p2, delta: float):
    """(LMI-45): the congruence of (45) by P2 = Q2^{-1} and its Schur complement,

        [[W2 + Psi'P2 + P2 Psi + delta I,  P2 gR2],
         [gR2'P2,                          -I    ]] <= 0,     gR2 = sqrt(gamma^-2 + 1) R2,

    which is  W2 + Psi'P2 + P2 Psi + (gamma^-2 + 1) P2 R2R2'P2 + delta I <= 0. Linear in P2 and
    in s = 1/eps (W2 is affine in s).

    Parameters
    ----------
    r : Route
    w2, psi, g_r2 : route expressions (n, n)
        W2 (possibly affine in a variable s), Psi and gR2 (numbers or cvxpy Parameters).
    p2 : route expression (n, n), symmetric
    delta : float

    Returns
    -------
    The block matrix of (LMI-45) in the route's algebra.
    """
    linear = w2 + r.he(r.mm(r.t(psi), p2)) + delta * r.eye(p2.shape[0])
    return schur_of_quadratic(r, linear, p2, g_r2)


# --- (45) along a ray of P2: the inequality the predictor solves in numpy -------------------------

@dataclasses.dataclass(frozen=True)
class Ray45:
    """(LMI-45) along the ray P2 = y Pi, Pi = (R2 R2')^{-1}, as a quadratic in y.

    By the Schur complement, (LMI-45) at P2 = y Pi and s = 1/eps reads F(y) - s Omega'Omega <= 0,

        F(y) = W2t + delta I + y he(Psi'Pi) + y^2 Pi gR2 gR2' Pi = F0 + y F1 + y^2 F2,

    and the observer weight R1 - a R2 (Psi -> Psi - a I) subtracts 2 a y Pi. F is read off the
    written-once `lmi45` (numpy route, s = 0) at y = 0, 1, 2, which is exact for a quadratic.
    The ray is where SDP45s's optimum lies whenever every block is a multiple of the identity
    (the catalog problems: docs, "The Riccati-equation predictor"); elsewhere a point of the ray
    is still a solution, so what the ray gives is sufficient and the SDP corrector closes the gap.
    """
    f0: np.ndarray
    f1: np.ndarray
    f2: np.ndarray
    pi: np.ndarray              # (R2 R2')^{-1}; P2 = y Pi
    omega_omega: np.ndarray     # Omega'Omega, positive definite (Omega = R2^{-1} for this plant)
    y_floor: float              # P2 = y Pi >= delta I  <=>  y >= delta / lambda_min(Pi)

    def f(self, y: float) -> np.ndarray:
        return self.f0 + y * self.f1 + y * y * self.f2

    def least_s(self) -> tuple[float, float]:
        """min over y >= y_floor of the least s with F(y) - s Omega'Omega <= 0.

        s(y) = lambda_max(F(y), Omega'Omega) is convex in y (F is matrix-convex, F2 >= 0), so
        the minimum is at the floor when s grows there and inside otherwise (bounded Brent).

        Returns
        -------
        (s, y) : tuple of float
        """
        low = np.linalg.cholesky(self.omega_omega)
        g = [_congruent_inverse(low, m) for m in (self.f0, self.f1, self.f2)]

        def s_of(y: float) -> float:
            return float(np.linalg.eigvalsh(g[0] + y * g[1] + y * y * g[2])[-1])

        def slope(y: float) -> float:
            _, vectors = np.linalg.eigh(g[0] + y * g[1] + y * y * g[2])
            v = vectors[:, -1]
            return float(v @ (g[1] + 2.0 * y * g[2]) @ v)

        y_hi = self.y_floor
        if slope(y_hi) >= 0.0:
            return s_of(y_hi), y_hi
        for _ in range(200):
            y_hi *= 2.0
            if slope(y_hi) >= 0.0:
                break
        res = optimize.minimize_scalar(s_of, bounds=(self.y_floor, y_hi), method="bounded",
                                       options={"xatol": 1e-12 * y_hi})
        return float(res.fun), float(res.x)

    def least_gain(self, s: float = 0.0) -> tuple[float, float]:
        """The least observer weight a (R1 -> R1 - a R2) with (LMI-45) on the ray, at s = 1/eps.

        F(y) - s Omega'Omega - 2 a y Pi <= 0  <=>  a >= a(y) = lambda_max(F(y) - s Omega'Omega, 2 y Pi).
        {y : a(y) <= a} is convex for every a (the left side is matrix-convex in y), so a(y) is
        quasi-convex: bounded Brent on log y, bracketed around the y that balances the 1/y and y
        terms (a(y) ~ F0/(2y) + F2 y/2 per direction).

        Returns
        -------
        (a, y) : tuple of float
        """
        low = np.linalg.cholesky(self.pi)
        g0 = _congruent_inverse(low, self.f0 - s * self.omega_omega)
        g1, g2 = _congruent_inverse(low, self.f1), _congruent_inverse(low, self.f2)

        def a_of(log_y: float) -> float:
            y = math.exp(log_y)
            return float(np.linalg.eigvalsh(g0 + y * g1 + y * y * g2)[-1]) / (2.0 * y)

        top0, top2 = abs(float(np.linalg.eigvalsh(g0)[-1])), float(np.linalg.eigvalsh(g2)[-1])
        y0 = math.sqrt(top0 / top2) if top0 > 0.0 and top2 > 0.0 else max(1.0, self.y_floor)
        lo, hi = math.log(max(self.y_floor, y0 * 1e-3)), math.log(max(self.y_floor, y0) * 1e3)
        res = optimize.minimize_scalar(a_of, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
        best = min((float(res.fun), float(res.x)), (a_of(lo), lo))
        return best[0], math.exp(best[1])


def _congruent_inverse(low: np.ndarray, m: np.ndarray) -> np.ndarray:
    """L^{-1} M L^{-T} (symmetric), for the generalised eigenvalues of (M, L L')."""
    x = np.linalg.solve(low, m)
    return sym(np.linalg.solve(low, x.T))


def ray45(a45: Ari45, em: ErrorModel, delta: float) -> Ray45:
    """The quadratic F(y) of (LMI-45) along P2 = y (R2 R2')^{-1} (`Ray45`).

    Parameters
    ----------
    a45 : Ari45
    em : ErrorModel
    delta : float
        The spec's lmi_margin.

    Returns
    -------
    Ray45
    """
    n = em.R2.shape[0]
    pi = sym(np.linalg.inv(em.R2 @ em.R2.T))

    def schur(y: float) -> np.ndarray:
        block = lmi45(lmi.NUMPY, a45.w2_tilde, a45.Psi, a45.g_r2, y * pi, delta)
        return sym(block[:n, :n] - block[:n, n:] @ np.linalg.solve(block[n:, n:], block[n:, :n]))

    f0, f1, f2 = schur(0.0), schur(1.0), schur(2.0)
    quadratic = 0.5 * (f2 - 2.0 * f1 + f0)
    return Ray45(f0, f1 - f0 - quadratic, quadratic, pi, sym(a45.Omega.T @ a45.Omega),
                 delta / float(np.linalg.eigvalsh(pi)[0]))


# --- the four SDPs, each stated once for every route ----------------------------------------------
#
# SDP44 and SDP45 pick the extremal solution of their inequality, which is unique: the maximal Q1
# (the least P1, the least conservative choice for (45)) and the maximal P2 (the least Q2, hence
# the smallest observer gain phi and the largest V_max). SDP44sup and SDP45s are the scalar
# searches: the infimum of gamma over all eps, and the least 1/eps at a given (gamma, mu).

def sdp44(a44: Ari44, delta: float) -> StatementFn:
    """SDP44: max tr Q1 s.t. (LMI-44) with margin delta, at the parameters t = gamma^-2 and
    sk = sqrt(kappa1^2 + mu^2) (`params44`). The maximiser is the stabilising solution Q1 of the
    Riccati equation, i.e. the least P1 = Q1^{-1} of (44) with its margin."""
    m = a44.a_tilde.shape[0]

    def build(r: Route) -> Statement:
        q1 = r.symmetric("Q1", m)
        t, sk = r.parameter("t", nonneg=True), r.parameter("sk", nonneg=True)
        return Statement("max", r.trace(q1), [r.le("(LMI-44)", lmi44(r, a44, q1, t, sk, delta), 0.0)])
    return build


def sdp44_sup(a44: Ari44) -> StatementFn:
    """SDP44sup: max t s.t. (LMI-44) with delta = 0, Q1 >= 0, t >= 0, at the parameter sk:
    gamma_infimum = t*^{-1/2}, the infimum of gamma over every eps > 0 (not attained)."""
    m = a44.a_tilde.shape[0]

    def build(r: Route) -> Statement:
        q1, t = r.symmetric("Q1", m), r.scalar("t")
        sk = r.parameter("sk", nonneg=True)
        return Statement("max", t, [r.le("(LMI-44), delta = 0", lmi44(r, a44, q1, t, sk, 0.0), 0.0),
                                    r.ge("Q1 >= 0", q1, 0.0), r.ge("t >= 0", t, 0.0)])
    return build


def params44(t: float, sk: float) -> dict[str, float]:
    """The parameter values of SDP44 (SDP44sup uses `sk` only).

    Parameters
    ----------
    t : float
        gamma^-2.
    sk : float
        sqrt(kappa1^2 + mu^2) (`sk_of`).

    Returns
    -------
    dict
        {"t": t, "sk": sk}, for `program.solve(params)` and `lmi.evaluate`.
    """
    return {"t": t, "sk": sk}


def sdp45_s(n: int, delta: float) -> StatementFn:
    """SDP45s: min s s.t. (LMI-45) with W2 = W2t - s Omega'Omega, P2 >= delta I (`params45_s`).

    s* is the least 1/eps for which (45) holds at this (gamma, mu). The floor on P2 bounds Q2 and
    phi, and keeps the optimum off the degenerate P2 = 0."""
    def build(r: Route) -> Statement:
        p2, s = r.symmetric("P2", n), r.scalar("s")
        w2 = r.parameter("W2t", (n, n), symmetric=True) - s * r.parameter("Omega'Omega", (n, n), PSD=True)
        return Statement("min", s, _constraints45(r, w2, p2, n, delta))
    return build


def sdp45(n: int, delta: float) -> StatementFn:
    """SDP45: max tr P2 s.t. (LMI-45) at W2 = W2(eps), P2 >= delta I (`params45`): the maximal
    P2, i.e. the least Q2 of (45)."""
    def build(r: Route) -> Statement:
        p2 = r.symmetric("P2", n)
        w2 = r.parameter("W2", (n, n), symmetric=True)
        return Statement("max", r.trace(p2), _constraints45(r, w2, p2, n, delta))
    return build


def _constraints45(r: Route, w2, p2, n: int, delta: float) -> list[lmi.Constraint]:
    psi, g_r2 = r.parameter("Psi", (n, n)), r.parameter("gR2", (n, n))
    return [r.le("(LMI-45)", lmi45(r, w2, psi, g_r2, p2, delta), 0.0),
            r.ge("P2 >= delta I", p2, delta * r.eye(n))]


def params45_s(a45: Ari45) -> dict[str, np.ndarray]:
    """The parameter values of SDP45s.

    Parameters
    ----------
    a45 : Ari45

    Returns
    -------
    dict
        W2t, Omega'Omega (symmetrised: cvxpy checks the symmetry of a symmetric Parameter), Psi, gR2.
    """
    return {"W2t": sym(a45.w2_tilde), "Omega'Omega": sym(a45.Omega.T @ a45.Omega), "Psi": a45.Psi,
            "gR2": a45.g_r2}


def params45(a45: Ari45, s: float) -> dict[str, np.ndarray]:
    """The parameter values of SDP45.

    Parameters
    ----------
    a45 : Ari45
    s : float
        1/eps (0: no observer gain (47b)).

    Returns
    -------
    dict
        W2 = W2(s) (symmetrised), Psi, gR2.
    """
    return {"W2": sym(a45.w2(s)), "Psi": a45.Psi, "gR2": a45.g_r2}


class InnerSdps:
    """The four SDPs on one backend, counted.

    cvxpy compiles each statement once (its parameters make the compiled problem re-usable, DPP)
    and re-solves it along the outer search; PICOS rebuilds it per solve (it has no parameters)
    and solves it with CVXOPT's LDL KKT solver (PICOS_CVXOPT_OPTIONS).
    """

    def __init__(self, a44: Ari44, n: int, delta: float, backend: str, solver: str):
        self.p44 = lmi.program(backend, sdp44(a44, delta), solver)
        self.p44_sup = lmi.program(backend, sdp44_sup(a44), solver)
        self.p45_s = lmi.program(backend, sdp45_s(n, delta), solver)
        self.p45 = lmi.program(backend, sdp45(n, delta), solver)
        self.options = PICOS_CVXOPT_OPTIONS if backend == "picos" and solver == "cvxopt" else {}
        self.solves, self.iterations = 0, 0

    def _solve(self, program, params: Mapping[str, Any]) -> lmi.Solution:
        solution = program.solve(params, **self.options)
        self.solves += 1
        self.iterations += solution.report.iterations or 0
        return solution

    def q1_of_44(self, t: float, sk: float) -> tuple[SolverReport, np.ndarray | None]:
        """SDP44: (report, maximal Q1), Q1 None when the solver gave no usable answer."""
        solution = self._solve(self.p44, params44(t, sk))
        return solution.report, _usable(solution, "Q1")

    def t_sup_of_44(self, sk: float) -> tuple[SolverReport, float | None]:
        """SDP44sup: (report, sup t = gamma_infimum^-2)."""
        solution = self._solve(self.p44_sup, {"sk": sk})
        return solution.report, _usable(solution, "t")

    def s_of_45(self, a45: Ari45) -> tuple[SolverReport, float | None]:
        """SDP45s: (report, least s = 1/eps)."""
        solution = self._solve(self.p45_s, params45_s(a45))
        return solution.report, _usable(solution, "s")

    def p2_of_45(self, a45: Ari45, s: float) -> tuple[SolverReport, np.ndarray | None]:
        """SDP45 at s = 1/eps: (report, maximal P2)."""
        solution = self._solve(self.p45, params45(a45, s))
        return solution.report, _usable(solution, "P2")


def _usable(solution: lmi.Solution, name: str):
    """The variable's value when the solver answered optimal or inaccurate with finite values."""
    if solution.report.status not in (OPTIMAL, INACCURATE) or solution.values is None:
        return None
    value = solution.values[name]
    return sym(value) if isinstance(value, np.ndarray) else float(value)


# --- steps 10-12: the controller (47) and the closed-loop check (22a) -------------------------------

@dataclasses.dataclass(frozen=True)
class Controller:
    """The reduced-order controller (9) with the gains (47)."""
    K: np.ndarray
    N: np.ndarray
    L: np.ndarray
    F: np.ndarray
    M: np.ndarray
    E: np.ndarray
    Theta: np.ndarray
    phi: np.ndarray

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, raw: Mapping) -> "Controller":
        """From published numbers (lists of rows)."""
        return cls(**{f.name: np.array(raw[f.name], dtype=float) for f in dataclasses.fields(cls)})


def controller(em: ErrorModel, a45: Ari45, q2: np.ndarray, s: float) -> Controller:
    """The gains (47) with Z = 0: phi = Q2 Omega'/(2 eps) = (s/2) Q2 Omega' (47b), Theta, M, E by Lemma 1 (18),
    N = Theta A_g M (47c), L = Theta A_g E (47d), F = Theta B2 (47e); K from `ari45` (47a).

    Parameters
    ----------
    em : ErrorModel
    a45 : Ari45
    q2 : ndarray (n, n)
        Q2 = P2^{-1}, a solution of (45).
    s : float
        1/eps; 0 gives phi = 0 (the observer gain is then R1's alone).

    Returns
    -------
    Controller
    """
    phi = 0.5 * s * q2 @ a45.Omega.T                                # (47b)
    theta, m, e = lemma1_mE(em, phi)                                # (18a-c)
    n_mat = theta @ a45.A_gamma @ m                                 # (47c), Z = 0
    l_mat = theta @ a45.A_gamma @ e                                 # (47d)
    f_mat = theta @ em.B2                                           # (47e)
    return Controller(a45.K, n_mat, l_mat, f_mat, m, e, theta, phi)


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    """The linear part of the closed loop (14)-(15) in X = [x; e]: Xdot = A X + B wbar + beta, v = C X."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    @property
    def spectral_radius_rad_s(self) -> float:
        """max |eig A|: the fastest mode of the loop (what sets a sampling rate), in rad/s."""
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))


def closed_loop(em: ErrorModel, ctrl: Controller) -> ClosedLoop:
    """(15a-c) from a controller's own matrices (nothing assumed about how they were made):

        A11 = A + B2 K,  A12 = B2 K M,  A21 = N Theta + L C2 + F K - Theta A - Theta B2 K,
        A22 = N + (F - Theta B2) K M,   B = [B1; -Theta B1],   C = [C1 + nu D12 K, nu D12 K M].

    With the gains (47) A21 = Theta (A_g - A) and A22 = Theta A_g M, whatever Z (F = Theta B2 + Z,
    N = Theta A_g M - Z K M, L = Theta A_g E - Z K E): Z leaves the closed loop unchanged (docs,
    "Which weights are free").

    Parameters
    ----------
    em : ErrorModel
    ctrl : Controller

    Returns
    -------
    ClosedLoop
    """
    a, b2, b1, c2 = em.A, em.B2, em.B1, em.C2
    k, m = ctrl.K, ctrl.M
    a11 = a + b2 @ k
    a12 = b2 @ k @ m
    a21 = ctrl.N @ ctrl.Theta + ctrl.L @ c2 + ctrl.F @ k - ctrl.Theta @ a - ctrl.Theta @ b2 @ k
    a22 = ctrl.N + (ctrl.F - ctrl.Theta @ b2) @ k @ m
    return ClosedLoop(np.block([[a11, a12], [a21, a22]]),                   # (15a)
                      np.vstack([b1, -ctrl.Theta @ b1]),                     # (15b)
                      np.hstack([em.C1 + em.D12 @ k, em.D12 @ k @ m]))       # (15c)


def lhs_22a(em: ErrorModel, kap: LipschitzBounds, mu: float, gamma: float, ctrl: Controller,
            p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """The left-hand side of (22a) built from the closed loop (15) of a controller,

        A'P + PA + C'C + gamma^-2 P B B'P + diag(P1 DD'P1 + (kappa1^2 + mu^2) S'S,
                                                 P2 Theta D D'Theta' P2 + kappa_e M'M),

    P = diag(P1, P2). Independent of the splitting into (44)-(45): it proves the dissipation
    inequality of Lemma 2 for the published controller itself (and Q12 = 0 numerically).

    Parameters
    ----------
    em : ErrorModel
    kap : LipschitzBounds
    mu, gamma : float
    ctrl : Controller
    p1, p2 : ndarray

    Returns
    -------
    ndarray (3n, 3n)
    """
    loop = closed_loop(em, ctrl)
    d, m = em.D, ctrl.M
    p = np.block([[p1, np.zeros((p1.shape[0], p2.shape[1]))], [np.zeros((p2.shape[0], p1.shape[1])), p2]])
    td = ctrl.Theta @ d
    extra = np.block([
        [p1 @ d @ d.T @ p1 + (kap.kappa1 ** 2 + mu ** 2) * em.S.T @ em.S, np.zeros((p1.shape[0], p2.shape[1]))],
        [np.zeros((p2.shape[0], p1.shape[1])), p2 @ td @ td.T @ p2 + kappa_e(kap, mu) * m.T @ m]])
    return (loop.A.T @ p + p @ loop.A + loop.C.T @ loop.C + p @ loop.B @ loop.B.T @ p / gamma ** 2
            + extra)


def v_max(p1: np.ndarray, p2: np.ndarray, spec: RobotOfbSpec) -> float:
    """The level of the domain D (36b).

    Parameters
    ----------
    p1, p2 : ndarray
        The storage function's blocks, V(X) = x'P1x + e'P2e (36a).
    spec : RobotOfbSpec

    Returns
    -------
    float
        V_max = min(lambda_min(P1) delta_v^2, lambda_min(P2) delta_e^2): V <= V_max implies
        |q~dot| <= delta_v and |e| <= delta_e.
    """
    return min(min_eig(p1) * spec.delta_v_rad_s ** 2, min_eig(p2) * spec.delta_e_rad_s ** 2)


# --- the outer search -------------------------------------------------------------------------------
#
# docs/zasadzinski.md, "The outer search". The search itself runs on the Riccati-equation predictor
# (numpy: `riccati44` for (44), `Ray45` for (45); a few milliseconds a point, about a tenth of one
# SDP solve). The SDPs then confirm the boundary it predicts (the corrector, usually one SDP44 and
# one SDP45s) and make the design (SDP44, SDP45), which `check` certifies.

@dataclasses.dataclass(frozen=True)
class DesignPoint:
    """Where the design is made."""
    gamma: float
    mu: float
    gamma_at_epsilon_min: float | None   # the boundary gamma*(mu) at eps_min (None: gamma fixed, weights)
    s: float                             # 1/eps: 1/eps_min, or 0 in the weights search (phi = 0)
    observer_gain: float = 0.0           # a: the design's R1 is the spec's R1 - a R2 (weights search)


def _log_excess(s: float | None, eps_min: float) -> float:
    """log(s eps_min): <= 0 where (45) holds at eps_min. s None (no solution of (44) or (45)):
    +INFEASIBLE_LOG; s <= 0 ((45) holds at every eps > 0): -INFEASIBLE_LOG."""
    if s is None:
        return INFEASIBLE_LOG
    if s <= 0.0:
        return -INFEASIBLE_LOG
    return max(-INFEASIBLE_LOG, min(INFEASIBLE_LOG, math.log(s * eps_min)))


class Predictor:
    """(44) and (45) at a point without an SDP: P1 by `riccati44` (what SDP44 returns), the least
    1/eps along the ray of `Ray45` (what SDP45s returns when its optimum is on the ray, an upper
    bound otherwise). Cached per point. `offset` is added to the excess: the SDP corrector sets it
    to what the SDPs measured beyond the prediction."""

    def __init__(self, spec: RobotOfbSpec, em: ErrorModel, a44: Ari44, kap: LipschitzBounds, gamma_inf: float):
        self.spec, self.em, self.a44, self.kap, self.gamma_inf = spec, em, a44, kap, gamma_inf
        self.mu_log_bounds = (math.log(kap.mu_opt / MU_RANGE), math.log(kap.mu_opt * MU_RANGE))
        self.offset = 0.0
        self.evaluations = 0
        self._p1: dict[tuple[float, float], np.ndarray | None] = {}
        self._s: dict[tuple[float, float], float | None] = {}
        self.observers: dict[tuple[float, float], Any] = {}      # the weights search's, per point

    def p1(self, gamma: float, mu: float) -> np.ndarray | None:
        key = (gamma, mu)
        if key not in self._p1:
            self._p1[key] = riccati44(self.a44, gamma ** -2, sk_of(self.kap, mu), self.spec.lmi_margin)
        return self._p1[key]

    def data45(self, gamma: float, mu: float, em: ErrorModel | None = None) -> Ari45 | None:
        p1 = self.p1(gamma, mu)
        return None if p1 is None else ari45(em or self.em, self.a44, self.kap, mu, gamma ** -2, p1)

    def excess(self, gamma: float, mu: float) -> float:
        """log(s eps_min) + offset, s the least 1/eps of (45) on the ray: <= 0 where (44) and (45)
        hold at (gamma, mu, eps_min). Decreases with gamma (docs, "The outer search")."""
        key = (gamma, mu)
        if key not in self._s:
            self.evaluations += 1
            a45 = self.data45(gamma, mu)
            self._s[key] = None if a45 is None else ray45(a45, self.em, self.spec.lmi_margin).least_s()[0]
        return _log_excess(self._s[key], self.spec.epsilon_min) + self.offset

    def boundary(self, mu: float, gamma_hi: float | None = None) -> float | None:
        """gamma*(mu), the least gamma with excess <= 0 (Brent), None if none up to GAMMA_HI_MAX.
        Below the infimum (44) has no solution (excess +INFEASIBLE_LOG), so the bracket's low end
        is the infimum itself or a point found infeasible."""
        hi = gamma_hi if gamma_hi is not None else 2.0 * self.gamma_inf
        lo = self.gamma_inf
        while self.excess(hi, mu) > 0.0:
            lo, hi = hi, 2.0 * hi
            if hi > GAMMA_HI_MAX:
                return None
        near = max(lo, (1.0 - BRACKET_REL) * hi)
        if self.excess(near, mu) > 0.0:
            lo = near
        return optimize.brentq(lambda g: self.excess(g, mu), lo, hi, xtol=1e-15, rtol=GAMMA_RTOL, maxiter=200)

    def best_mu(self, objective: Callable[[float], float], around: float | None = None,
                xatol_log: float = MU_XATOL_LOG) -> float:
        """argmin over mu of objective(mu): on the whole range (a grid of MU_GRID points in log mu,
        then bounded Brent between the best point's neighbours), or near `around` (a factor
        MU_LOCAL either side, bounded Brent)."""
        lo, hi = self.mu_log_bounds
        if around is None:
            grid = np.linspace(lo, hi, MU_GRID)
            values = [objective(math.exp(x)) for x in grid]
            i = int(np.argmin(values))
            lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, MU_GRID - 1)]
        else:
            lo, hi = max(lo, math.log(around / MU_LOCAL)), min(hi, math.log(around * MU_LOCAL))
        res = optimize.minimize_scalar(lambda x: objective(math.exp(x)), bounds=(lo, hi), method="bounded",
                                       options={"xatol": xatol_log})
        return math.exp(res.x)


def _predicted_boundary(spec: RobotOfbSpec, pred: Predictor, report: Callable[[str, int, int], None]
                        ) -> tuple[float, float] | None:
    """min over mu of gamma*(mu) on the predictor, by coordinate rounds: mu minimises the excess at
    the current gamma (globally on the first round, near the last mu after), then gamma moves down
    to the root at that mu. At the optimum the root is stationary in mu, so errors in mu cost gamma
    only to second order; the rounds stop when a round lowers gamma by less than ROUND_RTOL.
    gamma*(mu) is quasi-convex here (docs: proof and a grid check), the grid is the safeguard."""
    if spec.mu is not None:
        gamma = pred.boundary(spec.mu)
        return None if gamma is None else (gamma, spec.mu)
    mu = pred.kap.mu_opt
    gamma = pred.boundary(mu)
    mu = pred.best_mu(lambda m: pred.excess(gamma if gamma is not None else GAMMA_HI_MAX, m))
    for round_ in range(MAX_ROUNDS):
        report("outer search: Riccati predictor, rounds", round_ + 1, MAX_ROUNDS)
        gamma_next = pred.boundary(mu, gamma)
        if gamma_next is None:
            return None
        if gamma is not None and gamma - gamma_next <= ROUND_RTOL * gamma:
            return min(gamma, gamma_next), mu
        gamma = gamma_next
        mu = pred.best_mu(lambda m: pred.excess(gamma, m), around=mu)
    return gamma, mu


def sdp_excess(sdps: InnerSdps, pred: Predictor, gamma: float, mu: float) -> float:
    """log(s* eps_min) by the SDPs themselves: SDP44 (least P1), then SDP45s (least 1/eps).

    Parameters
    ----------
    sdps : InnerSdps
    pred : Predictor
        For the problem data (error model, (44), the kappas, eps_min).
    gamma, mu : float

    Returns
    -------
    float
        What `Predictor.excess` predicts (without its offset), measured; +-INFEASIBLE_LOG as there.
    """
    _, q1 = sdps.q1_of_44(gamma ** -2, sk_of(pred.kap, mu))
    if q1 is None or min_eig(q1) <= 0.0:
        return INFEASIBLE_LOG
    a45 = ari45(pred.em, pred.a44, pred.kap, mu, gamma ** -2, sym(np.linalg.inv(q1)))
    _, s = sdps.s_of_45(a45)
    return _log_excess(s, pred.spec.epsilon_min)


def _mu_search(spec: RobotOfbSpec, pred: Predictor, sdps: InnerSdps, report: Callable[[str, int, int], None]
               ) -> DesignPoint | None:
    """The paper's structure (R1 as given, eps = eps_min): gamma minimised over mu, or mu chosen
    for a fixed gamma. The predicted boundary is confirmed by the SDPs: where they measure an
    excess the prediction did not have (P2 off the ray), the predictor is shifted by it and
    re-run (at most CORRECTOR_STEPS times). The point kept is the one where prediction and SDPs
    agree (to CORRECTOR_TOL, i.e. to the SDP solver's accuracy: its excess may then be +1e-8), else
    the last the SDPs found feasible, else the last one tried; the design is made (1 +
    gamma_margin_rel) above it and certified there."""
    s_min = 1.0 / spec.epsilon_min
    if spec.gamma is not None:
        if spec.mu is not None or pred.p1(spec.gamma, pred.kap.mu_opt) is None:
            return DesignPoint(spec.gamma, spec.mu or pred.kap.mu_opt, None, s_min)   # the final SDPs decide
        return DesignPoint(spec.gamma, pred.best_mu(lambda m: pred.excess(spec.gamma, m)), None, s_min)
    kept = last = None
    for step in range(CORRECTOR_STEPS):
        found = _predicted_boundary(spec, pred, report)
        if found is None:
            break
        last = found
        measured, predicted = sdp_excess(sdps, pred, *found), pred.excess(*found)
        report("SDP corrector", step + 1, CORRECTOR_STEPS)
        if abs(measured - predicted) <= CORRECTOR_TOL:
            kept = found
            break
        if measured <= 0.0:
            kept = found
        if abs(measured) >= INFEASIBLE_LOG:
            break
        pred.offset += measured - predicted
    kept = kept or last
    if kept is None:
        return None
    gamma, mu = kept
    return DesignPoint(gamma * (1.0 + spec.gamma_margin_rel), mu, gamma, s_min)


# --- the weights search -------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ObserverDesign:
    """The weights search at one (gamma, mu): the least observer weight a with (45) at phi = 0,
    plus the design margin, and the spectral radius of the closed loop it gives."""
    gain: float
    bandwidth_rad_s: float


def observer_design(pred: Predictor, gamma: float, mu: float) -> ObserverDesign | None:
    """`_observer_design`, cached on the predictor per (gamma, mu)."""
    key = (gamma, mu)
    if key not in pred.observers:
        pred.observers[key] = _observer_design(pred, gamma, mu)
    return pred.observers[key]


def _observer_design(pred: Predictor, gamma: float, mu: float) -> ObserverDesign | None:
    """R1 -> R1 - a R2 with a the least weight for which (LMI-45) holds at s = 0 (eps = infinity,
    phi = 0) on the ray, raised by gamma_margin_rel; the closed loop (15) of the resulting
    controller (K from the predictor's P1) and its spectral radius.

    Parameters
    ----------
    pred : Predictor
    gamma, mu : float

    Returns
    -------
    ObserverDesign or None
        None where (44) has no solution.
    """
    a45 = pred.data45(gamma, mu)
    if a45 is None:
        return None
    pred.evaluations += 1
    least, _ = ray45(a45, pred.em, pred.spec.lmi_margin).least_gain()
    gain = least + pred.spec.gamma_margin_rel * max(abs(least), 1.0)
    em = with_observer_gain(pred.em, gain)
    # R1 -> R1 - a R2 moves only Psi = R A_g M, by -a I (the top block of A_g M is R2^{-1})
    shifted = dataclasses.replace(a45, Psi=a45.Psi - gain * np.eye(a45.Psi.shape[0]))
    ctrl = controller(em, shifted, np.eye(em.R2.shape[0]), 0.0)
    return ObserverDesign(gain, closed_loop(em, ctrl).spectral_radius_rad_s)


def _bandwidth(pred: Predictor, gamma: float, mu: float) -> float:
    design = observer_design(pred, gamma, mu)
    return math.inf if design is None else design.bandwidth_rad_s


def _weights_search(spec: RobotOfbSpec, pred: Predictor, report: Callable[[str, int, int], None]
                    ) -> DesignPoint | str:
    """min gamma such that some mu gives a closed loop no faster than bandwidth_max_rad_s, with the
    whole observer gain in R1 (phi = 0, eps = infinity >= eps_min) -- or, with gamma fixed, the
    mu of the slowest closed loop at that gamma. The bandwidth grows as gamma falls toward the
    infimum (K and the observer gain grow without bound there), so the least gamma is a root
    (Brent) of  min_mu bandwidth(gamma, mu) = bound (1 - BANDWIDTH_SLACK_REL).

    Returns
    -------
    DesignPoint, or a sentence saying why there is none (status infeasible).
    """
    bound = spec.bandwidth_max_rad_s
    levels = [0]
    last_mu: list[float | None] = [None]

    def best(gamma: float, around_last: bool = True) -> tuple[float, float]:
        """(mu, bandwidth) of the slowest loop at gamma: mu on the whole range the first time,
        near the last level's mu afterwards (the optimum moves smoothly with gamma)."""
        levels[0] += 1
        report("weights search: gamma levels", levels[0], max(levels[0], WEIGHTS_BUDGET))
        if spec.mu is not None:
            return spec.mu, _bandwidth(pred, gamma, spec.mu)
        around = last_mu[0] if around_last else None
        mu = pred.best_mu(lambda m: _bandwidth(pred, gamma, m), around=around, xatol_log=BANDWIDTH_MU_XATOL_LOG)
        last_mu[0] = mu
        return mu, _bandwidth(pred, gamma, mu)

    if spec.gamma is not None:
        gamma = spec.gamma
        mu, bandwidth = best(gamma)
        if not math.isfinite(bandwidth):
            return f"(44) has no solution at gamma = {gamma:g} (the infimum is {pred.gamma_inf:.6g})"
        if bound is not None and bandwidth > bound:
            return (f"at gamma = {gamma:g} the slowest closed loop has bandwidth {bandwidth:.4g} rad/s "
                    f"> bandwidth_max_rad_s = {bound:g}")
    else:
        target = bound * (1.0 - BANDWIDTH_SLACK_REL)
        hi = 2.0 * pred.gamma_inf
        while best(hi)[1] > target:
            hi *= 2.0
            if hi > GAMMA_HI_MAX:
                return (f"no gamma up to {GAMMA_HI_MAX:g} gives a closed loop slower than "
                        f"bandwidth_max_rad_s = {bound:g} (the limit as gamma grows is above it)")
        # at and below the infimum (44) has no solution: a large finite excess keeps Brent's steps finite
        gamma = optimize.brentq(lambda g: min(best(g)[1], NO_DESIGN_RAD_S) - target, pred.gamma_inf, hi,
                                xtol=1e-15, rtol=WEIGHTS_GAMMA_RTOL, maxiter=200)
        mu, bandwidth = best(gamma, around_last=False)      # the whole mu range once more, at the root
        if bandwidth > bound:
            return (f"the slowest loop at the root gamma = {gamma:.6g} has bandwidth {bandwidth:.6g} rad/s "
                    f"> bandwidth_max_rad_s = {bound:g} (mu search not converged)")
    design = observer_design(pred, gamma, mu)
    return DesignPoint(gamma, mu, None, 0.0, design.gain)


# --- synthesize -------------------------------------------------------------------------------------

def synthesize(spec: RobotOfbSpec, options: SolveOptions) -> Synthesis:
    """Design the reduced-order controller: the outer search, then (44) and (45) at the design point.

    Parameters
    ----------
    spec : RobotOfbSpec
    options : SolveOptions
        Backend ("cvxpy" or "picos"), solver, progress callback.

    Returns
    -------
    Synthesis
        The solver's verdict on the final SDPs; the controller (47) and the certificate
        (gamma, gamma_infimum, gamma_at_epsilon_min, P1, P2, mu, the kappas, V_max, ...), whose
        margins `check` computes.
    """
    solver = check_backend(options, KIND.backends, KIND.name)
    backend = options.backend or KIND.default_backend
    started = time.perf_counter()
    em = error_model(spec)                                               # step 1
    kap = lipschitz_bounds(spec)                                         # step 2
    a44 = ari44(em)
    sdps = InnerSdps(a44, spec.n, spec.lmi_margin, backend, solver)

    # The infimum over every eps > 0: (45) can always be met by a small enough eps when Omega has
    # full column rank (here Omega = R2^{-1}), so only (44) bounds gamma from below.
    # Its value nu / sqrt(1 - nu^2) does not depend on mu (docs/zasadzinski.md, "The outer
    # search"), so one SDP at mu_opt gives it for every mu the search visits.
    mu_for_inf = spec.mu if spec.mu is not None else kap.mu_opt
    sup_report, t_sup = sdps.t_sup_of_44(sk_of(kap, mu_for_inf))
    if t_sup is None or t_sup <= 0.0:
        return _failed(spec, kap, backend, solver, sup_report, sdps, started, "sdp44_sup")
    gamma_inf = t_sup ** -0.5
    pred = Predictor(spec, em, a44, kap, gamma_inf)

    options.report("outer search", 0, 1)
    if spec.search == "weights":                                         # docs, "The weights search"
        point = _weights_search(spec, pred, options.report)
        if isinstance(point, str):
            return _infeasible(spec, kap, backend, solver, sdps, started, point)
    else:                                                                # steps 3-5, 7-9 (repeated)
        point = _mu_search(spec, pred, sdps, options.report)
        if point is None:
            # (45) fails at eps_min for every gamma tried: the final SDP at the largest gamma says so.
            point = DesignPoint(GAMMA_HI_MAX, mu_for_inf, None, 1.0 / spec.epsilon_min)
    em_design = with_observer_gain(em, point.observer_gain)

    # The design: solve (44) and (45) once more at the chosen point; `check` certifies it.
    options.report("design", 0, 2)
    report44, q1 = sdps.q1_of_44(point.gamma ** -2, sk_of(kap, point.mu))     # step 4
    p1 = sym(np.linalg.inv(q1)) if q1 is not None and min_eig(q1) > 0.0 else None
    extras = {"gamma_infimum": gamma_inf, "gamma_at_epsilon_min": point.gamma_at_epsilon_min}
    if p1 is None:
        return _verdict(spec, kap, point, backend, solver, report44, None, sdps, started, extras)
    a45 = ari45(em_design, a44, kap, point.mu, point.gamma ** -2, p1)   # steps 6-7
    report45, p2 = sdps.p2_of_45(a45, _s_for_p2(point, a45, em_design, spec.lmi_margin))   # step 8
    options.report("design", 1, 2)
    if p2 is None or min_eig(p2) <= 0.0:
        return _verdict(spec, kap, point, backend, solver, report44, report45, sdps, started, extras)
    ctrl = controller(em_design, a45, sym(np.linalg.inv(p2)), point.s)  # steps 10-12
    loop = closed_loop(em_design, ctrl)

    solver_status = worst(report44.status, report45.status)
    certificate = {
        "gamma": point.gamma, **extras, "sdp_solves": sdps.solves, "predictor_evaluations": pred.evaluations,
        "gamma_margin_rel": spec.gamma_margin_rel, "search": spec.search,
        "P1": p1, "P2": p2, "mu": point.mu, "mu_opt": kap.mu_opt,
        "kappa": kap.kappa, "kappa1": kap.kappa1, "kappa2": kap.kappa2, "kappa_e": kappa_e(kap, point.mu),
        "nu": spec.nu, "epsilon": 1.0 / point.s if point.s > 0.0 else None, "epsilon_inverse": point.s,
        "R1": em_design.R[:, :spec.n], "observer_gain_extra": point.observer_gain,
        "V_max": v_max(p1, p2, spec),
        "state_feedback_abscissa": spectral_abscissa(em.A + em.B2 @ ctrl.K),
        "observer_abscissa": spectral_abscissa(ctrl.N),
        "bandwidth_rad_s": loop.spectral_radius_rad_s,
        "conditioning": conditioning(p1, p2, ctrl),
    }
    options.report("design", 2, 2)
    report = _combined_report(backend, solver, report44, report45, sdps, started, solver_status)
    return Synthesis(solver_status, ctrl.to_dict(), certificate, report)


def _s_for_p2(point: DesignPoint, a45: Ari45, em: ErrorModel, delta: float) -> float:
    """The 1/eps at which SDP45 picks P2. In the mu search it is the design's (phi depends on Q2).
    In the weights search phi = 0 and P2 is only in the proof: the largest P2 of (LMI-45) at s = 0
    would sit on the boundary of its margin delta, so SDP45 is posed at half the room the design
    has, s = s_least / 2 < 0 (the ray's least 1/eps, negative there), and (45) at eps = infinity
    then holds with a margin of that room, not of delta alone (docs, "The weights search")."""
    if point.s > 0.0:
        return point.s
    least, _ = ray45(a45, em, delta).least_s()
    return 0.5 * min(least, 0.0)


def conditioning(p1: np.ndarray, p2: np.ndarray, ctrl: Controller) -> dict[str, float]:
    """The numbers of the gamma-conditioning trade-off (docs, "The weights search"): condition
    numbers of P1 and P2, 2-norms of K, of the observer's total gain phi - R1 (= -Theta_1), of L."""
    n = ctrl.K.shape[0]
    return {"P1": float(np.linalg.cond(p1)), "P2": float(np.linalg.cond(p2)),
            "K_norm": float(np.linalg.norm(ctrl.K, 2)), "observer_gain_norm": float(np.linalg.norm(ctrl.Theta[:, :n], 2)),
            "L_norm": float(np.linalg.norm(ctrl.L, 2))}


def check(spec: RobotOfbSpec, controller: Mapping, certificate: Mapping) -> Proof:
    """The numpy proof of a published design, at its gamma, mu, 1/eps and R1:

    - (44) on P1 < 0 and (45) on Q2 = P2^{-1} < 0, the paper's inequalities as printed;
    - (22a) < 0 rebuilt from the published controller (K, N, L, F, M, E, Theta) and P1, P2:
      the dissipation inequality of Lemma 2 for this controller, whatever produced it;
    - (11) [M E][Theta; C2] = I to rounding (`lemma1_margin`), which (22a) presumes;
    - P1 > 0, P2 > 0;
    - with a `bandwidth_max_rad_s` in the spec: the closed loop's spectral radius within it.

    Parameters
    ----------
    spec : RobotOfbSpec
    controller : mapping
        The published controller {K, N, L, F, M, E, Theta, phi} (lists of rows).
    certificate : mapping
        The published certificate (gamma, mu, P1, P2; epsilon_inverse and R1 when present,
        else 1/epsilon_min and the spec's R1).

    Returns
    -------
    Proof
        One margin per claim; `margin` is the worst of them.
    """
    em, kap = error_model(spec), lipschitz_bounds(spec)
    a44 = ari44(em)
    gamma, mu = float(certificate["gamma"]), float(certificate["mu"])
    s = float(certificate.get("epsilon_inverse", 1.0 / spec.epsilon_min))
    r1 = np.array(certificate.get("R1", spec.R1), dtype=float)
    em_design = dataclasses.replace(em, R=np.hstack([r1, spec.R2])) if r1.shape == spec.R1.shape else em
    t = gamma ** -2
    p1 = np.array(certificate["P1"], dtype=float)
    p2 = np.array(certificate["P2"], dtype=float)
    ctrl = Controller.from_dict(controller)
    a45 = ari45(em_design, a44, kap, mu, t, p1)
    margins = [
        negative_definite("(44) on P1", a44.lhs(p1, t, sk_of(kap, mu))),
        negative_definite("(45) on Q2 = P2^-1", a45.lhs(sym(np.linalg.inv(p2)), s)),
        negative_definite("(22a) from the controller", lhs_22a(em, kap, mu, gamma, ctrl, p1, p2)),
        lemma1_margin(em, ctrl),
        positive_definite("P1 > 0", p1), positive_definite("P2 > 0", p2)]
    if spec.bandwidth_max_rad_s is not None:
        margins.append(at_most(BANDWIDTH, closed_loop(em, ctrl).spectral_radius_rad_s, spec.bandwidth_max_rad_s))
    return Proof.of(margins)


BANDWIDTH = "closed-loop bandwidth max|eig A| <= bandwidth_max_rad_s"


def lemma1_margin(em: ErrorModel, ctrl: Controller) -> Margin:
    """(11), [M E] [Theta; C2] = I, to rounding: the closed loop (15) behind (22a) and the exact
    position reconstruction qhat = q behind kappa (42a) both rest on it, and (22a) does not read E.

    The claim is  ||[M E][Theta; C2] - I||_max <= PROOF_RTOL ||[M E]||_2 ||[Theta; C2]||_2  (the
    rounding of a product of these sizes); its margin is the residual in units of that bound,
    minus one, so it is about -1 for a controller built by (18) and positive for a wrong E or M."""
    left = np.hstack([ctrl.M, ctrl.E])
    right = np.vstack([ctrl.Theta, em.C2])
    if left.shape != (right.shape[1], right.shape[0]):
        return Margin(LEMMA1, math.inf)
    residual = float(np.abs(left @ right - np.eye(left.shape[0])).max())
    scale = PROOF_RTOL * float(np.linalg.norm(left, 2) * np.linalg.norm(right, 2))
    return at_most(LEMMA1, residual / scale if scale > 0 else math.inf, 1.0)


LEMMA1 = "(11) [M E][Theta; C2] = I, residual / rounding bound"


KIND = Kind(
    name="robot-reduced-order-ofb",
    summary="reduced-order output feedback for robot manipulators (Zasadzinski et al., ARIs 44-45)",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check, spec_type=RobotOfbSpec,
)


def _combined_report(backend: str, solver: str, r44: SolverReport, r45: SolverReport | None, sdps: InnerSdps,
                     started: float, status: Status) -> SolverReport:
    raw = f"ari44={r44.status_raw}" + (f"; ari45={r45.status_raw}" if r45 is not None else "")
    raw += f"; {sdps.solves} SDPs in the outer search and design"
    return SolverReport(backend, solver, time.perf_counter() - started, sdps.iterations, raw, status)


def _infeasible(spec, kap, backend, solver, sdps, started, reason: str) -> Synthesis:
    """The weights search found no design within the bound: infeasible, with the reason."""
    certificate = {"gamma": None, "sdp_solves": sdps.solves, "kappa": kap.kappa, "kappa1": kap.kappa1,
                   "kappa2": kap.kappa2, "nu": spec.nu, "reason": reason}
    report = SolverReport(backend, solver, time.perf_counter() - started, sdps.iterations,
                          f"weights search: {reason}", Status.INFEASIBLE)
    return Synthesis(Status.INFEASIBLE, {}, certificate, report)


def _verdict(spec, kap, point, backend, solver, r44, r45, sdps, started, extras) -> Synthesis:
    """No design at this point: infeasible (or error) as the final SDPs say."""
    status = worst(r44.status, r45.status) if r45 is not None else Status(r44.status)
    if status in (OPTIMAL, INACCURATE):
        status = Status.ERROR     # a solver answered but returned no usable positive definite matrix
    certificate = {"gamma": point.gamma, **extras, "sdp_solves": sdps.solves, "mu": point.mu, "kappa": kap.kappa,
                   "kappa1": kap.kappa1, "kappa2": kap.kappa2, "nu": spec.nu, "epsilon": spec.epsilon_min}
    return Synthesis(status, {}, certificate, _combined_report(backend, solver, r44, r45, sdps, started, status))


def _failed(spec, kap, backend, solver, report, sdps, started, what) -> Synthesis:
    raw = f"{what}={report.status_raw}"
    status = report.status if report.status in (Status.INFEASIBLE, Status.ERROR) else Status.ERROR
    return Synthesis(status, {}, {"kappa": kap.kappa, "kappa1": kap.kappa1, "kappa2": kap.kappa2, "nu": spec.nu},
                     SolverReport(backend, solver, time.perf_counter() - started, sdps.iterations, raw, status))
