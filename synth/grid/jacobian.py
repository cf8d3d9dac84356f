"""The power-balance mismatch, its derivatives, and the Newton Jacobian with its factorisation.

F(V) = V .* conj(Y_bus V) - S_spec vanishes at a power-flow solution (`power_mismatch`). With
I = Y_bus V and E = V/|V| (MATPOWER's `dSbus_dV.m`, polar form; docs/powerflow.md, section 3)

    dS/dtheta = j diag(V) conj(diag(I) - Y_bus diag(V))
    dS/d|V|   = diag(V) conj(Y_bus diag(E)) + conj(diag(I)) diag(E),

and the Jacobian of the Newton state x = [theta_pv; theta_pq; |V|_pq] is

    J = [ Re dS/dtheta[pvpq, pvpq]   Re dS/d|V|[pvpq, pq] ]
        [ Im dS/dtheta[pq,   pvpq]   Im dS/d|V|[pq,   pq] ].

Both derivative matrices share Y_bus's sparsity pattern, so they are computed on Y_bus's CSR
data arrays, and the Jacobian's pattern (a gather of those entries) is built once per bus
classification (`_JacobianPattern`). `factorise_jacobian` returns a `JacobianFactor`: one sparse
LU (KLU) that solves J s = r for the Newton step and J^T lambda = g for an adjoint
(`synth.grid.sensitivity.loss_sensitivity`), so a Jacobian factorised once serves both.
"""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import scipy.sparse as sp

from synth.grid import klu
from synth.grid.admittance import PatternCache


def power_mismatch(ybus: sp.csr_matrix, v: np.ndarray, sbus: np.ndarray) -> np.ndarray:
    """Complex mismatch F(V) = V .* conj(Y_bus V) - S_spec per bus, pu; zero at a solution.

    Parameters
    ----------
    ybus : sparse matrix
    v : ndarray
        Complex bus voltages, pu.
    sbus : ndarray
        Specified complex injections S_spec, pu (`synth.grid.powerflow.make_sbus`).
    """
    return v * np.conj(ybus @ v) - sbus


def _row_index(matrix: sp.csr_matrix) -> np.ndarray:
    return np.repeat(np.arange(matrix.shape[0]), np.diff(matrix.indptr))


def _diagonal_positions(matrix: sp.csr_matrix) -> np.ndarray:
    """Data index of each diagonal entry of a sorted CSR matrix that stores its whole diagonal."""
    rows = _row_index(matrix)
    positions = np.flatnonzero(rows == matrix.indices)
    if positions.size != matrix.shape[0]:
        raise ValueError("Y_bus must store its whole diagonal")
    return positions


def _dsbus_dv_data(ybus: sp.csr_matrix, rows: np.ndarray, diag_pos: np.ndarray, v: np.ndarray):
    """dS/dtheta and dS/d|V| on Y_bus's data arrays (same pattern as Y_bus)."""
    cols = ybus.indices
    ibus = ybus @ v
    v_unit = v / np.abs(v)
    v_rows = v[rows]
    y_data = ybus.data
    d_va = 1j * v_rows * np.conj(-y_data * v[cols])
    d_va[diag_pos] += 1j * v * np.conj(ibus)
    d_vm = v_rows * np.conj(y_data * v_unit[cols])
    d_vm[diag_pos] += np.conj(ibus) * v_unit
    return d_va, d_vm


