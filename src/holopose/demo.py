"""`holopose demo`: a 3D Lissajous trajectory rendered as a hologram stream, tracked, reported.

The pattern follows a Lissajous path in X, Y and Z (paper Fig. 5) while it turns in plane; each
frame is rendered on the fly by the simulator on the chosen set-up (camera noise included),
measured by :class:`holopose.track.Tracker` with nothing but what ships with the package (no
training), and written to ``poses.csv`` beside the rendered ``truth.csv``; ``holopose.report``
then draws the figures and ``report.html``.
"""
from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from holopose.io.writers import write_image
from holopose.optics.setup import SetUp, atomic_write_bytes
from holopose.track.trajectory import lissajous_poses

__all__ = ["run_demo", "lissajous_poses", "field_correlation"]


def field_correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """|<a - mean a, b - mean b>| / (||a - mean a|| ||b - mean b||) for complex or real maps."""
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b.conj()).sum().abs() / (a.abs().norm() * b.abs().norm()))


def run_demo(out: str | os.PathLike[str], *, frames: int = 200, seed: int = 0,
             setup: SetUp | None = None, reread_every: int = 25, progress: bool = True
             ) -> dict[str, Any]:
    """Render, track and report a Lissajous trajectory; write everything into ``out``.

    Writes ``poses.csv`` (measured), ``truth.csv`` (rendered), ``hologram-0000.tif`` (the first
    frame), the report's PNG figures, ``report.html`` and ``summary.json``.

    Returns:
        the summary: errors against the truth (``holopose.report.compare_to_truth``), the
        tracker's modes and times, and ``summary`` (a few lines of text).
    """
    from holopose.report import compare_to_truth, make_report, summary_text
    from holopose.track import CsvSink, SimulatedSource, Tracker, run_tracking, write_truth
    setup = setup or SetUp.default()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    poses = lissajous_poses(frames)
    write_truth(out / "truth.csv", poses)
    source = SimulatedSource(setup, poses, seed=seed)
    tracker = Tracker(setup, reread_every=reread_every)
    first: list[np.ndarray] = []

    def keep_first(src):
        for frame in src:
            if frame.index == 0 and frame.image is not None:
                first.append(frame.image)
            yield frame

    t0 = time.perf_counter()
    with CsvSink(out / "poses.csv") as sink:
        run = run_tracking(keep_first(source), tracker, sinks=[sink], progress=progress,
                           total=len(poses))
    wall = time.perf_counter() - t0
    if first:
        write_image(out / "hologram-0000.tif", first[0])
    extra = {
        "command": f"holopose demo --out {out} --frames {frames} --seed {seed}",
        "frames": run["frames"],
        "modes": ", ".join(f"{k} {v}" for k, v in run["counts"].items() if v),
        "tracking time per frame, median (ms)": round(run["time_ms_median_all"], 2),
        "tracked frames/s (tracker only)": round(run["tracker_fps"], 1),
        "wall time incl. rendering (s)": round(wall, 1),
        "machine": f"{platform.processor() or platform.machine()}, "
                   f"{torch.get_num_threads()} torch threads",
    }
    for mode, ms in run["time_ms_median"].items():
        extra[f"median time, {mode} frames (ms)"] = round(ms, 2)
    report = make_report(out / "poses.csv", out, truth_csv=out / "truth.csv",
                         title="holopose demo: a Lissajous trajectory",
                         hologram=first[0] if first else None,
                         setup=setup if first else None, pose_index=0, extra=extra)
    stats = compare_to_truth(out / "poses.csv", out / "truth.csv")
    summary = {"frames": run["frames"], "run": run, "errors": stats, "extra": extra,
               "setup": setup.to_dict()}
    atomic_write_bytes(out / "summary.json",
                       json.dumps(summary, indent=2, default=_jsonable).encode())
    text = summary_text(stats)
    summary["summary"] = (f"{text}\ntracker: median {run['time_ms_median_all']:.1f} ms per "
                          f"frame ({run['tracker_fps']:.0f} frames/s); modes "
                          f"{extra['modes']}\nwrote {out}/report.html")
    summary["paths"] = {k: str(v) for k, v in report.get("paths", {}).items()}
    return summary


def _jsonable(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and math.isnan(value):
        return None
    return str(value)
