"""TCSC placement: the loss-minimising firing angle of every candidate branch (docs/tcsc.md, 5-6).

For each candidate branch k and zone (Lakdja, section 5; the objective is the series active
losses L of the power flow with X_TCSC(alpha) added to x_k):

    minimise  L(alpha)  over  alpha in [alpha_min, alpha_max],  s.t.  F(z, x + e_k X_TCSC(alpha)) = 0.

X(alpha) is strictly increasing on a zone (`synth.tcsc.device`), so this is the same problem in
X over [X(alpha_min), X(alpha_max)], a bounded NLP in one variable (`place_on_branch`) whose
gradient is the adjoint loss sensitivity (`synth.grid.sensitivity.loss_sensitivity`), computed
with the Jacobian the Newton run factorised at the solution. `place_all` solves every (branch,
zone) NLP, in worker processes if asked; `insert_fixed` is the power flow with a TCSC at a fixed
angle (the paper's tables). Last, what one adjoint solve at the base case predicts of the
ranking, and how well it agrees with the exhaustive one (`ranking_agreement`).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import multiprocessing
from collections.abc import Callable

import numpy as np
from scipy.optimize import brentq

from synth.errors import SynthError
from synth.grid.admittance import Admittance, branch_flows, build_admittance, with_branch_reactance
from synth.grid.branch import change_powers, pi_admittance, series_admittance
from synth.grid.jacobian import JacobianFactor, factorise_jacobian, low_rank_updated
from synth.grid.network import Grid
from synth.grid.powerflow import PowerFlowNotConverged, initial_voltage, newton_raphson, newton_with_q_limits
from synth.grid.sensitivity import (LossSensitivity, loss_change_along_admittance_mw, loss_sensitivity,
                                    series_losses_mw, state_positions)
from synth.tcsc.device import TcscZone, firing_angle_deg, tcsc_reactance_pu

# Newton tolerance of every power flow the placement solves; the certificate demands 1e-8.
NR_TOL_PU = 1e-10
NR_MAX_ITER = 20
MISMATCH_BOUND_PU = 1e-8
# |dL/dX| accepted at an interior optimum found by Brent's method (MW per pu of reactance);
# measured at Brent's roots on every line of case57 to PEGASE 2869: at most 4.5e-5, except on
# one branch whose power flows jumped between two solutions (1866; docs/tcsc.md, section 6)
KKT_TOLERANCE_MW_PER_PU = 1e-2


@dataclasses.dataclass(frozen=True)
class PlacementContext:
    """What every branch's NLP needs, picklable for worker processes: the grid, the base-case
    voltages (warm start), the specified injections and the TCSC's data; with `q_limits` every
    power flow of the placement switches generators that leave [Qmin, Qmax] to PQ (MATPOWER's
    runpf loop, `synth.grid.powerflow.newton_with_q_limits`), `sbus` is then unused."""
    grid: Grid
    v_base: np.ndarray
    sbus: np.ndarray
    x_base_pu: np.ndarray
    x_l_pu: float
    x_c_pu: float
    q_limits: bool = False
    # every power flow of the placement is Newton's method damped by a line search on |F|
    # (docs/powerflow.md, section 3b): a compensation with no solution stalls in a few steps
    # instead of wandering through NR_MAX_ITER full steps, and the exhaustive and screened
    # placements run the same power flow
    line_search: bool = True


@dataclasses.dataclass(frozen=True)
class CompensatedFlow:
    """One power flow of the placement: the solution, the factorised Jacobian there and the
    Newton layout of the classification it ended with (after PV -> PQ switching)."""
    v: np.ndarray
    converged: bool
    iterations: int
    max_mismatch_pu: float
    jacobian: object
    positions: object = None      # StatePositions; None: the grid's own classification
    sbus: np.ndarray | None = None   # the specified injections it satisfies (limited generators held)


def solve_compensated(context: PlacementContext, adm: Admittance, v0: np.ndarray, *,
                      keep_jacobian: bool = True, first_factor=None) -> CompensatedFlow:
    """The power flow of the grid with the admittance `adm` (devices in series), warm-started at
    `v0`: plain Newton-Raphson, or with `context.q_limits` the Q-limit loop from the case's own
    classification (voltage-controlled buses back at their set-points), so that every point of
    the NLP is the power flow `solve_power_flow(..., enforce_q_limits=True)` would find.
    `first_factor` (plain Newton only) solves with J at `v0` for the first step
    (`first_step_factor`)."""
    grid = context.grid
    if not context.q_limits:
        newton = newton_raphson(adm.ybus, context.sbus, v0, grid.ref, grid.pv, grid.pq,
                                tol_pu=NR_TOL_PU, max_iter=NR_MAX_ITER, keep_jacobian=keep_jacobian,
                                line_search=context.line_search, first_factor=first_factor)
        return CompensatedFlow(newton.v, newton.converged, newton.iterations, newton.max_mismatch_pu,
                               newton.jacobian, None, context.sbus)
    start = initial_voltage(grid, np.abs(v0), np.angle(v0), grid.pq)
    try:
        solved = newton_with_q_limits(grid, adm.ybus, start, tol_pu=NR_TOL_PU, max_iter=NR_MAX_ITER,
                                      enforce_q_limits=True, keep_jacobian=keep_jacobian,
                                      line_search=context.line_search)
    except PowerFlowNotConverged as exc:
        return CompensatedFlow(v0, False, exc.iterations, exc.max_mismatch_pu, None)
    newton = solved.newton
    return CompensatedFlow(newton.v, newton.converged, solved.iterations, newton.max_mismatch_pu,
                           newton.jacobian, state_positions(grid, solved.pv, solved.pq), solved.sbus)


def base_jacobian(context: PlacementContext, base_adm: Admittance) -> JacobianFactor | None:
    """The LU of J at the base case (`context.v_base`, the admittance `base_adm` with
    `context.x_base_pu`), from which every NLP's first power flow takes its first Newton step
    (`first_step_factor`); None with `q_limits`, whose power flows start from the case's own
    classification each time."""
    if context.q_limits:
        return None
    grid = context.grid
    return factorise_jacobian(base_adm.ybus, context.v_base, np.concatenate((grid.pv, grid.pq)), grid.pq)


def first_step_factor(context: PlacementContext, k: int, factor: JacobianFactor, x_from_pu: float,
                      x_to_pu: float, v0: np.ndarray):
    """Solves with the Jacobian at `v0` of the grid whose branch k carries the TCSC reactance
    `x_to_pu`, given the LU `factor` of J at `v0` with `x_from_pu` there (docs/powerflow.md,
    section 3c).

    The reactance change alters only the branch's 2x2 matrix, by pi_admittance(y_s' - y_s, 0, N),
    so J changes only in the rows and columns of buses f and t, by the 4x4 derivative of the
    powers that change adds there (`change_powers`): J' = J + E D E^T, solved by Woodbury
    (`low_rank_updated`) without a factorisation.
    """
    grid = context.grid
    f, t = int(grid.from_bus[k]), int(grid.to_bus[k])
    x_k = context.x_base_pu[k]
    dy = series_admittance(grid.r_pu[k], x_k + x_to_pu) - series_admittance(grid.r_pu[k], x_k + x_from_pu)
    ratio = grid.tap[k] * np.exp(1j * grid.shift_rad[k])          # as build_admittance
    _, _, d_f, d_t = change_powers(pi_admittance(dy, 0.0, ratio), v0[f], v0[t])
    d = np.stack([d_f[0].real, d_f[0].imag, d_t[0].real, d_t[0].imag])       # rows P_f, Q_f, P_t, Q_t
    positions = state_positions(grid)
    rows = np.array([positions.p_row[f], positions.q_row[f], positions.p_row[t], positions.q_row[t]])
    keep = rows >= 0
    return low_rank_updated(factor, rows[keep], d[np.ix_(keep, keep)])


@dataclasses.dataclass(frozen=True)
class BranchPlacement:
    """The loss-minimising TCSC setting on one branch inside one zone."""
    branch: int
    from_bus: int
    to_bus: int
    zone: str
    solved: bool
    alpha_deg: float
    x_tcsc_pu: float
    losses_mw: float
    losses_mvar: float
    dloss_dx_mw_per_pu: float     # gradient at the optimum (KKT: >= 0 at the lower end, ...)
    kkt_residual_mw_per_pu: float
    evaluations: int
    iterations: int               # Newton iterations of the final evaluation
    max_mismatch_pu: float
    reason: str = ""

    def to_dict(self) -> dict:
        return {"zone": self.zone, "from_bus": self.from_bus, "to_bus": self.to_bus,
                "alpha_deg": self.alpha_deg, "x_tcsc_pu": self.x_tcsc_pu,
                "losses_mw": self.losses_mw, "losses_mvar": self.losses_mvar,
                "max_mismatch_pu": self.max_mismatch_pu}


@dataclasses.dataclass(frozen=True)
class _Evaluation:
    x_tcsc_pu: float
    losses_mw: float
    losses_mvar: float
    gradient_mw_per_pu: float
    v: np.ndarray
    iterations: int
    max_mismatch_pu: float
    jacobian: object = None       # the LU kept at the solution (JacobianFactor)


class _BranchObjective:
    """L(X): series losses with the TCSC reactance X in series with branch k, and dL/dX from
    the adjoint, each evaluation warm-started from the nearest earlier one (or the base case),
    its first Newton step solved through the LU kept there (`first_step_factor`)."""

    def __init__(self, context: PlacementContext, k: int, base_adm, base_factor=None):
        self.context, self.k, self.base_adm, self.base_factor = context, k, base_adm, base_factor
        self.evaluations: list[_Evaluation] = []

    def __call__(self, x_tcsc_pu: float) -> _Evaluation:
        c, k = self.context, self.k
        for done in self.evaluations:
            if done.x_tcsc_pu == x_tcsc_pu:
                return done
        v0, factor, x_from = c.v_base, self.base_factor, 0.0
        if self.evaluations:
            nearest = min(self.evaluations, key=lambda e: abs(e.x_tcsc_pu - x_tcsc_pu))
            v0, factor, x_from = nearest.v, nearest.jacobian, nearest.x_tcsc_pu
        adm = with_branch_reactance(self.base_adm, c.grid, k, c.x_base_pu[k] + x_tcsc_pu)
        first = None
        if factor is not None and not c.q_limits:
            first = first_step_factor(c, k, factor, x_from, x_tcsc_pu, v0)
        newton = solve_compensated(c, adm, v0, first_factor=first)
        if not newton.converged:
            raise SynthError(f"power flow does not converge with X_TCSC = {x_tcsc_pu:.6f} pu "
                             f"(mismatch {newton.max_mismatch_pu:.2e} pu after {newton.iterations} iterations)")
        sensitivity = loss_sensitivity(c.grid, adm, newton.v, newton.jacobian, positions=newton.positions)
        losses_mvar = series_losses_mw(c.grid, adm, newton.v)[1]
        evaluation = _Evaluation(x_tcsc_pu, sensitivity.losses_mw, losses_mvar,
                                 float(sensitivity.dloss_dx_mw_per_pu[k]), newton.v,
                                 newton.iterations, newton.max_mismatch_pu, newton.jacobian)
        self.evaluations.append(evaluation)
        return evaluation


def place_on_branch(context: PlacementContext, k: int, zone: TcscZone,
                    base_adm: Admittance | None = None, base_factor: JacobianFactor | None = None
                    ) -> BranchPlacement:
    """min over alpha in [alpha_min, alpha_max] of P_loss(alpha), solved in X = X_TCSC(alpha).

    X(alpha) is strictly increasing on the zone, so the NLP is the same over
    X in [X(alpha_min), X(alpha_max)]; its KKT conditions in one variable are
    L'(X_lo) >= 0 at the lower end, L'(X_hi) <= 0 at the upper end, L'(X*) = 0 inside.
    Both ends are evaluated (value and adjoint gradient; X_lo from the base case, X_hi from the
    solution at X_lo, a continuation that finds solutions a start from the base misses); when
    L' < 0 at X_lo and L' > 0 at X_hi the interior minimum is bracketed and found by Brent's
    method on L' (scipy brentq; each iterate warm-started from the nearest point solved), and
    accepted only where |L'| <= KKT_TOLERANCE_MW_PER_PU; when both ends satisfy their KKT
    condition the lower of the two is taken.

    Parameters
    ----------
    context : PlacementContext
    k : int
        0-based branch index.
    zone : TcscZone
    base_adm : Admittance, optional
        The admittance with `context.x_base_pu` (built when not given).
    base_factor : JacobianFactor, optional
        `base_jacobian(context, base_adm)` (factorised when not given): callers solving many
        NLPs factorise it once.

    Returns
    -------
    BranchPlacement
        ``solved=False`` with the reason when a power flow in the zone has no solution, or when
        Brent's search ends where dL/dX is not zero (the solutions along the zone are not one
        smooth branch).
    """
    grid = context.grid
    if base_adm is None:
        base_adm = build_admittance(grid, context.x_base_pu)
    if base_factor is None:
        base_factor = base_jacobian(context, base_adm)
    bus_f, bus_t = int(grid.bus_ids[grid.from_bus[k]]), int(grid.bus_ids[grid.to_bus[k]])
    x_lo, x_hi = zone.reactance_range_pu(context.x_l_pu, context.x_c_pu)
    objective = _BranchObjective(context, k, base_adm, base_factor)
    try:
        low, high = objective(x_lo), objective(x_hi)
        if low.gradient_mw_per_pu < 0 < high.gradient_mw_per_pu:
            x_star = brentq(lambda x: objective(x).gradient_mw_per_pu, x_lo, x_hi,
                            xtol=1e-9, rtol=1e-12, maxiter=50)
            best = objective(x_star)
            kkt = abs(best.gradient_mw_per_pu)
            if not kkt <= KKT_TOLERANCE_MW_PER_PU:
                raise SynthError(f"Brent's search on dL/dX ended at X_TCSC = {x_star:.6f} pu with "
                                 f"dL/dX = {best.gradient_mw_per_pu:.3e} MW/pu: no stationary point "
                                 f"found (the power-flow solutions along the zone are not one "
                                 f"smooth branch)")
        else:
            candidates = []
            if low.gradient_mw_per_pu >= 0:
                candidates.append(low)
            if high.gradient_mw_per_pu <= 0:
                candidates.append(high)
            best = min(candidates, key=lambda e: e.losses_mw)
            kkt = 0.0
    except SynthError as exc:
        nan = math.nan
        return BranchPlacement(k, bus_f, bus_t, zone.name, False, nan, nan, nan, nan, nan, nan,
                               len(objective.evaluations), 0, nan, str(exc))
    if best.x_tcsc_pu == x_lo:
        alpha = zone.alpha_min_deg
    elif best.x_tcsc_pu == x_hi:
        alpha = zone.alpha_max_deg
    else:
        alpha = firing_angle_deg(best.x_tcsc_pu, zone.alpha_min_deg, zone.alpha_max_deg,
                                 context.x_l_pu, context.x_c_pu)
    return BranchPlacement(k, bus_f, bus_t, zone.name, True, float(alpha), best.x_tcsc_pu,
                           best.losses_mw, best.losses_mvar, best.gradient_mw_per_pu, kkt,
                           len(objective.evaluations), best.iterations, best.max_mismatch_pu)


def _place_tasks(context: PlacementContext, tasks: list[tuple[int, TcscZone]],
                 progress: Callable[[int, int], None] | None = None) -> list[BranchPlacement]:
    """A batch of (branch, zone) NLPs in this process (also the unit of work of one worker)."""
    base_adm = build_admittance(context.grid, context.x_base_pu)
    base_factor = base_jacobian(context, base_adm)
    results = []
    for k, zone in tasks:
        results.append(place_on_branch(context, k, zone, base_adm, base_factor))
        if progress is not None:
            progress(len(results), len(tasks))
    return results


def place_all(context: PlacementContext, tasks: list[tuple[int, TcscZone]], *, jobs: int = 1,
              progress: Callable[[int, int], None] | None = None) -> list[BranchPlacement]:
    """Every (branch, zone) NLP of `tasks` (`place_on_branch`).

    Parameters
    ----------
    context : PlacementContext
    tasks : list of (int, TcscZone)
        (branch index, zone) pairs.
    jobs : int
        Worker processes (fork start method where available); 1 solves in this process.
    progress : callable, optional
        progress(done, total) after each NLP (serial) or batch (parallel).

    Returns
    -------
    list of BranchPlacement
        In the order of `tasks`, whatever the number of processes.
    """
    total = len(tasks)
    if jobs <= 1 or total < 2:
        return _place_tasks(context, tasks, progress)

    # a few batches per process so the progress moves; fork keeps the start-up cheap (the
    # workers inherit the imported modules) where the platform has it
    n_batches = min(total, 4 * jobs)
    batches = [tasks[i::n_batches] for i in range(n_batches)]
    order = [list(range(i, total, n_batches)) for i in range(n_batches)]
    methods = multiprocessing.get_all_start_methods()
    mp_context = multiprocessing.get_context("fork" if "fork" in methods else None)
    results: list[BranchPlacement | None] = [None] * total
    done = 0
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=mp_context) as pool:
        futures = {pool.submit(_place_tasks, context, batch): i for i, batch in enumerate(batches)}
        for future in concurrent.futures.as_completed(futures):
            i = futures[future]
            for position, result in zip(order[i], future.result()):
                results[position] = result
            done += len(batches[i])
            if progress is not None:
                progress(done, total)
    return results


@dataclasses.dataclass(frozen=True)
class FixedInsertion:
    """A power flow with the TCSC at a fixed firing angle on one branch (the paper's tables)."""
    branch: int
    from_bus: int
    to_bus: int
    zone: str
    alpha_deg: float
    x_tcsc_pu: float
    converged: bool
    losses_mw: float
    losses_mvar: float
    iterations: int
    max_mismatch_pu: float
    vm_from_pu: float
    vm_to_pu: float
    va_from_deg: float
    va_to_deg: float
    p_from_mw: float
    q_from_mvar: float
    p_to_mw: float
    q_to_mvar: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def insert_fixed(context: PlacementContext, k: int, zone_name: str, alpha_deg: float) -> FixedInsertion:
    """The power flow with X_TCSC(alpha) in series with branch k, warm-started at the base case.

    Parameters
    ----------
    context : PlacementContext
    k : int
        0-based branch index.
    zone_name : str
        The zone label to report.
    alpha_deg : float
        Firing angle, deg.
    """
    grid = context.grid
    x_tcsc = tcsc_reactance_pu(alpha_deg, context.x_l_pu, context.x_c_pu)
    adm = with_branch_reactance(build_admittance(grid, context.x_base_pu), grid, k,
                                   context.x_base_pu[k] + x_tcsc)
    newton = solve_compensated(context, adm, context.v_base, keep_jacobian=False)
    v = newton.v
    s_from, s_to, _ = branch_flows(adm, grid, v)
    losses_mw, losses_mvar = series_losses_mw(grid, adm, v)
    f, t = int(grid.from_bus[k]), int(grid.to_bus[k])
    base = grid.base_mva
    return FixedInsertion(k, int(grid.bus_ids[f]), int(grid.bus_ids[t]), zone_name, float(alpha_deg),
                          float(x_tcsc), bool(newton.converged), losses_mw, losses_mvar,
                          newton.iterations, newton.max_mismatch_pu, float(abs(v[f])), float(abs(v[t])),
                          float(np.degrees(np.angle(v[f]))), float(np.degrees(np.angle(v[t]))),
                          float(s_from[k].real * base), float(s_from[k].imag * base),
                          float(s_to[k].real * base), float(s_to[k].imag * base))


# --------------------------------------------------------------------------------------------
# The ranking one adjoint solve at the base case predicts
# --------------------------------------------------------------------------------------------

def predicted_loss_change_mw(sensitivity: LossSensitivity, branches: np.ndarray, zone: TcscZone,
                             x_l_pu: float, x_c_pu: float) -> np.ndarray:
    """First-order loss change of the best setting in the zone, per branch.

    Delta L ~ min(s_k X_lo, s_k X_hi) with s_k = dL/dx_k at the base case (L is linear in X to
    first order, so its minimum over [X_lo, X_hi] sits at an end).

    Parameters
    ----------
    sensitivity : LossSensitivity
        At the base case.
    branches : ndarray of int
    zone : TcscZone
    x_l_pu, x_c_pu : float

    Returns
    -------
    ndarray
        MW, one per branch of `branches`.
    """
    x_lo, x_hi = zone.reactance_range_pu(x_l_pu, x_c_pu)
    s = sensitivity.dloss_dx_mw_per_pu[np.asarray(branches, dtype=np.int64)]
    return np.minimum(s * x_lo, s * x_hi)


def predicted_loss_change_admittance_mw(grid: Grid, admittance: Admittance, sensitivity: LossSensitivity,
                                        branches, zone: TcscZone, x_l_pu: float, x_c_pu: float, *,
                                        positions=None) -> np.ndarray:
    """`predicted_loss_change_mw` linearised in the series admittance instead of the reactance.

    The better of the zone's two ends of `loss_change_along_admittance_mw`; still the one
    adjoint solve of the base case. Same parameters, plus the grid and its base admittance (and
    the Newton layout the sensitivity was computed for, after Q-limit switching).
    """
    idx = np.asarray(branches, dtype=np.int64)
    ends = []
    for x_end in zone.reactance_range_pu(x_l_pu, x_c_pu):
        added = np.zeros(grid.n_branch)
        added[idx] = x_end
        ends.append(loss_change_along_admittance_mw(grid, admittance, sensitivity, added,
                                                    positions=positions)[idx])
    return np.minimum(ends[0], ends[1])


def average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of `values`, ties given the mean of the ranks they span."""
    values = np.asarray(values, dtype=float)
    ranks = np.empty(values.size)
    ranks[np.argsort(values, kind="stable")] = np.arange(1, values.size + 1)
    _, tie, count = np.unique(values, return_inverse=True, return_counts=True)
    return (np.bincount(tie, weights=ranks) / count)[tie]


def spearman_rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho: Pearson's correlation of the average ranks (scipy.stats.spearmanr's
    statistic; written here because importing scipy.stats costs 0.7 s of every TCSC solve).
    nan when either input is constant."""
    ranks_a, ranks_b = average_ranks(a), average_ranks(b)
    if np.ptp(ranks_a) == 0 or np.ptp(ranks_b) == 0:
        return math.nan
    return float(np.corrcoef(ranks_a, ranks_b)[0, 1])


def ranking_agreement(predicted_change_mw: np.ndarray, actual_change_mw: np.ndarray,
                      top: int = 10) -> dict:
    """How well the predicted loss changes rank the branches like the exhaustive NLPs.

    Parameters
    ----------
    predicted_change_mw, actual_change_mw : ndarray
        One per branch, same order.
    top : int
        Size of the top sets compared.

    Returns
    -------
    dict
        ``top``, ``top_overlap`` (fraction of the top-`top` sets in common), ``spearman``
        (Spearman's rank correlation; nan for 2 branches or fewer), ``branches``.
    """
    predicted = np.asarray(predicted_change_mw, dtype=float)
    actual = np.asarray(actual_change_mw, dtype=float)
    top = min(top, predicted.size)
    top_predicted = set(np.argsort(predicted, kind="stable")[:top].tolist())
    top_actual = set(np.argsort(actual, kind="stable")[:top].tolist())
    rho = spearman_rank_correlation(predicted, actual) if predicted.size > 2 else math.nan
    return {"top": top, "top_overlap": len(top_predicted & top_actual) / top if top else math.nan,
            "spearman": rho, "branches": int(predicted.size)}
