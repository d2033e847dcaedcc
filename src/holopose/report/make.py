"""`make_report`: statistics, figures and the HTML page of one pose run, in one folder."""
from __future__ import annotations

import datetime
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from holopose.io.writers import atomic_path
from holopose.report.figures import (_axes_figure, _errors_figure, _hologram_figure,
                                     _timing_figure, _trajectory_figure)
from holopose.report.page import _html_page
from holopose.report.stats import compare_to_truth, pose_stats
from holopose.report.tables import _as_table
from holopose.report.text import summary_text

__all__ = ["make_report"]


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
