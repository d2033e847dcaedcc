"""Pose sinks (CSV, JSON lines), their readers, and truth files.

A pose CSV (format :data:`~holopose.track.records.FORMAT`)::

    # holopose-poses-3
    # units: t_s=s, x_um=um, y_um=um, z_um=um, alpha_rad=rad, sigma_xy_um=um, ...
    frame,t_s,x_um,...,note
    0,0.0,55000.123,...,

A JSON-lines pose stream: one header object ``{"format": "holopose-poses-3", "units": {...},
"columns": [...]}`` then one object per record. JSON has no NaN: NaN fields are written as
``null`` and read back as NaN.

Both sinks write and flush every record as it comes (optionally ``os.fsync`` too), so a run
that is killed leaves a valid file of every pose written so far; the readers drop an
incomplete last line (with a warning) for the same reason.

A truth CSV (format ``holopose-truth-1``) holds the rendered poses of a simulated stream,
columns :data:`~holopose.track.records.TRUTH_COLUMNS`.

The readers also take holopose-poses-1 files (holopose 0.1), which have no tilt columns
(:data:`~holopose.track.records.TILT_COLUMNS`), and holopose-poses-2 files, which have no Z-fit
columns (:data:`~holopose.track.records.Z_FIT_COLUMNS`): those read back as NaN.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, IO

import numpy as np

from holopose.io.writers import atomic_path
from holopose.track.records import (FORMAT, POSE_COLUMNS, POSE_UNITS, READABLE_FORMATS,
                                    OPTIONAL_COLUMNS, STREAM_COLUMNS, TRUTH_COLUMNS,
                                    format_value)

__all__ = ["CsvSink", "JsonLinesSink", "read_poses", "write_truth", "read_truth",
           "TRUTH_FORMAT", "json_header", "json_record", "decode_json_record"]

#: Format name of truth files.
TRUTH_FORMAT = "holopose-truth-1"

_INT_COLUMNS = ("frame", "decoded", "seq", "frames_dropped")
_STR_COLUMNS = ("mode", "note", "remeasure")
_TRUTH_UNITS = {"frame": "", "x_um": "um", "y_um": "um", "z_um": "um", "alpha_rad": "rad"}


def _units_line(columns: Sequence[str], units: Mapping[str, str]) -> str:
    return "# units: " + ", ".join(f"{c}={units[c]}" for c in columns if units.get(c))


def _check_record(record: Mapping[str, Any], seq: int = 0) -> Mapping[str, Any]:
    """The record, checked; one written before holopose-poses-4 (without
    :data:`~holopose.track.records.STREAM_COLUMNS`) gets them: ``seq`` (the writer's count),
    ``frames_dropped`` 0, NaN innovations, ``remeasure`` ""."""
    if not isinstance(record, Mapping):
        raise TypeError(f"a pose record is a dict with the keys {', '.join(POSE_COLUMNS)}; got "
                        f"{type(record).__name__}")
    if not any(c in record for c in STREAM_COLUMNS):
        record = {**record, "seq": int(seq), "frames_dropped": 0, "innovation_xy_um": math.nan,
                  "innovation_z_um": math.nan, "remeasure": ""}
    missing = [c for c in POSE_COLUMNS if c not in record]
    extra = sorted(set(record) - set(POSE_COLUMNS))
    if missing or extra:
        raise ValueError("a pose record has exactly the keys of holopose.track.records."
                         "POSE_COLUMNS" + (f"; missing {missing}" if missing else "")
                         + (f"; unexpected {extra}" if extra else ""))
    return record


def _plain(value: Any) -> Any:
    """NumPy scalars as Python ones, so that format_value and json see ints and floats."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def json_header() -> dict[str, Any]:
    """The header object that starts every JSON-lines pose stream (files and sockets)."""
    return {"format": FORMAT, "units": dict(POSE_UNITS), "columns": list(POSE_COLUMNS)}


def json_record(record: Mapping[str, Any], seq: int = 0) -> dict[str, Any]:
    """A pose record as a JSON-ready dict: NumPy scalars as Python numbers, NaN/inf as None
    (JSON has neither); keys in :data:`POSE_COLUMNS` order (``seq``: the sequence number of a
    record that lacks the holopose-poses-4 columns)."""
    record = _check_record(record, seq)
    out: dict[str, Any] = {}
    for c in POSE_COLUMNS:
        v = _plain(record[c])
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[c] = v
    return out


def decode_json_record(obj: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`json_record`: None back to NaN in the numeric columns. Keys beyond
    :data:`POSE_COLUMNS` (e.g. a socket stream's ``dropped``, ``sent_unix_s``) are kept."""
    missing = [c for c in POSE_COLUMNS if c not in obj and c not in OPTIONAL_COLUMNS]
    if missing:
        raise ValueError(f"a pose record needs the keys {', '.join(POSE_COLUMNS)}; missing "
                         f"{missing}")
    out = dict(obj)
    for c in OPTIONAL_COLUMNS:
        out.setdefault(c, None)      # a holopose-poses-1, -2 or -3 record
    for c in POSE_COLUMNS:
        if c in _STR_COLUMNS:
            out[c] = "" if out[c] is None else str(out[c])
        elif out[c] is None:
            out[c] = 0 if c in _INT_COLUMNS else math.nan
        elif isinstance(out[c], bool):
            out[c] = int(out[c])
    return out


class _Sink:
    """Shared file handling: open, write a line, flush (and fsync), close, context manager."""

    def __init__(self, fh: IO[str], owned: bool, fsync: bool, name: str):
        self._fh = fh
        self._owned = owned
        self._fsync = bool(fsync)
        self.name = name
        self.count = 0

    def _emit(self, text: str) -> None:
        if self._fh is None:
            raise ValueError(f"{type(self).__name__} for {self.name} is closed")
        self._fh.write(text)
        self._fh.flush()
        if self._fsync:
            try:
                os.fsync(self._fh.fileno())
            except (AttributeError, OSError, io.UnsupportedOperation):
                pass  # streams without a file descriptor (e.g. StringIO) cannot be synced

    @property
    def closed(self) -> bool:
        return self._fh is None

    def close(self) -> None:
        """Flush and close (a stream handed in by the caller is flushed, not closed)."""
        if self._fh is None:
            return
        fh, self._fh = self._fh, None
        try:
            fh.flush()
        finally:
            if self._owned:
                fh.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


class CsvSink(_Sink):
    """Writes pose records to a CSV file, one flushed row per record.

    Args:
        path: the output file (created or truncated; its folder is created).
        fsync: also ``os.fsync`` after every row, so that a power cut keeps every row (slower;
            flushing alone survives a killed process).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], *, fsync: bool = False):
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        super().__init__(open(p, "w", newline="", encoding="utf-8"), True, fsync, str(p))
        self.path = p
        self._emit(f"# {FORMAT}\n{_units_line(POSE_COLUMNS, POSE_UNITS)}\n"
                   + _csv_line(POSE_COLUMNS))

    def write(self, record: Mapping[str, Any]) -> None:
        """Append one record (a dict with exactly the keys of POSE_COLUMNS; one without the
        holopose-poses-4 stream columns gets them, ``seq`` its row number)."""
        record = _check_record(record, self.count)
        self._emit(_csv_line(format_value(_plain(record[c])) for c in POSE_COLUMNS))
        self.count += 1


def _csv_line(cells) -> str:
    # One string per row, written at once: a killed writer leaves whole rows, at worst one
    # partial last line, which the reader drops.
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(list(cells))
    return buf.getvalue()


class JsonLinesSink(_Sink):
    """Writes pose records as JSON lines: the header object, then one object per record.

    Args:
        path_or_stream: an output file path (created or truncated), or an open text stream
            (e.g. ``sys.stdout``), flushed after every record and left open by :meth:`close`.
        fsync: also ``os.fsync`` after every line (files only).
    """

    def __init__(self, path_or_stream: str | os.PathLike[str] | IO[str], *,
                 fsync: bool = False):
        if isinstance(path_or_stream, (str, os.PathLike)):
            p = Path(path_or_stream)
            p.parent.mkdir(parents=True, exist_ok=True)
            super().__init__(open(p, "w", encoding="utf-8"), True, fsync, str(p))
            self.path: Path | None = p
        elif hasattr(path_or_stream, "write"):
            if isinstance(path_or_stream, (io.RawIOBase, io.BufferedIOBase)):
                raise TypeError("JsonLinesSink writes text: give a text stream (open(..., 'w'))"
                                " or a path, not a binary stream")
            super().__init__(path_or_stream, False, fsync,
                             getattr(path_or_stream, "name", type(path_or_stream).__name__))
            self.path = None
        else:
            raise TypeError(f"path_or_stream must be a path or a writable text stream, got "
                            f"{type(path_or_stream).__name__}")
        self._emit(json.dumps(json_header()) + "\n")

    def write(self, record: Mapping[str, Any]) -> None:
        """Append one record (a dict with exactly the keys of POSE_COLUMNS; one without the
        holopose-poses-4 stream columns gets them, ``seq`` its row number)."""
        self._emit(json.dumps(json_record(record, self.count), allow_nan=False) + "\n")
        self.count += 1


# --------------------------------------------------------------------------- readers
def _column_array(name: str, values: list[Any]) -> np.ndarray:
    if name in _STR_COLUMNS:
        return np.array(values, dtype=str) if values else np.array([], dtype=str)
    if name in _INT_COLUMNS:
        return np.array(values, dtype=np.int64)
    return np.array(values, dtype=np.float64)


def _drop_partial(path: Path, what: str) -> None:
    warnings.warn(f"{path}: dropped an incomplete last {what} (the writer was stopped while "
                  f"writing it)", RuntimeWarning, stacklevel=3)


def _read_text(path: str | os.PathLike[str]) -> tuple[Path, str]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such file: {p}")
    try:
        return p, p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p} is not a text file; expected a holopose pose CSV or JSON-lines "
                         f"file") from exc


def _parse_csv(p: Path, text: str, fmt: str | tuple[str, ...], columns: Sequence[str],
               converters: Mapping[str, Any], optional: Sequence[str] = ()
               ) -> dict[str, np.ndarray]:
    """Columns of a holopose CSV; ``fmt``: the format name(s) accepted; ``optional``: columns
    that an older format lacks (NaN then)."""
    accepted = (fmt,) if isinstance(fmt, str) else tuple(fmt)
    fmt = accepted[0]
    lines = text.splitlines(keepends=True)
    k = 0
    formats = []
    while k < len(lines) and lines[k].startswith("#"):
        head = lines[k][1:].strip()
        if head.startswith("holopose-"):
            formats.append(head)
        k += 1
    if formats and formats[0] not in accepted:
        raise ValueError(f"{p} is a {formats[0]} file; expected {' or '.join(accepted)}")
    body = "".join(lines[k:])
    rows = list(csv.reader(io.StringIO(body)))
    if not rows:
        raise ValueError(f"{p} has no header row; expected a {fmt} CSV whose header lists "
                         f"{', '.join(columns)}")
    header = rows[0]
    missing = [c for c in columns if c not in header and c not in optional]
    if missing:
        raise ValueError(f"{p}: the header row {header} lacks {missing}; expected a {fmt} CSV "
                         f"with the columns {', '.join(columns)}")
    order = list(columns)
    absent = [c for c in columns if c not in header]
    columns = [c for c in columns if c in header]
    where = {c: header.index(c) for c in columns}
    data: dict[str, list[Any]] = {c: [] for c in columns}
    body_rows = rows[1:]
    if body_rows and not body.endswith("\n"):
        # Writers end every row with a newline: one without is a row cut short, whose last
        # cell may parse (e.g. "3." for "3.25") yet be wrong.
        body_rows = body_rows[:-1]
        _drop_partial(p, "row")
    for n, row in enumerate(body_rows):
        try:
            if len(row) != len(header):
                raise ValueError(f"{len(row)} cells for {len(header)} columns")
            parsed = {c: converters[c](row[where[c]]) for c in columns}
        except ValueError as exc:
            raise ValueError(f"{p}: data row {n + 1} is malformed ({exc}); expected {fmt} "
                             f"rows") from None
        for c in columns:
            data[c].append(parsed[c])
    out = {c: _column_array(c, data[c]) for c in columns}
    n = len(body_rows) if not columns else len(out[columns[0]])
    for c in absent:
        out[c] = _absent_column(c, n)
    return {c: out[c] for c in order}


def _absent_column(name: str, n: int) -> np.ndarray:
    """A column an older pose file lacks: NaN, or for the stream columns of
    holopose-poses-4 the row number (``seq``), 0 (``frames_dropped``) and "" (``remeasure``)."""
    if name == "seq":
        return np.arange(n, dtype=np.int64)
    if name in _INT_COLUMNS:
        return np.zeros(n, dtype=np.int64)
    if name in _STR_COLUMNS:
        return np.full(n, "", dtype=str) if n else np.array([], dtype=str)
    return np.full(n, np.nan)


def _pose_converters() -> dict[str, Any]:
    conv: dict[str, Any] = {}
    for c in POSE_COLUMNS:
        if c in _STR_COLUMNS:
            conv[c] = str
        elif c in _INT_COLUMNS:
            conv[c] = int
        else:
            conv[c] = float
    return conv


def _parse_jsonl(p: Path, text: str) -> dict[str, np.ndarray]:
    lines = text.splitlines()
    try:
        header = json.loads(lines[0])
    except (IndexError, json.JSONDecodeError):
        header = None
    if not isinstance(header, dict) or header.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{p}: the first line is not a {FORMAT} header object; expected "
                         f'{{"format": "{FORMAT}", "units": ..., "columns": ...}}')
    data: dict[str, list[Any]] = {c: [] for c in POSE_COLUMNS}
    converters = _pose_converters()
    body = [(n, line) for n, line in enumerate(lines[1:], start=2) if line.strip()]
    had_seq = False
    for i, (n, line) in enumerate(body):
        try:
            obj = json.loads(line)
            had_seq = had_seq or (isinstance(obj, dict) and "seq" in obj)
            rec = decode_json_record(obj)
            parsed = {c: conv(rec[c]) for c, conv in converters.items()}
        except (json.JSONDecodeError, ValueError, TypeError) as exc:
            if i == len(body) - 1 and not text.endswith("\n"):
                _drop_partial(p, "line")
                break
            raise ValueError(f"{p}: line {n} is not a pose record ({exc})") from None
        for c in POSE_COLUMNS:
            data[c].append(parsed[c])
    out = {c: _column_array(c, data[c]) for c in POSE_COLUMNS}
    if not had_seq:     # an older file: the records in order
        out["seq"] = _absent_column("seq", len(out["frame"]))
    return out


def read_poses(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a pose file written by :class:`CsvSink` or :class:`JsonLinesSink`.

    Returns:
        {column: array (N,)} for every column of POSE_COLUMNS: ``frame`` and ``decoded`` int64,
        ``mode`` and ``note`` str, the others float64 (lengths um, angles rad, times s or ms as
        the name says; NaN where the record had none).

    Raises:
        ValueError: the file is neither format, or a row in the middle is malformed.
    """
    p, text = _read_text(path)
    start = text.lstrip()
    if start.startswith("{"):
        return _parse_jsonl(p, text)
    if start.startswith("#") or start.startswith("frame"):
        return _parse_csv(p, text, READABLE_FORMATS, POSE_COLUMNS, _pose_converters(),
                          optional=OPTIONAL_COLUMNS)
    raise ValueError(f"{p} is neither a {FORMAT} CSV (first line '# {FORMAT}') nor a JSON-lines "
                     f"pose file (first line a header object)")


def write_truth(path: str | os.PathLike[str], poses: Sequence[Any]) -> Path:
    """Write the true poses of a stream (frame k = poses[k]) as a truth CSV, atomically.

    Args:
        path: the output .csv.
        poses: holopose.Pose objects, one per frame.

    Columns TRUTH_COLUMNS: frame, x_um, y_um, z_um (um), alpha_rad (rad).
    """
    from holopose.pattern.frame import Pose
    poses = list(poses)
    for k, pose in enumerate(poses):
        if not isinstance(pose, Pose):
            raise TypeError(f"poses must be holopose.Pose objects; item {k} is "
                            f"{type(pose).__name__}")
    lines = [f"# {TRUTH_FORMAT}\n", _units_line(TRUTH_COLUMNS, _TRUTH_UNITS) + "\n",
             _csv_line(TRUTH_COLUMNS)]
    for k, pose in enumerate(poses):
        lines.append(_csv_line(format_value(k if c == "frame" else float(getattr(pose, c)))
                               for c in TRUTH_COLUMNS))
    p = Path(path)
    with atomic_path(p) as tmp:
        tmp.write_text("".join(lines), encoding="utf-8")
    return p


def read_truth(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read a truth CSV written by :func:`write_truth` (or any CSV with ``#`` comment lines
    and a header row holding TRUTH_COLUMNS, like ``holopose demo``'s truth.csv).

    Returns:
        {column: array (N,)} for TRUTH_COLUMNS: ``frame`` int64, the others float64 (um, rad).
    """
    p, text = _read_text(path)
    conv = {c: (int if c == "frame" else float) for c in TRUTH_COLUMNS}
    return _parse_csv(p, text, TRUTH_FORMAT, TRUTH_COLUMNS, conv)
