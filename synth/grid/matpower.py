"""MATPOWER case files (format version 2) read into numpy arrays.

A MATPOWER case is a MATLAB function file::

    function mpc = case57
    mpc.version = '2';
    mpc.baseMVA = 100;
    mpc.bus = [
        1   3   55  17  0   0   1   1.04    0   ...;   % comment
        ...
    ];
    mpc.gen = [ ... ];
    mpc.branch = [ ... ];
    mpc.gencost = [ ... ];          (optional, OPF data; ignored here)
    mpc.bus_name = { 'Bus 1'; ... };  (optional cell array; ignored here)

Rows end with `;` or a line break, entries are separated by blanks or commas, `%` starts a
comment, `...` continues a line. The matrices keep MATPOWER's column layout (``caseformat``):
bus has 13 columns (BUS_I, BUS_TYPE, PD, QD, GS, BS, BUS_AREA, VM, VA, BASE_KV, ZONE, VMAX,
VMIN), gen at least 10 (GEN_BUS, PG, QG, QMAX, QMIN, VG, MBASE, GEN_STATUS, PMAX, PMIN, ...),
branch at least 11 (F_BUS, T_BUS, BR_R, BR_X, BR_B, RATE_A, RATE_B, RATE_C, TAP, SHIFT,
BR_STATUS, ANGMIN, ANGMAX); result columns beyond those (a solved case) are kept as they are.
`parse_case` reads the text of such a file; which files are shipped and how a name is found is
`synth.grid.cases`. `to_ppc` and `pandapower_equivalent` hand a case to the independent tools
the tests and the bench compare with.
"""
from __future__ import annotations

import dataclasses
import hashlib
import re

import numpy as np

from synth.errors import SpecError

# Minimum column counts of MATPOWER's case format version 2 (caseformat.m).
BUS_COLUMNS = 13
GEN_COLUMNS = 10
BRANCH_COLUMNS = 11

# Column indices (0-based) of the entries the power flow uses, and the bus voltage limits the
# verification holds a placement to; names as in MATPOWER's idx_*.m.
BUS_I, BUS_TYPE, PD, QD, GS, BS, BUS_AREA, VM, VA, BASE_KV, ZONE, VMAX, VMIN = range(13)
GEN_BUS, PG, QG, QMAX, QMIN, VG, MBASE, GEN_STATUS, PMAX, PMIN = range(10)
F_BUS, T_BUS, BR_R, BR_X, BR_B, RATE_A, RATE_B, RATE_C, TAP, SHIFT, BR_STATUS = range(11)

_ASSIGNMENT = re.compile(r"\b(?:mpc|[A-Za-z_]\w*)\s*\.\s*([A-Za-z_]\w*)\s*=\s*")


@dataclasses.dataclass(frozen=True)
class MatpowerCase:
    """One MATPOWER case: the raw matrices in MATPOWER's column layout and units
    (MW, Mvar, degrees, per unit on `base_mva` for impedances)."""
    name: str
    base_mva: float
    bus: np.ndarray
    gen: np.ndarray
    branch: np.ndarray
    source: str          # the file it was read from
    sha256: str = ""     # of the file's text: what a digest over a spec naming this case must cover

    @property
    def n_bus(self) -> int:
        return int(self.bus.shape[0])

    @property
    def n_branch(self) -> int:
        return int(self.branch.shape[0])


