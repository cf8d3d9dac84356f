"""Kind `ts-pdc-state-feedback`: parallel distributed compensation (PDC) for a T-S fuzzy model.

Derivation in docs/fuzzy-pdc.md; equation tags (P..) are that page's.

Plant (synth.ts_model), exact on the model's region:

    xdot = sum_i h_i (A_i x + B_i u + B1_i w),   v = sum_i h_i (C1_i x + D12_i u + D11_i w),   (P1)

controller u = sum_j h_j F_j x, the same memberships (Wang, Tanaka & Griffin 1996), so the closed
loop is a double sum over (i, j) of the loops (A_i + B_i F_j, B1_i, C1_i + D12_i F_j, D11_i) (P2).

With V = x'Px the conditions V' + 2 alpha V < 0 (decay rate) and
V' + 2 alpha V + v'v/gamma - gamma w'w < 0 (H-infinity, the bounded real lemma in its linear
"gamma form") read sum_i sum_j h_i h_j Upsilon_ij < 0, where Upsilon_ij is the closed-loop
bounded-real matrix of the pair (i, j) after a congruence diag(S, I, I) (`upsilon`):

    Upsilon_ij = [[He(Q (A_i S + B_i G_j)) + 2 alpha Q S,  Q B1_i,    (C1_i S + D12_i G_j)'],
                  [*,                                       -gamma I,  D11_i'               ],
                  [*,                                       *,         -gamma I             ]]

(He(M) = M + M'; the stabilisation objective keeps only the (1,1) block), with G_j = F_j S and
Q = S'P. Two instances of this one matrix are used:

    the program (P3, P6):    S = X = P^{-1}, G_j = M_j = F_j X, Q = I  -> linear in (X, M_j, gamma);
    the re-check (P8):       S = I, G_j = F_j, Q = P                    -> the published P and F_j.

Each relaxation replaces the double sum by finitely many LMIs (`relaxed_conditions`):

    none         Upsilon_ij < 0 for all i, j                              (Wang, Tanaka & Griffin 1996)
    tanaka-wang  Upsilon_ii < 0, Upsilon_ij + Upsilon_ji < 0 for i < j     (Tanaka, Ikeda & Wang 1998)
    tuan         Upsilon_ii < 0, 2/(r-1) Upsilon_ii + Upsilon_ij + Upsilon_ji < 0 for i != j
                                                                           (Tuan et al. 2001, Thm 2.2)
    polya        the coefficients of (sum_k h_k)^d sum_ij h_i h_j Upsilon_ij < 0, d = polya_degree
                                                                           (Sala & Arino 2007)

the first three each implying the next, so the certified gammas are ordered
gamma_none >= gamma_tw >= gamma_tuan; Polya's conditions become necessary as d grows (on eq. 31
they certify down to the vertex bound, docs/fuzzy-pdc.md table 3). "all" solves the first three.

Programs (written once over a route of synth.lmi; cvxpy compiles each once and re-solves it with
new alpha / gamma Parameters, PICOS rebuilds it per solve):

    `min_gamma_statement`  min gamma  s.t. X >= 0, relaxed LMIs <= 0           (H-infinity, step 1)
    `centred_statement`    max t      s.t. X >= t I, relaxed LMIs <= -t I, and t <= 1 (H-infinity,
                           at the design gamma) or X <= I (decay rate, homogeneous in (X, M_j)).

The certificate's proof (`check`, the numpy re-check on the published P, F_j, gamma, alpha):
every relaxed LMI in the form (P8), P > 0, and the blended matrix sum_ij h_i h_j Upsilon_ij at
the simplex's vertices, on its edges and at random points (fixed seed); one margin each
(synth.proof), all of which decide the verdict.
"""
from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from synth import backends, lmi
from synth.backends import SolveOptions, SolverReport
from synth.errors import SpecError
from synth.kinds import Kind, Synthesis
from synth.lmi import NUMPY, Route, Statement, bounded_real, min_eig, sym
from synth.lmi_affine import AffineProgram
from synth.proof import Margin, Proof, negative_definite, positive_definite
from synth.spec import check_fields, choice, number
from synth.status import Status, certified_status
from synth.ts_model import PERFORMANCE_MATRICES, TSModel, TSRule, parse_model, polya_terms

