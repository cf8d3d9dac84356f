"""Several TCSCs at once: greedy placement, joint re-optimisation, relocation moves.

docs/tcsc.md, section 6. `place_devices` places n devices one by one: each step the best branch
given those already placed (the single-device NLP of `synth.tcsc.placement` with the placed
reactances in the base), then every placed reactance re-optimised jointly (`joint_optimum`);
then relocation moves of each device to one of the ten best single-device branches whenever
that lowers the losses, each followed by the joint re-optimisation again.

The joint re-optimisation minimises the losses over the box of the placed devices'
reactances, scaled to u in [0, 1]^n, with the adjoint gradient of `synth.grid.sensitivity`:
by the trust-region sequential QP of `synth.numerics.box_sqp` (the default, "sqp-osqp"; should
its QPs fail, L-BFGS-B continues from its point) or by scipy's L-BFGS-B ("l-bfgs-b").
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.optimize import minimize

from synth.errors import SynthError
from synth.grid.admittance import build_admittance
from synth.grid.sensitivity import loss_sensitivity
from synth.numerics import box_sqp
from synth.tcsc.device import TcscZone, firing_angle_deg
from synth.tcsc.placement import BranchPlacement, PlacementContext, place_on_branch, solve_compensated


@dataclasses.dataclass(frozen=True)
class MultiDevicePlacement:
    zone: str
    branches: tuple[int, ...]
    from_bus: tuple[int, ...]
    to_bus: tuple[int, ...]
    alpha_deg: tuple[float, ...]
    x_tcsc_pu: tuple[float, ...]
    losses_mw: float
    greedy_losses_mw: tuple[float, ...]   # after each device added greedily
    relocations: int
    joint: tuple["JointOptimum", ...] = ()  # every joint re-optimisation, in order

    def joint_summary(self) -> dict:
        """The joint re-optimisations in the certificate: method, totals and each call's count."""
        calls = self.joint
        return {"method": calls[0].method if calls else JOINT_METHODS[0], "calls": len(calls),
                "iterations": sum(c.iterations for c in calls),
                "power_flows": sum(c.power_flows for c in calls),
                "rejected_steps": sum(c.rejected_steps for c in calls),
                "qp_failures": sum(c.qp_failures for c in calls),
                "fallbacks": sum(c.fallback for c in calls),
                "solve_s": sum(c.solve_s for c in calls),
                "per_call": [{"devices": c.x_tcsc_pu.size, "iterations": c.iterations,
                              "power_flows": c.power_flows, "stop": c.stop} for c in calls]}

    def to_dict(self) -> dict:
        return {"zone": self.zone, "devices": [
            {"from_bus": f, "to_bus": t, "alpha_deg": a, "x_tcsc_pu": x}
            for f, t, a, x in zip(self.from_bus, self.to_bus, self.alpha_deg, self.x_tcsc_pu)],
            "losses_mw": self.losses_mw, "greedy_losses_mw": list(self.greedy_losses_mw),
            "relocations": self.relocations, "joint_optimiser": self.joint_summary()}


# The joint optimisers of place_devices; the first is the default (docs/tcsc.md, section 6).
JOINT_METHODS = ("sqp-osqp", "l-bfgs-b")


def _check_method(method: str) -> None:
    if method not in JOINT_METHODS:
        raise ValueError(f"method must be one of {JOINT_METHODS}, got {method!r}")


@dataclasses.dataclass(frozen=True)
class JointOptimum:
    """One joint re-optimisation of the placed devices' reactances: the point, its losses and
    voltages, and what it cost. `iterations` counts the SQP's QP subproblems (accepted and
    rejected steps) or L-BFGS-B's iterations; `power_flows` every power flow + adjoint solved
    (finite-difference Hessian columns included)."""
    x_tcsc_pu: np.ndarray
    losses_mw: float
    v: np.ndarray
    method: str
    iterations: int
    power_flows: int
    rejected_steps: int = 0
    qp_failures: int = 0
    stop: str = ""
    fallback: bool = False
    solve_s: float = 0.0


