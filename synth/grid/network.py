"""A network in per-unit arrays: the case converted once, and MATPOWER's bus classification.

`grid_from_case` turns a `MatpowerCase` (raw matrices in MATPOWER's column layout and units)
into a `Grid` of per-unit numpy arrays with 0-based indices, as MATPOWER's `ext2int.m` and
`makeYbus.m` see it (docs/powerflow.md, section 1):

- loads P_d, Q_d and shunts G_s, B_s divided by baseMVA (shunts as admittances at V = 1 pu);
- branch r, x, b already in pu on baseMVA; a TAP of 0 means "a line" and becomes ratio 1; the
  phase shift in radians;
- elements attached to an isolated (type 4) bus are taken out of service.

`bus_types` is MATPOWER's `bustypes.m`: the slack (`ref`), the PV buses (type 2 with an
in-service generator) and the PQ buses (type 1, and type 2/3 buses left without a generator).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from synth.errors import SpecError
from synth.grid import matpower as mp

PQ, PV, REF, ISOLATED = 1, 2, 3, 4


@dataclasses.dataclass(frozen=True)
class Grid:
    """A network in per unit on `base_mva`, 0-based indices; angles in radians.

    Loads `pd_pu, qd_pu` and shunts `gs_pu, bs_pu` are per bus (shunts as admittances at
    V = 1 pu); generator arrays are per generator (all generators, `gen_on` says which are in
    service); branch arrays per branch (`tap` is the off-nominal ratio with MATPOWER's 0 already
    replaced by 1, on the from side; `shift_rad` the phase shift). `ref, pv, pq` are MATPOWER's
    bus classification: the buses whose angle is fixed, whose |V| is fixed, whose P and Q are
    fixed. `vmin_pu, vmax_pu` are the case's voltage limits per bus (MATPOWER's VMIN, VMAX): the
    power flow does not use them; the verification holds bus voltages to them.
    """
    base_mva: float
    bus_ids: np.ndarray
    bus_type: np.ndarray
    pd_pu: np.ndarray
    qd_pu: np.ndarray
    gs_pu: np.ndarray
    bs_pu: np.ndarray
    vm0_pu: np.ndarray
    va0_rad: np.ndarray
    vmin_pu: np.ndarray
    vmax_pu: np.ndarray
    gen_bus: np.ndarray
    pg_pu: np.ndarray
    qg_pu: np.ndarray
    qmax_pu: np.ndarray
    qmin_pu: np.ndarray
    vg_pu: np.ndarray
    gen_on: np.ndarray
    from_bus: np.ndarray
    to_bus: np.ndarray
    r_pu: np.ndarray
    x_pu: np.ndarray
    b_pu: np.ndarray
    tap: np.ndarray
    shift_rad: np.ndarray
    branch_on: np.ndarray
    is_transformer: np.ndarray
    ref: np.ndarray
    pv: np.ndarray
    pq: np.ndarray
    name: str = "custom"

    @property
    def n_bus(self) -> int:
        return int(self.bus_ids.size)

    @property
    def n_branch(self) -> int:
        return int(self.from_bus.size)

    @property
    def n_gen(self) -> int:
        return int(self.gen_bus.size)

    def bus_index(self, bus_id: int) -> int:
        """0-based index of the bus with IEEE number `bus_id`."""
        hits = np.flatnonzero(self.bus_ids == bus_id)
        if hits.size == 0:
            raise SpecError("bus", f"no bus numbered {bus_id} in {self.name}")
        return int(hits[0])

    def find_branch(self, bus_a: int, bus_b: int, circuit: int = 1) -> int:
        """0-based index of the in-service branch joining IEEE buses a and b (either
        orientation); `circuit` picks among parallel branches, 1 = the first in file order."""
        return int(self.parallel_branches(bus_a, bus_b, circuit)[circuit - 1])

    def parallel_branches(self, bus_a: int, bus_b: int, circuit: int = 1) -> np.ndarray:
        """All in-service branches joining IEEE buses a and b, in file order (at least
        `circuit` of them, or a SpecError naming the field `branch`)."""
        a, b = self.bus_index(bus_a), self.bus_index(bus_b)
        hits = np.flatnonzero(((self.from_bus == a) & (self.to_bus == b))
                              | ((self.from_bus == b) & (self.to_bus == a)))
        on = hits[self.branch_on[hits]]
        if on.size == 0:
            raise SpecError("branch", f"no in-service branch between buses {bus_a} and {bus_b} "
                                      f"in {self.name}")
        if not 1 <= circuit <= on.size:
            raise SpecError("branch", f"buses {bus_a} and {bus_b} are joined by {on.size} "
                                      f"in-service branch(es); circuit {circuit} does not exist")
        return on


def bus_types(bus_type: np.ndarray, gen_bus: np.ndarray, gen_on: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MATPOWER's bustypes.m: (ref, pv, pq) index arrays.

    A PV or slack bus needs an in-service generator; without one it is treated as PQ. With no
    slack left, the first PV bus becomes the slack. Isolated buses (type 4) are in no list.

    Parameters
    ----------
    bus_type : ndarray of int
        1 PQ, 2 PV, 3 slack, 4 isolated, per bus.
    gen_bus : ndarray of int
        0-based bus of each generator.
    gen_on : ndarray of bool
        Which generators are in service.

    Raises
    ------
    SpecError
        Field ``bus``: no slack and no PV bus with an in-service generator.
    """
    n_bus = bus_type.size
    has_gen = np.zeros(n_bus, dtype=bool)
    has_gen[gen_bus[gen_on]] = True
    ref = np.flatnonzero((bus_type == REF) & has_gen)
    pv = np.flatnonzero((bus_type == PV) & has_gen)
    pq = np.flatnonzero(((bus_type == PQ) | ~has_gen) & (bus_type != ISOLATED))
    if ref.size == 0:
        if pv.size == 0:
            raise SpecError("bus", "the case has no slack bus and no PV bus with an in-service "
                                   "generator to take its place")
        ref, pv = pv[:1], pv[1:]
    return ref, pv, pq


