"""Refocused copies of a recorded hologram: the frame's object wave moved by a known dz and put
back into the frame, everything else of the frame kept.

A real frame holds what no simulator knows exactly: the target's dots and dust, the envelope,
the aberrations, the camera's noise. Its object wave, propagated by dz and re-modulated onto
the carrier, gives the hologram that the same instrument would record with the target dz
further away (Z + dz, in the refocus convention of :func:`holopose.propagate`), up to what left
or entered the field of view (a border of :meth:`HologramRefocus.margin_px`) and the noise,
which moves with the wave instead of being drawn afresh. That is what
:func:`holopose.focus.adapt` trains on.

The side band's spectrum is replaced, not the whole frame: with H the hologram's spectrum, M the
side-band filter, T the pixels' transfer function and s the demodulated wave,

    H' = H + M T F(s' - s)   (and its mirror at -carrier),  s' = C P(-dz) C^-1 s,

where C is the set-up's curvature (a multiplication in the camera plane) and P the angular
spectrum. The aberrations are a pupil phase and commute with P, so they stay as recorded. The
object's own intensity |O|^2 (the low-frequency term) changes with dz too: it is updated by
T(|o'|^2 - |o|^2) / |R|^2, o = C^-1 s / T the wave before the pixels' blur (the recorded band
divided by their transfer function), so that the blur acts once, on the intensity, as in the
camera; the reference intensity |R|^2 is read from the frame's smooth part. (Squaring the
blurred band instead gave half the change of the |O|^2 term that a frame recorded at Z + dz
has, on the default set-up; a learned Z adapted on such copies learned that term's level.)
At dz = 0 the frame comes back unchanged (to float rounding).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import torch

from holopose.optics._checks import as_real_image, check_finite_number
from holopose.optics.offaxis import detect_carrier, pixel_transfer, sideband_filter
from holopose.optics.propagate import transfer_function
from holopose.optics.setup import SetUp
from holopose.optics.wavefront import curvature_centre, curvature_phase

__all__ = ["HologramRefocus", "refocus_hologram"]

#: Cut-off of the low-pass that reads the reference intensity |R|^2 (times the envelope) from
#: the frame, cycles/px: far below the side band and the object's intensity detail.
_REFERENCE_LOWPASS_CPP = 0.01


class HologramRefocus:
    """Refocused copies of one hologram, for many dz (the frame is analysed once).

    Args:
        hologram: the recorded frame (H, W), DN.
        setup: its set-up (wavelength, pixel, NA, carrier, curvature, camera fill factor and
            offset).
        carrier_cpp: the carrier (fx, fy), cycles/px; default: detected on the frame.
        origin_px: (row, col) of the frame's top-left pixel in the set-up's full frame (places
            the curvature's centre; default: a frame centred on it).
        filter_edge: relative width of the side-band filter's edge (as :func:`demodulate`).

    Call it with dz (um) for the refocused frame (H, W), float32 DN.
    """

    def __init__(self, hologram: Any, setup: SetUp, *,
                 carrier_cpp: tuple[float, float] | None = None,
                 origin_px: tuple[int, int] | None = None, filter_edge: float = 0.1):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        holo = as_real_image(hologram)
        self.setup = setup
        self.shape = h, w = tuple(holo.shape)
        if carrier_cpp is None:
            carrier_cpp = detect_carrier(holo, setup, checked=True).cpp
        fxc, fyc = (float(c) for c in carrier_cpp)
        self.carrier_cpp = (fxc, fyc)
        self._holo = holo
        self._k = (round(fyc * h), round(fxc * w))
        dev = holo.device
        # The side band around the carrier, in relative frequencies (carrier bin at DC).
        spec = torch.fft.fft2(holo.double())
        self._mask = sideband_filter((h, w), setup.passband_radius_cpp, edge=filter_edge,
                                     device=dev).double()
        fill = setup.camera.fill_factor
        fy = torch.fft.fftfreq(h, device=dev, dtype=torch.float64).reshape(-1, 1)
        fx = torch.fft.fftfreq(w, device=dev, dtype=torch.float64).reshape(1, -1)
        mtf = pixel_transfer(fy, fx, fill) if fill > 0 \
            else torch.ones((h, w), dtype=torch.float64, device=dev)
        self._mtf = torch.roll(mtf, shifts=(-self._k[0], -self._k[1]), dims=(0, 1))
        band = torch.roll(spec, shifts=(-self._k[0], -self._k[1]), dims=(0, 1)) * self._mask
        # The sub-bin remainder of the carrier, as a ramp about the centre pixel.
        dy, dx = fyc - self._k[0] / h, fxc - self._k[1] / w
        v = torch.arange(h, dtype=torch.float64, device=dev) - h // 2
        u = torch.arange(w, dtype=torch.float64, device=dev) - w // 2
        ramp = 2 * math.pi * (dx * u[None, :] + dy * v[:, None])
        self._ramp = torch.polar(torch.ones_like(ramp), ramp)
        curv = curvature_phase((h, w), setup.pixel_um, setup.wavelength_um,
                               setup.curvature_per_um, centre_px=curvature_centre(
                                   setup, (h, w), origin_px), device=dev) \
            if setup.curvature_per_um else torch.zeros((h, w), dtype=torch.float64, device=dev)
        self._curv = torch.polar(torch.ones_like(curv), curv)
        # The recorded wave s (camera plane, as the pixels saw it) and the object wave before
        # the pixels' blur and with the curvature taken out, padded against wrap-around.
        self._band = band * self._mask  # what a copy's side band is compared with
        self._wave = torch.fft.ifft2(band) * self._ramp.conj()
        flat = torch.fft.ifft2(band / self._mtf) * self._ramp.conj() * self._curv.conj()
        # The object's intensity before the pixels' blur (the band's own blur taken out): the
        # |O|^2 term is the pixels' integral of it, a low-frequency image of its own.
        self._obj2 = flat.abs() ** 2
        self._mtf_low = mtf
        self._pad = self.margin_px(_max_pad_dz_um(setup, (h, w)))
        p = self._pad
        self._flat_spec = torch.fft.fft2(torch.nn.functional.pad(flat, (p, p, p, p)))
        # The reference intensity (times the envelope), for the |O|^2 term.
        offset = float(setup.camera.offset_dn)
        low = sideband_filter((h, w), _REFERENCE_LOWPASS_CPP, edge=1.0, device=dev).double()
        # the pixels integrate the object's intensity: the same low-frequency term as `own`
        obj2 = torch.fft.ifft2(torch.fft.fft2(self._obj2) * mtf).real
        ref = torch.fft.ifft2(torch.fft.fft2(holo.double() - offset) * low).real.clamp_min(1e-3)
        for _ in range(2):  # the object's own intensity is part of the smooth level: take it out
            ref = torch.fft.ifft2(torch.fft.fft2(holo.double() - offset - obj2 / ref) * low
                                  ).real.clamp_min(1e-3)
        self._ref = ref

    def margin_px(self, dz_um: float) -> int:
        """Width (px) of the border where a copy refocused by ``dz_um`` lacks the light that
        would have come from outside the field of view (the NA's cone over |dz|)."""
        na = self.setup.na
        spread = abs(float(dz_um)) * na / math.sqrt(max(1e-9, 1 - na ** 2))
        return int(math.ceil(spread / self.setup.pixel_um)) + 2

    def __call__(self, dz_um: float) -> torch.Tensor:
        dz = check_finite_number(dz_um, "dz_um")
        if dz == 0:
            return self._holo.clone()
        h, w = self.shape
        p = self._pad
        if self.margin_px(dz) > p + 2:
            raise ValueError(f"dz = {dz:g} um moves light over {self.margin_px(dz)} px, beyond "
                             f"the {p} px this frame was padded for (|dz| up to "
                             f"{_max_pad_dz_um(self.setup, self.shape):.0f} um)")
        tf = transfer_function((h + 2 * p, w + 2 * p), self.setup.pixel_um,
                               self.setup.wavelength_um, -dz, device=self._holo.device,
                               dtype=torch.complex128)
        moved = torch.fft.ifft2(self._flat_spec * tf)[p:p + h, p:p + w]
        # Back to the camera plane as recorded: curvature, carrier remainder, pixels' blur.
        band_new = torch.fft.fft2(moved * self._curv * self._ramp) * self._mtf * self._mask
        delta_band = band_new - self._band
        delta = torch.roll(delta_band, shifts=self._k, dims=(0, 1))
        fringes = 2 * torch.fft.ifft2(delta).real
        own = torch.fft.ifft2(torch.fft.fft2(moved.abs() ** 2 - self._obj2) * self._mtf_low
                              ).real / self._ref
        return (self._holo.double() + fringes + own).float()


def _max_pad_dz_um(setup: SetUp, shape: tuple[int, int]) -> float:
    """The largest |dz| a frame is padded for: the training ranges' full span (185 um) and at
    least a tenth of the frame's side."""
    return max(200.0, 0.1 * max(shape) * setup.pixel_um)


def refocus_hologram(hologram: Any, setup: SetUp, dz_um: float | Sequence[float], *,
                     carrier_cpp: tuple[float, float] | None = None,
                     origin_px: tuple[int, int] | None = None) -> torch.Tensor:
    """The hologram the instrument would record with its target ``dz_um`` further away.

    Args:
        hologram: recorded frame (H, W), DN.
        setup: its set-up.
        dz_um: one distance or a sequence (um; positive: Z grows, see :func:`holopose.propagate`).
        carrier_cpp, origin_px: as :class:`HologramRefocus`.

    Returns:
        float32 tensor (H, W), or (N, H, W) for N distances, DN. A border of
        :meth:`HologramRefocus.margin_px` lacks the light from outside the frame.
    """
    refocus = HologramRefocus(hologram, setup, carrier_cpp=carrier_cpp, origin_px=origin_px)
    if isinstance(dz_um, (int, float)):
        return refocus(float(dz_um))
    return torch.stack([refocus(float(d)) for d in dz_um])
