"""`CanvasSimulator`: many holograms of one target moving in its plane, fast.

Rendering the dots (:func:`holopose.pattern.render.render_reflectance`) is most of the cost of
:func:`holopose.simulate.simulate_batch` (0.35 of 0.5 s for a 768 x 768 frame on a CPU). For a
target that translates at a fixed in-plane angle and no tilt, the reflectance of every frame
is a window of one large reflectance, rendered once: this class renders that *canvas* and
then makes each frame as ``simulate_batch`` does (taper, pupil, aberrations, defocus by -Z,
reference wave with the set-up's curvature, illumination envelope, pixel integration, shot and
read noise (the shot noise as a Gaussian of the same mean and variance), quantisation), taking the window at the nearest whole pixel and the remaining
sub-pixel shift as a phase ramp on its spectrum (exact for the band-limited reflectance the
renderer gives). Frames agree with ``simulate_batch`` of the same pose to a small fraction of
a DN before noise (``tests/test_track_stress.py`` pins it).

Limits: one in-plane angle (``alpha_rad`` of the canvas) and no out-of-plane tilt; the target
must stay within :attr:`CanvasSimulator.reach_um` of the canvas centre.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from holopose.optics.propagate import transfer_function
from holopose.optics.setup import SetUp
from holopose.optics.wavefront import pupil_phase_grid
from holopose.pattern.frame import Pose
from holopose.pattern.render import render_reflectance
from holopose.simulate.hologram import (_TAPER_PX, _fast_size, _integrate_pixels, _pupil,
                                        _reference_wave, _taper, dust_transmission,
                                        illumination_envelope, make_generator, padding_px)

__all__ = ["CanvasSimulator"]


class CanvasSimulator:
    """Holograms of the set-up's pattern at poses (X, Y, Z) around a centre, at one angle.

    Args:
        setup: the set-up (its ``shape`` is the frames').
        x0_um: the pattern X at the canvas centre, um.
        y0_um: the pattern Y at the canvas centre, um.
        alpha_rad: the in-plane angle of every frame, rad.
        reach_um: how far from (x0, y0) a frame's centre may go on each axis, um.
        max_z_um: the largest |Z| of the frames, um (sets the padding).

    The canvas holds (frame + 2 padding + 2 reach) pixels a side, complex64: 2 reach of
    1200 um on the default set-up is about 3300 x 3300 px (87 MB).
    """

    def __init__(self, setup: SetUp, *, x0_um: float, y0_um: float, alpha_rad: float = 0.0,
                 reach_um: float = 600.0, max_z_um: float = 60.0):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        self.setup = setup
        self.x0, self.y0, self.alpha = float(x0_um), float(y0_um), float(alpha_rad)
        self.reach_um = float(reach_um)
        self.max_z_um = float(max_z_um)
        h, w = setup.shape
        self.guard = 8 if setup.camera.fill_factor > 0 else 0
        self.work = (h + 2 * self.guard, w + 2 * self.guard)
        pad = padding_px(setup, self.max_z_um)
        self.padded = (_fast_size(self.work[0] + 2 * pad), _fast_size(self.work[1] + 2 * pad))
        ph, pw = self.padded
        self.top, self.left = (ph - self.work[0]) // 2, (pw - self.work[1]) // 2
        # the full frame's centre pixel in the padded grid
        self.centre = (h // 2 + self.guard + self.top, w // 2 + self.guard + self.left)
        reach_px = int(math.ceil(self.reach_um * math.sqrt(2) / setup.pixel_um)) + 2
        ch, cw = ph + 2 * reach_px, pw + 2 * reach_px
        self.canvas_centre = (ch // 2, cw // 2)
        pose = Pose(x_um=self.x0, y_um=self.y0, z_um=0.0, alpha_rad=self.alpha)
        band = setup.passband_radius_cpp + 1.0 / _TAPER_PX
        r = render_reflectance(setup.pattern, pose, shape=(ch, cw), pixel_um=setup.pixel_um,
                               wavelength_um=setup.wavelength_um, reflection=setup.reflection,
                               centre_px=self.canvas_centre, band_cpp=band)
        if setup.dust.density_per_mm2 > 0:
            r = r * dust_transmission(setup, pose, shape=(ch, cw),
                                      centre_px=self.canvas_centre)
        self.canvas = r
        self.taper = (_taper(ph, ph - 2 * _TAPER_PX, None).reshape(-1, 1)
                      * _taper(pw, pw - 2 * _TAPER_PX, None).reshape(1, -1))
        pupil = _pupil((ph, pw), setup, None)
        if setup.aberrations.any:
            wpup = pupil_phase_grid((ph, pw), setup.pixel_um, setup, None)
            pupil = pupil * torch.polar(torch.ones_like(wpup), wpup).to(pupil.dtype)
        self.pupil = pupil
        self.fy = torch.fft.fftfreq(ph, dtype=torch.float64)
        self.fx = torch.fft.fftfreq(pw, dtype=torch.float64)
        # kz - 1/lambda over the grid (cycles/um), inside the pupil (the rest is zeroed by
        # it): the defocus kernel exp(-i 2 pi Z kz) of every frame from one product.
        lam = setup.wavelength_um
        f2 = (self.fy.reshape(-1, 1) ** 2 + self.fx.reshape(1, -1) ** 2) / setup.pixel_um ** 2
        self.kz = torch.sqrt(torch.clamp(1 / lam ** 2 - f2, min=0.0))
        self.inside = self.pupil.abs() > 0
        win = (-self.guard, -self.guard, *self.work)
        self.reference = _reference_wave(setup, win, None)
        self.envelope = illumination_envelope(setup, win, None)
        self.object_scale = math.sqrt(setup.object_ratio * setup.reference_dn)
        self._kernel: tuple[float, torch.Tensor] | None = None

    def _transfer(self, z_um: float) -> torch.Tensor:
        """exp(-i 2 pi Z kz) inside the pupil: :func:`holopose.optics.propagate.
        transfer_function` there (its band limit and evanescent cut lie outside the pupil
        for |Z| up to ``max_z_um`` on the default set-up; ``check_kernel`` says so)."""
        if self._kernel is None or self._kernel[0] != z_um:
            phase = torch.remainder(-2 * math.pi * z_um * self.kz, 2 * math.pi).float()
            kern = torch.polar(torch.ones_like(phase), phase)
            self._kernel = (z_um, torch.where(self.inside, kern, torch.zeros_like(kern)))
        return self._kernel[1]

    def check_kernel(self) -> float:
        """Largest difference inside the pupil between this class's defocus kernel and
        :func:`holopose.optics.propagate.transfer_function` at -``max_z_um``."""
        ref = transfer_function(self.padded, self.setup.pixel_um, self.setup.wavelength_um,
                                -self.max_z_um)
        mine = self._transfer(self.max_z_um)
        return float((ref - mine)[self.inside].abs().max())

    def frame(self, x_um: float, y_um: float, z_um: float, *, seed: int | None = None,
              noise: bool = True) -> np.ndarray:
        """The camera frame (H, W) of the target at (X, Y, Z) (um; the canvas's angle), uint8
        for an 8-bit camera (uint16 for deeper ones), as :func:`simulate_batch` makes it.

        Raises:
            ValueError: (X, Y) beyond ``reach_um`` of the canvas centre, or |Z| beyond
                ``max_z_um``.
        """
        dx, dy = float(x_um) - self.x0, float(y_um) - self.y0
        if max(abs(dx), abs(dy)) > self.reach_um or abs(z_um) > self.max_z_um:
            raise ValueError(f"pose ({x_um:.1f}, {y_um:.1f}, {z_um:.1f}) um lies beyond the "
                             f"canvas (+-{self.reach_um:.0f} um about ({self.x0:.1f}, "
                             f"{self.y0:.1f}), |Z| <= {self.max_z_um:.0f} um)")
        s = self.setup
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        col = self.canvas_centre[1] + (ca * dx - sa * dy) / s.pixel_um
        row = self.canvas_centre[0] + (sa * dx + ca * dy) / s.pixel_um
        r0, c0 = math.floor(row), math.floor(col)
        fr, fc = row - r0, col - c0
        ph, pw = self.padded
        top, left = r0 - self.centre[0], c0 - self.centre[1]
        crop = self.canvas[top:top + ph, left:left + pw]
        # padded[i] = canvas(start + i + frac): the spectrum times exp(+2 pi i f frac),
        # separable in rows and columns
        ry, rx = (2 * math.pi) * self.fy * fr, (2 * math.pi) * self.fx * fc
        ey = torch.polar(torch.ones_like(ry), ry).to(torch.complex64)
        ex = torch.polar(torch.ones_like(rx), rx).to(torch.complex64)
        spec = torch.fft.fft2(crop * self.taper) * self.pupil * ey[:, None] * ex[None, :]
        if z_um != 0:
            spec = spec * self._transfer(float(z_um))
        field = torch.fft.ifft2(spec)
        wh, ww = self.work
        obj = field[self.top:self.top + wh, self.left:self.left + ww] * self.object_scale
        intensity = (self.reference + obj).abs() ** 2 * self.envelope
        cam = s.camera
        if cam.fill_factor > 0:
            intensity = _integrate_pixels(intensity, cam.fill_factor)
        g = self.guard
        h, w = s.shape
        intensity = intensity[g:g + h, g:g + w]
        if noise:
            # Shot noise as a Gaussian of the Poisson's mean and variance (hundreds of
            # electrons a pixel: the same to a fraction of a DN, 8 times faster), read noise.
            gen = make_generator(seed)
            mean_e = intensity * cam.gain_e_per_dn
            sd = torch.sqrt(mean_e + cam.read_noise_e ** 2)
            electrons = mean_e + sd * torch.randn(mean_e.shape, generator=gen)
            dn = electrons / cam.gain_e_per_dn
        else:
            dn = intensity
        out = torch.clamp(torch.floor(dn + cam.offset_dn + 0.5), 0, cam.max_dn)
        dtype = np.uint8 if cam.bit_depth <= 8 else np.uint16
        return out.numpy().astype(dtype)

    def __repr__(self) -> str:
        return (f"CanvasSimulator(canvas {tuple(self.canvas.shape)} px, centre "
                f"({self.x0:.1f}, {self.y0:.1f}) um, alpha {self.alpha:.3f} rad, reach "
                f"+-{self.reach_um:.0f} um)")
