"""Phase tools: unwrapping, plane fitting, tilt removal."""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from skimage.restoration import unwrap_phase as _skimage_unwrap

from holopose.optics.field import Field

__all__ = ["unwrap_phase", "fit_phase_plane", "remove_tilt", "remove_ramp"]


def unwrap_phase(phase: Any) -> torch.Tensor:
    """2-D phase unwrapping (reliability-sorted, Herraez et al. 2002, via scikit-image).

    Args:
        phase: wrapped phase (H, W) or (B, H, W), rad.

    Returns:
        float32 tensor of the same shape, rad.
    """
    p = phase if isinstance(phase, torch.Tensor) else torch.as_tensor(np.asarray(phase))
    if p.ndim not in (2, 3) or p.numel() == 0:
        raise ValueError(f"phase must be (H, W) or (B, H, W), got shape {tuple(p.shape)}")
    arr = p.detach().cpu().double().numpy()
    if not np.isfinite(arr).all():
        raise ValueError("phase contains NaN or infinite values")
    frames = arr if arr.ndim == 3 else arr[None]
    out = np.stack([_skimage_unwrap(f) for f in frames])
    out = out if arr.ndim == 3 else out[0]
    return torch.from_numpy(out.astype(np.float32)).to(p.device)


def fit_phase_plane(phase_unwrapped: torch.Tensor, weights: torch.Tensor | None = None
                    ) -> tuple[float, float, float]:
    """Weighted least-squares plane phi = a u + b v + c over an (H, W) unwrapped phase.

    u, v are pixel offsets from the centre pixel (W/2, H/2). Returns (a, b, c): rad/px, rad/px,
    rad.
    """
    h, w = phase_unwrapped.shape[-2:]
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64) - h // 2,
                          torch.arange(w, dtype=torch.float64) - w // 2, indexing="ij")
    wgt = torch.ones(h, w, dtype=torch.float64) if weights is None else weights.double().cpu()
    a_mat = torch.stack([u.flatten(), v.flatten(), torch.ones(h * w, dtype=torch.float64)], 1)
    sw = wgt.flatten().sqrt().unsqueeze(1)
    sol = torch.linalg.lstsq(a_mat * sw, phase_unwrapped.double().cpu().flatten().unsqueeze(1)
                             * sw).solution.flatten()
    return float(sol[0]), float(sol[1]), float(sol[2])


def remove_tilt(field: Field | torch.Tensor, *, keep_piston: bool = True
                ) -> tuple[Field | torch.Tensor, tuple[float, float]]:
    """Remove the best-fit phase ramp (amplitude-weighted plane on the unwrapped phase).

    Args:
        field: a Field or complex tensor (H, W).
        keep_piston: keep the constant phase (only the ramp a u + b v is removed).

    Returns:
        (field without the ramp, (a, b) in rad/px).
    """
    values = field.values if isinstance(field, Field) else field
    if values.ndim != 2:
        raise ValueError(f"remove_tilt expects one (H, W) field, got shape {tuple(values.shape)}")
    a, b, c = fit_phase_plane(unwrap_phase(values.angle()), values.abs() ** 2)
    return remove_ramp(field, (a, b), 0.0 if keep_piston else c), (a, b)


def remove_ramp(field: Field | torch.Tensor, slope_rad_per_px: tuple[float, float],
                piston_rad: float = 0.0) -> Field | torch.Tensor:
    """``field`` (a Field or complex tensor (H, W)) times exp(-i (a u + b v + c)): a known
    phase ramp taken out, (a, b) = ``slope_rad_per_px``, c = ``piston_rad``, u, v the pixel
    offsets from the centre pixel (W/2, H/2). A wave of frequency f cycles/px has the slope
    2 pi f."""
    values = field.values if isinstance(field, Field) else field
    h, w = values.shape[-2:]
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64, device=values.device) - h // 2,
                          torch.arange(w, dtype=torch.float64, device=values.device) - w // 2,
                          indexing="ij")
    plane = slope_rad_per_px[0] * u + slope_rad_per_px[1] * v + piston_rad
    out = values * torch.polar(torch.ones_like(plane), -plane).to(values.dtype)
    return field.with_values(out) if isinstance(field, Field) else out