def dsbus_dv(ybus: sp.csr_matrix, v: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(dS/dtheta, dS/d|V|): MATPOWER's dSbus_dV.m in polar form (module docstring).

    Parameters
    ----------
    ybus : sparse matrix
        Y_bus, storing its whole diagonal.
    v : ndarray
        Complex bus voltages, pu.

    Returns
    -------
    tuple of scipy.sparse.csr_matrix
        Both on Y_bus's sparsity pattern.
    """
    ybus = sp.csr_matrix(ybus)
    ybus.sort_indices()
    rows = _row_index(ybus)
    diag_pos = _diagonal_positions(ybus)
    d_va, d_vm = _dsbus_dv_data(ybus, rows, diag_pos, np.asarray(v, dtype=complex))
    shape = ybus.shape
    return (sp.csr_matrix((d_va, ybus.indices, ybus.indptr), shape=shape),
            sp.csr_matrix((d_vm, ybus.indices, ybus.indptr), shape=shape))


# The sparse LU is KLU (SuiteSparse's, bound in `synth.grid.klu`), the LU made for circuit
# matrices: a block-triangular form and an AMD order chosen once per pattern (`klu.Symbolic`),
# then a numeric factorisation per Newton step: with pivoting, or, into an LU of the pattern that
# was dropped (the previous step's), a refactorisation on its pivot sequence. On the PEGASE 2869
# Jacobian (5.2k x 5.2k) a factorisation with pivoting takes 0.28 of SuperLU's time and a solve
# 0.26 of it; a refactorisation with its checked first solve 0.56-0.69 of a factorisation with
# its solve (docs/powerflow.md, section 3).


class _JacobianPattern:
    """Where each Y_bus entry lands in the Newton Jacobian for one (pvpq, pq) classification.

    Entry (r, c) of Y_bus's pattern feeds J11 (r in pvpq, c in pvpq, Re dS/dtheta), J12
    (r in pvpq, c in pq, Re dS/d|V|), J21 (r in pq, c in pvpq, Im dS/dtheta) and J22 (r in pq,
    c in pq, Im dS/d|V|). The gathers, the CSR order, the CSC order and (at the first
    factorisation) KLU's symbolic analysis are computed once.
    """

    def __init__(self, ybus: sp.csr_matrix, pvpq: np.ndarray, pq: np.ndarray):
        n = ybus.shape[0]
        self.rows = _row_index(ybus)
        self.diag_pos = _diagonal_positions(ybus)
        cols = ybus.indices
        pos_pvpq = np.full(n, -1)
        pos_pvpq[pvpq] = np.arange(pvpq.size)
        pos_pq = np.full(n, -1)
        pos_pq[pq] = np.arange(pq.size)
        offset = pvpq.size
        self.size = pvpq.size + pq.size
        rp, rq = pos_pvpq[self.rows], pos_pq[self.rows]
        cp, cq = pos_pvpq[cols], pos_pq[cols]
        self.j11 = np.flatnonzero((rp >= 0) & (cp >= 0))
        self.j12 = np.flatnonzero((rp >= 0) & (cq >= 0))
        self.j21 = np.flatnonzero((rq >= 0) & (cp >= 0))
        self.j22 = np.flatnonzero((rq >= 0) & (cq >= 0))
        self.j_rows = np.r_[rp[self.j11], rp[self.j12], offset + rq[self.j21], offset + rq[self.j22]]
        self.j_cols = np.r_[cp[self.j11], offset + cq[self.j12], cp[self.j21], offset + cq[self.j22]]
        # CSR order: by (row, column), as one stable argsort of the combined key (every (row,
        # column) occurs once, so the order is unique): about a tenth of np.lexsort's time on
        # these nearly sorted keys, which matters where Q limits make a pattern per switching
        self.order = np.argsort(self.j_rows.astype(np.int64) * self.size + self.j_cols, kind="stable")
        self.indices = self.j_cols[self.order].astype(np.int32)
        counts = np.bincount(self.j_rows, minlength=self.size)
        self.indptr = np.r_[0, np.cumsum(counts)].astype(np.int32)
        self.pvpq, self.pq = pvpq, pq
        # CSC order: scipy's CSR -> CSC conversion is a counting sort by column that keeps the
        # rows ascending; carrying each entry's CSR position through it gives the order in O(nnz)
        # (an argsort of the column-major key takes six times as long: it is far from sorted)
        positions = sp.csr_matrix((np.arange(self.order.size, dtype=np.int64), self.indices, self.indptr),
                                  shape=(self.size, self.size))
        self.csc_order = self.order[positions.tocsc().data]
        # where each Jacobian entry sits in [d_va, d_vm] viewed as interleaved (re, im) floats:
        # J11 = Re d_va, J12 = Re d_vm, J21 = Im d_va, J22 = Im d_vm; one gather per order
        nnz = ybus.nnz
        source = np.r_[2 * self.j11, 2 * nnz + 2 * self.j12, 2 * self.j21 + 1, 2 * nnz + 2 * self.j22 + 1]
        self.source_csr, self.source_csc = source[self.order], source[self.csc_order]
        self.csc_indptr = np.r_[0, np.cumsum(np.bincount(self.j_cols, minlength=self.size))]
        self.symbolic = None             # KLU's analysis of the pattern, at the first factorisation
        self.lock = threading.Lock()     # ... made once, under this lock

    def values(self, ybus: sp.csr_matrix, v: np.ndarray, source: np.ndarray) -> np.ndarray:
        """J's entries in the order `source` (`source_csr` or `source_csc`)."""
        d_va, d_vm = _dsbus_dv_data(ybus, self.rows, self.diag_pos, v)
        return np.concatenate((d_va.view(np.float64), d_vm.view(np.float64)))[source]

    def matrix(self, ybus: sp.csr_matrix, v: np.ndarray) -> sp.csr_matrix:
        """J in CSR, rows and columns in the order [theta_pvpq, |V|_pq]."""
        return sp.csr_matrix((self.values(ybus, v, self.source_csr), self.indices, self.indptr),
                             shape=(self.size, self.size))

    def factorise(self, ybus: sp.csr_matrix, v: np.ndarray) -> "JacobianFactor":
        """One sparse LU (KLU) of J(v); RuntimeError if J is singular.

        When an earlier LU of this pattern has been dropped, this is a refactorisation into it
        on its pivot sequence, checked (`synth.grid.klu`)."""
        values = self.values(ybus, v, self.source_csc)
        with self.lock:
            if self.symbolic is None:
                self.symbolic = klu.Symbolic(self.size, self.csc_indptr, self.j_rows[self.csc_order])
        return JacobianFactor(self.symbolic.factor(values), self.pvpq, self.pq,
                              np.array(v, dtype=complex))


# Solves through the LU of a nearby Jacobian (`JacobianFactor.refined_at`) take this many steps
# of iterative refinement: each multiplies the error by |J_lu^-1 (J - J_lu)|, about the size of
# the Newton step between the two voltages (<= 1e-4 where it is used), so two reach rounding.
REFINEMENT_STEPS = 2


@dataclasses.dataclass(frozen=True)
class JacobianFactor:
    """The LU of the Newton Jacobian J at the voltage `v`, for the classification (pvpq, pq).

    `lu` is KLU's numeric factorisation (`synth.grid.klu.Numeric`); J s = r and J^T y = r both
    use it. With `exact` (J at `v`, CSR) the LU is that of a nearby Jacobian and every solve is
    refined against `exact` (REFINEMENT_STEPS), so it solves with J at `v` all the same.
    """
    lu: klu.Numeric
    pvpq: np.ndarray
    pq: np.ndarray
    v: np.ndarray
    exact: sp.csr_matrix | None = None

    def _lu_solve(self, rhs: np.ndarray, trans: str) -> np.ndarray:
        return self.lu.solve(rhs, transposed=(trans == "T"))

    def _solve(self, rhs: np.ndarray, trans: str) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=float)
        if rhs.size == 0:
            return rhs.copy()
        solution = self._lu_solve(rhs, trans)
        if self.exact is not None:
            operator = self.exact if trans == "N" else self.exact.T
            for _ in range(REFINEMENT_STEPS):
                solution = solution + self._lu_solve(rhs - operator @ solution, trans)
        return solution

    def refined_at(self, exact: sp.csr_matrix, v: np.ndarray) -> "JacobianFactor":
        """This LU as the factor of J at `v` (whose CSR matrix is `exact`), by refinement: for a
        voltage one small Newton step from this factor's, at the cost of a matrix assembly
        instead of a factorisation."""
        return dataclasses.replace(self, v=np.array(v, dtype=complex), exact=exact)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """J^-1 rhs, in the order [theta_pvpq, |V|_pq]; rhs a vector or columns."""
        return self._solve(rhs, "N")

    def solve_transposed(self, rhs: np.ndarray) -> np.ndarray:
        """J^-T rhs (an adjoint solve), in the same order."""
        return self._solve(rhs, "T")

    def matches(self, v: np.ndarray, pvpq: np.ndarray, pq: np.ndarray) -> bool:
        """Whether this is the Jacobian at voltage `v` for the classification (pvpq, pq)."""
        return (np.array_equal(self.v, v) and np.array_equal(self.pvpq, pvpq)
                and np.array_equal(self.pq, pq))