OBJECTIVES = ("hinf", "decay-rate", "max-decay-rate")
RELAXATIONS = ("none", "tanaka-wang", "tuan")       # the ones "all" solves
POLYA = "polya"
DEFAULT_POLYA_DEGREE = 4
MAX_POLYA_DEGREE = 40           # r = 2: 3 + d LMIs; the normalised weights keep them well scaled

DEFAULT_GAMMA_MARGIN = 1e-3     # design this far above the solver's optimum (docs/fuzzy-pdc.md, table 2)
# alpha is feasible when the centred re-solve keeps a slack t above this (the decay program is
# normalised by X <= I, so t is an eigenvalue of the certificate itself).
SLACK_FEASIBLE = 1e-7
# SCS is a first-order solver: at its default accuracy (eps 1e-4) its "optimal" points violate
# these LMIs (docs/fuzzy-pdc.md, sec. 7), so it runs at eps 1e-9.
SCS_OPTIONS = {"eps": 1e-9, "max_iters": 200000}
# Size limits, refused at parse time: "none" poses r^2 LMIs of size n + n_w + n_z.


# --- Spec ---------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PdcSpec:
    """What the synthesis depends on (and nothing else: it is the digest's input).

    Attributes
    ----------
    model : TSModel
        The T-S model (P1); for `objective` "hinf" every rule carries B1, C1, D11, D12.
    objective : str
        "hinf" (minimise gamma at the decay rate `decay_rate`), "decay-rate" (certify
        `decay_rate`) or "max-decay-rate" (bisect the largest certifiable decay rate).
    relaxation : str
        One of RELAXATIONS, "polya", or "all" (each of RELAXATIONS is solved, the best certified
        design is published).
    polya_degree : int
        d of the Polya relaxation.
    decay_rate : float
        alpha >= 0 imposed by "hinf" and "decay-rate"; the lower end of "max-decay-rate".
    decay_rate_cap, decay_rate_tol : float
        Upper end and tolerance of the "max-decay-rate" bisection (1/s).
    gamma_margin_rel : float
        The design level gamma = gamma_opt (1 + gamma_margin_rel) above the solver's optimum.
    simplex_samples, seed : int
        Random points of the simplex in the re-check of the blended LMI, and their seed.
    """
    model: TSModel
    objective: str
    relaxation: str
    decay_rate: float
    decay_rate_cap: float
    decay_rate_tol: float
    gamma_margin_rel: float
    simplex_samples: int
    seed: int
    polya_degree: int = DEFAULT_POLYA_DEGREE


def _with_performance(raw_model: Any, raw_performance: Any, field: str) -> Any:
    """Copy the spec's common performance matrices into every rule (the normalised spec then
    carries them per rule, so both ways of writing a problem share one digest)."""
    check_fields(raw_performance, field, {"B1", "C1", "D12"}, {"D11"})
    if not isinstance(raw_model, dict) or not isinstance(raw_model.get("rules"), list):
        return raw_model            # parse_model reports it
    rules = []
    for i, rule in enumerate(raw_model["rules"]):
        if isinstance(rule, dict):
            clash = [name for name in PERFORMANCE_MATRICES if rule.get(name) is not None]
            if clash:
                raise SpecError(f"{field}.{clash[0]}", f"also given in model.rules[{i}]: give it once")
            rule = {**rule, **raw_performance}
        rules.append(rule)
    return {**raw_model, "rules": rules}


