"""Input checks shared by every public function: one place, one wording."""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

_REAL_DTYPES = (np.uint8, np.uint16, np.uint32, np.int8, np.int16, np.int32, np.int64,
                np.float16, np.float32, np.float64)


def as_real_image(image: Any, *, name: str = "hologram", batch: bool = False,
                  allow_constant: bool = False, device: torch.device | str | None = None
                  ) -> torch.Tensor:
    """Validate a real image (H, W) -- or a batch (B, H, W) when ``batch`` -- and return float32.

    Raises:
        ValueError: not 2-D (or 3-D for batches), empty, NaN/Inf, constant, too small.
        TypeError: a dtype that is not a real number (complex, bool, object, strings).
    """
    if isinstance(image, torch.Tensor):
        tensor = image.detach()
        if tensor.is_complex() or tensor.dtype == torch.bool:
            raise TypeError(f"{name} must be a real-valued image (integer or float), "
                            f"got a {tensor.dtype} tensor")
    else:
        if isinstance(image, (list, tuple)):
            image = np.asarray(image)
        if not isinstance(image, np.ndarray):
            raise TypeError(f"{name} must be a numpy array or torch tensor, "
                            f"got {type(image).__name__}")
        if image.dtype.type not in _REAL_DTYPES:
            raise TypeError(f"{name} must have an integer or float dtype (uint8, uint16, float32"
                            f", ...), got {image.dtype}")
        integral_input = image.dtype.kind in "ui"
        tensor = torch.from_numpy(np.ascontiguousarray(image).astype(np.float32, copy=False))
    ndims = (2, 3) if batch else (2,)
    if tensor.ndim not in ndims:
        want = "2-D (H, W) or 3-D (B, H, W)" if batch else "2-D (H, W)"
        raise ValueError(f"{name} must be {want}, got shape {tuple(tensor.shape)}")
    if tensor.numel() == 0:
        raise ValueError(f"{name} is empty (shape {tuple(tensor.shape)})")
    if min(tensor.shape[-2:]) < 8:
        raise ValueError(f"{name} must be at least 8 x 8 pixels, got {tuple(tensor.shape[-2:])}")
    integral = not tensor.is_floating_point() if isinstance(image, torch.Tensor) \
        else integral_input
    tensor = tensor.to(device=device, dtype=torch.float32)
    # Integers are always finite: the check costs as much as an FFT on a 1 MP frame.
    # A NaN or an infinity makes the sum non-finite (a sum that overflows, too: then the full
    # check passes): one pass instead of isfinite's several.
    if not integral and not math.isfinite(float(tensor.sum())) \
            and not bool(torch.isfinite(tensor).all()):
        bad = int((~torch.isfinite(tensor)).sum())
        raise ValueError(f"{name} contains {bad} NaN or infinite value(s)")
    if not allow_constant:
        flat = tensor.reshape(-1, tensor.shape[-2] * tensor.shape[-1])
        spread = flat.amax(dim=1) - flat.amin(dim=1)
        if bool((spread == 0).any()):
            idx = int(torch.nonzero(spread == 0)[0])
            which = f" (frame {idx})" if tensor.ndim == 3 else ""
            raise ValueError(f"{name}{which} is constant (every pixel = {float(flat[idx, 0]):g}):"
                             " no fringes, nothing to measure")
    return tensor


def as_complex_field(values: Any, *, name: str = "field",
                     device: torch.device | str | None = None) -> torch.Tensor:
    """Validate a complex (or real) field (..., H, W) and return a complex tensor."""
    if isinstance(values, np.ndarray):
        if values.dtype.kind not in "biufc" or values.dtype.kind == "b":
            raise TypeError(f"{name} must be numeric (complex or real), got {values.dtype}")
        values = torch.from_numpy(np.ascontiguousarray(values))
    if not isinstance(values, torch.Tensor):
        raise TypeError(f"{name} must be a numpy array, torch tensor or Field, "
                        f"got {type(values).__name__}")
    if values.dtype == torch.bool:
        raise TypeError(f"{name} must be numeric, got {values.dtype}")
    if values.ndim < 2:
        raise ValueError(f"{name} must be at least 2-D (..., H, W), got shape "
                         f"{tuple(values.shape)}")
    if values.numel() == 0:
        raise ValueError(f"{name} is empty (shape {tuple(values.shape)})")
    if not values.is_complex():
        values = values.to(torch.float64 if values.dtype == torch.float64 else torch.float32)
        values = torch.complex(values, torch.zeros_like(values))
    values = values.to(device=device)
    if not bool(torch.isfinite(torch.view_as_real(values)).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    return values


def check_finite_number(value: Any, name: str, *, positive: bool = False) -> float:
    """A finite Python float, or ``ValueError`` naming ``name``."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(out) or (positive and out <= 0):
        raise ValueError(f"{name} must be a finite number{' > 0' if positive else ''}, "
                         f"got {value!r}")
    return out
