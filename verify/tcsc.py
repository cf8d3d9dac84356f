"""Verification of a `tcsc-placement` artifact (docs/tcsc.md, section 8).

1. The power flow is solved again from the artifact alone (its spec and controller), with every
   device of `controller.devices` (one, or several placed jointly) and, when the spec asks, the
   generators' reactive limits: each firing angle is turned into X_TCSC by eq. 5 again, the
   residual recomputed in numpy from a fresh Y_bus, the losses (all devices together) compared
   with the certificate, and each device's angle checked against its neighbours in the zone
   (the others held).
2. Quasi-static closed loop: the loads are ramped from 90 % to 110 % in steps while the TCSC
   flow controller (alpha as a Newton state, eq. 6) holds the branch's active flow at the
   setpoint it had at the optimum. At every step the reachable flow range of the zone is
   computed independently (fixed-angle power flows at the zone's two ends); the controller
   must hold the setpoint exactly where it is reachable and say "unreachable" (a clear error;
   it then saturates at the zone limit nearest the setpoint) where it is not, with alpha always
   inside its zone and away from resonance. Bus voltages are held to the case's own limits
   (MATPOWER's VMIN, VMAX per bus: 0.94-1.06 pu on the IEEE cases, 0.9-1.1 pu and wider on
   PEGASE's): the TCSC must not put more buses outside them than the uncompensated grid has.
   With several devices the first one controls its branch's flow and the others stay at their
   certified angles; the ramp's power flows are without Q limits (the flow controller has none).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from synth.errors import SynthError
from synth.grid.cases import load_grid
from synth.grid.network import ISOLATED, Grid
from synth.grid.powerflow import recheck_mismatch_pu, solve_power_flow
from synth.tcsc.control import hold_branch_flow
from synth.tcsc.device import TcscZone, resonance_distance_deg, tcsc_reactance_pu
from synth.tcsc.kind import parse_spec
from verify import Check, Outcome, at_least, at_most
from verify import plots as plotting

LOAD_FACTORS = tuple(np.round(np.linspace(0.90, 1.10, 11), 4))   # +-10 % in 2 % steps
MISMATCH_BOUND_PU = 1e-8
LOSS_AGREEMENT_MW = 1e-6
FLOW_HOLD_MW = 1e-6
RESONANCE_MARGIN_DEG = 2.0
NEIGHBOUR_STEP_DEG = 0.5


@dataclasses.dataclass(frozen=True)
class RampStep:
    load_factor: float
    held: bool
    reachable: bool
    diagnosis: str          # "" when held; else what the controller said: unreachable / not converged
    alpha_deg: float
    p_from_mw: float
    p_reachable_mw: tuple[float, float]
    max_mismatch_pu: float
    vm_min_pu: float
    vm_max_pu: float
    outside_limits: int             # buses outside the case's [VMIN, VMAX]
    outside_limits_without_tcsc: int
    vm_min_without_tcsc_pu: float
    vm_max_without_tcsc_pu: float


def _scaled_grid(grid: Grid, factor: float) -> Grid:
    return dataclasses.replace(grid, pd_pu=grid.pd_pu * factor, qd_pu=grid.qd_pu * factor)


def _outside_limits(grid: Grid, vm: np.ndarray) -> int:
    """How many in-service buses have |V| outside the case's own limits (VMIN, VMAX)."""
    outside = (vm < grid.vmin_pu - 1e-12) | (vm > grid.vmax_pu + 1e-12)
    return int(np.sum(outside & (grid.bus_type != ISOLATED)))


def _voltage_limits(grid: Grid) -> tuple[tuple[float, float], str]:
    """The (VMIN, VMAX) band most in-service buses have, and the case's limits in words: that
    band alone, or with how many buses have it and the widest limits of any bus."""
    live = grid.bus_type != ISOLATED
    vmin, vmax = grid.vmin_pu[live], grid.vmax_pu[live]
    pairs, counts = np.unique(np.stack([vmin, vmax], axis=1), axis=0, return_counts=True)
    common = (float(pairs[np.argmax(counts)][0]), float(pairs[np.argmax(counts)][1]))
    if pairs.shape[0] == 1:
        return common, f"{common[0]:g}-{common[1]:g} pu"
    return common, (f"{common[0]:g}-{common[1]:g} pu at {counts.max()} of {vmin.size} buses, "
                    f"{vmin.min():g}-{vmax.max():g} pu at the widest")


def _with_tcsc(grid: Grid, k: int, x_tcsc_pu: float, x_pu: np.ndarray | None = None) -> np.ndarray:
    x = (grid.x_pu if x_pu is None else x_pu).copy()
    x[k] += x_tcsc_pu
    return x


