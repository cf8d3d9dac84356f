"""Benchmark of the T-S kinds: `python -m bench.bench_fuzzy`.

Measures, in one run on this machine (ratios against a peer in the same run; the machine is
shared, so absolute times vary several-fold from run to run):
1. ts-hinf-dofc, case 1 of Zerar's example: the whole synthesis (min gamma^2, then the design
   point: `ts_dofc.synthesize`) against one solve of the same program -- Clarabel's own solve
   time, and the wall time of a first solve (cvxpy's compilation included) -- and the same
   ratios for the bisection on gamma on synth.lmi's cvxpy route (`ts_dofc.bisect_then_centre`
   with compile "atoms": what the synthesis did before);
2. ts-pdc-state-feedback, H-infinity on eq. 31 (Tuan): the synthesis against one solve;
3. with `--table`: the certified gamma per relaxation and Lyapunov function on both cases
   (docs/fuzzy.md section 13), with the vertex optima of python-control's hinfsyn (a test-only
   dependency) as the lower bound.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings


def _spec(case: str, **fields):
    from problems import zerar
    from synth import ts_dofc
    raw = getattr(zerar, f"{case}_spec")()
    raw.update(fields)
    return ts_dofc.parse_spec(raw)


def one_solve(spec, gamma: float) -> tuple[float, float]:
    """(wall time of a first solve, compilation included; Clarabel's own time of a re-solve) of
    the design program at gamma, with the first of ts_dofc.CLARABEL_ATTEMPTS."""
    from synth import ts_dofc
    programs = ts_dofc.Programs("cvxpy", "CLARABEL", ts_dofc.lmis_of(spec))
    settings = ts_dofc.CLARABEL_ATTEMPTS[0]
    start = time.perf_counter()
    programs._solve("centre", gamma * gamma, settings)
    first = time.perf_counter() - start
    programs._solve("centre", gamma * gamma * 1.0001, settings)
    return first, programs.solver_time_s()


def dofc_speed(rounds: int) -> list[dict]:
    """Per round: the synthesis and the old bisection path, each over one solve of its program."""
    from synth import ts_dofc
    from synth.backends import SolveOptions
    spec = _spec("case1")
    rows = []
    for _ in range(rounds):
        start = time.perf_counter()
        result = ts_dofc.synthesize(spec, SolveOptions("cvxpy"))
        new_s = time.perf_counter() - start
        first_s, clarabel_s = one_solve(spec, result.certificate["gamma"])
        lmis = ts_dofc.lmis_of(spec)
        programs = ts_dofc.Programs("cvxpy", "CLARABEL", lmis, "atoms")
        start = time.perf_counter()
        old = ts_dofc.bisect_then_centre(programs, spec, SolveOptions())
        old_s = time.perf_counter() - start
        rows.append({"synthesis_s": new_s, "solves": result.certificate["solves"],
                     "gamma_min": result.certificate["gamma_min"], "first_solve_s": first_s,
                     "clarabel_s": clarabel_s, "bisection_s": old_s, "bisection_solves": programs.solves,
                     "bisection_gamma_min": old.gamma_min})
    return rows


def pdc_speed() -> dict:
    """ts-pdc-state-feedback, catalog zerar-pdc-hinf (H-infinity, Tuan): synthesis against one solve."""
    from problems.zerar_pdc import pdc_example_spec
    from synth import lmi, ts_pdc
    from synth.backends import SolveOptions
    raw = pdc_example_spec()
    spec = ts_pdc.parse_spec(raw)
    start = time.perf_counter()
    result = ts_pdc.synthesize(spec, SolveOptions("cvxpy"))
    synthesis_s = time.perf_counter() - start
    program = lmi.program("cvxpy", ts_pdc.min_gamma_statement(spec.model, "tuan"), "CLARABEL")
    program.solve({"alpha": 0.0})
    program.solve({"alpha": 0.0})
    return {"synthesis_s": synthesis_s, "clarabel_s": program.solver_time_s(),
            "gamma": result.certificate.get("gamma"), "status": str(result.status)}


TABLE_ROWS = (   # (label, relaxation, polya_degree, lyapunov, membership_rate_bound)
    ("zerar, common P", "zerar", None, "common", None),
    ("polya d=6, common P", "polya", 6, "common", None),
    ("zerar, fuzzy X(h), phi = 0.1", "zerar", None, "fuzzy", 0.1),
    ("polya d=6, fuzzy X(h), phi = 10", "polya", 6, "fuzzy", 10.0),
    ("polya d=6, fuzzy X(h), phi = 1", "polya", 6, "fuzzy", 1.0),
    ("polya d=6, fuzzy X(h), phi = 0.1", "polya", 6, "fuzzy", 0.1),
    ("polya d=8, fuzzy X(h), phi = 0.1", "polya", 8, "fuzzy", 0.1),
)


def relaxation_table() -> list[dict]:
    """gamma_min, design gamma, proof and region per row of TABLE_ROWS and case."""
    import numpy as np
    from synth import ts_dofc
    from synth.backends import SolveOptions
    rows = []
    for case in ("case1", "case2"):
        for label, relaxation, degree, lyapunov, phi in TABLE_ROWS:
            fields = {"relaxation": relaxation, "lyapunov": lyapunov}
            if degree is not None:
                fields["polya_degree"] = degree
            if phi is not None:
                fields["membership_rate_bound"] = phi
            spec = _spec(case, **fields)
            start = time.perf_counter()
            result = ts_dofc.synthesize(spec, SolveOptions("cvxpy"))
            elapsed = time.perf_counter() - start
            cert = result.certificate
            proof = ts_dofc.check(spec, result.controller, cert)
            row = {"case": case, "design": label, "gamma_min": cert["gamma_min"], "gamma": cert["gamma"],
                   "proven": proof.proven, "margin": proof.margin, "solves": cert["solves"], "time_s": elapsed}
            if "region" in cert:
                region = cert["region"]
                offset = spec.weight_e.A.shape[0] + spec.weight_u.A.shape[0]
                sigma = max(math.sqrt(np.linalg.inv(np.array(p))[offset, offset]) for p in cert["P"])
                row.update(level=region["level"], x1_extent=math.sqrt(region["level"]) * sigma,
                           w_max=region["disturbance_peak_bound"])
            rows.append(row)
        rows.append({"case": case, "design": "vertex optima (hinfsyn)", "gamma_min": vertex_optima(case)})
    return rows


def vertex_optima(case: str) -> tuple[float, ...]:
    """python-control's hinfsyn on each vertex LTI plant: a lower bound of any T-S design."""
    import control
    import numpy as np
    from synth import ts_dofc
    spec = _spec(case)
    out = []
    for rule in spec.rules:
        e = ts_dofc.extended_rule(rule.A, rule.B, rule.C, spec.weight_e, spec.weight_u, "e")
        plant = control.ss(e.A, np.hstack([e.B1, e.B2]), np.vstack([e.C1, e.C2]),
                           np.block([[e.D11, e.D12], [e.D21, np.zeros((e.C2.shape[0], e.B2.shape[1]))]]))
        out.append(float(control.hinfsyn(plant, e.C2.shape[0], e.B2.shape[1])[2]))
    return tuple(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_fuzzy")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the case-1 timing (median reported)")
    parser.add_argument("--table", action="store_true", help="also the relaxation / Lyapunov table")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")
    rows = dofc_speed(args.rounds)
    print("ts-hinf-dofc, Zerar case 1 (r = 2, relaxation zerar), per round:")
    for row in rows:
        print(f"  synthesis {row['synthesis_s']:6.2f} s ({row['solves']} solves, gamma_min {row['gamma_min']:.6f});"
              f" one solve: first {row['first_solve_s']:5.2f} s, Clarabel {row['clarabel_s']:5.3f} s;"
              f" synthesis / Clarabel {row['synthesis_s'] / row['clarabel_s']:5.1f},"
              f" / first solve {row['synthesis_s'] / row['first_solve_s']:4.1f};"
              f" bisection {row['bisection_s']:6.2f} s ({row['bisection_solves']} solves,"
              f" gamma_min {row['bisection_gamma_min']:.6f}): / Clarabel {row['bisection_s'] / row['clarabel_s']:5.1f},"
              f" / first solve {row['bisection_s'] / row['first_solve_s']:4.1f}")
    median = lambda key: statistics.median(r[key] for r in rows)  # noqa: E731
    print(f"  median ratios: synthesis / Clarabel {statistics.median(r['synthesis_s'] / r['clarabel_s'] for r in rows):.1f}"
          f" (bisection {statistics.median(r['bisection_s'] / r['clarabel_s'] for r in rows):.1f}),"
          f" synthesis / first solve {statistics.median(r['synthesis_s'] / r['first_solve_s'] for r in rows):.2f}"
          f" (bisection {statistics.median(r['bisection_s'] / r['first_solve_s'] for r in rows):.2f});"
          f" median synthesis {median('synthesis_s'):.2f} s, bisection {median('bisection_s'):.2f} s")
    pdc = pdc_speed()
    print("ts-pdc-state-feedback, H-infinity on eq. 31 (Tuan):")
    print(f"  synthesis {pdc['synthesis_s']:6.2f} s, Clarabel one solve {pdc['clarabel_s']:5.3f} s:"
          f" ratio {pdc['synthesis_s'] / pdc['clarabel_s']:5.1f}; gamma {pdc['gamma']}, {pdc['status']}")
    if args.table:
        print("\nrelaxation / Lyapunov table (cvxpy + Clarabel):")
        for row in relaxation_table():
            print("  ", {k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in row.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