def joint_optimum(context: PlacementContext, branches: list[int], zone: TcscZone,
                  x0: list[float], method: str = JOINT_METHODS[0]) -> JointOptimum:
    """min over X in the zone's box of L(X_1..X_n), every placed device's reactance at once.

    In the scaled variables u = (X - X_lo) / (X_hi - X_lo) in [0, 1]^n, f(u) = L from a power
    flow warm-started at the previous one, and g = dL/du = width * dL/dx_k of the placed
    branches from one adjoint solve (with the Jacobian Newton factorised at the solution).

    Parameters
    ----------
    context : PlacementContext
        Its `x_base_pu` holds no placed device; its `v_base` is the warm start.
    branches : list of int
        The placed devices' branches.
    zone : TcscZone
    x0 : list of float
        Start reactances, pu (clipped into the zone's range).
    method : str
        "sqp-osqp": `synth.numerics.box_sqp`; should its QPs fail so that it stops without the
        step it needed ("QP failed"), L-BFGS-B continues from its point (`fallback`).
        "l-bfgs-b": scipy's L-BFGS-B in the box (ftol 1e-13, gtol 1e-9).

    Returns
    -------
    JointOptimum
    """
    _check_method(method)
    start = time.perf_counter()
    grid = context.grid
    x_lo, x_hi = zone.reactance_range_pu(context.x_l_pu, context.x_c_pu)
    width = x_hi - x_lo
    idx = np.asarray(branches, dtype=np.int64)
    state = {"v": context.v_base, "count": 0}
    voltages: dict[bytes, np.ndarray] = {}

    def losses_and_gradient(u):
        u = np.asarray(u, dtype=float)
        x = context.x_base_pu.copy()
        x[idx] += x_lo + width * u
        adm = build_admittance(grid, x)
        state["count"] += 1
        newton = solve_compensated(context, adm, state["v"])
        if not newton.converged:
            raise SynthError("power flow does not converge during the joint re-optimisation")
        state["v"] = voltages[u.tobytes()] = newton.v
        s = loss_sensitivity(grid, adm, newton.v, newton.jacobian, positions=newton.positions)
        return s.losses_mw, s.dloss_dx_mw_per_pu[idx] * width

    def at(u, losses):
        """(X, losses, voltages) of a point the optimiser returned."""
        u = np.asarray(u, dtype=float)
        if u.tobytes() not in voltages:
            losses = losses_and_gradient(u)[0]
        return x_lo + width * u, float(losses), voltages[u.tobytes()]

    def lbfgsb(u_start):
        return minimize(losses_and_gradient, u_start, jac=True, method="L-BFGS-B",
                        bounds=[(0.0, 1.0)] * idx.size, options={"ftol": 1e-13, "gtol": 1e-9})

    u0 = np.clip((np.asarray(x0, dtype=float) - x_lo) / width, 0.0, 1.0)
    if method == "l-bfgs-b":
        result = lbfgsb(u0)
        return JointOptimum(*at(result.x, result.fun), method, int(result.nit), state["count"],
                            stop=str(result.message), solve_s=time.perf_counter() - start)
    sqp = box_sqp(losses_and_gradient, u0)
    point, iterations, fallback = at(sqp.u, sqp.f), sqp.iterations, sqp.stop == "QP failed"
    if fallback:
        result = lbfgsb(sqp.u)
        iterations += int(result.nit)
        if result.fun < point[1]:
            point = at(result.x, result.fun)
    return JointOptimum(*point, method, iterations, state["count"], sqp.rejected_steps,
                        sqp.qp_failures, sqp.stop, fallback, time.perf_counter() - start)


def place_devices(context: PlacementContext, candidates: list[int], zone: TcscZone,
                  n_devices: int, single: list[BranchPlacement], *,
                  method: str = JOINT_METHODS[0]) -> MultiDevicePlacement:
    """Greedy placement of n devices, then relocation moves (module docstring).

    Parameters
    ----------
    context : PlacementContext
        The base case (no device placed).
    candidates : list of int
        Branch indices a device may go on.
    zone : TcscZone
        The zone every device uses.
    n_devices : int
    single : list of BranchPlacement
        The single-device placements; the ten best of `zone` are the relocation targets.
    method : str
        The joint optimiser, one of `JOINT_METHODS`.

    Returns
    -------
    MultiDevicePlacement
    """
    _check_method(method)
    grid = context.grid
    placed: list[int] = []
    settings: list[float] = []
    greedy_losses = []
    v = context.v_base
    losses = math.inf
    joint: list[JointOptimum] = []

    def reoptimise():
        optimum = joint_optimum(context, placed, zone, settings, method)
        joint.append(optimum)
        return list(optimum.x_tcsc_pu), optimum.losses_mw, optimum.v

    def with_devices(branches, xs, v_start):
        x = context.x_base_pu.copy()
        for k, xk in zip(branches, xs):
            x[k] += xk
        return dataclasses.replace(context, x_base_pu=x, v_base=v_start)

    for _ in range(n_devices):
        ctx = with_devices(placed, settings, v)
        trials = [place_on_branch(ctx, k, zone) for k in candidates if k not in placed]
        trials = [r for r in trials if r.solved]
        if not trials:
            break
        best = min(trials, key=lambda r: r.losses_mw)
        placed.append(best.branch)
        settings.append(best.x_tcsc_pu)
        settings, losses, v = reoptimise()
        greedy_losses.append(losses)
    shortlist = [r.branch for r in sorted((r for r in single if r.solved and r.zone == zone.name),
                                          key=lambda r: r.losses_mw)[:10]]
    relocations = 0
    improved = True
    while improved and relocations < 3 * n_devices:
        improved = False
        for i in range(len(placed)):
            others = [k for j, k in enumerate(placed) if j != i]
            other_x = [x for j, x in enumerate(settings) if j != i]
            ctx = with_devices(others, other_x, v)
            for k in shortlist:
                if k in placed:
                    continue
                trial = place_on_branch(ctx, k, zone)
                if trial.solved and trial.losses_mw < losses - 1e-9:
                    placed[i], settings[i] = k, trial.x_tcsc_pu
                    settings, losses, v = reoptimise()
                    relocations += 1
                    improved = True
                    break
    alphas = [firing_angle_deg(float(np.clip(x, *zone.reactance_range_pu(context.x_l_pu, context.x_c_pu))),
                               zone.alpha_min_deg, zone.alpha_max_deg, context.x_l_pu, context.x_c_pu)
              for x in settings]
    return MultiDevicePlacement(
        zone.name, tuple(placed), tuple(int(grid.bus_ids[grid.from_bus[k]]) for k in placed),
        tuple(int(grid.bus_ids[grid.to_bus[k]]) for k in placed), tuple(alphas),
        tuple(float(x) for x in settings), float(losses), tuple(greedy_losses), relocations, tuple(joint))
