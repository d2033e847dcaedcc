"""The statistics of a pose run: errors against the truth, or jumps without it (the outlier
rules are in :mod:`holopose.report`)."""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from holopose.report.tables import Table, _as_table

__all__ = ["DEFAULT_THRESHOLDS", "ERROR_UNITS", "JUMP_FACTOR", "compare_to_truth", "pose_stats"]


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
