"""A fourth route of synth.lmi: a statement's constraints as explicit affine maps, compiled by
cvxpy in a fraction of the time its atom-by-atom form takes.

A statement written once over a route (synth.lmi) builds, on the cvxpy route, one cvxpy atom per
product, transpose and block: for the T-S output-feedback program (6 LMIs of size 11, 183 scalar
unknowns) that is thousands of atoms, and cvxpy's compilation costs about five solves of the SDP
(docs/fuzzy.md section 11). Every matrix inequality of such a program is affine in the unknowns,

    D(v) = D_0 + sum_i v_i D_i,         v = the scalar unknowns (entries of X, Y, Ah, ..., eta, t),

so the same statement evaluated on `AffineRoute` -- whose "numbers" are `Affine` expressions that
carry D_0 and the stack (D_1, ..., D_m) and whose algebra is numpy's on the stack -- yields every
D_i at once. `AffineProgram` states the program to cvxpy as one vector variable v and one
constraint per inequality, `reshape(F v + d_0) << 0` with F = [vec D_1, ..., vec D_m] (symmetrised),
which cvxpy compiles as a handful of atoms. The SDP handed to the solver is the same set of
inequalities: `tests/test_lmi_affine.py` checks entry by entry that each constraint's affine map
at random v equals the numpy route's evaluation of the statement at the same point, and
`tests/test_ts_dofc.py` that the matrix cvxpy constrained at the solver's v equals it too.

Objective and the bounds of named scalar unknowns are cvxpy Parameters, so one compilation serves
several programs over the same inequalities: "minimise eta" and "maximise t at eta <= eta_d" (the
two solves of a minimise-then-centre synthesis, synth.ts_dofc). Parameters of the statement
itself (`r.parameter`) take fixed values at build time.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from synth import backends
from synth.lmi import Constraint, Route, Solution, Statement, StatementFn

class Affine:
    """const + sum_i v_i coef[i]: `const` has the expression's shape (() or 2-D), `coef` that shape
    behind a leading axis over the scalar unknowns declared so far (shorter stacks are zero-padded)."""
    __array_priority__ = 1000       # ndarray @ Affine and ndarray * Affine defer to Affine

    def __init__(self, const: np.ndarray | float, coef: np.ndarray):
        self.const = np.asarray(const, dtype=float)
        self.coef = coef

    @property
    def shape(self) -> tuple[int, ...]:
        return self.const.shape

    @property
    def width(self) -> int:
        return self.coef.shape[0]

    @property
    def T(self) -> "Affine":
        return Affine(self.const.T, np.swapaxes(self.coef, -1, -2) if self.coef.ndim == 3 else self.coef)

    def widened(self, width: int) -> "Affine":
        if self.width >= width:
            return self
        pad = np.zeros((width - self.width,) + self.coef.shape[1:])
        return Affine(self.const, np.concatenate([self.coef, pad]))

    @staticmethod
    def of(value: Any, width: int) -> "Affine":
        """`value` (an Affine, an array or a number) as an Affine of at least `width` unknowns."""
        if isinstance(value, Affine):
            return value.widened(width)
        const = np.asarray(value, dtype=float)
        return Affine(const, np.zeros((width,) + const.shape))

    def _pair(self, other: Any) -> tuple["Affine", "Affine"]:
        width = max(self.width, other.width if isinstance(other, Affine) else 0)
        return self.widened(width), Affine.of(other, width)

    def __add__(self, other: Any) -> "Affine":
        a, b = self._pair(other)
        ca, cb = a.coef, b.coef
        if a.shape == () and b.shape != ():        # a scalar unknown plus a matrix: broadcast
            ca = ca[:, None, None]
        elif b.shape == () and a.shape != ():
            cb = cb[:, None, None]
        return Affine(a.const + b.const, ca + cb)

    __radd__ = __add__

    def __neg__(self) -> "Affine":
        return Affine(-self.const, -self.coef)

    def __sub__(self, other: Any) -> "Affine":
        return self + (-other)

    def __rsub__(self, other: Any) -> "Affine":
        return (-self) + other

    def _constant(self) -> float | None:
        return float(self.const) if self.shape == () and not np.any(self.coef) else None

    def __mul__(self, other: Any) -> "Affine":
        if isinstance(other, Affine):
            value = other._constant()
            if value is None:
                value = self._constant()
                if value is None:
                    raise ValueError("the product of two unknowns is not affine")
                return other * value
            other = value
        if np.ndim(other) == 0:
            return Affine(self.const * other, self.coef * other)
        other = np.asarray(other, dtype=float)
        if self.shape == ():                        # a scalar unknown times a matrix
            return Affine(self.const * other, self.coef[:, None, None] * other)
        return Affine(self.const * other, self.coef * other)

    __rmul__ = __mul__

    def __matmul__(self, other: Any) -> "Affine":
        if isinstance(other, Affine):
            raise ValueError("the product of two unknowns is not affine")
        other = np.asarray(other, dtype=float)
        return Affine(self.const @ other, self.coef @ other)

    def __rmatmul__(self, other: Any) -> "Affine":
        other = np.asarray(other, dtype=float)
        return Affine(other @ self.const, other @ self.coef)


class AffineRoute(Route):
    """Evaluates a statement into `Affine` expressions: each declared unknown is its own slots of
    the vector v (a symmetric n x n matrix takes n(n+1)/2 of them); `slots[name]` maps every entry
    of the unknown to its slot, which is how a solution vector is read back."""
    name = "affine"

    def __init__(self, params: Mapping[str, Any] | None = None):
        self.params = dict(params or {})
        self.slots: dict[str, np.ndarray] = {}
        self.width = 0

    def _declare(self, name: str, slots: np.ndarray) -> Affine:
        if name in self.slots:
            raise ValueError(f"{name!r} declared twice")
        count = int(slots.max()) + 1 if slots.size else 0
        slots = slots + self.width
        self.slots[name] = slots
        self.width += count
        coef = np.zeros((self.width,) + slots.shape)
        entries = tuple(np.indices(slots.shape).reshape(slots.ndim, -1)) if slots.ndim else ()
        coef[(slots.ravel(),) + entries] = 1.0
        return Affine(np.zeros(slots.shape), coef)

    def symmetric(self, name: str, n: int) -> Affine:
        rows, cols = np.triu_indices(n)
        slots = np.zeros((n, n), dtype=int)
        slots[rows, cols] = np.arange(rows.size)
        slots[cols, rows] = np.arange(rows.size)
        return self._declare(name, slots)

    def matrix(self, name: str, shape: tuple[int, int]) -> Affine:
        return self._declare(name, np.arange(shape[0] * shape[1]).reshape(shape))

    def scalar(self, name: str) -> Affine:
        return self._declare(name, np.zeros((), dtype=int))

    def parameter(self, name: str, shape: tuple[int, ...] = (), **attrs) -> Any:
        if name not in self.params:
            raise KeyError(f"no value for parameter {name!r}")
        value = self.params[name]
        return float(value) if shape == () else np.asarray(value, dtype=float).reshape(shape)

    def block(self, rows) -> Affine:
        width = self.width
        parts = [[Affine.of(b, width) for b in row] for row in rows]
        for row in parts:
            for k, b in enumerate(row):
                if b.shape == ():
                    row[k] = Affine(b.const.reshape(1, 1), b.coef.reshape(width, 1, 1))
        const = np.concatenate([np.concatenate([b.const for b in row], axis=1) for row in parts], axis=0)
        coef = np.concatenate([np.concatenate([b.coef for b in row], axis=2) for row in parts], axis=1)
        return Affine(const, coef)

    def trace(self, a: Affine) -> Affine:
        return Affine(np.trace(a.const), np.trace(a.coef, axis1=1, axis2=2))

    def values(self, v: np.ndarray) -> dict[str, Any]:
        """The unknowns' values at the solution vector v, in their declared shapes."""
        return {name: float(v[slots]) if slots.ndim == 0 else np.asarray(v[slots], dtype=float)
                for name, slots in self.slots.items()}


