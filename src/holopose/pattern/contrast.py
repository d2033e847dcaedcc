"""The decoder's first step: the real image in which the pattern's dots have contrast.

Part of :func:`holopose.pattern.decode.decode_pattern` (see its module for the method).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

__all__ = ["contrast_image"]


def _block_mean(x: torch.Tensor, block: int) -> torch.Tensor:
    """Local mean by block averaging and bilinear upsampling (cheap low-pass)."""
    h, w = x.shape
    bh, bw = max(1, h // block), max(1, w // block)
    trimmed = x[: bh * block, : bw * block] if h >= block and w >= block else x
    if h >= block and w >= block:
        small = trimmed.reshape(bh, block, bw, block).mean(dim=(1, 3))
    else:
        small = x.mean().reshape(1, 1)
    if small.is_complex():
        parts = torch.stack([small.real, small.imag])[None]
        up = torch.nn.functional.interpolate(parts, size=(h, w), mode="bilinear",
                                             align_corners=False)[0]
        return torch.complex(up[0], up[1])
    return torch.nn.functional.interpolate(small[None, None], size=(h, w), mode="bilinear",
                                           align_corners=False)[0, 0]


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
    if x.is_complex():
        finite = torch.isfinite(torch.view_as_real(x))
    elif x.is_floating_point():
        finite = torch.isfinite(x)
    else:
        finite = torch.ones((), dtype=torch.bool)
    if not bool(finite.all()):
        raise ValueError(f"image_or_field contains {int((~finite).sum())} NaN or infinite "
                         "value(s)")
    block = 32 if min(x.shape) >= 256 else 16
    if x.is_complex():
        info["kind"] = "complex"
        # Real arithmetic throughout: complex64 division and reductions are several times
        # slower on the CPU, and only the projection is needed.
        parts = torch.view_as_real(x.to(torch.complex64)).permute(2, 0, 1).contiguous()
        ur, ui = parts[0], parts[1]
        mr, mi = _block_mean(ur, block), _block_mean(ui, block)
        power = mr * mr + mi * mi
        top = float(power.max())
        if top == 0.0:
            raise ValueError("image_or_field is zero everywhere: nothing to decode")
        keep = power > 1e-24 * top
        mr = torch.where(keep, mr, torch.full_like(mr, math.sqrt(top)))
        mi = torch.where(keep, mi, torch.zeros_like(mi))
        inv = 1.0 / (mr * mr + mi * mi)
        nr = (ur * mr + ui * mi) * inv
        ni = (ui * mr - ur * mi) * inv
        nr = nr - nr.mean()
        ni = ni - ni.mean()
        step = max(1, nr.numel() // 65536)
        sr, si = nr.flatten()[::step], ni.flatten()[::step]
        cov = torch.tensor([[float((sr * sr).mean()), float((sr * si).mean())],
                            [float((sr * si).mean()), float((si * si).mean())]])
        evals, evecs = torch.linalg.eigh(cov)
        cr, ci = float(evecs[0, 1]), float(evecs[1, 1])
        info["direction_rad"] = math.atan2(ci, cr)
        out = cr * nr + ci * ni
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
