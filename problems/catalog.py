"""The catalog of named problems: name -> a function returning the problem's spec (plain JSON),
and the verification scenario that belongs to the problem.

Specs are built by functions in the plant modules so that derived numbers (bounds of a robot,
vertices of a T-S model) are computed from the plant, not typed in twice. A spec holds only what
the synthesis depends on (its digest covers nothing else); what verification simulates -- the
plant, initial states, disturbances, horizons -- is the entry's `scenario`, read by `verify`.

`resolve(name_or_spec)` turns what a user typed (a catalog name, a spec file, a spec dict) into
the raw spec that `synth.pipeline.solve` takes; `solve` does both.
"""
from __future__ import annotations

import copy
import dataclasses
import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from synth.errors import SpecError, UnknownProblemError


@dataclasses.dataclass(frozen=True)
class Entry:
    factory: str        # "module:function" returning the spec dict
    kind: str
    description: str
    scenario: dict = dataclasses.field(default_factory=dict)   # what verify simulates (kind-specific)
    # "module:function" (spec, overrides) -> spec: what the problem's own fields become when the
    # overrides re-target it (fields that belong to the problem's data, e.g. insertions on named
    # buses of its grid, and the name the re-targeted problem is stored under)
    retarget: str | None = None


def _merabet_scenario() -> dict:
    from problems.merabet import scenario

    return scenario()


def _puma_scenario() -> dict:
    from problems.puma560 import scenario

    return scenario()


def _he_baxter_scenario() -> dict:
    from problems.he_baxter import SCENARIO

    return copy.deepcopy(SCENARIO)


