"""Screening the placement at grid scale: every branch's losses predicted from the base case.

docs/tcsc.md, section 6b. A TCSC on branch k changes only that branch's series admittance,
y_s -> y_s' = 1 / (r + j(x + X)), so the mismatch of the compensated grid is the base mismatch
plus the (at most four) entries of the branch's 2x2 change at its buses f and t:

    F_k(z) = F(z) + E Delta_k(z),   J_k(z0) = J0 + E D_k E^T,

with E the selector of the Newton rows (and columns) of f and t, Delta_k the complex powers of
`pi_admittance(y_s' - y_s, 0, N)` and D_k their derivatives at z0. With the base Jacobian's
inverse (dense, `jacobian_inverse`) and its 4x4 block B_k = E^T J0^-1 E, `predict` estimates
L_k(z*) for many (branch, X) pairs at once:

1. one Newton step of the compensated power flow from the base solution, by the
   Sherman-Morrison-Woodbury formula (no factorisation per branch):
       z1 = z0 - J0^-1 E w,   w = (I + D_k B_k)^-1 rho_k,   rho_k = Delta_k(z0);
2. the balance of f and t solved exactly in w with the rest of the grid answering linearly
   (`_local_newton`: O(degree) per evaluation; after step 1 about 99 % of |F_k|^2 sits at f
   and t);
3. optionally (`outer_iterations`) chord steps on the whole compensated power flow,
   z <- z - J_k(z0)^-1 F_k(z) (one solve with J0's LU and the Woodbury correction), each
   followed by step 2 again;
4. the losses there corrected by the adjoint-weighted residual, second-order accurate in the
   remaining Newton step:
       L_k(z*) ~ L_k(z) - lambda_k' F_k(z),   J_k(z0)' lambda_k = grad L_k(z0),
       lambda_k = lambda0 + J0^-T E u,   u = h - (I + D_k' B_k')^-1 D_k' (lambda0_E + B_k' h),
   lambda0 the base adjoint (`loss_sensitivity`), h the gradient of the branch's own loss
   change; and the residual max |F_k(z)| left, which measures how far from solved z was.

Tier 0 (`predict_first_order`) takes step 4's estimate at z0 itself, where F_k(z0) = E rho_k:
O(1) per pair after the step's size max |J0^-1 E w|, which sets its second-order allowance.

`place_screened` gives every (branch, zone) tier 0 at the zone's ends and middle, then in
ascending order of the optimistic bound (`first_order_bounds_mw`, `bounds_mw`: the estimated
minimum minus an error allowance) gives the next pairs their next tier: steps 1, 2, 4 at the
three points (tier 1), one chord step there (3; tier 2a), two chord steps at five points (tier
2b); and solves exact NLPs (`synth.tcsc.placement.place_on_branch`) for the pairs whose tiers
are done, until no unsolved pair's bound is below the best exact losses. The error models
behind the bounds are measured, not proven (module constants, docs/tcsc.md); every exact NLP
re-checks them, and a pair whose exact losses lie below a bound sends the zone back to
exhaustive NLPs.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import mmap
import multiprocessing
import time
from collections.abc import Callable

import numpy as np

from synth.grid.admittance import Admittance, build_admittance
from synth.grid.branch import change_powers, pi_admittance, series_admittance
from synth.grid.jacobian import factorise_jacobian
from synth.grid.network import Grid
from synth.grid.sensitivity import StatePositions, loss_sensitivity, state_positions

# Columns of J0^-1 solved per batch, and branches predicted per batch (memory: n_state x 4 x
# this many doubles for the Newton steps).
INVERSE_BATCH = 64
PREDICTION_BATCH = 128
# Branches whose tier-0 steps are formed at a time (`predict_first_order`).
STEP_CHUNK = 8
# Newton steps on the balance equations of the branch's two buses (`_local_newton`).
LOCAL_ITERATIONS = 8


@dataclasses.dataclass(frozen=True)
class ScreeningBase:
    """The base point every prediction starts from: the solved grid, its Jacobian's inverse
    (dense, state rows x equation columns; `inverse_t` is its transpose, stored row by row, so
    that the columns J0^-1 E of a batch of branches are one contiguous gather) and the base
    adjoint of the losses (pu)."""
    grid: Grid
    admittance: Admittance
    v: np.ndarray
    sbus: np.ndarray
    positions: StatePositions
    inverse: np.ndarray
    adjoint: np.ndarray
    losses_mw: float
    factor: object = dataclasses.field(default=None, repr=False)    # the LU of J0 (JacobianFactor)
    inverse_t: np.ndarray = dataclasses.field(default=None, repr=False)

    def __post_init__(self):
        if self.inverse_t is None:       # made once here, never per prediction batch
            object.__setattr__(self, "inverse_t", np.ascontiguousarray(self.inverse.T))


def jacobian_inverse(factor, size: int, batch: int = INVERSE_BATCH) -> np.ndarray:
    """J^-1 as a dense (size, size) array, by solves with the factorised J on identity blocks.

    Parameters
    ----------
    factor : JacobianFactor
    size : int
        Order of J.
    batch : int
        Columns per solve.
    """
    inverse = np.empty((size, size))
    invert_columns(factor, inverse, None, 0, size, batch)
    return inverse


def invert_columns(factor, inverse: np.ndarray, inverse_t: np.ndarray | None, start: int, stop: int,
                   batch: int = INVERSE_BATCH) -> None:
    """Columns start:stop of J^-1 into `inverse` (and, transposed, rows start:stop of
    `inverse_t`), by solves with the factorised J on identity blocks."""
    size = inverse.shape[0]
    for first in range(start, stop, batch):
        last = min(stop, first + batch)
        block = np.zeros((size, last - first))
        block[np.arange(first, last), np.arange(last - first)] = 1.0
        solved = factor.solve(block)
        inverse[:, first:last] = solved
        if inverse_t is not None:
            inverse_t[first:last, :] = solved.T


def screening_base(grid: Grid, v: np.ndarray, sbus: np.ndarray, positions: StatePositions,
                   x_pu: np.ndarray, *, inverse_out: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> ScreeningBase:
    """Factorise J0 at the base solution `v` (classification `positions`), invert it, and take
    the base adjoint of the losses.

    Parameters
    ----------
    grid : Grid
    v : ndarray
        The base power-flow solution, pu.
    sbus : ndarray
        Specified injections the solution satisfies, pu.
    positions : StatePositions
        The Newton layout of the classification `v` was solved with.
    x_pu : ndarray
        Branch reactances of the base (placed devices included).
    inverse_out : (ndarray, ndarray), optional
        Arrays (n_state x n_state) to hold J0^-1 and its transpose, left unfilled: the caller
        fills them (`invert_columns`; `place_screened` does so on its workers).
    """
    admittance = build_admittance(grid, x_pu)
    factor = factorise_jacobian(admittance.ybus, v, positions.pvpq, positions.pq)
    sensitivity = loss_sensitivity(grid, admittance, v, factor, positions=positions)
    if inverse_out is None:
        inverse, inverse_t = jacobian_inverse(factor, positions.size), None
    else:
        inverse, inverse_t = inverse_out
    return ScreeningBase(grid, admittance, np.asarray(v), sbus, positions, inverse,
                         sensitivity.adjoint, sensitivity.losses_mw, factor, inverse_t)


@dataclasses.dataclass(frozen=True)
class Prediction:
    """Estimated losses (MW) and the residual max |F_k(z)| (pu) left where the estimate was
    taken, for each branch (rows) and added reactance (columns) of a batch."""
    losses_mw: np.ndarray
    residual_pu: np.ndarray


@dataclasses.dataclass(frozen=True)
class _Compensation:
    """Steps 1 and 4's small algebra for every (branch, reactance) pair of a batch, flattened:
    pair q belongs to branch owner[q]. `index` holds the state rows of [P_f, Q_f, P_t, Q_t] (0
    where the row does not exist: `valid`); `block` is B_k, `jac` D_k, `rho` Delta_k(z0) at
    those rows, `ds_f`, `ds_t` the complex powers the change adds at f and t at z0, `system`
    I + D_k B_k, `w` the Woodbury step of step 1, `adjoint_e` lambda0 at the rows and `u` the
    compensated adjoint's correction of step 4; `columns_t` holds (J0^-1 E)' per branch,
    (m, 4, n_state)."""
    m: int
    p: int
    owner: np.ndarray
    fq: np.ndarray
    tq: np.ndarray
    valid: np.ndarray
    index: np.ndarray
    block: np.ndarray
    change: object
    ds_f: np.ndarray
    ds_t: np.ndarray
    rho: np.ndarray
    jac: np.ndarray
    system: np.ndarray
    w: np.ndarray
    adjoint_e: np.ndarray
    u: np.ndarray
    columns_t: np.ndarray


def _compensation(base: ScreeningBase, ks: np.ndarray, x_added: np.ndarray,
                  with_columns: bool = True) -> _Compensation:
    """The `_Compensation` of adding x_added[i, j] in series with branch ks[i]; without
    `with_columns`, `columns_t` is None (not gathered)."""
    grid, adm, pos, inverse = base.grid, base.admittance, base.positions, base.inverse
    m, p = x_added.shape
    f, t = grid.from_bus[ks], grid.to_bus[ks]
    rows = np.stack([pos.p_row[f], pos.q_row[f], pos.p_row[t], pos.q_row[t]], axis=1)   # (m, 4)
    valid = rows >= 0
    index = np.where(valid, rows, 0)
    mask2 = valid[:, :, None] & valid[:, None, :]
    block = np.where(mask2, inverse[index[:, :, None], index[:, None, :]], 0.0)            # B_k (m, 4, 4)
    columns_t = base.inverse_t[index.reshape(-1)].reshape(m, 4, pos.size) if with_columns else None

    # every (branch, reactance) pair, flattened: pair q belongs to branch owner[q]
    owner = np.repeat(np.arange(m), p)
    fq, tq = f[owner], t[owner]
    valid_q, index_q, block_q = valid[owner], index[owner], block[owner]
    mask_q = valid_q[:, :, None] & valid_q[:, None, :]
    y_new = series_admittance(grid.r_pu[ks][owner], adm.x_pu[ks][owner] + x_added.reshape(-1))
    change = pi_admittance(y_new - adm.ys_pu[ks][owner], 0.0, adm.ratio[ks][owner])
    v0 = base.v
    ds_f, ds_t, d_f, d_t = change_powers(change, v0[fq], v0[tq])
    rho = np.where(valid_q, np.stack([ds_f.real, ds_f.imag, ds_t.real, ds_t.imag], axis=1), 0.0)
    jac = np.where(mask_q, np.stack([d_f.real, d_f.imag, d_t.real, d_t.imag], axis=1), 0.0)
    eye = np.eye(4)[None, :, :]
    system = eye + jac @ block_q
    w = np.linalg.solve(system, rho[:, :, None])[:, :, 0]                                    # step 1
    # the compensated adjoint at z0: lambda_k = lambda0 + J0^-T E u
    lam0 = base.adjoint
    h = np.where(valid_q, (d_f + d_t).real, 0.0)
    lam_e = np.where(valid_q, lam0[index_q], 0.0)
    block_t = np.transpose(block_q, (0, 2, 1))
    jac_t = np.transpose(jac, (0, 2, 1))
    rhs = np.einsum("qab,qb->qa", jac_t, lam_e + np.einsum("qab,qb->qa", block_t, h))
    u = h - np.linalg.solve(eye + jac_t @ block_t, rhs[:, :, None])[:, :, 0]
    u = np.where(valid_q, u, 0.0)
    return _Compensation(m, p, owner, fq, tq, valid_q, index_q, block_q, change, ds_f, ds_t, rho,
                         jac, system, w, lam_e, u, columns_t)


def _along_columns(comp: _Compensation, combination: np.ndarray) -> np.ndarray:
    """J0^-1 E c for every pair (c: (q, 4)), as (n_state, q): one batched matrix product per
    branch, (p, 4) @ (4, n_state), then the pairs as columns."""
    per_branch = np.matmul(combination.reshape(comp.m, comp.p, 4), comp.columns_t)          # (m, p, n)
    return per_branch.reshape(comp.m * comp.p, -1).T


@dataclasses.dataclass(frozen=True)
class FirstOrderPrediction:
    """Tier 0, per branch (rows) and added reactance (columns) of a batch: the losses estimated
    at the base point z0 itself (MW), and the size max |J0^-1 E w| of the Newton step the
    compensated power flow takes from there (rad or pu)."""
    losses_mw: np.ndarray
    step_pu: np.ndarray


def predict_first_order(base: ScreeningBase, branches: np.ndarray,
                        x_added_pu: np.ndarray) -> FirstOrderPrediction:
    """Tier 0: the estimate of step 4 taken at z0 itself, where F_k(z0) = E rho_k:

        L_k(z*) ~ L_k(z0) - lambda_k' E rho_k = L_k(z0) - lambda0_E' rho_k - u' B_k rho_k,

    L_k(z0) the base losses plus the real power the change adds at f and t. Its error is of
    second order in the step z1 - z0 = -J0^-1 E w still to be taken; no whole-grid evaluation:
    the state enters only through that step's size (docs/tcsc.md, section 6b). The parameters
    are `predict`'s first three; both arrays of the result have the shape of `x_added_pu`.
    """
    ks = np.asarray(branches, dtype=np.int64)
    comp = _compensation(base, ks, np.asarray(x_added_pu, dtype=float), with_columns=False)
    b_rho = np.einsum("qab,qb->qa", comp.block, comp.rho)
    losses_pu = (base.losses_mw / base.grid.base_mva + (comp.ds_f + comp.ds_t).real
                 - np.sum(comp.adjoint_e * comp.rho, axis=1) - np.sum(comp.u * b_rho, axis=1))
    estimate = losses_pu * base.grid.base_mva
    # max |J0^-1 E w| per pair, a few branches at a time: their columns and steps then stay in
    # cache (PEGASE 2869, 128 branches x 6 points: 11 ms against 37 ms in one product)
    index = comp.index[::comp.p]
    w = comp.w.reshape(comp.m, comp.p, 4)
    step = np.empty((comp.m, comp.p))
    for first in range(0, comp.m, STEP_CHUNK):
        columns_t = base.inverse_t[index[first:first + STEP_CHUNK].reshape(-1)].reshape(-1, 4, base.positions.size)
        step[first:first + STEP_CHUNK] = np.max(np.abs(np.matmul(w[first:first + STEP_CHUNK], columns_t)), axis=2)
    step = step.reshape(-1)
    bad = ~np.isfinite(estimate) | ~np.isfinite(step)
    estimate[bad], step[bad] = -np.inf, np.inf            # no estimate: never screened out here
    return FirstOrderPrediction(estimate.reshape(comp.m, comp.p), step.reshape(comp.m, comp.p))


def predict(base: ScreeningBase, branches: np.ndarray, x_added_pu: np.ndarray,
            local_iterations: int = LOCAL_ITERATIONS, outer_iterations: int = 0) -> Prediction:
    """The loss estimate of the module docstring for adding x_added_pu[i, j] in series with
    branches[i], for every i and j at once.

    Parameters
    ----------
    base : ScreeningBase
    branches : ndarray of int, (m,)
        0-based in-service branch indices.
    x_added_pu : ndarray, (m, p)
        The series reactances to try on each, pu.
    local_iterations : int
        Newton steps on the balance of f and t (`_local_newton`); 0 keeps the one-step point.
    outer_iterations : int
        Chord steps on the whole compensated power flow after the local solve, each one solve
        with J0's LU and the Woodbury correction, z <- z - J_k(z0)^-1 F_k(z), followed by the
        local solve again (module docstring, 2b).

    Returns
    -------
    Prediction
        Arrays of shape (m, p).
    """
    grid, adm, pos, inverse = base.grid, base.admittance, base.positions, base.inverse
    ks = np.asarray(branches, dtype=np.int64)
    x_added = np.asarray(x_added_pu, dtype=float)
    m, p = x_added.shape
    comp = _compensation(base, ks, x_added)
    inverse_rows = inverse[comp.index[::p].reshape(-1), :].reshape(m, 4, pos.size)         # E' J0^-1
    q_count = comp.owner.size
    fq, tq, valid_q, index_q, block_q = comp.fq, comp.tq, comp.valid, comp.index, comp.block
    change, jac, system, w = comp.change, comp.jac, comp.system, comp.w
    v0 = base.v
    n_pvpq = pos.pvpq.size
    cols = np.arange(q_count)
    shunt = np.flatnonzero(grid.gs_pu)
    va0, vm0 = np.angle(v0), np.abs(v0)

    offset = np.zeros((pos.size, q_count))          # z = z0 + offset - J0^-1 E w
    for outer in range(outer_iterations + 1):
        if local_iterations > 0:
            w = _local_newton(base, fq, tq, change, index_q, valid_q, block_q, w, local_iterations,
                              offset=offset if outer else None)
        # the whole state, every pair a column
        dz = offset - _along_columns(comp, w)
        va = np.repeat(va0[:, None], q_count, axis=1)
        vm = np.repeat(vm0[:, None], q_count, axis=1)
        va[pos.pvpq] += dz[:n_pvpq]
        vm[pos.pq] += dz[n_pvpq:]
        v1 = np.empty((grid.n_bus, q_count), dtype=complex)
        v1.real = vm * np.cos(va)               # cos and sin of real arrays: about half the
        v1.imag = vm * np.sin(va)               # time of the complex exp
        v1_f, v1_t = v1[fq, cols], v1[tq, cols]
        current = adm.ybus @ v1
        current[fq, cols] += change.ff * v1_f + change.ft * v1_t
        current[tq, cols] += change.tf * v1_f + change.tt * v1_t
        s1 = v1 * np.conj(current)
        s1 -= base.sbus[:, None]                # the mismatch, in place
        f1 = np.empty((pos.size, q_count))
        # fancy indexing, not np.take: on the strided real and imaginary views it is 3-4 times
        # faster (PEGASE 2869, 384 columns: 2.4 ms against 9-13 ms)
        f1[:n_pvpq] = s1.real[pos.pvpq]
        f1[n_pvpq:] = s1.imag[pos.pq]                                                        # (n_state, q)
        if outer == outer_iterations:
            break
        # chord step on the whole system: J_k(z0)^-1 f1 by Woodbury around J0's LU
        finite = np.all(np.isfinite(f1), axis=0)
        solved = base.factor.solve(np.where(finite, f1, 0.0))
        local = np.where(valid_q, solved[index_q, cols[:, None]], 0.0)
        corrected = np.linalg.solve(system, np.einsum("qab,qb->qa", jac, local)[:, :, None])[:, :, 0]
        delta = solved - _along_columns(comp, corrected)
        offset = offset - np.where(finite, delta, 0.0)
    # series losses = net injection minus shunt conductance (the charging is lossless); s1 holds
    # the mismatch S - S_spec, so the injection is its sum plus that of S_spec
    losses_1 = (s1.real.sum(axis=0) + base.sbus.real.sum()
                - (grid.gs_pu[shunt, None] * vm[shunt] ** 2).sum(axis=0))

    lam0, u = base.adjoint, comp.u
    # E' J0^-1 f1 per pair: (4, n_state) @ (n_state, p) per branch
    rows_f1 = np.matmul(inverse_rows, f1.reshape(pos.size, m, p).transpose(1, 0, 2))        # (m, 4, p)
    rows_f1 = rows_f1.transpose(0, 2, 1).reshape(q_count, 4)
    correction = lam0 @ f1 + np.sum(u * rows_f1, axis=1)
    estimate = (losses_1 - correction) * grid.base_mva
    residual = np.max(np.abs(f1), axis=0)
    bad = ~np.isfinite(estimate) | ~np.isfinite(residual)
    estimate[bad], residual[bad] = -np.inf, np.inf        # no estimate: must be solved exactly
    return Prediction(estimate.reshape(m, p), residual.reshape(m, p))


def _neighbourhood(ybus, buses: np.ndarray):
    """Padded CSR rows of Y_bus for `buses`: (neighbour bus, Y entry), each (m, K); padding
    repeats the bus itself with Y = 0."""
    start, stop = ybus.indptr[buses], ybus.indptr[buses + 1]
    width = int(np.max(stop - start))
    offset = np.arange(width)[None, :]
    inside = offset < (stop - start)[:, None]
    where = np.where(inside, start[:, None] + offset, 0)
    neighbours = np.where(inside, ybus.indices[where], buses[:, None])
    values = np.where(inside, ybus.data[where], 0.0)
    return neighbours, values


def _local_newton(base: ScreeningBase, f, t, change, index, valid, block, w, max_iter: int,
                  tol_pu: float = 1e-11, offset: np.ndarray | None = None) -> np.ndarray:
    """Solve the four balance equations of buses f and t exactly in the compensating
    injections w, the rest of the grid answering linearly (z = z0 - J0^-1 E w).

    G(w) = F_k(z0 - J0^-1 E w) at the rows of f and t needs the voltages of f, t and their
    neighbours only: O(degree) per evaluation. Newton's method on G with its analytic 4x4
    Jacobian, from the one-step w; columns that do not reach `tol_pu` keep their last w (their
    residual then shows in the prediction's `residual_pu`). With `offset` (n_state, m) the state
    is z0 + offset - J0^-1 E w (after chord steps of `predict`).

    Each voltage the four equations read moves with w as V_n(w) = |V_n| e^{j theta_n},
    theta_n = theta_n0 - c_theta,n w, |V_n| = |V_n0| - c_vm,n w (c: the rows of J0^-1 at n's
    state, the columns at f's and t's equations), so

        dV_n/dw = -V_n (j c_theta,n + c_vm,n / |V_n|),
        dS_b/dw = dV_b/dw conj(I_b) + V_b conj(dI_b/dw),   dI_b/dw = sum_n Y_bn dV_n/dw

    (the branch's change adding its terms in V_f and V_t to I_b, like Y_bus's).
    """
    grid, pos, inverse, v0 = base.grid, base.positions, base.inverse, base.v
    ybus = base.admittance.ybus
    m = f.size
    va0, vm0 = np.angle(v0), np.abs(v0)
    pair = np.arange(m)

    def shifted(rows_now, base_values, buses):
        """The base angle or magnitude at `buses` plus the offset at their state rows."""
        if offset is None:
            return base_values[buses]
        column = pair.reshape((-1,) + (1,) * (buses.ndim - 1))
        return base_values[buses] + np.where(rows_now >= 0, offset[np.maximum(rows_now, 0), column], 0.0)

    sides = []
    for bus in (f, t):
        neighbours, values = _neighbourhood(ybus, bus)
        rows_theta, rows_vm = pos.p_row[neighbours], pos.q_row[neighbours]
        # rows of J0^-1 at the neighbours' angles and magnitudes, columns at f's and t's rows
        c_theta = np.where((rows_theta >= 0)[:, :, None] & valid[:, None, :],
                           inverse[np.maximum(rows_theta, 0)[:, :, None], index[:, None, :]], 0.0)
        c_vm = np.where((rows_vm >= 0)[:, :, None] & valid[:, None, :],
                        inverse[np.maximum(rows_vm, 0)[:, :, None], index[:, None, :]], 0.0)
        sides.append((neighbours, values, c_theta, c_vm, shifted(rows_theta, va0, neighbours),
                      shifted(rows_vm, vm0, neighbours)))
    own = [(shifted(pos.p_row[bus], va0, bus), shifted(pos.q_row[bus], vm0, bus)) for bus in (f, t)]
    sbus = base.sbus

    def residual(w_now, rows, with_jacobian=False):
        """G at the pairs `rows` (the columns still iterating: a converged pair's w and G no
        longer change, so they are not evaluated again), and with `with_jacobian` dG/dw."""
        # the state of f and t themselves: z_I = z0_I - B w
        block_rows = block[rows]
        dz_own = -np.einsum("mab,mb->ma", block_rows, w_now)
        v_f = (own[0][1][rows] + dz_own[:, 1]) * np.exp(1j * (own[0][0][rows] + dz_own[:, 0]))
        v_t = (own[1][1][rows] + dz_own[:, 3]) * np.exp(1j * (own[1][0][rows] + dz_own[:, 2]))
        if with_jacobian:
            # a diverged point (|V| = 0 or not finite) gives a non-finite derivative, never used:
            # the step from it is not taken (`finite` below)
            with np.errstate(divide="ignore", invalid="ignore"):
                dv_f = -v_f[:, None] * (1j * block_rows[:, 0] + block_rows[:, 1] / np.abs(v_f)[:, None])
                dv_t = -v_t[:, None] * (1j * block_rows[:, 2] + block_rows[:, 3] / np.abs(v_t)[:, None])
        out, derivative = [], []
        for (neighbours, values, c_theta, c_vm, theta0, magnitude0), v_own, bus, extra, dv_own in (
                (sides[0], v_f, f, (change.ff, change.ft), 0), (sides[1], v_t, t, (change.tf, change.tt), 1)):
            c_theta_rows, c_vm_rows = c_theta[rows], c_vm[rows]
            theta = theta0[rows] - np.einsum("mka,ma->mk", c_theta_rows, w_now)
            magnitude = magnitude0[rows] - np.einsum("mka,ma->mk", c_vm_rows, w_now)
            v_near = magnitude * np.exp(1j * theta)
            y_near = values[rows]
            current = np.sum(y_near * v_near, axis=1)
            current += extra[0][rows] * v_f + extra[1][rows] * v_t
            s_bus = v_own * np.conj(current) - sbus[bus[rows]]
            out += [s_bus.real, s_bus.imag]
            if with_jacobian:
                with np.errstate(divide="ignore", invalid="ignore"):
                    dv_near = -v_near[:, :, None] * (1j * c_theta_rows + c_vm_rows / magnitude[:, :, None])
                d_current = (np.einsum("mk,mka->ma", y_near, dv_near)
                             + extra[0][rows][:, None] * dv_f + extra[1][rows][:, None] * dv_t)
                d_own = dv_f if dv_own == 0 else dv_t
                d_s = d_own * np.conj(current)[:, None] + v_own[:, None] * np.conj(d_current)
                derivative += [d_s.real, d_s.imag]
        g_rows = np.where(valid[rows], np.stack(out, axis=1), 0.0)
        if not with_jacobian:
            return g_rows
        return g_rows, np.stack(derivative, axis=1)          # (m, 4 equations, 4 components of w)

    w = np.array(w, dtype=float, copy=True)
    g, jac = residual(w, pair, with_jacobian=True)     # G and dG/dw at each point, once
    active = np.max(np.abs(g), axis=1) > tol_pu
    eye = np.eye(4)
    for _ in range(max_iter):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        w_rows, g_rows, jac_rows = w[rows], g[rows], jac[rows]
        mask = valid[rows]
        step_jac = np.where(mask[:, :, None] & mask[:, None, :], jac_rows, eye[None, :, :])
        try:
            dw = np.linalg.solve(step_jac, g_rows[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            dw = np.zeros_like(w_rows)
            for i in range(rows.size):
                try:
                    dw[i] = np.linalg.solve(step_jac[i], g_rows[i])
                except np.linalg.LinAlgError:
                    dw[i] = 0.0
        w_new = w_rows - dw
        g_new, jac_new = residual(w_new, rows, with_jacobian=True)
        finite = np.all(np.isfinite(g_new), axis=1)
        w[rows] = np.where(finite[:, None], w_new, w_rows)
        g[rows] = np.where(finite[:, None], g_new, g_rows)
        jac[rows] = np.where(finite[:, None, None], jac_new, jac_rows)
        active[rows] = finite & (np.max(np.abs(g[rows]), axis=1) > tol_pu)
    return w


@dataclasses.dataclass(frozen=True)
class ZonePrediction:
    """Per branch of one zone: the estimated losses at the zone's two ends and its middle (in
    X), the estimated minimum over the zone (of those three and of the parabola through them),
    and the largest residual left at the three points."""
    branches: np.ndarray
    losses_mw: np.ndarray          # (m, 3): X_lo, the middle, X_hi
    minimum_mw: np.ndarray
    residual_pu: np.ndarray


def _parabola_minimum(values: np.ndarray) -> np.ndarray:
    """Minimum over [0, 1] of the parabola through (0, v0), (0.5, v1), (1, v2), per row."""
    v0, v1, v2 = values[:, 0], values[:, 1], values[:, 2]
    a = 2.0 * (v0 - 2.0 * v1 + v2)
    b = -3.0 * v0 + 4.0 * v1 - v2
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(a > 0, np.clip(-b / (2.0 * a), 0.0, 1.0), 0.0)
    inside = a * vertex ** 2 + b * vertex + v0
    return np.minimum(np.min(values, axis=1), np.where(np.isfinite(inside), inside, -np.inf))


def _lagrange_samples(nodes: int, samples: int = 65) -> np.ndarray:
    """(samples, nodes) matrix: the polynomial through equispaced values on [0, 1] at `samples`
    equispaced points (Lagrange basis)."""
    tau = np.linspace(0.0, 1.0, samples)[:, None]
    x = np.linspace(0.0, 1.0, nodes)
    basis = np.ones((samples, nodes))
    for j in range(nodes):
        for i in range(nodes):
            if i != j:
                basis[:, j] *= (tau[:, 0] - x[i]) / (x[j] - x[i])
    return basis


_QUARTIC = _lagrange_samples(5)


def fine_minimum_mw(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """From five equispaced values per row (the zone's ends, quarter points and middle): the
    minimum of the quartic through them (and of the values), and the interpolation allowance
    |that - the 3-point parabola's minimum|, the change the two extra points made."""
    quartic = np.minimum(np.min(_QUARTIC @ values.T, axis=0), np.min(values, axis=1))
    coarse = _parabola_minimum(values[:, [0, 2, 4]])
    return quartic, np.abs(quartic - coarse)


# --------------------------------------------------------------------------------------------
# The screened placement: exact NLPs in the order of the optimistic bounds
# --------------------------------------------------------------------------------------------

# The error model of the estimate (docs/tcsc.md, section 6): |estimate - L_k(z*)| <=
# KAPPA * baseMVA * residual + FLOOR_MW, where residual = max |F_k| left at the estimate's point.
# Measured on every (line, zone) of case57, case118, case300 and case1354pegase against the
# exhaustive NLPs (see docs/tcsc.md for the numbers); KAPPA = 2 leaves a margin over the largest
# ratio measured. Every pair solved exactly re-checks the model
# (`ScreeningReport.worst_bound_ratio`); a violation makes the placement fall back to
# exhaustive NLPs in that zone.
KAPPA = 2.0
FLOOR_MW = 1e-6
# Tier 0's error model: at each point the first-order estimate exceeds the exact losses by at
# most KAPPA_FIRST_ORDER baseMVA s^2 + FLOOR_MW, s = max |J0^-1 E w| the step still to be taken
# (rad or pu), wherever s <= FIRST_ORDER_STEP_LIMIT; a pair with a larger step at one of its
# points gets no tier-0 bound. Measured at the three points of every (line, zone) of the five
# grids of docs/tcsc.md section 10 against exact power flows (36,751 points with a solution,
# 33,514 of them within the limit): the coefficient the worst point within the limit needs is
# 0.186 (PEGASE 1354), so 2 leaves a margin of 10.8 (tier 1's KAPPA leaves 2.2); without the
# limit a case300 point 102 MW above its exact losses at s = 0.62 would need 2.68.
KAPPA_FIRST_ORDER = 2.0
FIRST_ORDER_STEP_LIMIT = 0.2
# A pair whose tier-1 residual (the largest of its three points) is at least this goes to its
# exact NLP without the chord steps: over every pair of the five grids of docs/tcsc.md section
# 10, chord steps from that far gave a bound above the best losses for one pair only, so they
# are work spent on a pair that is solved exactly anyway.
CHORD_HOPELESS_PU = 10.0
# The chord steps come in two stages (tier 2a, 2b): one chord step at the three points of tier 1,
# bounded like tier 1; then, for the pairs whose bound is still below the best, two chord steps
# at five points (the quartic). On PEGASE 2869 the first stage leaves 417 of the 2096 pairs it
# is given below the best, at about 45 % of the second stage's cost per pair.
FIRST_CHORD_ITERATIONS = 1
OUTER_ITERATIONS = 2
# Pairs of one tier given their next tier in one task of the stop rule.
REFINE_BATCH = 32


@dataclasses.dataclass(frozen=True)
class ScreeningReport:
    """What the screening did in one zone, for the certificate."""
    zone: str
    pairs: int                      # candidate branches
    predicted: int                  # pairs given tier 1 (those tier 0 did not screen out)
    refined: int                    # pairs given chord steps (tier 2a: one, at three points)
    refined_fine: int               # of those, pairs given tier 2b (two chord steps, five points)
    exact: int                      # exact NLPs solved (in order of the bound)
    exact_unsolved: int             # of those, without a power-flow solution
    screened_out: int               # never solved: their bound is above the best losses found
    best_losses_mw: float
    smallest_screened_bound_mw: float     # min bound over the screened-out pairs (>= best)
    worst_bound_ratio: float        # max over exact pairs of (estimate - exact) / allowance
    worst_first_order_ratio: float  # the same for their tier-0 estimate and allowance
    fallback: bool                  # the error model failed on a pair: exhaustive in this zone

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def bounds_mw(prediction: ZonePrediction, base_mva: float, kappa: float = KAPPA,
              interpolation_mw: np.ndarray | None = None) -> np.ndarray:
    """The optimistic bound of each branch: the estimated minimum minus the error allowance.

    The allowance has three parts: the estimate's error at the three points (KAPPA baseMVA
    residual), the interpolation between them (by default the parabola's own curvature term,
    |L_lo - 2 L_mid + L_hi| / 2, which bounds a dip of the true function below the parabola when
    the third-order term is smaller than the second-order one; after the chord steps the five-
    point estimate of `fine_minimum_mw`), and FLOOR_MW."""
    values = prediction.losses_mw
    if interpolation_mw is None:
        interpolation_mw = 0.5 * np.abs(values[:, 0] - 2.0 * values[:, 1] + values[:, 2])
    allowance = kappa * base_mva * prediction.residual_pu + interpolation_mw + FLOOR_MW
    bound = prediction.minimum_mw - allowance
    return np.where(np.isfinite(bound), bound, -np.inf)


def first_order_bounds_mw(losses_mw: np.ndarray, step_pu: np.ndarray, base_mva: float,
                          kappa: float = KAPPA_FIRST_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Tier 0's (estimated minimum, optimistic bound) per branch, from its first-order
    estimates at the zone's ends and middle (m, 3) and the largest step at those points (m,):
    `bounds_mw` with step^2 in place of the residual and KAPPA_FIRST_ORDER in place of KAPPA;
    -inf where the step exceeds FIRST_ORDER_STEP_LIMIT (the model is not trusted there)."""
    minimum = _parabola_minimum(losses_mw)
    prediction = ZonePrediction(np.arange(len(losses_mw)), losses_mw, minimum, step_pu ** 2)
    bound = bounds_mw(prediction, base_mva, kappa)
    return minimum, np.where(step_pu <= FIRST_ORDER_STEP_LIMIT, bound, -np.inf)


class _Workers:
    """Where the screening's independent pieces of work run: in this process (`jobs` = 1), or
    in `jobs` forked worker processes that inherit the screening base (J0^-1, hundreds of MB on
    a large grid) and the placement context from the parent's memory instead of receiving them
    pickled. `submit` returns one task's future (the asynchronous stop rule), `run` a list of
    tasks' results in their order."""

    def __init__(self, base: ScreeningBase, context, base_adm: Admittance, jobs: int):
        from synth.tcsc.placement import base_jacobian
        self.base, self.context, self.base_adm = base, context, base_adm
        self.base_factor = base_jacobian(context, base_adm)      # every NLP's first Newton step
        self.jobs = max(1, int(jobs)) if _can_fork() else 1     # no fork: the work stays here
        self.pool = None
        if self.jobs > 1:
            self.pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.jobs, mp_context=multiprocessing.get_context("fork"),
                initializer=_adopt_worker_state, initargs=(base, context, base_adm, self.base_factor))

    def submit(self, kind: str, task) -> concurrent.futures.Future:
        """One task (`_run`) as a future, on a worker, or run here at once without workers. Its
        result is (result, seconds the task took where it ran)."""
        if self.pool is not None:
            return self.pool.submit(_run_in_worker, kind, task)
        future = concurrent.futures.Future()
        future.set_result(_run(kind, task, self.base, self.context, self.base_adm, self.base_factor))
        return future

    def run(self, kind: str, tasks: list) -> list:
        """The results of `tasks`, all of one kind, in their order."""
        return [future.result()[0] for future in [self.submit(kind, task) for task in tasks]]

    def invert(self) -> None:
        """Fill the base's J0^-1 and its transpose, a share of the columns per worker: the
        arrays are a shared mapping made before the fork (`_shared_arrays`), so what a worker
        writes the parent and the other workers see."""
        cuts = np.linspace(0, self.base.inverse.shape[0], 4 * self.jobs + 1).astype(int)
        self.run("invert", list(zip(cuts[:-1], cuts[1:])))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)


