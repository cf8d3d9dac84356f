"""Benchmark: the full TCSC placement on case57, both zones, jobs = 1 and jobs = 2.

    python -m bench.bench_tcsc [--repeats 5] [--case case57] [--json]
    python -m bench.bench_tcsc --multi [--devices 2 3 4] [--zone capacitive] [--repeats 3] [--json]
    python -m bench.bench_tcsc --scale [--cases case57 ...] [--jobs 1 2] [--exhaustive-up-to 400] [--json]

Measured in one run, on the catalog problem `lakdja-ieee57-tcsc`:
- `synthesize` end to end (case load, base power flow, adjoint, every (branch, zone) NLP,
  the paper's insertions, the re-check): wall time, best and median of `--repeats`;
- the placement stage alone (the time the certificate records as `placement_s`);
- the number of NLPs, of power flows they solved, and the speed-up of jobs = 2 over jobs = 1.
Target: the whole case-57 placement, both zones, under 2 s on this machine.

With `--multi`: the several-device placement (`synth.tcsc.multi.place_devices`, same greedy and
relocation moves) with each joint optimiser of `synth.tcsc.multi.JOINT_METHODS` (sequential QP
through qpsolvers/OSQP, and scipy's L-BFGS-B), for each device count: the losses reached, the
wall time of the whole placement and of the joint re-optimisations inside it, their iterations
and power flows; then the joint optimisers alone on the SQP's final branches from the zone's
nominal angle (a start away from the optimum, where the optimiser has work to do), and the loss
difference between the two in both settings, from power flows at the points found solved again
to 1e-12 pu (docs/tcsc.md, section 6).

With `--scale`: the placement (every line, both of the paper's zones) against grid size, in one
run per case: the screened placement (`synth.tcsc.screening.place_screened`: base LU and J0^-1,
the predictions, the chord steps, the exact NLPs) on each of `--jobs` worker counts and, for
grids up to `--exhaustive-up-to` buses, the exhaustive one (`synth.tcsc.placement.place_all`,
on the largest of `--jobs`) on the same context, with
the ratio of their times, the NLP counts, and whether both found the same best branch, angle and
losses per zone and the same verdict (solved or not) on every pair the screening solved exactly
(docs/tcsc.md, section 10, the placement-time table). The default runs the exhaustive placement
up to case300 (a minute); `--exhaustive-up-to 3000` adds PEGASE 1354 and 2869 (about 4 and 12
minutes more on this 2-core machine with `--jobs 1 2`).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time


def run_once(jobs: int, case: str) -> dict:
    from problems.catalog import load_spec
    from synth.backends import SolveOptions
    from synth.tcsc import kind

    raw = load_spec("lakdja-ieee57-tcsc")
    raw.update({"case": case})
    spec = kind.parse_spec(raw)
    start = time.perf_counter()
    result = kind.synthesize(spec, SolveOptions("scipy", jobs=jobs))
    total_s = time.perf_counter() - start
    cert = result.certificate
    return {"jobs": jobs, "total_s": total_s, "placement_s": cert["placement_s"], "status": result.status,
            "nlps": cert["placements_solved"] + len(cert["unsolved"]),
            "newton_iterations": result.solver.iterations, "losses_mw": cert["losses_mw"]}


def _median_run(repeats: int, run):
    """run() `repeats` times: (last result, median wall time)."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    return result, statistics.median(times)


