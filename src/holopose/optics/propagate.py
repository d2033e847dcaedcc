"""Angular-spectrum propagation, band-limited after Matsushima & Shimobaba (2009).

Propagation by d multiplies the spectrum by exp(+i 2 pi d sqrt(1/lambda^2 - fx^2 - fy^2))
(numpy/torch FFT sign), zeroes evanescent components and, for large |d|, the frequencies whose
transfer-function chirp would alias on the sampling window.
"""
from __future__ import annotations

import math
from typing import Any

import torch

from holopose.optics._checks import as_complex_field, check_finite_number

__all__ = ["frequency_grid", "transfer_function", "angular_spectrum", "band_limit_cpu"]


def frequency_grid(shape: tuple[int, int], pixel_um: float, *,
                   device: torch.device | str | None = None,
                   dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """FFT-ordered spatial frequencies (fy (H, 1), fx (1, W)) in cycles/um."""
    h, w = shape
    fy = torch.fft.fftfreq(h, d=pixel_um, device=device, dtype=dtype).reshape(h, 1)
    fx = torch.fft.fftfreq(w, d=pixel_um, device=device, dtype=dtype).reshape(1, w)
    return fy, fx


def band_limit_cpu(z_um: float, n: int, pixel_um: float, wavelength_um: float) -> float:
    """Matsushima's local-frequency limit 1 / (lambda sqrt((2 du z)^2 + 1)), cycles/um.

    ``du`` is taken as 1 / (2 n pixel), the spacing of a twice-padded window, as in the paper.
    """
    du = 1.0 / (2 * n * pixel_um)
    return 1.0 / (wavelength_um * math.sqrt((2 * du * z_um) ** 2 + 1.0))


def transfer_function(shape: tuple[int, int], pixel_um: float, wavelength_um: float,
                      z_um: torch.Tensor | float, *, band_limit: bool = True,
                      device: torch.device | str | None = None,
                      dtype: torch.dtype = torch.complex64) -> torch.Tensor:
    """Angular-spectrum transfer function H(fy, fx; z), FFT-ordered.

    Args:
        shape: (H, W) of the grid.
        pixel_um: sampling pitch, um.
        wavelength_um: wavelength in the medium, um.
        z_um: propagation distance(s), um: a float or a 1-D tensor of B distances.
        band_limit: apply the Matsushima band limit.

    Returns:
        complex tensor (H, W) for a scalar distance, (B, H, W) for B distances.
    """
    scalar = not isinstance(z_um, torch.Tensor) or z_um.ndim == 0
    z = torch.as_tensor(z_um, dtype=torch.float64, device=device).reshape(-1, 1, 1)
    fy, fx = frequency_grid(shape, pixel_um, device=device)
    arg = 1.0 / wavelength_um ** 2 - fx ** 2 - fy ** 2
    propagating = arg > 0
    kz = torch.sqrt(arg.clamp_min(0.0))
    # The phase is formed in float64: 2 pi z kz reaches thousands of radians.
    phase = 2 * math.pi * z * kz
    h = torch.polar(propagating.to(torch.float64).expand_as(phase).contiguous(), phase)
    if band_limit:
        h_rows, w_cols = shape
        limits_x = [band_limit_cpu(float(d), w_cols, pixel_um, wavelength_um) for d in z.flatten()]
        limits_y = [band_limit_cpu(float(d), h_rows, pixel_um, wavelength_um) for d in z.flatten()]
        lx = torch.tensor(limits_x, dtype=torch.float64, device=device).reshape(-1, 1, 1)
        ly = torch.tensor(limits_y, dtype=torch.float64, device=device).reshape(-1, 1, 1)
        h = h * ((fx.abs() < lx) & (fy.abs() < ly))
    h = h.to(dtype)
    return h[0] if scalar else h


def angular_spectrum(values: Any, z_um: torch.Tensor | float, *, wavelength_um: float,
                     pixel_um: float, band_limit: bool = True) -> torch.Tensor:
    """Propagate complex field(s) by z_um (tensor-level; see :func:`holopose.propagate`).

    Args:
        values: complex field (H, W) or (B, H, W) (numpy or torch).
        z_um: a distance, or a 1-D tensor/sequence of B distances. With a (H, W) field and B
            distances the result is the stack (B, H, W) (a refocus sweep); with a (B, H, W) field
            and B distances each frame gets its own distance.

    Returns:
        complex tensor, complex64 unless the input was complex128.
    """
    u = as_complex_field(values)
    pixel_um = check_finite_number(pixel_um, "pixel_um", positive=True)
    wavelength_um = check_finite_number(wavelength_um, "wavelength_um", positive=True)
    if isinstance(z_um, (list, tuple)):
        z_um = torch.tensor(z_um, dtype=torch.float64)
    if isinstance(z_um, torch.Tensor):
        if z_um.ndim > 1:
            raise ValueError(f"z_um must be a number or a 1-D sequence, got shape "
                             f"{tuple(z_um.shape)}")
        if not bool(torch.isfinite(z_um).all()):
            raise ValueError("z_um contains NaN or infinite values")
    else:
        z_um = check_finite_number(z_um, "z_um")
    dtype = torch.complex128 if u.dtype == torch.complex128 else torch.complex64
    h = transfer_function(tuple(u.shape[-2:]), pixel_um, wavelength_um, z_um,
                          band_limit=band_limit, device=u.device, dtype=dtype)
    if h.ndim == 3 and u.ndim == 3 and u.shape[0] != h.shape[0]:
        raise ValueError(f"{u.shape[0]} fields but {h.shape[0]} distances: give one distance, or "
                         f"one per field")
    return torch.fft.ifft2(torch.fft.fft2(u.to(dtype)) * h)