def _can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()


# What a forked worker of `_Workers` inherited: set once by the pool's initializer in the
# worker process itself, never in the parent.
_WORKER_STATE: dict = {}


def _adopt_worker_state(base, context, base_adm, base_factor) -> None:
    _WORKER_STATE.update(base=base, context=context, base_adm=base_adm, base_factor=base_factor)


def _run(kind: str, task, base, context, base_adm, base_factor):
    """One task of the screening, timed: "invert" (first, stop: columns of J0^-1 into the
    base's shared arrays), "first_order" (branches, x_added_pu: `predict_first_order`),
    "predict" (branches, x_added_pu, outer_iterations: `predict`) or "place" (branch, zone:
    `place_on_branch`)."""
    from synth.tcsc.placement import place_on_branch
    start = time.perf_counter()
    if kind == "invert":
        result = invert_columns(base.factor, base.inverse, base.inverse_t, int(task[0]), int(task[1]))
    elif kind == "first_order":
        result = predict_first_order(base, *task)
    elif kind == "predict":
        branches, x_added, outer = task
        result = predict(base, branches, x_added, outer_iterations=outer)
    else:
        k, zone = task
        result = place_on_branch(context, int(k), zone, base_adm, base_factor)
    return result, time.perf_counter() - start


def _run_in_worker(kind: str, task):
    state = _WORKER_STATE
    return _run(kind, task, state["base"], state["context"], state["base_adm"], state["base_factor"])