def parse_spec(raw: Any) -> PdcSpec:
    """Validate a raw `ts-pdc-state-feedback` spec.

    Parameters
    ----------
    raw : dict
        `kind`, `model` (synth.ts_model JSON form) and optionally `objective`, `relaxation`,
        `decay_rate`, `decay_rate_cap`, `decay_rate_tol`, `gamma_margin_rel`, `simplex_samples`,
        `seed`, `polya_degree` and `performance` (B1, C1, D12[, D11] common to every rule).

    Returns
    -------
    PdcSpec

    Raises
    ------
    SpecError
        Naming the offending field (unknown fields included; models beyond the size limits of
        `synth.ts_model`, ts_model.MAX_STATES states and 2^MAX_PREMISES rules).
    """
    check_fields(raw, "", {"kind", "model"},
                 {"objective", "relaxation", "decay_rate", "decay_rate_cap", "decay_rate_tol",
                  "gamma_margin_rel", "simplex_samples", "seed", "performance", "polya_degree"})
    if raw["kind"] != KIND.name:
        raise SpecError("kind", f"expected {KIND.name!r}, got {raw['kind']!r}")
    raw_model = raw["model"]
    if raw.get("performance") is not None:
        raw_model = _with_performance(raw_model, raw["performance"], "performance")
    model = parse_model(raw_model, "model")
    objective = choice(raw.get("objective", "hinf"), "objective", OBJECTIVES)
    if objective == "hinf":
        missing = [name for name in ("B1", "C1", "D12") if not model.has(name)]
        if missing:
            raise SpecError(f"model.rules[0].{missing[0]}",
                            "objective hinf needs B1, C1, D12 (per rule, or common in `performance`)")
        if not model.has("D11"):
            nz, nw = model.rules[0].C1.shape[0], model.rules[0].B1.shape[1]
            model = dataclasses.replace(model, rules=tuple(
                dataclasses.replace(rule, D11=np.zeros((nz, nw))) for rule in model.rules))
    relaxation = choice(raw.get("relaxation", "tuan"), "relaxation", RELAXATIONS + (POLYA, "all"))
    degree = int(number(raw.get("polya_degree", DEFAULT_POLYA_DEGREE), "polya_degree", low=0,
                        high=MAX_POLYA_DEGREE, integer=True))
    decay_rate = number(raw.get("decay_rate", 0.0), "decay_rate", low=0.0)
    cap = number(raw.get("decay_rate_cap", 20.0), "decay_rate_cap", low=0.0, low_open=True)
    tol = number(raw.get("decay_rate_tol", 1e-3), "decay_rate_tol", low=0.0, low_open=True)
    if tol >= cap:
        raise SpecError("decay_rate_tol", f"must be below decay_rate_cap ({cap})")
    margin = number(raw.get("gamma_margin_rel", DEFAULT_GAMMA_MARGIN), "gamma_margin_rel", low=0.0, high=1.0,
                    low_open=True)
    samples = number(raw.get("simplex_samples", 1000), "simplex_samples", low=0, high=1e6, integer=True)
    seed = number(raw.get("seed", 0), "seed", low=0, integer=True)
    return PdcSpec(model, objective, relaxation, decay_rate, cap, tol, margin, int(samples), int(seed), degree)


# --- The relaxations, as combinations of Upsilon_ij ----------------------------------------------


@dataclasses.dataclass(frozen=True)
class Condition:
    """One LMI of a relaxation: sum over terms of coef * Upsilon_ij < 0."""
    name: str
    terms: tuple[tuple[float, int, int], ...]


def relaxed_conditions(r: int, relaxation: str, polya_degree: int = DEFAULT_POLYA_DEGREE) -> tuple[Condition, ...]:
    """The finite LMI set that implies sum_ij h_i h_j Upsilon_ij < 0 (docs/fuzzy-pdc.md sec. 3).

    Parameters
    ----------
    r : int
        Number of rules.
    relaxation : str
        "none", "tanaka-wang", "tuan" or "polya".
    polya_degree : int
        d of "polya" (synth.ts_model.polya_terms: weights normalised to sum to one).

    Returns
    -------
    tuple of Condition
        Named combinations sum coef * Upsilon_ij, each of which must be negative definite.
    """
    if relaxation == "none":
        return tuple(Condition(f"U{i}{j}", ((1.0, i, j),)) for i in range(r) for j in range(r))
    if relaxation == POLYA:
        return tuple(Condition(f"Polya{polya_degree}[{','.join(map(str, alpha))}]",
                               tuple((w, i, j) for w, (i, j) in terms))
                     for alpha, _, terms in polya_terms(r, 2, polya_degree))
    diagonal = tuple(Condition(f"U{i}{i}", ((1.0, i, i),)) for i in range(r))
    if relaxation == "tanaka-wang":
        return diagonal + tuple(Condition(f"U{i}{j}+U{j}{i}", ((1.0, i, j), (1.0, j, i)))
                                for i, j in itertools.combinations(range(r), 2))
    if relaxation == "tuan":
        if r == 1:
            return diagonal
        weight = 2.0 / (r - 1)
        return diagonal + tuple(Condition(f"{weight:g}U{i}{i}+U{i}{j}+U{j}{i}",
                                          ((weight, i, i), (1.0, i, j), (1.0, j, i)))
                                for i in range(r) for j in range(r) if i != j)
    raise ValueError(relaxation)


