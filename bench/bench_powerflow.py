"""Benchmark: our Newton-Raphson power flow against PYPOWER's runpf and pandapower's runpp.

    python -m bench.bench_powerflow [--repeats N] [--cases case57,case118,case300]
    python -m bench.bench_powerflow --lu [--repeats N]

Every tool solves the SAME network, read from synth/grid/data (MATPOWER 8.1's files): PYPOWER
gets the case dict built from our arrays; pandapower gets `from_ppc` of the pandapower-equivalent
form (synth.grid.matpower.pandapower_equivalent), and before anything is timed the three solutions
are compared (|V| within 1e-6 pu, losses within 1e-4 MW) and the Newton iteration counts printed.
All start from the case's voltages (generator buses at their set-points) and stop at a largest
mismatch of 1e-8 pu.

What is timed (median of the repeats, after one untimed warm-up run):
- ours:      `solve_power_flow(grid)`: Y_bus, Newton-Raphson, generator outputs, branch flows and
             losses, from the per-unit `Grid` (converted once, like a network loaded once);
- ours cold: `grid_from_case(case)` + `solve_power_flow` with the pattern caches emptied: the
             cost of the first solve of a new network;
- runpf:     PYPOWER's `runpf(ppc)` with output off: its ext2int, makeYbus, newtonpf, pfsoln;
- runpp:     pandapower's `runpp(net)` on the converted net (conversion not timed): its
             net-to-ppc conversion, Newton-Raphson and result tables;
- kernel:    the Newton iterations alone, ours (`newton_raphson`) against PYPOWER's `newtonpf`
             on identical Y_bus, S_bus and V0.
Ratios are ours / peer: below 1 means we are faster. The size table runs ours on every shipped
case (including the PEGASE grids) with the same stopping rule.

With `--lu`: the sparse LU of the Newton Jacobian at each case's solution, KLU (`synth.grid.klu`,
what `synth.grid.jacobian` uses: one symbolic analysis per pattern, then a factorisation with
partial pivoting, or a refactorisation on the pivots of a dropped LU of the pattern) against
SuperLU (`scipy.sparse.linalg.splu` with its best setting on these matrices, a minimum-degree
order of J + J^T and SymmetricMode), on the same matrix in one run: the factorisation followed
by its first solve (which, after a refactorisation, is checked), one more solve, and a
160-column solve (a batch of the screening's chord steps), median of the repeats, and the
largest residual |J x - b| of each.
"""
from __future__ import annotations

import argparse
import io
import logging
import statistics
import sys
import time
import warnings
from contextlib import redirect_stdout

import numpy as np

from synth.grid import powerflow as pf
from synth.grid.admittance import build_admittance
from synth.grid.cases import load_case, shipped_cases
from synth.grid.matpower import pandapower_equivalent, to_ppc
from synth.grid.network import grid_from_case

TOL_PU = 1e-8
RATIO_CASES = ("case57", "case118", "case300")


def _median_s(function, repeats: int) -> float:
    function()                                   # warm-up: imports, first-touch allocation
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def _pypower_case(case) -> dict:
    ppc = to_ppc(case)
    # PYPOWER's pfsoln turns infinite Q limits into NaN (inf - inf); a far finite stand-in
    q_limits = ppc["gen"][:, [3, 4]]
    q_limits[np.isinf(q_limits)] = np.sign(q_limits[np.isinf(q_limits)]) * 1e9
    ppc["gen"][:, [3, 4]] = q_limits
    return ppc