def load_ramp(grid: Grid, k: int, zone: TcscZone, x_l_pu: float, x_c_pu: float,
              p_setpoint_mw: float, alpha_start_deg: float, x_others_pu: np.ndarray | None = None,
              progress=None) -> list[RampStep]:
    """The flow controller over LOAD_FACTORS, each step warm-started from the previous one;
    `x_others_pu` holds the branch reactances with the other devices in series (default: the
    case's)."""
    x_fixed = grid.x_pu.copy() if x_others_pu is None else x_others_pu
    steps = []
    alpha_prev, v_prev = alpha_start_deg, None
    for factor in LOAD_FACTORS:
        g = _scaled_grid(grid, float(factor))
        ends = []
        for alpha_end in (zone.alpha_min_deg, zone.alpha_max_deg):
            result = solve_power_flow(g, x_pu=_with_tcsc(g, k, tcsc_reactance_pu(alpha_end, x_l_pu, x_c_pu), x_fixed),
                                         tol_pu=1e-10, raise_on_failure=False)
            ends.append((result.branch_pf_mw[k] if result.converged else math.nan, alpha_end, result))
        p_ends = sorted(e[0] for e in ends)
        reachable = bool(all(math.isfinite(p) for p in p_ends)
                         and p_ends[0] - FLOW_HOLD_MW <= p_setpoint_mw <= p_ends[1] + FLOW_HOLD_MW)
        try:
            control = hold_branch_flow(g, k, p_setpoint_mw, zone, x_l_pu, x_c_pu, x_pu=x_fixed,
                                            v0=v_prev, alpha0_deg=alpha_prev)
            held, alpha, p_from, diagnosis = True, control.alpha_deg, control.p_from_mw, ""
            mismatch = recheck_mismatch_pu(g, _with_tcsc(g, k, control.x_tcsc_pu, x_fixed), control.v)
            v = control.v
        except SynthError as exc:
            # saturated: the controller sits at the zone end nearest the setpoint
            held = False
            diagnosis = "unreachable" if getattr(exc, "unreachable", False) else "not converged"
            p_end, alpha, result = min(ends, key=lambda e: abs(e[0] - p_setpoint_mw) if math.isfinite(e[0]) else math.inf)
            p_from = p_end
            v = result.v
            mismatch = recheck_mismatch_pu(g, _with_tcsc(g, k, tcsc_reactance_pu(alpha, x_l_pu, x_c_pu), x_fixed), v)
        plain = solve_power_flow(g, tol_pu=1e-10, raise_on_failure=False)
        vm = np.abs(v)
        steps.append(RampStep(float(factor), held, reachable, diagnosis, float(alpha), float(p_from),
                              (float(p_ends[0]), float(p_ends[1])), float(mismatch), float(vm.min()),
                              float(vm.max()), _outside_limits(g, vm), _outside_limits(g, plain.vm_pu),
                              float(plain.vm_pu.min()), float(plain.vm_pu.max())))
        alpha_prev, v_prev = alpha, v
        if progress is not None:
            progress("load ramp", len(steps), len(LOAD_FACTORS))
    return steps


def _devices(controller: dict) -> list[dict]:
    return controller.get("devices") or [controller]


def _solved(grid: Grid, spec, x_pu: np.ndarray):
    """Power flow (Q limits as the spec says) and its residual recomputed from a fresh Y_bus."""
    result = solve_power_flow(grid, x_pu=x_pu, tol_pu=1e-10, enforce_q_limits=spec.q_limits,
                              raise_on_failure=False)
    if not result.converged:
        return result, math.inf
    return result, recheck_mismatch_pu(grid, x_pu, result.v, limited_gens=result.q_limited_gens,
                                       qg_pu=result.qg_pu)


