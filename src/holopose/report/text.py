"""The few lines of text that sum up a run's statistics."""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from holopose.report.stats import _AXES, _LABELS

__all__ = ["summary_text"]


_LIST_SHOWN = 12  # frame numbers spelled out in the text summary before "..."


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
