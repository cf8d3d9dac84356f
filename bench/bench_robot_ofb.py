"""Benchmark of the `robot-reduced-order-ofb` synthesis (catalog problem `zasadzinski-2dof`):

    python -m bench.bench_robot_ofb [--repeats N] [--picos]

Measured in one run on this machine, as ratios against one SDP of the same kind:
- one SDP: the median wall time of one re-solve of SDP44 (and of SDP45s) at the catalog's design
  point through the kind's own compiled program (`InnerSdps`), after one untimed solve that
  compiles it -- what one evaluation of the outer search costs;
- the synthesis: `synthesize(spec, options)` of the catalog spec from scratch (programs compiled
  inside), median of the repeats; its SDP count (`certificate.sdp_solves`) and its gamma;
- the ratio synthesis / one SDP44 solve: the number of "SDP times" the whole design costs;
- the first SDP44 solve: with cvxpy it includes the compilation every program pays once.

A ratio is stable across machine load where absolute times are not (2 cores shared with other
work): the absolute times are printed for reference only. docs/zasadzinski.md, "Speed", has the
numbers of the search before and after the Riccati-equation predictor.

With `--tradeoff [--plot PNG]`: the certified gamma against the conditioning of the design (closed-
loop bandwidth, ||K||, the observer's gain, ||L||, cond P1, cond P2, V_max), for the paper's
structure (search "mu", eps_min lowered from the catalog's 9e-4) and for the weights search
(bandwidth bound from 50 to 800 rad/s); every row is a solve whose certificate `check` proved.
With `--unimodal`: gamma*(mu) at eps_min on a fine grid of mu (the predictor, exact for this
problem) and on a coarse one by the SDPs themselves, with the number of local minima.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _median_s(function, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def one_sdp_times(backend: str, repeats: int) -> tuple[float, float, float]:
    """(SDP44, SDP45s) re-solve wall times at the catalog's published design point, and the first
    SDP44 solve (with cvxpy: compilation included)."""
    from problems.catalog import load_spec
    from synth import robot_ofb as R
    from synth.backends import SolveOptions, check_backend

    spec = R.parse_spec(load_spec("zasadzinski-2dof"))
    em, kap = R.error_model(spec), R.lipschitz_bounds(spec)
    a44 = R.ari44(em)
    solver = check_backend(SolveOptions(backend), R.KIND.backends, R.KIND.name)
    sdps = R.InnerSdps(a44, spec.n, spec.lmi_margin, backend, solver)
    gamma, mu = 0.4829987042, 4.0455073654
    sk = R.sk_of(kap, mu)
    start = time.perf_counter()
    _, q1 = sdps.q1_of_44(gamma ** -2, sk)                   # compiles SDP44
    first = time.perf_counter() - start
    p1 = np.linalg.inv(q1)
    a45 = R.ari45(em, a44, kap, mu, gamma ** -2, p1)
    sdps.s_of_45(a45)                                        # compiles SDP45s
    t44 = _median_s(lambda: sdps.q1_of_44(gamma ** -2, sk), repeats)
    t45 = _median_s(lambda: sdps.s_of_45(a45), repeats)
    return t44, t45, first


def synthesis(problem: str, backend: str, repeats: int) -> tuple[float, dict]:
    """(median wall time of synthesize, the last certificate)."""
    from problems.catalog import load_spec
    from synth import robot_ofb as R
    from synth.backends import SolveOptions

    spec = R.parse_spec(load_spec(problem))
    out = {}

    def run():
        out["synthesis"] = R.synthesize(spec, SolveOptions(backend))

    run()                                                    # warm-up: imports, first-touch
    return _median_s(run, repeats), out["synthesis"].certificate


EPSILONS = (9e-4, 6e-4, 4.5e-4, 3e-4, 2e-4, 1e-4)
BANDWIDTHS_RAD_S = (50.0, 60.0, 80.0, 100.0, 120.0, 150.0, 200.0, 300.0, 500.0, 800.0)


def tradeoff_rows() -> list[dict]:
    """One row per certified design: the paper's structure at each eps_min, the weights search at
    each bandwidth bound."""
    from problems.catalog import solve
    from synth.backends import SolveOptions

    rows = []
    cases = ([("paper structure", {"epsilon_min": e}) for e in EPSILONS]
             + [("weights search", {"search": "weights", "bandwidth_max_rad_s": b}) for b in BANDWIDTHS_RAD_S])
    for family, overrides in cases:
        artifact = solve("zasadzinski-2dof", overrides, SolveOptions("cvxpy")).to_dict()
        cert = artifact["certificate"]
        if artifact["status"] != "optimal":
            print(f"  {family} {overrides}: {artifact['status']}")
            continue
        rows.append({"family": family, "knob": overrides.get("epsilon_min", overrides.get("bandwidth_max_rad_s")),
                     "gamma": cert["gamma"], "gap": cert["gamma"] / cert["gamma_infimum"] - 1.0,
                     "bandwidth": cert["bandwidth_rad_s"], **cert["conditioning"], "V_max": cert["V_max"],
                     "margin": cert["margin"], "mu": cert["mu"]})
    return rows


def print_tradeoff(rows: list[dict]) -> None:
    print(f"{'family':16} {'knob':>8} {'gamma':>8} {'gap %':>6} {'bw rad/s':>8} {'|K|':>6} {'obs gain':>8} "
          f"{'|L|':>9} {'cond P1':>7} {'cond P2':>7} {'V_max':>6} {'mu':>5} {'margin':>9}")
    for r in rows:
        print(f"{r['family']:16} {r['knob']:8.3g} {r['gamma']:8.5f} {100 * r['gap']:6.2f} {r['bandwidth']:8.1f} "
              f"{r['K_norm']:6.1f} {r['observer_gain_norm']:8.1f} {r['L_norm']:9.3g} {r['P1']:7.2f} {r['P2']:7.3f} "
              f"{r['V_max']:6.3f} {r['mu']:5.2f} {r['margin']:9.2e}")


def plot_tradeoff(rows: list[dict], path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import ScalarFormatter

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    families = (("paper structure", "s", "--"), ("weights search", "o", "-"))
    for family, marker, line in families:
        sel = [r for r in rows if r["family"] == family]
        gap = [100 * r["gap"] for r in sel]
        axes[0].plot([r["bandwidth"] for r in sel], gap, marker + line, color="k", label=family)
        for key, colour, label in (("K_norm", "C0", "||K||"), ("observer_gain_norm", "C1", "||phi - R1||")):
            axes[1].plot(gap, [r[key] for r in sel], marker + line, color=colour, label=f"{label}, {family}")
        axes[2].plot(gap, [r["P1"] for r in sel], marker + line, color="C2", label=f"cond P1, {family}")
        axes[2].plot(gap, [r["L_norm"] / 1e4 for r in sel], marker + line, color="C3",
                     label=f"||L|| / 1e4, {family}")
    for r, name in ((rows[0], "zasadzinski-2dof"),
                    (next((r for r in rows if r["knob"] == 150.0 and r["family"] == "weights search"), None),
                     "zasadzinski-2dof-tuned")):
        if r is not None:
            axes[0].annotate(name, (r["bandwidth"], 100 * r["gap"]), textcoords="offset points", xytext=(-60, 8),
                             fontsize=8)
    axes[0].axhline(5.0, color="grey", lw=0.8, ls=":")
    axes[0].set_xlabel("closed-loop bandwidth max|eig A_cl| [rad/s]")
    axes[0].set_ylabel("certified gamma above the infimum of (44) [%]")
    axes[0].set_title("gamma against the fastest mode", fontsize=10)
    axes[1].set_ylabel("gain norm [1/s or 1/s^2]")
    axes[1].set_title("state-feedback and observer gains", fontsize=10)
    axes[2].set_ylabel("cond P1 and ||L|| / 1e4 [-, 1/s^2]")
    axes[2].set_title(f"cond P2 <= {max(r['P2'] for r in rows):.3f} on every row", fontsize=10)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(ScalarFormatter())
            axis.set_minor_formatter(plt.NullFormatter())
    for ax in axes[1:]:
        ax.set_xlabel("certified gamma above the infimum of (44) [%]")
    fig.suptitle("zasadzinski-2dof: certified gamma against conditioning (every point proven by check)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def unimodality(fine: int = 400, coarse: int = 15) -> None:
    """gamma*(mu) on grids over [mu_opt / MU_RANGE, mu_opt MU_RANGE]: by the predictor (fine) and by
    the SDP chain (SDP44 + SDP45s, Brent root per mu; coarse), and their local minima."""
    import math
    from scipy import optimize

    from problems.catalog import load_spec
    from synth import robot_ofb as R
    from synth.backends import SolveOptions, check_backend

    spec = R.parse_spec(load_spec("zasadzinski-2dof"))
    em, kap = R.error_model(spec), R.lipschitz_bounds(spec)
    a44 = R.ari44(em)
    gamma_inf = spec.nu / math.sqrt(1.0 - spec.nu ** 2)
    pred = R.Predictor(spec, em, a44, kap, gamma_inf)
    lo, hi = pred.mu_log_bounds
    mus = np.exp(np.linspace(lo, hi, fine))
    roots = np.array([pred.boundary(m) or np.nan for m in mus])
    finite = np.isfinite(roots)
    inner = roots[finite]
    minima = int(np.sum((inner[1:-1] < inner[:-2]) & (inner[1:-1] < inner[2:])))
    steps = np.sign(np.diff(inner))
    print(f"predictor, {fine} points: admissible mu in [{mus[finite][0]:.4g}, {mus[finite][-1]:.4g}] "
          f"(gamma*(mu) <= {R.GAMMA_HI_MAX:g}), local minima {minima}, sign changes of the slope "
          f"{int(np.sum(steps[1:] != steps[:-1]))}, min gamma* {np.nanmin(roots):.10f} at mu {mus[np.nanargmin(roots)]:.5f}")
    solver = check_backend(SolveOptions("cvxpy"), R.KIND.backends, R.KIND.name)
    sdps = R.InnerSdps(a44, spec.n, spec.lmi_margin, "cvxpy", solver)
    grid = np.exp(np.linspace(math.log(1.8), math.log(20.0), coarse))
    values = []
    for m in grid:
        g_pred = pred.boundary(m)
        f = lambda g: R.sdp_excess(sdps, pred, g, m)                  # noqa: E731
        g_sdp = optimize.brentq(f, g_pred * 0.999, g_pred * 1.001, xtol=1e-14, rtol=1e-10)
        values.append(g_sdp)
        print(f"  mu {m:8.4f}  gamma* SDP {g_sdp:.9f}  predictor {g_pred:.9f}  rel diff {g_sdp / g_pred - 1:+.1e}")
    v = np.array(values)
    print(f"SDP grid: local minima {int(np.sum((v[1:-1] < v[:-2]) & (v[1:-1] < v[2:])))}, SDP solves {sdps.solves}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--picos", action="store_true", help="also the PICOS/CVXOPT route")
    parser.add_argument("--tradeoff", action="store_true", help="the gamma-conditioning table")
    parser.add_argument("--plot", default=None, help="with --tradeoff: write the curve to this PNG")
    parser.add_argument("--unimodal", action="store_true", help="gamma*(mu) on fine and coarse grids")
    parser.add_argument("--save-rows", default=None, help="with --tradeoff: write the rows as JSON")
    parser.add_argument("--rows", default=None, help="with --tradeoff: re-plot rows saved by --save-rows")
    args = parser.parse_args(argv)
    from problems import catalog

    if args.tradeoff:
        rows = tradeoff_rows() if not args.rows else __import__("json").loads(open(args.rows).read())
        print_tradeoff(rows)
        if args.save_rows:
            with open(args.save_rows, "w") as handle:
                __import__("json").dump(rows, handle)
        if args.plot:
            plot_tradeoff(rows, args.plot)
        return 0
    if args.unimodal:
        unimodality()
        return 0

    backends = ["cvxpy"] + (["picos"] if args.picos else [])
    problems = [p for p in ("zasadzinski-2dof", "zasadzinski-2dof-tuned") if p in catalog.CATALOG]
    print(f"{'backend':8} {'problem':24} {'SDP44 ms':>9} {'SDP45s ms':>9} {'1st SDP44':>9} {'synth ms':>9} "
          f"{'SDPs':>5} {'synth/SDP44':>11}  gamma")
    for backend in backends:
        t44, t45, first = one_sdp_times(backend, args.repeats)
        for problem in problems:
            total, cert = synthesis(problem, backend, max(1, args.repeats // 2))
            print(f"{backend:8} {problem:24} {1e3 * t44:9.1f} {1e3 * t45:9.1f} {1e3 * first:9.1f} {1e3 * total:9.0f} "
                  f"{cert.get('sdp_solves', 0):5d} {total / t44:11.1f}  {cert.get('gamma'):.10f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