def verify(artifact, scenario: dict, plots_dir: Path | None, progress=None) -> Outcome:
    spec = parse_spec(artifact.spec)
    controller, certificate = artifact.controller, artifact.certificate
    grid = load_grid(spec.case, spec.case_sha256)
    devices = _devices(controller)
    checks: list[Check] = []
    differing = sorted(name for name, value in devices[0].items() if controller.get(name) != value)
    checks.append(Check("controller fields equal its first device's", differing, [], not differing))
    x_all = grid.x_pu.copy()
    for i, device in enumerate(devices):
        label = "" if len(devices) == 1 else f" (device {i}, {device['from_bus']}-{device['to_bus']})"
        k = int(device["branch_index"])
        zone_i = spec.zone(device["zone"])
        names_match = (int(grid.bus_ids[grid.from_bus[k]]), int(grid.bus_ids[grid.to_bus[k]])) == (
            int(device["from_bus"]), int(device["to_bus"]))
        checks.append(Check(f"branch index names the branch from_bus-to_bus{label}",
                            f"{device['from_bus']}-{device['to_bus']}", f"branch {k}", bool(names_match)))
        alpha_i = float(device["alpha_deg"])
        x_i = tcsc_reactance_pu(alpha_i, spec.x_l_pu, spec.x_c_pu)
        checks.append(at_most(f"|X_TCSC(alpha) by eq. 5 - x_tcsc_pu|{label} (pu)",
                              abs(x_i - float(device["x_tcsc_pu"])), 1e-9))
        checks.append(Check(f"alpha inside its zone{label} (deg)", alpha_i,
                            [zone_i.alpha_min_deg, zone_i.alpha_max_deg],
                            bool(zone_i.alpha_min_deg <= alpha_i <= zone_i.alpha_max_deg)))
        x_all[k] += x_i
    first = devices[0]
    zone = spec.zone(first["zone"])
    k = int(first["branch_index"])
    alpha = float(first["alpha_deg"])
    x_tcsc = tcsc_reactance_pu(alpha, spec.x_l_pu, spec.x_c_pu)
    x_others = x_all.copy()
    x_others[k] -= x_tcsc

    # 1. the power flow again, from the case's own start point, with every device
    solved, mismatch = _solved(grid, spec, x_all)
    together = "" if len(devices) == 1 else f" with all {len(devices)} devices"
    checks.append(at_most(f"power-flow mismatch{together}, recomputed (pu)", mismatch, MISMATCH_BOUND_PU))
    checks.append(at_most(f"|losses{together} - certified losses_mw| (MW)",
                          abs(solved.losses_mw - float(certificate["losses_mw"])), LOSS_AGREEMENT_MW))
    checks.append(at_most(f"|reactive losses{together} - certified losses_mvar| (Mvar)",
                          abs(solved.losses_mvar - float(certificate["losses_mvar"])), LOSS_AGREEMENT_MW))
    base = solve_power_flow(grid, tol_pu=1e-10, enforce_q_limits=spec.q_limits)
    checks.append(at_most("|base losses - certified base_losses_mw| (MW)",
                          abs(base.losses_mw - float(certificate["base_losses_mw"])), LOSS_AGREEMENT_MW))
    checks.append(at_least("loss reduction of the placement (MW)", base.losses_mw - solved.losses_mw, 0.0))
    for i, device in enumerate(devices):
        label = "" if len(devices) == 1 else f" of device {i} ({device['from_bus']}-{device['to_bus']}, others held)"
        k_i, zone_i, alpha_i = int(device["branch_index"]), spec.zone(device["zone"]), float(device["alpha_deg"])
        x_i = tcsc_reactance_pu(alpha_i, spec.x_l_pu, spec.x_c_pu)
        neighbours = [a for a in (alpha_i - NEIGHBOUR_STEP_DEG, alpha_i + NEIGHBOUR_STEP_DEG)
                      if zone_i.alpha_min_deg <= a <= zone_i.alpha_max_deg]
        neighbour_losses = []
        for a in neighbours:
            x_n = x_all.copy()
            x_n[k_i] += tcsc_reactance_pu(a, spec.x_l_pu, spec.x_c_pu) - x_i
            neighbour_losses.append(_solved(grid, spec, x_n)[0].losses_mw)
        checks.append(at_least(f"losses at alpha +- {NEIGHBOUR_STEP_DEG} deg in the zone{label} minus losses at "
                               f"alpha (MW)", min(neighbour_losses) - solved.losses_mw, -1e-9))

    # 2. the flow controller of the first device over the load ramp (without Q limits)
    p_setpoint = float(first["p_setpoint_mw"])
    checks.append(at_most("|setpoint - flow at the optimum| (MW)", abs(solved.branch_pf_mw[k] - p_setpoint), 1e-6))
    if spec.q_limits:
        # the setpoint was certified with Q limits; the ramp's flows have none: start from the
        # flow of the same devices without them
        p_setpoint = float(solve_power_flow(grid, x_pu=x_all, tol_pu=1e-10).branch_pf_mw[k])
    steps = load_ramp(grid, k, zone, spec.x_l_pu, spec.x_c_pu, p_setpoint, alpha, x_others, progress)
    outside_zone = max(max(zone.alpha_min_deg - s.alpha_deg, s.alpha_deg - zone.alpha_max_deg, 0.0) for s in steps)
    checks.append(at_most("alpha outside its zone over the load ramp (deg)", outside_zone, 0.0))
    resonance = min(resonance_distance_deg(s.alpha_deg, s.alpha_deg, spec.x_l_pu, spec.x_c_pu) for s in steps)
    # +inf when eq. 5 has no resonance at all (the paper's X_L > X_C): at_least wants finite values
    checks.append(Check("distance of alpha from resonance over the ramp (deg)", resonance, RESONANCE_MARGIN_DEG,
                        bool(resonance >= RESONANCE_MARGIN_DEG)))
    held = [s for s in steps if s.held]
    flow_error = max((abs(s.p_from_mw - p_setpoint) for s in held), default=0.0)
    checks.append(at_most(f"flow error at the {len(held)} of {len(steps)} ramp steps where the setpoint is held (MW)",
                          flow_error, FLOW_HOLD_MW))
    held_at = [s.load_factor for s in steps if s.held]
    reachable_at = [s.load_factor for s in steps if s.reachable]
    checks.append(Check("ramp steps held by the controller = steps reachable in the zone (load factors)",
                        held_at, reachable_at, held_at == reachable_at and len(held_at) >= 1))
    diagnoses = sorted({s.diagnosis for s in steps if not s.held})
    checks.append(Check("the controller names every step it cannot hold as unreachable (not a divergence)",
                        diagnoses, ["unreachable"] if len(held) < len(steps) else [],
                        diagnoses in (["unreachable"], [])))
    checks.append(at_most("power-flow mismatch over the ramp, recomputed (pu)",
                          max(s.max_mismatch_pu for s in steps), MISMATCH_BOUND_PU))
    low = min(s.vm_min_pu for s in steps)
    high = max(s.vm_max_pu for s in steps)
    worse = max(s.outside_limits - s.outside_limits_without_tcsc for s in steps)
    checks.append(at_most(f"buses outside the case's voltage limits ({_voltage_limits(grid)[1]}) with the TCSC "
                          f"minus without (worst step; |V| with TCSC in [{low:.4f}, {high:.4f}] pu)", worse, 0))
    plots = []
    if plots_dir is not None:
        plots.append(_plot(plots_dir, artifact, controller, zone, p_setpoint, steps, grid))
    return Outcome(checks, plots)


