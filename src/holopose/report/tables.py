"""Reading a pose run: the pose and truth CSVs (or records) as tables of columns."""
from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from holopose.track.records import POSE_COLUMNS, POSE_UNITS, TRUTH_COLUMNS

__all__ = ["Table"]


_POSE_REQUIRED = ("frame", "x_um", "y_um", "z_um", "alpha_rad", "decoded")
_TEXT_COLUMNS = ("mode", "note", "remeasure")


Table = dict[str, np.ndarray]


def _parse_float(value: Any, column: str, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, str):
        text = value.strip()
        if text == "" or text.lower() == "nan":
            return math.nan
        value = text
    if isinstance(value, bool):
        raise ValueError(f"{where}: column {column!r} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: column {column!r} must be a number "
                         f"({POSE_UNITS.get(column, '') or 'no unit'}) or 'nan', "
                         f"got {value!r}") from None


def _parse_int(value: Any, column: str, where: str) -> int:
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return int(value.strip().lower() == "true")
    number = _parse_float(value, column, where)
    if not math.isfinite(number) or number != int(number):
        raise ValueError(f"{where}: column {column!r} must be an integer, got {value!r}")
    return int(number)


def _build_table(columns: Mapping[str, Sequence[Any]], wheres: list[str], *,
                 required: Sequence[str], known: Sequence[str], source: str) -> Table:
    """Typed, frame-sorted columns from raw values; ``wheres`` names each row in errors."""
    missing = [c for c in required if c not in columns]
    if missing:
        raise ValueError(f"{source}: missing column(s) {', '.join(missing)}; expected a header "
                         f"with at least {', '.join(required)} (all columns: "
                         f"{', '.join(known)})")
    n = len(wheres)
    if n == 0:
        raise ValueError(f"{source}: no data rows; expected one row per frame after the header "
                         f"{', '.join(known)}")
    table: Table = {}
    for name in known:
        raw = columns.get(name)
        if raw is None:  # optional column absent: NaN or ""
            table[name] = (np.full(n, "", dtype=object) if name in _TEXT_COLUMNS
                           else np.full(n, np.nan))
            continue
        if len(raw) != n:
            raise ValueError(f"{source}: column {name!r} has {len(raw)} values, expected {n}")
        if name in _TEXT_COLUMNS:
            table[name] = np.array(["" if v is None else str(v).strip() for v in raw],
                                   dtype=object)
        elif name in ("frame", "decoded"):
            table[name] = np.array([_parse_int(v, name, w) for v, w in zip(raw, wheres)],
                                   dtype=np.int64)
        else:
            table[name] = np.array([_parse_float(v, name, w) for v, w in zip(raw, wheres)],
                                   dtype=np.float64)
    frames = table["frame"]
    uniq, counts = np.unique(frames, return_counts=True)
    if (counts > 1).any():
        dup = uniq[counts > 1][:5].tolist()
        raise ValueError(f"{source}: frame numbers must be unique, got repeated frame(s) {dup}")
    order = np.argsort(frames, kind="stable")
    return {k: v[order] for k, v in table.items()}


def _read_csv(path: Path, *, required: Sequence[str], known: Sequence[str], kind: str) -> Table:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{kind} file not found: {path}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not a UTF-8 text file; expected a {kind} CSV") from None
    numbered = [(i, line) for i, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{path} is empty: expected a {kind} CSV ('# ' comment lines, then a "
                         f"header row {','.join(known)}, then one row per frame)")
    rows = list(csv.reader(line for _, line in numbered))
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise ValueError(f"{path}: repeated column names in the header {header}")
    columns: dict[str, list[str]] = {h: [] for h in header}
    wheres = []
    for (lineno, _), row in zip(numbered[1:], rows[1:]):
        if len(row) != len(header):
            raise ValueError(f"{path}, line {lineno}: {len(row)} fields, expected "
                             f"{len(header)} as in the header ({','.join(header)})")
        for h, v in zip(header, row):
            columns[h].append(v)
        wheres.append(f"{path}, line {lineno}")
    return _build_table(columns, wheres, required=required, known=known, source=str(path))


def _as_table(obj: Any, kind: str) -> Table:
    """A table from a CSV path, a mapping of columns, or a sequence of record dicts."""
    required, known = ((_POSE_REQUIRED, POSE_COLUMNS) if kind == "poses"
                       else (TRUTH_COLUMNS, TRUTH_COLUMNS))
    if isinstance(obj, (str, os.PathLike)):
        return _read_csv(Path(obj), required=required, known=known, kind=kind)
    if isinstance(obj, Mapping):
        if "frame" in obj and not np.isscalar(obj["frame"]):
            n = len(obj["frame"])
            return _build_table(obj, [f"{kind} row {i}" for i in range(n)],
                                required=required, known=known, source=kind)
        raise ValueError(f"{kind} as a mapping must hold columns (name -> sequence) with at "
                         f"least {', '.join(required)}")
    if isinstance(obj, Sequence) and all(isinstance(r, Mapping) for r in obj):
        present = set().union(*(r.keys() for r in obj)) if obj else set(required)
        columns = {c: [r.get(c) for r in obj] for c in present}
        return _build_table(columns, [f"{kind} record {i}" for i in range(len(obj))],
                            required=required, known=known, source=kind)
    raise TypeError(f"{kind} must be a CSV path, a mapping of columns or a sequence of record "
                    f"dicts, got {type(obj).__name__}")
