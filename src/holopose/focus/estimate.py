"""`estimate_z`: one entry point for learned and classical Z estimation."""
from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np
import torch

from holopose.optics._checks import as_real_image
from holopose.optics.setup import SetUp, SetUpMismatchWarning

__all__ = ["ZEstimate", "SetUpMismatchWarning", "estimate_z", "crop_grid", "random_crops",
           "DEFAULT_Z_MODEL"]

#: The shipped Z model that estimate_z, ``holopose focus`` and ``holopose evaluate`` use when
#: none is named: the one trained on the default set-up (tinygedanken-1 itself learned holopose
#: 0.1's set-up and warns on today's).
DEFAULT_Z_MODEL = "tinygedanken-1-v2"


def __getattr__(name: str):
    # crop_grid and random_crops live with the models (which must not import this module);
    # re-exported lazily, so that importing the classical Z side loads no model code.
    if name in ("crop_grid", "random_crops"):
        from holopose.models import crops
        return getattr(crops, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class ZEstimate(float):
    """A float (Z in um) that also carries how it was obtained.

    Attributes:
        method: model name or "classical".
        time_ms: wall time of the estimate, ms.
        n_crops: crops combined (learned methods).
        spread_um: median absolute deviation of the per-crop estimates, um (talbot: its
            ``sigma_z_um``, kept for programs that read it).
        extrapolated: the estimate lies outside the model's training range.
        z_range_um: the model's training range (learned) or the search range (classical).
        calibrated: the model's Z calibration was applied (:mod:`holopose.models.calibrate`).
        setup_mismatch: what in the frame's set-up differs from the model's training set-up,
            one line a field (empty when they match; learned methods only).
        sigma_z_um: the 1-sigma of Z, um, every method: talbot, the lobe fit's (noise, scaled
            by sqrt(chi^2 / dof) when above 1, and the runner-up branch when
            ``z_ambiguous``); classical, the standard error of the four
            quadrants' foci; learned, the crops' spread as one crop's scatter (1.4826 MAD;
            one crop: the model's validation RMSE). Each includes the set-up's dot-model
            term (``PatternSpec.focus_sigma_um``).
        z_chi2_dof, z_pairs: the Talbot fit's chi^2 / dof against the lobes' noise and its
            lobe pairs (NaN, 0 for the other methods).
        z_ambiguous: two Talbot branches were not told apart (``sigma_z_um`` spans both);
            ``z_runner_up_um`` is the second one, ``z_margin`` its chi^2 margin
            (:mod:`holopose.pattern.talbot`).
        crops_disagree: a learned model's crops disagree beyond ``spread_limit_um``
            (:func:`crop_spread_limit_um`: twice the 95th percentile of its own frames'
            spread, from its model card, for the frame size and crop grid it was measured on;
            inf, not checked, for others); ``estimate_z`` warns and ``measure_pose`` refuses the
            learned Z.
    """

    method: str
    time_ms: float
    n_crops: int
    spread_um: float
    extrapolated: bool
    z_range_um: tuple[float, float]
    calibrated: bool = False
    setup_mismatch: tuple[str, ...] = ()
    sigma_z_um: float = float("nan")
    z_chi2_dof: float = float("nan")
    z_pairs: int = 0
    z_ambiguous: bool = False
    z_runner_up_um: float = float("nan")
    z_margin: float = float("inf")
    crops_disagree: bool = False
    spread_limit_um: float = float("inf")

    def __new__(cls, value: float, **info: Any) -> "ZEstimate":
        obj = super().__new__(cls, value)
        for k, v in info.items():
            setattr(obj, k, v)
        return obj

    def as_dict(self) -> dict[str, Any]:
        return {"z_um": float(self), "method": self.method, "time_ms": self.time_ms,
                "n_crops": self.n_crops, "spread_um": self.spread_um,
                "extrapolated": self.extrapolated, "z_range_um": list(self.z_range_um),
                "calibrated": self.calibrated, "setup_mismatch": list(self.setup_mismatch),
                "sigma_z_um": self.sigma_z_um, "z_chi2_dof": self.z_chi2_dof,
                "z_pairs": self.z_pairs, "z_ambiguous": self.z_ambiguous,
                "z_runner_up_um": self.z_runner_up_um,
                "z_margin": self.z_margin if math.isfinite(self.z_margin) else None,
                "crops_disagree": self.crops_disagree,
                "spread_limit_um": (self.spread_limit_um if math.isfinite(self.spread_limit_um)
                                    else None)}


_MODEL_CACHE: dict[tuple[str, tuple[int | None, ...]], Any] = {}


def _model(method: str):
    from holopose.models.store import load_model, model_paths
    # A model's files may be rewritten (a resumed or repeated adaptation, a model card that
    # gains its crop spread): key on both files' mtimes.
    stamps = tuple(p.stat().st_mtime_ns if p.exists() else None for p in model_paths(method))
    key = (method, stamps)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = load_model(method)
    return _MODEL_CACHE[key]


def estimate_z(hologram: Any, setup: SetUp, *, method: str = DEFAULT_Z_MODEL,
               crops: int | None = None, seed: int | None = None,
               z_range_um: tuple[float, float] | None = None, grid: int = 7,
               checked: bool = False, origin_px: tuple[int, int] | None = None) -> ZEstimate:
    """Estimate the refocus distance Z (um) of a hologram.

    Args:
        hologram: raw frame (H, W), H, W >= the model's crop (128).
        setup: the set-up (the classical method uses it; models were trained on one).
        method: a shipped model name (default :data:`DEFAULT_Z_MODEL`, trained on the default
            set-up; "tinygedanken-1", holopose 0.1's), a model path, "classical" (refocus
            sweep + criterion), or "talbot" (the Talbot phases of the pattern's lattice lobes in
            the raw frame, :class:`holopose.pattern.lobes.LobeMeter`: absolute over
            +-``z_span_um`` (about 180 um), any alpha; frames of at least 16 periods).
        crops: None (default) = the median over a ``grid`` x ``grid`` grid of crops covering
            the frame; 1 = the paper's protocol, one random crop; k = the median of k random
            crops. ``seed`` draws the random crops. A model with a Z calibration (the shipped
            tinygedanken-1 has one) applies it to every crop.
        z_range_um: classical search range (default +-250 um); for models, a range to check
            against the training range (a warning if it exceeds it).
        checked: ``hologram`` has passed the input checks already (a float32 tensor from
            :func:`holopose.optics._checks.as_real_image`): they are not run again.
        origin_px: (row, col) of the frame's top-left pixel in the set-up's full frame, when
            the frame is a window of it: it places the set-up's curvature, whose centre is the
            full frame's (talbot: the lobes' de-chirp, hence the tilt they read; default: a
            window centred on the full frame). The classical search detects the window's
            carrier, which takes in the curvature's local slope, and a learned model reads raw
            crops: neither needs it.

    Returns:
        ZEstimate (a float) with the method, time, crop count, spread and extrapolation flag.
    """
    if not isinstance(setup, SetUp):
        raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
    t0 = time.perf_counter()
    if method == "talbot":
        return _talbot_z(hologram if checked else as_real_image(hologram), setup, z_range_um,
                         t0, origin_px)
    if method == "classical":
        from holopose.focus.search import autofocus
        rng = z_range_um or (-250.0, 250.0)
        # The classical search detects the frame's carrier, which takes in the curvature's
        # slope at a window: it needs no origin (autofocus's docstring).
        res = autofocus(hologram, setup, z_range_um=rng, checked=checked, sigma=True)
        return ZEstimate(res.z_um, method="classical", time_ms=(time.perf_counter() - t0) * 1e3,
                         n_crops=0, spread_um=float("nan"), extrapolated=False,
                         z_range_um=tuple(rng), sigma_z_um=res.sigma_z_um)
    model = _model(method)
    img = hologram if checked else as_real_image(hologram)
    size = model.input_size
    h, w = img.shape
    if h < size or w < size:
        raise ValueError(f"{method} needs frames of at least {size} x {size} pixels, got "
                         f"{h} x {w}")
    from holopose.models.crops import crop_grid, random_crops
    if crops is None:
        corners = crop_grid((h, w), size, grid)
    else:
        if not isinstance(crops, int) or crops < 1:
            raise ValueError(f"crops must be None or a positive integer, got {crops!r}")
        corners = random_crops((h, w), size, crops, seed)
    batch = torch.stack([img[r:r + size, c:c + size] for r, c in corners])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        per_crop = model.predict_crops(batch)
    z = float(np.median(per_crop))
    lo, hi = model.z_range_um
    extrapolated = not (lo <= z <= hi)
    if extrapolated:
        warnings.warn(f"Z = {z:.2f} um lies outside {method}'s training range {lo}..{hi} um: "
                      f"extrapolated", stacklevel=2)
    if z_range_um is not None and (z_range_um[0] < lo or z_range_um[1] > hi):
        warnings.warn(f"the requested Z range {tuple(z_range_um)} um exceeds {method}'s "
                      f"training range {lo}..{hi} um", stacklevel=2)
    mismatch = tuple(model.setup_differences(setup))
    if mismatch:
        warnings.warn(SetUpMismatchWarning(
            f"{method} was trained on another set-up ({'; '.join(mismatch)}; this set-up vs "
            f"training): its Z here is not what its accuracy figures describe"), stacklevel=2)
    spread = float(np.median(np.abs(per_crop - z))) if len(per_crop) > 1 else 0.0
    limit = crop_spread_limit_um(model, (h, w), grid) if crops is None else math.inf
    disagree = len(per_crop) > 1 and spread > limit
    if disagree:
        warnings.warn(f"{method}'s crops disagree: their spread (median absolute deviation) is "
                      f"{spread:.2f} um, its own frames' 95th percentile "
                      f"{limit / CROP_SPREAD_LIMIT:.2f} um (model card): this frame is not "
                      f"what it learned", stacklevel=2)
    return ZEstimate(z, method=method, time_ms=(time.perf_counter() - t0) * 1e3,
                     n_crops=len(corners), spread_um=spread, extrapolated=extrapolated,
                     z_range_um=(lo, hi), calibrated=model.calibration is not None,
                     setup_mismatch=mismatch,
                     sigma_z_um=_learned_sigma(per_crop, model, setup),
                     crops_disagree=bool(disagree),
                     spread_limit_um=float(limit))


def _learned_sigma(per_crop: np.ndarray, model: Any, setup: SetUp) -> float:
    """1-sigma of a learned Z, um: the crops' spread as one crop's scatter (1.4826 MAD, a
    Gaussian's sigma from its median absolute deviation; not over sqrt(crops): the crops of
    one frame share its errors, and benchmarks/crop_spread.py found the mean's sigma to cover
    half the errors, one crop's 85-95 %); for a single crop, the model's one-crop RMSE on its
    validation bank when it records one. With the set-up's dot-model term."""
    n = len(per_crop)
    if n > 1:
        sigma = 1.4826 * float(np.median(np.abs(per_crop - np.median(per_crop))))
    else:
        fit = (model.metadata.get("calibration") or {}).get("fit") or {}
        sigma = float(fit.get("rmse_after_um", math.nan))
    return math.hypot(sigma, setup.pattern.focus_sigma_um) if math.isfinite(sigma) else sigma


#: A frame's crop spread beyond this many times the model card's 95th percentile is refused as
#: "the crops disagree" (benchmarks/crop_spread.py measures the percentile).
CROP_SPREAD_LIMIT = 2.0


def crop_spread_limit_um(model: Any, shape: tuple[int, int] | None = None,
                         grid: int | None = None) -> float:
    """The crop spread (MAD, um) beyond which a frame's crops disagree more than the model's
    own frames normally do: :data:`CROP_SPREAD_LIMIT` times its recorded 95th percentile
    (``crop_spread_um`` in its metadata). The spread depends on how the crops overlap, so the
    limit holds for the frame size and crop grid it was measured on (given by ``shape`` and
    ``grid``; None: not checked); inf otherwise, or when the model records none."""
    rec = model.metadata.get("crop_spread_um") if hasattr(model, "metadata") else None
    if not rec or "p95" not in rec:
        return math.inf
    if shape is not None and list(shape) != list(rec.get("shape", shape)):
        return math.inf
    if grid is not None and grid != rec.get("grid", grid):
        return math.inf
    return CROP_SPREAD_LIMIT * float(rec["p95"])


def talbot_prior_um(hologram: Any, setup: SetUp,
                    z_range_um: tuple[float, float] | None, *, checked: bool = False
                    ) -> float | None:
    """The coarse Z (um) that picks the Talbot branch when ``z_range_um`` reaches beyond the
    span the code-period lobes resolve (:func:`holopose.pattern.lobes.z_span_um`): the classical
    autofocus over that range. None when the range lies inside the span (or is None).
    ``checked``: as for :func:`estimate_z`."""
    from holopose.pattern.lobes import z_span_um
    if z_range_um is None or max(abs(z_range_um[0]), abs(z_range_um[1])) <= z_span_um(setup):
        return None
    from holopose.focus.search import autofocus
    return float(autofocus(hologram, setup, z_range_um=z_range_um, checked=checked).z_um)


def _talbot_z(img: torch.Tensor, setup: SetUp, z_range_um: tuple[float, float] | None,
              t0: float, origin_px: tuple[int, int] | None = None) -> ZEstimate:
    """The Talbot-phase Z of a frame already checked and converted (float32 (H, W))."""
    from holopose.pattern.lobes import LobeMeter, z_span_um
    span = z_span_um(setup)
    prior = talbot_prior_um(img, setup, z_range_um, checked=True)
    res = LobeMeter(setup, tuple(img.shape), origin_px=origin_px)._measure(
        img, time.perf_counter(), None, prior, None, None, z_range_um=z_range_um)
    if not res.found:
        raise ValueError(f"no Talbot-phase Z: {res.reason}")
    if res.ambiguity:
        warnings.warn(res.ambiguity, stacklevel=3)
    return ZEstimate(res.z_um, method="talbot", time_ms=(time.perf_counter() - t0) * 1e3,
                     n_crops=0, spread_um=res.sigma_z_um, extrapolated=False,
                     z_range_um=tuple(z_range_um) if z_range_um else (-span, span),
                     sigma_z_um=res.sigma_z_um, z_chi2_dof=res.z_chi2_dof,
                     z_pairs=res.z_pairs, z_ambiguous=res.z_ambiguous,
                     z_runner_up_um=res.z_runner_up_um, z_margin=res.z_margin)
