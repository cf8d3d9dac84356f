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


CATALOG = {
    "hinf-sf-4state": Entry("problems.lti_examples:four_state_spec", "hinf-state-feedback",
                            "H-infinity state feedback of a 4-state two-mass plant (generic Riccati LMI)"),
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
                            "T-S fuzzy H-infinity dynamic output feedback, weights eq. 32 (seed 000 paper 3)"),
    "zerar-ts-case2": Entry("problems.zerar:case2_spec", "ts-hinf-dofc",
                            "T-S fuzzy H-infinity dynamic output feedback, weights eq. 33 (seed 000 paper 3)"),
    "zerar-pdc-hinf": Entry("problems.zerar_pdc:pdc_example_spec", "ts-pdc-state-feedback",
                            "T-S PDC state feedback, H-infinity (matched load disturbance, Tuan relaxation) "
                            "on plant eq. 31 (seed 000 paper 3)"),
    "lakdja-ieee57-tcsc": Entry("problems.lakdja:spec", "tcsc-placement",
                                "Optimal TCSC placement by losses on the IEEE 57-bus grid (Lakdja, TCSC transit power control)",
                                retarget="problems.lakdja:retarget"),
}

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
    """(problem name, raw spec dict) from a catalog name, a spec file path, or a spec dict.

    Overrides replace top-level fields of the spec (catalog problems only need what changes); a
    catalog entry's `retarget` hook first adapts the fields tied to its own data (and may name the
    result). The problem name is the spec's own `name` field when it has one
    (`synth.pipeline.problem_name`), else the catalog name or "custom"; a name that is another
    catalog problem's is refused (SpecError `name`).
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
    """`synth.pipeline.solve` of a catalog name, spec file or spec dict (see `resolve`)."""
    from synth.pipeline import solve as solve_spec

    problem, raw = resolve(name_or_spec, overrides)
    return solve_spec(raw, options, problem=problem)
