"""Validation of raw (JSON) problem specifications into typed, checked values.

Every helper takes the dotted name of the field it reads, so an error says exactly which entry of
the user's spec is wrong and why.
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from synth.errors import SpecError


def check_fields(raw: Any, where: str, required: set[str], optional: set[str] = frozenset()) -> None:
    """Raise SpecError unless `raw` is a mapping with all of `required` and nothing unknown."""
    if not isinstance(raw, Mapping):
        raise SpecError(where or "spec", f"expected a JSON object, got {type(raw).__name__}")
    prefix = f"{where}." if where else ""
    for name in sorted(required):
        if name not in raw:
            raise SpecError(prefix + name, "required field is missing")
    unknown = set(raw) - set(required) - set(optional)
    if unknown:
        allowed = ", ".join(sorted(set(required) | set(optional)))
        raise SpecError(prefix + sorted(unknown)[0], f"unknown field (allowed: {allowed})")


def number(raw: Any, field: str, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, integer: bool = False) -> float:
    """A finite real number, optionally bounded: low <= x (or low < x with low_open) and x <= high."""
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise SpecError(field, f"expected a number, got {type(raw).__name__}")
    try:
        value = float(raw)
    except OverflowError:   # an integer beyond the range of a double (JSON allows any length)
        raise SpecError(field, "is beyond the range of a double") from None
    if not math.isfinite(value):
        raise SpecError(field, f"must be finite, got {raw!r}")
    if integer and value != int(value):
        raise SpecError(field, f"must be an integer, got {raw!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise SpecError(field, f"must be {'>' if low_open else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise SpecError(field, f"must be <= {high}, got {value}")
    return int(value) if integer else value


_LARGEST_DOUBLE = int(np.finfo(float).max)


def matrix(raw: Any, field: str, *, rows: int | None = None, cols: int | None = None,
           square: bool = False, symmetric: bool = False) -> np.ndarray:
    """A finite real matrix given as a list of rows; shapes are checked when given."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = [[raw]]
    if not isinstance(raw, list) or not raw or not all(isinstance(r, list) for r in raw):
        raise SpecError(field, "expected a matrix as a non-empty list of rows")
    widths = {len(r) for r in raw}
    if len(widths) != 1 or 0 in widths:
        raise SpecError(field, f"rows have different or zero lengths {sorted(widths)}")
    for i, row in enumerate(raw):
        for j, entry in enumerate(row):
            if isinstance(entry, bool) or not isinstance(entry, (int, float)):
                raise SpecError(f"{field}[{i}][{j}]", f"expected a number, got {type(entry).__name__}")
            if isinstance(entry, int) and abs(entry) > _LARGEST_DOUBLE:
                raise SpecError(f"{field}[{i}][{j}]", "is beyond the range of a double")
            if not math.isfinite(entry):
                raise SpecError(f"{field}[{i}][{j}]", f"must be finite, got {entry!r}")
    value = np.array(raw, dtype=float)
    if rows is not None and value.shape[0] != rows:
        raise SpecError(field, f"expected {rows} rows, got {value.shape[0]}")
    if cols is not None and value.shape[1] != cols:
        raise SpecError(field, f"expected {cols} columns, got {value.shape[1]}")
    if (square or symmetric) and value.shape[0] != value.shape[1]:
        raise SpecError(field, f"must be square, got shape {value.shape[0]}x{value.shape[1]}")
    if symmetric and not np.allclose(value, value.T, rtol=1e-10, atol=1e-12):
        raise SpecError(field, "must be symmetric")
    return value


def vector(raw: Any, field: str, *, length: int | None = None) -> np.ndarray:
    """A finite real vector given as a flat list of numbers."""
    if not isinstance(raw, list) or not raw:
        raise SpecError(field, "expected a non-empty list of numbers")
    values = [number(v, f"{field}[{i}]") for i, v in enumerate(raw)]
    if length is not None and len(values) != length:
        raise SpecError(field, f"expected {length} entries, got {len(values)}")
    return np.array(values, dtype=float)


def choice(raw: Any, field: str, allowed: tuple[str, ...]) -> str:
    """One of a fixed set of strings."""
    if not isinstance(raw, str) or raw not in allowed:
        raise SpecError(field, f"must be one of {', '.join(allowed)}; got {raw!r}")
    return raw


def to_plain(value: Any) -> Any:
    """numpy arrays -> lists of rows and numpy scalars -> Python numbers, recursively, keeping
    non-finite numbers as they are (so validation can name them). What a user hands the Python API
    in place of JSON."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if _is_state_space(value):
        # a python-control StateSpace (or anything with its A, B, C, D and sizes) where a plant goes
        return {name: np.atleast_2d(np.asarray(getattr(value, name), dtype=float)).tolist()
                for name in ("A", "B", "C", "D")}
    if isinstance(value, Mapping):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    return value


def _is_state_space(value: Any) -> bool:
    return all(hasattr(value, name) for name in ("A", "B", "C", "D", "ninputs", "noutputs", "nstates"))


def to_jsonable(value: Any) -> Any:
    """numpy arrays -> lists of rows, numpy scalars -> Python numbers, recursively."""
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        # JSON has no inf/NaN: a number that could not be computed is null, never a string.
        return None
    return value


def added_field(default: Any = None) -> Any:
    """A spec field added after specs were first published: left out of the normalised form (and
    so of the digest) while it holds its default, so existing specs keep their digests."""
    return dataclasses.field(default=default, metadata={"omit_when_default": True})


def spec_to_dict(spec: Any) -> dict:
    """The normalised JSON form of a typed spec dataclass (the form the digest is taken over)."""
    if not dataclasses.is_dataclass(spec):
        raise TypeError(f"spec_to_dict needs a dataclass, got {type(spec).__name__}")
    out = {}
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        if f.metadata.get("omit_when_default") and value == f.default:
            continue
        if dataclasses.is_dataclass(value):
            value = spec_to_dict(value)
        elif isinstance(value, (list, tuple)) and value and dataclasses.is_dataclass(value[0]):
            value = [spec_to_dict(v) for v in value]
        out[f.name] = to_jsonable(value)
    return out


def pretty_json(value: Any, indent: int = 2, _level: int = 0) -> str:
    """JSON for people: objects one key a line, a matrix one row a line, a vector on one line."""
    pad, inner = " " * (indent * _level), " " * (indent * (_level + 1))
    if isinstance(value, Mapping):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(str(k))}: {pretty_json(v, indent, _level + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, (list, tuple)):
        if all(not isinstance(v, (Mapping, list, tuple)) for v in value):
            return json.dumps(list(value), allow_nan=False)
        items = [inner + pretty_json(v, indent, _level + 1) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    return json.dumps(value, allow_nan=False)