def parse_case(text: str, *, name: str = "custom", source: str = "<text>") -> MatpowerCase:
    """Parse the text of a MATPOWER version-2 case file (module docstring).

    Parameters
    ----------
    text : str
        The file's text.
    name, source : str
        The case's name and where it came from (for messages and the artifact).

    Returns
    -------
    MatpowerCase
        With ``sha256`` of `text`.

    Raises
    ------
    SpecError
        Naming the matrix and 1-based row (``bus[14]``, ``branch[1]``): a missing matrix, a
        non-number, a row of a different width, too few columns, NaN, duplicate or non-integer
        bus numbers, bus types other than 1-4, a generator or branch on an undefined bus, a
        branch from a bus to itself, an in-service branch with r = x = 0; ``version`` other
        than 2; ``baseMVA`` not positive.
    """
    body = _strip_comments(text)
    fields = _assignments(body, source)
    if "version" in fields and fields["version"].strip().strip("'\"") != "2":
        raise SpecError("version", f"{source}: MATPOWER case format version "
                                   f"{fields['version'].strip()} is not supported (only version 2)")
    for required in ("baseMVA", "bus", "gen", "branch"):
        if required not in fields:
            raise SpecError(required, f"{source}: the case defines no mpc.{required}")
    base_mva = _scalar(fields["baseMVA"], "baseMVA", source)
    if not np.isfinite(base_mva) or base_mva <= 0:
        raise SpecError("baseMVA", f"{source}: must be a positive number, got {base_mva}")
    bus = _matrix(fields["bus"], "bus", BUS_COLUMNS, source)
    gen = _matrix(fields["gen"], "gen", GEN_COLUMNS, source)
    branch = _matrix(fields["branch"], "branch", BRANCH_COLUMNS, source)
    _check_consistency(bus, gen, branch, source)
    return MatpowerCase(name=name, base_mva=float(base_mva), bus=bus, gen=gen, branch=branch,
                        source=source, sha256=hashlib.sha256(text.encode("utf-8")).hexdigest())


def _strip_comments(text: str) -> str:
    """Drop `%` comments (outside quotes) and join `...` continuations."""
    lines = []
    for line in text.splitlines():
        if "'" not in line and '"' not in line:
            # the common case, a numeric row or a comment: no string can hide a '%'
            line = line.split("%", 1)[0]
            if "..." in line:
                lines.append(line.split("...", 1)[0] + " ")
            else:
                lines.append(line + "\n")
            continue
        out, quote = [], None
        for ch in line:
            if quote:
                out.append(ch)
                if ch == quote:
                    quote = None
            elif ch in "'\"" and (not out or not (out[-1].isalnum() or out[-1] in ")]}_.'")):
                # a quote that opens a string (MATLAB's transpose operator follows a value)
                quote = ch
                out.append(ch)
            elif ch == "%":
                break
            else:
                out.append(ch)
        line = "".join(out)
        if "..." in line:
            line = line.split("...", 1)[0] + " "
            lines.append(line)
        else:
            lines.append(line + "\n")
    return "".join(lines)


def _assignments(body: str, source: str) -> dict[str, str]:
    """`mpc.<field> = <value>` -> {field: value text}; a value runs to its closing bracket."""
    fields: dict[str, str] = {}
    pos = 0
    while True:
        match = _ASSIGNMENT.search(body, pos)
        if match is None:
            break
        field = match.group(1)
        start = match.end()
        opener = body[start:start + 1]
        closer = {"[": "]", "{": "}"}.get(opener)
        if closer is not None:
            end = body.find(closer, start + 1)
            if end < 0:
                raise SpecError(field, f"{source}: mpc.{field} opens {opener!r} but never closes it")
            fields[field] = body[start:end + 1]
            pos = end + 1
        else:
            end = body.find(";", start)
            newline = body.find("\n", start)
            if end < 0 or (0 <= newline < end):
                end = newline if newline >= 0 else len(body)
            fields[field] = body[start:end]
            pos = end + 1
    return fields


def _scalar(text: str, field: str, source: str) -> float:
    try:
        return float(text.strip())
    except ValueError:
        raise SpecError(field, f"{source}: expected a number, got {text.strip()!r}") from None