def compare_case(name: str, repeats: int) -> dict:
    """Check agreement, then time ours, runpf and runpp on one case."""
    from pypower.api import ppoption, runpf
    from pypower.newtonpf import newtonpf
    import pandapower
    from pandapower.converter.pypower import from_ppc

    case = load_case(name)
    grid = grid_from_case(case)
    ppc = _pypower_case(case)
    options = ppoption(VERBOSE=0, OUT_ALL=0, PF_TOL=TOL_PU, PF_MAX_IT=30)
    net = from_ppc(to_ppc(pandapower_equivalent(case)), f_hz=60, validate_conversion=False)
    pp_kwargs = dict(algorithm="nr", tolerance_mva=TOL_PU, max_iteration=30,
                     calculate_voltage_angles=True, trafo_model="pi",
                     init_vm_pu=case.bus[:, 7].copy(), init_va_degree=case.bus[:, 8].copy(),
                     numba=False)

    def run_ours():
        return pf.solve_power_flow(grid, tol_pu=TOL_PU)

    def run_runpf():
        with redirect_stdout(io.StringIO()):
            return runpf(ppc, options)

    def run_runpp():
        pandapower.runpp(net, **pp_kwargs)
        return net

    ours = run_ours()
    reference, success = run_runpf()
    run_runpp()
    pandapower_losses = (net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum()
                         + net.res_impedance.pl_mw.sum())
    runpf_losses = float((reference["branch"][:, 13] + reference["branch"][:, 15]).sum())
    agreement = {
        "runpf_dvm_pu": float(np.max(np.abs(reference["bus"][:, 7] - ours.vm_pu))),
        "runpp_dvm_pu": float(np.max(np.abs(net.res_bus.vm_pu.values - ours.vm_pu))),
        "runpf_dloss_mw": abs(runpf_losses - ours.losses_mw),
        "runpp_dloss_mw": abs(pandapower_losses - ours.losses_mw),
    }
    if not (success and agreement["runpf_dvm_pu"] < 1e-6 and agreement["runpp_dvm_pu"] < 1e-6
            and agreement["runpf_dloss_mw"] < 1e-4 and agreement["runpp_dloss_mw"] < 1e-4):
        raise RuntimeError(f"{name}: the tools do not solve the same network: {agreement}")

    adm = build_admittance(grid)
    sbus = pf.make_sbus(grid)
    v0 = pf.initial_voltage(grid, grid.vm0_pu, grid.va0_rad, grid.pq)
    kernel_options = ppoption(VERBOSE=0, PF_TOL=TOL_PU, PF_MAX_IT=30)
    _, _, pypower_iterations = newtonpf(adm.ybus, sbus, v0, grid.ref, grid.pv, grid.pq, kernel_options)

    def cold():
        pf.clear_pattern_caches()
        pf.solve_power_flow(grid_from_case(case), tol_pu=TOL_PU)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        timings = {
            "ours_s": _median_s(run_ours, repeats),
            "ours_cold_s": _median_s(cold, repeats),
            "runpf_s": _median_s(run_runpf, repeats),
            "runpp_s": _median_s(run_runpp, repeats),
            "kernel_ours_s": _median_s(lambda: pf.newton_raphson(adm.ybus, sbus, v0, grid.ref, grid.pv,
                                                                 grid.pq, tol_pu=TOL_PU), repeats),
            "kernel_newtonpf_s": _median_s(lambda: newtonpf(adm.ybus, sbus, v0, grid.ref, grid.pv,
                                                            grid.pq, kernel_options), repeats),
        }
    return {"case": name, "n_bus": grid.n_bus, "iterations": ours.iterations,
            "pypower_iterations": int(pypower_iterations),
            "pandapower_iterations": int(net._ppc["iterations"]) if "iterations" in net._ppc else None,
            "losses_mw": ours.losses_mw, **agreement, **timings}


