"""What a real instrument adds to the object wave: a quadratic phase (curvature) and aberrations.

Both are described by the set-up (:attr:`SetUp.curvature_per_um`, :class:`Aberrations`): the
simulator puts them in, demodulation takes them out, so that refocusing keeps one meaning of Z.
"""
from __future__ import annotations

import math
from typing import Any

import torch

from holopose.optics.setup import Aberrations, SetUp

__all__ = ["curvature_phase", "curvature_phase_parts", "curvature_centre", "pupil_phase",
           "pupil_phase_grid", "remove_curvature", "remove_aberrations"]


def curvature_phase_parts(shape: tuple[int, int], pixel_um: float, wavelength_um: float,
                          curvature_per_um: float, *,
                          centre_px: tuple[float, float] | None = None, device: Any = None
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """The two separable parts (psi_y (H,), psi_x (W,)) of :func:`curvature_phase`, float64
    rad: psi = psi_y[:, None] + psi_x[None, :] (a DFT can take each into its own kernel)."""
    h, w = shape
    crow, ccol = (h // 2, w // 2) if centre_px is None else centre_px
    y = (torch.arange(h, dtype=torch.float64, device=device) - crow) * pixel_um
    x = (torch.arange(w, dtype=torch.float64, device=device) - ccol) * pixel_um
    k = math.pi * curvature_per_um / wavelength_um
    return k * y ** 2, k * x ** 2


def curvature_phase(shape: tuple[int, int], pixel_um: float, wavelength_um: float,
                    curvature_per_um: float, *, centre_px: tuple[float, float] | None = None,
                    device: Any = None) -> torch.Tensor:
    """pi c (x^2 + y^2) / lambda on an (H, W) grid, float64 rad.

    x, y are object-space um from ``centre_px`` (row, col), default the centre pixel
    (H // 2, W // 2).
    """
    psi_y, psi_x = curvature_phase_parts(shape, pixel_um, wavelength_um, curvature_per_um,
                                         centre_px=centre_px, device=device)
    return psi_y[:, None] + psi_x[None, :]


def pupil_phase(fx_cpum: torch.Tensor, fy_cpum: torch.Tensor, aberrations: Aberrations,
                na: float, wavelength_um: float) -> torch.Tensor:
    """The pupil phase W(f) of :class:`Aberrations` at object frequencies (cycles/um), rad.

    ``fx_cpum`` and ``fy_cpum`` broadcast against each other (e.g. (1, W) and (H, 1)).
    """
    cut = na / wavelength_um
    fx = fx_cpum.double() / cut
    fy = fy_cpum.double() / cut
    rho2 = fx ** 2 + fy ** 2
    out = aberrations.spherical_rad * rho2 ** 2
    if aberrations.astigmatism_rad:
        theta = torch.atan2(fy, fx)
        out = out + aberrations.astigmatism_rad * rho2 * torch.cos(
            2 * (theta - aberrations.astigmatism_angle_rad))
    if aberrations.coma_rad:
        theta = torch.atan2(fy, fx)
        out = out + aberrations.coma_rad * rho2 ** 1.5 * torch.cos(
            theta - aberrations.coma_angle_rad)
    return out


def pupil_phase_grid(shape: tuple[int, int], pixel_um: float, setup: SetUp,
                     device: Any = None) -> torch.Tensor:
    """The set-up's pupil phase on the FFT frequencies of an (H, W) grid of ``pixel_um``
    (DC at [0, 0], the optical axis), float64 rad."""
    h, w = shape
    fy = torch.fft.fftfreq(h, d=pixel_um, dtype=torch.float64, device=device).reshape(-1, 1)
    fx = torch.fft.fftfreq(w, d=pixel_um, dtype=torch.float64, device=device).reshape(1, -1)
    return pupil_phase(fx, fy, setup.aberrations, setup.na, setup.wavelength_um)


def curvature_centre(setup: SetUp, shape: tuple[int, int],
                     origin_px: tuple[int, int] | None = None,
                     out_shape: tuple[int, int] | None = None) -> tuple[float, float]:
    """(row, col) of the set-up's curvature centre (its full frame's centre pixel) in a frame
    of ``shape`` whose top-left pixel is ``origin_px`` of the full frame (default: a frame
    centred on the full frame); with ``out_shape``, on the reduced grid of a spectrum crop
    (whose pixel out_h // 2 is the frame's pixel h // 2)."""
    full_h, full_w = setup.shape
    h, w = shape
    r0, c0 = origin_px if origin_px is not None else ((full_h - h) // 2, (full_w - w) // 2)
    crow, ccol = full_h // 2 - r0, full_w // 2 - c0
    if out_shape is None:
        return (crow, ccol)
    oh, ow = out_shape
    return ((crow - h // 2) * oh / h + oh // 2, (ccol - w // 2) * ow / w + ow // 2)


def remove_curvature(values: torch.Tensor, pixel_um: float, setup: SetUp, *,
                     centre_px: tuple[float, float] | None = None) -> torch.Tensor:
    """Multiply a demodulated field (..., H, W) on a grid of ``pixel_um`` by exp(-i pi c r^2 /
    lambda), r from ``centre_px`` (row, col; default the centre pixel): the flat-reference
    field. A no-op when the set-up has no curvature."""
    if not setup.curvature_per_um:
        return values
    phase = curvature_phase(tuple(values.shape[-2:]), pixel_um, setup.wavelength_um,
                            setup.curvature_per_um, centre_px=centre_px, device=values.device)
    return values * torch.polar(torch.ones_like(phase), -phase).to(values.dtype)


def remove_aberrations(values: torch.Tensor, pixel_um: float, setup: SetUp) -> torch.Tensor:
    """Divide the pupil phase out of a flat-reference field (..., H, W) whose DC is the optical
    axis (a demodulated field). A no-op for an ideal objective."""
    if not setup.aberrations.any:
        return values
    w = pupil_phase_grid(tuple(values.shape[-2:]), pixel_um, setup, values.device)
    spec = torch.fft.fft2(values) * torch.polar(torch.ones_like(w), -w).to(values.dtype)
    return torch.fft.ifft2(spec).to(values.dtype)
