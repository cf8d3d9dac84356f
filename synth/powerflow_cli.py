"""`synth powerflow CASE_OR_FILE [--tcsc FROM-TO@ALPHA_DEG] [--q-limits] [--json] [--summary]`.

Runs the AC power flow of `synth.grid.powerflow` on a shipped MATPOWER case ("case57",
`synth.grid.cases`) or any MATPOWER version-2 file. `--tcsc 52-53@148` inserts a TCSC at firing
angle 148 deg in series with the branch joining IEEE buses 52 and 53 (either orientation): the
branch's series reactance becomes x + X_TCSC(alpha) (`synth.tcsc.device.tcsc_reactance_pu`,
eq. 5 of Lakdja, "Transit power control using thyristor controlled series capacitors (TCSC)";
X_L and X_C default to that module's 0.3 and 0.1 pu). Registered into `synth` by synth/cli.py
(INTERNAL_COMMAND_MODULES).

The output is a summary and three tables, one row per bus, branch and generator
(`synth.grid.powerflow.result_tables`: voltages and injections, branch flows at both ends with
the series losses, generator P and Q with their limits); `--summary` prints the summary only.
With --json the output is one JSON object: losses_mw, losses_mvar, iterations,
max_mismatch_pu, solve_s, converged, case, source, tcsc and the tables `buses`, `branches`,
`generators`.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re

import numpy as np

from synth.errors import SpecError

_TCSC_PATTERN = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*(?:/\s*(\d+)\s*)?@\s*(\S+)\s*$")


@dataclasses.dataclass(frozen=True)
class TcscInsertion:
    """A TCSC at a fixed firing angle in series with the branch between two IEEE buses
    (`circuit`: which of several parallel branches, 1 = the first in file order)."""
    from_bus: int
    to_bus: int
    alpha_deg: float
    circuit: int = 1


def parse_tcsc(text: str) -> TcscInsertion:
    """The `--tcsc` option: '52-53@148' -> TcscInsertion(52, 53, 148.0).

    '4-18/2@148' puts the device on the second of the parallel branches 4-18.

    Raises
    ------
    SpecError
        Field ``tcsc``: not FROM-TO@ALPHA or FROM-TO/CIRCUIT@ALPHA, alpha not a finite number or
        outside [90, 180] deg, circuit below 1.
    """
    match = _TCSC_PATTERN.match(text or "")
    if match is None:
        raise SpecError("tcsc", f"expected FROM-TO@ALPHA_DEG or FROM-TO/CIRCUIT@ALPHA_DEG (IEEE "
                                f"bus numbers, firing angle in degrees), e.g. 52-53@148; got {text!r}")
    try:
        alpha_deg = float(match.group(4))
    except ValueError:
        raise SpecError("tcsc", f"firing angle {match.group(4)!r} is not a number") from None
    if not math.isfinite(alpha_deg):
        raise SpecError("tcsc", f"firing angle must be finite, got {match.group(4)!r}")
    if not 90.0 <= alpha_deg <= 180.0:
        raise SpecError("tcsc", f"firing angle {alpha_deg:g} deg in {text!r} is outside [90, 180] deg, "
                                f"where the thyristors conduct symmetrically (eq. 3)")
    circuit = int(match.group(3)) if match.group(3) else 1
    if circuit < 1:
        raise SpecError("tcsc", f"circuit numbers start at 1, got {circuit}")
    return TcscInsertion(int(match.group(1)), int(match.group(2)), alpha_deg, circuit)


def series_reactances_with_tcsc(grid, insertions: list[TcscInsertion], x_l_pu: float,
                                x_c_pu: float) -> tuple[np.ndarray, list[dict]]:
    """The branch reactances with each TCSC added in series, and a description of each.

    Parameters
    ----------
    grid : Grid
    insertions : list of TcscInsertion
    x_l_pu, x_c_pu : float
        The TCSC's reactances (eq. 5).

    Returns
    -------
    tuple
        (x_pu per branch, [{from_bus, to_bus, branch_index, circuit, parallel_branches,
        alpha_deg, x_tcsc_pu, x_branch_pu, x_total_pu}]).

    Raises
    ------
    SpecError
        Field ``tcsc``: no such bus or branch, an angle within
        `synth.tcsc.device.RESONANCE_TOLERANCE_DEG` of a resonance, zero series impedance.
    """
    # lazily: only the --tcsc path needs the device model
    from synth.tcsc.device import firing_angle_problem, tcsc_reactance_pu

    x_pu = grid.x_pu.copy()
    described = []
    for insertion in insertions:
        try:
            parallel = grid.parallel_branches(insertion.from_bus, insertion.to_bus, insertion.circuit)
        except SpecError as exc:
            raise SpecError("tcsc", exc.reason) from None
        k = int(parallel[insertion.circuit - 1])
        problem = firing_angle_problem(insertion.alpha_deg, x_l_pu, x_c_pu)
        if problem is not None:
            raise SpecError("tcsc", f"{insertion.from_bus}-{insertion.to_bus}: {problem}")
        x_tcsc_pu = float(tcsc_reactance_pu(insertion.alpha_deg, x_l_pu, x_c_pu))
        x_pu[k] += x_tcsc_pu
        if x_pu[k] == 0 and grid.r_pu[k] == 0:
            raise SpecError("tcsc", f"branch {insertion.from_bus}-{insertion.to_bus} would have "
                                    f"zero series impedance")
        described.append({"from_bus": int(grid.bus_ids[grid.from_bus[k]]),
                          "to_bus": int(grid.bus_ids[grid.to_bus[k]]),
                          "branch_index": int(k), "circuit": insertion.circuit,
                          "parallel_branches": int(parallel.size), "alpha_deg": insertion.alpha_deg,
                          "x_tcsc_pu": x_tcsc_pu, "x_branch_pu": float(grid.x_pu[k]),
                          "x_total_pu": float(x_pu[k])})
    return x_pu, described


def power_flow_report(case_or_file: str, *, tcsc: list[str] | None = None,
                      q_limits: bool = False, tol_pu: float = 1e-8, max_iter: int = 30,
                      flat_start: bool = False, x_l_pu: float | None = None,
                      x_c_pu: float | None = None) -> dict:
    """Load, convert, solve: the JSON-ready report of `synth powerflow`.

    Parameters
    ----------
    case_or_file : str
        A shipped case name or a path to a MATPOWER version-2 file.
    tcsc : list of str, optional
        `--tcsc` texts (`parse_tcsc`).
    q_limits, tol_pu, max_iter, flat_start :
        As `solve_power_flow` (`flat_start`: |V| = 1, angle 0).
    x_l_pu, x_c_pu : float, optional
        TCSC reactances (default `synth.tcsc.device`'s).

    Returns
    -------
    dict
        `PowerFlowResult.to_dict(grid)` (the summary and the bus, branch and generator tables of
        `synth.grid.powerflow.result_tables`) plus case, source, tcsc and, with `q_limits`,
        q_limited_generators (1-based).
    """
    from synth.grid.cases import load_case
    from synth.grid.network import grid_from_case
    from synth.grid.powerflow import solve_power_flow

    case = load_case(case_or_file)
    grid = grid_from_case(case)
    insertions = [parse_tcsc(text) for text in (tcsc or [])]
    x_pu, described = None, []
    if insertions:
        from synth.tcsc.device import DEFAULT_X_C_PU, DEFAULT_X_L_PU
        x_l = DEFAULT_X_L_PU if x_l_pu is None else x_l_pu
        x_c = DEFAULT_X_C_PU if x_c_pu is None else x_c_pu
        x_pu, described = series_reactances_with_tcsc(grid, insertions, x_l, x_c)
    start = {}
    if flat_start:
        start = {"vm0_pu": np.ones(grid.n_bus), "va0_rad": np.zeros(grid.n_bus)}
    result = solve_power_flow(grid, x_pu=x_pu, tol_pu=tol_pu, max_iter=max_iter,
                              enforce_q_limits=q_limits, **start)
    report = {"case": case.name, "source": case.source}
    report.update(result.to_dict(grid))
    report["tcsc"] = described
    if q_limits:
        report["q_limited_generators"] = [int(g) + 1 for g in result.q_limited_gens]
    return report


def cmd_powerflow(args: argparse.Namespace) -> int:
    report = power_flow_report(args.case, tcsc=args.tcsc, q_limits=args.q_limits,
                               tol_pu=args.tol, max_iter=args.max_iter,
                               flat_start=args.flat_start, x_l_pu=args.x_l_pu, x_c_pu=args.x_c_pu)
    if args.json:
        print(json.dumps(report, indent=2, allow_nan=False))
    else:
        print(format_report(report))
        if not args.summary:
            print(format_tables(report))
    return 0


def format_report(report: dict) -> str:
    lines = [f"{report['case']}: converged in {report['iterations']} iterations, largest mismatch "
             f"{report['max_mismatch_pu']:.2e} pu, {report['solve_s'] * 1e3:.2f} ms",
             f"losses {report['losses_mw']:.4f} MW, {report['losses_mvar']:.4f} Mvar"]
    for device in report["tcsc"]:
        lines.append(f"TCSC on {device['from_bus']}-{device['to_bus']} at {device['alpha_deg']:g} deg: "
                     f"X_TCSC = {device['x_tcsc_pu']:+.5f} pu, branch x {device['x_branch_pu']:.5f} "
                     f"-> {device['x_total_pu']:.5f} pu")
    if report.get("q_limited_generators"):
        lines.append("generators held at a Q limit: "
                     + ", ".join(str(g) for g in report["q_limited_generators"]))
    buses = report["buses"]
    low = min(buses, key=lambda b: b["vm_pu"])
    high = max(buses, key=lambda b: b["vm_pu"])
    lines.append(f"|V| from {low['vm_pu']:.4f} pu (bus {low['bus']}) to {high['vm_pu']:.4f} pu "
                 f"(bus {high['bus']}); generation {sum(g['p_mw'] for g in report['generators'] if g['in_service']):.4f} MW, "
                 f"{sum(g['q_mvar'] for g in report['generators'] if g['in_service']):.4f} Mvar")
    return "\n".join(lines)


def _number(value, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:>{width}.{digits}f}"


def format_tables(report: dict) -> str:
    """The bus, branch and generator tables of a report as text, one row per element."""
    lines = ["", "buses", f"{'bus':>6} {'type':>4} {'vm_pu':>8} {'va_deg':>9} {'p_gen_mw':>10} {'q_gen_mvar':>10} "
             f"{'p_load_mw':>10} {'q_load_mvar':>11} {'p_shunt_mw':>10} {'q_shunt_mvar':>12}"]
    for b in report["buses"]:
        lines.append(f"{b['bus']:>6} {b['type']:>4} {b['vm_pu']:>8.5f} {b['va_deg']:>9.4f} {b['p_gen_mw']:>10.4f} "
                     f"{b['q_gen_mvar']:>10.4f} {b['p_load_mw']:>10.4f} {b['q_load_mvar']:>11.4f} "
                     f"{b['p_shunt_mw']:>10.4f} {b['q_shunt_mvar']:>12.4f}")
    lines += ["", "branches (flows into the branch at each end; series losses)",
              f"{'index':>6} {'from':>6} {'to':>6} {'on':>3} {'trf':>3} {'p_from_mw':>10} {'q_from_mvar':>11} "
              f"{'p_to_mw':>10} {'q_to_mvar':>10} {'loss_mw':>9} {'loss_mvar':>10}"]
    for r in report["branches"]:
        lines.append(f"{r['index']:>6} {r['from_bus']:>6} {r['to_bus']:>6} {'y' if r['in_service'] else 'n':>3} "
                     f"{'y' if r['transformer'] else 'n':>3} {r['p_from_mw']:>10.4f} {r['q_from_mvar']:>11.4f} "
                     f"{r['p_to_mw']:>10.4f} {r['q_to_mvar']:>10.4f} {r['loss_mw']:>9.5f} {r['loss_mvar']:>10.5f}")
    lines += ["", "generators",
              f"{'index':>6} {'bus':>6} {'on':>3} {'p_mw':>10} {'q_mvar':>10} {'q_min_mvar':>10} {'q_max_mvar':>10} "
              f"{'vm_set_pu':>9} {'at_q_limit':>10}"]
    for g in report["generators"]:
        lines.append(f"{g['index']:>6} {g['bus']:>6} {'y' if g['in_service'] else 'n':>3} {g['p_mw']:>10.4f} "
                     f"{g['q_mvar']:>10.4f} {_number(g['q_min_mvar'], 10, 2)} {_number(g['q_max_mvar'], 10, 2)} "
                     f"{g['vm_set_pu']:>9.4f} {'yes' if g['at_q_limit'] else '':>10}")
    return "\n".join(lines)


def _positive_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def register(sub) -> None:
    """Add the `powerflow` subcommand to the `synth` parser's subparsers."""
    p = sub.add_parser("powerflow", help="AC power flow (Newton-Raphson) of a MATPOWER case",
                       description="AC power flow of a shipped MATPOWER case (e.g. case57) or a "
                                   "MATPOWER version-2 .m file.")
    p.add_argument("case", metavar="CASE_OR_FILE")
    p.add_argument("--tcsc", action="append", default=None, metavar="FROM-TO@ALPHA_DEG",
                   help="insert a TCSC at a fixed firing angle in series with the branch FROM-TO "
                        "(IEEE bus numbers, either orientation; FROM-TO/2@ALPHA for the second "
                        "of parallel branches); repeatable")
    p.add_argument("--x-l-pu", type=_positive_float, default=None,
                   help="TCSC reactor reactance X_L in pu (default synth.tcsc.device's)")
    p.add_argument("--x-c-pu", type=_positive_float, default=None,
                   help="TCSC capacitor reactance X_C in pu (default synth.tcsc.device's)")
    p.add_argument("--q-limits", action="store_true", help="enforce generator reactive limits")
    p.add_argument("--flat-start", action="store_true",
                   help="start from |V| = 1, angle 0 instead of the case's voltages")
    p.add_argument("--tol", type=_positive_float, default=1e-8, help="mismatch tolerance, pu")
    p.add_argument("--max-iter", type=int, default=30, help="Newton iterations per solve")
    p.add_argument("--json", action="store_true",
                   help="print the result as JSON (summary, and the bus, branch and generator tables)")
    p.add_argument("--summary", action="store_true",
                   help="text output: the summary lines only, without the bus, branch and generator tables")
    p.set_defaults(func=cmd_powerflow)