# --- The inequalities, written once ---------------------------------------------------------------


def upsilon(r: Route, rule: TSRule, s, g, alpha, gamma, q=None):
    """Upsilon_ij: the bounded-real matrix of the loop (A_i + B_i F_j, B1_i, C1_i + D12_i F_j,
    D11_i) with Lyapunov matrix P, after the congruence diag(S, I, I) (module docstring).

    Parameters
    ----------
    r : Route
        The algebra (synth.lmi: cvxpy, PICOS or numpy).
    rule : TSRule
        Plant rule i.
    s, g : matrix or expression
        S and G_j = F_j S: (X, M_j) in the program, (I, F_j) in the re-check.
    alpha : float or parameter
        The decay rate (the term 2 alpha Q S = 2 alpha S'PS).
    gamma : float, variable, parameter or None
        The H-infinity level; None for the stabilisation objective (the (1,1) block alone).
    q : matrix or None
        Q = S'P; None when S = P^{-1} (then Q = I).

    Returns
    -------
    The matrix as the route's expression: (P6) in the program, (P8) in the re-check.
    """
    left = (lambda e: e) if q is None else (lambda e: r.mm(q, e))
    lyapunov_term = r.he(left(r.mm(rule.A, s) + r.mm(rule.B, g))) + 2.0 * alpha * left(s)
    if gamma is None:
        return lyapunov_term
    pb = rule.B1 if q is None else r.mm(q, rule.B1)
    return bounded_real(r, lyapunov_term, pb, r.mm(rule.C1, s) + r.mm(rule.D12, g), rule.D11, gamma, gamma)


def relaxed_lmis(relaxation: str, r_rules: int, upsilon_ij: Callable[[int, int], Any],
                 polya_degree: int = DEFAULT_POLYA_DEGREE) -> list[tuple[str, Any]]:
    """(name, sum coef * Upsilon_ij) for every condition of the relaxation; each Upsilon_ij is
    formed once however many conditions use it."""
    cache: dict[tuple[int, int], Any] = {}
    out = []
    for cond in relaxed_conditions(r_rules, relaxation, polya_degree):
        total = None
        for coef, i, j in cond.terms:
            if (i, j) not in cache:
                cache[i, j] = upsilon_ij(i, j)
            term = coef * cache[i, j]
            total = term if total is None else total + term
        out.append((cond.name, total))
    return out


def _decision_variables(r: Route, model: TSModel):
    """X = P^{-1} and M_j = F_j X, named for every route."""
    n, m = model.n_states, model.n_inputs
    return r.symmetric("X", n), [r.matrix(f"M{j}", (m, n)) for j in range(model.n_rules)]


def min_gamma_statement(model: TSModel, relaxation: str,
                        polya_degree: int = DEFAULT_POLYA_DEGREE) -> Callable[[Route], Statement]:
    """min gamma s.t. X >= 0 and the relaxed LMIs (P6) <= 0, alpha a parameter: the solver's
    optimum gamma_opt, which the design backs off from (an infimum: X may be singular there)."""
    def build(r: Route) -> Statement:
        x, ms = _decision_variables(r, model)
        gamma = r.scalar("gamma")
        alpha = r.parameter("alpha", nonneg=True)
        lmis = relaxed_lmis(relaxation, model.n_rules,
                            lambda i, j: upsilon(r, model.rules[i], x, ms[j], alpha, gamma), polya_degree)
        n = model.n_states
        return Statement("min", gamma, [r.ge("X >= 0", x, r.zeros(n, n))]
                         + [r.le(name, u, r.zeros(*u.shape)) for name, u in lmis])
    return build


