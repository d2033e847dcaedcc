"""Reports of a pose run: accuracy against the truth, figures, and one self-contained HTML page.

Interface layer (DESIGN.md section 4): it reads the pose CSV that the tracker's sinks write
(:mod:`holopose.track.records`), optionally the truth CSV of a simulated stream, and writes
PNG figures and an HTML page that embeds them, so that one file can be mailed or archived.

Errors are reported in the units a person compares with the targets: X and Y in nm, Z in um,
alpha in urad. Positions are absolute pattern coordinates (tens of mm, DESIGN.md section 2),
so every difference is taken in float64 before any scaling.

Outliers:

- **with truth** (:func:`compare_to_truth`): a decoded frame is an outlier on an axis when its
  |measured - truth| exceeds that axis's threshold (defaults :data:`DEFAULT_THRESHOLDS`: 50 nm
  in X and Y, 0.3 um in Z, 100 urad in alpha, the project's demo targets). Undecoded frames are
  never outliers; they are counted on their own.
- **without truth** (:func:`pose_stats`): a decoded frame is a *jump* when its value departs
  from the straight line through its two neighbouring decoded frames (by frame number) by more
  than :data:`JUMP_FACTOR` x the threshold, and by more than either neighbour departs from its
  own line. One wrong frame between good ones is flagged; the two frames beside it (whose lines
  pass through the wrong one) and a genuine step are not. The first and last decoded frames are
  not judged.
"""
from __future__ import annotations

import base64
import csv
import datetime
import html
import json
import math
import os
import platform
import textwrap
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from holopose.io.writers import atomic_path
from holopose.track.records import MODES, POSE_COLUMNS, POSE_UNITS, TRUTH_COLUMNS

__all__ = ["DEFAULT_THRESHOLDS", "ERROR_UNITS", "JUMP_FACTOR", "compare_to_truth", "pose_stats",
           "summary_text", "make_report"]

#: Outlier thresholds per axis, in :data:`ERROR_UNITS` (the project's demo targets).
DEFAULT_THRESHOLDS: dict[str, float] = {"x": 50.0, "y": 50.0, "z": 0.3, "alpha": 100.0}

#: Units of the reported errors and thresholds.
ERROR_UNITS: dict[str, str] = {"x": "nm", "y": "nm", "z": "um", "alpha": "urad"}

#: Without truth, a jump must exceed this many times the axis threshold.
JUMP_FACTOR = 10.0

# axis -> (record column, factor from the file unit to the error unit, digits shown)
_AXES: dict[str, tuple[str, float, int]] = {
    "x": ("x_um", 1e3, 1), "y": ("y_um", 1e3, 1), "z": ("z_um", 1.0, 3),
    "alpha": ("alpha_rad", 1e6, 1)}
_LABELS = {"x": "X", "y": "Y", "z": "Z", "alpha": "alpha"}

_POSE_REQUIRED = ("frame", "x_um", "y_um", "z_um", "alpha_rad", "decoded")
_TEXT_COLUMNS = ("mode", "note")
_DPI = 110
_OUTLIER_COLOUR = "tab:red"
_LIST_SHOWN = 12  # frame numbers spelled out in the text summary before "..."

Table = dict[str, np.ndarray]


# =========================================================================== reading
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


# =========================================================================== statistics
def _thresholds(thresholds: Mapping[str, float] | None) -> dict[str, float]:
    out = dict(DEFAULT_THRESHOLDS)
    if thresholds:
        unknown = sorted(set(thresholds) - set(out))
        if unknown:
            raise ValueError(f"unknown threshold axis {unknown}; expected some of "
                             f"{sorted(out)} (in {ERROR_UNITS})")
        for k, v in thresholds.items():
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0):
                raise ValueError(f"threshold {k!r} must be a finite number > 0 "
                                 f"({ERROR_UNITS[k]}), got {v!r}")
            out[k] = float(v)
    return out


def _wrap(d: np.ndarray) -> np.ndarray:
    """Angles (rad) into [-pi, pi)."""
    return np.remainder(d + np.pi, 2 * np.pi) - np.pi


def _errors(poses: Table, truth: Table) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray],
                                                  np.ndarray]:
    """Per-frame errors of the pose rows that have a truth row.

    Returns (frames (n,), decoded (n,) bool, errors axis -> (n,) in ERROR_UNITS with NaN where
    undecoded or unknown, indices of the matched rows into ``poses``).
    """
    rows = np.nonzero(np.isin(poses["frame"], truth["frame"]))[0]
    t_idx = np.searchsorted(truth["frame"], poses["frame"][rows])
    decoded = poses["decoded"][rows] != 0
    errors = {}
    for axis, (column, factor, _) in _AXES.items():
        # float64 difference of absolute values first: 55 000 um to the nm needs ~11 digits.
        d = poses[column][rows].astype(np.float64) - truth[column][t_idx].astype(np.float64)
        if axis == "alpha":
            d = _wrap(d)
        errors[axis] = np.where(decoded, d * factor, np.nan)
    return poses["frame"][rows], decoded, errors, rows


def _frames(values: np.ndarray) -> list[int]:
    return [int(f) for f in values]