def size_table(repeats: int) -> list[dict]:
    rows = []
    for name in shipped_cases():
        start = time.perf_counter()
        case = load_case(name)
        read_s = time.perf_counter() - start
        start = time.perf_counter()
        grid = grid_from_case(case)
        convert_s = time.perf_counter() - start
        result = pf.solve_power_flow(grid, tol_pu=TOL_PU)
        jacobian_size = grid.pv.size + 2 * grid.pq.size
        rows.append({"case": name, "n_bus": grid.n_bus, "n_branch": grid.n_branch,
                     "jacobian_n": int(jacobian_size), "iterations": result.iterations,
                     "read_s": read_s, "convert_s": convert_s,
                     "solve_s": _median_s(lambda: pf.solve_power_flow(grid, tol_pu=TOL_PU),
                                          max(3, repeats // (1 + grid.n_bus // 300)))})
    return rows


LU_CASES = ("case300", "case1354pegase", "case2869pegase")


def compare_lu(name: str, repeats: int) -> dict:
    """KLU (ours) against SuperLU on the Newton Jacobian of `name` at its solution."""
    import scipy.sparse.linalg as spla

    from synth.grid.cases import load_grid
    from synth.grid.jacobian import factorise_jacobian, newton_jacobian
    from synth.grid.sensitivity import state_positions

    grid = load_grid(name)
    result = pf.solve_power_flow(grid, tol_pu=TOL_PU)
    admittance, positions = build_admittance(grid), state_positions(grid)
    jacobian = newton_jacobian(admittance.ybus, result.v, positions.pvpq, positions.pq).tocsc()
    rng = np.random.default_rng(0)
    b, block = rng.standard_normal(jacobian.shape[0]), rng.standard_normal((jacobian.shape[0], 160))

    klu = factorise_jacobian(admittance.ybus, result.v, positions.pvpq, positions.pq)
    symbolic, values = klu.lu.symbolic, klu.lu.values

    def klu_factor_solve():
        return symbolic.factor(values, recycle=False).solve(b)

    def klu_refactor_solve():                  # the previous call's LU is dropped: recycled
        return symbolic.factor(values).solve(b)

    def superlu_factor():
        return spla.splu(jacobian, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01,
                         options={"SymmetricMode": True})

    def superlu_factor_solve():
        return superlu_factor().solve(b)

    superlu = superlu_factor()
    few = max(3, repeats // 4)
    return {"case": name, "size": int(jacobian.shape[0]), "nnz": int(jacobian.nnz),
            "klu_factor_s": _median_s(klu_factor_solve, repeats),
            "klu_refactor_s": _median_s(klu_refactor_solve, repeats),
            "superlu_factor_s": _median_s(superlu_factor_solve, repeats),
            "klu_solve_s": _median_s(lambda: klu.solve(b), repeats),
            "superlu_solve_s": _median_s(lambda: superlu.solve(b), repeats),
            "klu_solve160_s": _median_s(lambda: klu.solve(block), few),
            "superlu_solve160_s": _median_s(lambda: superlu.solve(block), few),
            "klu_residual": float(np.max(np.abs(jacobian @ klu.solve(b) - b))),
            "superlu_residual": float(np.max(np.abs(jacobian @ superlu.solve(b) - b)))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--cases", default=",".join(RATIO_CASES))
    parser.add_argument("--lu", action="store_true", help="KLU against SuperLU on the Newton Jacobians")
    args = parser.parse_args(argv)
    if args.lu:
        print(f"Sparse LU of the Newton Jacobian at the solution, median of {args.repeats} (ms)")
        print("factorisation + first solve: KLU with pivoting, KLU refactorised (checked), SuperLU")
        print(f"{'case':<16}{'J size':>7}{'nnz':>8}{'KLU fact':>10}{'refact':>8}{'ratio':>7}{'SuperLU':>9}{'ratio':>7}"
              f"{'KLU solve':>11}{'SuperLU':>9}{'ratio':>7}{'KLU 160':>9}{'SuperLU':>9}{'ratio':>7}")
        for name in LU_CASES:
            r = compare_lu(name, args.repeats)
            ms = {k: v * 1e3 for k, v in r.items() if k.endswith("_s")}
            print(f"{r['case']:<16}{r['size']:>7}{r['nnz']:>8}{ms['klu_factor_s']:>10.2f}"
                  f"{ms['klu_refactor_s']:>8.2f}{r['klu_refactor_s'] / r['klu_factor_s']:>7.2f}"
                  f"{ms['superlu_factor_s']:>9.2f}"
                  f"{r['klu_factor_s'] / r['superlu_factor_s']:>7.2f}{ms['klu_solve_s']:>11.3f}"
                  f"{ms['superlu_solve_s']:>9.3f}{r['klu_solve_s'] / r['superlu_solve_s']:>7.2f}"
                  f"{ms['klu_solve160_s']:>9.1f}{ms['superlu_solve160_s']:>9.1f}"
                  f"{r['klu_solve160_s'] / r['superlu_solve160_s']:>7.2f}"
                  f"   residual KLU {r['klu_residual']:.1e}, SuperLU {r['superlu_residual']:.1e}")
        return 0
    logging.getLogger("pandapower").setLevel(logging.ERROR)
    warnings.simplefilter("ignore", FutureWarning)

    print(f"AC power flow, Newton-Raphson, tolerance {TOL_PU:g} pu, case start; "
          f"median of {args.repeats} runs (ms)")
    header = (f"{'case':<10}{'buses':>6}{'it':>4}{'ours':>9}{'cold':>9}{'runpf':>9}{'runpp':>9}"
              f"{'ours/runpf':>12}{'ours/runpp':>12}{'NR ours':>9}{'newtonpf':>10}{'NR ratio':>10}")
    print(header)
    for name in args.cases.split(","):
        row = compare_case(name.strip(), args.repeats)
        ms = {k: v * 1e3 for k, v in row.items() if k.endswith("_s")}
        iterations = f"{row['iterations']}" + ("" if row["iterations"] == row["pypower_iterations"] else "*")
        print(f"{row['case']:<10}{row['n_bus']:>6}{iterations:>4}{ms['ours_s']:>9.2f}"
              f"{ms['ours_cold_s']:>9.2f}{ms['runpf_s']:>9.2f}{ms['runpp_s']:>9.2f}"
              f"{row['ours_s'] / row['runpf_s']:>12.2f}{row['ours_s'] / row['runpp_s']:>12.2f}"
              f"{ms['kernel_ours_s']:>9.2f}{ms['kernel_newtonpf_s']:>10.2f}"
              f"{row['kernel_ours_s'] / row['kernel_newtonpf_s']:>10.2f}")
        print(f"{'':<10}agreement: |dV| runpf {row['runpf_dvm_pu']:.1e}, runpp {row['runpp_dvm_pu']:.1e} pu;"
              f" |dloss| runpf {row['runpf_dloss_mw']:.1e}, runpp {row['runpp_dloss_mw']:.1e} MW;"
              f" losses {row['losses_mw']:.4f} MW; newtonpf iterations {row['pypower_iterations']}")
    print()
    print("Time against grid size, ms: reading the .m file, converting to per unit (once), and the "
          "warm solve (Y_bus + Newton-Raphson + flows)")
    print(f"{'case':<16}{'buses':>7}{'branches':>10}{'J size':>8}{'it':>4}{'read .m':>9}{'convert':>9}"
          f"{'solve':>9}{'us/bus':>8}")
    for row in size_table(args.repeats):
        print(f"{row['case']:<16}{row['n_bus']:>7}{row['n_branch']:>10}{row['jacobian_n']:>8}"
              f"{row['iterations']:>4}{row['read_s'] * 1e3:>9.2f}{row['convert_s'] * 1e3:>9.2f}"
              f"{row['solve_s'] * 1e3:>9.2f}"
              f"{row['solve_s'] * 1e6 / row['n_bus']:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