CATALOG = {
    "hinf-sf-4state": Entry("problems.lti_examples:four_state_spec", "hinf-state-feedback",
                            "H-infinity state feedback of a 4-state two-mass plant (generic Riccati LMI)"),
    "hinf-ofb-2mass": Entry("problems.lti_examples:two_mass_output_feedback_spec", "hinf-output-feedback",
                            "H-infinity dynamic output feedback of the two-mass plant from the non-collocated "
                            "position (full-order LMI)"),
    "zasadzinski-2dof": Entry(
        "problems.robot2dof:zasadzinski_spec", "robot-reduced-order-ofb",
        "Reduced-order output feedback for a 2-DOF robot (Zasadzinski et al., ARIs (44)-(45))",
        # verify/robot_ofb.py reads this (its docstring says what each number does): the Pelican arm
        # tracking q_d = centre + amplitude sin(omega t); sin^2 torque pulses, one per link, sized to
        # spend `budget` of the certified energy budget; an initial error along `direction` at
        # V(X(0)) = v_fraction V_max. docs/zasadzinski.md, "The robot and the scenarios".
        scenario={
            "arm": "pelican",
            "reference": {"centre_rad": [0.3, 0.6], "amplitude_rad": [0.5, 0.4], "omega_rad_s": [1.0, 1.2]},
            "perturbations": {"start_s": [2.0, 4.0], "width_s": 1.5, "budget": 0.8, "horizon_s": 30.0},
            "initial_error": {"direction": [1.0, -1.0, 0.5, 0.5], "v_fraction": 0.5, "horizon_s": 30.0},
            "dt_s": 0.005,
        }),
    "zerar-ts-case1": Entry("problems.zerar:case1_spec", "ts-hinf-dofc",
                            "T-S fuzzy H-infinity dynamic output feedback on Zerar's plant eq. 31, weights eq. 32",
                            {"plant": "zerar-eq31", "initial_state": [1.0, -1.0]}),
    "zerar-ts-case2": Entry("problems.zerar:case2_spec", "ts-hinf-dofc",
                            "T-S fuzzy H-infinity dynamic output feedback on Zerar's plant eq. 31, weights eq. 33",
                            {"plant": "zerar-eq31", "initial_state": [1.0, -1.0]}),
    "zerar-pdc-hinf": Entry("problems.zerar_pdc:pdc_example_spec", "ts-pdc-state-feedback",
                            "T-S PDC state feedback, H-infinity (matched load disturbance, Tuan relaxation) "
                            "on Zerar's plant eq. 31",
                            {"plant": "zerar-eq31", "initial_states": [[1.0, -1.0], [-2.0, 1.5], [3.0, 0.0]],
                             "horizon_s": 20.0}),
    "merabet-2link": Entry("problems.merabet:paper_spec", "fl-dob-hgo",
                           "Feedback linearisation + PID disturbance observer + high-gain observer, "
                           "2-link arm, the paper's gains certified (Merabet)",
                           _merabet_scenario()),
    "merabet-2link-lmi": Entry("problems.merabet:lmi_spec", "fl-dob-hgo",
                               "The same loop with the error poles and observer gains designed by LMIs "
                               "(pole regions, largest tolerated Lipschitz constant)",
                               _merabet_scenario()),
    "puma560-afsmc": Entry("problems.puma560:afsmc_spec", "afsmc-hgo",
                           "Adaptive fuzzy sliding mode + high-gain observer, PUMA 560 joints 1-3: "
                           "ultimate bound D certified, Table 1's three controllers simulated",
                           _puma_scenario()),
    "lakdja-ieee57-tcsc": Entry("problems.lakdja:spec", "tcsc-placement",
                                "Optimal TCSC placement by losses on the IEEE 57-bus grid (Lakdja, TCSC transit power control)",
                                retarget="problems.lakdja:retarget"),
    "tahoun-ncs-dropout": Entry("problems.tahoun:spec", "ncs-adaptive-dropout",
                                "Sampling period under packet dropout on both links: Tahoun's adaptive bounds "
                                "(Theorem 1) and LMI-certified h for a fixed gain, against the exact sampled loop",
                                {"runs": 500, "seed": 2024, "horizon_s": 300.0, "adaptive_horizon_s": 40.0,
                                 "drop_probability": 0.5, "max_periods": 3000}),
    "tolic-pursuit-mati": Entry("problems.tolic:spec", "mati-pursuit",
                                "MATIs of a unicycle target pursuit (Tolic-Fierro small gain, eq. 24) for "
                                "w1 = 0, +-0.15 rad/s, against the real MATI of the exact sampled loop"),
    "chen-qrl-5qubit": Entry("problems.chen_qrl:spec", "qrl-control",
                             "Five-qubit |11111> -> |11100> control sequence by QRL, BFS-certified (Chen)",
                             {"trials": 10_000, "policy_step_cap": 200, "statistics_seeds": 8, "seed": 2024}),
    "he-baxter-dual-arm": Entry("problems.he_baxter:spec", "dob-rbfnn-cooperative",
                                "Two Baxter arms carrying a ball: disturbance-observer RBFNN control with 2 N m "
                                "input saturation vs PID (He et al.; demo: 1 run of the first 2 s)",
                                _he_baxter_scenario()),
}

# The same problem as zasadzinski-2dof (so the same scenario), designed by the weights search.
CATALOG["zasadzinski-2dof-tuned"] = Entry(
    "problems.zasadzinski_tuned:tuned_spec", "robot-reduced-order-ofb",
    "zasadzinski-2dof by the weights search: observer weight R1 and mu tuned, gamma 2.6 % above "
    "the infimum of (44) with the closed loop no faster than 150 rad/s",
    scenario=CATALOG["zasadzinski-2dof"].scenario)

_cache: dict[str, dict] = {}


def names() -> list[str]:
    return list(CATALOG)


def describe(name: str) -> str:
    return _entry(name).description


def kind_of(name: str) -> str:
    return _entry(name).kind


def _entry(name: str) -> Entry:
    if name not in CATALOG:
        raise UnknownProblemError(name, CATALOG)
    return CATALOG[name]