def _shared_arrays(size: int, count: int) -> list[np.ndarray]:
    """`count` (size, size) float arrays on one anonymous shared mapping, which forked
    processes share (writes included) instead of copying."""
    nbytes = size * size * 8
    mapping = mmap.mmap(-1, max(1, nbytes * count))      # MAP_SHARED, anonymous
    return [np.frombuffer(mapping, dtype=np.float64, count=size * size, offset=i * nbytes).reshape(size, size)
            for i in range(count)]


def place_screened(context, candidates, zones, *, keep: int = 1, jobs: int = 1,
                   progress: Callable[[str, int, int], None] | None = None):
    """The placement of every zone by screening: first-order predictions (tier 0) for all
    candidates, then in ascending order of the optimistic bound the next tiers and exact NLPs
    (`synth.tcsc.placement.place_on_branch`) until the bound of the next pair is not below the
    `keep`-th best exact losses of the zone.

    Every pair solved exactly re-checks its bounds (tier 0's and its last tier's); should an
    exact result lie below one (an error model failed), the zone falls back to exact NLPs on all
    its candidates.

    Parameters
    ----------
    context : PlacementContext
    candidates : sequence of int
        Branch indices.
    zones : sequence of TcscZone
    keep : int
        How many of the best pairs per zone the stop rule guarantees (1: the best).
    jobs : int
        Processes: J0^-1, the tier-0 batches, the later tiers and the exact NLPs are spread
        over `jobs` forked workers, the stop rule's tasks asynchronously (one more in flight
        than there are workers), so a few more pairs may be worked on than the serial rule
        needs, and which ones may vary between runs; the pairs it needs, and so the optimum,
        are the same.
    progress : callable, optional
        progress(stage, done, total): stage "screening" over the tier-0 batches (all zones at
        once), then "placement" over all (branch, zone) pairs (a pair is done when solved
        exactly or screened out).

    Returns
    -------
    tuple
        (list of BranchPlacement solved exactly, list of ScreeningReport, timings dict with
        the wall times inverse_s, first_order_s (tier 0) and tiers_s (the rest), and the time
        the tasks of the rest took, summed over the workers: prediction_s (tier 1), refine_s
        (tiers 2a, 2b), exact_s).
    """
    from synth.tcsc.placement import solve_compensated

    start = time.perf_counter()
    grid = context.grid
    ks = np.asarray(candidates, dtype=np.int64)
    base_adm = build_admittance(grid, context.x_base_pu)
    flow = solve_compensated(context, base_adm, context.v_base, keep_jacobian=False)
    positions = flow.positions if flow.positions is not None else state_positions(grid)
    # with workers, J0^-1 is inverted on them, into memory they share with this process
    shared = jobs > 1 and _can_fork()
    base = screening_base(grid, flow.v, flow.sbus, positions, context.x_base_pu,
                          inverse_out=tuple(_shared_arrays(positions.size, 2)) if shared else None)
    workers = _Workers(base, context, base_adm, jobs)
    try:
        if shared:
            workers.invert()
        inverse_s = time.perf_counter() - start
        return _screen(context, base, workers, ks, zones, keep, progress, start, inverse_s)
    finally:
        workers.close()