def _matrix(text: str, field: str, min_columns: int, source: str) -> np.ndarray:
    """Rows of a `[ ... ]` matrix; every row the same width, every entry a finite-or-inf number."""
    inner = text.strip()
    if not (inner.startswith("[") and inner.endswith("]")):
        raise SpecError(field, f"{source}: mpc.{field} is not a numeric matrix [ ... ]")
    inner = inner[1:-1]
    rows: list[list[float]] = []
    for raw_row in inner.replace(";", "\n").split("\n"):
        tokens = raw_row.replace(",", " ").split()
        if not tokens:
            continue
        row_number = len(rows) + 1
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            bad = next(t for t in tokens if not _is_number(t))
            raise SpecError(f"{field}[{row_number}]",
                            f"{source}: entry {bad!r} is not a number") from None
        if rows and len(values) != len(rows[0]):
            raise SpecError(f"{field}[{row_number}]",
                            f"{source}: row has {len(values)} entries, row 1 has {len(rows[0])}")
        rows.append(values)
    if not rows:
        raise SpecError(field, f"{source}: mpc.{field} is empty")
    matrix = np.array(rows, dtype=float)
    if matrix.shape[1] < min_columns:
        raise SpecError(field, f"{source}: mpc.{field} has {matrix.shape[1]} columns; MATPOWER "
                               f"format version 2 needs at least {min_columns}")
    nan_rows = np.flatnonzero(np.isnan(matrix).any(axis=1))
    if nan_rows.size:
        raise SpecError(f"{field}[{nan_rows[0] + 1}]", f"{source}: row contains NaN")
    return matrix


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _check_consistency(bus: np.ndarray, gen: np.ndarray, branch: np.ndarray, source: str) -> None:
    """Bus numbers unique integers, bus types 1-4, voltage limits 0 <= VMIN <= VMAX, every
    gen/branch on an existing bus."""
    bus_ids = bus[:, BUS_I]
    if np.any(bus_ids != np.round(bus_ids)) or np.any(bus_ids <= 0):
        row = int(np.flatnonzero((bus_ids != np.round(bus_ids)) | (bus_ids <= 0))[0])
        raise SpecError(f"bus[{row + 1}]", f"{source}: bus number {bus_ids[row]} is not a positive integer")
    unique, counts = np.unique(bus_ids, return_counts=True)
    if np.any(counts > 1):
        duplicate = unique[counts > 1][0]
        row = int(np.flatnonzero(bus_ids == duplicate)[1])
        raise SpecError(f"bus[{row + 1}]", f"{source}: bus number {int(duplicate)} appears twice")
    types = bus[:, BUS_TYPE]
    bad_type = np.flatnonzero(~np.isin(types, (1, 2, 3, 4)))
    if bad_type.size:
        row = int(bad_type[0])
        raise SpecError(f"bus[{row + 1}]", f"{source}: bus type {types[row]} is not 1 (PQ), 2 (PV), "
                                           f"3 (slack) or 4 (isolated)")
    vmin, vmax = bus[:, VMIN], bus[:, VMAX]
    bad_limits = np.flatnonzero(~(np.isfinite(vmin) & np.isfinite(vmax) & (vmin >= 0) & (vmin <= vmax)))
    if bad_limits.size:
        row = int(bad_limits[0])
        raise SpecError(f"bus[{row + 1}]", f"{source}: voltage limits VMIN = {vmin[row]:g}, VMAX = "
                                           f"{vmax[row]:g} pu are not finite with 0 <= VMIN <= VMAX")
    known = set(bus_ids.astype(int).tolist())
    for field, matrix, columns in (("gen", gen, (GEN_BUS,)), ("branch", branch, (F_BUS, T_BUS))):
        for column in columns:
            missing = np.flatnonzero(~np.isin(matrix[:, column], list(known)))
            if missing.size:
                row = int(missing[0])
                raise SpecError(f"{field}[{row + 1}]",
                                f"{source}: refers to bus {matrix[row, column]:g}, which the bus "
                                f"matrix does not define")
    self_loop = np.flatnonzero(branch[:, F_BUS] == branch[:, T_BUS])
    if self_loop.size:
        row = int(self_loop[0])
        raise SpecError(f"branch[{row + 1}]", f"{source}: joins bus {branch[row, F_BUS]:g} to itself")
    nonfinite = np.flatnonzero(~np.isfinite(branch[:, [BR_R, BR_X, BR_B, TAP, SHIFT]]).all(axis=1))
    if nonfinite.size:
        raise SpecError(f"branch[{nonfinite[0] + 1}]", f"{source}: r, x, b, tap and shift must be finite")
    zero_impedance = np.flatnonzero((branch[:, BR_R] == 0) & (branch[:, BR_X] == 0)
                                    & (branch[:, BR_STATUS] != 0))
    if zero_impedance.size:
        raise SpecError(f"branch[{zero_impedance[0] + 1}]",
                        f"{source}: an in-service branch with r = x = 0 has no admittance")


