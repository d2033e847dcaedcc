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
import math
import os
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np
import torch

__all__ = ["ZCalibration", "fit_calibration", "calibration_pairs", "calibrate_model"]

#: Knot spacings (um) tried by cross-validation when none is given.
KNOT_CANDIDATES_UM = (2.5, 5.0, 10.0, 20.0, 40.0)


def _lowest_slope(knots: np.ndarray, offsets: np.ndarray) -> float:
    """The smallest dZ/dp of ``p + offset(p)`` over the knot intervals (> 0: Z increases)."""
    return float((1.0 + np.diff(offsets) / np.diff(knots)).min())


@dataclass(frozen=True)
class ZCalibration:
    """``z = p + offset(p)``: offsets (um) at the knots (um, increasing), linear between them,
    constant beyond the end knots."""

    knots_um: np.ndarray
    offset_um: np.ndarray

    def __post_init__(self) -> None:
        k = np.asarray(self.knots_um, dtype=np.float64)
        o = np.asarray(self.offset_um, dtype=np.float64)
        if k.ndim != 1 or k.shape != o.shape or len(k) < 2:
            raise ValueError(f"a calibration needs matching 1-D knots and offsets (>= 2), got "
                             f"shapes {k.shape} and {o.shape}")
        if not (np.isfinite(k).all() and np.isfinite(o).all()):
            raise ValueError("calibration knots and offsets must be finite")
        if not (np.diff(k) > 0).all():
            raise ValueError("calibration knots must be strictly increasing")
        slope = _lowest_slope(k, o)
        if not slope > 0:
            raise ValueError(f"the calibrated Z would not increase with the predicted Z (slope "
                             f"down to {slope:.3f}); refit with wider knots")
        object.__setattr__(self, "knots_um", k)
        object.__setattr__(self, "offset_um", o)

    def apply(self, z_pred_um: Any) -> np.ndarray:
        """Calibrated Z (um) of predicted Z (um), any shape."""
        z = np.asarray(z_pred_um, dtype=np.float64)
        return z + np.interp(z, self.knots_um, self.offset_um)

    def to_dict(self) -> dict[str, list[float]]:
        return {"knots_um": [round(float(v), 6) for v in self.knots_um],
                "offset_um": [round(float(v), 6) for v in self.offset_um]}

    @classmethod
    def from_dict(cls, d: Any) -> "ZCalibration":
        if not isinstance(d, dict) or "knots_um" not in d or "offset_um" not in d:
            raise ValueError("a calibration must be a mapping with 'knots_um' and 'offset_um'")
        try:
            return cls(np.asarray(d["knots_um"], dtype=np.float64),
                       np.asarray(d["offset_um"], dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"invalid calibration: {exc}") from exc


def _hat_basis(z: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(N, K) linear-spline basis: row n interpolates linearly between its two knots."""
    zc = np.clip(z, knots[0], knots[-1])
    j = np.clip(np.searchsorted(knots, zc, side="right") - 1, 0, len(knots) - 2)
    t = (zc - knots[j]) / (knots[j + 1] - knots[j])
    basis = np.zeros((len(z), len(knots)))
    rows = np.arange(len(z))
    basis[rows, j] = 1.0 - t
    basis[rows, j + 1] += t
    return basis


def _fit_offsets(z_pred: np.ndarray, resid: np.ndarray, knots: np.ndarray,
                 smooth: float) -> np.ndarray:
    basis = _hat_basis(z_pred, knots)
    k = len(knots)
    curvature = np.diff(np.eye(k), n=2, axis=0)
    # The penalty is scaled by the pairs per knot so that `smooth` means the same at any N, K.
    lam = smooth * len(z_pred) / k
    lhs = basis.T @ basis + lam * curvature.T @ curvature + 1e-9 * np.eye(k)
    return np.linalg.solve(lhs, basis.T @ resid)


def _knots(z_range_um: tuple[float, float], knot_um: float) -> np.ndarray:
    lo, hi = z_range_um
    n = max(1, math.ceil((hi - lo) / knot_um - 1e-9))
    return np.linspace(lo, hi, n + 1)


def fit_calibration(z_pred_um: Any, z_true_um: Any, *, z_range_um: tuple[float, float],
                    groups: Any = None, knot_um: float | None = None, smooth: float = 0.1,
                    folds: int = 5, seed: int = 0) -> tuple[ZCalibration, dict[str, Any]]:
    """Fit ``z_true = p + c(p)`` on pairs of predicted and true Z (um).

    Args:
        z_pred_um, z_true_um: (N,) predictions and labels, um.
        z_range_um: the model's training range; knots span it.
        groups: (N,) frame of each pair (crops of one frame stay in one fold); default each
            pair its own frame.
        knot_um: knot spacing, um; None picks among :data:`KNOT_CANDIDATES_UM` by ``folds``-fold
            cross-validation (RMSE of the held-out pairs), passing over spacings whose fit
            would not keep Z increasing (listed in the report's ``not_monotone`` with their
            lowest slope).
        smooth: curvature penalty, relative to the pairs per knot.

    Returns:
        (calibration, report): the report holds the cross-validated RMSE for each spacing and
        for no correction, and the in-sample RMSE before and after.

    Raises:
        ValueError: mismatched or non-finite inputs, too few frames, or no fit (the asked-for
            spacing, or any candidate) that would keep Z increasing.
    """
    p = np.asarray(z_pred_um, dtype=np.float64).ravel()
    t = np.asarray(z_true_um, dtype=np.float64).ravel()
    if p.shape != t.shape or p.size == 0:
        raise ValueError(f"z_pred_um and z_true_um must be non-empty and of one length, got "
                         f"{p.size} and {t.size}")
    if not (np.isfinite(p).all() and np.isfinite(t).all()):
        raise ValueError("calibration pairs must be finite")
    g = np.arange(p.size) if groups is None else np.asarray(groups).ravel()
    if g.shape != p.shape:
        raise ValueError(f"groups must give one frame per pair ({p.size}), got {g.size}")
    frames = np.unique(g)
    if len(frames) < 10 * folds:
        raise ValueError(f"a calibration needs at least {10 * folds} frames, got {len(frames)}")
    lo, hi = (float(v) for v in z_range_um)
    if not lo < hi:
        raise ValueError(f"z_range_um must be (min, max) with min < max, got {z_range_um}")
    resid = t - p
    fold_of_frame = np.random.default_rng(seed).permutation(len(frames)) % folds
    fold = fold_of_frame[np.searchsorted(frames, g)]

    def cv_rmse(spacing: float | None) -> float:
        sq = 0.0
        for k in range(folds):
            test = fold == k
            if spacing is None:
                pred = np.zeros(test.sum())
            else:
                knots = _knots((lo, hi), spacing)
                off = _fit_offsets(p[~test], resid[~test], knots, smooth)
                pred = np.interp(p[test], knots, off)
            sq += float(((resid[test] - pred) ** 2).sum())
        return math.sqrt(sq / p.size)

    cv = {"none": cv_rmse(None)}
    candidates = (knot_um,) if knot_um is not None else KNOT_CANDIDATES_UM
    for spacing in candidates:
        if not (spacing > 0 and math.isfinite(spacing)):
            raise ValueError(f"knot_um must be > 0, got {spacing}")
        cv[f"{spacing:g}"] = cv_rmse(spacing)
    # Candidates from the best cross-validated one down; a fit that would not keep Z
    # increasing is passed over when the spacing was not asked for (and refused when it was).
    refused: dict[str, float] = {}
    calibration = None
    for spacing in sorted(candidates, key=lambda s: cv[f"{s:g}"]):
        knots = _knots((lo, hi), spacing)
        offsets = _fit_offsets(p, resid, knots, smooth)
        slope = _lowest_slope(knots, offsets)
        if knot_um is None and not slope > 0:
            refused[f"{spacing:g}"] = round(slope, 4)
            continue
        best, calibration = spacing, ZCalibration(knots, offsets)
        break
    if calibration is None:
        raise ValueError(f"no knot spacing among {', '.join(f'{s:g}' for s in candidates)} um "
                         f"keeps the calibrated Z increasing with the predicted Z (lowest "
                         f"slopes {refused}): the model maps distinct Z onto one prediction "
                         f"somewhere, which no monotone correction can undo")
    after = calibration.apply(p) - t
    report = {"knot_um": best, "smooth": smooth, "folds": folds, "n_pairs": int(p.size),
              "n_frames": int(len(frames)), "cv_rmse_um": {k: round(v, 4) for k, v in cv.items()},
              "not_monotone": refused,
              "rmse_before_um": round(float(np.sqrt((resid ** 2).mean())), 4),
              "rmse_after_um": round(float(np.sqrt((after ** 2).mean())), 4)}
    return calibration, report


def calibration_pairs(model: Any, dataset: str | os.PathLike[str], *, grid: int = 3,
                      limit: int | None = None, progress: bool = True
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Uncalibrated predictions of ``model`` on a grid x grid grid of crops of every frame of
    a labelled HDF5 set (``holopose simulate``'s format).

    Returns:
        (z_pred (N,), z_true (N,), frame (N,), the dataset's spec) with N = frames * grid^2.
    """
    from tqdm.auto import tqdm

    from holopose.focus.estimate import crop_grid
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

    from holopose.models.store import git_commit, load_model, model_paths, write_model_files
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