def _plot(plots_dir: Path, artifact, controller: dict, zone, p_setpoint: float, steps: list[RampStep],
          grid: Grid) -> Path:
    """Three panels over the load ramp (load in % of the case on the x axis): the firing angle in
    its zone, the controlled branch's flow against its setpoint and the zone's reachable band, and
    the extreme bus voltages with and without the TCSC against the case's voltage limits (the
    band of most buses)."""
    lam = [100 * s.load_factor for s in steps]
    branch = f"{controller['from_bus']}-{controller['to_bus']}"
    fig, axes = plotting.figure(3, size=(7.5, 8.5), sharex=True)
    ax = axes[0]
    ax.plot(lam, [s.alpha_deg for s in steps], "o-", label=f"firing angle alpha on {branch} (deg)")
    ax.axhspan(zone.alpha_min_deg, zone.alpha_max_deg, color="tab:green", alpha=0.1,
               label=f"{zone.name} zone [{zone.alpha_min_deg:g}, {zone.alpha_max_deg:g}] deg")
    ax.set_ylabel("firing angle alpha (deg)")
    ax.set_title("TCSC firing angle")
    ax.legend(loc="best", fontsize=8)
    ax = axes[1]
    ax.fill_between(lam, [s.p_reachable_mw[0] for s in steps], [s.p_reachable_mw[1] for s in steps],
                    color="tab:orange", alpha=0.3, label="reachable in the zone (MW)")
    ax.plot(lam, [s.p_from_mw for s in steps], "o-", label=f"from-end flow P {branch} (MW)")
    ax.axhline(p_setpoint, color="k", ls="--", label=f"setpoint {p_setpoint:.3f} MW")
    ax.set_ylabel(f"active flow P {branch} (MW)")
    ax.set_title("flow control")
    ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    ax.plot(lam, [s.vm_min_pu for s in steps], "o-", color="tab:blue", label="min |V| with TCSC (pu)")
    ax.plot(lam, [s.vm_max_pu for s in steps], "o-", color="tab:red", label="max |V| with TCSC (pu)")
    ax.plot(lam, [s.vm_min_without_tcsc_pu for s in steps], "x:", color="tab:blue", label="min |V| without (pu)")
    ax.plot(lam, [s.vm_max_without_tcsc_pu for s in steps], "x:", color="tab:red", label="max |V| without (pu)")
    band, words = _voltage_limits(grid)
    for i, bound in enumerate(band):
        ax.axhline(bound, color="grey", ls="--", label=f"voltage limits {words}" if i == 0 else None)
    ax.set_ylabel("bus voltage |V| (pu)")
    ax.set_xlabel("load (% of the case's P and Q)")
    ax.set_title("voltage extremes")
    ax.legend(loc="best", fontsize=7, ncol=2)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    devices = controller.get("devices") or [controller]
    others = "" if len(devices) == 1 else (" (other devices held: " + ", ".join(
        f"{d['from_bus']}-{d['to_bus']} at {d['alpha_deg']:.2f} deg" for d in devices[1:]) + ")")
    fig.suptitle(f"{artifact.problem}: TCSC flow control over a +-10 % load ramp{others}", fontsize=9)
    return plotting.save(fig, plots_dir, artifact, "tcsc-ramp")
