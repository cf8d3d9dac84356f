"""Takagi-Sugeno (T-S) fuzzy models as typed specs, and the sector-nonlinearity construction.

Usage (for the kinds built on this layer, e.g. ts-pdc-state-feedback and ts-hinf-dofc)::

    from synth.ts_model import parse_model, sector_model, model_to_dict, Premise

    model = parse_model(raw["model"], field="model")   # SpecError("model.rules[1].B", ...) on bad input
    model.n_rules, model.n_states, model.n_inputs, model.n_outputs
    model.rules[i].A, .B, .C, .B1, .C1, .D11, .D12      # numpy arrays; the last four may be None
    h = model.memberships(x)                            # shape (r,), h >= 0, sum(h) == 1
    model.a(x), model.b(x), model.c(x)                  # sum_i h_i(x) A_i, ... (the blended model)
    model.blend("C1", x)                                # any rule matrix by name
    model_to_dict(model)                                # the normalised JSON form (spec digests)

    # exact T-S model of xdot = A(x) x + B(x) u with A(x) = A0 + sum_k z_k(x) A_k, ... :
    z1 = Premise("z1", "sin2", state=0, min=0.0, max=1.0)
    model = sector_model({"A": A0, "B": B0, "C": C0}, [{"A": A1, "B": B1}], [z1])

JSON form (agreed between the T-S kinds)::

    "model": {"premises": [{"name": "z1", "function": "sin2", "state": 0, "min": 0.0, "max": 1.0}],
              "rules": [{"A": [[...]], "B": [[...]], "C": [[...]],
                         optional "B1", "C1", "D11", "D12"}, ...],
              optional "state_bounds": [[lo, hi], ...]}

Mathematics (docs/fuzzy-pdc.md, section 1). Premise k is z_k = f_k(x[s_k]) with f_k from
PREMISE_FUNCTIONS, and min_k <= z_k <= max_k on the region R = {x : lo <= x <= hi} (the whole
space when `state_bounds` is absent). Each premise splits into two weights (the sector
nonlinearity method, Tanaka & Wang 2001, sec. 2.2)

    w_k^0(z_k) = (z_k - min_k) / (max_k - min_k)     (z_k at its max)
    w_k^1(z_k) = (max_k - z_k) / (max_k - min_k)     (z_k at its min),

so w_k^0 + w_k^1 = 1 and z_k = w_k^0 max_k + w_k^1 min_k. With p premises there are r = 2^p rules;
rule i (0-based) has bit k of i (k = 0 the most significant) equal to b_k(i), and

    h_i(x) = prod_k w_k^{b_k(i)}(z_k(x)),      sum_i h_i = prod_k (w_k^0 + w_k^1) = 1,

so rule i is the vertex where h_i = 1 (z_k at max_k when b_k(i) = 0, at min_k when 1). If a
matrix is affine in the premises, M(z) = M0 + sum_k z_k M_k, then with M_i = M(z at vertex i)

    sum_i h_i M_i = M0 + sum_k (sum_i h_i z_k^{(i)}) M_k = M0 + sum_k z_k M_k = M(z),

because summing the product weights over all bits except k leaves w_k^0 max_k + w_k^1 min_k = z_k.
That is why the sector model is exact on R and nowhere needs an approximation.

Outside R (a trajectory leaving `state_bounds`) the weights are clipped to [0, 1]: the
memberships stay in the simplex, but the model is then no longer exact.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from synth.errors import SpecError
from synth.spec import check_fields, choice, matrix, number

# --- The premise-function library -------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PremiseFunction:
    """A scalar function of one state; `global_range` is its range over the whole real line
    (None when unbounded: such a premise needs `state_bounds` on its state). `derivative` is
    f'(x), `slope_bound` sup |f'| over the real line (None when unbounded) and
    `curvature_bound` sup |f''| (None when unbounded or not given): they bound how fast a
    membership can change, |f'(x)| <= min(slope_bound, |f'(0)| + curvature_bound |x|)
    (`premise_slope`, used by fuzzy Lyapunov functions)."""
    name: str
    evaluate: Callable[[np.ndarray], np.ndarray]
    global_range: tuple[float, float] | None
    derivative: Callable[[np.ndarray], np.ndarray] | None = None
    slope_bound: float | None = None
    curvature_bound: float | None = None


def _sinc(x: np.ndarray) -> np.ndarray:
    # sin(x)/x with its limit 1 at 0; numpy's sinc is sin(pi t)/(pi t).
    return np.sinc(np.asarray(x, dtype=float) / np.pi)


def _sinc_derivative(x: np.ndarray) -> np.ndarray:
    # (x cos x - sin x)/x^2, with its series -x/3 near 0
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-4
    safe = np.where(small, 1.0, x)
    return np.where(small, -x / 3.0, (safe * np.cos(safe) - np.sin(safe)) / safe ** 2)


def _tanh_over_x(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-8
    return np.where(small, 1.0 - x ** 2 / 3.0, np.tanh(x) / np.where(small, 1.0, x))


def _tanh_over_x_derivative(x: np.ndarray) -> np.ndarray:
    # (x / cosh^2 x - tanh x)/x^2, with its series -2x/3 near 0
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-4
    safe = np.where(small, 1.0, x)
    return np.where(small, -2.0 * x / 3.0, (safe / np.cosh(safe) ** 2 - np.tanh(safe)) / safe ** 2)


# Global minimum of sin(x)/x: at the first positive root of tan x = x, x = 4.493409457909064.
_SINC_MIN = float(np.sin(4.493409457909064) / 4.493409457909064)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=float)))


# sup |f'| over the real line: exact for the trigonometric functions, tanh (1 at 0) and the
# sigmoid (1/4 at 0); for sinc and tanh(x)/x the sampled maxima 0.43618 and 0.34342 (step 6e-5 on
# [-60, 60], where both derivatives have decayed below 1/60) rounded up. sup |f''|: exact for
# sin, cos (1), sin^2, cos^2 (2 |cos 2x|), square (2), tanh (4 / 3^(3/2) = 0.7698 at
# x = asinh(1/sqrt 2)), the sigmoid (1/(6 sqrt 3) = 0.0962) and sinc (1/3 at 0).
PREMISE_FUNCTIONS: dict[str, PremiseFunction] = {f.name: f for f in (
    PremiseFunction("identity", lambda x: np.asarray(x, dtype=float), None, np.ones_like, 1.0, 0.0),
    PremiseFunction("sin", np.sin, (-1.0, 1.0), np.cos, 1.0, 1.0),
    PremiseFunction("cos", np.cos, (-1.0, 1.0), lambda x: -np.sin(x), 1.0, 1.0),
    PremiseFunction("sin2", lambda x: np.sin(x) ** 2, (0.0, 1.0), lambda x: np.sin(2.0 * np.asarray(x, float)),
                    1.0, 2.0),
    PremiseFunction("cos2", lambda x: np.cos(x) ** 2, (0.0, 1.0), lambda x: -np.sin(2.0 * np.asarray(x, float)),
                    1.0, 2.0),
    PremiseFunction("square", lambda x: np.asarray(x, dtype=float) ** 2, None, lambda x: 2.0 * np.asarray(x, float),
                    None, 2.0),
    PremiseFunction("cube", lambda x: np.asarray(x, dtype=float) ** 3, None, lambda x: 3.0 * np.asarray(x, float) ** 2),
    PremiseFunction("abs", np.abs, None, np.sign, 1.0),
    PremiseFunction("sinc", _sinc, (_SINC_MIN, 1.0), _sinc_derivative, 0.4362, 1.0 / 3.0),
    PremiseFunction("tanh", np.tanh, (-1.0, 1.0), lambda x: 1.0 / np.cosh(x) ** 2, 1.0, 0.7699),
    PremiseFunction("exp", np.exp, None, np.exp),
    PremiseFunction("sigmoid", _sigmoid, (0.0, 1.0), lambda x: _sigmoid(x) * (1.0 - _sigmoid(x)), 0.25, 0.0963),
    # tanh(x)/x, limit 1 at 0: the sector of a saturating term
    PremiseFunction("tanh_over_x", _tanh_over_x, (0.0, 1.0), _tanh_over_x_derivative, 0.3435),
)}

RULE_MATRICES = ("A", "B", "C", "B1", "C1", "D11", "D12")
REQUIRED_RULE_MATRICES = ("A", "B", "C")
PERFORMANCE_MATRICES = ("B1", "C1", "D11", "D12")

# Grid used to check a premise's range over its state's interval (and, for globally bounded
# functions without state bounds, over a window covering their extrema).
RANGE_GRID_POINTS = 20001
RANGE_TOL = 1e-9          # relative to max - min: grid round-off, not a modelling slack
GLOBAL_WINDOW = 8.0 * np.pi


# --- Typed model --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Premise:
    """z = function(x[state]), known to lie in [min, max] on the model's region."""
    name: str
    function: str
    state: int
    min: float
    max: float

    def value(self, x: np.ndarray) -> float:
        return float(PREMISE_FUNCTIONS[self.function].evaluate(np.asarray(x, dtype=float)[self.state]))

    def weight_at_max(self, x: np.ndarray) -> float:
        """(z - min) / (max - min), clipped to [0, 1] (clipping only acts outside the region)."""
        return float(np.clip((self.value(x) - self.min) / (self.max - self.min), 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class TSRule:
    """The local linear model of one rule; performance matrices are None when not given."""
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    B1: np.ndarray | None = None
    C1: np.ndarray | None = None
    D11: np.ndarray | None = None
    D12: np.ndarray | None = None

    def get(self, name: str) -> np.ndarray | None:
        return getattr(self, name)


@dataclasses.dataclass(frozen=True)
class TSModel:
    """xdot = sum_i h_i(x) (A_i x + B_i u [+ B1_i w]), y = sum_i h_i C_i x [, v = ...]."""
    premises: tuple[Premise, ...]
    rules: tuple[TSRule, ...]
    state_bounds: np.ndarray | None = None   # shape (n, 2) of [lo, hi], None = everywhere

    @property
    def n_rules(self) -> int:
        return len(self.rules)

    @property
    def n_premises(self) -> int:
        return len(self.premises)

    @property
    def n_states(self) -> int:
        return self.rules[0].A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.rules[0].B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.rules[0].C.shape[0]

    def has(self, name: str) -> bool:
        """True when every rule carries matrix `name` (validation makes it all or none)."""
        return all(rule.get(name) is not None for rule in self.rules)

    def rule_bits(self, i: int) -> tuple[int, ...]:
        """b_k(i) for k = 0..p-1 (k = 0 the most significant bit): 0 = z_k at max, 1 = at min."""
        p = self.n_premises
        return tuple((i >> (p - 1 - k)) & 1 for k in range(p))

    def vertex(self, i: int) -> np.ndarray:
        """Premise values z^{(i)} at rule i's vertex."""
        return np.array([prem.max if bit == 0 else prem.min
                         for prem, bit in zip(self.premises, self.rule_bits(i))])

    def premise_values(self, x: np.ndarray) -> np.ndarray:
        return np.array([prem.value(x) for prem in self.premises])

    def memberships(self, x: np.ndarray) -> np.ndarray:
        """h(x), shape (r,): products of the premise weights in the rule order above."""
        h = np.ones(1)
        for prem in self.premises:
            w_max = float(prem.weight_at_max(x))
            # Kronecker order (outer product, flattened) makes premise 0 the most significant bit
            # of the rule index; np.kron itself costs ~30 us a call on vectors this small.
            h = np.multiply.outer(h, (w_max, 1.0 - w_max)).ravel()
        return h

    def blend(self, name: str, x: np.ndarray) -> np.ndarray:
        """sum_i h_i(x) M_i for the rule matrix `name` (A, B, C, B1, C1, D11, D12)."""
        if not self.has(name):
            raise KeyError(f"the model's rules carry no {name}")
        h = self.memberships(x)
        return sum(hi * rule.get(name) for hi, rule in zip(h, self.rules))

    def a(self, x: np.ndarray) -> np.ndarray:
        return self.blend("A", x)

    def b(self, x: np.ndarray) -> np.ndarray:
        return self.blend("B", x)

    def c(self, x: np.ndarray) -> np.ndarray:
        return self.blend("C", x)

    def b1(self, x: np.ndarray) -> np.ndarray:
        return self.blend("B1", x)

    def c1(self, x: np.ndarray) -> np.ndarray:
        return self.blend("C1", x)

    def d11(self, x: np.ndarray) -> np.ndarray:
        return self.blend("D11", x)

    def d12(self, x: np.ndarray) -> np.ndarray:
        return self.blend("D12", x)


# --- Validation ---------------------------------------------------------------------------------

# Size limits, checked at parse time: every pair of rules gives an LMI (r^2 of them for r = 2^p
# rules), each of a size growing with the states and channels; specs beyond these are refused
# before anything is solved (the service also bounds each solver process's memory).
MAX_STATES = 30        # states, and inputs / outputs / disturbances / performance outputs each
MAX_PREMISES = 4       # 16 rules, 256 rule pairs


def parse_premise(raw: Any, field: str, n_states: int | None = None) -> Premise:
    """Validate one premise {name, function, state, min, max} (SpecError naming the field)."""
    check_fields(raw, field, {"name", "function", "state", "min", "max"})
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise SpecError(f"{field}.name", "expected a non-empty string")
    function = choice(raw["function"], f"{field}.function", tuple(PREMISE_FUNCTIONS))
    high = None if n_states is None else n_states - 1
    state = number(raw["state"], f"{field}.state", low=0, high=high, integer=True)
    low_value = number(raw["min"], f"{field}.min")
    high_value = number(raw["max"], f"{field}.max")
    if not low_value < high_value:
        raise SpecError(f"{field}.max", f"must be > min ({low_value}), got {high_value}")
    return Premise(name, function, int(state), low_value, high_value)


def _parse_rule(raw: Any, field: str) -> TSRule:
    check_fields(raw, field, set(REQUIRED_RULE_MATRICES), set(PERFORMANCE_MATRICES))
    # null counts as absent, so the normalised form of a model (spec_to_dict) parses again
    values = {name: matrix(raw[name], f"{field}.{name}") if raw.get(name) is not None else None
              for name in RULE_MATRICES}
    return TSRule(**values)


def _check_dimensions(rules: Sequence[TSRule], field: str) -> None:
    """Every rule has the shapes of rule 0, A is square, and the blocks conform."""
    first = rules[0]
    n = first.A.shape[0]
    if first.A.shape != (n, n):
        raise SpecError(f"{field}[0].A", f"must be square, got shape {first.A.shape[0]}x{first.A.shape[1]}")
    expect = {"A": (n, n), "B": (n, first.B.shape[1]), "C": (first.C.shape[0], n)}
    if first.B1 is not None:
        expect["B1"] = (n, first.B1.shape[1])
    if first.C1 is not None:
        expect["C1"] = (first.C1.shape[0], n)
    if first.D12 is not None:
        nz = first.C1.shape[0] if first.C1 is not None else first.D12.shape[0]
        expect["D12"] = (nz, first.B.shape[1])
    if first.D11 is not None:
        nz = first.C1.shape[0] if first.C1 is not None else first.D11.shape[0]
        nw = first.B1.shape[1] if first.B1 is not None else first.D11.shape[1]
        expect["D11"] = (nz, nw)
    for i, rule in enumerate(rules):
        for name in RULE_MATRICES:
            value = rule.get(name)
            if (value is None) != (first.get(name) is None):
                raise SpecError(f"{field}[{i}].{name}", "must be given in every rule or in none")
            if value is not None and value.shape != expect[name]:
                raise SpecError(f"{field}[{i}].{name}",
                                f"expected shape {expect[name][0]}x{expect[name][1]}, got {value.shape[0]}x{value.shape[1]}")


def _parse_state_bounds(raw: Any, field: str, n_states: int) -> np.ndarray:
    if not isinstance(raw, list) or len(raw) != n_states:
        raise SpecError(field, f"expected a list of {n_states} [lo, hi] pairs (one per state)")
    bounds = np.empty((n_states, 2))
    for s, pair in enumerate(raw):
        if not isinstance(pair, list) or len(pair) != 2:
            raise SpecError(f"{field}[{s}]", "expected a pair [lo, hi]")
        lo = number(pair[0], f"{field}[{s}][0]")
        hi = number(pair[1], f"{field}[{s}][1]")
        if not lo < hi:
            raise SpecError(f"{field}[{s}]", f"needs lo < hi, got [{lo}, {hi}]")
        bounds[s] = (lo, hi)
    return bounds


def premise_range(function: str, interval: tuple[float, float] | None) -> tuple[float, float]:
    """(min, max) of the function over the interval (None = the real line), on a fine grid plus
    the interval's end points; the known global range for bounded functions on the real line."""
    spec = PREMISE_FUNCTIONS[function]
    if interval is None:
        if spec.global_range is None:
            raise ValueError(f"{function} is unbounded on the real line")
        return spec.global_range
    grid = np.linspace(interval[0], interval[1], RANGE_GRID_POINTS)
    values = spec.evaluate(grid)
    return float(np.min(values)), float(np.max(values))


def premise_on_region(name: str, function: str, state: int,
                      interval: tuple[float, float] | None = None) -> Premise:
    """A premise whose [min, max] is the function's range over the state's interval (tight
    bounds give the least conservative T-S model)."""
    low_value, high_value = premise_range(function, interval)
    return Premise(name, function, state, low_value, high_value)


def _check_premise_range(prem: Premise, interval: tuple[float, float] | None, field: str) -> None:
    spec = PREMISE_FUNCTIONS[prem.function]
    if interval is None and spec.global_range is None:
        raise SpecError(f"{field}.function",
                        f"{prem.function} is unbounded: give model.state_bounds for state {prem.state}")
    if interval is None:
        # Grid over a window covering the extrema of the bounded library functions, plus the
        # known global range (the sup of tanh/sigmoid is approached, not attained).
        grid = np.linspace(-GLOBAL_WINDOW, GLOBAL_WINDOW, RANGE_GRID_POINTS)
        values = np.concatenate([spec.evaluate(grid), np.array(spec.global_range)])
    else:
        grid = np.linspace(interval[0], interval[1], RANGE_GRID_POINTS)
        values = spec.evaluate(grid)
    tol = RANGE_TOL * (prem.max - prem.min)
    where = "on the real line" if interval is None else f"for x[{prem.state}] in [{interval[0]}, {interval[1]}]"
    if np.min(values) < prem.min - tol:
        raise SpecError(f"{field}.min", f"{prem.function} reaches {np.min(values):.6g} < min = {prem.min} {where}")
    if np.max(values) > prem.max + tol:
        raise SpecError(f"{field}.max", f"{prem.function} reaches {np.max(values):.6g} > max = {prem.max} {where}")


def parse_model(raw: Any, field: str = "model") -> TSModel:
    """Validate a raw T-S model.

    Parameters
    ----------
    raw : dict
        The JSON form of the module docstring: `premises`, `rules` (A, B, C and optionally B1,
        C1, D11, D12 in every rule or in none), optionally `state_bounds`.
    field : str
        The dotted name errors are reported under.

    Returns
    -------
    TSModel
        With r = 2^p rules in the order of (M2) (docs/fuzzy-pdc.md).

    Raises
    ------
    SpecError
        Naming the offending field: shapes, non-finite entries, the rule count, unknown premise
        functions, and a premise whose range over the region leaves [min, max].
    """
    check_fields(raw, field, {"premises", "rules"}, {"state_bounds"})
    raw_rules = raw["rules"]
    if not isinstance(raw_rules, list) or not raw_rules:
        raise SpecError(f"{field}.rules", "expected a non-empty list of rules")
    raw_premises = raw["premises"]
    if not isinstance(raw_premises, list):
        raise SpecError(f"{field}.premises", "expected a list of premises (empty for one rule)")
    if len(raw_premises) > MAX_PREMISES:
        raise SpecError(f"{field}.premises", f"{len(raw_premises)} premises exceed the limit of {MAX_PREMISES}")
    if len(raw_rules) > 2 ** MAX_PREMISES:
        raise SpecError(f"{field}.rules", f"{len(raw_rules)} rules exceed the limit of {2 ** MAX_PREMISES}")
    rules = tuple(_parse_rule(r, f"{field}.rules[{i}]") for i, r in enumerate(raw_rules))
    _check_dimensions(rules, f"{field}.rules")
    n = rules[0].A.shape[0]
    if n > MAX_STATES:
        raise SpecError(f"{field}.rules[0].A", f"{n} states exceed the limit of {MAX_STATES} for T-S models")
    for name in ("B", "C", "B1", "C1"):
        value = rules[0].get(name)
        count = None if value is None else (value.shape[1] if name.startswith("B") else value.shape[0])
        if count is not None and count > MAX_STATES:
            raise SpecError(f"{field}.rules[0].{name}", f"{count} channels exceed the limit of {MAX_STATES}")
    premises = tuple(parse_premise(p, f"{field}.premises[{k}]", n) for k, p in enumerate(raw_premises))
    names = [p.name for p in premises]
    if len(set(names)) != len(names):
        raise SpecError(f"{field}.premises", f"premise names must be distinct, got {names}")
    if len(rules) != 2 ** len(premises):
        raise SpecError(f"{field}.rules",
                        f"{len(premises)} premises need 2^{len(premises)} = {2 ** len(premises)} rules, got {len(rules)}")
    bounds = None
    if raw.get("state_bounds") is not None:
        bounds = _parse_state_bounds(raw["state_bounds"], f"{field}.state_bounds", n)
    model = TSModel(premises, rules, bounds)
    validate_model(model, field)
    return model


def validate_model(model: TSModel, field: str = "model") -> None:
    """The checks that need the whole model: each premise's range on the region.

    That is also the membership check: h_i is a product of the sector weights
    (z_k - min)/(max - min) and (max - z_k)/(max - min), which are nonnegative and sum to 1
    exactly when min <= z_k <= max, so the memberships lie in the simplex on the whole region
    iff every premise's range does (tests/test_ts_model.py samples it).
    """
    for k, prem in enumerate(model.premises):
        interval = None if model.state_bounds is None else tuple(model.state_bounds[prem.state])
        _check_premise_range(prem, interval, f"{field}.premises[{k}]")


# --- Sector nonlinearity ------------------------------------------------------------------------


def sector_model(constant: Mapping[str, np.ndarray], slopes: Sequence[Mapping[str, np.ndarray]],
                 premises: Sequence[Premise | Mapping], state_bounds: np.ndarray | None = None,
                 field: str = "model") -> TSModel:
    """The exact T-S model of matrices affine in the premises, M(z) = M0 + sum_k z_k M_k.

    Rule i's matrix is M(z^{(i)}) with z^{(i)} the vertex of rule i (module docstring), so the
    blended model equals M(z(x)) wherever the premises lie in their bounds (M3).

    Parameters
    ----------
    constant : mapping
        M0 for each matrix name (A, B, C required; B1, C1, D11, D12 optional).
    slopes : sequence of mappings
        slopes[k] holds M_k for the matrices that depend on z_k (missing names: zero).
    premises : sequence of Premise or premise dicts
        z_1 .. z_p with their bounds.
    state_bounds : ndarray, optional
        (n, 2) box of the region R (None: the whole state space).
    field : str
        The dotted name errors are reported under.

    Returns
    -------
    TSModel
    """
    premises = tuple(p if isinstance(p, Premise) else parse_premise(p, f"{field}.premises[{k}]")
                     for k, p in enumerate(premises))
    if len(slopes) != len(premises):
        raise SpecError(f"{field}.premises", f"{len(slopes)} slope sets for {len(premises)} premises")
    for name in REQUIRED_RULE_MATRICES:
        if name not in constant:
            raise SpecError(f"{field}.{name}", "the constant part needs A, B and C")
    for k, slope in enumerate(slopes):
        unknown = set(slope) - set(constant)
        if unknown:
            raise SpecError(f"{field}.slopes[{k}].{sorted(unknown)[0]}", "no constant part for this matrix")
    constant = {name: np.atleast_2d(np.asarray(value, dtype=float)) for name, value in constant.items()}
    shell = TSModel(premises, (TSRule(**constant),) * (2 ** len(premises)),
                    None if state_bounds is None else np.asarray(state_bounds, dtype=float))
    rules = []
    for i in range(shell.n_rules):
        z = shell.vertex(i)
        values = {}
        for name, base in constant.items():
            value = base.copy()
            for k, slope in enumerate(slopes):
                if name in slope:
                    value = value + z[k] * np.atleast_2d(np.asarray(slope[name], dtype=float))
            values[name] = value
        rules.append(TSRule(**values))
    _check_dimensions(rules, f"{field}.rules")
    model = TSModel(premises, tuple(rules), shell.state_bounds)
    validate_model(model, field)
    return model


def model_to_dict(model: TSModel) -> dict:
    """The JSON form of a model (lists of rows; absent performance matrices left out), which
    `parse_model` reads back to the same model."""
    out = {
        "premises": [dataclasses.asdict(p) for p in model.premises],
        "rules": [{name: rule.get(name).tolist() for name in RULE_MATRICES if rule.get(name) is not None}
                  for rule in model.rules],
    }
    if model.state_bounds is not None:
        out["state_bounds"] = model.state_bounds.tolist()
    return out


# --- Membership rates and Polya relaxations, shared by the T-S kinds ----------------------------


@dataclasses.dataclass(frozen=True)
class PremiseSlope:
    """|dw/dx| <= min(cap, (at_zero + curvature |x - 0|)) / width for the weight w = (z - min)/width
    of one premise z = f(x[state]) (cap, at_zero, curvature: sup |f'| on the region, |f'(0)|,
    sup |f''|; curvature None when unknown). Then every membership h_i = prod_k w_k changes at
    most at sum_k |w_k dot| (each partial derivative of h_i is a product of the other weights,
    all in [0, 1]): `membership_rate_bound` of a trajectory."""
    state: int
    width: float
    cap: float
    at_zero: float
    curvature: float | None

    def bound(self, x_abs: float) -> float:
        """sup |dw/dx| over |x[state]| <= x_abs."""
        slope = self.cap
        if self.curvature is not None:
            slope = min(slope, self.at_zero + self.curvature * x_abs)
        return slope / self.width


def premise_slope(prem: Premise, interval: tuple[float, float] | None = None) -> PremiseSlope:
    """The slope bound of a premise's weight (`PremiseSlope`) on the real line (interval None:
    the function's known `slope_bound`) or on an interval (the maximum of |f'| on a grid of
    RANGE_GRID_POINTS points and the end points); cap = inf when it is unbounded."""
    spec = PREMISE_FUNCTIONS[prem.function]
    if interval is None:
        cap = math.inf if spec.slope_bound is None else spec.slope_bound
    else:
        grid = np.concatenate([np.linspace(interval[0], interval[1], RANGE_GRID_POINTS), np.array(interval)])
        cap = float(np.max(np.abs(spec.derivative(grid))))
    at_zero = abs(float(spec.derivative(np.zeros(1))[0]))
    return PremiseSlope(prem.state, prem.max - prem.min, cap, at_zero, spec.curvature_bound)


def premise_slopes(model: TSModel) -> tuple[PremiseSlope, ...]:
    """`premise_slope` of every premise on the model's region."""
    return tuple(premise_slope(prem, None if model.state_bounds is None else tuple(model.state_bounds[prem.state]))
                 for prem in model.premises)


def membership_rates(model: TSModel, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
    """h dot at the state x moving at xdot (chain rule on the weights; a weight clipped at 0 or 1
    outside the region does not move): what a simulation compares with the bound phi."""
    h, hdot = np.ones(1), np.zeros(1)
    for prem in model.premises:
        w = (prem.value(x) - prem.min) / (prem.max - prem.min)
        inside = 0.0 <= w <= 1.0
        w = float(np.clip(w, 0.0, 1.0))
        slope = float(PREMISE_FUNCTIONS[prem.function].derivative(np.array([x[prem.state]]))[0])
        wdot = slope * float(xdot[prem.state]) / (prem.max - prem.min) if inside else 0.0
        pair, pair_dot = np.array([w, 1.0 - w]), np.array([wdot, -wdot])
        h, hdot = np.multiply.outer(h, pair).ravel(), (np.multiply.outer(hdot, pair) + np.multiply.outer(h, pair_dot)).ravel()
    return hdot


def membership_rate_vertices(r: int, bound: float) -> tuple[tuple[float, ...], ...]:
    """The vertices of {d in R^r : |d_i| <= bound, sum_i d_i = 0}, the rates hdot of memberships
    that sum to one and change at most at `bound`. A vertex has every coordinate but at most
    one at +-bound (a linear program's basic solution: r - 1 active bounds and the equality); for
    r = 2 they are (bound, -bound) and (-bound, bound)."""
    vertices = set()
    for free in range(r):
        others = [i for i in range(r) if i != free]
        for signs in itertools.product((-1.0, 1.0), repeat=r - 1):
            d = [0.0] * r
            for sign, i in zip(signs, others):
                d[i] = sign * bound
            d[free] = -sum(d)
            if abs(d[free]) <= bound * (1.0 + 1e-12):
                vertices.add(tuple(d))
    return tuple(sorted(vertices))


def polya_terms(r: int, order: int, degree: int
                ) -> list[tuple[tuple[int, ...], float, list[tuple[float, tuple[int, ...]]]]]:
    """Polya's relaxation of a homogeneous sum of order `order` over r memberships:

        sum_{i_1..i_order} h_i1 ... h_i_order U_{i_1..i_order}  (h on the simplex)

    is multiplied by (h_1 + ... + h_r)^degree (= 1) and written as sum_alpha h^alpha C_alpha over
    the multi-indices |alpha| = order + degree, with

        C_alpha = sum over index tuples I with beta = alpha - e_I >= 0 of  multinomial(degree; beta) U_I.

    Every C_alpha < 0 implies the sum < 0 (h^alpha >= 0, not all zero); as the degree grows the
    conditions become necessary too (Sala and Arino, "Asymptotically necessary and sufficient
    conditions for stability and performance in fuzzy control: Applications of Polya's theorem",
    Fuzzy Sets and Systems 158(24), 2007). Returns (alpha, total, [(weight, I), ...]) with the
    weights normalised to sum to one, total their sum before (a positive scaling of each
    condition, so the LMIs are equally scaled however large the multinomials grow).
    """
    out = []
    for alpha in _compositions(order + degree, r):
        terms = []
        for index in itertools.product(range(r), repeat=order):
            beta = list(alpha)
            for i in index:
                beta[i] -= 1
            if min(beta) < 0:
                continue
            terms.append((_multinomial(degree, beta), index))
        total = sum(w for w, _ in terms)
        out.append((alpha, total, [(w / total, index) for w, index in terms]))
    return out


def _compositions(total: int, parts: int) -> list[tuple[int, ...]]:
    """All tuples of `parts` nonnegative integers summing to `total`, in lexicographic order."""
    if parts == 1:
        return [(total,)]
    return [(first,) + rest for first in range(total, -1, -1) for rest in _compositions(total - first, parts - 1)]


def _multinomial(n: int, parts: Sequence[int]) -> float:
    value = math.factorial(n)
    for k in parts:
        value //= math.factorial(k)
    return float(value)