def _function(target: str):
    module_name, function_name = target.split(":")
    return getattr(importlib.import_module(module_name), function_name)


def load_spec(name: str) -> dict:
    """A fresh copy of the catalog problem's spec dict."""
    target = _entry(name).factory
    if name not in _cache:
        _cache[name] = _function(target)()
    return copy.deepcopy(_cache[name])


def scenario(problem: str) -> dict:
    """The verification scenario of a catalog problem ({} for a custom spec: the kind's default)."""
    return copy.deepcopy(CATALOG[problem].scenario) if problem in CATALOG else {}


def resolve(name_or_spec: str | Mapping, overrides: Mapping | None = None) -> tuple[str, dict]:
    """What a user typed, as (problem name, raw spec dict).

    Overrides replace top-level fields of the spec (catalog problems only need what changes); a
    catalog entry's `retarget` hook first adapts the fields tied to its own data (and may name the
    result). The problem name is the spec's own `name` field when it has one
    (`synth.pipeline.problem_name`), else the catalog name or "custom"; a name that is another
    catalog problem's is refused (SpecError `name`).

    Parameters
    ----------
    name_or_spec : str or mapping
        A catalog name (`synth problems`), a path to a JSON spec file, or a spec dict.
    overrides : mapping, optional
        Replacements of top-level spec fields (a catalog problem then needs only what changes);
        the kind cannot be overridden.

    Returns
    -------
    (str, dict)
        The problem name (the spec's `name`, else the catalog name or "custom") and a fresh
        copy of the raw spec.

    Raises
    ------
    SpecError
        Unknown name, missing or malformed file, overrides that are not an object, a `name`
        that is another catalog problem's.
    """
    if isinstance(name_or_spec, Mapping):
        problem, raw = "custom", dict(name_or_spec)
    elif name_or_spec in CATALOG:
        problem, raw = name_or_spec, load_spec(name_or_spec)
    elif Path(name_or_spec).suffix == ".json" or Path(name_or_spec).is_file():
        problem, raw = "custom", read_spec_file(name_or_spec)
    else:
        raise SpecError("problem", f"{name_or_spec!r} is neither a catalog problem "
                        f"({', '.join(names())}) nor a spec file")
    if not isinstance(raw, dict):
        raise SpecError("spec", f"expected a JSON object, got {type(raw).__name__}")
    if overrides:
        if not isinstance(overrides, Mapping):
            raise SpecError("overrides", "expected a JSON object")
        if "kind" in overrides and overrides["kind"] != raw.get("kind"):
            raise SpecError("overrides.kind", "the kind of a catalog problem cannot be overridden")
        if problem in CATALOG and CATALOG[problem].retarget:
            raw = _function(CATALOG[problem].retarget)(raw, dict(overrides))
        raw.update(overrides)
    from synth.pipeline import problem_name

    named = problem_name(raw, problem)
    if named != problem and named in CATALOG:
        raise SpecError("name", f"{named!r} is a catalog problem's name; choose another")
    return named, raw


def read_spec_file(path: str | Path) -> Any:
    """The JSON of a spec file (SpecError naming `spec` if missing or malformed)."""
    path = Path(path)
    if not path.is_file():
        raise SpecError("spec", f"no such file {str(path)!r}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise SpecError("spec", f"malformed JSON in {path}: {exc}") from None


def solve(name_or_spec: str | Mapping, overrides: Mapping | None = None, options=None):
    """Solve a catalog problem, a spec file or a spec dict (`resolve`, then `synth.pipeline.solve`).

    Parameters
    ----------
    name_or_spec : str or mapping
    overrides : mapping, optional
    options : synth.backends.SolveOptions, optional

    Returns
    -------
    synth.artifact.Artifact
    """
    from synth.pipeline import solve as solve_spec

    problem, raw = resolve(name_or_spec, overrides)
    return solve_spec(raw, options, problem=problem)
