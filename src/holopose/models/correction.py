"""A Z model's calibration: the correction ``z = p + c(p)`` of its predicted Z, and its fit.

Why and how it is fitted is in :mod:`holopose.models.calibrate`, which fits it on a stored model
and writes it beside the weights; :class:`holopose.models.registry.ZModel` applies it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ZCalibration", "fit_calibration", "KNOT_CANDIDATES_UM"]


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
