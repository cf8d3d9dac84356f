"""Sensitivities of a solved power flow to the branches' series reactances (docs/tcsc.md, 3-5).

Notation (docs/powerflow.md): the Newton state z = [theta_pvpq; |V|_pq], the mismatch
F(z, x) = [Re S(pvpq); Im S(pq)] with S = V .* conj(Y_bus V) - S_spec, and J = dF/dz.

1. `series_reactance_derivative`: dS/dx_k at the two buses of every branch k. Only the branch's
   2x2 admittance depends on x_k, through dy_s/dx = -j y_s^2, so dS_f/dx and dS_t/dx are the
   branch end powers of `pi_admittance(dy_s/dx, 0, N)` (`synth.grid.branch`); dS_f/dx is also
   the change of the branch's from-end flow.
2. `loss_sensitivity`: the adjoint gradient of the series active losses L to every x_k at once.
   With F(z(x), x) = 0, dz/dx = -J^-1 dF/dx, so

       dL/dx_k = dL/dx_k|_z - lambda^T dF/dx_k,      J^T lambda = (dL/dz)^T,

   one solve for all branches, with the Jacobian the Newton run factorised at the solution when
   it is given (`newton_raphson(..., keep_jacobian=True)`). L = sum Re S_i - sum G_sh,i |V_i|^2
   (net injection minus shunt conductance = series losses: the line charging is lossless).
3. `loss_change_along_admittance_mw`: the same adjoint along any change of the series
   admittances (S is real-linear in y_s), no further solve.
4. `branch_flow_gradient`: one branch's from-end flow S_km and the gradient of P_km over z,
   the border of the flow-control Newton system (`synth.grid.flow_control`).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from synth.grid.admittance import Admittance, branch_flows
from synth.grid.branch import pi_admittance, series_admittance, series_admittance_slope
from synth.grid.jacobian import JacobianFactor, factorise_jacobian
from synth.grid.network import Grid


@dataclasses.dataclass(frozen=True)
class StatePositions:
    """Where a bus's P row / angle column and Q row / |V| column sit in the Newton system."""
    pvpq: np.ndarray
    pq: np.ndarray
    p_row: np.ndarray     # per bus: row of its P equation (and column of its angle), -1 if none
    q_row: np.ndarray     # per bus: row of its Q equation (and column of its |V|), -1 if none

    @property
    def size(self) -> int:
        return int(self.pvpq.size + self.pq.size)


def state_positions(grid: Grid, pv: np.ndarray | None = None, pq: np.ndarray | None = None) -> StatePositions:
    """The Newton system's layout (pvpq = [pv, pq]) for the grid's own classification, or for
    the given PV and PQ buses (after generators were held at their Q limits)."""
    pv = grid.pv if pv is None else pv
    pq = grid.pq if pq is None else pq
    pvpq = np.r_[pv, pq].astype(np.int64)
    pq = np.asarray(pq, dtype=np.int64)
    p_row = np.full(grid.n_bus, -1, dtype=np.int64)
    p_row[pvpq] = np.arange(pvpq.size)
    q_row = np.full(grid.n_bus, -1, dtype=np.int64)
    q_row[pq] = pvpq.size + np.arange(pq.size)
    return StatePositions(pvpq, pq, p_row, q_row)


