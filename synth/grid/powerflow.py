"""AC power flow: Newton-Raphson in polar coordinates (MATPOWER 8.1's runpf.m with newtonpf.m).

The derivation is docs/powerflow.md; the modules of `synth.grid` follow it in order:
`matpower` and `cases` read the data (section 1), `network` converts it to per-unit arrays,
`branch` and `admittance` build Y_bus (section 2), `jacobian` the mismatch and its derivatives
(section 3), and this module solves:

1. `make_sbus`: the specified injections S_spec = C_g (P_g + j Q_g) - (P_d + j Q_d).
2. `newton_raphson`: Newton's method on x = [theta_pv; theta_pq; |V|_pq], J dx = -F(x), until
   max |F| <= tol_pu (checked before the first step too); one sparse LU per step through the
   cached Jacobian pattern; optionally damped by a line search on |F| (docs/powerflow.md,
   section 3b). With `keep_jacobian=True` it also returns a factor of the Jacobian at the
   solution (`NewtonResult.jacobian`: the last step's LU refined against J there, or a new LU),
   which the adjoint loss sensitivity reuses (`synth.grid.sensitivity.loss_sensitivity`).
3. `solve_power_flow`: the start point (runpf.m), Newton, the generator outputs (pfsoln.m:
   Q of the generators at a bus is the bus injection plus its load, shared equally, then in
   proportion to their Q ranges; the slack generator takes the active balance), optionally the
   generators' reactive limits (runpf.m with ENFORCE_Q_LIMS = 1: every generator outside
   [Qmin, Qmax] becomes a fixed injection at its limit, its bus PQ, a new slack if needed, solved
   again from the last voltages; the angles shifted at the end so the original slack keeps its
   angle), and the branch flows and series losses (get_losses.m).
4. `recheck_mismatch_pu`: the residual of a solution recomputed in numpy from a fresh Y_bus.

`solve_power_flow` raises `PowerFlowNotConverged` (with the iteration count, the mismatch and
the last iterate) unless `raise_on_failure=False`, in which case the result has
`converged=False`.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from synth.errors import SpecError, SynthError
from synth.grid.admittance import ADMITTANCE_PATTERNS, Admittance, branch_flows, build_admittance
from synth.grid.jacobian import (JACOBIAN_PATTERNS, JacobianFactor, _jacobian_pattern, power_mismatch,
                                 sorted_csr)
from synth.grid.network import PQ, PV, REF, Grid, bus_types

# MATPOWER's Q-limit violation tolerance (mpopt.opf.violation, in MVA) used by runpf.m.
Q_LIMIT_TOLERANCE_MVAR = 5e-6


class PowerFlowNotConverged(SynthError, RuntimeError):
    """Newton-Raphson stopped without meeting the mismatch tolerance."""

    def __init__(self, iterations: int, max_mismatch_pu: float, reason: str = "",
                 result: "PowerFlowResult | None" = None):
        self.iterations = iterations
        self.max_mismatch_pu = max_mismatch_pu
        self.result = result
        detail = f": {reason}" if reason else ""
        super().__init__(f"power flow did not converge after {iterations} iterations, largest "
                         f"mismatch {max_mismatch_pu:.3e} pu{detail}")


def clear_pattern_caches() -> None:
    """Forget every cached sparsity pattern (Y_bus and Jacobian): the next solve of any grid
    costs what the first solve of a new network costs (the bench's "cold" column)."""
    ADMITTANCE_PATTERNS.clear()
    JACOBIAN_PATTERNS.clear()


def make_sbus(grid: Grid, gen_on: np.ndarray | None = None, qg_pu: np.ndarray | None = None,
              pd_pu: np.ndarray | None = None, qd_pu: np.ndarray | None = None,
              pg_pu: np.ndarray | None = None) -> np.ndarray:
    """Specified complex injection per bus, C_g (P_g + j Q_g) - (P_d + j Q_d), pu (makeSbus.m)."""
    gen_on = grid.gen_on if gen_on is None else gen_on
    pg = grid.pg_pu if pg_pu is None else pg_pu
    qg = grid.qg_pu if qg_pu is None else qg_pu
    pd = grid.pd_pu if pd_pu is None else pd_pu
    qd = grid.qd_pu if qd_pu is None else qd_pu
    injection = np.bincount(grid.gen_bus[gen_on], weights=pg[gen_on], minlength=grid.n_bus) \
        + 1j * np.bincount(grid.gen_bus[gen_on], weights=qg[gen_on], minlength=grid.n_bus)
    return injection - (pd + 1j * qd)


@dataclasses.dataclass(frozen=True)
class NewtonResult:
    """One Newton-Raphson run: final voltage, whether it met the tolerance, how many steps;
    `jacobian` is the factorised Jacobian at `v` when it was asked for and the run converged."""
    v: np.ndarray
    converged: bool
    iterations: int
    max_mismatch_pu: float
    reason: str = ""
    jacobian: JacobianFactor | None = dataclasses.field(default=None, repr=False)


def newton_raphson(ybus: sp.csr_matrix, sbus: np.ndarray, v0: np.ndarray, ref: np.ndarray,
                   pv: np.ndarray, pq: np.ndarray, *, tol_pu: float = 1e-8,
                   max_iter: int = 30, keep_jacobian: bool = False, line_search: bool = False,
                   first_factor=None) -> NewtonResult:
    """Newton's method on F(x) = [Re mis(pvpq); Im mis(pq)] (MATPOWER's newtonpf.m).

    With `line_search` each Newton step dx is damped (docs/powerflow.md, section 3b): the
    step x + mu dx is taken for the first mu in 1, 1/2, ..., LINE_SEARCH_MIN_STEP that lowers
    the merit phi = |F|_2^2 / 2 by Armijo's rule, phi(x + mu dx) <= (1 - 2 c mu) phi(x)
    (dphi/dmu = -2 phi along the Newton direction); when none does, the run stops, not
    converged, reason "stalled". Near a solution mu = 1 is always taken, so the converged
    solutions and the last steps are Newton's own.

    Parameters
    ----------
    ybus : sparse matrix
        Y_bus, storing its whole diagonal (`build_admittance`).
    sbus : ndarray
        Specified injections, pu (`make_sbus`).
    v0 : ndarray
        Complex start voltages, pu.
    ref, pv, pq : ndarray of int
        Bus classification: angle fixed; |V| fixed; P and Q fixed.
    tol_pu : float
        Stop when max |F| <= tol_pu (checked before the first step too).
    max_iter : int
        Most Newton steps; a non-finite iterate stops at once.
    line_search : bool
        Damp each step by backtracking on |F|_2 (above); False is MATPOWER's full step.
    keep_jacobian : bool
        Also return a factor of J at the converged voltage in `NewtonResult.jacobian`. J at the
        last iterate (the one the final step was solved with) is one step away from the
        solution, so an adjoint through it alone would be off by the size of that step: when
        that step was at most KEEP_REFINED_STEP, its LU is returned refined against J at the
        solution (`JacobianFactor.refined_at`: the same solves to rounding, an assembly instead
        of a factorisation); otherwise J at the solution is factorised.
    first_factor : object with ``solve``, optional
        Solves with J at `v0` (for this `ybus` and classification), used for the first Newton
        step instead of factorising J there: a `LowRankUpdatedFactor` when `v0` is a solution
        of the grid with one branch's reactance different (docs/powerflow.md, section 3c). The
        step is the same to rounding, one factorisation fewer.

    Returns
    -------
    NewtonResult
    """
    pvpq = np.concatenate((pv, pq)).astype(np.int64)
    pq = np.asarray(pq, dtype=np.int64)
    n_pvpq = pvpq.size
    ybus = sorted_csr(ybus)
    pattern = _jacobian_pattern(ybus, pvpq, pq)
    v = np.array(v0, dtype=complex)
    vm = np.abs(v)
    va = np.angle(v)

    def residual(v_now):
        mis = power_mismatch(ybus, v_now, sbus)
        return np.concatenate((mis.real[pvpq], mis.imag[pq]))

    f = residual(v)
    norm = float(np.max(np.abs(f))) if f.size else 0.0
    iterations = 0
    factor, last_step = None, np.inf
    while norm > tol_pu and iterations < max_iter:
        iterations += 1
        try:
            if iterations == 1 and first_factor is not None:
                factor, dx = None, -first_factor.solve(f)      # no LU of its own to keep
            else:
                # the previous step's LU is dropped first, so that this one is a
                # refactorisation into its storage, on its pivots (synth.grid.klu)
                factor = None
                factor = pattern.factorise(ybus, v)
                dx = -factor.solve(f)
        except RuntimeError as exc:      # KLU: "Factor is exactly singular"
            return NewtonResult(v=v, converged=False, iterations=iterations, max_mismatch_pu=norm,
                                reason=f"singular Jacobian ({exc}); an island without a slack bus?")
        if line_search:
            step = _damped_step(residual, va, vm, pvpq, pq, dx, f)
            if step is None:
                return NewtonResult(v=v, converged=False, iterations=iterations, max_mismatch_pu=norm,
                                    reason=f"stalled: no step along the Newton direction down to "
                                           f"{LINE_SEARCH_MIN_STEP:g} lowers |F| (max {norm:.3e} pu)")
            v, f, mu = step
            last_step = mu * float(np.max(np.abs(dx)))
        else:
            va[pvpq] += dx[:n_pvpq]
            vm[pq] += dx[n_pvpq:]
            v = vm * np.exp(1j * va)
            f = residual(v)
            last_step = float(np.max(np.abs(dx)))
        vm = np.abs(v)
        va = np.angle(v)
        norm = float(np.max(np.abs(f))) if f.size else 0.0
        if not np.isfinite(norm):
            break
    converged = bool(np.isfinite(norm) and norm <= tol_pu)
    jacobian = None
    if keep_jacobian and converged and f.size:
        if factor is not None and last_step <= KEEP_REFINED_STEP:
            jacobian = factor.refined_at(pattern.matrix(ybus, v), v)
        else:
            try:
                factor = None
                jacobian = pattern.factorise(ybus, v)
            except RuntimeError:         # singular at the solution: the caller factorises (and fails)
                jacobian = None
    return NewtonResult(v=v, converged=converged, iterations=iterations, max_mismatch_pu=norm,
                        jacobian=jacobian)


# The largest last Newton step (rad or pu) whose LU `keep_jacobian` reuses, refined, for J at the
# solution (`JacobianFactor.refined_at`); the refinement contracts by about this factor.
KEEP_REFINED_STEP = 1e-4

# Armijo's constant and the smallest step of the damped Newton method (`line_search`).
LINE_SEARCH_ARMIJO = 1e-4
LINE_SEARCH_MIN_STEP = 1.0 / 32.0


def _damped_step(residual, va, vm, pvpq, pq, dx, f):
    """(v, F(v), mu) at x + mu dx for the first mu = 1, 1/2, ... >= LINE_SEARCH_MIN_STEP with
    |F(x + mu dx)|^2 <= (1 - 2 c mu) |F(x)|^2, or None (docs/powerflow.md, section 3b)."""
    n_pvpq = pvpq.size
    merit = float(f @ f)
    mu = 1.0
    while mu >= LINE_SEARCH_MIN_STEP:
        va_try, vm_try = va.copy(), vm.copy()
        va_try[pvpq] += mu * dx[:n_pvpq]
        vm_try[pq] += mu * dx[n_pvpq:]
        v_try = vm_try * np.exp(1j * va_try)
        f_try = residual(v_try)
        merit_try = float(f_try @ f_try)
        if np.isfinite(merit_try) and merit_try <= (1.0 - 2.0 * LINE_SEARCH_ARMIJO * mu) * merit:
            return v_try, f_try, mu
        mu *= 0.5
    return None


# ---------------------------------------------------------------------------------------------
# 4-5. The power flow, with generator outputs, flows and losses.
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class PowerFlowResult:
    """A solved power flow. Per-bus arrays follow `bus_ids`; per-generator and per-branch arrays
    the case's order (out-of-service elements carry zeros). Flows in MW/Mvar into the branch at
    its from (`_pf_`, `_qf_`) and to (`_pt_`, `_qt_`) end."""
    converged: bool
    iterations: int
    max_mismatch_pu: float
    vm_pu: np.ndarray
    va_rad: np.ndarray
    va_deg: np.ndarray
    pg_pu: np.ndarray
    qg_pu: np.ndarray
    losses_mw: float
    losses_mvar: float
    branch_pf_mw: np.ndarray
    branch_qf_mvar: np.ndarray
    branch_pt_mw: np.ndarray
    branch_qt_mvar: np.ndarray
    solve_s: float
    bus_ids: np.ndarray
    v: np.ndarray = dataclasses.field(default=None, repr=False)           # complex bus voltages, pu
    branch_loss_mw: np.ndarray = dataclasses.field(default=None, repr=False)
    branch_loss_mvar: np.ndarray = dataclasses.field(default=None, repr=False)
    q_limited_gens: np.ndarray = dataclasses.field(default=None, repr=False)  # gens held at a Q limit
    ref: np.ndarray = dataclasses.field(default=None, repr=False)         # final slack bus(es)

    def to_dict(self, grid: Grid | None = None) -> dict:
        """JSON-ready summary: totals, convergence, and the bus voltages; with the `grid` it was
        solved on, the three result tables of `result_tables` (buses with their injections,
        branches, generators) in place of the bare voltages."""
        summary = {
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "max_mismatch_pu": float(self.max_mismatch_pu),
            "losses_mw": float(self.losses_mw),
            "losses_mvar": float(self.losses_mvar),
            "solve_s": float(self.solve_s),
        }
        if grid is None:
            summary["buses"] = [{"bus": int(b), "vm_pu": float(m), "va_deg": float(a)}
                                for b, m, a in zip(self.bus_ids, self.vm_pu, self.va_deg)]
        else:
            summary.update(result_tables(grid, self))
        return summary


BUS_TYPE_NAMES = {PQ: "PQ", PV: "PV", REF: "REF", 4: "isolated"}


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def result_tables(grid: Grid, result: PowerFlowResult) -> dict:
    """The solution as three tables, one row per bus, branch and generator (pandapower's
    res_bus, res_line/res_trafo, res_gen), units in the names.

    Rows:

    - ``buses``: bus (IEEE number), type (the case's PQ/PV/REF/isolated), vm_pu, va_deg,
      p_gen_mw / q_gen_mvar (in-service generators at the bus), p_load_mw / q_load_mvar,
      p_shunt_mw / q_shunt_mvar (consumed by the bus shunt at |V|: G_s |V|^2, -B_s |V|^2); the
      power leaving the bus into its branches is p_gen - p_load - p_shunt (likewise Q).
    - ``branches``: index (0-based row of the case's branch table), from_bus, to_bus,
      in_service, transformer, p_from_mw / q_from_mvar / p_to_mw / q_to_mvar (into the branch at
      each end), loss_mw / loss_mvar (the series loss |V_f/N - V_t|^2 conj(y_s), section 4:
      p_from + p_to = loss_mw; the Q ends also carry the line charging).
    - ``generators``: index (0-based row of the case's gen table), bus, in_service, p_mw,
      q_mvar, q_min_mvar, q_max_mvar (None when unlimited: JSON has no infinity), vm_set_pu,
      at_q_limit (held at a limit by the Q-limit loop, section 5).

    Parameters
    ----------
    grid : Grid
        The grid `result` was solved on.
    result : PowerFlowResult

    Returns
    -------
    dict
        {"buses": [...], "branches": [...], "generators": [...]}, plain Python numbers.
    """
    base = grid.base_mva
    vm2 = result.vm_pu ** 2
    on = grid.gen_on
    p_gen = np.bincount(grid.gen_bus[on], weights=result.pg_pu[on] * base, minlength=grid.n_bus)
    q_gen = np.bincount(grid.gen_bus[on], weights=result.qg_pu[on] * base, minlength=grid.n_bus)
    p_shunt, q_shunt = grid.gs_pu * vm2 * base, 0.0 - grid.bs_pu * vm2 * base
    buses = [{"bus": int(grid.bus_ids[i]), "type": BUS_TYPE_NAMES.get(int(grid.bus_type[i]), "?"),
              "vm_pu": float(result.vm_pu[i]), "va_deg": float(result.va_deg[i]),
              "p_gen_mw": float(p_gen[i]), "q_gen_mvar": float(q_gen[i]),
              "p_load_mw": float(grid.pd_pu[i] * base), "q_load_mvar": float(grid.qd_pu[i] * base),
              "p_shunt_mw": float(p_shunt[i]), "q_shunt_mvar": float(q_shunt[i])}
             for i in range(grid.n_bus)]
    ids = grid.bus_ids
    branches = [{"index": k, "from_bus": int(ids[grid.from_bus[k]]), "to_bus": int(ids[grid.to_bus[k]]),
                 "in_service": bool(grid.branch_on[k]), "transformer": bool(grid.is_transformer[k]),
                 "p_from_mw": float(result.branch_pf_mw[k]), "q_from_mvar": float(result.branch_qf_mvar[k]),
                 "p_to_mw": float(result.branch_pt_mw[k]), "q_to_mvar": float(result.branch_qt_mvar[k]),
                 "loss_mw": float(result.branch_loss_mw[k]), "loss_mvar": float(result.branch_loss_mvar[k])}
                for k in range(grid.n_branch)]
    limited = set(int(g) for g in (result.q_limited_gens if result.q_limited_gens is not None else ()))
    generators = [{"index": g, "bus": int(ids[grid.gen_bus[g]]), "in_service": bool(on[g]),
                   "p_mw": float(result.pg_pu[g] * base), "q_mvar": float(result.qg_pu[g] * base),
                   "q_min_mvar": _finite_or_none(grid.qmin_pu[g] * base),
                   "q_max_mvar": _finite_or_none(grid.qmax_pu[g] * base),
                   "vm_set_pu": float(grid.vg_pu[g]), "at_q_limit": g in limited}
                  for g in range(grid.n_gen)]
    return {"buses": buses, "branches": branches, "generators": generators}


def _generator_outputs(grid: Grid, ybus: sp.csr_matrix, v: np.ndarray, ref: np.ndarray,
                       bus_type: np.ndarray, pg_pu: np.ndarray, qg_pu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MATPOWER's pfsoln.m: new (P_g, Q_g) of the generators after a solve.

    Only in-service generators at non-PQ buses (by the working `bus_type`) are updated: their Q
    is the bus injection plus its load, shared equally, then in proportion to the generators'
    Q ranges (infinite limits replaced by the proxy M of pfsoln.m); the first generator at each
    slack bus takes the active balance. Generators at PQ buses keep `qg_pu` (their Q is data, or
    a limit they were fixed at); generators out of service get Q = 0.
    """
    pg = pg_pu.copy()
    qg = np.where(grid.gen_on, qg_pu, 0.0)
    on = np.flatnonzero(grid.gen_on & (bus_type[grid.gen_bus] != PQ))
    if on.size == 0:
        return pg, qg
    gbus = grid.gen_bus[on]
    s_injected = v * np.conj(ybus @ v)            # bus injections at the solution
    n_at_bus = np.bincount(gbus, minlength=grid.n_bus)
    qg_on = (s_injected.imag[gbus] + grid.qd_pu[gbus]) / n_at_bus[gbus]   # an equal share ...
    if on.size > 1 and np.any(n_at_bus > 1):
        # ... then in proportion to the reactive ranges
        qmin = grid.qmin_pu[on].copy()
        qmax = grid.qmax_pu[on].copy()
        proxy = np.abs(qg_on) + np.where(np.isinf(qmax), 0.0, np.abs(qmax)) \
            + np.where(np.isinf(qmin), 0.0, np.abs(qmin))
        proxy = np.bincount(gbus, weights=proxy, minlength=grid.n_bus)[gbus]
        qmin = np.where(qmin == np.inf, proxy, np.where(qmin == -np.inf, -proxy, qmin))
        qmax = np.where(qmax == np.inf, proxy, np.where(qmax == -np.inf, -proxy, qmax))
        q_total = np.bincount(gbus, weights=qg_on, minlength=grid.n_bus)
        q_low = np.bincount(gbus, weights=qmin, minlength=grid.n_bus)
        q_high = np.bincount(gbus, weights=qmax, minlength=grid.n_bus)
        eps = np.finfo(float).eps
        qg_on = qmin + ((q_total - q_low) / (q_high - q_low + eps))[gbus] * (qmax - qmin)
        # buses whose generators have no Q range at all: share the excess equally
        flat = np.abs(q_low - q_high)[gbus] < 10 * eps
        if np.any(flat):
            qg_on[flat] = qmin[flat] + ((q_total - q_low) / np.maximum(n_at_bus, 1))[gbus[flat]]
    qg[on] = qg_on
    for bus in ref:
        at_ref = on[gbus == bus]
        if at_ref.size == 0:
            continue
        p_bus = s_injected[bus].real + grid.pd_pu[bus]
        pg[at_ref[0]] = p_bus - pg[at_ref[1:]].sum()
    return pg, qg


def initial_voltage(grid: Grid, vm0: np.ndarray, va0: np.ndarray, pq: np.ndarray) -> np.ndarray:
    """Start point (runpf.m): the given |V| and angle, except that buses under voltage control
    (not PQ) with an in-service generator start at its set-point |V|, which they keep.

    Parameters
    ----------
    grid : Grid
    vm0, va0 : ndarray
        |V| (pu) and angle (rad) per bus.
    pq : ndarray of int
        The PQ buses (every other bus with an in-service generator is voltage-controlled).
    """
    v0 = vm0 * np.exp(1j * va0)
    controlled = np.ones(grid.n_bus, dtype=bool)
    controlled[pq] = False
    gens = np.flatnonzero(grid.gen_on & controlled[grid.gen_bus])
    gbus = grid.gen_bus[gens]
    # numpy assignment with repeated indices keeps the last generator's set-point, like MATLAB
    v0[gbus] = grid.vg_pu[gens] * np.exp(1j * np.angle(v0[gbus]))
    return v0


def solve_power_flow(grid: Grid, *, x_pu: np.ndarray | None = None, tol_pu: float = 1e-8,
                     max_iter: int = 30, enforce_q_limits: bool = False,
                     vm0_pu: np.ndarray | None = None, va0_rad: np.ndarray | None = None,
                     admittance: Admittance | None = None,
                     raise_on_failure: bool = True) -> PowerFlowResult:
    """AC power flow of `grid` (MATPOWER 8.1's runpf.m with the Newton solver).

    Parameters
    ----------
    grid : Grid
    x_pu : ndarray, optional
        Branch series reactances replacing the case's (a TCSC in series with a line).
    tol_pu : float
        Tolerance on max |F|, pu.
    max_iter : int
        Newton steps per run.
    enforce_q_limits : bool
        PV -> PQ switching at the generators' Q limits (runpf.m, qlim = 1: every violating
        generator at once, its Q fixed at the limit, its bus turned PQ, a new slack if the
        slack's generator was limited, the next solve started from the last solution).
    vm0_pu, va0_rad : ndarray, optional
        A start point instead of the case's voltages (generator buses still start at their
        set-points, which they keep).
    admittance : Admittance, optional
        A prebuilt admittance (e.g. from `with_branch_reactance`), overriding `x_pu`.
    raise_on_failure : bool
        Raise `PowerFlowNotConverged` when Newton fails; with False, return the last iterate
        with ``converged=False``.

    Returns
    -------
    PowerFlowResult
        `iterations` counts the Newton steps of all runs.
    """
    start = time.perf_counter()
    if not (np.isfinite(tol_pu) and tol_pu > 0):
        raise SpecError("tol_pu", f"must be a positive number, got {tol_pu}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise SpecError("max_iter", f"must be a non-negative integer, got {max_iter}")
    adm = admittance if admittance is not None else build_admittance(grid, x_pu)
    vm0 = grid.vm0_pu if vm0_pu is None else _bus_vector(grid, vm0_pu, "vm0_pu")
    va0 = grid.va0_rad if va0_rad is None else _bus_vector(grid, va0_rad, "va0_rad")

    ref0 = grid.ref.copy()
    v0 = initial_voltage(grid, vm0, va0, grid.pq)
    solved = newton_with_q_limits(grid, adm.ybus, v0, tol_pu=tol_pu, max_iter=max_iter,
                                  enforce_q_limits=enforce_q_limits)
    newton, ref, limited = solved.newton, solved.ref, solved.limited
    v = newton.v
    if not newton.converged:
        result = _assemble(grid, adm, v, np.where(grid.gen_on, solved.pg_pu, 0.0), np.zeros(grid.n_gen),
                           False, solved.iterations, newton.max_mismatch_pu, start, limited, ref)
        if raise_on_failure:
            raise PowerFlowNotConverged(solved.iterations, newton.max_mismatch_pu, newton.reason,
                                        result=result)
        return result
    if limited.size and not np.array_equal(ref, ref0):
        # keep the original slack's angle (runpf.m)
        v = v * np.exp(1j * (va0[ref0[0]] - np.angle(v[ref0[0]])))
    return _assemble(grid, adm, v, np.where(grid.gen_on, solved.pg_pu, 0.0), solved.qg_pu, True,
                     solved.iterations, newton.max_mismatch_pu, start, limited, ref)


@dataclasses.dataclass(frozen=True)
class LimitedNewton:
    """Newton-Raphson with (or without) the generators' reactive limits: the last run, the
    Newton steps of all runs, the generator outputs, and the classification it ended with
    (generators held at a limit are fixed injections, their buses PQ)."""
    newton: NewtonResult
    iterations: int
    pg_pu: np.ndarray
    qg_pu: np.ndarray
    ref: np.ndarray
    pv: np.ndarray
    pq: np.ndarray
    sbus: np.ndarray
    limited: np.ndarray


def newton_with_q_limits(grid: Grid, ybus: sp.csr_matrix, v0: np.ndarray, *, tol_pu: float = 1e-8,
                         max_iter: int = 30, enforce_q_limits: bool = True,
                         keep_jacobian: bool = False, line_search: bool = False) -> LimitedNewton:
    """MATPOWER 8.1's runpf.m loop (docs/powerflow.md, section 5) from the start voltage `v0`.

    Solve; compute the generator outputs (pfsoln.m); with `enforce_q_limits`, hold every
    generator outside [Qmin, Qmax] (5e-6 MVA tolerance) at its limit as a fixed injection, turn
    its bus PQ, re-classify (a new slack if the slack lost its voltage control) and solve again
    from the last solution, until no generator violates a limit. The angle shift of a moved
    slack is the caller's (`solve_power_flow`).

    Parameters
    ----------
    grid : Grid
    ybus : sparse matrix
        The admittance to solve with (e.g. with a TCSC's reactance).
    v0 : ndarray
        Start voltages, voltage-controlled buses at their set-points (`initial_voltage`).
    tol_pu, max_iter, line_search : float, int, bool
        Per Newton run (`newton_raphson`).
    enforce_q_limits : bool
        Without it: one Newton run and the generator outputs.
    keep_jacobian : bool
        Keep a factor of J at the final solution for the final classification
        (`NewtonResult.jacobian` of the last run, `newton_raphson(..., keep_jacobian=True)`),
        for the adjoint.

    Returns
    -------
    LimitedNewton
        `newton.converged` False when a run failed.

    Raises
    ------
    PowerFlowNotConverged
        Every remaining PV/slack generator violates the same limit.
    SpecError
        Field ``enforce_q_limits``: a limited slack in a case with several slacks.
    """
    pg = grid.pg_pu.copy()
    qg = grid.qg_pu.copy()
    bus_type = grid.bus_type.copy()       # working copy: Q-limited buses turn PQ
    ref, pv, pq = grid.ref, grid.pv, grid.pq
    limited = np.zeros(0, dtype=np.int64)
    total_iterations = 0
    tol_q = Q_LIMIT_TOLERANCE_MVAR / grid.base_mva
    while True:
        sbus = make_sbus(grid, grid.gen_on, qg, grid.pd_pu, grid.qd_pu, pg)
        # every run keeps its Jacobian (the last one's is J at the final solution for the final
        # classification; the others' cost an assembly, or a factorisation when their last step
        # was long, and are dropped: which run is the last is known only after it)
        newton = newton_raphson(ybus, sbus, v0, ref, pv, pq, tol_pu=tol_pu, max_iter=max_iter,
                                line_search=line_search, keep_jacobian=keep_jacobian)
        total_iterations += newton.iterations
        v = newton.v
        if not newton.converged:
            break
        pg, qg = _generator_outputs(grid, ybus, v, ref, bus_type, pg, qg)
        if not enforce_q_limits:
            break
        over = np.flatnonzero(grid.gen_on & (qg > grid.qmax_pu + tol_q))
        under = np.flatnonzero(grid.gen_on & (qg < grid.qmin_pu - tol_q))
        if over.size == 0 and under.size == 0:
            break
        violating = np.union1d(over, under)
        remaining = np.flatnonzero(grid.gen_on & np.isin(bus_type[grid.gen_bus], (PV, REF)))
        if (np.array_equal(violating, remaining) and (over.size == 0 or under.size == 0)):
            raise PowerFlowNotConverged(total_iterations, newton.max_mismatch_pu,
                                        "every remaining PV/slack generator violates the same Q "
                                        "limit: no voltage-controlled bus is left")
        newly = np.r_[over, under]
        if ref.size > 1 and np.any(bus_type[grid.gen_bus[newly]] == REF):
            raise SpecError("enforce_q_limits", "Q limits cannot be enforced at a slack bus of a "
                                                "case with several slack buses")
        # the generator becomes a fixed injection at its limit; its bus loses voltage control
        qg[over] = grid.qmax_pu[over]
        qg[under] = grid.qmin_pu[under]
        bus_type[grid.gen_bus[newly]] = PQ
        old_ref = ref
        ref, pv, pq = bus_types(bus_type, grid.gen_bus, grid.gen_on)
        if not np.array_equal(ref, old_ref):
            bus_type[ref] = REF
            bus_type[pv] = PV
        limited = np.r_[limited, newly]
        v0 = v                            # next solve from this solution (runpf.m: V0 = V)
    return LimitedNewton(newton, total_iterations, pg, qg, np.asarray(ref), np.asarray(pv),
                         np.asarray(pq), sbus, limited)


def _bus_vector(grid: Grid, value, field: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (grid.n_bus,) or not np.all(np.isfinite(array)):
        raise SpecError(field, f"expected {grid.n_bus} finite values, got shape {array.shape}")
    return array


def _assemble(grid, adm, v, pg, qg, converged, iterations, mismatch, start, limited, ref):
    s_from, s_to, s_loss = branch_flows(adm, grid, v)
    base = grid.base_mva
    va = np.angle(v)
    return PowerFlowResult(
        converged=converged, iterations=iterations, max_mismatch_pu=float(mismatch),
        vm_pu=np.abs(v), va_rad=va, va_deg=np.rad2deg(va), pg_pu=pg, qg_pu=qg,
        losses_mw=float(s_loss.real.sum() * base), losses_mvar=float(s_loss.imag.sum() * base),
        branch_pf_mw=s_from.real * base, branch_qf_mvar=s_from.imag * base,
        branch_pt_mw=s_to.real * base, branch_qt_mvar=s_to.imag * base,
        solve_s=time.perf_counter() - start, bus_ids=grid.bus_ids, v=v,
        branch_loss_mw=s_loss.real * base, branch_loss_mvar=s_loss.imag * base,
        q_limited_gens=np.asarray(limited, dtype=np.int64), ref=np.asarray(ref),
    )


def recheck_mismatch_pu(grid: Grid, x_pu: np.ndarray, v: np.ndarray, *,
                        limited_gens: np.ndarray | None = None, qg_pu: np.ndarray | None = None) -> float:
    """The largest power-flow residual of `v`, recomputed in numpy from a freshly built Y_bus.

    Parameters
    ----------
    grid : Grid
    x_pu : ndarray
        The branch reactances the solution was found with.
    v : ndarray
        Complex bus voltages, pu.
    limited_gens, qg_pu : ndarray, optional
        For a solution with generators held at their Q limits (`PowerFlowResult.q_limited_gens`,
        `.qg_pu`): their buses are PQ with the generators' Q as given, and the residual is that of
        this classification.

    Returns
    -------
    float
        max over |Re(V conj(Y V) - S)| at PV/PQ buses and |Im(...)| at PQ buses, pu.
    """
    ybus = build_admittance(grid, x_pu).ybus
    pv, pq, sbus = grid.pv, grid.pq, make_sbus(grid)
    if limited_gens is not None and len(limited_gens):
        bus_type = grid.bus_type.copy()
        bus_type[grid.gen_bus[np.asarray(limited_gens, dtype=np.int64)]] = PQ
        _, pv, pq = bus_types(bus_type, grid.gen_bus, grid.gen_on)
        sbus = make_sbus(grid, qg_pu=qg_pu)
    mismatch = v * np.conj(ybus @ v) - sbus
    pvpq = np.r_[pv, pq].astype(np.int64)
    return float(max(np.max(np.abs(mismatch.real[pvpq])), np.max(np.abs(mismatch.imag[pq]))))