def centred_statement(model: TSModel, relaxation: str, hinf: bool,
                      polya_degree: int = DEFAULT_POLYA_DEGREE) -> Callable[[Route], Statement]:
    """max t s.t. X >= t I and the relaxed LMIs <= -t I, with alpha (and for H-infinity the design
    gamma) as parameters; t <= 1 bounds the H-infinity program, X <= I normalises the
    homogeneous decay-rate program (P3). The best-conditioned strictly feasible point: the
    certificate."""
    def build(r: Route) -> Statement:
        x, ms = _decision_variables(r, model)
        t = r.scalar("t")
        alpha = r.parameter("alpha", nonneg=True)
        gamma = r.parameter("gamma", pos=True) if hinf else None
        lmis = relaxed_lmis(relaxation, model.n_rules,
                            lambda i, j: upsilon(r, model.rules[i], x, ms[j], alpha, gamma), polya_degree)
        n = model.n_states
        constraints = [r.ge("X >= t I", x, t * r.eye(n))]
        constraints += [r.le(name, u, -t * r.eye(u.shape[0])) for name, u in lmis]
        constraints.append(r.le("t <= 1", t, 1.0) if hinf else r.le("X <= I", x, r.eye(n)))
        return Statement("max", t, constraints)
    return build


# --- The numpy re-check (the proof) -------------------------------------------------------------


def simplex_points(r: int, samples: int, seed: int) -> np.ndarray:
    """Vertices, 9 interior points of every edge, the barycentre and `samples` Dirichlet(1)
    points of the simplex {h >= 0, sum h = 1} (fixed seed)."""
    points = [np.eye(r)]
    for i, j in itertools.combinations(range(r), 2):
        for s in np.linspace(0.1, 0.9, 9):
            h = np.zeros(r)
            h[i], h[j] = s, 1.0 - s
            points.append(h[None, :])
    points.append(np.full((1, r), 1.0 / r))
    if samples and r > 1:
        points.append(np.random.default_rng(seed).dirichlet(np.ones(r), size=samples))
    return np.vstack(points)


SIMPLEX_MARGIN = "blended LMI on the simplex (sampled)"


def lmi_proof(model: TSModel, gains: list[np.ndarray], lyapunov_p: np.ndarray, gamma: float | None,
              alpha: float, relaxation: str, samples: int, seed: int,
              polya_degree: int = DEFAULT_POLYA_DEGREE) -> Proof:
    """The margins of a PDC certificate, in numpy on published numbers.

    Every LMI of the relaxation with Upsilon_ij in the form (P8) (`upsilon` with S = I, G_j = F_j,
    Q = P), P > 0, and the worst blended matrix sum_ij h_i h_j Upsilon_ij over `simplex_points`.

    Parameters
    ----------
    model : TSModel
    gains : list of ndarray
        F_j, one (m, n) matrix per rule.
    lyapunov_p : ndarray
        P, (n, n).
    gamma : float or None
        The certified H-infinity level (None: the decay-rate objective).
    alpha : float
        The certified decay rate.
    relaxation : str
    samples, seed : int
        Random simplex points of the blended check.
    polya_degree : int
        d of the Polya relaxation.

    Returns
    -------
    Proof
        Margins named by condition ("U00", "U01+U10", ...), "P > 0" and SIMPLEX_MARGIN.
    """
    r = model.n_rules
    identity = np.eye(model.n_states)
    ups = [[sym(upsilon(NUMPY, model.rules[i], identity, gains[j], alpha, gamma, q=lyapunov_p))
            for j in range(r)] for i in range(r)]
    margins = [positive_definite("P > 0", lyapunov_p)]
    margins += [negative_definite(name, m)
                for name, m in relaxed_lmis(relaxation, r, lambda i, j: ups[i][j], polya_degree)]
    stack = np.array(ups)                                  # (r, r, N, N)
    blended = [negative_definite("", np.einsum("i,j,ijkl->kl", h, h, stack)).value
               for h in simplex_points(r, samples, seed)]
    return Proof.of(margins + [Margin(SIMPLEX_MARGIN, max(blended))])


# --- One relaxation, one objective ----------------------------------------------------------------