def bench_multi(case: str, devices: list[int], zone_name: str, repeats: int, x_l_pu: float, x_c_pu: float,
                alpha_range: list[float] | None) -> dict:
    import dataclasses

    import numpy as np

    from synth.grid import powerflow as pf
    from synth.grid.cases import load_grid
    from synth.tcsc import device, multi, placement

    grid = load_grid(case)
    base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
    context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), x_l_pu, x_c_pu)
    zone = next(z for z in device.PAPER_ZONES if z.name == zone_name)
    if alpha_range:
        low, high = alpha_range
        zone = dataclasses.replace(zone, alpha_min_deg=low, alpha_max_deg=high,
                                   alpha_deg=min(max(zone.alpha_deg, low), high))
    candidates = [int(k) for k in np.flatnonzero(grid.branch_on & ~grid.is_transformer)]
    single = [placement.place_on_branch(context, k, zone) for k in candidates]
    multi.place_devices(context, candidates, zone, 2, single)      # warm imports (qpsolvers) once
    x_nominal = device.tcsc_reactance_pu(zone.alpha_deg, x_l_pu, x_c_pu)

    def resolved_mw(branches, x_tcsc):
        """The losses at the point found, from a power flow solved again to 1e-12 pu (the
        optimisers' own power flows stop at 1e-10 pu, worth about 1e-9 MW)."""
        x = grid.x_pu.copy()
        for k, xk in zip(branches, x_tcsc):
            x[k] += xk
        return pf.solve_power_flow(grid, x_pu=x, tol_pu=1e-12, max_iter=30).losses_mw

    rows = []
    for n in devices:
        row = {"devices": n, "greedy": {}, "from_nominal": {}}
        for method in multi.JOINT_METHODS:
            placed, wall = _median_run(repeats, lambda: multi.place_devices(context, candidates, zone, n, single,
                                                                           method=method))
            summary = placed.joint_summary()
            row["greedy"][method] = {
                "losses_mw": placed.losses_mw, "losses_resolved_mw": resolved_mw(placed.branches, placed.x_tcsc_pu),
                "wall_s": wall, "joint_s": summary["solve_s"],
                "branches": [f"{f}-{t}" for f, t in zip(placed.from_bus, placed.to_bus)],
                "alpha_deg": list(placed.alpha_deg), "relocations": placed.relocations,
                **{k: summary[k] for k in ("calls", "iterations", "power_flows", "rejected_steps",
                                           "qp_failures", "fallbacks")}}
            if method == multi.JOINT_METHODS[0]:
                branches = list(placed.branches)
        for method in multi.JOINT_METHODS:
            optimum, wall = _median_run(repeats, lambda: multi.joint_optimum(context, branches, zone,
                                                                              [x_nominal] * n, method))
            row["from_nominal"][method] = {"losses_mw": optimum.losses_mw,
                                           "losses_resolved_mw": resolved_mw(branches, optimum.x_tcsc_pu),
                                           "wall_s": wall,
                                           "iterations": optimum.iterations, "power_flows": optimum.power_flows,
                                           "stop": optimum.stop,
                                           "alpha_deg": [device.firing_angle_deg(float(x), zone.alpha_min_deg,
                                                                               zone.alpha_max_deg, x_l_pu, x_c_pu)
                                                         for x in np.clip(optimum.x_tcsc_pu,
                                                                          *zone.reactance_range_pu(x_l_pu, x_c_pu))]}
        sqp, lbfgsb = multi.JOINT_METHODS
        for setting in ("greedy", "from_nominal"):
            row[setting]["losses_difference_mw"] = (row[setting][lbfgsb]["losses_resolved_mw"]
                                                    - row[setting][sqp]["losses_resolved_mw"])
        rows.append(row)
    return {"case": case, "zone": {"name": zone.name, "alpha_min_deg": zone.alpha_min_deg,
                                   "alpha_max_deg": zone.alpha_max_deg, "alpha_nominal_deg": zone.alpha_deg},
            "x_l_pu": x_l_pu, "x_c_pu": x_c_pu, "repeats": repeats, "candidates": len(candidates), "rows": rows}


def print_multi(summary: dict) -> None:
    z = summary["zone"]
    print(f"Several TCSCs on {summary['case']}, zone {z['name']} [{z['alpha_min_deg']}, {z['alpha_max_deg']}] deg, "
          f"X_L = {summary['x_l_pu']}, X_C = {summary['x_c_pu']} pu, {summary['candidates']} candidates, "
          f"median of {summary['repeats']}")
    print(f"{'n':>2}  {'setting':<12}  {'method':<9}  {'losses MW':>14}  {'re-solved MW':>15}  {'wall s':>7}  {'joint s':>7}  "
          f"{'iters':>5}  {'PFs':>4}  branches / alpha")
    for row in summary["rows"]:
        for setting in ("greedy", "from_nominal"):
            for method, r in row[setting].items():
                if method == "losses_difference_mw":
                    continue
                joint_s = r.get("joint_s", r["wall_s"])
                where = " ".join(r.get("branches", [])) + " " + " ".join(f"{a:.4f}" for a in r["alpha_deg"])
                print(f"{row['devices']:>2}  {setting:<12}  {method:<9}  {r['losses_mw']:>14.9f}  "
                      f"{r['losses_resolved_mw']:>15.12f}  {r['wall_s']:>7.4f}  "
                      f"{joint_s:>7.4f}  {r['iterations']:>5}  {r['power_flows']:>4}  {where}")
            print(f"{'':>2}  {setting:<12}  L(l-bfgs-b) - L(sqp), re-solved = {row[setting]['losses_difference_mw']:.3e} MW")