def _gather(vector: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """vector[rows] with 0 where rows == -1 (a bus without that equation)."""
    padded = np.r_[vector, 0.0]
    return padded[np.where(rows >= 0, rows, vector.size)]


# --------------------------------------------------------------------------------------------
# 1. dS/dx of every branch
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class SeriesReactanceDerivative:
    """dS/dx_k for every branch k at one voltage: the change of the complex injection at the
    branch's from bus (which is also dS_km/dx_k, the from-end flow) and at its to bus, in pu
    per pu of reactance. Out-of-service branches carry zeros."""
    ds_from_pu: np.ndarray
    ds_to_pu: np.ndarray


def series_reactance_derivative(grid: Grid, admittance: Admittance, v: np.ndarray,
                                d_ys: np.ndarray | None = None) -> SeriesReactanceDerivative:
    """dS/dx_k of all branches at once (module docstring, 1).

    Parameters
    ----------
    grid : Grid
    admittance : Admittance
    v : ndarray
        Complex bus voltages, pu.
    d_ys : ndarray, optional
        One complex change of the series admittance per branch: the directional derivative
        along it instead of d/dx (S is real-linear in y_s). Default dy_s/dx = -j y_s^2.

    Returns
    -------
    SeriesReactanceDerivative
        dS_f/dx = V_f conj(dy_s/|N|^2 V_f - dy_s/conj(N) V_t) and
        dS_t/dx = V_t conj(-dy_s/N V_f + dy_s V_t).
    """
    if d_ys is None:
        d_ys = series_admittance_slope(admittance.ys_pu)
    change = pi_admittance(d_ys, 0.0, admittance.ratio)
    ds_from, ds_to = change.powers(v[grid.from_bus], v[grid.to_bus])
    return SeriesReactanceDerivative(ds_from_pu=ds_from, ds_to_pu=ds_to)


# --------------------------------------------------------------------------------------------
# 2-3. The adjoint loss sensitivity
# --------------------------------------------------------------------------------------------

def series_losses_mw(grid: Grid, admittance: Admittance, v: np.ndarray) -> tuple[float, float]:
    """(P, Q) series losses in MW / Mvar: the sum over branches of |V_f/N - V_t|^2 conj(y_s)
    (MATPOWER's get_losses, as `solve_power_flow` reports them)."""
    s_loss = branch_flows(admittance, grid, v).s_loss_pu
    return float(s_loss.real.sum() * grid.base_mva), float(s_loss.imag.sum() * grid.base_mva)


@dataclasses.dataclass(frozen=True)
class LossSensitivity:
    """dP_loss/dx_k of every branch (MW per pu of series reactance) from one adjoint solve;
    the adjoint vector and voltages are kept so that directional derivatives along any change
    of the series admittances cost no further solve (`loss_change_along_admittance_mw`)."""
    dloss_dx_mw_per_pu: np.ndarray
    losses_mw: float
    solve_s: float
    adjoint: np.ndarray
    v: np.ndarray


def loss_sensitivity(grid: Grid, admittance: Admittance, v: np.ndarray,
                     jacobian: JacobianFactor | None = None, *,
                     positions: StatePositions | None = None) -> LossSensitivity:
    """Adjoint sensitivity of the series active losses to every branch's series reactance.

    Parameters
    ----------
    grid : Grid
    admittance : Admittance
        The admittance `v` solves the power flow of.
    v : ndarray
        A power-flow solution, pu.
    jacobian : JacobianFactor, optional
        The Newton Jacobian factorised at `v` for the classification
        (`NewtonResult.jacobian`); factorised here when not given.
    positions : StatePositions, optional
        The Newton layout of the classification `v` was solved with (default the grid's own;
        another after generators were held at their Q limits).

    Returns
    -------
    LossSensitivity
        dL/dx_k = dL/dx_k|_z - lambda^T dF/dx_k with J^T lambda = (dL/dz)^T (module docstring).

    Raises
    ------
    ValueError
        `jacobian` was factorised at another voltage or for another classification.
    """
    start = time.perf_counter()
    positions = state_positions(grid) if positions is None else positions
    g_va, g_vm = _loss_gradient_by_bus(admittance.ybus, v, grid.gs_pu)
    gradient_state = np.r_[g_va[positions.pvpq], g_vm[positions.pq]]
    if jacobian is None:
        jacobian = factorise_jacobian(admittance.ybus, v, positions.pvpq, positions.pq)
    elif not jacobian.matches(v, positions.pvpq, positions.pq):
        raise ValueError("the Jacobian was factorised at another voltage or bus classification")
    adjoint = jacobian.solve_transposed(gradient_state)
    sensitivity = _adjoint_directional_mw(grid, admittance, v, adjoint, positions, None)
    losses_mw = series_losses_mw(grid, admittance, v)[0]
    return LossSensitivity(sensitivity, losses_mw, time.perf_counter() - start, adjoint, v)


def _loss_gradient_by_bus(ybus, v: np.ndarray, gs_pu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dL/dtheta_j, dL/d|V_j|) for every bus j, L = sum_i Re S_i - sum_i G_sh,i |V_i|^2.

    They are the column sums of Re dS/dtheta and Re dS/d|V| (`synth.grid.jacobian.dsbus_dv`),
    two sparse products instead of the two derivative matrices: with I = Y V, E = V/|V| and
    w = Y^T conj(V) (so that sum_i V_i conj(Y_ij) = conj(w_j)),

        sum_i dS_i/dtheta_j = j V_j conj(I_j) - j conj(V_j) conj(w_j),
        sum_i dS_i/d|V_j|   = conj(I_j) E_j + conj(E_j) conj(w_j).
    """
    current = ybus @ v
    w = ybus.T @ np.conj(v)
    unit = v / np.abs(v)
    g_va = (1j * v * np.conj(current) - 1j * np.conj(v) * np.conj(w)).real
    g_vm = (np.conj(current) * unit + np.conj(unit) * np.conj(w)).real - 2.0 * gs_pu * np.abs(v)
    return g_va, g_vm


def _adjoint_directional_mw(grid, admittance, v, adjoint, positions, d_ys) -> np.ndarray:
    """dL = dL|_z - lambda^T dF for each branch's own change (dx_k = 1, or d_ys given)."""
    d = series_reactance_derivative(grid, admittance, v, d_ys)
    f, t = grid.from_bus, grid.to_bus
    direct = (d.ds_from_pu + d.ds_to_pu).real
    through_state = (_gather(adjoint, positions.p_row[f]) * d.ds_from_pu.real
                     + _gather(adjoint, positions.p_row[t]) * d.ds_to_pu.real
                     + _gather(adjoint, positions.q_row[f]) * d.ds_from_pu.imag
                     + _gather(adjoint, positions.q_row[t]) * d.ds_to_pu.imag)
    return np.where(grid.branch_on, (direct - through_state) * grid.base_mva, 0.0)


def loss_change_along_admittance_mw(grid: Grid, admittance: Admittance, sensitivity: LossSensitivity,
                                    x_added_pu: np.ndarray, *,
                                    positions: StatePositions | None = None) -> np.ndarray:
    """First-order loss change of adding x_added_pu[k] to branch k's reactance, each branch on
    its own, linearised in the series admittance rather than the reactance.

    Delta y_k = 1/(r_k + j(x_k + X_k)) - 1/(r_k + j x_k), Delta L_k ~ dL[Delta y_k]. The flows
    are far closer to linear in y than in x when X is comparable with x.

    Parameters
    ----------
    grid : Grid
    admittance : Admittance
        The admittance the sensitivity was computed at.
    sensitivity : LossSensitivity
    x_added_pu : ndarray
        One added reactance per branch, pu.

    Returns
    -------
    ndarray
        MW per branch (0 for out-of-service branches).
    """
    on = grid.branch_on
    x_new = admittance.x_pu + np.asarray(x_added_pu, dtype=float)
    d_ys = np.zeros(grid.n_branch, dtype=complex)
    d_ys[on] = series_admittance(grid.r_pu[on], x_new[on]) - admittance.ys_pu[on]
    positions = state_positions(grid) if positions is None else positions
    return _adjoint_directional_mw(grid, admittance, sensitivity.v, sensitivity.adjoint, positions, d_ys)


# --------------------------------------------------------------------------------------------
# 4. One branch's flow and its gradient over the Newton state
# --------------------------------------------------------------------------------------------

def branch_flow_gradient(grid: Grid, admittance: Admittance, v: np.ndarray, k: int,
                         positions: StatePositions) -> tuple[complex, np.ndarray]:
    """S_km (pu) of branch k at its from end, and the gradient of P_km over the Newton state.

    S_km = V_f conj(I_f), I_f = Y_ff V_f + Y_ft V_t (`pi_admittance`):
    dS/dtheta_f = j V_f conj(I_f) - j |V_f|^2 conj(Y_ff),  dS/dtheta_t = -j V_f conj(Y_ft V_t),
    dS/d|V_f| = e^{j theta_f} conj(I_f) + |V_f| conj(Y_ff),  dS/d|V_t| = V_f conj(Y_ft) e^{-j theta_t}.

    Returns
    -------
    tuple
        (S_km, dP_km/dz) with dP_km/dz of length `positions.size`.
    """
    f, t = int(grid.from_bus[k]), int(grid.to_bus[k])
    y = pi_admittance(admittance.ys_pu[k], grid.b_pu[k], admittance.ratio[k])
    v_f, v_t = v[f], v[t]
    i_f = y.currents(v_f, v_t)[0]
    s_km = v_f * np.conj(i_f)
    gradient = np.zeros(positions.size)
    entries = (
        (positions.p_row[f], 1j * v_f * np.conj(i_f) - 1j * abs(v_f) ** 2 * np.conj(y.ff)),
        (positions.p_row[t], -1j * v_f * np.conj(y.ft * v_t)),
        (positions.q_row[f], v_f / abs(v_f) * np.conj(i_f) + abs(v_f) * np.conj(y.ff)),
        (positions.q_row[t], v_f * np.conj(y.ft) * np.conj(v_t / abs(v_t))),
    )
    for row, value in entries:
        if row >= 0:
            gradient[row] += value.real
    return s_km, gradient