@dataclasses.dataclass(frozen=True)
class LowRankUpdatedFactor:
    """Solves with J + E D E^T through the factor of J: E selects r <= 4 state rows (a branch's
    buses), D is r x r. By the Sherman-Morrison-Woodbury identity, with C = J^-1 E and
    B = E^T C,

        (J + E D E^T)^-1 b = y - C (I + D B)^-1 D E^T y,   y = J^-1 b

    (check: multiply by J + E D E^T on the left; the terms in E cancel). One solve with J per
    right-hand side instead of a factorisation: the first Newton step of a power flow whose
    branch reactance changed since J was factorised (docs/powerflow.md, section 3c)."""
    factor: JacobianFactor
    rows: np.ndarray             # (r,) state rows
    d: np.ndarray                # (r, r)
    columns: np.ndarray          # C = J^-1 E, (n, r)
    capacitance: np.ndarray      # I + D B, (r, r)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """(J + E D E^T)^-1 rhs for a vector rhs; RuntimeError, like a singular LU's, when
        I + D B is singular (then so is J + E D E^T)."""
        y = self.factor.solve(rhs)
        try:
            correction = np.linalg.solve(self.capacitance, self.d @ y[self.rows])
        except np.linalg.LinAlgError as exc:
            raise RuntimeError(f"Factor is exactly singular (I + D B: {exc})") from None
        return y - self.columns @ correction


def low_rank_updated(factor: JacobianFactor, rows: np.ndarray, d: np.ndarray) -> LowRankUpdatedFactor:
    """The `LowRankUpdatedFactor` of J + E D E^T, J the matrix `factor` factorises.

    Parameters
    ----------
    factor : JacobianFactor
    rows : ndarray of int, (r,)
        Distinct state rows (and columns) E selects.
    d : ndarray, (r, r)
        The change restricted to those rows and columns.
    """
    rows = np.asarray(rows, dtype=np.int64)
    selector = np.zeros((factor.pvpq.size + factor.pq.size, rows.size))
    selector[rows, np.arange(rows.size)] = 1.0
    columns = factor.solve(selector)
    return LowRankUpdatedFactor(factor, rows, np.asarray(d, dtype=float), columns,
                                np.eye(rows.size) + d @ columns[rows])


JACOBIAN_PATTERNS = PatternCache()


def _jacobian_pattern(ybus: sp.csr_matrix, pvpq: np.ndarray, pq: np.ndarray) -> _JacobianPattern:
    key = (ybus.shape[0], ybus.indptr.tobytes(), ybus.indices.tobytes(), pvpq.tobytes(), pq.tobytes())
    return JACOBIAN_PATTERNS.get(key, lambda: _JacobianPattern(ybus, pvpq, pq))


def sorted_csr(ybus) -> sp.csr_matrix:
    """Y_bus as CSR with sorted indices (a copy only when it is not so already)."""
    if not sp.isspmatrix_csr(ybus):
        ybus = sp.csr_matrix(ybus)
    if not ybus.has_sorted_indices:
        ybus = ybus.copy()
        ybus.sort_indices()
    return ybus


def _pattern_of(ybus, pvpq, pq) -> tuple[_JacobianPattern, sp.csr_matrix]:
    """The cached Jacobian pattern for (Y_bus's pattern, pvpq, pq), and Y_bus as sorted CSR."""
    ybus = sorted_csr(ybus)
    return _jacobian_pattern(ybus, np.asarray(pvpq, dtype=np.int64), np.asarray(pq, dtype=np.int64)), ybus


def factorise_jacobian(ybus: sp.csr_matrix, v: np.ndarray, pvpq: np.ndarray, pq: np.ndarray
                       ) -> JacobianFactor:
    """The `JacobianFactor` of J at `v` (module docstring), through the cached pattern.

    Parameters
    ----------
    ybus : sparse matrix
        Y_bus; it must store its whole diagonal (as `build_admittance` makes it).
    v : ndarray
        Complex bus voltages, pu.
    pvpq, pq : ndarray of int
        The buses whose angle, and whose |V|, are Newton unknowns, in that order.

    Raises
    ------
    RuntimeError
        "Factor is exactly singular" (KLU found J singular).
    """
    pattern, ybus = _pattern_of(ybus, pvpq, pq)
    return pattern.factorise(ybus, np.asarray(v, dtype=complex))


def newton_jacobian(ybus: sp.csr_matrix, v: np.ndarray, pvpq: np.ndarray, pq: np.ndarray
                    ) -> sp.csr_matrix:
    """The polar Newton-Raphson Jacobian [[J11, J12], [J21, J22]] (module docstring), CSR,
    rows and columns in the order [theta_pvpq, |V|_pq]."""
    pattern, ybus = _pattern_of(ybus, pvpq, pq)
    return pattern.matrix(ybus, np.asarray(v, dtype=complex))