def bench_scale(cases: list[str], exhaustive_up_to: int, jobs: list[int], save_dir: str | None = None) -> dict:
    import dataclasses
    import os

    import numpy as np

    from synth.grid import powerflow as pf
    from synth.grid.cases import load_grid
    from synth.tcsc import device, placement, screening

    rows = []
    for case in cases:
        grid = load_grid(case)
        base = pf.solve_power_flow(grid, tol_pu=placement.NR_TOL_PU)
        context = placement.PlacementContext(grid, base.v, pf.make_sbus(grid), grid.x_pu.copy(), 0.3, 0.1)
        lines = [int(k) for k in np.flatnonzero(grid.branch_on & ~grid.is_transformer)]
        row = {"case": case, "buses": grid.n_bus, "branches": grid.n_branch, "lines": len(lines),
               "pairs": 2 * len(lines), "screened": {}, "zones": {}}
        screened, runs = None, {}
        for j in jobs:
            start = time.perf_counter()
            screened, reports, timings = screening.place_screened(context, lines, device.PAPER_ZONES, jobs=j)
            runs[j] = screened
            row["screened"][j] = {
                "screened_s": time.perf_counter() - start, **timings,
                "exact_nlps": sum(r.exact for r in reports), "exact_unsolved": sum(r.exact_unsolved for r in reports),
                "predicted": sum(r.predicted for r in reports),
                "refined": sum(r.refined for r in reports),
                "refined_fine": sum(r.refined_fine for r in reports),
                "worst_bound_ratio": max(r.worst_bound_ratio for r in reports),
                "worst_first_order_ratio": max(r.worst_first_order_ratio for r in reports),
                "fallback": any(r.fallback for r in reports)}
        best_screened = {}
        for zone in device.PAPER_ZONES:
            found = min((r for r in screened if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
            best_screened[zone.name] = found
            row["zones"][zone.name] = {"best": f"{found.from_bus}-{found.to_bus}", "alpha_deg": found.alpha_deg,
                                       "losses_mw": found.losses_mw}
        if grid.n_bus <= exhaustive_up_to:
            start = time.perf_counter()
            exhaustive = placement.place_all(context, [(k, z) for z in device.PAPER_ZONES for k in lines],
                                             jobs=max(jobs))
            row["exhaustive_s"] = time.perf_counter() - start
            row["exhaustive_jobs"] = max(jobs)
            row["ratio_screened_over_exhaustive"] = row["screened"][max(jobs)]["screened_s"] / row["exhaustive_s"]
            verdict = {(r.branch, r.zone): r.solved for r in exhaustive}
            # every screened run (each worker count) against the exhaustive one
            row["same_verdicts"] = all(verdict[(r.branch, r.zone)] == r.solved
                                       for run in runs.values() for r in run)
            row["exhaustive_unsolved"] = sum(not r.solved for r in exhaustive)
            for zone in device.PAPER_ZONES:
                best = min((r for r in exhaustive if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
                row["zones"][zone.name]["exhaustive_best"] = f"{best.from_bus}-{best.to_bus}"
                row["zones"][zone.name]["same_optimum"] = all(
                    (found.branch, found.alpha_deg, found.losses_mw) == (best.branch, best.alpha_deg, best.losses_mw)
                    for found in (min((r for r in run if r.zone == zone.name and r.solved), key=lambda r: r.losses_mw)
                                  for run in runs.values()))
            if save_dir:
                os.makedirs(save_dir, exist_ok=True)
                with open(os.path.join(save_dir, f"exhaustive_{case}.json"), "w") as out:
                    json.dump([{k: v for k, v in dataclasses.asdict(r).items()
                                if isinstance(v, (int, float, str, bool))} for r in exhaustive], out)
        rows.append(row)
        print_scale_row(row)
    return {"rows": rows, "exhaustive_up_to": exhaustive_up_to, "jobs": jobs}


def print_scale_row(row: dict) -> None:
    zones = "; ".join(f"{name} {z['best']} at {z['alpha_deg']:.4g} deg {z['losses_mw']:.4f} MW"
                      + (f" (exhaustive {z['exhaustive_best']}, same: {z['same_optimum']})" if "exhaustive_best" in z else "")
                      for name, z in row["zones"].items())
    exhaustive = (f", exhaustive {row['exhaustive_s']:.1f} s on {row['exhaustive_jobs']} jobs (ratio "
                  f"{row['ratio_screened_over_exhaustive']:.3f}, same verdicts {row['same_verdicts']})"
                  if "exhaustive_s" in row else ", exhaustive not run")
    runs = "; ".join(
        f"jobs {j}: {r['screened_s']:.1f} s (inverse {r['inverse_s']:.1f}, tier 0 {r['first_order_s']:.1f}, "
        f"the rest {r['tiers_s']:.1f}: task time tier 1 {r['prediction_s']:.1f}, chord {r['refine_s']:.1f}, "
        f"exact {r['exact_s']:.1f}; "
        f"{r['exact_nlps']} exact NLPs, {r['exact_unsolved']} unsolved, {r['predicted']} given tier 1, "
        f"{r['refined']} refined ({r['refined_fine']} to five points), "
        f"worst bound ratio {r['worst_bound_ratio']:.3f}, tier 0 {r['worst_first_order_ratio']:.3f})"
        for j, r in row["screened"].items())
    print(f"{row['case']}: {row['buses']} buses, {row['lines']} lines, {row['pairs']} pairs; screened "
          f"{runs}{exhaustive}; {zones}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_tcsc", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--case", default="case57")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--multi", action="store_true", help="several devices: SQP/OSQP against L-BFGS-B")
    parser.add_argument("--devices", type=int, nargs="+", default=[2, 3, 4])
    parser.add_argument("--zone", default="capacitive", choices=["capacitive", "inductive"])
    parser.add_argument("--alpha-range", type=float, nargs=2, metavar=("MIN_DEG", "MAX_DEG"))
    parser.add_argument("--x-l-pu", type=float, default=0.3)
    parser.add_argument("--x-c-pu", type=float, default=0.1)
    parser.add_argument("--scale", action="store_true", help="placement time against grid size, screened vs exhaustive")
    parser.add_argument("--cases", nargs="+", default=["case57", "case118", "case300", "case1354pegase", "case2869pegase"])
    parser.add_argument("--exhaustive-up-to", type=int, default=400, metavar="BUSES",
                        help="run the exhaustive placement on grids up to this many buses")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2],
                        help="with --scale: the screened placement on each of these worker counts "
                             "(the exhaustive one on the largest)")
    parser.add_argument("--save-exhaustive", metavar="DIR", help="with --scale: write every exhaustive pair's result")
    args = parser.parse_args(argv)

    if args.scale:
        summary = bench_scale(args.cases, args.exhaustive_up_to, args.jobs, args.save_exhaustive)
        if args.json:
            print(json.dumps(summary, indent=2))
        return 0

    if args.multi:
        summary = bench_multi(args.case, args.devices, args.zone, args.repeats if args.repeats != 5 else 3,
                              args.x_l_pu, args.x_c_pu, args.alpha_range)
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            print_multi(summary)
        return 0

    run_once(1, args.case)          # warm the imports and caches once, not measured
    rows = {}
    for jobs in (1, 2):
        runs = [run_once(jobs, args.case) for _ in range(args.repeats)]
        rows[jobs] = {
            "jobs": jobs, "status": runs[-1]["status"], "nlps": runs[-1]["nlps"],
            "newton_iterations": runs[-1]["newton_iterations"], "losses_mw": runs[-1]["losses_mw"],
            "total_s_best": min(r["total_s"] for r in runs),
            "total_s_median": statistics.median(r["total_s"] for r in runs),
            "placement_s_best": min(r["placement_s"] for r in runs),
            "placement_s_median": statistics.median(r["placement_s"] for r in runs),
        }
    summary = {"case": args.case, "repeats": args.repeats, "runs": list(rows.values()),
               "speedup_jobs2_total": rows[1]["total_s_median"] / rows[2]["total_s_median"],
               "speedup_jobs2_placement": rows[1]["placement_s_median"] / rows[2]["placement_s_median"],
               "target_s": 2.0, "target_met": max(r["total_s_median"] for r in rows.values()) < 2.0}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"TCSC placement on {args.case}, both zones ({rows[1]['nlps']} NLPs), {args.repeats} repeats")
    print(f"{'jobs':>4}  {'total best':>10}  {'total med':>10}  {'placement med':>13}  {'NR iters':>8}  status")
    for r in rows.values():
        print(f"{r['jobs']:>4}  {r['total_s_best']:>9.3f}s  {r['total_s_median']:>9.3f}s  "
              f"{r['placement_s_median']:>12.3f}s  {r['newton_iterations']:>8}  {r['status']}")
    print(f"speed-up of jobs=2: {summary['speedup_jobs2_total']:.2f}x total, "
          f"{summary['speedup_jobs2_placement']:.2f}x placement; target < 2 s: "
          f"{'met' if summary['target_met'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
