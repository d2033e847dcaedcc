"""Calibration of a Z model's systematic error against labelled holograms.

A regressor trained on a finite budget keeps a smooth, Z-dependent bias: the shipped
TinyGedanken-1 reads up to 3 um too far from focus at some Z on the held-out test set, the same
on the validation bank. Averaging crops does not remove it (every crop of a frame shares it), a
correction fitted on labelled holograms that were not used for testing does.

The correction is a function of the *predicted* Z (the only thing known at run time): a linear
spline ``z = p + c(p)`` with knots every ``knot_um``, fitted by least squares with a light
curvature penalty. The knot spacing is chosen by cross-validation over whole frames (crops of
one frame share their error, so they never sit on both sides of a fold). The corrected map must
stay increasing, so the median over crops commutes with it: calibrating each crop and then
taking the median gives the same Z as calibrating the median.

Use a validation bank or, on a real instrument, a sweep with known Z (a stage); never the test
set whose errors are reported.
"""
from __future__ import annotations

import json
import os
from typing import Any

import h5py
import numpy as np
import torch

# The correction lives below the model registry, which applies it; it stays importable here.
from holopose.models.correction import KNOT_CANDIDATES_UM, ZCalibration, fit_calibration
from holopose.models.store import git_commit, load_model, model_paths, write_model_files

__all__ = ["ZCalibration", "fit_calibration", "calibration_pairs", "calibrate_model"]


def calibration_pairs(model: Any, dataset: str | os.PathLike[str], *, grid: int = 3,
                      limit: int | None = None, progress: bool = True
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Uncalibrated predictions of ``model`` on a grid x grid grid of crops of every frame of
    a labelled HDF5 set (``holopose simulate``'s format).

    Returns:
        (z_pred (N,), z_true (N,), frame (N,), the dataset's spec) with N = frames * grid^2.
    """
    from tqdm.auto import tqdm

    from holopose.models.crops import crop_grid
    from holopose.simulate.dataset import finished_rows
    size = model.input_size
    if not isinstance(grid, int) or grid < 1:
        raise ValueError(f"grid must be a positive integer (crops per axis), got {grid!r}")
    with h5py.File(dataset, "r") as f:
        if "holograms" not in f or "poses" not in f:
            raise ValueError(f"{dataset} is not a holopose dataset (needs 'holograms' and "
                             f"'poses')")
        rows = finished_rows(f)[:limit]
        holos = f["holograms"]
        if holos.ndim != 3 or min(holos.shape[1:]) < size:
            raise ValueError(f"{dataset} holds frames of {tuple(holos.shape[1:])} pixels; "
                             f"{model.arch} needs at least {size} x {size}")
        z_true = f["poses"]["z_um"][rows].astype(np.float64)
        spec = json.loads(f.attrs.get("spec", "{}"))
        corners = crop_grid(tuple(holos.shape[1:]), size, grid)
        pred = np.empty((len(rows), len(corners)))
        chunk = max(1, 256 // len(corners))
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for start in tqdm(range(0, len(rows), chunk), desc="calibration pairs",
                              unit="chunk", disable=not progress):
                idx = rows[start:start + chunk]
                frames = torch.from_numpy(holos[idx[0]:idx[-1] + 1][idx - idx[0]])
                crops = torch.stack([frames[:, r:r + size, c:c + size] for r, c in corners], 1)
                pred[start:start + len(idx)] = model.predict_crops(
                    crops.reshape(-1, size, size), raw=True).reshape(len(idx), -1)
    frame = np.repeat(np.arange(len(rows)), len(corners))
    return pred.ravel(), np.repeat(z_true, len(corners)), frame, spec


def calibrate_model(model: str | os.PathLike[str], dataset: str | os.PathLike[str],
                    out: str | os.PathLike[str], *, knot_um: float | None = None,
                    grid: int = 3, limit: int | None = None, progress: bool = True
                    ) -> dict[str, Any]:
    """Fit a Z calibration of ``model`` on ``dataset`` and write the calibrated model to
    ``out`` (the same weights; the calibration and its provenance in the JSON).

    Returns:
        the fit report (see :func:`fit_calibration`), with the output path.
    """
    import warnings

    zmodel = load_model(model)
    z_pred, z_true, frame, spec = calibration_pairs(zmodel, dataset, grid=grid, limit=limit,
                                                    progress=progress)
    if "test" in str(spec.get("name", "")).lower():
        warnings.warn(f"{dataset} is the {spec['name']!r} preset: a model calibrated on its "
                      f"test set says nothing about its test error", stacklevel=2)
    calibration, report = fit_calibration(z_pred, z_true, z_range_um=zmodel.z_range_um,
                                          groups=frame, knot_um=knot_um)
    report.update({"data": str(dataset), "data_spec": {k: spec.get(k) for k in
                                                       ("name", "seed", "z_range_um", "noise")},
                   "crops_per_frame": grid * grid, "commit": git_commit(),
                   "model": str(model)})
    meta = dict(zmodel.metadata)
    meta["calibration"] = {**calibration.to_dict(), "fit": report}
    weights = write_model_files(zmodel.net, meta, out, {"format": meta.get("format", ""),
                                                        "arch": zmodel.arch})
    report["out"] = str(weights)
    report["json"] = str(model_paths(weights)[1])
    return report
