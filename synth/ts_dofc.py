"""Kind `ts-hinf-dofc`: H-infinity dynamic output feedback for Takagi-Sugeno models.

Source: Zerar, "Linear fractional transformation based H-infinity output stabilization for
Takagi-Sugeno fuzzy models", Mediterranean Journal of Measurement and Control 4(3), eq. 1-37;
re-derived in docs/fuzzy.md (the transcription's eq. 24-30 are inconsistent, section 5 there).

The plant is a T-S model  xdot = sum_i h_i (A_i x + B_i u),  y = sum_i h_i C_i x  (eq. 20-21).
Two linear weights shape the objective (eq. 3-4): W_e on the tracking error e = w - y and W_u on
the control u. Stacking x~ = [x_e; x_u; x] gives the extended T-S model (eq. 5, 22)

    x~dot = sum_i h_i (A~_i x~ + B~2_i u) + B~1 w,
    v     = sum_i h_i C~1_i x~ + D~11 w + D~12 u,         v = [W_e e; W_u u],
    y_c   = sum_i h_i C~2_i x~ + D~21 w,

with  A~_i = [[A_e, 0, -B_e C_i], [0, A_u, 0], [0, 0, A_i]],  B~1 = [B_e; 0; 0],
B~2_i = [0; B_u; B_i],  C~1_i = [[C_e, 0, -D_e C_i], [0, C_u, 0]],  D~11 = [D_e; 0],
D~12 = [0; D_u]. What the controller is fed (`controller_input`, docs/fuzzy.md section 2):

    "e" (default, Fig. 1):  y_c = e = w - y:  C~2_i = [0, 0, -C_i],  D~21 = I;
    "y" (eq. 5 literally):  y_c = y:          C~2_i = [0, 0, C_i],   D~21 = 0,

and with "y" no controller can touch the map w -> v_1 = W_e w, so gamma >= ||W_e||_inf.

The controller is eq. 23 (full order n_c = dim x~):

    xc_dot = sum_ijk h_i h_j h_k Ac_ijk xc + sum_jk h_j h_k Bc_jk y_c,
    u      = sum_jk  h_j h_k Cc_jk xc     + sum_k h_k Dc_k y_c.

Bounded real lemma + the linearising change of variables (docs/fuzzy.md section 3, eq. 16-18,
24-25; M = Y, N = Y^-1 - X so that N M' = I - X Y):

    Dh_k = Dc_k,   Bh_jk = N Bc_jk + X B2_j Dc_k,   Ch_jk = Cc_jk M' + Dc_k C2_j Y,
    Ah_ijk = N Ac_ijk M' + N Bc_jk C2_i Y + X B2_i Cc_jk M' + X (A_i + B2_j Dc_k C2_i) Y,

turn the closed-loop condition into sum_ijk h_i h_j h_k Upsilon_ijk < 0 with Upsilon_ijk affine
in (X, Y, Ah, Bh, Ch, Dh, eta = gamma^2) (`upsilon`, the bounded-real matrix of eq. 15 after the
congruence diag(Pi1, I, I)):

    [[A_i Y + B2_i Ch_jk + (.)',                        *,                        *,        *],
     [Ah_ijk + (A_i + B2_j Dh_k C2_i)',   X A_i + Bh_jk C2_i + (.)',              *,        *],
     [(B1 + B2_j Dh_k D21)',              (X B1 + Bh_jk D21)',               -eta I,        *],
     [C1_i Y + D12 Ch_jk,                 C1_i + D12 Dh_k C2_i,   D11 + D12 Dh_k D21,      -I]]

plus [[Y, I], [I, X]] > 0 (P > 0, `coupling`). The triple sum is made finite by a relaxation
(eq. 26-30, corrected in docs/fuzzy.md section 4): `none` (every Upsilon_ijk < 0), `zerar`
(eq. 26 applied to (j, k): Upsilon_ijj < 0, Upsilon_ijk + Upsilon_ikj < 0 for k < j),
`permutation` (for each multiset {i, j, k} the sum over its distinct permutations < 0), `polya`
(Polya's theorem of degree `polya_degree`, Sala and Arino 2007: asymptotically exact).

Lyapunov function (`lyapunov`, docs/fuzzy.md section 13). "common" (eq. 9): one P for every
membership. "fuzzy": V = xi' P(h) xi with P(h) = sum_k h_k P_k, obtained by letting X depend on
the memberships, X(h) = sum_k h_k X_k, with Y common and the factors M = Y, N(h) = Y^-1 - X(h).
Then Pi1 = [[Y, I], [Y, 0]] is constant, Pi1' Pdot Pi1 = diag(0, Xdot) and the only new term of
Upsilon_ijk is Xdot = sum_k hdot_k X_k in its (2, 2) block -- affine, so the LMIs are imposed at
the vertices of the rates |hdot_k| <= phi (`membership_rate_bound`), and the controller needs
no hdot (Apkarian and Adams, "Advanced gain-scheduling techniques for uncertain systems",
IEEE TCST 6(1), 1998: one of X, Y constant). The bound holds only where the closed loop keeps
|hdot_k| <= phi; the certificate states an invariant level set of V inside that region
(`invariant_region`), and the gain is certified for disturbances that keep the loop there.

Each of these is written once over a route of synth.lmi: `statement` (the program) and
`lmi_matrices` (the numpy re-check, the same functions on the numpy algebra) evaluate the same
`upsilon`, `rate_term` and `coupling`.

gamma (docs/fuzzy.md section 7). Every LMI is affine in the variables and eta = gamma^2 jointly,
so gamma^2 is minimised in one SDP (`Programs.minimise`: min eta s.t. the LMIs <= 0), and the
design is made in a second at gamma = (1 + gamma_margin_rel) gamma_opt (`Programs.centre`:
max t s.t. LMIs <= -t I, coupling >= t I, X, Y <= R I): the most interior point there. On the
cvxpy route both are one compilation of the program's affine maps (synth.lmi_affine). The solver's
optimum is not a proof: the design point counts only when numpy finds every LMI negative
definite on its own numbers (`lmis_hold`), and the certified gamma_min is the lowest level numpy
proves on the segment between the design point and the solver's optimum (`lower_by_combination`:
the proven set is convex). If the design point cannot be proven, the old bisection on gamma
(`search_gamma`) takes over from there. The controller is recovered by the inverse change of
variables; the proof is `check`, the margins of synth.proof on the published controller (the
pipeline runs it; nothing here calls a point proven).
"""
from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import time
from typing import Any

import numpy as np

from synth import lmi
from synth.backends import SolveOptions, SolverReport, check_backend
from synth.errors import SolverError, SpecError
from synth.kinds import Kind, Synthesis
from synth.lmi import NUMPY, Route, Statement, bounded_real
from synth.lmi_affine import AffineProgram
from synth.output_feedback import GeneralizedPlant, bounded_real_ofb, recover
from synth.proof import Margin, Proof, at_most, negative_definite
from synth.spec import check_fields, choice, matrix, number, to_jsonable
from synth.status import Status
from synth.ts_model import (TSModel, membership_rate_vertices, model_to_dict, parse_model, polya_terms,
                            premise_slopes)

RELAXATIONS = ("none", "zerar", "permutation", "polya")
CONTROLLER_INPUTS = ("e", "y")
LYAPUNOV_FORMS = ("common", "fuzzy")