def _screen(context, base: ScreeningBase, workers: _Workers, ks: np.ndarray, zones, keep: int,
            progress, start: float, inverse_s: float):
    """The body of `place_screened` once the base and the workers exist."""
    grid = context.grid
    # tier 0: every (branch, zone) at the zone's ends and middle, all zones in one pass per batch
    x_points = []
    for zone in zones:
        x_lo, x_hi = zone.reactance_range_pu(context.x_l_pu, context.x_c_pu)
        x_points.append(np.linspace(x_lo, x_hi, 5))
    three = np.concatenate([points[[0, 2, 4]] for points in x_points])
    tasks = [(ks[first:first + PREDICTION_BATCH],
              np.repeat(three[None, :], ks[first:first + PREDICTION_BATCH].size, axis=0))
             for first in range(0, ks.size, PREDICTION_BATCH)]
    results_0 = []
    # the batches go to the workers in groups so that progress moves while they run
    group = max(1, 2 * workers.jobs)
    for first in range(0, len(tasks), group):
        results_0.extend(workers.run("first_order", tasks[first:first + group]))
        if progress is not None:
            progress("screening", len(results_0), len(tasks))
    losses_0 = np.concatenate([r.losses_mw for r in results_0]) if results_0 else np.zeros((0, 3 * len(zones)))
    step_0 = np.concatenate([r.step_pu for r in results_0]) if results_0 else np.zeros((0, 3 * len(zones)))
    first_order_s = time.perf_counter() - start - inverse_s
    prediction_s = refine_s = exact_s = 0.0     # summed over the tasks, wherever they ran

    results, reports = [], []
    total, decided = ks.size * len(zones), 0
    for z, (zone, points) in enumerate(zip(zones, x_points)):
        first_losses = losses_0[:, 3 * z:3 * z + 3]
        first_estimate, first_bound = first_order_bounds_mw(
            first_losses, np.max(step_0[:, 3 * z:3 * z + 3], axis=1), grid.base_mva)
        losses = first_losses.copy()                          # the latest tier's, three points
        residual = np.full(ks.size, np.inf)                   # tier 1 on: the largest residual
        fine = np.full((ks.size, 5), np.nan)                  # five points, after tier 2b
        # 0: tier 0; 1: tier 1; 2: one chord step at three points (tier 2a); 3: two at five
        # points (tier 2b), or hopeless (too far from solved for the chord steps after tier 1:
        # straight to the exact NLP, bound -inf)
        stage = np.zeros(ks.size, dtype=np.int64)
        hopeless = np.zeros(ks.size, dtype=bool)
        predicted_count = refined_count = refined_fine_count = 0

        def estimate_of(rows):
            """(estimated zone minimum, optimistic bound) of the rows by their latest tier."""
            minimum, bound = first_estimate[rows].copy(), first_bound[rows].copy()
            later = stage[rows] >= 1
            if np.any(later):
                r = rows[later]
                coarse = ZonePrediction(ks[r], losses[r], _parabola_minimum(losses[r]), residual[r])
                minimum[later], bound[later] = coarse.minimum_mw, bounds_mw(coarse, grid.base_mva)
            done = (stage[rows] == 3) & ~hopeless[rows]
            if np.any(done):
                r = rows[done]
                quartic, interpolation = fine_minimum_mw(fine[r])
                finer = ZonePrediction(ks[r], losses[r], quartic, residual[r])
                minimum[done] = quartic
                bound[done] = bounds_mw(finer, grid.base_mva, interpolation_mw=interpolation)
            bound[hopeless[rows]] = -np.inf
            return minimum, np.where(np.isfinite(bound), bound, -np.inf)

        def bound_of(rows):
            """The rows' bound: the larger of tier 0's and their latest tier's, each a lower
            bound on the zone minimum where its error model holds."""
            return np.maximum(first_bound[rows], estimate_of(rows)[1])

        bound = bound_of(np.arange(ks.size))
        solved = np.zeros(ks.size, dtype=bool)
        exact_losses: list[float] = []
        solved_here, unsolved, worst, worst_first, fallback = [], 0, -math.inf, -math.inf, False

        def record(i, result, seconds):
            """What every exact result of pair i counts towards, in the stop rule or the fallback."""
            nonlocal decided, unsolved, exact_s
            solved[i] = True
            solved_here.append(result)
            decided += 1
            unsolved += not result.solved
            exact_s += seconds
            if progress is not None:
                progress("placement", decided, total)

        def place_all_rest():
            """The fallback: the exact placements of every pair not solved yet, on the workers."""
            rest = np.flatnonzero(~solved)
            futures = [workers.submit("place", (int(ks[i]), zone)) for i in rest]
            for i, future in zip(rest, futures):
                record(i, *future.result())

        def next_task():
            """The stop rule's next piece of work, among the pairs not already being worked on:
            nothing when no such pair has a bound below the `keep`-th best exact losses; the exact
            NLP of the pair with the lowest bound when its tiers are done; otherwise the next
            tier for the pairs at that pair's tier among the next REFINE_BATCH unfinished ones in
            the order of the bound (tier 1 for a pair at tier 0, one chord step at three points
            (2a) for a pair at tier 1, two at five points (2b) for one at 2a)."""
            threshold = sorted(exact_losses)[keep - 1] if len(exact_losses) >= keep else math.inf
            open_rows = np.flatnonzero(~solved & ~busy & (bound < threshold))
            if open_rows.size == 0:
                return None
            open_rows = open_rows[np.argsort(bound[open_rows], kind="stable")]
            first = open_rows[0]
            if stage[first] == 3:
                return "place", open_rows[:1], 3, (int(ks[first]), zone)
            window = open_rows[stage[open_rows] < 3][:REFINE_BATCH]
            rows = window[stage[window] == stage[first]]
            to = int(stage[first]) + 1
            x_added = (np.repeat(points[None, :], rows.size, axis=0) if to == 3
                       else np.repeat(points[None, [0, 2, 4]], rows.size, axis=0))
            outer = {1: 0, 2: FIRST_CHORD_ITERATIONS, 3: OUTER_ITERATIONS}[to]
            return "predict", rows, to, (ks[rows], x_added, outer)

        def take_prediction(rows, to, result):
            nonlocal predicted_count, refined_count, refined_fine_count
            if to == 3:
                fine[rows] = result.losses_mw
                losses[rows] = result.losses_mw[:, [0, 2, 4]]
            else:
                losses[rows] = result.losses_mw
            residual[rows] = np.max(result.residual_pu, axis=1)
            stage[rows] = to
            if to == 1:
                far = ~(residual[rows] < CHORD_HOPELESS_PU)
                hopeless[rows[far]] = True
                stage[rows[far]] = 3
            predicted_count += rows.size if to == 1 else 0
            refined_count += rows.size if to == 2 else 0
            refined_fine_count += rows.size if to == 3 else 0
            bound[rows] = bound_of(rows)

        def take_placement(i, result, seconds):
            nonlocal worst, worst_first, fallback
            record(i, result, seconds)
            if not result.solved:
                return
            exact_losses.append(result.losses_mw)
            estimate, own_bound = (value[0] for value in estimate_of(np.array([i])))
            allowance = estimate - own_bound
            if np.isfinite(allowance) and allowance > 0:
                worst = max(worst, (estimate - result.losses_mw) / allowance)
            first_allowance = first_estimate[i] - first_bound[i]
            if np.isfinite(first_allowance) and first_allowance > 0:
                worst_first = max(worst_first, (first_estimate[i] - result.losses_mw) / first_allowance)
            # either error model failing on a pair sends the zone back to exhaustive NLPs
            if result.losses_mw < max(own_bound, first_bound[i]):
                fallback = True

        # Asynchronous: with workers, one task more in flight than there are workers, so that
        # none waits while this process picks the next; each result updates the bounds (or the
        # best losses) before the next task is chosen. Pairs in flight are not chosen again.
        busy = np.zeros(ks.size, dtype=bool)
        slots = workers.jobs + 1 if workers.pool is not None else 1
        pending = {}
        while True:
            while len(pending) < slots and not fallback:
                task = next_task()
                if task is None:
                    break
                kind, rows, to, payload = task
                busy[rows] = True
                pending[workers.submit(kind, payload)] = (kind, rows, to)
            if not pending:
                break
            finished, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
            for future in finished:
                kind, rows, to = pending.pop(future)
                busy[rows] = False
                result, seconds = future.result()
                if kind == "place":
                    take_placement(rows[0], result, seconds)
                else:
                    if to == 1:
                        prediction_s += seconds
                    else:
                        refine_s += seconds
                    take_prediction(rows, to, result)
        if fallback:
            place_all_rest()
        rest = np.flatnonzero(~solved)
        decided += rest.size
        if progress is not None:
            progress("placement", decided, total)
        best = min((r.losses_mw for r in solved_here if r.solved), default=math.nan)
        reports.append(ScreeningReport(
            zone.name, int(ks.size), predicted_count, refined_count, refined_fine_count, len(solved_here),
            unsolved, int(rest.size), float(best),
            float(np.min(bound[rest])) if rest.size else math.inf, float(worst), float(worst_first),
            fallback))
        results.extend(solved_here)
    timings = {"inverse_s": inverse_s, "first_order_s": first_order_s,
               "tiers_s": time.perf_counter() - start - inverse_s - first_order_s,
               "prediction_s": prediction_s, "refine_s": refine_s, "exact_s": exact_s,
               "jobs": workers.jobs}
    return results, reports, timings
