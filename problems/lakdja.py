"""Lakdja's TCSC study on the IEEE 57-bus grid: "Transit power control using thyristor controlled
series capacitors (TCSC)", Mediterranean Journal of Measurement and Control 4(3), sections 5.2-5.4.

The paper's data as a spec of kind `tcsc-placement`: base S_b = 100 MVA, TCSC reactances
X_L = 0.3 pu and X_C = 0.1 pu, the two firing-angle zones it names (capacitive: alpha = 148 deg
in [142, 180]; inductive: alpha = 125 deg in [90, 129]), its two insertions (branch 52-53 in the
capacitive zone, Table 2-4; branch 41-43 in the inductive zone, Table 5-7), and the full
placement over every line in both zones. The grid is MATPOWER's case57 (synth/grid/data/); the
paper does not say which 57-bus data it used (docs/tcsc.md compares its base case with ours).

Note (docs/tcsc.md): with X_L > X_C eq. 5 has no resonance on [90, 180] deg, so both zones
give a capacitive reactance; the zone names are the paper's labels, kept as such.
"""
from __future__ import annotations

import re
from pathlib import PurePath


# The paper's two fixed insertions (Tables 2-7) name buses of ITS 57-bus grid: they belong to this
# problem on case57, not to the placement as such (`retarget`).
PAPER_CASE = "case57"
PAPER_INSERTIONS = (
    {"from_bus": 52, "to_bus": 53, "zone": "capacitive", "alpha_deg": 148.0},
    {"from_bus": 41, "to_bus": 43, "zone": "inductive", "alpha_deg": 125.0},
)


def spec() -> dict:
    """The catalog spec of `lakdja-ieee57-tcsc` (plain JSON; the case is named, `synth.grid.cases`
    finds it)."""
    return {
        "kind": "tcsc-placement",
        "case": "case57",
        "s_base_mva": 100.0,
        "x_l_pu": 0.3,
        "x_c_pu": 0.1,
        "zones": [
            {"name": "capacitive", "alpha_deg": 148.0, "alpha_min_deg": 142.0, "alpha_max_deg": 180.0},
            {"name": "inductive", "alpha_deg": 125.0, "alpha_min_deg": 90.0, "alpha_max_deg": 129.0},
        ],
        "insertions": [dict(insertion) for insertion in PAPER_INSERTIONS],
        "place_in_zones": ["capacitive", "inductive"],
        "candidates": "lines",
        "devices": 1,
    }


def retarget(raw: dict, overrides: dict) -> dict:
    """The catalog spec adapted to overrides that move it to another grid (`problems.catalog`).

    With `case` overridden by another grid the paper's insertions no longer name branches of
    that grid, so they are dropped (unless the overrides give insertions of their own), and the
    problem is stored as ``lakdja-tcsc-<case>`` (unless the overrides give a `name`): the
    re-targeted placement is not the paper's problem. Other overrides change nothing here.
    """
    case = overrides.get("case")
    if not isinstance(case, str) or case == PAPER_CASE:
        return raw
    raw = dict(raw)
    if "insertions" not in overrides:
        raw["insertions"] = []
    if "name" not in overrides:
        stem = re.sub(r"[^A-Za-z0-9._-]+", "-", PurePath(case).stem).strip("-._") or "case"
        raw["name"] = f"lakdja-tcsc-{stem}"[:64]
    return raw
