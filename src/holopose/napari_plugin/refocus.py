"""Live refocusing of one hologram: what the Z slider of the napari plugin calls on every move.

No Qt here: this is plain library code on top of :class:`holopose.optics.offaxis.
FocusedSideband`. The frame's side band is cut from one real FFT of the frame, cropped to a
grid that just holds it (512 x 512 for a 1024 x 1024 frame of the reference set-up), cleared of
the set-up's curvature and aberrations and of the target's tilt once per frame; every plane
then costs one kernel product and one inverse FFT of the cropped grid
(``benchmarks/napari_refocus.py`` times both). The per-frame and per-plane work is NumPy's (one
thread, no OpenMP threads waiting on a busy second core); torch only builds the pieces.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["RefocusEngine", "estimate_tilt_cpp"]


def estimate_tilt_cpp(block: Any, shape: tuple[int, int], sub_bin_cpp: tuple[float, float]
                      ) -> tuple[float, float]:
    """The target's tilt: the object wave's brightest frequency (its specular background) as an
    offset from the exact carrier, cycles/px of the frame.

    Args:
        block: the side-band block (oh, ow), FFT order, complex (NumPy), as
            :meth:`FocusedSideband.spectrum` gives it: bin (iy, ix) is the hologram frequency
            (carrier bin + (iy, ix) / (H, W)).
        shape: (H, W) of the frame, px.
        sub_bin_cpp: (dx, dy), the exact carrier's offset from its integer bin, cycles/px.

    Returns:
        (tilt_x, tilt_y), cycles/px; the peak is refined to a fraction of a bin by parabolas
        through the log-amplitudes of its neighbours.
    """
    from holopose.pattern.lattice import log_parabola_offset
    amp = np.abs(np.asarray(block)).astype(np.float64)
    oh, ow = amp.shape
    iy, ix = divmod(int(amp.argmax()), ow)
    oy = log_parabola_offset(amp[(iy - 1) % oh, ix], amp[iy, ix], amp[(iy + 1) % oh, ix])
    ox = log_parabola_offset(amp[iy, (ix - 1) % ow], amp[iy, ix], amp[iy, (ix + 1) % ow])
    jy = iy if iy < (oh + 1) // 2 else iy - oh          # signed FFT index
    jx = ix if ix < (ow + 1) // 2 else ix - ow
    h, w = shape
    return ((jx + ox) / w - sub_bin_cpp[0], (jy + oy) / h - sub_bin_cpp[1])


class RefocusEngine:
    """Refocus one frame at any Z, cheaply: the side band once, then one kernel a plane.

    The physics is :meth:`holopose.optics.offaxis.FocusedSideband.field` (side-band filter,
    pixel-integration compensation, the set-up's curvature and aberrations divided out, the
    angular-spectrum kernel exp(+i 2 pi Z (kz - 1/lambda)), the tilt flattened), split so that
    what does not depend on Z is done in :meth:`set_frame`.

    Args:
        setup: the set-up (its carrier is used as given, as the pose pipeline does).
        shape: (H, W) of the frames, px; default the set-up's.
        crop: the output grid ("auto": :func:`holopose.optics.offaxis.sideband_crop_shape`, half
            the frame's sides on the reference set-up; an int or (rows, cols); None: the full
            frame).

    Attributes:
        out_shape: (rows, cols) of the refocused field.
        pixel_um: its object-space pixel, um (the set-up's pixel times H / rows).
        scale_px: (rows, cols) of frame pixels per field pixel.
        offset_px: (row, col) frame position of field pixel (0, 0): field pixel (r, c) sits at
            frame pixel offset_px + (r, c) * scale_px.
        tilt_cpp: the tilt removed from the current frame, cycles/px ((0, 0) when not flattened).
    """

    def __init__(self, setup: Any, shape: tuple[int, int] | None = None, *,
                 crop: int | tuple[int, int] | str | None = "auto"):
        import torch

        from holopose.optics.offaxis import FocusedSideband
        self.sideband = FocusedSideband(setup, shape, crop=crop)
        fs = self.sideband
        self.setup = setup
        self.shape = fs.shape
        self.out_shape = fs.out_shape
        self.pixel_um = float(fs.pixel_um)
        h, w = self.shape
        oh, ow = self.out_shape
        self.scale_px = (h / oh, w / ow)
        self.offset_px = (h // 2 - (oh // 2) * h / oh, w // 2 - (ow // 2) * w / ow)
        self._two_pi_kz = ((2 * math.pi) * fs.kz.to(torch.float64)).numpy().astype(np.float32)
        # FocusedSideband's frame-independent pieces, as NumPy arrays.
        self._rows, self._cols = fs.rows.numpy(), fs.cols.numpy()
        self._gain = fs.gain.numpy()
        self._unbend = None if fs.unbend is None else fs.unbend.numpy()
        self._pupil = None if fs.pupil is None else fs.pupil.numpy()
        self._u, self._v = fs.u.numpy(), fs.v.numpy()
        self._block: Any = None
        self._ramp: Any = None
        self.tilt_cpp = (0.0, 0.0)

    @property
    def ready(self) -> bool:
        """A frame has been set."""
        return self._block is not None

    def set_frame(self, frame: Any, *, flatten_tilt: bool = True) -> None:
        """Take a new frame (H, W), raw DN: its side band, optics removed, and its tilt.

        Done in NumPy from the precomputed pieces of :class:`FocusedSideband` (its rows,
        columns and gain of the side band's block, its curvature and pupil corrections): one
        real FFT of the frame and, with a curved set-up, a pair of FFTs of the cropped grid.

        Raises:
            ValueError: a frame of another shape than the engine's, or not a real image.
        """
        from holopose.optics._checks import as_real_image
        fs = self.sideband
        holo = as_real_image(frame).numpy()
        if holo.shape != tuple(self.shape):
            raise ValueError(f"the frame is {holo.shape[0]} x {holo.shape[1]} px, expected "
                             f"{self.shape[0]} x {self.shape[1]} px")
        spec = np.fft.rfft2(holo) if fs.half else np.fft.fft2(holo)
        block = spec[self._rows][:, self._cols] * self._gain
        if self._unbend is not None:
            block = np.fft.fft2(np.fft.ifft2(block) * self._unbend)
        if self._pupil is not None:
            block = block * self._pupil
        block = block.astype(np.complex64, copy=False)
        self.tilt_cpp = (estimate_tilt_cpp(block, self.shape, (fs.dx, fs.dy)) if flatten_tilt
                         else (0.0, 0.0))
        ramp_x = -2 * np.pi * (fs.dx + self.tilt_cpp[0]) * self._u
        ramp_y = -2 * np.pi * (fs.dy + self.tilt_cpp[1]) * self._v
        self._ramp = (np.exp(1j * ramp_y)[:, None] * np.exp(1j * ramp_x)[None, :]).astype(
            np.complex64)
        self._block = block

    def field(self, z_um: float) -> np.ndarray:
        """The field refocused by ``z_um`` (um): complex64 NumPy array ``out_shape``.

        Each plane is computed with NumPy (its FFT runs on one thread): a plane is small work
        (one 512 x 512 inverse FFT for the reference set-up), and two OpenMP threads that wait
        on each other cost more than they save on a loaded two-core machine
        (``benchmarks/napari_refocus.py`` times both).

        Raises:
            RuntimeError: no frame set yet; ValueError: a Z that is not a finite number.
        """
        if self._block is None:
            raise RuntimeError("no frame: call set_frame(frame) first")
        z = float(z_um)
        if not math.isfinite(z):
            raise ValueError(f"z_um must be a finite number of um, got {z_um!r}")
        phase = self._two_pi_kz * np.float32(z)
        kernel = np.empty(phase.shape, dtype=np.complex64)
        np.cos(phase, out=kernel.real)
        np.sin(phase, out=kernel.imag)
        kernel *= self._block
        values = np.fft.ifft2(kernel).astype(np.complex64, copy=False)
        values *= self._ramp
        return values

    def amplitude_phase(self, z_um: float) -> tuple[np.ndarray, np.ndarray]:
        """(amplitude, phase) at ``z_um``: float32 NumPy arrays ``out_shape``; the phase in
        rad, in (-pi, pi]."""
        values = self.field(z_um)
        return np.abs(values), np.angle(values).astype(np.float32, copy=False)