@dataclasses.dataclass
class _Design:
    """The outcome of one relaxation's design (before it becomes a Synthesis)."""
    relaxation: str
    solver_status: Status
    reports: list[SolverReport]
    gamma: float | None = None            # design gamma
    gamma_solver_optimum: float | None = None
    decay_rate: float | None = None
    slack: float | None = None
    lyapunov_x: np.ndarray | None = None
    gains: list[np.ndarray] | None = None
    proof: Proof | None = None            # the same re-check as `check`, to choose among relaxations

    @property
    def status(self) -> Status:
        if self.proof is None:
            return self.solver_status
        return certified_status(self.solver_status, self.proof.proven)


class _Programs:
    """The min-gamma and centred programs of one relaxation on one route, each built on first use
    (cvxpy compiles it once and re-solves it with new parameters).

    The H-infinity design solves each program once (min gamma at the imposed alpha, then the
    centred program at the design gamma): on cvxpy both are stated through their affine maps
    (synth.lmi_affine, the same inequalities; cvxpy's atom-by-atom compilation of the two
    programs cost about 40 solves of this small SDP, bench/bench_fuzzy.py). The decay-rate
    bisection re-solves the centred program at many alphas, so it keeps synth.lmi's
    Parameter-ised route."""

    def __init__(self, backend: str, solver: str, model: TSModel, relaxation: str, hinf: bool,
                 polya_degree: int = DEFAULT_POLYA_DEGREE):
        self.backend, self.solver = backend, solver
        self.model, self.relaxation, self.hinf, self.polya_degree = model, relaxation, hinf, polya_degree
        self.options = SCS_OPTIONS if (backend, solver) == ("cvxpy", "SCS") else {}
        self._built: dict[str, Any] = {}

    def _program(self, name: str, statement):
        if name not in self._built:
            self._built[name] = lmi.program(self.backend, statement, self.solver)
        return self._built[name]

    def _affine(self) -> bool:
        return self.backend == "cvxpy" and self.hinf

    def min_gamma(self, alpha: float) -> lmi.Solution:
        statement = min_gamma_statement(self.model, self.relaxation, self.polya_degree)
        if self._affine():
            return AffineProgram(statement, self.solver, objective=("gamma",),
                                 params={"alpha": alpha}).solve(**self.options)
        return self._program("min_gamma", statement).solve({"alpha": alpha}, **self.options)

    def centred(self, alpha: float, gamma: float | None) -> lmi.Solution:
        statement = centred_statement(self.model, self.relaxation, self.hinf, self.polya_degree)
        params = {"alpha": alpha} if gamma is None else {"alpha": alpha, "gamma": gamma}
        if self._affine():
            return AffineProgram(statement, self.solver, objective=("t",), params=params).solve(**self.options)
        return self._program("centred", statement).solve(params, **self.options)


def _solved(solution: lmi.Solution) -> bool:
    return solution.report.status in (Status.OPTIMAL, Status.INACCURATE) and solution.values is not None


def _finish(design: _Design, values: dict, spec: PdcSpec, alpha: float, gamma: float | None) -> _Design:
    """P = X^{-1}, F_j = M_j X^{-1}, and their re-check in numpy."""
    x = sym(values["X"])
    if not np.all(np.isfinite(x)) or min_eig(x) <= 0.0:
        if design.solver_status == Status.OPTIMAL:
            design.solver_status = Status.INACCURATE
        design.lyapunov_x = x
        return design
    lyapunov_p = sym(np.linalg.inv(x))
    gains = [np.atleast_2d(values[f"M{j}"]) @ lyapunov_p for j in range(spec.model.n_rules)]
    design.lyapunov_x, design.gains = x, gains
    design.proof = lmi_proof(spec.model, gains, lyapunov_p, gamma, alpha, design.relaxation,
                             spec.simplex_samples, spec.seed, spec.polya_degree)
    return design