def _common(poses: Table, rows: np.ndarray) -> dict[str, Any]:
    """Counts of decoded/undecoded frames, modes and timings over ``rows`` of ``poses``."""
    decoded = poses["decoded"][rows] != 0
    frames = poses["frame"][rows]
    modes: dict[str, int] = {}
    for m in poses["mode"][rows]:
        modes[m or "?"] = modes.get(m or "?", 0) + 1
    times = poses["time_ms"][rows]
    timing = None
    if np.isfinite(times).any():
        timing = {"all": _time_stats(times)}
        for m in modes:
            sel = np.array([(v or "?") == m for v in poses["mode"][rows]])
            if np.isfinite(times[sel]).any():
                timing[m] = _time_stats(times[sel])
    return {"n_frames": int(len(rows)), "n_decoded": int(decoded.sum()),
            "n_undecoded": int((~decoded).sum()), "undecoded_frames": _frames(frames[~decoded]),
            "modes": modes, "time_ms": timing}


def _time_stats(t: np.ndarray) -> dict[str, float]:
    t = t[np.isfinite(t)]
    return {"n": int(t.size), "median": float(np.median(t)),
            "p95": float(np.percentile(t, 95)), "max": float(t.max()), "mean": float(t.mean())}


def compare_to_truth(poses: Any, truth: Any, *,
                     thresholds: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Accuracy of a pose run against the true poses, matched by frame number.

    Args:
        poses: a pose CSV path (:mod:`holopose.track.records` format), a mapping of columns,
            or a sequence of record dicts.
        truth: a truth CSV path (columns ``TRUTH_COLUMNS``), a mapping or records.
        thresholds: outlier thresholds per axis ("x", "y" in nm, "z" in um, "alpha" in urad);
            missing axes keep :data:`DEFAULT_THRESHOLDS`.

    Errors are measured - truth, alpha wrapped into [-pi, pi) before scaling. Only pose rows
    whose frame is in the truth count; an undecoded frame (``decoded`` = 0) counts in
    ``n_undecoded``, never as an outlier. An axis's statistics use the decoded frames where
    both values are finite.

    Returns:
        A dict: ``kind`` ("truth"), ``n_records`` (pose rows), ``n_frames`` (rows matched with
        the truth), ``n_decoded``, ``n_undecoded``, ``undecoded_frames``, ``unmatched_frames``
        (pose frames absent from the truth), ``n_truth_only``, ``thresholds``, ``units``,
        ``outlier_rule``, ``outlier_frames`` (frames beyond the threshold on any axis),
        ``n_outliers``, ``modes`` (records per mode), ``time_ms`` (median, p95, max, mean per
        mode and "all", or None) and ``axes``: for each of "x", "y", "z", "alpha" a dict with
        ``unit``, ``n`` (frames with an error), ``n_total``, ``mae``, ``rms``, ``max_abs``,
        ``median`` (of the signed error), ``mean`` (bias), ``std``, ``threshold``,
        ``n_outliers`` and ``outlier_frames``.

    Raises:
        ValueError: an empty or malformed table, or no frame in common.
    """
    p = _as_table(poses, "poses")
    t = _as_table(truth, "truth")
    thr = _thresholds(thresholds)
    frames, decoded, errors, rows = _errors(p, t)
    if len(rows) == 0:
        raise ValueError(f"no frame in common between the poses (frames {int(p['frame'][0])}.."
                         f"{int(p['frame'][-1])}) and the truth (frames {int(t['frame'][0])}.."
                         f"{int(t['frame'][-1])}); expected matching frame numbers")
    stats: dict[str, Any] = {"kind": "truth", "n_records": int(len(p["frame"]))}
    stats.update(_common(p, rows))
    stats["unmatched_frames"] = _frames(np.setdiff1d(p["frame"], t["frame"]))
    stats["n_truth_only"] = int(len(np.setdiff1d(t["frame"], p["frame"])))
    stats["thresholds"] = thr
    stats["units"] = dict(ERROR_UNITS)
    stats["outlier_rule"] = ("a decoded frame whose |measured - truth| exceeds the axis "
                             "threshold; undecoded frames are counted apart")
    axes = {}
    union: set[int] = set()
    for axis, err in errors.items():
        ok = np.isfinite(err)
        e = err[ok]
        out = ok & (np.abs(np.where(ok, err, 0.0)) > thr[axis])
        out_frames = _frames(frames[out])
        union.update(out_frames)
        if e.size:
            summary = {"mae": float(np.mean(np.abs(e))), "rms": float(np.sqrt(np.mean(e * e))),
                       "max_abs": float(np.max(np.abs(e))), "median": float(np.median(e)),
                       "mean": float(np.mean(e)), "std": float(np.std(e))}
        else:
            summary = dict.fromkeys(("mae", "rms", "max_abs", "median", "mean", "std"),
                                    math.nan)
        axes[axis] = {"unit": ERROR_UNITS[axis], "n": int(e.size), "n_total": int(len(rows)),
                      **summary, "threshold": thr[axis], "n_outliers": len(out_frames),
                      "outlier_frames": out_frames}
    stats["axes"] = axes
    stats["outlier_frames"] = sorted(union)
    stats["n_outliers"] = len(union)
    return stats


def _jumps(frames: np.ndarray, values: np.ndarray, *, angle: bool
           ) -> tuple[np.ndarray, np.ndarray]:
    """Departures of each interior point from the line through its two neighbours.

    Args:
        frames: (n,) increasing frame numbers of the decoded points; values: (n,) float64.

    Returns:
        (residual (n,) with NaN at both ends, jump (n,) bool): a jump is a residual larger in
        magnitude than both neighbours' residuals (ends count as 0); the caller applies the
        size threshold.
    """
    n = len(values)
    r = np.full(n, np.nan)
    if n >= 3:
        f = frames.astype(np.float64)
        w = (f[1:-1] - f[:-2]) / (f[2:] - f[:-2])
        d_prev = values[1:-1] - values[:-2]
        d_span = values[2:] - values[:-2]
        if angle:
            d_prev, d_span = _wrap(d_prev), _wrap(d_span)
        r[1:-1] = d_prev - w * d_span
    a = np.abs(np.nan_to_num(r, nan=0.0))
    left = np.concatenate(([0.0], a[:-1]))
    right = np.concatenate((a[1:], [0.0]))
    return r, (a > left) & (a > right)


def pose_stats(poses: Any, *, thresholds: Mapping[str, float] | None = None) -> dict[str, Any]:
    """What can be said of a pose run without the truth: counts, timings, jumps and jitter.

    Args:
        poses: a pose CSV path, a mapping of columns or a sequence of record dicts.
        thresholds: as in :func:`compare_to_truth`; a jump must exceed
            :data:`JUMP_FACTOR` x the threshold (see the module docstring for the rule).

    Returns:
        A dict with ``kind`` = "self", the counts, ``modes`` and ``time_ms`` of
        :func:`compare_to_truth`, ``outlier_frames`` (jumps on any axis), ``n_outliers``,
        ``outlier_rule`` and ``axes``: per axis ``unit``, ``n`` (decoded frames with a value),
        ``n_total``, ``threshold`` (the jump size, in ``unit``), ``jitter`` (a robust 1-sigma
        frame-to-frame noise, 1.4826 median |residual| / sqrt(1.5), in ``unit``; exact for
        equally spaced frames of a motion that is straight over three frames),
        ``n_outliers`` and ``outlier_frames``.
    """
    p = _as_table(poses, "poses")
    thr = _thresholds(thresholds)
    rows = np.arange(len(p["frame"]))
    stats: dict[str, Any] = {"kind": "self", "n_records": int(len(rows))}
    stats.update(_common(p, rows))
    stats["thresholds"] = thr
    stats["units"] = dict(ERROR_UNITS)
    stats["outlier_rule"] = (f"a decoded frame that departs from the line through its two "
                             f"decoded neighbours by more than {JUMP_FACTOR:g} x the threshold, "
                             f"and more than they do; undecoded frames are counted apart")
    axes = {}
    union: set[int] = set()
    decoded = p["decoded"] != 0
    for axis, (column, factor, _) in _AXES.items():
        ok = decoded & np.isfinite(p[column])
        f, v = p["frame"][ok], p[column][ok]
        r, peak = _jumps(f, v, angle=axis == "alpha")
        r = r * factor
        size = JUMP_FACTOR * thr[axis]
        out = peak & (np.abs(np.nan_to_num(r, nan=0.0)) > size)
        out_frames = _frames(f[out])
        union.update(out_frames)
        finite = r[np.isfinite(r)]
        jitter = (float(1.4826 * np.median(np.abs(finite)) / math.sqrt(1.5)) if finite.size
                  else math.nan)
        axes[axis] = {"unit": ERROR_UNITS[axis], "n": int(ok.sum()), "n_total": int(len(rows)),
                      "threshold": size, "jitter": jitter, "n_outliers": len(out_frames),
                      "outlier_frames": out_frames}
    stats["axes"] = axes
    stats["outlier_frames"] = sorted(union)
    stats["n_outliers"] = len(union)
    return stats


# =========================================================================== text
def _fmt(value: Any, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _frame_list(frames: Sequence[int], shown: int = _LIST_SHOWN) -> str:
    if not frames:
        return "none"
    head = ", ".join(str(f) for f in frames[:shown])
    return head if len(frames) <= shown else f"{head}, ... ({len(frames)} in all)"


def _percent(a: int, b: int) -> str:
    return f"{100 * a / b:.1f} %" if b else "-"


def summary_text(stats: Mapping[str, Any]) -> str:
    """A few lines for a terminal, from :func:`compare_to_truth` or :func:`pose_stats`."""
    n, dec = stats["n_frames"], stats["n_decoded"]
    lines = [f"{n} frames, {dec} decoded ({_percent(dec, n)}), {stats['n_undecoded']} "
             f"undecoded: {_frame_list(stats['undecoded_frames'])}"]
    axes = stats["axes"]

    def row(cells: Sequence[str], widths: Sequence[int]) -> str:
        # Right-aligned columns, always one space apart even when a number overflows.
        first = f"{cells[0]:<{widths[0]}}"
        return first + "".join(" " + f"{c:>{w}}" for c, w in zip(cells[1:], widths[1:]))

    if stats["kind"] == "truth":
        if stats.get("unmatched_frames"):
            lines.append(f"{len(stats['unmatched_frames'])} pose frames have no truth "
                         f"(left out): {_frame_list(stats['unmatched_frames'])}")
        if stats.get("n_truth_only"):
            lines.append(f"{stats['n_truth_only']} truth frames have no pose record")
        widths = (12, 5, 9, 9, 9, 9, 7, 6)
        lines.append(row(("error", "n", "MAE", "RMS", "median", "max|e|", "limit", ">limit"),
                         widths))
        for axis, a in axes.items():
            d = _AXES[axis][2]
            lines.append(row((f"{_LABELS[axis]} ({a['unit']})", str(a["n"]),
                              _fmt(a["mae"], d), _fmt(a["rms"], d), _fmt(a["median"], d),
                              _fmt(a["max_abs"], d), f"{a['threshold']:g}",
                              str(a["n_outliers"])), widths))
        lines.append(f"outlier frames (|error| > limit on any axis): "
                     f"{_frame_list(stats['outlier_frames'])}")
    else:
        widths = (12, 5, 9, 9, 6)
        lines.append(row(("no truth", "n", "jitter", "jump >", "jumps"), widths))
        for axis, a in axes.items():
            d = _AXES[axis][2]
            lines.append(row((f"{_LABELS[axis]} ({a['unit']})", str(a["n"]),
                              _fmt(a["jitter"], d), f"{a['threshold']:g}",
                              str(a["n_outliers"])), widths))
        lines.append(f"jump frames: {_frame_list(stats['outlier_frames'])}")
    timing = stats.get("time_ms")
    if timing:
        t = timing["all"]
        per_mode = ", ".join(f"{m} {v['median']:.1f}" for m, v in timing.items() if m != "all")
        lines.append(f"time per frame: median {t['median']:.1f} ms, 95 % {t['p95']:.1f} ms, "
                     f"max {t['max']:.1f} ms (median by mode: {per_mode})")
    return "\n".join(lines)


# =========================================================================== figures
def _new_figure(figsize: tuple[float, float]) -> Any:
    # A bare Figure with its own Agg canvas: no pyplot, so no global backend switch and no
    # figure manager keeping figures alive in a long-running process.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> Path:
    with warnings.catch_warnings():
        # tight_layout warns on 3-D axes and colour bars; the result is still fine.
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=_DPI)
    return path


def _origin(poses: Table, truth: Table | None) -> dict[str, float]:
    """The reference (first decoded pose, else the first truth row) for relative plots."""
    ok = (poses["decoded"] != 0) & np.isfinite(poses["x_um"]) & np.isfinite(poses["y_um"])
    if ok.any():
        i = int(np.argmax(ok))
        src = poses
    elif truth is not None:
        i, src = 0, truth
    else:
        return {"x_um": 0.0, "y_um": 0.0, "alpha_rad": 0.0}
    alpha = src["alpha_rad"][i]
    return {"x_um": float(src["x_um"][i]), "y_um": float(src["y_um"][i]),
            "alpha_rad": float(alpha) if np.isfinite(alpha) else 0.0}


def _plot_values(table: Table, origin: dict[str, float]) -> dict[str, np.ndarray]:
    """x, y as um from the origin, z in um, alpha as mrad from the origin (float64)."""
    return {"x": table["x_um"] - origin["x_um"], "y": table["y_um"] - origin["y_um"],
            "z": table["z_um"].astype(np.float64),
            "alpha": _wrap(table["alpha_rad"] - origin["alpha_rad"]) * 1e3}


_PLOT_LABELS = {"x": "X - X0 (um)", "y": "Y - Y0 (um)", "z": "Z (um)",
                "alpha": "alpha - alpha0 (mrad)"}


def _trajectory_figure(poses: Table, truth: Table | None, stats: Mapping[str, Any],
                       title: str, path: Path) -> Path:
    origin = _origin(poses, truth)
    fig = _new_figure((7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    v = _plot_values(poses, origin)
    ok = (poses["decoded"] != 0) & np.isfinite(v["x"]) & np.isfinite(v["y"]) \
        & np.isfinite(v["z"])
    if truth is not None:
        tv = _plot_values(truth, origin)
        ax.plot(tv["x"], tv["y"], tv["z"], color="k", lw=0.7, alpha=0.7, label="truth")
    if ok.any():
        ax.plot(v["x"][ok], v["y"][ok], v["z"][ok], color="tab:blue", lw=0.5, alpha=0.5)
        size = 9 if ok.sum() <= 500 else 2
        sc = ax.scatter(v["x"][ok], v["y"][ok], v["z"][ok], c=poses["frame"][ok], s=size,
                        cmap="viridis", depthshade=False, label="measured")
        cb = fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.12)
        cb.set_label("frame")
        bad = ok & np.isin(poses["frame"], stats["outlier_frames"])
        if bad.any():
            ax.scatter(v["x"][bad], v["y"][bad], v["z"][bad], color=_OUTLIER_COLOUR, s=30,
                       depthshade=False, label=f"outliers ({int(bad.sum())})")
        ax.legend(fontsize=8, loc="upper left")
    else:
        ax.text2D(0.5, 0.5, "no decoded pose", transform=ax.transAxes, ha="center",
                  color=_OUTLIER_COLOUR)
    ax.set_xlabel("X - X0 (um)", fontsize=9)
    ax.set_ylabel("Y - Y0 (um)", fontsize=9)
    ax.set_zlabel("Z (um)", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{title}: measured path, {int(ok.sum())} decoded poses\n"
                 f"X0 = {origin['x_um']:.3f} um, Y0 = {origin['y_um']:.3f} um "
                 f"(first decoded pose)", fontsize=9)
    return _save(fig, path)


def _axes_figure(poses: Table, truth: Table | None, stats: Mapping[str, Any], title: str,
                 path: Path) -> Path:
    from matplotlib.ticker import MaxNLocator
    origin = _origin(poses, truth)
    v = _plot_values(poses, origin)
    tv = _plot_values(truth, origin) if truth is not None else None
    decoded = poses["decoded"] != 0
    frames = poses["frame"]
    undecoded = frames[~decoded]
    fig = _new_figure((8.5, 8.5))
    axs = fig.subplots(4, 1, sharex=True)
    for ax, axis in zip(axs, ("x", "y", "z", "alpha")):
        if tv is not None:
            # Above the points: a long run's points would hide it otherwise.
            ax.plot(truth["frame"], tv[axis], color="k", lw=0.8, alpha=0.8, zorder=3,
                    label="truth")
        ok = decoded & np.isfinite(v[axis])
        ax.plot(frames[ok], v[axis][ok], ".", color="tab:blue", ms=3.5, label="measured")
        bad = ok & np.isin(frames, stats["axes"][axis]["outlier_frames"])
        if bad.any():
            ax.plot(frames[bad], v[axis][bad], "o", color=_OUTLIER_COLOUR, ms=5, zorder=4,
                    label="outlier" if stats["kind"] == "truth" else "jump")
        if undecoded.size:
            # Along the bottom edge, in axes coordinates: visible whatever the data range.
            ax.plot(undecoded, np.full(undecoded.size, 0.03), "|", color="0.35", ms=9,
                    mew=1.5, transform=ax.get_xaxis_transform(), clip_on=False,
                    label=f"undecoded ({undecoded.size})")
        ax.set_ylabel(_PLOT_LABELS[axis], fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4,
                  frameon=False)
    axs[-1].set_xlabel("frame")
    axs[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(f"{title}: pose against frame\nX0 = {origin['x_um']:.3f} um, "
                 f"Y0 = {origin['y_um']:.3f} um, alpha0 = {origin['alpha_rad']:.6f} rad "
                 f"(first decoded pose)", fontsize=9)
    return _save(fig, path)


def _errors_figure(poses: Table, truth: Table, stats: Mapping[str, Any], title: str,
                   path: Path) -> Path:
    _, _, errors, _ = _errors(poses, truth)
    fig = _new_figure((9.0, 6.5))
    axs = fig.subplots(2, 2).ravel()
    for ax, (axis, err) in zip(axs, errors.items()):
        a = stats["axes"][axis]
        e = err[np.isfinite(err)]
        thr = a["threshold"]
        unit = a["unit"]
        if e.size:
            lim = max(float(np.max(np.abs(e))) * 1.05, 1.2 * thr)
            bins = int(np.clip(e.size // 2, 40, 80))
            ax.hist(e, bins=bins, range=(-lim, lim), color="tab:blue")
            inside = np.abs(e) <= thr
            if (~inside).any():  # the outliers in red on top of the same bins
                ax.hist(e[~inside], bins=bins, range=(-lim, lim), color=_OUTLIER_COLOUR)
            ax.set_xlim(-lim, lim)
        else:
            ax.text(0.5, 0.5, "no decoded frame", transform=ax.transAxes, ha="center")
        for s in (-thr, thr):
            ax.axvline(s, color=_OUTLIER_COLOUR, ls="--", lw=1)
        d = _AXES[axis][2]
        ax.set_title(f"{_LABELS[axis]}: RMS {_fmt(a['rms'], d)} {unit}, median "
                     f"{_fmt(a['median'], d)} {unit}\n{a['n_outliers']} of {a['n']} beyond "
                     f"+-{thr:g} {unit}", fontsize=9)
        ax.set_xlabel(f"{_LABELS[axis]} error, measured - truth ({unit})", fontsize=9)
        ax.set_ylabel("frames", fontsize=9)
        ax.tick_params(labelsize=8)
    fig.suptitle(f"{title}: errors against the truth ({stats['n_decoded']} of "
                 f"{stats['n_frames']} frames decoded)", fontsize=10)
    return _save(fig, path)


def _timing_figure(poses: Table, title: str, path: Path) -> Path:
    from matplotlib.ticker import MaxNLocator
    t = poses["time_ms"]
    fig = _new_figure((9.5, 3.8))
    ax1, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": (2, 1)})
    modes = [m for m in MODES if m in set(poses["mode"])]
    modes += sorted(set(poses["mode"]) - set(modes))
    ok_all = np.isfinite(t)
    hi = float(np.max(t[ok_all]))
    lo = float(np.min(t[ok_all]))
    span = (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)
    for m in modes:
        sel = (poses["mode"] == m) & ok_all
        if not sel.any():
            continue
        label = f"{m or '?'} ({int(sel.sum())})"
        ax1.plot(poses["frame"][sel], t[sel], ".", ms=3.5, label=label)
        ax2.hist(t[sel], bins=30, range=span, alpha=0.6, label=label)
    med = float(np.median(t[ok_all]))
    ax1.axhline(med, color="k", lw=0.7, ls=":")
    ax1.set_xlabel("frame")
    ax1.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax1.set_ylabel("time per frame (ms)")
    ax1.set_title(f"{title}: time per frame by mode\nmedian {med:.1f} ms "
                  f"({1e3 / med:.0f} frames/s)" if med > 0 else f"{title}: time per frame",
                  fontsize=9)
    ax1.legend(fontsize=7)
    ax1.grid(alpha=0.3)
    ax2.set_xlabel("time per frame (ms)")
    ax2.set_ylabel("frames")
    ax2.set_title("distribution", fontsize=9)
    return _save(fig, path)


def _hologram_figure(hologram: np.ndarray, setup: Any, record: dict[str, Any], z_um: float,
                     z_source: str, title: str, path: Path) -> tuple[Path, dict[str, Any]]:
    """Raw hologram, reconstruction at Z, and the decoder's reading of it."""
    from holopose.optics import reconstruct
    from holopose.pattern.decode import decode_pattern
    h, w = hologram.shape
    px = setup.pixel_um
    extent = (0.0, w * px, h * px, 0.0)
    info: dict[str, Any] = {"frame": record["frame"], "z_um": z_um, "z_source": z_source}
    field = result = None
    try:
        field = reconstruct(hologram, setup, z_um, carrier_cpp=setup.carrier_cpp)
        result = decode_pattern(field, period_um=setup.pattern.period_um,
                                code_bits=setup.pattern.code_bits, pixel_um=setup.pixel_um)
    except (ValueError, RuntimeError) as exc:  # a blank or odd frame still gets its panel
        info.update(decoded=False, reason=f"{type(exc).__name__}: {exc}")
    if result is not None:
        info.update(decoded=bool(result.decoded), reason=result.reason, x_um=result.x_um,
                    y_um=result.y_um, alpha_rad=result.alpha_rad, bits_read=result.bits_read,
                    margin=result.margin, pixel_um=result.pixel_um,
                    period_px=result.period_px)
    details = result.details if result is not None else {}

    fig = _new_figure((12.5, 8.0))
    axs = fig.subplots(2, 3)
    ax = axs[0, 0]
    im = ax.imshow(hologram, cmap="gray", extent=extent)
    fig.colorbar(im, ax=ax, shrink=0.8, label="DN")
    ax.set_title(f"raw hologram ({h} x {w} px)\nmean {hologram.mean():.0f}, std "
                 f"{hologram.std():.0f} DN; inset: centre 48 px", fontsize=9)
    # Downsampled to a panel, the 2.66 px fringes alias into moire; a small inset shows them.
    inset = ax.inset_axes((0.62, 0.62, 0.36, 0.36))
    c0, r0 = max(0, w // 2 - 24), max(0, h // 2 - 24)
    inset.imshow(hologram[r0:r0 + 48, c0:c0 + 48], cmap="gray", interpolation="nearest")
    inset.set_xticks([])
    inset.set_yticks([])
    if field is not None:
        amp = field.amplitude.detach().cpu().numpy()
        phase = field.phase.detach().cpu().numpy()
        im = axs[0, 1].imshow(amp, cmap="gray", extent=extent)
        fig.colorbar(im, ax=axs[0, 1], shrink=0.8, label="|u| (side-band DN)")
        im = axs[0, 2].imshow(phase, cmap="twilight", vmin=-np.pi, vmax=np.pi, extent=extent)
        fig.colorbar(im, ax=axs[0, 2], shrink=0.8, label="phase (rad)")
    else:
        for a in axs[0, 1:]:
            a.text(0.5, 0.5, "not reconstructed", transform=a.transAxes, ha="center")
    axs[0, 1].set_title(f"amplitude at Z = {z_um:.2f} um ({z_source})", fontsize=9)
    axs[0, 2].set_title(f"phase at Z = {z_um:.2f} um", fontsize=9)
    for a in axs[0]:
        a.set_xlabel("x (um)", fontsize=8)
        a.set_ylabel("y (um)", fontsize=8)
        a.tick_params(labelsize=7)

    ax = axs[1, 0]
    thumb = details.get("thumbnail")
    if thumb is not None:
        thumb = np.asarray(thumb, dtype=float)
        ax.imshow(thumb, cmap="magma")
        ax.set_title(f"per-site contrast ({thumb.shape[1]} x {thumb.shape[0]} sites)\n"
                     f"polarity {details.get('polarity', 0):+d}, cell fit "
                     f"{details.get('cell_score', math.nan):.2f}", fontsize=9)
        ax.set_xlabel("site m (lobe 1)", fontsize=8)
        ax.set_ylabel("site n (lobe 2)", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no site thumbnail", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
    ax = axs[1, 1]
    axes_bits = details.get("axes")
    if axes_bits:
        from holopose.pattern.code import code_stream
        code = code_stream(setup.pattern.code_bits).astype(int) * 2 - 1
        for k, a in enumerate(axes_bits):
            b = np.asarray(a["bits"], dtype=float)
            x = np.arange(len(b)) + 0.2 * k - 0.1
            colour = ("tab:blue", "tab:orange")[k % 2]
            ax.bar(x, b, width=0.4, color=colour, label=f"axis {k + 1}: soft bits")
            if info.get("decoded"):
                q = a["q0"] + a["direction"] * np.arange(len(b))
                inside = (q >= 0) & (q < len(code))
                ax.plot(x[inside], code[q[inside]] * 1.12, "_", color=colour, ms=7, mew=2,
                        label=f"axis {k + 1}: code at the decoded position")
        ax.set_ylim(-1.35, 2.1)  # head room for the legend above the bars
        ax.set_yticks([-1, -0.5, 0, 0.5, 1])
        ax.set_xlabel("coding line", fontsize=8)
        ax.set_ylabel("soft bit", fontsize=8)
        ax.legend(fontsize=6, loc="upper center", ncol=2)
        ax.set_title(f"code bits read: {info.get('bits_read', 0)}, margin "
                     f"{info.get('margin', 0.0):.1f} bits", fontsize=9)
    else:
        ax.text(0.5, 0.5, "no code bits read", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
    ax = axs[1, 2]
    ax.set_axis_off()
    lines = [f"frame {record['frame']}, mode {record.get('mode') or '?'}"]
    if info.get("decoded"):
        lines += [f"decoded x = {info['x_um']:.4f} um", f"decoded y = {info['y_um']:.4f} um",
                  f"decoded alpha = {info['alpha_rad']:.6f} rad"]
    else:
        lines += textwrap.wrap(f"not decoded: {info['reason']}", 48)
    if record.get("decoded"):
        lines += ["", "in the pose file:", f"x = {record['x_um']:.4f} um",
                  f"y = {record['y_um']:.4f} um", f"z = {record['z_um']:.3f} um",
                  f"alpha = {record['alpha_rad']:.6f} rad"]
    if math.isfinite(info.get("pixel_um", math.nan)):
        lines += ["", f"pixel from the period: {info['pixel_um']:.4f} um "
                      f"(set-up {setup.pixel_um:.4f})"]
    ax.text(0.0, 1.0, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
            fontsize=8.5, family="monospace")
    if info.get("decoded"):
        head = (f"decoded x = {info['x_um']:.3f} um, y = {info['y_um']:.3f} um, "
                f"alpha = {info['alpha_rad']:.5f} rad")
    else:
        head = textwrap.shorten(f"not decoded: {info['reason']}", 110)
    fig.suptitle(f"{title}: frame {record['frame']}, {head}", fontsize=10)
    return _save(fig, path), info


# =========================================================================== HTML
def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _html_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _stats_tables(stats: Mapping[str, Any]) -> str:
    n = stats["n_frames"]
    dec = stats["n_decoded"]
    counts = [("frames", n), ("decoded", f"{dec} ({_percent(dec, n)})"),
              ("undecoded",
               f"{stats['n_undecoded']}: {_frame_list(stats['undecoded_frames'], 50)}"),
              ("outliers" if stats["kind"] == "truth" else "jumps",
               f"{stats['n_outliers']}: {_frame_list(stats['outlier_frames'], 50)}"),
              ("outlier rule", stats["outlier_rule"])]
    if stats["kind"] == "truth":
        if stats["unmatched_frames"]:
            counts.append(("pose frames without truth",
                           _frame_list(stats["unmatched_frames"], 50)))
        if stats["n_truth_only"]:
            counts.append(("truth frames without pose", stats["n_truth_only"]))
    out = [_html_table(("quantity", "value"), counts)]
    rows = []
    for axis, a in stats["axes"].items():
        d = _AXES[axis][2]
        if stats["kind"] == "truth":
            rows.append((_LABELS[axis], a["unit"], f"{a['n']} / {a['n_total']}",
                         _fmt(a["mae"], d), _fmt(a["rms"], d), _fmt(a["median"], d),
                         _fmt(a["mean"], d), _fmt(a["max_abs"], d), f"{a['threshold']:g}",
                         f"{a['n_outliers']}: {_frame_list(a['outlier_frames'], 20)}"))
        else:
            rows.append((_LABELS[axis], a["unit"], f"{a['n']} / {a['n_total']}",
                         _fmt(a["jitter"], d), f"{a['threshold']:g}",
                         f"{a['n_outliers']}: {_frame_list(a['outlier_frames'], 20)}"))
    if stats["kind"] == "truth":
        header = ("axis", "unit", "decoded / total", "MAE", "RMS", "median", "mean (bias)",
                  "max |error|", "threshold", "outliers (frames)")
    else:
        header = ("axis", "unit", "decoded / total", "jitter (1 sigma)", "jump threshold",
                  "jumps (frames)")
    out.append(_html_table(header, rows))
    timing = stats.get("time_ms")
    if timing:
        out.append(_html_table(("mode", "frames", "median (ms)", "95 % (ms)", "max (ms)",
                                "mean (ms)"),
                               [(m, t["n"], f"{t['median']:.2f}", f"{t['p95']:.2f}",
                                 f"{t['max']:.2f}", f"{t['mean']:.2f}")
                                for m, t in timing.items()]))
    return "\n".join(out)


_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.meta { color: #555; font-size: 0.9em; }
"""


def _html_page(title: str, summary: str, stats: Mapping[str, Any], images: Sequence[tuple],
               extra: Mapping[str, Any] | None, inputs: Sequence[tuple[str, Any]],
               hologram_info: Mapping[str, Any] | None, generated: str) -> str:
    from holopose import __version__
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
             f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{_esc(title)}</h1>",
             f"<p class=\"meta\">generated {_esc(generated)} by holopose "
             f"{_esc(__version__)} (Python {_esc(platform.python_version())})</p>",
             _html_table(("input", "path"), inputs),
             "<h2>Summary</h2>", f"<pre>{_esc(summary)}</pre>",
             "<h2>Statistics</h2>", _stats_tables(stats)]
    if extra:
        rows = [(k, v if isinstance(v, (str, int, float)) else json.dumps(v, default=str))
                for k, v in extra.items()]
        parts += ["<h2>Run</h2>", _html_table(("item", "value"), rows)]
    if hologram_info:
        rows = [(k, round(v, 6) if isinstance(v, float) else v)
                for k, v in hologram_info.items()]
        parts += ["<h2>Hologram decode</h2>", _html_table(("item", "value"), rows)]
    parts.append("<h2>Figures</h2>")
    for path, caption in images:
        parts.append(f"<figure><img src=\"{_data_uri(path)}\" alt=\"{_esc(caption)}\">"
                     f"<figcaption>{_esc(path.name)}: {_esc(caption)}</figcaption></figure>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    return value


def _write_text(path: Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


# =========================================================================== report
def make_report(poses_csv: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                truth_csv: str | os.PathLike[str] | None = None, title: str = "holopose run",
                hologram: np.ndarray | None = None, setup: Any = None,
                pose_index: int | None = None, extra: Mapping[str, Any] | None = None,
                thresholds: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Figures, statistics and a self-contained HTML page of a pose run.

    Writes into ``out_dir`` (created), each file atomically:

    - ``trajectory_3d.png``: the measured path in 3-D (X, Y in um from the first decoded pose,
      Z in um), the truth as a thin line;
    - ``axes.png``: x, y, z, alpha against frame (measured as points, truth as a line,
      outliers in red, undecoded frames as ticks along the bottom of each panel);
    - ``errors.png`` (only with ``truth_csv``): histograms of the per-axis errors with the
      thresholds;
    - ``timing.png`` (only if ``time_ms`` has values): time per frame by mode;
    - ``hologram.png`` (only with ``hologram`` and ``setup``): the raw hologram, the amplitude
      and phase of its reconstruction at the pose's Z, and the decoder's reading (site
      thumbnail, soft bits, decoded x, y, alpha, or "not decoded: <reason>");
    - ``stats.json``: the statistics (NaN as null);
    - ``report.html``: one page with every PNG embedded as a base64 data URI, the tables of
      the statistics, the summary text, ``extra`` and the generation time; no external
      resources, no JavaScript.

    Outliers: with ``truth_csv`` the threshold rule of :func:`compare_to_truth`; without, the
    jump rule of :func:`pose_stats` (both in the module docstring).

    Args:
        poses_csv: the pose CSV (format of :mod:`holopose.track.records`).
        out_dir: output folder.
        truth_csv: the truth CSV of a simulated stream (columns ``TRUTH_COLUMNS``), or None.
        title: shown on the page and on every figure.
        hologram: one camera frame (H, W), real, in DN, the frame of record ``pose_index``.
        setup: the :class:`holopose.SetUp` it was taken with (required with ``hologram``).
        pose_index: 0-based row of the pose file (rows sorted by frame) that ``hologram`` is
            the frame of; None takes the first decoded row (the first row if none is). Its Z
            is used for the reconstruction; if it has none, the truth's Z of that frame, else
            Z = 0.
        extra: anything worth keeping with the report (frames/s, command line, machine), shown
            as a table; values that are not str/int/float are shown as JSON.
        thresholds: outlier thresholds per axis, as in :func:`compare_to_truth`.

    Returns:
        dict with ``stats`` (:func:`compare_to_truth` or :func:`pose_stats`), ``summary``
        (:func:`summary_text`), ``paths`` (name -> Path of each file written) and
        ``hologram`` (what the decoder read, or None).

    Raises:
        ValueError: an empty or malformed CSV, a hologram that is not (H, W), a hologram
            without a set-up (or the reverse), or a ``pose_index`` out of range.
        TypeError: ``setup`` is not a :class:`holopose.SetUp`.
    """
    poses = _as_table(poses_csv, "poses")
    truth = _as_table(truth_csv, "truth") if truth_csv is not None else None
    if (hologram is None) != (setup is None):
        # Silently skipping the panel would hide a mistake in the call.
        given = "hologram" if setup is None else "setup"
        raise ValueError("the hologram panel needs both `hologram` (H, W) and `setup` "
                         f"(a holopose.SetUp); got only `{given}`")
    if setup is not None:
        from holopose.optics.setup import SetUp
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        hologram = np.asarray(hologram)
        if hologram.ndim != 2 or hologram.dtype.kind not in "uif":
            raise ValueError(f"hologram must be one real camera frame (H, W), got dtype "
                             f"{hologram.dtype} and shape {hologram.shape}")
    stats = (compare_to_truth(poses, truth, thresholds=thresholds) if truth is not None
             else pose_stats(poses, thresholds=thresholds))
    summary = summary_text(stats)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    images: list[tuple[Path, str]] = []

    paths["trajectory_3d"] = _trajectory_figure(poses, truth, stats, title,
                                                out / "trajectory_3d.png")
    images.append((paths["trajectory_3d"], "measured path in 3-D"
                   + (" (truth: thin black line)" if truth is not None else "")))
    paths["axes"] = _axes_figure(poses, truth, stats, title, out / "axes.png")
    images.append((paths["axes"], "pose against frame; red: "
                   + ("outliers" if truth is not None else "jumps")
                   + "; grey ticks along the bottom: undecoded frames"))
    if truth is not None:
        paths["errors"] = _errors_figure(poses, truth, stats, title, out / "errors.png")
        images.append((paths["errors"], "errors against the truth; dashed: thresholds"))
    if np.isfinite(poses["time_ms"]).any():
        paths["timing"] = _timing_figure(poses, title, out / "timing.png")
        images.append((paths["timing"], "time per frame by mode"))
    hologram_info = None
    if hologram is not None:
        n = len(poses["frame"])
        if pose_index is None:
            dec = np.nonzero(poses["decoded"] != 0)[0]
            pose_index = int(dec[0]) if dec.size else 0
        if not (isinstance(pose_index, (int, np.integer)) and 0 <= pose_index < n):
            raise ValueError(f"pose_index must be a row index in 0..{n - 1}, got {pose_index!r}")
        record = {k: v[pose_index] for k, v in poses.items()}
        record = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in record.items()}
        z_um, z_source = record["z_um"], "measured"
        if not (record["decoded"] and math.isfinite(z_um)):
            z_um, z_source = 0.0, "unknown: Z = 0"
            if truth is not None and record["frame"] in set(truth["frame"].tolist()):
                tz = float(truth["z_um"][np.searchsorted(truth["frame"], record["frame"])])
                if math.isfinite(tz):
                    z_um, z_source = tz, "truth"
        paths["hologram"], hologram_info = _hologram_figure(
            hologram, setup, record, float(z_um), z_source, title, out / "hologram.png")
        images.append((paths["hologram"], "hologram of frame "
                       f"{record['frame']}, its reconstruction at Z and the decoder's reading"))
    generated = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    paths["stats"] = _write_text(out / "stats.json", json.dumps(
        _jsonable({"title": title, "generated": generated, "stats": stats,
                   "hologram": hologram_info, "extra": extra or {}}),
        indent=1, default=str) + "\n")
    inputs = [("poses", Path(poses_csv)), ("truth", truth_csv if truth_csv is not None
                                           else "none")]
    page = _html_page(title, summary, stats, images, extra, inputs, hologram_info, generated)
    paths["html"] = _write_text(out / "report.html", page)
    return {"stats": stats, "summary": summary, "paths": paths, "hologram": hologram_info}
