"""The synthesis kind `tcsc-placement`: spec, synthesis, certificate and its numpy re-check.

docs/tcsc.md, section 7. A spec names a MATPOWER case (a shipped name, or a path on this
machine; `synth.grid.cases`) with the sha256 of its text, the TCSC's X_L and X_C, the zones,
the paper's fixed insertions to report, the zones to place in, the candidate branches and the
number of devices (Lakdja, "Transit power control using thyristor controlled series
capacitors (TCSC)", sections 5.2-5.4, is the catalog problem `lakdja-ieee57-tcsc`).

`synthesize` solves the base case, the adjoint sensitivity, every (branch, zone) NLP
(`synth.tcsc.placement`), the paper's insertions, the optional several-device placement
(`synth.tcsc.multi`), and re-solves the best placement of the controller's zone from the
case's own start. `check` re-solves the certified placement from the published numbers alone
and returns the margins that decide "proven".
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Mapping

import numpy as np

from synth.backends import ERROR, OPTIMAL, SolveOptions, SolverReport
from synth.errors import SpecError
from synth.grid.admittance import build_admittance
from synth.grid.cases import is_shipped, load_checked_case, load_grid, shipped_cases
from synth.grid.network import Grid, grid_from_case
from synth.grid.powerflow import make_sbus, recheck_mismatch_pu, solve_power_flow
from synth.grid.sensitivity import loss_sensitivity
from synth.kinds import Kind, Synthesis
from synth.proof import Proof, at_most
from synth.spec import added_field, check_fields, choice, number
from synth.tcsc.device import (ALPHA_BLOCKED_DEG, ALPHA_FULL_CONDUCTION_DEG, RESONANCE_TOLERANCE_DEG, TcscZone,
                               resonance_angles_deg, standard_resonance_angles_deg, tcsc_reactance_pu)
from synth.tcsc.multi import place_devices
from synth.tcsc.placement import (MISMATCH_BOUND_PU, NR_MAX_ITER, NR_TOL_PU, PlacementContext, insert_fixed,
                                  place_all, predicted_loss_change_admittance_mw, predicted_loss_change_mw,
                                  ranking_agreement, solve_compensated)
from synth.tcsc.screening import FIRST_ORDER_STEP_LIMIT as SCREENING_FIRST_ORDER_STEP_LIMIT
from synth.tcsc.screening import FLOOR_MW as SCREENING_FLOOR_MW
from synth.tcsc.screening import KAPPA as SCREENING_KAPPA
from synth.tcsc.screening import KAPPA_FIRST_ORDER as SCREENING_KAPPA_FIRST_ORDER
from synth.tcsc.screening import place_screened

SOLVER_NAME = "newton-raphson+brentq"
RANKING_LENGTH = 10
MAX_DEVICES = 10
MAX_JOBS = 64


@dataclasses.dataclass(frozen=True)
class Insertion:
    """A TCSC at a fixed firing angle on a branch named by its IEEE bus numbers."""
    from_bus: int
    to_bus: int
    zone: str
    alpha_deg: float


@dataclasses.dataclass(frozen=True)
class TcscPlacementSpec:
    case: str
    case_sha256: str        # sha256 of the case file's text: the digest covers the grid, not a name
    s_base_mva: float
    x_l_pu: float
    x_c_pu: float
    zones: tuple[TcscZone, ...]
    insertions: tuple[Insertion, ...]
    place_in_zones: tuple[str, ...]
    candidates: str | tuple[tuple[int, int], ...]
    devices: int
    # added later, outside the digest while at their defaults (synth.spec.added_field):
    q_limits: bool = added_field(False)       # PV -> PQ switching in every power flow of the placement
    screening: str = added_field("auto")      # "auto", "exhaustive" or "screened" (section 6)

    def zone(self, name: str) -> TcscZone:
        return next(z for z in self.zones if z.name == name)


_REQUIRED = {"kind", "case", "x_l_pu", "x_c_pu", "zones", "place_in_zones"}
_OPTIONAL = {"s_base_mva", "insertions", "candidates", "devices", "case_sha256", "q_limits", "screening"}
SCREENING_CHOICES = ("auto", "exhaustive", "screened")
# "auto" screens when the placement has more (branch, zone) NLPs than this: the catalog problem
# on case57 (126) and the same spec on case118 (350) stay exhaustive.
AUTO_SCREENING_PAIRS = 400
# the screened placement guarantees this many of the best branches per zone (the ranking's head)
SCREENING_KEEP = 1


def check_no_local_files(raw: Mapping) -> None:
    """For specs from the network: `case` must name a shipped grid, never a path on this machine.

    Raises
    ------
    SpecError
        Field ``case``, when it is a string that is not a shipped case's name.
    """
    if isinstance(raw, dict) and isinstance(raw.get("case"), str) and not is_shipped(raw["case"]):
        raise SpecError("case", f"only shipped cases are accepted here ({', '.join(shipped_cases())}); "
                                f"got {raw['case']!r}")


def parse_spec(raw: Mapping) -> TcscPlacementSpec:
    """The typed spec of a raw JSON spec; the case is loaded so branch names are checked against it.

    Parameters
    ----------
    raw : Mapping
        Fields ``kind``, ``case``, ``x_l_pu``, ``x_c_pu``, ``zones``, ``place_in_zones``, and
        optionally ``s_base_mva``, ``insertions``, ``candidates``, ``devices``, ``case_sha256``,
        ``q_limits`` (bool: generator reactive limits in every power flow of the placement) and
        ``screening`` ("auto", "exhaustive", "screened": section 6).

    Returns
    -------
    TcscPlacementSpec

    Raises
    ------
    SpecError
        Naming the field: unknown or missing fields, a case that cannot be read or whose
        content changed (``case_sha256``), numbers out of range, a zone containing a resonance
        of eq. 5 or ending within `RESONANCE_TOLERANCE_DEG` of one, a branch the case does not
        have, more devices than candidates.
    """
    check_fields(raw, "", _REQUIRED, _OPTIONAL)
    if raw["kind"] != KIND.name:
        raise SpecError("kind", f"expected {KIND.name!r}, got {raw['kind']!r}")
    if not isinstance(raw["case"], str) or not raw["case"].strip():
        raise SpecError("case", "expected a shipped case name (e.g. case57) or a path to a MATPOWER .m file")
    if raw.get("case_sha256") is not None and not isinstance(raw["case_sha256"], str):
        raise SpecError("case_sha256", "expected the hex sha256 of the case file")
    matpower_case = load_checked_case(raw["case"], raw.get("case_sha256"))
    grid, case_sha256 = grid_from_case(matpower_case), matpower_case.sha256
    s_base = number(raw.get("s_base_mva", grid.base_mva), "s_base_mva", low=0.0, low_open=True)
    if s_base != grid.base_mva:
        raise SpecError("s_base_mva", f"{s_base} MVA differs from the case's baseMVA {grid.base_mva}")
    x_l = number(raw["x_l_pu"], "x_l_pu", low=0.0, low_open=True)
    x_c = number(raw["x_c_pu"], "x_c_pu", low=0.0, low_open=True)

    if not isinstance(raw["zones"], list) or not raw["zones"]:
        raise SpecError("zones", "expected a non-empty list of {name, alpha_deg, alpha_min_deg, alpha_max_deg}")
    zones = []
    for i, z in enumerate(raw["zones"]):
        where = f"zones[{i}]"
        check_fields(z, where, {"name", "alpha_deg", "alpha_min_deg", "alpha_max_deg"})
        if not isinstance(z["name"], str) or not z["name"]:
            raise SpecError(f"{where}.name", "expected a non-empty string")
        if any(z["name"] == other.name for other in zones):
            raise SpecError(f"{where}.name", f"zone {z['name']!r} is defined twice")
        low = number(z["alpha_min_deg"], f"{where}.alpha_min_deg", low=ALPHA_FULL_CONDUCTION_DEG,
                       high=ALPHA_BLOCKED_DEG)
        high = number(z["alpha_max_deg"], f"{where}.alpha_max_deg", low=low, high=ALPHA_BLOCKED_DEG)
        if high == low:
            raise SpecError(f"{where}.alpha_max_deg", "must be larger than alpha_min_deg")
        nominal = number(z["alpha_deg"], f"{where}.alpha_deg", low=low, high=high)
        zone = TcscZone(z["name"], nominal, low, high)
        distance = zone.resonance_distance_deg(x_l, x_c)
        if distance <= 0:
            raise SpecError(where, f"[{low}, {high}] deg contains the resonance of eq. 5 at "
                                   f"{resonance_angles_deg(x_l, x_c)[0]:.4f} deg (X_TCSC infinite)")
        if distance < RESONANCE_TOLERANCE_DEG:
            raise SpecError(where, f"[{low}, {high}] deg ends {distance:.4g} deg from the resonance of eq. 5 "
                                   f"at {resonance_angles_deg(x_l, x_c)[0]:.4f} deg; keep at least "
                                   f"{RESONANCE_TOLERANCE_DEG:g} deg away")
        zones.append(zone)
    names = [z.name for z in zones]

    def branch_of(entry_from, entry_to, where):
        f = number(entry_from, f"{where}.from_bus", integer=True)
        t = number(entry_to, f"{where}.to_bus", integer=True)
        try:
            return grid.find_branch(f, t), f, t
        except SpecError as exc:
            raise SpecError(where, exc.reason) from None

    raw_insertions = raw.get("insertions", [])
    if not isinstance(raw_insertions, list):
        raise SpecError("insertions", "expected a list of {from_bus, to_bus, zone, alpha_deg}")
    insertions = []
    for i, entry in enumerate(raw_insertions):
        where = f"insertions[{i}]"
        check_fields(entry, where, {"from_bus", "to_bus", "zone", "alpha_deg"})
        _, f, t = branch_of(entry["from_bus"], entry["to_bus"], where)
        zone_name = choice(entry["zone"], f"{where}.zone", tuple(names))
        zone = zones[names.index(zone_name)]
        alpha = number(entry["alpha_deg"], f"{where}.alpha_deg", low=zone.alpha_min_deg,
                         high=zone.alpha_max_deg)
        insertions.append(Insertion(f, t, zone_name, alpha))

    place = raw["place_in_zones"]
    if not isinstance(place, list) or not place:
        raise SpecError("place_in_zones", "expected a non-empty list of zone names")
    place = tuple(choice(p, f"place_in_zones[{i}]", tuple(names)) for i, p in enumerate(place))
    if len(set(place)) != len(place):
        raise SpecError("place_in_zones", "a zone is listed twice")

    candidates = raw.get("candidates", "lines")
    if isinstance(candidates, str):
        candidates = choice(candidates, "candidates", ("lines", "all"))
    elif isinstance(candidates, list) and candidates:
        pairs = []
        for i, pair in enumerate(candidates):
            if not isinstance(pair, list) or len(pair) != 2:
                raise SpecError(f"candidates[{i}]", "expected [from_bus, to_bus]")
            _, f, t = branch_of(pair[0], pair[1], f"candidates[{i}]")
            pairs.append((f, t))
        candidates = tuple(pairs)
    else:
        raise SpecError("candidates", "expected 'lines', 'all' or a non-empty list of [from_bus, to_bus]")
    devices = number(raw.get("devices", 1), "devices", low=1, high=MAX_DEVICES, integer=True)
    q_limits = raw.get("q_limits", False)
    if not isinstance(q_limits, bool):
        raise SpecError("q_limits", f"expected true or false, got {q_limits!r}")
    screening = choice(raw.get("screening", "auto"), "screening", SCREENING_CHOICES)
    spec = TcscPlacementSpec(raw["case"], case_sha256, s_base, x_l, x_c, tuple(zones), tuple(insertions),
                             place, candidates, devices, q_limits, screening)
    if devices > len(candidate_branches(grid, spec)):
        raise SpecError("devices", f"{devices} devices but only {len(candidate_branches(grid, spec))} candidate branches")
    return spec


def candidate_branches(grid: Grid, spec: TcscPlacementSpec) -> list[int]:
    """Branch indices to place on: every in-service line that is not a transformer ('lines'),
    every in-service branch ('all'), or the listed ones."""
    if spec.candidates == "lines":
        return [int(k) for k in np.flatnonzero(grid.branch_on & ~grid.is_transformer)]
    if spec.candidates == "all":
        return [int(k) for k in np.flatnonzero(grid.branch_on)]
    return [grid.find_branch(f, t) for f, t in spec.candidates]


class _Progress:
    """options.report for the CLI and the service, throttled to one report per tenth of a stage
    (and its end), plus a tqdm bar on stderr when it is a terminal. Every report carries the
    stage's known total."""

    def __init__(self, options: SolveOptions):
        self.options = options
        self.bar = None
        self.stage = None
        self.last_tenth = -1

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage != self.stage:
            self.close()
            self.stage, self.last_tenth = stage, -1
            if sys.stderr.isatty():
                from tqdm import tqdm
                self.bar = tqdm(total=total, desc=f"TCSC {stage}", leave=False)
        if self.bar is not None:
            self.bar.total = total
            self.bar.n = done
            self.bar.refresh()
        tenth = (10 * done) // max(total, 1)
        if tenth > self.last_tenth or done >= total:
            if done >= total and self.last_tenth == 10:
                return
            self.last_tenth = 10 if done >= total else tenth
            self.options.report(stage, done, total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _screens(spec: TcscPlacementSpec, pairs: int) -> bool:
    return spec.screening == "screened" or (spec.screening == "auto" and pairs > AUTO_SCREENING_PAIRS)


def _with_devices(grid: Grid, branches, x_tcsc_pu) -> np.ndarray:
    x = grid.x_pu.copy()
    for k, xk in zip(branches, x_tcsc_pu):
        x[int(k)] += float(xk)
    return x


def _resolved(grid: Grid, spec: TcscPlacementSpec, x_pu: np.ndarray):
    """The power flow with the devices' reactances from the case's own start, and its residual
    recomputed in numpy from a fresh Y_bus (for the classification it ended with)."""
    result = solve_power_flow(grid, x_pu=x_pu, tol_pu=NR_TOL_PU, max_iter=NR_MAX_ITER,
                              enforce_q_limits=spec.q_limits, raise_on_failure=False)
    if not result.converged:
        return result, math.inf
    return result, recheck_mismatch_pu(grid, x_pu, result.v, limited_gens=result.q_limited_gens,
                                       qg_pu=result.qg_pu)


def synthesize(spec: TcscPlacementSpec, options: SolveOptions) -> Synthesis:
    """Base case, adjoint sensitivity, every (branch, zone) NLP (or the screened placement of
    section 6), the paper's insertions, the optional multi-device placement, and the re-solve of
    the certified devices.

    Parameters
    ----------
    spec : TcscPlacementSpec
    options : SolveOptions
        Backend "scipy" (or None); ``jobs`` worker processes for the exhaustive NLPs; ``report``
        for progress.

    Returns
    -------
    Synthesis
        controller {from_bus, to_bus, alpha_deg, zone, x_tcsc_pu, branch_index, p_setpoint_mw}
        of the first device and ``devices`` (every device's such record: one, or `spec.devices`);
        certificate with the base case, ranking, best per zone, insertions, sensitivity
        agreement, zones, the screening report when screened, the multi-device placement when
        asked; ``losses_mw`` is that of all the controller's devices together.
    """
    if options.backend not in (None, "scipy"):
        raise SpecError("backend", f"kind {KIND.name} supports backends scipy; got {options.backend!r}")
    if options.solver not in (None, SOLVER_NAME):
        raise SpecError("solver", f"kind {KIND.name} uses {SOLVER_NAME}; got {options.solver!r}")
    start = time.perf_counter()
    grid = load_grid(spec.case, spec.case_sha256)
    base = solve_power_flow(grid, tol_pu=NR_TOL_PU, max_iter=NR_MAX_ITER, enforce_q_limits=spec.q_limits)
    # the paper's setting: Newton from a flat start until the mismatch is below 1e-4
    base_paper_tol = solve_power_flow(grid, tol_pu=1e-4, max_iter=NR_MAX_ITER, vm0_pu=np.ones(grid.n_bus),
                                      va0_rad=np.zeros(grid.n_bus))
    base_adm = build_admittance(grid)
    context = PlacementContext(grid, base.v, make_sbus(grid), grid.x_pu.copy(), spec.x_l_pu, spec.x_c_pu,
                               spec.q_limits)
    if spec.q_limits:
        flow = solve_compensated(context, base_adm, base.v)
        sensitivity = loss_sensitivity(grid, base_adm, flow.v, flow.jacobian, positions=flow.positions)
    else:
        flow = None
        sensitivity = loss_sensitivity(grid, base_adm, base.v)

    candidates = candidate_branches(grid, spec)
    tasks = [(k, spec.zone(name)) for name in spec.place_in_zones for k in candidates]
    progress = _Progress(options)
    placement_start = time.perf_counter()
    screening_report = None
    try:
        if _screens(spec, len(tasks)):
            results, reports, timings = place_screened(
                context, candidates, [spec.zone(name) for name in spec.place_in_zones], keep=SCREENING_KEEP,
                jobs=min(max(1, options.jobs), MAX_JOBS), progress=progress)
            screening_report = {"zones": [r.to_dict() for r in reports], **timings, "keep": SCREENING_KEEP,
                                "kappa": SCREENING_KAPPA, "floor_mw": SCREENING_FLOOR_MW,
                                "kappa_first_order": SCREENING_KAPPA_FIRST_ORDER,
                                "first_order_step_limit_pu": SCREENING_FIRST_ORDER_STEP_LIMIT,
                                "exact_nlps": sum(r.exact for r in reports),
                                "screened_out": sum(r.screened_out for r in reports)}
        else:
            # The process count is an execution option (SolveOptions.jobs), not part of the problem.
            results = place_all(context, tasks, jobs=min(max(1, options.jobs), MAX_JOBS),
                                progress=lambda done, total: progress("placement", done, total))
    finally:
        progress.close()
    placement_s = time.perf_counter() - placement_start

    ranking, best_per_zone, agreement = [], {}, {}
    positions = flow.positions if flow is not None else None
    for name in spec.place_in_zones:
        in_zone = [r for r in results if r.zone == name and r.solved]
        in_zone.sort(key=lambda r: r.losses_mw)
        ranking.extend(in_zone[:RANKING_LENGTH])
        if in_zone:
            best_per_zone[name] = in_zone[0]
            branches = [r.branch for r in in_zone]
            actual = np.array([r.losses_mw - base.losses_mw for r in in_zone])
            by_reactance = predicted_loss_change_mw(sensitivity, branches, spec.zone(name),
                                                    spec.x_l_pu, spec.x_c_pu)
            by_admittance = predicted_loss_change_admittance_mw(grid, base_adm, sensitivity, branches,
                                                                spec.zone(name), spec.x_l_pu, spec.x_c_pu,
                                                                positions=positions)
            agreement[name] = {"reactance": ranking_agreement(by_reactance, actual, RANKING_LENGTH),
                               "admittance": ranking_agreement(by_admittance, actual, RANKING_LENGTH)}
    unsolved = [r for r in results if not r.solved]
    insertions = [insert_fixed(context, grid.find_branch(i.from_bus, i.to_bus), i.zone, i.alpha_deg)
                  for i in spec.insertions]
    multi = None
    # the artifact's controller is the best line of the paper's capacitive zone; a spec placing
    # only in other zones gets its first placed zone
    controller_zone = "capacitive" if "capacitive" in spec.place_in_zones else spec.place_in_zones[0]
    if spec.devices > 1 and controller_zone in best_per_zone:
        # at grid scale the greedy's candidates are the branches the screening solved exactly
        shortlist = candidates if screening_report is None else sorted(
            {r.branch for r in results if r.zone == controller_zone and r.solved})
        multi = place_devices(context, shortlist, spec.zone(controller_zone), spec.devices, results)

    # the certified devices: the multi-device placement, or the best single placement of the
    # controller's zone
    best = best_per_zone.get(controller_zone)
    if multi is not None:
        placed = [(k, f, t, a, x) for k, f, t, a, x in zip(multi.branches, multi.from_bus, multi.to_bus,
                                                           multi.alpha_deg, multi.x_tcsc_pu)]
    elif best is not None:
        placed = [(best.branch, best.from_bus, best.to_bus, best.alpha_deg, best.x_tcsc_pu)]
    else:
        placed = []
    # the re-check: the devices solved again from the case's own start point by the plain power
    # flow, and its residual recomputed in numpy from a fresh Y_bus
    if placed:
        check_flow, mismatch = _resolved(grid, spec, _with_devices(grid, [p[0] for p in placed], [p[4] for p in placed]))
        solver_status = OPTIMAL if len(best_per_zone) == len(spec.place_in_zones) else ERROR
    else:
        check_flow, mismatch, solver_status = None, math.inf, ERROR

    zones_report = []
    for z in spec.zones:
        x_lo, x_hi = z.reactance_range_pu(spec.x_l_pu, spec.x_c_pu)
        zones_report.append({"name": z.name, "alpha_deg": z.alpha_deg, "alpha_min_deg": z.alpha_min_deg,
                             "alpha_max_deg": z.alpha_max_deg, "x_min_pu": x_lo, "x_max_pu": x_hi,
                             "x_nominal_pu": tcsc_reactance_pu(z.alpha_deg, spec.x_l_pu, spec.x_c_pu),
                             "reactance_sign": z.reactance_sign(spec.x_l_pu, spec.x_c_pu),
                             "resonance_distance_deg": z.resonance_distance_deg(spec.x_l_pu, spec.x_c_pu)})
    controller = {}
    certificate = {
        "base_losses_mw": base.losses_mw, "base_losses_mvar": base.losses_mvar,
        "base_iterations": base.iterations, "base_iterations_flat_start_at_1e-4": base_paper_tol.iterations,
        "base_losses_flat_start_at_1e-4_mw": base_paper_tol.losses_mw,
        "ranking": [r.to_dict() for r in ranking],
        "best_per_zone": {name: r.to_dict() for name, r in best_per_zone.items()},
        "paper_insertions": [i.to_dict() for i in insertions],
        "sensitivity": {"adjoint_solve_s": sensitivity.solve_s, **{
            name: a for name, a in agreement.items()}},
        "zones": zones_report,
        "resonance_angles_deg": resonance_angles_deg(spec.x_l_pu, spec.x_c_pu),
        "standard_formula_resonance_angles_deg": standard_resonance_angles_deg(spec.x_l_pu, spec.x_c_pu),
        "unsolved": [{"zone": r.zone, "from_bus": r.from_bus, "to_bus": r.to_bus, "reason": r.reason}
                     for r in unsolved],
        "candidates": len(candidates), "placements_solved": len(results) - len(unsolved),
        "placement_s": placement_s,
        "placement_method": "exhaustive" if screening_report is None else "screened",
    }
    if spec.q_limits:
        certificate["q_limits"] = True
        certificate["base_q_limited_generators"] = [int(g) for g in base.q_limited_gens]
    if screening_report is not None:
        certificate["screening"] = screening_report
    if placed:
        ok = check_flow.converged
        devices = [{"from_bus": f, "to_bus": t, "alpha_deg": a, "zone": controller_zone, "x_tcsc_pu": x,
                    "branch_index": k, "p_setpoint_mw": float(check_flow.branch_pf_mw[k]) if ok else math.nan}
                   for k, f, t, a, x in placed]
        controller = {**devices[0], "devices": devices}
        certificate.update({
            "losses_mw": check_flow.losses_mw, "losses_mvar": check_flow.losses_mvar,
            "loss_reduction_mw": base.losses_mw - check_flow.losses_mw,
            "loss_reduction_pct": 100.0 * (base.losses_mw - check_flow.losses_mw) / base.losses_mw,
            "iterations": check_flow.iterations, "max_mismatch_pu": mismatch,
        })
        if spec.q_limits:
            certificate["q_limited_generators"] = [int(g) for g in check_flow.q_limited_gens]
    else:
        certificate.update({"losses_mw": math.nan, "losses_mvar": math.nan, "iterations": 0,
                            "max_mismatch_pu": math.inf})
    if multi is not None:
        certificate["multi_device"] = multi.to_dict()
    total_iterations = sum(r.iterations for r in results)
    raw = (f"{len(results) - len(unsolved)}/{len(results)} placements solved"
           + (f"; {len(unsolved)} without a power-flow solution" if unsolved else "")
           + (f"; {screening_report['screened_out']} (branch, zone) pairs screened out"
              if screening_report is not None else ""))
    report = SolverReport("scipy", SOLVER_NAME, time.perf_counter() - start, total_iterations, raw,
                          solver_status)
    return Synthesis(status=solver_status, controller=controller, certificate=certificate, solver=report)


def _devices(controller: Mapping) -> list[Mapping]:
    """The controller's devices: its `devices` list, or (an artifact from before that list) the
    controller itself as the one device."""
    devices = controller.get("devices")
    if devices is None:
        return [controller]
    if not isinstance(devices, list) or not devices:
        raise SpecError("controller.devices", "expected a non-empty list of devices")
    return devices


def check(spec: TcscPlacementSpec, controller: Mapping, certificate: Mapping) -> Proof:
    """The certified devices re-solved from the published numbers.

    Every device's reactance X(alpha) on its branch, inside its zone, the branches distinct; the
    power flow with all of them from the case's own start (with the generators' Q limits when
    the spec asks), its residual recomputed in numpy from a fresh Y_bus, and the losses it gives
    equal to the certified ones and to the placement's own (the single NLP, or the joint
    multi-device optimum); plus the residuals the placement reported for its ranking and for
    the paper's insertions.

    Returns
    -------
    Proof
        One margin per claim (`synth.proof`); proven when all are negative.

    Raises
    ------
    SpecError
        ``controller.branch_index`` or ``controller.zone`` (of any device) not of this spec.
    """
    grid = load_grid(spec.case, spec.case_sha256)
    devices = _devices(controller)
    margins, branches, reactances = [], [], []
    for i, device in enumerate(devices):
        where = "controller" if len(devices) == 1 and "devices" not in controller else f"controller.devices[{i}]"
        k = int(device["branch_index"])
        if not 0 <= k < grid.n_branch:
            raise SpecError(f"{where}.branch_index", f"must be a branch of {spec.case} (0..{grid.n_branch - 1})")
        zone = spec.zone(device["zone"]) if device["zone"] in [z.name for z in spec.zones] else None
        if zone is None:
            raise SpecError(f"{where}.zone", f"not a zone of the spec: {device['zone']!r}")
        alpha = float(device["alpha_deg"])
        x_tcsc = float(device["x_tcsc_pu"])
        x_of_alpha = float(tcsc_reactance_pu(alpha, spec.x_l_pu, spec.x_c_pu))
        label = "" if len(devices) == 1 else f" of device {i} ({device['from_bus']}-{device['to_bus']})"
        margins += [
            at_most(f"|X(alpha) - x_tcsc|{label} (pu)", abs(x_of_alpha - x_tcsc), 1e-9 * max(1.0, abs(x_tcsc))),
            at_most(f"firing angle{label} at most the zone's maximum (deg)", alpha, zone.alpha_max_deg, slack=1e-9),
            at_most(f"firing angle{label} at least the zone's minimum (deg)", zone.alpha_min_deg, alpha, slack=1e-9),
        ]
        branches.append(k)
        reactances.append(x_tcsc)
    margins.append(at_most("devices on the same branch", len(branches) - len(set(branches)), 0, slack=0.5))
    # the controller's own fields are its first device's (what a reader of one device uses)
    differing = sum(controller.get(name) != value for name, value in devices[0].items())
    margins.append(at_most("controller fields differing from devices[0]", differing, 0, slack=0.5))
    solution, mismatch = _resolved(grid, spec, _with_devices(grid, branches, reactances))
    losses = solution.losses_mw if solution.converged else math.nan
    reported = [r["max_mismatch_pu"] for r in certificate.get("ranking", [])]
    reported += [i["max_mismatch_pu"] if i.get("converged") else math.inf
                 for i in certificate.get("paper_insertions", [])]
    if len(devices) > 1:
        placement_losses = float(certificate["multi_device"]["losses_mw"])
        what = "the joint multi-device optimum"
    else:
        placement_losses = float(certificate["best_per_zone"][devices[0]["zone"]]["losses_mw"])
        what = "the placement NLP"
    margins = [
        at_most("power-flow residual of the placement (pu)", mismatch, MISMATCH_BOUND_PU),
        at_most("|losses - certified losses| (MW)", abs(losses - float(certificate["losses_mw"])), 1e-6),
        at_most(f"|losses of {what} - re-solved losses| (MW)", abs(losses - placement_losses), 1e-6),
    ] + margins
    if reported:
        margins.append(at_most("largest residual reported by the placement (pu)", max(reported), MISMATCH_BOUND_PU))
    return Proof.of(margins)


KIND = Kind(
    name="tcsc-placement",
    summary="optimal TCSC placement by active losses on a MATPOWER grid (Lakdja)",
    backends=("scipy",),
    parse_spec=parse_spec, synthesize=synthesize, check=check,
    refuse_local_files=check_no_local_files,
    key_figures=("certificate.losses_mw",),
)