def _design_hinf(spec: PdcSpec, relaxation: str, backend: str, solver: str,
                 options: SolveOptions | None = None) -> _Design:
    stage = f"min gamma, then the design point ({relaxation})"
    report = options.report if options is not None else (lambda *_: None)
    programs = _Programs(backend, solver, spec.model, relaxation, True, spec.polya_degree)
    report(stage, 0, 2)
    solution = programs.min_gamma(spec.decay_rate)
    report(stage, 1, 2)
    design = _Design(relaxation, solution.report.status, [solution.report])
    if not _solved(solution):
        return design
    gamma_opt = float(solution.values["gamma"])
    # The infimum is approached as P grows; back off for a well-conditioned certificate (P8).
    gamma_design = gamma_opt * (1.0 + spec.gamma_margin_rel)
    solution = programs.centred(spec.decay_rate, gamma_design)
    report(stage, 2, 2)
    design.reports.append(solution.report)
    design.solver_status = solution.report.status
    design.gamma, design.gamma_solver_optimum = gamma_design, gamma_opt
    if not _solved(solution):
        return design
    design.slack = float(solution.values["t"])
    if design.slack <= 0.0:   # no strictly feasible point at the design gamma: not a certificate
        design.solver_status = Status.INACCURATE
    return _finish(design, solution.values, spec, spec.decay_rate, gamma_design)


def _design_decay(spec: PdcSpec, relaxation: str, backend: str, solver: str,
                  options: SolveOptions) -> _Design:
    programs = _Programs(backend, solver, spec.model, relaxation, False, spec.polya_degree)

    def feasible(alpha: float) -> tuple[lmi.Solution, bool]:
        solution = programs.centred(alpha, None)
        return solution, _solved(solution) and float(solution.values["t"]) > SLACK_FEASIBLE

    alpha = spec.decay_rate
    solution, ok = feasible(alpha)
    reports = [solution.report]
    if spec.objective == "max-decay-rate" and ok:
        # Bisection on alpha (a generalised eigenvalue problem): [low feasible, high infeasible].
        low, high = alpha, spec.decay_rate_cap
        solution_high, ok_high = feasible(high)
        reports.append(solution_high.report)
        if ok_high:
            low = high
        steps = int(np.ceil(np.log2(max((high - low) / spec.decay_rate_tol, 1.0))))
        for step in range(steps if not ok_high else 0):
            mid = 0.5 * (low + high)
            solution_mid, ok_mid = feasible(mid)
            reports.append(solution_mid.report)
            low, high = (mid, high) if ok_mid else (low, mid)
            options.report(f"decay-rate bisection ({relaxation})", step + 1, steps)
        alpha = low
        solution, ok = feasible(alpha)   # re-solve at the certified alpha (its values)
        reports.append(solution.report)
    design = _Design(relaxation, solution.report.status, reports, decay_rate=alpha)
    if not _solved(solution):
        return design
    design.slack = float(solution.values["t"])
    if not ok:
        # The solver's optimum of the normalised problem has no positive slack: no strictly
        # feasible (X, M) exists at this alpha, a verdict of infeasibility of the strict LMIs.
        design.solver_status = Status.INFEASIBLE
        return design
    return _finish(design, solution.values, spec, alpha, None)


def _combined_report(design: _Design, backend: str, solver: str) -> SolverReport:
    """Total solve time and iterations of every solve; status of the certifying (last) one."""
    last = design.reports[-1]
    iterations = [r.iterations for r in design.reports if r.iterations is not None]
    return SolverReport(backend, solver, float(sum(r.solve_s for r in design.reports)),
                        int(sum(iterations)) if iterations else None,
                        f"{last.status_raw} ({len(design.reports)} solves)", last.status)


def synthesize(spec: PdcSpec, options: SolveOptions) -> Synthesis:
    """Design the PDC gains for every relaxation asked for and publish the best certified one.

    Parameters
    ----------
    spec : PdcSpec
    options : SolveOptions
        Route ("cvxpy" default, or "picos"), solver, progress callback.

    Returns
    -------
    Synthesis
        The solver's verdict on the chosen design (the proof is `check`, run by the pipeline);
        controller `F` (one gain per rule), certificate `P`, `X`, `gamma` or `decay_rate`,
        `slack` and the per-relaxation table `relaxations`.
    """
    backend = options.backend or KIND.default_backend
    solver = backends.check_backend(options, KIND.backends, KIND.name)
    relaxations = RELAXATIONS if spec.relaxation == "all" else (spec.relaxation,)
    designs = {}
    for k, relaxation in enumerate(relaxations):
        if spec.objective == "hinf":
            designs[relaxation] = _design_hinf(spec, relaxation, backend, solver, options)
        else:
            designs[relaxation] = _design_decay(spec, relaxation, backend, solver, options)
        options.report("relaxation", k + 1, len(relaxations))
    chosen = _choose(designs, spec.objective)
    return _synthesis(spec, designs, chosen, backend, solver)