def to_ppc(case: MatpowerCase) -> dict:
    """The case as a PYPOWER case dict (copies of the arrays), for the independent tools.

    Returns
    -------
    dict
        ``version``, ``baseMVA``, ``bus``, ``gen``, ``branch``.
    """
    return {"version": "2", "baseMVA": float(case.base_mva), "bus": case.bus.copy(),
            "gen": case.gen.copy(), "branch": case.branch.copy()}


def pandapower_equivalent(case: MatpowerCase) -> MatpowerCase:
    """An electrically identical case (same Y_bus, same series losses) written so that
    pandapower's converter (`pandapower.converter.pypower.from_ppc`) reproduces it.

    That converter (pandapower 3.x) differs from MATPOWER in three ways, each undone here:
    1. It puts a transformer's tap on the high-voltage side; MATPOWER puts it on the FROM side.
       A transformer whose from bus has the lower base voltage is therefore written the other way
       round: for N = tap e^{j shift} and series admittance y_s, the branch t -> f with
       N' = 1/N (tap 1/tap, shift -shift) and y_s' = y_s / tap^2 (r, x times tap^2) has the same
       2x2 admittance [y_s/|N|^2, -y_s/conj(N); -y_s/N, y_s] and the same series loss
       |V_f/N - V_t|^2 conj(y_s).
    2. It models the charging b of transformers as a magnetising branch and drops it on
       "impedance" elements (branches between different base voltages without a tap), while
       MATPOWER keeps the pi: that b is moved into bus shunts, j b/(2 tap^2) at the from bus and
       j b/2 at the to bus, the diagonal terms makeYbus.m gives it (done before the flip).
    3. It needs base voltages: a base kV of 0 (case14, case57) becomes 1 kV (per-unit results do
       not depend on it).
    pandapower's bundled case57/case118/case300 are not MATPOWER's networks for reason 1.
    """
    bus, branch = case.bus.copy(), case.branch.copy()
    index = {int(b): i for i, b in enumerate(bus[:, BUS_I])}
    bus[bus[:, BASE_KV] <= 0, BASE_KV] = 1.0
    from_rows = np.array([index[int(b)] for b in branch[:, F_BUS]])
    to_rows = np.array([index[int(b)] for b in branch[:, T_BUS]])
    from_kv, to_kv = bus[from_rows, BASE_KV], bus[to_rows, BASE_KV]
    # pandapower's own classification (from_ppc._branch_to_which): not a plain line
    ratio = branch[:, TAP]
    plain_line = (from_kv == to_kv) & ((ratio == 0) | (ratio == 1)) & (branch[:, SHIFT] == 0)
    moved = ~plain_line & (branch[:, BR_B] != 0) & (branch[:, BR_STATUS] > 0)
    for k in np.flatnonzero(moved):
        tap = ratio[k] if ratio[k] != 0 else 1.0
        b_mvar = branch[k, BR_B] * case.base_mva / 2.0
        bus[from_rows[k], BS] += b_mvar / tap ** 2
        bus[to_rows[k], BS] += b_mvar
        branch[k, BR_B] = 0.0
    is_pandapower_trafo = ((ratio != 0) & (ratio != 1)) | (branch[:, SHIFT] != 0)
    flip = is_pandapower_trafo & (to_kv > from_kv)
    tap = np.where(ratio[flip] != 0, ratio[flip], 1.0)
    branch[flip, F_BUS], branch[flip, T_BUS] = case.branch[flip, T_BUS], case.branch[flip, F_BUS]
    branch[flip, BR_R] *= tap ** 2
    branch[flip, BR_X] *= tap ** 2
    branch[flip, TAP] = 1.0 / tap
    branch[flip, SHIFT] = -branch[flip, SHIFT]
    return dataclasses.replace(case, bus=bus, branch=branch,
                               source=case.source + " (pandapower-equivalent form)")
