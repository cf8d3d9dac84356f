"""The grids we ship, and how a case named in a spec or on the command line is found.

`data/` holds MATPOWER 8.1's own case files, unchanged (their origins, checksums and licences:
data/SOURCES.md). A name without a path separator and without ".m" ("case57") is a shipped
case; anything else is a path to a MATPOWER version-2 file on this machine. A spec that names a
case also records the sha256 of the file's text (`load_checked_case`), so that a digest covers
the grid's content and not only its name; specs that arrive over the network may name shipped
cases only (`is_shipped`).
"""
from __future__ import annotations

import dataclasses
import functools
import pathlib
import re

from synth.errors import SpecError
from synth.grid.matpower import MatpowerCase, parse_case
from synth.grid.network import Grid, grid_from_case

DATA_DIR = pathlib.Path(__file__).resolve().parent / "data"


def shipped_cases() -> list[str]:
    """Names of the shipped case files, smallest network first.

    Returns
    -------
    list of str
        E.g. ``["case14", "case30", "case_ieee30", "case57", ...]`` (ordered by the number in
        the name).
    """
    names = [p.stem for p in DATA_DIR.glob("case*.m")]
    return sorted(names, key=lambda n: (len(_digits(n)), _digits(n), n))


def _digits(name: str) -> str:
    match = re.search(r"\d+", name)
    return match.group(0) if match else ""


def is_shipped(name: object) -> bool:
    """Whether `name` is the name of a shipped case (and not a path).

    Parameters
    ----------
    name : object
        What a spec put in its ``case`` field.
    """
    return (isinstance(name, str) and "/" not in name and "\\" not in name
            and (DATA_DIR / f"{name}.m").is_file())


def load_case(name_or_path: str | pathlib.Path) -> MatpowerCase:
    """A shipped case by name, or any MATPOWER version-2 ``.m`` file by path.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        ``"case57"``, or a path such as ``"grids/mine.m"``.

    Returns
    -------
    MatpowerCase
        With ``sha256`` of the file's text.

    Raises
    ------
    SpecError
        Field ``case``: neither a shipped case nor a readable file; or the reader's errors
        (field = the matrix and row, e.g. ``branch[3]``).
    """
    if not isinstance(name_or_path, (str, pathlib.Path)) or str(name_or_path).strip() == "":
        raise SpecError("case", f"expected a case name or a path to a .m file, got {name_or_path!r}")
    text_name = str(name_or_path)
    shipped = DATA_DIR / f"{text_name}.m"
    path = pathlib.Path(text_name)
    if "/" not in text_name and not text_name.endswith(".m") and shipped.is_file():
        path = shipped
    elif not path.is_file():
        raise SpecError("case", f"no such case {text_name!r}: not a file, and not one of the shipped "
                                f"cases ({', '.join(shipped_cases())})")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise SpecError("case", f"cannot read {path}: {exc}") from exc
    return _parse_kept(text, name=path.stem, source=str(path))


PARSED_CASES_KEPT = 8   # the shipped cases and a few more: each a few hundred kB of arrays


@functools.lru_cache(maxsize=PARSED_CASES_KEPT)
def _parsed(text: str, name: str, source: str) -> MatpowerCase:
    return parse_case(text, name=name, source=source)


def _parse_kept(text: str, *, name: str, source: str) -> MatpowerCase:
    # Parsing is most of the cost of reading a spec that names a grid (case2869pegase: about
    # 0.2 s), and a service reads many specs on the same few grids. The file is read every time
    # and the parse is kept by its text, so an edited file is parsed again; the caller gets its
    # own arrays, so nothing it does can change what the next caller gets. Errors are not kept.
    case = _parsed(text, name, source)
    return dataclasses.replace(case, bus=case.bus.copy(), gen=case.gen.copy(), branch=case.branch.copy())


def load_checked_case(case: str, expected_sha256: str | None = None) -> MatpowerCase:
    """`load_case`, checked against the content hash a spec recorded.

    Parameters
    ----------
    case : str
        Shipped case name or path.
    expected_sha256 : str, optional
        The hex sha256 of the file's text when the spec was posed; None accepts any content.

    Raises
    ------
    SpecError
        Field ``case_sha256`` when the file's content changed: a changed file can never pass
        for the grid a digest was taken on.
    """
    matpower_case = load_case(case)
    if expected_sha256 is not None and matpower_case.sha256 != expected_sha256:
        raise SpecError("case_sha256", f"{case!r} has sha256 {matpower_case.sha256[:16]}..., "
                                       f"the spec was posed on {expected_sha256[:16]}...")
    return matpower_case


def load_grid(case: str, expected_sha256: str | None = None) -> Grid:
    """The per-unit `Grid` of a case (`load_checked_case`, then `grid_from_case`)."""
    return grid_from_case(load_checked_case(case, expected_sha256))
