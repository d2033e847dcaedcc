"""The decoder's first step: the real image in which the pattern's dots have contrast.

Part of :func:`holopose.pattern.decode.decode_pattern` (see its module for the method).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

__all__ = ["contrast_image"]


def _project_field(x: torch.Tensor, block: int) -> tuple[torch.Tensor, float]:
    """A complex field (H, W) divided by its local mean and projected on the principal
    direction of its deviation: (real image (H, W), the direction, rad).

    The division and the projection are one smooth complex weight, conj(m) / |m|^2 times the
    direction's conjugate, computed on the block grid of the local mean m and upsampled
    bilinearly: the field is then read once more, out = Re(u w) (complex arithmetic is slower
    on the CPU than real products, so real and imaginary parts are kept apart).
    """
    h, w = x.shape
    parts = torch.view_as_real(x)                       # (H, W, 2), no copy
    bh, bw = max(1, h // block), max(1, w // block)
    if h >= block and w >= block:
        m = parts[: bh * block, : bw * block].reshape(bh, block, bw, block, 2).mean(dim=(1, 3))
    else:
        m = parts.reshape(-1, 2).mean(0).reshape(1, 1, 2)
    mr, mi = m[..., 0], m[..., 1]
    power = mr * mr + mi * mi
    top = float(power.max())
    if top == 0.0:
        raise ValueError("image_or_field is zero everywhere: nothing to decode")
    # Blocks with no light at all: weight 1 / sqrt(top) (a flat, dark patch stays dark).
    keep = power > 1e-24 * top
    mr = torch.where(keep, mr, torch.full_like(mr, math.sqrt(top)))
    mi = torch.where(keep, mi, torch.zeros_like(mi))
    inv = 1.0 / (mr * mr + mi * mi)
    wr, wi = mr * inv, -mi * inv                        # conj(m) / |m|^2

    ur, ui = parts[..., 0], parts[..., 1]
    # The direction, from a subsample of the normalised field n = u w, w taken from each
    # sample's own block (the direction is a statistic of the whole field: the bilinear
    # weight would move it by nothing that matters, at a full-frame pass's cost).
    step = max(1, (h * w) // 65536)
    idx = torch.arange(0, h * w, step)
    rows = (idx // w).clamp(max=bh * block - 1) // block
    cols = (idx % w).clamp(max=bw * block - 1) // block
    sr_u, si_u = ur.flatten()[idx], ui.flatten()[idx]
    sr_w, si_w = wr[rows, cols], wi[rows, cols]
    nr = sr_u * sr_w - si_u * si_w
    ni = sr_u * si_w + si_u * sr_w
    nr, ni = nr - nr.mean(), ni - ni.mean()
    cov = torch.tensor([[float((nr * nr).mean()), float((nr * ni).mean())],
                        [float((nr * ni).mean()), float((ni * ni).mean())]])
    _, evecs = torch.linalg.eigh(cov)
    cr, ci = float(evecs[0, 1]), float(evecs[1, 1])
    # Re(u w (cr - i ci)) = ur a + ui b, a = wr cr + wi ci, b = wr ci - wi cr: linear in w,
    # so a and b are formed on the block grid and upsampled (bilinear is linear).
    ab = torch.nn.functional.interpolate(
        torch.stack([wr * cr + wi * ci, wr * ci - wi * cr])[None], size=(h, w),
        mode="bilinear", align_corners=False)[0]
    out = ur * ab[0] + ui * ab[1]
    return out - out.mean(), math.atan2(ci, cr)


def contrast_image(image_or_field: Any) -> tuple[torch.Tensor, dict[str, Any]]:
    """The real image in which the dots have contrast, zero-mean, float32 (H, W).

    A real image is divided by its local mean. A complex field is divided by its local mean
    (removing the envelope and the background phase), then projected on the principal direction
    of its complex deviation. Polarity is arbitrary (resolved by the decoder).

    Returns:
        (image, info) where info holds "kind" ("real"/"complex"), "saturated" (fraction of pixels
        at the maximum, real integer input only) and, for fields, "direction_rad".
    """
    info: dict[str, Any] = {}
    x = image_or_field
    if isinstance(x, np.ndarray):
        if x.dtype.kind in "ui":
            info["saturated"] = float(np.mean(x == np.iinfo(x.dtype).max)) if x.size else 0.0
        if x.dtype.kind not in "uifc":
            raise TypeError(f"image_or_field must hold real or complex numbers, got dtype "
                            f"{x.dtype}")
        x = np.ascontiguousarray(x)
        x = torch.from_numpy(x if x.flags.writeable else x.copy())
    elif hasattr(x, "values") and hasattr(x, "pixel_um"):  # an optics.Field
        x = x.values
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"image_or_field must be a numpy array, a torch tensor or a Field, got "
                        f"{type(image_or_field).__name__}")
    x = x.detach().cpu()
    if x.ndim != 2:
        raise ValueError(f"image_or_field must be 2-D (H, W), got shape {tuple(x.shape)}")
    if x.dtype == torch.bool:
        raise TypeError("image_or_field must be real or complex numbers, got bool")
    if x.is_complex() or x.is_floating_point():
        # One reduction says whether all is finite (a NaN or an infinity makes the sum so);
        # the element-wise check only runs then, to count them (or to clear an overflow).
        flat = torch.view_as_real(x) if x.is_complex() else x
        if not math.isfinite(float(flat.sum(dtype=torch.float64))):
            finite = torch.isfinite(flat)
            if not bool(finite.all()):
                raise ValueError(f"image_or_field contains {int((~finite).sum())} NaN or "
                                 "infinite value(s)")
    block = 32 if min(x.shape) >= 256 else 16
    if x.is_complex():
        info["kind"] = "complex"
        out, info["direction_rad"] = _project_field(x.to(torch.complex64), block)
    else:
        info["kind"] = "real"
        # No envelope normalisation is needed: a slowly varying gain multiplies the lobes'
        # basebands by a real factor (phases unchanged) and the bit thresholds are local.
        r = x.to(torch.float32)
        lo, hi = float(r.min()), float(r.max())
        if hi == lo:
            raise ValueError("image_or_field is constant: nothing to decode")
        info.setdefault("saturated", float((r == hi).float().mean()))
        out = r - r.mean()
    return out.float().contiguous(), info