def grid_from_case(case: mp.MatpowerCase) -> Grid:
    """Per-unit arrays of a MATPOWER case (MATPOWER's ext2int + makeYbus data).

    Parameters
    ----------
    case : MatpowerCase
        The raw matrices (`synth.grid.matpower.parse_case`, `synth.grid.cases.load_case`).

    Returns
    -------
    Grid
        Buses keep the file's order; generators and branches keep theirs. Elements attached to
        an isolated (type 4) bus are out of service, as MATPOWER's ext2int removes them.
    """
    base = float(case.base_mva)
    bus, gen, branch = case.bus, case.gen, case.branch
    bus_ids = bus[:, mp.BUS_I].astype(np.int64)
    # IEEE bus number -> 0-based index, as one lookup array (bus numbers are positive integers)
    lookup = np.full(int(bus_ids.max()) + 1, -1, dtype=np.int64)
    lookup[bus_ids] = np.arange(bus_ids.size)
    bus_type = bus[:, mp.BUS_TYPE].astype(np.int64)
    gen_bus = lookup[gen[:, mp.GEN_BUS].astype(np.int64)]
    from_bus = lookup[branch[:, mp.F_BUS].astype(np.int64)]
    to_bus = lookup[branch[:, mp.T_BUS].astype(np.int64)]
    isolated = bus_type == ISOLATED
    gen_on = (gen[:, mp.GEN_STATUS] > 0) & ~isolated[gen_bus]
    branch_on = (branch[:, mp.BR_STATUS] > 0) & ~isolated[from_bus] & ~isolated[to_bus]
    raw_tap = branch[:, mp.TAP]
    shift_deg = branch[:, mp.SHIFT]
    ref, pv, pq = bus_types(bus_type, gen_bus, gen_on)
    return Grid(
        base_mva=base,
        bus_ids=bus_ids,
        bus_type=bus_type,
        pd_pu=bus[:, mp.PD] / base,
        qd_pu=bus[:, mp.QD] / base,
        gs_pu=bus[:, mp.GS] / base,
        bs_pu=bus[:, mp.BS] / base,
        vm0_pu=bus[:, mp.VM].copy(),
        va0_rad=np.deg2rad(bus[:, mp.VA]),
        vmin_pu=bus[:, mp.VMIN].copy(),
        vmax_pu=bus[:, mp.VMAX].copy(),
        gen_bus=gen_bus,
        pg_pu=gen[:, mp.PG] / base,
        qg_pu=gen[:, mp.QG] / base,
        qmax_pu=gen[:, mp.QMAX] / base,
        qmin_pu=gen[:, mp.QMIN] / base,
        vg_pu=gen[:, mp.VG].copy(),
        gen_on=gen_on,
        from_bus=from_bus,
        to_bus=to_bus,
        r_pu=branch[:, mp.BR_R].copy(),
        x_pu=branch[:, mp.BR_X].copy(),
        b_pu=branch[:, mp.BR_B].copy(),
        tap=np.where(raw_tap == 0, 1.0, raw_tap),
        shift_rad=np.deg2rad(shift_deg),
        branch_on=branch_on,
        is_transformer=(raw_tap != 0) | (shift_deg != 0),
        ref=ref, pv=pv, pq=pq,
        name=getattr(case, "name", "custom"),
    )