def difference(constraint: Constraint, width: int) -> Affine:
    """sym(lhs - rhs) of a constraint as an Affine of `width` unknowns (<= 0 where it holds)."""
    d = Affine.of(Affine.of(constraint.lhs, width) - constraint.rhs, width)
    if d.shape in ((1, 1),):
        return Affine(d.const.reshape(()), d.coef.reshape(width))
    if d.shape == ():
        return d
    return Affine(0.5 * (d.const + d.const.T), 0.5 * (d.coef + np.swapaxes(d.coef, 1, 2)))


class AffineProgram:
    """A statement compiled once by cvxpy through its affine maps (module docstring).

    `solve(weights, lower, upper)` minimises sum_name weights[name] * name over the scalar
    unknowns named in `objective`, subject to the statement's constraints and to
    lower[name] <= name for the names in `lower_bounded`, name <= upper[name] for those in
    `upper_bounded`; weights and bounds are cvxpy Parameters, so one compilation serves every
    call (a lower bound that is declared must be given a value at each solve). An upper bound is
    imposed as name / upper <= 1 (upper > 0; missing or None: the row is 0 <= 1), so that "no
    bound" needs no huge number -- Clarabel without equilibration fails on a bound of 1e18 and
    is thrown off by one of 1e12 (measured on the T-S program). Without `weights` the
    statement's own objective is used (it must be one of the `objective` scalars).
    """
    backend = "cvxpy"

    def __init__(self, statement: StatementFn, solver: str, objective: Sequence[str] = (),
                 lower_bounded: Sequence[str] = (), upper_bounded: Sequence[str] = (),
                 params: Mapping[str, Any] | None = None):
        import cvxpy as cp
        import scipy.sparse as sparse
        self.route = AffineRoute(params)
        self.statement: Statement = statement(self.route)
        self.solver = solver
        width = self.route.width
        v = self.vector = cp.Variable(width, name="v")
        constraints = []
        for c in self.statement.constraints:
            d = difference(c, width)
            if d.shape == ():
                native = d.coef @ v + float(d.const) <= 0
            else:
                k = d.shape[0]
                linear = sparse.csr_matrix(d.coef.reshape(width, k * k).T)
                native = cp.constraints.PSD(-cp.reshape(linear @ v + d.const.ravel(), (k, k), order="C"))
            c.native = native
            constraints.append(native)
        index = {name: int(self.route.slots[name]) for name in {*objective, *lower_bounded, *upper_bounded}}
        self.weights = {name: cp.Parameter(name=f"weight_{name}") for name in objective}
        self.lower = {name: cp.Parameter(name=f"lower_{name}") for name in lower_bounded}
        self.upper = {name: cp.Parameter(name=f"inverse_upper_{name}", nonneg=True) for name in upper_bounded}
        constraints += [v[index[name]] >= p for name, p in self.lower.items()]
        constraints += [p * v[index[name]] <= 1.0 for name, p in self.upper.items()]
        self.problem = cp.Problem(cp.Minimize(sum((p * v[index[name]] for name, p in self.weights.items()), 0.0)),
                                  constraints)
        self._default = self._statement_objective({name: index[name] for name in objective})

    def _statement_objective(self, index: Mapping[str, int]) -> dict[str, float]:
        """The statement's objective as weights: it must be one of the objective scalars (or "find")."""
        if self.statement.sense == "find":
            return {}
        objective = Affine.of(self.statement.objective, self.route.width)
        for name, slot in index.items():
            unit = np.zeros(self.route.width)
            unit[slot] = 1.0
            if objective.shape == () and np.array_equal(objective.coef, unit):
                return {name: 1.0 if self.statement.sense == "min" else -1.0}
        raise ValueError("the statement's objective must be one of the objective scalars")

    def solve(self, weights: Mapping[str, float] | None = None, lower: Mapping[str, float] | None = None,
              upper: Mapping[str, float] | None = None, **solver_options) -> Solution:
        """Solve with these weights and bounds (every declared bound needs a value)."""
        weights = self._default if weights is None else weights
        for name, p in self.weights.items():
            p.value = float(weights.get(name, 0.0))
        for name, p in self.lower.items():
            p.value = float((lower or {})[name])
        for name, p in self.upper.items():
            bound = (upper or {}).get(name)
            if bound is not None and not bound > 0.0:
                raise ValueError(f"the upper bound of {name} must be > 0, got {bound}")
            p.value = 0.0 if bound is None else 1.0 / float(bound)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            report = backends.solve_cvxpy(self.problem, self.solver, **solver_options)
        values = None
        if report.status not in (backends.ERROR, backends.INFEASIBLE) and self.vector.value is not None \
                and np.all(np.isfinite(self.vector.value)):
            values = self.route.values(np.asarray(self.vector.value, dtype=float))
        return Solution(report, values)

    def solver_time_s(self) -> float | None:
        stats = self.problem.solver_stats
        return None if stats is None else stats.solve_time
