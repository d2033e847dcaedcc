"""Take the dots' own spectral phase out of a field, so that focus criteria find the plane
where the target's reflectance is the set-up's dot model.

Why. The binary-coherence criterion (and the Talbot pair sums) assume a two-level target,
r = 1 + kappa D with D real: in focus, every spatial frequency of the AC field then has one
common phase. A relief dot whose edge reflects otherwise than its core (``PatternSpec``'s rim:
the real dots' "dark squares with bright rims") has a spectrum kappa_core C(f) + kappa_rim R(f)
whose phase varies with f. Defocus also gives each frequency a phase, so a criterion that
rewards a common phase finds a plane microns away (9 um on the simulated real dots). Dividing
the field's spectrum by the phase of the dot's spectrum, evaluated in the pattern's own frame,
leaves a two-level field again; the division commutes with refocusing, so it costs two FFTs
once per frame, not per plane.

The pattern's frame (its orientation modulo a quarter turn and its period in pixels) is read
from the field's own lattice lobes; the surface tilt, which shifts the whole spectrum, from its
DC peak.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from holopose.optics.field import Field
from holopose.optics.setup import PatternSpec, SetUp
from holopose.pattern.decode import log_parabola_offset
from holopose.pattern.render import dot_phase, dot_spectrum

__all__ = ["dot_phase_varies", "flatten_dot_phase"]


def dot_phase_varies(pattern: PatternSpec, wavelength_um: float, reflection: bool = True,
                     tol_rad: float = 1e-3) -> bool:
    """Whether the dot's spectrum has a phase that depends on the frequency (more than
    ``tol_rad`` over the lattice orders up to 4 / P), i.e. whether criteria need
    :func:`flatten_dot_phase`. False for a uniform dot (the default target)."""
    n = np.arange(-4, 5, dtype=np.float64)
    fx, fy = np.meshgrid(n / pattern.period_um, n / pattern.period_um)
    spec = dot_spectrum(pattern, wavelength_um, fx, fy, reflection).ravel()
    strong = np.abs(spec) > 1e-3 * np.abs(spec).max()
    if not strong.any():
        return False
    twice = 2 * dot_phase(pattern, wavelength_um, fx, fy, reflection).ravel()[strong]
    return bool(np.abs(twice).max() > tol_rad)


def _peak(mag: torch.Tensor, mask: torch.Tensor, pitch: tuple[float, float]
          ) -> tuple[float, float]:
    """(fx, fy) of the largest ``mag`` inside ``mask``, refined by parabolas through the log
    magnitudes of its neighbours (cycles/um; ``pitch``: one bin along x and y)."""
    h, w = mag.shape
    r, c = divmod(int(torch.argmax(torch.where(mask, mag, torch.zeros_like(mag)))), w)
    out = [log_parabola_offset(*(float(t) for t in trio))
           for trio in (mag[r, [(c - 1) % w, c, (c + 1) % w]],
                        mag[[(r - 1) % h, r, (r + 1) % h], c])]
    fx = (c if c <= w // 2 else c - w) + out[0]
    fy = (r if r <= h // 2 else r - h) + out[1]
    return fx * pitch[0], fy * pitch[1]


def _pattern_frame(values: torch.Tensor, pixel_um: float, fx: torch.Tensor, fy: torch.Tensor,
                   period_um: float) -> tuple[float, float, float, float] | None:
    """(tilt_x, tilt_y) cycles/um, the lattice angle (rad, modulo a quarter turn) and the
    measured lattice frequency (cycles/um), from the four fundamental lobes of the field's
    Hann-windowed spectrum, each located to a fraction of a bin (a bin's error in the angle or
    the scale moves the focus by tenths of a micron)."""
    h, w = values.shape
    win = (torch.hann_window(h, periodic=False, dtype=torch.float64)[:, None]
           * torch.hann_window(w, periodic=False, dtype=torch.float64)[None, :])
    mag = torch.fft.fft2(values.to(torch.complex128) * win).abs()
    pitch = (1.0 / (w * pixel_um), 1.0 / (h * pixel_um))
    f0 = 1.0 / period_um
    tx, ty = _peak(mag, torch.sqrt(fx ** 2 + fy ** 2) <= 0.4 * f0, pitch)
    dx, dy = fx - tx, fy - ty
    rr = torch.sqrt(dx ** 2 + dy ** 2)
    ring = (rr >= 0.9 * f0) & (rr <= 1.1 * f0)
    if not bool(ring.any()) or float(mag[ring].max()) <= 0:
        return None
    gx, gy = _peak(mag, ring, pitch)
    first = math.atan2(gy - ty, gx - tx)
    angles, lengths = [], []
    az = torch.atan2(dy, dx)
    for k in range(4):
        expect = first + k * math.pi / 2
        near = ring & (torch.remainder(az - expect + math.pi, 2 * math.pi) - math.pi).abs() \
            .lt(math.radians(10))
        if not bool(near.any()):
            continue
        px, py = _peak(mag, near, pitch)
        angles.append(math.atan2(py - ty, px - tx) - k * math.pi / 2)
        lengths.append(math.hypot(px - tx, py - ty))
    # Circular mean modulo a quarter turn.
    mean = float(np.angle(np.mean(np.exp(4j * np.array(angles))))) / 4
    return tx, ty, mean, float(np.mean(lengths))


def flatten_dot_phase(field: Field, setup: SetUp) -> Field:
    """The field with the phase of the set-up's dot spectrum divided out (see module doc).

    Args:
        field: a demodulated field (H, W), in any plane (the operation commutes with
            refocusing); its ``pixel_um`` is used.
        setup: the set-up; its ``pattern`` gives the dot model.

    Returns:
        A field of the same shape and pitch. Unchanged if the dot has one uniform contrast
        or no lattice lobe is found.
    """
    values = field.values
    if values.ndim != 2:
        raise ValueError(f"flatten_dot_phase takes one (H, W) field, got {tuple(values.shape)}")
    pattern = setup.pattern
    if not dot_phase_varies(pattern, setup.wavelength_um, setup.reflection):
        return field
    h, w = values.shape
    spec = torch.fft.fft2(values)
    fy = torch.fft.fftfreq(h, d=field.pixel_um, dtype=torch.float64)[:, None].expand(h, w)
    fx = torch.fft.fftfreq(w, d=field.pixel_um, dtype=torch.float64)[None, :].expand(h, w)
    frame = _pattern_frame(values, field.pixel_um, fx, fy, pattern.period_um)
    if frame is None:
        return field
    tx, ty, angle, g = frame
    # The pattern frame's coordinates of each frequency, scaled so that lattice order n lies
    # at n / P whatever the pixel calibration.
    scale = (1.0 / pattern.period_um) / g
    dx, dy = (fx - tx).numpy(), (fy - ty).numpy()
    ca, sa = math.cos(angle), math.sin(angle)
    px = (ca * dx + sa * dy) * scale
    py = (-sa * dx + ca * dy) * scale
    phase = dot_phase(pattern, setup.wavelength_um, px, py, setup.reflection)
    filt = torch.polar(torch.ones(h, w, dtype=torch.float64),
                       torch.from_numpy(-phase)).to(spec.dtype)
    return field.with_values(torch.fft.ifft2(spec * filt).to(values.dtype))