def _choose(designs: dict[str, _Design], objective: str) -> _Design:
    """The best design the re-check proves (smallest gamma / largest alpha); else the last tried."""
    proven = [d for d in designs.values() if d.status.solved]
    if not proven:
        return list(designs.values())[-1]
    if objective == "hinf":
        return min(proven, key=lambda d: d.gamma)
    return max(proven, key=lambda d: d.decay_rate)


def _synthesis(spec: PdcSpec, designs: dict[str, _Design], chosen: _Design, backend: str,
               solver: str) -> Synthesis:
    # No gains, no controller: the pipeline then has nothing to prove and keeps the solver's verdict.
    controller: dict[str, Any] = {} if chosen.gains is None else {
        "law": "u = sum_j h_j(x) F_j x", "relaxation": chosen.relaxation, "F": chosen.gains}
    certificate: dict[str, Any] = {"relaxation": chosen.relaxation, "objective": spec.objective}
    if spec.objective == "hinf":
        certificate["gamma"] = chosen.gamma
        certificate["gamma_solver_optimum"] = chosen.gamma_solver_optimum
        certificate["gamma_margin_rel"] = spec.gamma_margin_rel
        certificate["decay_rate"] = spec.decay_rate
    else:
        certificate["decay_rate"] = chosen.decay_rate
    if chosen.gains is not None:
        certificate["P"] = sym(np.linalg.inv(chosen.lyapunov_x))
        certificate["X"] = chosen.lyapunov_x
        certificate["simplex_points"] = len(simplex_points(spec.model.n_rules, spec.simplex_samples, spec.seed))
    certificate["slack"] = chosen.slack
    certificate["relaxations"] = {
        name: {"status": d.status, "gamma": d.gamma, "decay_rate": d.decay_rate,
               "margin": None if d.proof is None else d.proof.margin}
        for name, d in designs.items()}
    return Synthesis(chosen.solver_status, controller, certificate, _combined_report(chosen, backend, solver))


def check(spec: PdcSpec, controller: dict, certificate: dict) -> Proof:
    """The proof of a PDC certificate: `lmi_proof` on the published F_j, P, gamma and decay rate.

    Parameters
    ----------
    spec : PdcSpec
    controller : dict
        `F`: one gain per rule (lists of rows).
    certificate : dict
        `relaxation`, `P`, `decay_rate` and, for H-infinity, `gamma`.

    Returns
    -------
    Proof
        As `lmi_proof`: P > 0, every relaxed LMI, the blended LMI on the sampled simplex.

    Raises
    ------
    SpecError
        If the certificate names a relaxation the spec did not ask for.
    """
    relaxation = certificate["relaxation"]
    allowed = RELAXATIONS if spec.relaxation == "all" else (spec.relaxation,)
    if relaxation not in allowed:
        raise SpecError("certificate.relaxation", f"must be one of {', '.join(allowed)}; got {relaxation!r}")
    gains = [np.atleast_2d(np.array(f, dtype=float)) for f in controller["F"]]
    lyapunov_p = np.array(certificate["P"], dtype=float)
    gamma = float(certificate["gamma"]) if spec.objective == "hinf" else None
    alpha = float(certificate["decay_rate"])
    return lmi_proof(spec.model, gains, lyapunov_p, gamma, alpha, relaxation, spec.simplex_samples, spec.seed,
                     spec.polya_degree)


KIND = Kind(
    name="ts-pdc-state-feedback",
    summary="T-S fuzzy PDC state feedback (decay rate or H-infinity; four relaxations)",
    backends=("cvxpy", "picos"),
    parse_spec=parse_spec, synthesize=synthesize, check=check,
    key_figures=("certificate.gamma", "certificate.decay_rate"),
)