DEFAULT_RELAXATION = "zerar"
DEFAULT_POLYA_DEGREE = 2
MAX_POLYA_DEGREE = 8              # (r + 3 + d choose 3 + d) conditions, each of r^3 terms at most
MIN_T = 0.0                       # min eta imposes the LMIs <= -MIN_T I (non-strict: an infimum)
REGION_GRID = 201                 # samples per premise weight of the invariant-region bound
DEFAULT_GAMMA_MARGIN = 0.01       # design 1 % above the infimum: a finite, well-conditioned point
DEFAULT_LYAPUNOV_BOUND = 1e5      # X, Y <= R I keeps the fixed-gamma program bounded
DEFAULT_GAMMA_REL_TOL = 1e-4      # bisection stops when gamma_hi / gamma_lo - 1 < tol
BISECTION_MAX_STEPS = 60
BRACKET_MAX_STEPS = 16            # doubling / quadrupling steps before the bisection proper
COMBINATION_STEPS = 20            # bisection steps on the segment of lower_by_combination
CLOSED_LOOP_GRID = 21             # samples per premise weight of the closed-loop re-check
# Size limits, refused at parse time: the program has r^3 matrices Ah_ijk of size N x N and up to
# r^3 LMIs of size 2N + q + (q + m), N = dim x~ (r = 4 is already 64 of each).
MAX_RULES = 4
MAX_EXTENDED_STATES = 16
# Clarabel settings tried in turn at every gamma until the numpy re-check proves the point
# (docs/fuzzy.md section 7). Clarabel's default Ruiz equilibration misjudges this badly spread
# program (weight poles at -0.0025 and -1000 rad/s): it can report "optimal" with t* < 0 where the
# unequilibrated solve finds, and numpy proves, t* > 0; the unequilibrated solve in turn stops
# "almost solved" at the default 1e-8 tolerances. The objective t only centres the point -- the
# proof is the numpy re-check -- so trying several settings cannot make a wrong claim.
CLARABEL_ATTEMPTS = (
    {"equilibrate_enable": False, "tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-6},
    {},
    {"equilibrate_enable": False},
)
# CVXOPT's default KKT solver stops on a singular KKT matrix here; cvxpy's "robust" one is tried next.
CVXOPT_ATTEMPTS = ({}, {"kktsolver": "robust"})
# Through PICOS, CVXOPT's KKT solver is chosen by name; "ldl" does not stop where "chol" does.
PICOS_ATTEMPTS = ({"cvxopt_kktsolver": "ldl"},)


def solver_attempts(backend: str, solver: str) -> tuple[dict, ...]:
    """The solver settings tried in turn at every gamma (the first the re-check proves is kept)."""
    if backend == "cvxpy":
        return {"CLARABEL": CLARABEL_ATTEMPTS, "CVXOPT": CVXOPT_ATTEMPTS}.get(solver, ({},))
    return PICOS_ATTEMPTS if solver == "cvxopt" else ({},)


# --- The typed spec ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class WeightSS:
    """A linear weight xdot = A x + B s, out = C x + D s (eq. 3-4) as state-space data."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


@dataclasses.dataclass(frozen=True)
class PlantRule:
    """Rule i of the plant itself, with where its membership is 1 (`vertex`: premise values)."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    vertex: dict
    membership: str


@dataclasses.dataclass(frozen=True)
class DofcSpec:
    """What the synthesis depends on (the digest's input); docs/fuzzy.md section 12.

    Attributes
    ----------
    model : dict
        The plant's T-S model (eq. 20-21) in its normalised JSON form (synth.ts_model).
    rules : tuple of PlantRule
        Derived from `model`: each rule's A, B, C, vertex and membership formula.
    weight_e, weight_u : WeightSS
        W_e on e = w - y and W_u on u (eq. 3-4), both stable.
    controller_input : str
        "e" (the controller is fed e = w - y) or "y".
    relaxation : str
        "none", "zerar" or "permutation" (section 4).
    gamma_margin_rel : float
        The design level gamma = (1 + gamma_margin_rel) gamma_min.
    lyapunov_bound : float
        R in X, Y <= R I.
    gamma_rel_tol : float
        Relative width at which the gamma bisection (the fallback, section 7) stops.
    polya_degree : int
        The degree of Polya's relaxation (relaxation "polya").
    lyapunov : str
        "common" (one P) or "fuzzy" (P(h) = sum_k h_k P_k, section 13).
    membership_rate_bound : float or None
        phi in |hdot_k| <= phi, the region of the fuzzy Lyapunov function (None: common).
    disturbance_peak_bound : float or None
        w_max in |w(t)| <= w_max, for the invariant region; None: half of phi's budget.
    """
    model: dict                 # the T-S model in its normalised JSON form (synth.ts_model)
    rules: tuple                # PlantRule per rule, in rule order (derived from `model`)
    weight_e: WeightSS
    weight_u: WeightSS
    controller_input: str = "e"
    relaxation: str = DEFAULT_RELAXATION
    gamma_margin_rel: float = DEFAULT_GAMMA_MARGIN
    lyapunov_bound: float = DEFAULT_LYAPUNOV_BOUND
    gamma_rel_tol: float = DEFAULT_GAMMA_REL_TOL
    polya_degree: int = DEFAULT_POLYA_DEGREE
    lyapunov: str = "common"
    membership_rate_bound: float | None = None
    disturbance_peak_bound: float | None = None

    @functools.cached_property
    def ts_model(self) -> TSModel:
        """The typed T-S model of `model`."""
        return parse_model(self.model, "model")


def _membership_text(model: TSModel, i: int) -> str:
    """h_i as a formula in the premises (the product of the sector weights of synth.ts_model)."""
    factors = []
    for prem, bit in zip(model.premises, model.rule_bits(i)):
        z = f"{prem.function}(x[{prem.state}])"
        width = prem.max - prem.min
        if bit == 0:
            factors.append(f"({z} - {prem.min:g})/{width:g}")
        else:
            factors.append(f"({prem.max:g} - {z})/{width:g}")
    return " * ".join(factors) if factors else "1"


def plant_rules(model: TSModel) -> tuple[PlantRule, ...]:
    """The plant's rules with their vertices and membership formulas (published in the spec)."""
    return tuple(
        PlantRule(rule.A, rule.B, rule.C,
                  {prem.name: float(z) for prem, z in zip(model.premises, model.vertex(i))},
                  _membership_text(model, i))
        for i, rule in enumerate(model.rules))


def _parse_weight(raw: Any, field: str, n_in: int) -> WeightSS:
    check_fields(raw, field, {"A", "B", "C", "D"})
    A = matrix(raw["A"], f"{field}.A", square=True)
    n = A.shape[0]
    B = matrix(raw["B"], f"{field}.B", rows=n, cols=n_in)
    C = matrix(raw["C"], f"{field}.C", cols=n, rows=n_in)
    D = matrix(raw["D"], f"{field}.D", rows=n_in, cols=n_in)
    if not lmi.is_hurwitz(A):
        # An unstable weight cannot be stabilised by any controller (its state is driven, never fed back).
        raise SpecError(f"{field}.A", f"the weight must be stable; eigenvalues {np.linalg.eigvals(A)}")
    return WeightSS(A, B, C, D)


SPEC_FIELDS = {"kind", "model", "weight_e", "weight_u"}
SPEC_OPTIONAL = {"controller_input", "relaxation", "gamma_margin_rel", "lyapunov_bound", "gamma_rel_tol",
                 "polya_degree", "lyapunov", "membership_rate_bound", "disturbance_peak_bound",
                 "rules", "description"}


def parse_spec(raw: Any) -> DofcSpec:
    """Validate a raw `ts-hinf-dofc` spec (docs/fuzzy.md section 12).

    Parameters
    ----------
    raw : dict
        `kind`, `model`, `weight_e`, `weight_u` and optionally `controller_input`, `relaxation`,
        `polya_degree`, `gamma_margin_rel`, `lyapunov_bound`, `gamma_rel_tol`, `lyapunov`,
        `membership_rate_bound` (required with lyapunov "fuzzy", refused without),
        `disturbance_peak_bound`, `description`; a normalised spec also carries `rules`, which
        must match the model.

    Returns
    -------
    DofcSpec

    Raises
    ------
    SpecError
        Naming the offending field; also for models beyond MAX_RULES rules or MAX_EXTENDED_STATES
        extended states.
    """
    check_fields(raw, "", SPEC_FIELDS, SPEC_OPTIONAL)
    model = parse_model(raw["model"], "model")
    if model.n_rules > MAX_RULES:
        raise SpecError("model.rules", f"{model.n_rules} rules: at most {MAX_RULES} (MAX_RULES; the program "
                        "has r^3 controller matrices)")
    for i, rule in enumerate(model.rules):
        for name in ("B1", "C1", "D11", "D12"):
            if rule.get(name) is not None:
                raise SpecError(f"model.rules[{i}].{name}",
                                "not used by ts-hinf-dofc: the performance channels are the weights")
    q, m = model.n_outputs, model.n_inputs
    weight_e = _parse_weight(raw["weight_e"], "weight_e", q)
    weight_u = _parse_weight(raw["weight_u"], "weight_u", m)
    extended = weight_e.A.shape[0] + weight_u.A.shape[0] + model.n_states
    if extended > MAX_EXTENDED_STATES:
        raise SpecError("model", f"{extended} extended states (plant and weights): at most "
                        f"{MAX_EXTENDED_STATES} (MAX_EXTENDED_STATES)")
    controller_input = choice(raw.get("controller_input", "e"), "controller_input", CONTROLLER_INPUTS)
    relaxation = choice(raw.get("relaxation", DEFAULT_RELAXATION), "relaxation", RELAXATIONS)
    gamma_margin = number(raw.get("gamma_margin_rel", DEFAULT_GAMMA_MARGIN), "gamma_margin_rel", low=0.0,
                          high=1.0, low_open=True)
    bound = number(raw.get("lyapunov_bound", DEFAULT_LYAPUNOV_BOUND), "lyapunov_bound", low=1.0,
                   high=1e12, low_open=True)
    tol = number(raw.get("gamma_rel_tol", DEFAULT_GAMMA_REL_TOL), "gamma_rel_tol", low=1e-9,
                 high=0.1)
    if tol >= gamma_margin:
        raise SpecError("gamma_rel_tol", f"must be below gamma_margin_rel ({gamma_margin}), got {tol}")
    degree = int(number(raw.get("polya_degree", DEFAULT_POLYA_DEGREE), "polya_degree", low=0,
                        high=MAX_POLYA_DEGREE, integer=True))
    lyapunov = choice(raw.get("lyapunov", "common"), "lyapunov", LYAPUNOV_FORMS)
    rate, peak = _parse_fuzzy_bounds(raw, lyapunov, model)
    rules = plant_rules(model)
    spec = DofcSpec(model_to_dict(model), rules, weight_e, weight_u, controller_input, relaxation,
                    gamma_margin, bound, tol, degree, lyapunov, rate, peak)
    if "rules" in raw:
        # A normalised spec (from an artifact) carries the derived rules: they must match the model.
        derived = to_jsonable([dataclasses.asdict(r) for r in rules])
        if to_jsonable(raw["rules"]) != derived:
            raise SpecError("rules", "do not match the rules of `model` (they are derived from it)")
    return spec


def _parse_fuzzy_bounds(raw: Any, lyapunov: str, model: TSModel) -> tuple[float | None, float | None]:
    """phi and w_max of a fuzzy Lyapunov function (section 13); both absent for a common one."""
    if lyapunov == "common":
        for name in ("membership_rate_bound", "disturbance_peak_bound"):
            if raw.get(name) is not None:
                raise SpecError(name, 'only a fuzzy Lyapunov function has it (lyapunov: "fuzzy")')
        return None, None
    if model.n_rules < 2:
        raise SpecError("lyapunov", "a fuzzy Lyapunov function needs at least two rules")
    if raw.get("membership_rate_bound") is None:
        raise SpecError("membership_rate_bound", "a fuzzy Lyapunov function needs the bound phi on |h_k dot|")
    rate = number(raw["membership_rate_bound"], "membership_rate_bound", low=0.0, low_open=True, high=1e6)
    for slope in premise_slopes(model):
        if not math.isfinite(slope.cap) and slope.curvature is None:
            raise SpecError("model.state_bounds", f"the premise on x[{slope.state}] has an unbounded slope: "
                            "give state bounds so that |h dot| can be bounded")
    peak = raw.get("disturbance_peak_bound")
    if peak is not None:
        peak = number(peak, "disturbance_peak_bound", low=0.0, high=1e6)
    return rate, peak


# --- The extended T-S model (eq. 22 / 34) ------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ExtendedRule:
    """Rule i of the extended plant x~ = [x_e; x_u; x]: the generalised plant of the H-inf problem."""
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D21: np.ndarray


def extended_rule(A: np.ndarray, B: np.ndarray, C: np.ndarray, weight_e: WeightSS,
                  weight_u: WeightSS, controller_input: str = "e") -> ExtendedRule:
    """Eq. 22 for one rule (A, B, C), with the measured channel of `controller_input`."""
    n, m, q = A.shape[0], B.shape[1], C.shape[0]
    ne, nu = weight_e.A.shape[0], weight_u.A.shape[0]
    N = ne + nu + n
    At = np.zeros((N, N))
    At[:ne, :ne] = weight_e.A
    At[:ne, ne + nu:] = -weight_e.B @ C          # x_e is driven by e = w - C x
    At[ne:ne + nu, ne:ne + nu] = weight_u.A
    At[ne + nu:, ne + nu:] = A
    B1 = np.zeros((N, q))
    B1[:ne] = weight_e.B
    B2 = np.zeros((N, m))
    B2[ne:ne + nu] = weight_u.B
    B2[ne + nu:] = B
    C1 = np.zeros((q + m, N))
    C1[:q, :ne] = weight_e.C
    C1[:q, ne + nu:] = -weight_e.D @ C
    C1[q:, ne:ne + nu] = weight_u.C
    D11 = np.vstack([weight_e.D, np.zeros((m, q))])
    D12 = np.vstack([np.zeros((q, m)), weight_u.D])
    if controller_input == "e":
        C2 = np.hstack([np.zeros((q, ne + nu)), -C])
        D21 = np.eye(q)
    else:
        C2 = np.hstack([np.zeros((q, ne + nu)), C])
        D21 = np.zeros((q, q))
    return ExtendedRule(At, B1, B2, C1, D11, D12, C2, D21)


def extended_rules(spec: DofcSpec) -> tuple[ExtendedRule, ...]:
    """Eq. 22 for every rule of the spec."""
    return tuple(extended_rule(r.A, r.B, r.C, spec.weight_e, spec.weight_u, spec.controller_input)
                 for r in spec.rules)


# --- Relaxations of the triple sum (eq. 26-30, corrected) ---------------------------------------


@dataclasses.dataclass(frozen=True)
class Condition:
    """One LMI of a relaxation: sum over `terms` of weight * Upsilon_ijk < 0."""
    name: str
    terms: tuple[tuple[float, tuple[int, int, int]], ...]

    @property
    def weight(self) -> float:
        """sum of the weights: how many times a term common to every Upsilon_ijk (the rate term
        of a fuzzy Lyapunov function) enters the condition."""
        return float(sum(w for w, _ in self.terms))


def _unit(groups) -> tuple[Condition, ...]:
    return tuple(Condition(" + ".join(f"U{i}{j}{k}" for i, j, k in g), tuple((1.0, t) for t in g)) for g in groups)


def relaxation_conditions(r: int, relaxation: str, polya_degree: int = DEFAULT_POLYA_DEGREE) -> tuple[Condition, ...]:
    """The finite LMI set that implies sum_ijk h_i h_j h_k Upsilon_ijk < 0 on the simplex.

    Every relaxation is sufficient (docs/fuzzy.md section 4): `none`, `zerar` and `permutation`
    collect terms with the same weight h_i h_j h_k; `polya` imposes the coefficients of
    (sum h)^d times the triple sum (synth.ts_model.polya_terms, normalised).
    """
    idx = range(r)
    if relaxation == "none":
        return _unit(((t,) for t in itertools.product(idx, idx, idx)))
    if relaxation == "zerar":
        # eq. 26 applied to the (j, k) pair, for every i: sum_i h_i [sum_j h_j^2 U_ijj
        # + sum_{k<j} h_j h_k (U_ijk + U_ikj)].
        groups = [((i, j, j),) for i in idx for j in idx]
        groups += [((i, j, k), (i, k, j)) for i in idx for j in idx for k in range(j)]
        return _unit(groups)
    if relaxation == "permutation":
        return _unit(tuple(sorted(set(itertools.permutations(ms))))
                     for ms in itertools.combinations_with_replacement(idx, 3))
    if relaxation == "polya":
        return tuple(Condition(f"Polya{polya_degree}[{','.join(map(str, alpha))}]", tuple(terms))
                     for alpha, _, terms in polya_terms(r, 3, polya_degree))
    raise ValueError(relaxation)


def printed_conditions(r: int) -> tuple[Condition, ...]:
    """Theorem 1 as printed (eq. 28-30). NOT sufficient (docs/fuzzy.md section 4): it pairs
    U_ijj with U_jii, whose weights h_i h_j^2 and h_j h_i^2 differ. Kept for the docs table."""
    idx = range(r)
    groups = [((i, i, i),) for i in idx]
    groups += [((i, j, j), (j, i, i)) for i in idx for j in range(i)]
    groups += [((i, j, k), (i, k, j)) for i in idx for j in idx for k in range(j)]
    return _unit(groups)


# --- The LMI problem: rules, relaxation, Lyapunov form --------------------------------------------


@dataclasses.dataclass(frozen=True)
class Lmis:
    """Everything the inequalities depend on besides the variables: the extended rules, the
    relaxation's conditions, the Lyapunov form, the rate vertices (fuzzy: the vertices of
    {|hdot_k| <= phi, sum hdot_k = 0}; common: one empty vertex) and R in X, Y <= R I."""
    rules: tuple[ExtendedRule, ...]
    conditions: tuple[Condition, ...]
    lyapunov: str = "common"
    rate_vertices: tuple = (None,)
    bound: float = DEFAULT_LYAPUNOV_BOUND

    @property
    def fuzzy(self) -> bool:
        return self.lyapunov == "fuzzy"


def lmis_of(spec: DofcSpec, relaxation: str | None = None) -> Lmis:
    """The LMI problem of a spec (optionally with another relaxation, for the docs table)."""
    rules = extended_rules(spec)
    conditions = relaxation_conditions(len(rules), relaxation or spec.relaxation, spec.polya_degree)
    if spec.lyapunov == "fuzzy":
        return Lmis(rules, conditions, "fuzzy", membership_rate_vertices(len(rules), spec.membership_rate_bound),
                    spec.lyapunov_bound)
    return Lmis(rules, conditions, "common", (None,), spec.lyapunov_bound)


# --- The inequalities, written once -------------------------------------------------------------


@dataclasses.dataclass
class LmiPoint:
    """The linearised variables: numbers (a solver's answer, a published controller's image), or
    a route's variables while a program is stated. X holds X_k per rule (the same matrix r
    times for a common Lyapunov function)."""
    X: list             # [k]
    Y: Any
    Dh: list            # [k]
    Ch: dict            # (j, k)
    Bh: dict            # (j, k)
    Ah: dict            # (i, j, k)
    eta: Any


def declare_point(r: Route, lmis: Lmis, eta) -> LmiPoint:
    """The variables (X or X_k, Y, Dh_k, Ch_jk, Bh_jk, Ah_ijk) on route r, named once for every
    route; on a `lmi.NumpyRoute` over a solver's values this reads its answer back."""
    rules = lmis.rules
    n_rules, size = len(rules), rules[0].A.shape[0]
    m, q = rules[0].B2.shape[1], rules[0].C2.shape[0]
    pairs = list(itertools.product(range(n_rules), repeat=2))
    if lmis.fuzzy:
        xs = [r.symmetric(f"X{k}", size) for k in range(n_rules)]
    else:
        xs = [r.symmetric("X", size)] * n_rules
    return LmiPoint(
        xs, r.symmetric("Y", size),
        [r.matrix(f"Dh{k}", (m, q)) for k in range(n_rules)],
        {(j, k): r.matrix(f"Ch{j},{k}", (m, size)) for j, k in pairs},
        {(j, k): r.matrix(f"Bh{j},{k}", (size, q)) for j, k in pairs},
        {(i, j, k): r.matrix(f"Ah{i},{j},{k}", (size, size))
         for i, j, k in itertools.product(range(n_rules), repeat=3)},
        eta)


def upsilon(r: Route, rules: tuple[ExtendedRule, ...], p: LmiPoint, i: int, j: int, k: int):
    """Upsilon_ijk of eq. 25 (re-derived, module docstring): rule i's plant with rule j's input
    matrix in the linearised bounded-real matrix of synth.output_feedback (the one the LTI kind
    hinf-output-feedback uses), [[L, PB, C'], [B'P, -eta I, D'], [C, D, -I]] of eq. 15 after the
    congruence diag(Pi1, I, I),

        L  = [[He(A_i Y + B2_i Ch_jk), *], [Ah_ijk + (A_i + B2_j Dh_k C2_i)', He(X_k A_i + Bh_jk C2_i)]],
        PB = [B1 + B2_j Dh_k D21; X_k B1 + Bh_jk D21],
        C  = [C1_i Y + D12 Ch_jk, C1_i + D12 Dh_k C2_i],     D = D11 + D12 Dh_k D21,

    X_k = X for a common Lyapunov function (every product carries distinct indices, so the triple
    sum is the blended matrix of X(h) = sum_k h_k X_k).
    """
    return bounded_real_ofb(r, rules[i], rules[j].B2, p.X[k], p.Y, p.Ah[i, j, k], p.Bh[j, k], p.Ch[j, k],
                            p.Dh[k], p.eta, 1.0)


def rate_term(r: Route, rules: tuple[ExtendedRule, ...], p: LmiPoint, rates):
    """Pi1' Pdot Pi1 = diag(0, Xdot, 0, 0) with Xdot = sum_k hdot_k X_k at the rate vertex `rates`
    (docs/fuzzy.md section 13), placed in the (2, 2) block of Upsilon; None for a common one."""
    if rates is None:
        return None
    size = rules[0].A.shape[0]
    total = 2 * size + rules[0].B1.shape[1] + rules[0].C1.shape[0]
    select = np.zeros((size, total))
    select[:, size:2 * size] = np.eye(size)
    xdot = None
    for k, rate in enumerate(rates):
        if rate != 0.0:
            xdot = rate * p.X[k] if xdot is None else xdot + rate * p.X[k]
    return r.zeros(total, total) if xdot is None else r.mm(r.mm(select.T, xdot), select)


def rate_label(rates) -> str:
    return "" if rates is None else " at hdot = (" + ", ".join(f"{v:+.6g}" for v in rates) + ")"


def condition_lmis(r: Route, lmis: Lmis, p: LmiPoint) -> list[tuple[str, Any]]:
    """(name, sum of weight * Upsilon_ijk [+ weight * rate term]) for every condition of the
    relaxation (at every rate vertex of a fuzzy Lyapunov function)."""
    cache: dict[tuple[int, int, int], Any] = {}
    out = []
    for rates in lmis.rate_vertices:
        extra = rate_term(r, lmis.rules, p, rates)
        for cond in lmis.conditions:
            total = None
            for weight, triple in cond.terms:
                if triple not in cache:
                    cache[triple] = upsilon(r, lmis.rules, p, *triple)
                term = cache[triple] if weight == 1.0 else weight * cache[triple]
                total = term if total is None else total + term
            if extra is not None:
                total = total + cond.weight * extra
            out.append((cond.name + rate_label(rates), total))
    return out


COUPLING = "coupling [[Y, I], [I, X]] > 0"


def coupling_name(lmis: Lmis, k: int) -> str:
    return f"coupling [[Y, I], [I, X{k}]] > 0" if lmis.fuzzy else COUPLING


def couplings(r: Route, lmis: Lmis, p: LmiPoint) -> list[tuple[str, Any]]:
    """[[Y, I], [I, X_k]] = Pi1' P_k Pi1 for each distinct X_k (> 0 iff every P_k > 0, so P(h) > 0)."""
    eye = r.eye(p.Y.shape[0])
    count = len(p.X) if lmis.fuzzy else 1
    return [(coupling_name(lmis, k), r.block([[p.Y, eye], [eye, p.X[k]]])) for k in range(count)]


def coupling(r: Route, p: LmiPoint):
    """[[Y, I], [I, X]] of a common Lyapunov function."""
    eye = r.eye(p.Y.shape[0])
    return r.block([[p.Y, eye], [eye, p.X[0]]])


def statement(lmis: Lmis, eta: str = "parameter", t_floor: float | None = None):
    """The program, with eta a parameter ("parameter", solved at given levels) or a variable
    ("variable", for min eta):

        max t  (or min eta)  s.t.  every condition <= -t I,  couplings >= t I,  X_k <= R I,  Y <= R I
                                   [and t >= t_floor].

    With eta a parameter it is always feasible (t may be negative); the LMIs hold strictly at
    this eta when t* > 0 -- which the search never takes on the solver's word (`lmis_hold`)."""
    def build(r: Route) -> Statement:
        level = r.parameter("eta", nonneg=True) if eta == "parameter" else r.scalar("eta")
        t = r.scalar("t")
        p = declare_point(r, lmis, level)
        size = p.Y.shape[0]
        constraints = [r.le(name, total, -t * r.eye(total.shape[0])) for name, total in condition_lmis(r, lmis, p)]
        constraints += [r.ge(name, c, t * r.eye(2 * size)) for name, c in couplings(r, lmis, p)]
        if lmis.fuzzy:
            constraints += [r.le(f"X{k} <= R I", x, lmis.bound * r.eye(size)) for k, x in enumerate(p.X)]
        else:
            constraints.append(r.le("X <= R I", p.X[0], lmis.bound * r.eye(size)))
        constraints.append(r.le("Y <= R I", p.Y, lmis.bound * r.eye(size)))
        if t_floor is not None:
            constraints.append(r.ge("t >= floor", t, t_floor))
        if eta == "parameter":
            return Statement("max", t, constraints)
        return Statement("min", level, constraints)
    return build


# --- The numpy re-check --------------------------------------------------------------------------


def lmi_matrices(lmis: Lmis, p: LmiPoint) -> dict[str, np.ndarray]:
    """The matrices that must be negative definite at a numeric point: every condition
    (symmetric part) and minus every coupling, evaluated by the same `condition_lmis` and
    `couplings` as the program. All are affine in (X_k, Y, Ah, Bh, Ch, Dh, eta) jointly."""
    mats = {name: lmi.sym(total) for name, total in condition_lmis(NUMPY, lmis, p)}
    mats.update({name: -c for name, c in couplings(NUMPY, lmis, p)})
    return mats


def lmi_margins(lmis: Lmis, p: LmiPoint) -> list[Margin]:
    """One margin (synth.proof) per matrix of `lmi_matrices`: negative = proven."""
    return [negative_definite(name, m) for name, m in lmi_matrices(lmis, p).items()]


def _finite(point: LmiPoint | None) -> bool:
    if point is None:
        return False
    arrays = [*point.X, point.Y, *point.Dh, *point.Ch.values(), *point.Bh.values(), *point.Ah.values()]
    return all(a is not None and np.all(np.isfinite(a)) for a in arrays)


def lmis_hold(lmis: Lmis, point: LmiPoint | None) -> bool:
    """The search's test of a point: every matrix of `lmi_matrices` has a negative largest
    eigenvalue, in numpy on the point's own numbers (never the solver's word).

    This is the synthesis's test, not the certificate's proof: `check` (the margins of
    synth.proof, lambda_max + PROOF_RTOL ||M|| < 0) re-checks the published design point."""
    return _finite(point) and all(lmi.max_eig(m) < 0.0 for m in lmi_matrices(lmis, point).values())


# --- The programs on one route -----------------------------------------------------------------------


class Programs:
    """The two programs of the synthesis on one route: `minimise` (min eta) and `centre(eta)`
    (max t at eta), each solved with `solver_attempts` in turn.

    On cvxpy (`compile="affine"`, the default) one `synth.lmi_affine.AffineProgram` of the
    statement with eta a variable serves both: compiled once, solved with the objective and the
    bounds t >= 0 (min eta) or eta <= eta_d (max t) as parameters. `compile="atoms"` states the
    programs on synth.lmi's cvxpy route instead (one Parameter-ised program for `centre`, one for
    `minimise`: what the synthesis did before, kept for the benchmark). PICOS rebuilds each per
    solve. `candidates` keeps every attempt's point of the last `centre`: the search combines
    failed ones with points that passed."""

    def __init__(self, backend: str, solver: str, lmis: Lmis, compile: str = "affine"):
        self.lmis, self.backend, self.solver = lmis, backend, solver
        self.attempts = solver_attempts(backend, solver)
        self.affine = backend == "cvxpy" and compile == "affine"
        self._programs: dict[str, Any] = {}
        self.candidates: list[LmiPoint] = []
        self.solves = 0

    def _program(self, name: str):
        """The program of `name` ("affine", "minimise" or "centre"), built on first use."""
        if name not in self._programs:
            if name == "affine":
                program = AffineProgram(statement(self.lmis, "variable"), self.solver, objective=("eta", "t"),
                                        lower_bounded=("t",), upper_bounded=("eta",))
            elif name == "minimise":
                program = lmi.program(self.backend, statement(self.lmis, "variable", MIN_T), self.solver)
            else:
                program = lmi.program(self.backend, statement(self.lmis, "parameter"), self.solver)
            self._programs[name] = program
        return self._programs[name]

    def _solve(self, which: str, eta: float | None, settings: dict) -> lmi.Solution:
        self.solves += 1
        if self.affine:
            program = self._program("affine")
            if which == "minimise":
                return program.solve({"eta": 1.0}, lower={"t": MIN_T}, upper={"eta": None}, **settings)
            return program.solve({"t": -1.0}, lower={"t": -1.0}, upper={"eta": eta}, **settings)
        program = self._program(which)
        return program.solve({} if which == "minimise" else {"eta": eta}, **settings)

    def _point(self, solution: lmi.Solution, eta: float | None) -> LmiPoint | None:
        if solution.values is None:
            return None
        level = float(solution.values["eta"]) if eta is None else eta
        return declare_point(lmi.NumpyRoute(solution.values), self.lmis, level)

    def minimise(self) -> tuple[SolverReport, LmiPoint | None]:
        """min eta s.t. the LMIs <= 0: the solver's optimum (an infimum, not a proof) and its point;
        the first attempt the solver calls optimal, else the last one that returned a point."""
        last = (None, None)
        for settings in self.attempts:
            solution = self._solve("minimise", None, settings)
            point = self._point(solution, None)
            if point is not None or last[1] is None:
                last = (solution.report, point)
            if solution.report.status == Status.OPTIMAL and point is not None:
                return last
        return last

    def centre(self, eta: float) -> tuple[SolverReport, LmiPoint | None]:
        """max t at eta = gamma^2: the report and the point of the attempt kept (the first that
        passes `lmis_hold` and converged, else the first that passed, else the last answer). On
        the affine program eta <= eta_d is imposed, and the point is evaluated at eta_d (a
        larger eta only makes the LMIs more negative)."""
        first_proven = last = None
        self.candidates = []
        for settings in self.attempts:
            solution = self._solve("centre", eta, settings)
            point = self._point(solution, eta)
            if point is not None:
                self.candidates.append(point)
            last = (solution.report, point)
            if lmis_hold(self.lmis, point):
                if solution.report.status == Status.OPTIMAL:
                    return last
                first_proven = first_proven or last
        return first_proven or last

    def solver_time_s(self) -> float | None:
        """The last solve's own solver time (cvxpy), None on PICOS."""
        program = self._programs.get("affine") or self._programs.get("centre") or self._programs.get("minimise")
        return None if program is None else program.solver_time_s()


# --- gamma: convex combinations and the bisection fallback -----------------------------------------


@dataclasses.dataclass
class GammaSearch:
    """What `search_gamma` found: the bracket [gamma_infeasible, gamma_min] and its points."""
    gamma_min: float            # smallest gamma whose LMIs passed `lmis_hold` in numpy
    gamma_infeasible: float     # largest gamma found not passing (the bracket's lower end)
    steps: int
    solves: list                # (gamma, mapped solver status, passed) per solve
    point: LmiPoint | None = None   # the point that passed at gamma_min (eta = gamma_min^2)
    combined: int = 0           # how many times a convex combination lowered the level
    from_combination: bool = False  # is `point` (at gamma_min) a convex combination of solver points


def combine_points(a: LmiPoint, b: LmiPoint, lam: float) -> LmiPoint:
    """(1 - lam) a + lam b in every variable and in eta."""
    f = lambda x, y: (1.0 - lam) * x + lam * y  # noqa: E731
    return LmiPoint([f(x, y) for x, y in zip(a.X, b.X)], f(a.Y, b.Y), [f(x, y) for x, y in zip(a.Dh, b.Dh)],
                    {k: f(a.Ch[k], b.Ch[k]) for k in a.Ch}, {k: f(a.Bh[k], b.Bh[k]) for k in a.Bh},
                    {k: f(a.Ah[k], b.Ah[k]) for k in a.Ah}, f(a.eta, b.eta))


def lower_by_combination(lmis: Lmis, proven_points, candidates, eta_best: float,
                         steps: int = COMBINATION_STEPS) -> LmiPoint | None:
    """A numpy-proven point below eta_best on a segment between a proven point and an unproven one.

    Every LMI is affine in the variables and eta *jointly*, so the proven set {(point, eta): all
    LMIs < 0} is convex, and on the segment (1 - lam) a + lam q from a proven a to an unproven q
    the proven lam form an interval [0, lam*). A solver point q that misses the LMIs by its
    accuracy (docs/fuzzy.md section 7) -- the optimum of min eta, or an answer at a gamma that
    failed -- still pulls the proven level below the proven point's. lam* is bisected on the
    precomputed matrices (the combination of the matrices is the matrix of the combination), and
    the chosen point is then re-checked from its own numbers with `lmis_hold` -- that check, not
    the bisection, decides."""
    best = None
    for q in candidates:
        if not _finite(q):
            continue
        mq = list(lmi_matrices(lmis, q).values())
        for a, ma in proven_points:
            target = best.eta if best is not None else eta_best
            if a.eta <= q.eta:
                continue
            lam_lo = max(0.0, (a.eta - target) / (a.eta - q.eta))   # lam below this: no gain
            if lam_lo >= 1.0:
                continue
            ok = lambda lam: all(lmi.max_eig((1.0 - lam) * x + lam * y) < 0.0  # noqa: E731
                                 for x, y in zip(ma, mq))
            if not ok(lam_lo):
                continue
            lam_hi = 1.0
            for _ in range(steps):
                mid = 0.5 * (lam_lo + lam_hi)
                if ok(mid):
                    lam_lo = mid
                else:
                    lam_hi = mid
            point = combine_points(a, q, lam_lo)
            if point.eta < target and lmis_hold(lmis, point):
                best = point
    return best


def bisection_steps(lo: float, hi: float, rel_tol: float) -> int:
    """Geometric bisection steps from the bracket [lo, hi] to hi / lo - 1 <= rel_tol."""
    if hi / lo - 1.0 <= rel_tol:
        return 0
    return max(0, math.ceil(math.log2(math.log(hi / lo) / math.log1p(rel_tol))))


def search_gamma(programs: Programs, lmis: Lmis, rel_tol: float, options: SolveOptions,
                 gamma_start: float = 1.0, combine: bool = True) -> GammaSearch:
    """Bisection (geometric) on gamma, the fallback of `synthesize` (and what it did before the
    minimise-then-centre path); a gamma counts as feasible only when the returned point passes
    `lmis_hold` in numpy. With `combine`, a gamma that failed is followed by
    `lower_by_combination`: a convex combination of an earlier passed point and the failed
    answers that passes itself lowers the upper end of the bracket.

    Progress: "gamma bracket" (at most BRACKET_MAX_STEPS solves), then "gamma bisection" with
    the number of steps the bracket needs (`bisection_steps`), known once it is found.

    Parameters
    ----------
    programs : Programs
        The programs on one route (`centre` at every gamma).
    lmis : Lmis
        The LMI problem the programs were stated with.
    rel_tol : float
        Stop when gamma_hi / gamma_lo - 1 < rel_tol.
    options : SolveOptions
        Its progress callback hears of every gamma tried.
    gamma_start : float
        The first gamma tried (then halved or quadrupled until the bracket is found).
    combine : bool
        Use `lower_by_combination` after failed solves.

    Returns
    -------
    GammaSearch
        gamma_min = inf when nothing up to 1e9 passed.
    """
    solves = []
    proven_points = []          # (point, its LMI matrices), every proven point so far
    state = {"best": None, "combined": 0, "from_combination": False}

    def matrices(point: LmiPoint) -> list[np.ndarray]:
        return list(lmi_matrices(lmis, point).values())

    def feasible(gamma: float) -> bool:
        report, point = programs.centre(gamma * gamma)
        ok = lmis_hold(lmis, point)
        solves.append((gamma, report.status, ok))
        if ok:
            proven_points.append((point, matrices(point)))
            state["best"], state["from_combination"] = point, False
        return ok

    def lowered() -> float | None:
        """After a failed solve: the gamma of a proven combination below hi, if one exists."""
        best = state["best"]
        if not combine or best is None:
            return None
        point = lower_by_combination(lmis, proven_points, programs.candidates, best.eta)
        if point is None:
            return None
        proven_points.append((point, matrices(point)))
        state["best"], state["from_combination"] = point, True
        state["combined"] += 1
        # rounded up, so gamma_min^2 >= the proven eta (a larger eta only helps the LMIs)
        return math.nextafter(math.sqrt(point.eta), math.inf)

    def bracket_report() -> None:
        options.report("gamma bracket", len(solves), BRACKET_MAX_STEPS)

    hi = gamma_start
    if feasible(hi):
        bracket_report()
        lo = hi / 2.0
        while feasible(lo):
            bracket_report()
            hi, lo = lo, lo / 2.0
            if lo < 1e-8:
                raise SolverError("gamma search: feasible down to gamma = 1e-8 (the problem is degenerate)")
        hi = lowered() or hi
    else:
        bracket_report()
        lo = hi
        hi = lo * 4.0
        while not feasible(hi):
            bracket_report()
            lo, hi = hi, hi * 4.0
            if hi > 1e9:
                return GammaSearch(math.inf, lo, len(solves), solves)
    steps, total = 0, bisection_steps(lo, hi, rel_tol)
    while hi / lo - 1.0 > rel_tol and steps < BISECTION_MAX_STEPS:
        mid = math.sqrt(lo * hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
            hi = lowered() or hi
        steps += 1
        # a combination can shrink the bracket faster than halving: the total never grows
        total = min(total, steps + bisection_steps(lo, hi, rel_tol)) if hi / lo - 1.0 > rel_tol else steps
        options.report("gamma bisection", steps, max(total, steps))
    return GammaSearch(hi, lo, len(solves), solves, state["best"], state["combined"],
                       state["from_combination"])


# --- Inverse change of variables and closed loop ------------------------------------------------


@dataclasses.dataclass
class FuzzyController:
    """The controller of eq. 23: Ac[i][j][k], Bc[j][k], Cc[j][k], Dc[k] (common Lyapunov function)."""
    Ac: list
    Bc: list
    Cc: list
    Dc: list

    @classmethod
    def from_json(cls, controller: dict) -> "FuzzyController":
        """The controller from its published form (nested lists of rows)."""
        arr = lambda m: np.atleast_2d(np.array(m, dtype=float))  # noqa: E731
        return cls([[[arr(a) for a in aj] for aj in ai] for ai in controller["Ac"]],
                   [[arr(b) for b in bj] for bj in controller["Bc"]],
                   [[arr(c) for c in cj] for cj in controller["Cc"]],
                   [arr(d) for d in controller["Dc"]])

    @property
    def order(self) -> int:
        return self.Ac[0][0][0].shape[0]

    def blended(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ac(h), Bc(h), Cc(h), Dc(h)) with the triple / double / single sums of eq. 23."""
        r = len(h)
        Ac = sum(h[i] * h[j] * h[k] * self.Ac[i][j][k] for i in range(r) for j in range(r) for k in range(r))
        Bc = sum(h[j] * h[k] * self.Bc[j][k] for j in range(r) for k in range(r))
        Cc = sum(h[j] * h[k] * self.Cc[j][k] for j in range(r) for k in range(r))
        Dc = sum(h[k] * self.Dc[k] for k in range(r))
        return Ac, Bc, Cc, Dc


def _blend_point(p: LmiPoint, h: np.ndarray):
    """X(h), Ah(h), Bh(h), Ch(h), Dh(h): the linearised variables at memberships h."""
    r = len(h)
    X = sum(h[k] * p.X[k] for k in range(r))
    Ah = sum(h[i] * h[j] * h[k] * p.Ah[i, j, k] for i in range(r) for j in range(r) for k in range(r))
    Bh = sum(h[j] * h[k] * p.Bh[j, k] for j in range(r) for k in range(r))
    Ch = sum(h[j] * h[k] * p.Ch[j, k] for j in range(r) for k in range(r))
    Dh = sum(h[k] * p.Dh[k] for k in range(r))
    return X, Ah, Bh, Ch, Dh


def blended_rule(rules, h: np.ndarray) -> GeneralizedPlant:
    """The extended plant frozen at memberships h (sum_i h_i of every matrix)."""
    blend = lambda name: sum(hi * getattr(rule, name) for hi, rule in zip(h, rules))  # noqa: E731
    return GeneralizedPlant(*(blend(name) for name in ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21")))


@dataclasses.dataclass
class FuzzyLyapunovController:
    """The controller of a fuzzy Lyapunov design (docs/fuzzy.md section 13): published as the
    linearised variables it is made of; at memberships h it is the inverse change of variables
    of synth.output_feedback with M = Y, N(h) = Y^-1 - X(h),

        Dc = Dh(h),  Bc = N(h)^-1 (Bh(h) - X(h) B2(h) Dc),  Cc = (Ch(h) - Dc C2(h) Y) Y^-1,
        Ac = N(h)^-1 (Ah(h) - X(h) (A(h) + B2(h) Dc C2(h)) Y - N(h) Bc C2(h) Y - X(h) B2(h) Cc Y) Y^-1,

    a controller of order dim x~ whose matrices are rational in h (N(h) is inverted online)."""
    point: LmiPoint
    rules: tuple

    @classmethod
    def from_json(cls, controller: dict, rules) -> "FuzzyLyapunovController":
        arr = lambda m: np.atleast_2d(np.array(m, dtype=float))  # noqa: E731
        r = len(rules)
        pairs = list(itertools.product(range(r), repeat=2))
        triples = list(itertools.product(range(r), repeat=3))
        point = LmiPoint([arr(x) for x in controller["X"]], arr(controller["Y"]), [arr(d) for d in controller["Dh"]],
                         {(j, k): arr(controller["Ch"][j][k]) for j, k in pairs},
                         {(j, k): arr(controller["Bh"][j][k]) for j, k in pairs},
                         {(i, j, k): arr(controller["Ah"][i][j][k]) for i, j, k in triples}, None)
        return cls(point, tuple(rules))

    def to_json(self, controller_input: str) -> dict:
        p, r = self.point, len(self.rules)
        return {"form": "fuzzy-lyapunov", "input": controller_input,
                "law": "xc' = Ac(h) xc + Bc(h) y_c, u = Cc(h) xc + Dc(h) y_c with (Ac, Bc, Cc, Dc)(h) the "
                       "inverse change of variables at X(h) = sum_k h_k X_k, Y, M = Y, N(h) = Y^-1 - X(h) "
                       "(docs/fuzzy.md section 13)",
                "X": list(p.X), "Y": p.Y, "Dh": list(p.Dh),
                "Ch": [[p.Ch[j, k] for k in range(r)] for j in range(r)],
                "Bh": [[p.Bh[j, k] for k in range(r)] for j in range(r)],
                "Ah": [[[p.Ah[i, j, k] for k in range(r)] for j in range(r)] for i in range(r)]}

    @property
    def order(self) -> int:
        return self.point.Y.shape[0]

    def blended(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        X, Ah, Bh, Ch, Dh = _blend_point(self.point, h)
        plant = blended_rule(self.rules, h)
        Y = self.point.Y
        return recover(plant, plant.B2, X, Y, Ah, Bh, Ch, Dh, Y, np.linalg.inv(Y) - X)


def recover_controller(rules, p: LmiPoint) -> tuple[FuzzyController, np.ndarray, np.ndarray]:
    """Remark 2, re-derived (common Lyapunov function): with M = Y and N = Y^-1 - X (so N M' = I - X Y),

        Dc_k = Dh_k,   Bc_jk = N^-1 (Bh_jk - X B2_j Dc_k),   Cc_jk = (Ch_jk - Dc_k C2_j Y) M'^-1,
        Ac_ijk = N^-1 (Ah_ijk - X (A_i + B2_j Dc_k C2_i) Y - N Bc_jk C2_i Y - X B2_i Cc_jk M') M'^-1.

    Returns the controller, the closed-loop Lyapunov matrix P = Pi2 Pi1^-1 (eq. 16) and Pi1.
    """
    r = len(rules)
    X, Y = p.X[0], p.Y
    M = Y
    N = np.linalg.inv(Y) - X
    Ninv, Mt_inv = np.linalg.inv(N), np.linalg.inv(M.T)
    Dc = [p.Dh[k] for k in range(r)]
    Bc = [[Ninv @ (p.Bh[j, k] - X @ rules[j].B2 @ Dc[k]) for k in range(r)] for j in range(r)]
    Cc = [[(p.Ch[j, k] - Dc[k] @ rules[j].C2 @ Y) @ Mt_inv for k in range(r)] for j in range(r)]
    Ac = [[[Ninv @ (p.Ah[i, j, k] - X @ (rules[i].A + rules[j].B2 @ Dc[k] @ rules[i].C2) @ Y
                    - N @ Bc[j][k] @ rules[i].C2 @ Y - X @ rules[i].B2 @ Cc[j][k] @ M.T) @ Mt_inv
            for k in range(r)] for j in range(r)] for i in range(r)]
    pi1 = pi_one(Y)
    P = lyapunov_matrix(X, Y)
    return FuzzyController(Ac, Bc, Cc, Dc), P, pi1


def pi_one(Y: np.ndarray) -> np.ndarray:
    """Pi1 = [[Y, I], [M', 0]] with M = Y."""
    n = Y.shape[0]
    return np.block([[Y, np.eye(n)], [Y.T, np.zeros((n, n))]])


def lyapunov_matrix(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """P = Pi2 Pi1^-1 (eq. 16) on [x~, x_c] for M = Y, N = Y^-1 - X: affine in X, so for a fuzzy
    Lyapunov function P(h) = sum_k h_k P_k with P_k = lyapunov_matrix(X_k, Y)."""
    n = X.shape[0]
    N = np.linalg.inv(Y) - X
    pi2 = np.block([[np.eye(n), X], [np.zeros((n, n)), N.T]])
    return lmi.sym(pi2 @ np.linalg.inv(pi_one(Y)))


def closed_loop(rules, controller, h: np.ndarray):
    """(A_cl, B_cl, C_cl, D_cl) of eq. 8 with the blended plant and controller at memberships h."""
    blend = lambda name: sum(hi * getattr(rule, name) for hi, rule in zip(h, rules))  # noqa: E731
    A, B1, B2, C1 = blend("A"), blend("B1"), blend("B2"), blend("C1")
    D11, D12, C2, D21 = blend("D11"), blend("D12"), blend("C2"), blend("D21")
    Ac, Bc, Cc, Dc = controller.blended(h)
    A_cl = np.block([[A + B2 @ Dc @ C2, B2 @ Cc], [Bc @ C2, Ac]])
    B_cl = np.vstack([B1 + B2 @ Dc @ D21, Bc @ D21])
    C_cl = np.hstack([C1 + D12 @ Dc @ C2, D12 @ Cc])
    D_cl = D11 + D12 @ Dc @ D21
    return A_cl, B_cl, C_cl, D_cl


def membership_grid(model: TSModel, points: int = CLOSED_LOOP_GRID) -> np.ndarray:
    """Memberships on a grid of the premise weights (every reachable h is such a product)."""
    w = np.linspace(0.0, 1.0, points)
    grids = []
    for combo in itertools.product(w, repeat=model.n_premises):
        h = np.ones(1)
        for wk in combo:
            h = np.kron(h, np.array([wk, 1.0 - wk]))
        grids.append(h)
    return np.array(grids)


CLOSED_LOOP_MARGIN = "closed-loop bounded-real lemma on the membership grid (sampled)"


def closed_loop_margin(rules, controller, pi1: np.ndarray, lyapunov_p: list, eta: float,
                       hs: np.ndarray, rate_vertices=(None,)) -> Margin:
    """The worst margin (synth.proof) over the membership grid (and the rate vertices) of
    diag(Pi1, I)' BRL(h) diag(Pi1, I) < 0, where BRL(h) is the closed-loop bounded-real matrix of
    eq. 15 (`lmi.bounded_real`, scaled as in eq. 15: -eta I and -I) built from the *recovered*
    controller, P(h) = sum_k h_k P_k (one P for a common Lyapunov function) and, for a fuzzy one,
    Pdot = sum_k hdot_k P_k added to the Lyapunov term. The congruence (eq. 17-18) keeps the
    check as well scaled as the LMIs themselves. A sampled check of the inverse change of
    variables; it decides the verdict with the others."""
    worst = -math.inf
    for h in hs:
        A_cl, B_cl, C_cl, D_cl = closed_loop(rules, controller, h)
        P = lyapunov_p[0] if len(lyapunov_p) == 1 else sum(hk * pk for hk, pk in zip(h, lyapunov_p))
        nw, nz = B_cl.shape[1], C_cl.shape[0]
        T = np.block([[pi1, np.zeros((pi1.shape[0], nw + nz))],
                      [np.zeros((nw + nz, pi1.shape[1])), np.eye(nw + nz)]])
        for rates in rate_vertices:
            pdot = 0.0 if rates is None else sum(d * pk for d, pk in zip(rates, lyapunov_p))
            brl = bounded_real(NUMPY, A_cl.T @ P + P @ A_cl + pdot, P @ B_cl, C_cl, D_cl, eta, 1.0)
            worst = max(worst, negative_definite("", T.T @ brl @ T).value)
    return Margin(CLOSED_LOOP_MARGIN, worst)


# --- The region of a fuzzy Lyapunov function (docs/fuzzy.md section 13) --------------------------------


@dataclasses.dataclass(frozen=True)
class Region:
    """Where a fuzzy Lyapunov certificate holds (docs/fuzzy.md section 13).

    The LMIs prove dV/dt + |v|^2 - gamma^2 |w|^2 < 0 wherever |hdot_k| <= phi. A membership moves
    at |hdot_k| <= sum over premises p of slope_p(|x_s|) |xdot_s| (synth.ts_model.PremiseSlope,
    s the premise's state), and at frozen h, xdot_s = a_s(h)' xi + b_s(h)' w (rows of A_cl, B_cl).
    V(xi) = sum_k h_k xi' P_k xi >= min_l xi' P_l xi puts the level set {V <= level} inside the
    union of the ellipsoids {xi' P_l xi <= level}, on which |e_s' xi| <= sqrt(level) sigma_s and
    |a' xi| <= sqrt(level) ||a||_{P_l^-1}. So with

        rate(level, w_max) = sum_p slope_p(sqrt(level) sigma_s) (sqrt(level) A_s + w_max B_s),
        sigma_s = max_l sqrt((P_l^-1)_ss),  A_s = max_h,l ||a_s(h)||_{P_l^-1},  B_s = max_h ||b_s(h)||,

    rate(level, w_max) < phi makes Omega = {V <= level} x {|w| <= w_max} part of the region where
    the bound holds. A trajectory with V(xi(0)) + gamma^2 ||w||_2^2 < level and |w(t)| <= w_max
    never leaves Omega (inside it V grows by at most gamma^2 |w|^2, so it cannot reach the
    level), and int |v|^2 < V(xi(0)) + gamma^2 ||w||_2^2. The maxima over h are taken on
    REGION_GRID samples per premise weight (`sampled_memberships`)."""
    rate_bound: float               # phi
    level: float                    # the level of V
    disturbance_peak: float         # w_max
    disturbance_energy: float       # level / gamma^2: the ||w||_2^2 a loop from rest may receive
    sampled_points: int

    def to_json(self) -> dict:
        return {"membership_rate_bound": self.rate_bound, "level": self.level,
                "disturbance_peak_bound": self.disturbance_peak, "disturbance_energy_bound": self.disturbance_energy,
                "sampled_memberships": self.sampled_points,
                "meaning": "V(xi) = xi' (sum_k h_k P_k) xi on xi = [x_e, x_u, x, x_c]; for V(xi(0)) + "
                           "gamma^2 ||w||_2^2 < level and |w(t)| <= disturbance_peak_bound the loop stays "
                           "where |h_k dot| <= membership_rate_bound, and ||v||_2^2 < V(xi(0)) + gamma^2 ||w||_2^2"}


REGION_BACKOFF = 0.99      # the published level keeps rate <= 0.99 phi, so its re-check has a margin
PEAK_SHARE = 0.1           # default w_max: the disturbance's share of phi at the level without it


@dataclasses.dataclass(frozen=True)
class RegionTerms:
    """sigma_s, A_s, B_s of `Region` per premise state, and the premises' slopes."""
    sigma: dict
    state: dict
    peak: dict
    slopes: tuple
    points: int

    def rate(self, level: float, peak: float) -> float:
        """rate(level, w_max) of `Region`."""
        root = math.sqrt(max(level, 0.0))
        return sum(slope.bound(root * self.sigma[slope.state]) * (root * self.state[slope.state]
                                                                   + peak * self.peak[slope.state])
                   for slope in self.slopes)

    def largest_level(self, peak: float, target: float) -> float:
        """The largest level with rate(level, peak) <= target (rate grows with the level), 0 if none."""
        if self.rate(0.0, peak) > target:
            return 0.0
        lo, hi = 0.0, 1.0
        while self.rate(hi, peak) <= target:
            lo, hi = hi, 4.0 * hi
            if hi > 1e30:
                return lo
        for _ in range(200):
            mid = 0.5 * (lo + hi) if lo > 0.0 else hi / 16.0
            if self.rate(mid, peak) <= target:
                lo = mid
            else:
                hi = mid
            if lo > 0.0 and hi / lo - 1.0 < 1e-12:
                break
        return lo


def region_terms(spec: DofcSpec, rules, controller, lyapunov_p: list, points: int = REGION_GRID) -> RegionTerms:
    """sigma_s, A_s, B_s of `Region` from the published P_k and the controller recovered on
    `points` samples per premise weight."""
    inverses = [np.linalg.inv(p) for p in lyapunov_p]
    offset = spec.weight_e.A.shape[0] + spec.weight_u.A.shape[0]
    slopes = premise_slopes(spec.ts_model)
    states = sorted({slope.state for slope in slopes})
    sigma = {s: max(math.sqrt(max(q[offset + s, offset + s], 0.0)) for q in inverses) for s in states}
    state_term, peak_term = dict.fromkeys(states, 0.0), dict.fromkeys(states, 0.0)
    hs = membership_grid(spec.ts_model, points)
    for h in hs:
        A_cl, B_cl, _, _ = closed_loop(rules, controller, h)
        for s in states:
            a, b = A_cl[offset + s], B_cl[offset + s]
            state_term[s] = max(state_term[s], max(math.sqrt(max(a @ q @ a, 0.0)) for q in inverses))
            peak_term[s] = max(peak_term[s], float(np.linalg.norm(b)))
    return RegionTerms(sigma, state_term, peak_term, slopes, len(hs))


def invariant_region(spec: DofcSpec, rules, controller, lyapunov_p: list, gamma: float) -> Region:
    """The region of `Region`: w_max the spec's (default: PEAK_SHARE of phi at the level reached
    without disturbance), the level the largest with rate(level, w_max) <= REGION_BACKOFF phi;
    level 0 when w_max alone exceeds it (the region is empty and `check` fails)."""
    terms = region_terms(spec, rules, controller, lyapunov_p)
    phi = spec.membership_rate_bound
    peak = spec.disturbance_peak_bound
    if peak is None:
        free = terms.largest_level(0.0, (1.0 - PEAK_SHARE) * phi)
        per_peak = terms.rate(free, 1.0) - terms.rate(free, 0.0)
        peak = PEAK_SHARE * phi / per_peak if per_peak > 0.0 else 1e6
    level = terms.largest_level(peak, REGION_BACKOFF * phi)
    return Region(phi, level, peak, level / gamma ** 2, terms.points)


REGION_MARGIN = "region: sampled max over Omega of the membership rate bound <= membership_rate_bound"


def region_margin(spec: DofcSpec, rules, controller, lyapunov_p: list, region: dict) -> Margin:
    """The published region re-checked: rate(level, w_max) < phi from the published P_k and the
    recovered controller on the sampled memberships (`region_terms`), and level > 0."""
    level, peak = float(region["level"]), float(region["disturbance_peak_bound"])
    if not level > 0.0:
        return Margin(REGION_MARGIN, math.inf)
    terms = region_terms(spec, rules, controller, lyapunov_p)
    return at_most(REGION_MARGIN, terms.rate(level, peak), spec.membership_rate_bound)


# --- synthesize ----------------------------------------------------------------------------------


@dataclasses.dataclass
class GammaOutcome:
    """How the design level was reached: the proven point at gamma_min and the design point."""
    gamma: float                    # design level
    gamma_min: float                # smallest level numpy proved
    gamma_min_from: str
    point: LmiPoint                 # the design point (proven by lmis_hold)
    report: SolverReport            # the design solve's report
    method: str
    gamma_solver_optimum: float | None = None
    gamma_infeasible: float | None = None


def minimise_then_centre(programs: Programs, spec: DofcSpec, options: SolveOptions) -> GammaOutcome | None:
    """min gamma^2 in one SDP, the design point at (1 + margin) gamma_opt in a second (module
    docstring); gamma_min from the segment between the design point and the optimum. None when
    the optimum is not finite or the design point is not proven (the bisection then decides)."""
    lmis = programs.lmis
    options.report("minimise gamma^2, then the design point", 0, 2)
    _, optimum = programs.minimise()
    options.report("minimise gamma^2, then the design point", 1, 2)
    if optimum is None or not (math.isfinite(optimum.eta) and optimum.eta > 0.0):
        return None
    gamma_opt = math.sqrt(optimum.eta)
    gamma = (1.0 + spec.gamma_margin_rel) * gamma_opt
    report, point = programs.centre(gamma * gamma)
    options.report("minimise gamma^2, then the design point", 2, 2)
    if not lmis_hold(lmis, point):
        return None
    lowest = lower_by_combination(lmis, [(point, list(lmi_matrices(lmis, point).values()))],
                                  [optimum] + programs.candidates, point.eta)
    if lowest is None:
        gamma_min, source = gamma, "solver point"
    else:
        # rounded up, so gamma_min^2 >= the proven eta (a larger eta only helps the LMIs)
        gamma_min, source = math.nextafter(math.sqrt(lowest.eta), math.inf), "convex combination of solver points"
    return GammaOutcome(gamma, gamma_min, source, point, report, "minimise gamma^2, then centre", gamma_opt)


def bisect_then_centre(programs: Programs, spec: DofcSpec, options: SolveOptions,
                       gamma_start: float = 1.0) -> GammaOutcome | Synthesis:
    """The bisection on gamma (`search_gamma`) and the design point at (1 + margin) gamma_min:
    the fallback, and what the synthesis did before (`tests`, `bench`). A Synthesis when nothing
    could be designed."""
    backend, solver = programs.backend, programs.solver
    start = time.perf_counter()
    search = search_gamma(programs, programs.lmis, spec.gamma_rel_tol, options, gamma_start)
    if not math.isfinite(search.gamma_min):
        # The max-t program is always feasible: a solver that converged everywhere with t* < 0
        # says the LMIs are infeasible; a solver that failed has said nothing.
        verdict = Status.INFEASIBLE if search.solves[-1][1] == Status.OPTIMAL else Status.ERROR
        report = SolverReport(backend, solver, time.perf_counter() - start, programs.solves,
                              f"no gamma up to 1e9 was provable (last solve: {search.solves[-1][1]})", verdict)
        return Synthesis(verdict, {}, {"gamma": None, "gamma_min": None}, report)
    gamma = (1.0 + spec.gamma_margin_rel) * search.gamma_min
    report, point = programs.centre(gamma * gamma)
    if point is None:
        report = SolverReport(backend, solver, time.perf_counter() - start, programs.solves,
                              report.status_raw, Status.ERROR)
        return Synthesis(Status.ERROR, {}, {"gamma": gamma, "gamma_min": search.gamma_min}, report)
    source = "convex combination of solver points" if search.from_combination else "solver point"
    return GammaOutcome(gamma, search.gamma_min, source, point, report, "bisection on gamma, then centre",
                        gamma_infeasible=search.gamma_infeasible)


def synthesize(spec: DofcSpec, options: SolveOptions, compile: str = "affine") -> Synthesis:
    """gamma_min, the design point at (1 + margin) gamma_min, the controller (module docstring).

    Parameters
    ----------
    spec : DofcSpec
    options : SolveOptions
        `backend` picks the route of `statement`; `solver` the solver on it (its settings are
        tried in turn, `solver_attempts`); `progress` hears of each solve.
    compile : str
        "affine" (the cvxpy program through synth.lmi_affine) or "atoms" (synth.lmi's cvxpy route).

    Returns
    -------
    Synthesis
        The design solve's verdict (the proof is `check`, run by the pipeline); the controller
        (common: `Ac`, `Bc`, `Cc`, `Dc`; fuzzy: the linearised variables, `FuzzyLyapunovController`)
        and `input`; certificate `gamma` (design), `gamma_min`, `gamma_min_from`,
        `gamma_solver_optimum`, `gamma_method`, `gamma_margin_rel`, `relaxation`, `lyapunov`, `X`,
        `Y`, `P` (fuzzy: `X` per rule, `P` per rule and `region`) and the solve count.
    """
    solver = check_backend(options, KIND.backends, KIND.name)
    backend = options.backend or KIND.default_backend
    lmis = lmis_of(spec)
    start = time.perf_counter()
    programs = Programs(backend, solver, lmis, compile)
    outcome = minimise_then_centre(programs, spec, options)
    if outcome is None:
        gamma_start = 1.0
        if programs.candidates:                 # start the bisection at the unproven design level
            gamma_start = math.sqrt(programs.candidates[-1].eta)
        # The fallback runs on synth.lmi's own cvxpy route (eta a Parameter), the program the
        # bisection always used: where min eta failed (X, Y pressed against a large R), the
        # affine program's eta <= eta_d row is the likelier to trouble Clarabel again.
        solves_so_far = programs.solves
        programs = Programs(backend, solver, lmis, "atoms")
        programs.solves = solves_so_far
        outcome = bisect_then_centre(programs, spec, options, gamma_start)
        if isinstance(outcome, Synthesis):
            return outcome
    point, rules = outcome.point, lmis.rules
    report = SolverReport(backend, solver, time.perf_counter() - start, programs.solves,
                          outcome.report.status_raw, outcome.report.status)
    margins = [m.value for m in lmi_margins(lmis, point) if not m.name.startswith("coupling")]
    certificate = {
        "gamma": outcome.gamma, "gamma_min": outcome.gamma_min, "gamma_min_from": outcome.gamma_min_from,
        "gamma_solver_optimum": outcome.gamma_solver_optimum, "gamma_infeasible": outcome.gamma_infeasible,
        "gamma_method": outcome.method, "gamma_margin_rel": spec.gamma_margin_rel,
        "relaxation": spec.relaxation, "lyapunov": spec.lyapunov, "Y": point.Y, "Q1": point.Y,
        "strict_margin_t": float(-max(margins)), "solves": programs.solves,
    }
    if spec.relaxation == "polya":
        certificate["polya_degree"] = spec.polya_degree
    if lmis.fuzzy:
        fuzzy = FuzzyLyapunovController(dataclasses.replace(point, eta=None), rules)
        lyapunov_p = [lyapunov_matrix(x, point.Y) for x in point.X]
        region = invariant_region(spec, rules, fuzzy, lyapunov_p, outcome.gamma)
        certificate.update({"X": list(point.X), "P": lyapunov_p, "region": region.to_json()})
        return Synthesis(outcome.report.status, fuzzy.to_json(spec.controller_input), certificate, report)
    controller, P, _ = recover_controller(rules, point)
    controller_out = {"Ac": controller.Ac, "Bc": controller.Bc, "Cc": controller.Cc, "Dc": controller.Dc,
                      "input": spec.controller_input}
    certificate.update({"X": point.X[0], "P1": point.X[0], "P": P})
    return Synthesis(outcome.report.status, controller_out, certificate, report)


def linearised_point(rules, controller: FuzzyController, X: np.ndarray, Y: np.ndarray, eta: float) -> LmiPoint:
    """The change of variables (module docstring) applied to a published controller: the point of
    the linearised variables whose LMIs certify it (M = Y, N = Y^-1 - X)."""
    r = len(rules)
    M = Y
    N = np.linalg.inv(Y) - X
    Dh = [np.asarray(controller.Dc[k], dtype=float) for k in range(r)]
    Bh = {(j, k): N @ controller.Bc[j][k] + X @ rules[j].B2 @ Dh[k] for j in range(r) for k in range(r)}
    Ch = {(j, k): controller.Cc[j][k] @ M.T + Dh[k] @ rules[j].C2 @ Y for j in range(r) for k in range(r)}
    Ah = {(i, j, k): (N @ controller.Ac[i][j][k] @ M.T + N @ controller.Bc[j][k] @ rules[i].C2 @ Y
                      + X @ rules[i].B2 @ controller.Cc[j][k] @ M.T
                      + X @ (rules[i].A + rules[j].B2 @ Dh[k] @ rules[i].C2) @ Y)
          for i in range(r) for j in range(r) for k in range(r)}
    return LmiPoint([X] * r, Y, Dh, Ch, Bh, Ah, eta)


def check(spec: DofcSpec, controller: dict, certificate: dict) -> Proof:
    """The proof of a DOFC certificate, in numpy on the published numbers.

    Common Lyapunov function: the relaxed LMIs and [[Y, I], [I, X]] > 0 (`lmi_margins`, the same
    `upsilon` and `coupling` as the program) at the linearised point of the *published* controller
    (`linearised_point`), so they prove that the closed loop of eq. 8 with P = Pi2 Pi1^-1 has L2
    gain < gamma for every membership; plus the closed-loop bounded real lemma on a membership
    grid from the published matrices (`closed_loop_margin`, a sampled check of the controller
    recovery).

    Fuzzy Lyapunov function (section 13): the published controller *is* its linearised variables
    (`FuzzyLyapunovController`), so the relaxed LMIs at every rate vertex and the couplings
    [[Y, I], [I, X_k]] > 0 are formed on them directly; the closed-loop lemma on the grid uses the
    controller recovered at each h, P(h) = sum_k h_k P_k from the published P_k and
    Pdot = sum_k hdot_k P_k at every rate vertex; and the region (`region_margin`): the published
    level and w_max keep |hdot_k| <= phi on the sampled memberships.

    Parameters
    ----------
    spec : DofcSpec
    controller : dict
        Common: `Ac` [i][j][k], `Bc` [j][k], `Cc` [j][k], `Dc` [k] (lists of rows) and `input`;
        fuzzy: `X` [k], `Y`, `Ah`, `Bh`, `Ch`, `Dh` and `input`.
    certificate : dict
        `gamma`, `X`, `Y`, `P` (fuzzy: `P` per rule and `region`).

    Returns
    -------
    Proof
        One margin per relaxed LMI (per rate vertex), per coupling, the sampled closed-loop
        lemma and, fuzzy, the region.

    Raises
    ------
    SpecError
        If the controller's `input` is not the spec's `controller_input`, or its form is not the
        spec's Lyapunov form.
    """
    if controller.get("input") != spec.controller_input:
        raise SpecError("controller.input", f"must be {spec.controller_input!r} as in the spec")
    lmis = lmis_of(spec)
    rules = lmis.rules
    eta = float(certificate["gamma"]) ** 2
    Y = np.atleast_2d(np.array(certificate["Y"], dtype=float))
    pi1 = pi_one(Y)
    grid = membership_grid(spec.ts_model)
    if lmis.fuzzy:
        if controller.get("form") != "fuzzy-lyapunov":
            raise SpecError("controller.form", 'a fuzzy Lyapunov design publishes form "fuzzy-lyapunov"')
        fuzzy = FuzzyLyapunovController.from_json(controller, rules)
        point = dataclasses.replace(fuzzy.point, eta=eta)
        lyapunov_p = [np.array(p, dtype=float) for p in certificate["P"]]
        margins = lmi_margins(lmis, point)
        margins.append(closed_loop_margin(rules, fuzzy, pi1, lyapunov_p, eta, grid, lmis.rate_vertices))
        margins.append(region_margin(spec, rules, fuzzy, lyapunov_p, certificate["region"]))
        return Proof.of(margins)
    if "Ac" not in controller:
        raise SpecError("controller.Ac", "a common Lyapunov design publishes Ac, Bc, Cc, Dc")
    common = FuzzyController.from_json(controller)
    X = np.atleast_2d(np.array(certificate["X"], dtype=float))
    point = linearised_point(rules, common, X, Y, eta)
    P = np.array(certificate["P"], dtype=float)
    margin = closed_loop_margin(rules, common, pi1, [P], eta, grid)
    return Proof.of(lmi_margins(lmis, point) + [margin])


KIND = Kind(
    name="ts-hinf-dofc",
    summary="T-S fuzzy H-infinity dynamic output feedback, full PDC controller (Zerar); common or fuzzy "
            "Lyapunov function",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check,
)
