"""`PeriodCheck`: is a tracked position on the right period? A few code bits at the predicted site.

The lattice lobes give the position modulo one period, the code-period lobes modulo three
(:class:`holopose.pattern.lobes.LobeMeasurement` ``code_single``). Which period of three it
is, only the code says. This check reads it cheaply: a central patch of the raw frame
(default half the frame's shorter side, at most 384 px) is demodulated and refocused on its
own (one small FFT, :class:`holopose.optics.offaxis.FocusedSideband`), each site's dot contrast is sampled at
the lattice positions that the tracked pose puts there (the decoder's thumbnails,
:mod:`holopose.pattern.reading`), and the map of contrasts is correlated with the dot layout
(:func:`holopose.pattern.code.dot_present`, reference lines, full lines and code bits) at the
tracked site and at every site up to ``reach`` periods away on each axis (12 by default). The
tracked site must correlate best, by a margin: a position one or more periods off (a period
slip) puts other code bits or other line roles there and loses.

On the default set-up a 384 x 384 px patch holds 26 x 26 sites, about 8 code bits on each axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from holopose.optics.offaxis import FocusedSideband
from holopose.optics.setup import SetUp
from holopose.pattern.code import dot_present
from holopose.pattern.lattice import Lattice
from holopose.pattern.reading import _thumbnails

__all__ = ["PeriodCheck", "PeriodVerdict", "MIN_CORRELATION", "MIN_MARGIN", "REACH",
           "CONTRAST_Z_TOLERANCE_UM"]

#: Smallest correlation of the site contrasts with the layout at the tracked site.
MIN_CORRELATION = 0.5
#: Smallest margin of that correlation over the best other site. A site whose code bits in
#: the patch are the tracked site's (the patch holds about 8 bits an axis, the code is unique
#: over 12) ties with it: the check cannot tell them apart and says so. Other sites fall
#: behind by about 0.04 a differing code line; simulated frames correlate at 0.99 at the
#: right site.
MIN_MARGIN = 0.03
#: Sites tried on each axis, -REACH..REACH periods: jumps of up to 12 periods (108 um on the
#: default set-up) in one frame beyond the motion model's prediction are caught; a larger one
#: only by the tracker's periodic code re-read.
REACH = 12
#: Largest distance, um, between the Z a contrast image was focused at and the checked pose's
#: Z: the dots' contrast changes little within it (their depth of focus is several um on the
#: default set-up), so a contrast computed ahead from a predicted Z serves.
CONTRAST_Z_TOLERANCE_UM = 1.0


@dataclass(frozen=True)
class PeriodVerdict:
    """What the code bits say about a tracked position.

    Attributes:
        ok: the tracked site is the best by ``MIN_MARGIN`` with at least ``MIN_CORRELATION``.
        shift: (di, dj), the best site relative to the tracked one, periods (0, 0) when ok.
        correlation: the correlation at the tracked site (-1..1).
        margin: its lead over the best other site.
        sites: number of sites compared.
        reason: why not ok ("" when ok).
    """

    ok: bool
    shift: tuple[int, int]
    correlation: float
    margin: float
    sites: int
    reason: str = ""


class PeriodCheck:
    """Checks the period of tracked positions on frames of one shape (precomputed patch grid).

    Args:
        setup: the set-up.
        shape: (H, W) of the frames; default the set-up's.
        patch_px: side of the central patch, px (default half the frame's shorter side, at
            most 384 px: about 26 x 26 sites on the default set-up).
        reach: site offsets tried on each axis, -reach..reach periods.
        origin_px: (row, col) of the frames' top-left pixel in the set-up's full frame.
    """

    def __init__(self, setup: SetUp, shape: tuple[int, int] | None = None, *,
                 patch_px: int | None = None, reach: int = REACH,
                 origin_px: tuple[int, int] | None = None):
        h, w = (int(n) for n in (tuple(shape) if shape is not None else setup.shape))
        n = min(384, min(h, w) // 2) if patch_px is None else int(patch_px)
        n -= n % 2
        period_px = setup.pattern.period_um / setup.pixel_um
        if n < 12 * period_px or n > min(h, w):
            raise ValueError(f"patch_px must hold at least 12 periods ({12 * period_px:.0f} px) "
                             f"and fit in the {h} x {w} frame, got {n}")
        self.setup, self.shape, self.n, self.reach = setup, (h, w), n, int(reach)
        full_h, full_w = setup.shape
        o_r, o_c = origin_px if origin_px is not None else ((full_h - h) // 2,
                                                             (full_w - w) // 2)
        self.r0, self.c0 = h // 2 - n // 2, w // 2 - n // 2
        self.focus = FocusedSideband(setup, (n, n), crop="auto",
                                     origin_px=(o_r + self.r0, o_c + self.c0))
        self.scale = n / self.focus.out_shape[1]

    def contrast(self, img: torch.Tensor, z_um: float, tilt_cpp: Any) -> torch.Tensor:
        """The patch's dot contrast in focus at ``z_um`` (float32, the focused grid): what
        :meth:`check` samples. It needs no lattice, so a tracker can compute it from its
        predicted Z and tilt while the frame's lobes are measured.

        Args:
            img: the frame, float32 (H, W), checked.
            z_um: refocus distance, um.
            tilt_cpp: the object wave's offset from the carrier (2,), cycles/px of the frame.
        """
        n = self.n
        patch = img[self.r0:self.r0 + n, self.c0:self.c0 + n]
        field = self.focus.field(None, z_um, tilt_cpp=tuple(float(t) for t in tilt_cpp),
                                 block=self.focus._spectrum(patch.contiguous()))
        return _contrast(field.values)

    def check(self, img: torch.Tensor, *, x_um: float, y_um: float, z_um: float,
              g: tuple[np.ndarray, np.ndarray], tilt_cpp: np.ndarray,
              contrast: torch.Tensor | None = None) -> PeriodVerdict:
        """Check a tracked pose on its frame.

        Args:
            img: the frame, float32 (H, W), checked.
            x_um: the tracked pattern X of the centre pixel, um.
            y_um: the tracked pattern Y of the centre pixel, um.
            z_um: its refocus distance, um.
            g: the lattice vectors along pattern +x and +y, cycles/px of the frame.
            tilt_cpp: the object wave's offset from the carrier, cycles/px of the frame.
            contrast: :meth:`contrast` of this frame, already computed (at a Z within
                :data:`CONTRAST_Z_TOLERANCE_UM` of ``z_um``); None computes it here.
        """
        image = self.contrast(img, z_um, tilt_cpp) if contrast is None else contrast
        p = self.setup.pattern.period_um
        ic, jc = round(x_um / p), round(y_um / p)
        phases = (2 * math.pi * (x_um / p - ic), 2 * math.pi * (y_um / p - jc))
        gs = tuple(tuple(float(c) * self.scale for c in v) for v in g)
        lat = Lattice(True, gs, phases, dot_phase=True)
        (t, m_min, n_min), = _thumbnails(image, lat, [phases], [1])
        ok = np.isfinite(t)
        count = int(ok.sum())
        values = t[ok]
        if count < 50 or float(values.std()) == 0.0:
            return PeriodVerdict(False, (0, 0), math.nan, math.nan, count,
                                 f"period check: only {count} sites in the patch")
        v = np.where(ok, (t - values.mean()) / values.std(), 0.0)
        r = self.reach
        rows, cols = t.shape
        # The layout over the thumbnail's sites extended by the reach; every shift is a window
        # of it: one valid cross-correlation with the site mask and with the contrasts gives,
        # at [dj + r, di + r], the layout's mean and its covariance with the contrasts over
        # the sites of shift (di, dj).
        i = ic + m_min + np.arange(-r, cols + r)
        j = jc + n_min + np.arange(-r, rows + r)
        layout = dot_present(i[None, :], j[:, None], self.setup.pattern.code_bits)
        mean_e, cov = _valid_correlations(layout.astype(np.float64), ok.astype(np.float64), v)
        mean_e, cov = mean_e / count, cov / count
        var_e = mean_e - mean_e ** 2                                      # e is 0/1
        # Rounded: shifts whose windows hold the same layout score the same, to the bit.
        c = np.round(np.where(var_e > 1e-12, cov / np.sqrt(np.clip(var_e, 1e-12, None)), 0.0),
                     9)
        # Shifts in the order (di, dj), di first: the first of equal scores wins, as in a scan.
        c = c.T
        # The contrast image's sign is arbitrary (dark or bright dots): the strongest
        # correlation, of either sign, sets it.
        score = math.copysign(1.0, float(c.flat[int(np.argmax(np.abs(c)))])) * c
        k = int(np.argmax(score))
        best = (k // score.shape[1] - r, k % score.shape[1] - r)
        here = float(score[r, r])
        others = score.copy()
        others[r, r] = -np.inf
        margin = here - float(others.max())
        if best != (0, 0):
            return PeriodVerdict(False, best, here, margin, count,
                                 f"period slip: the code bits fit {best[0]:+d}, {best[1]:+d} "
                                 f"periods away better ({float(score.max()):.2f} against "
                                 f"{here:.2f})")
        if here < MIN_CORRELATION or margin < MIN_MARGIN:
            return PeriodVerdict(False, best, here, margin, int(values.size),
                                 f"period check unsure: correlation {here:.2f}, margin "
                                 f"{margin:.2f} (need {MIN_CORRELATION}, {MIN_MARGIN})")
        return PeriodVerdict(True, (0, 0), here, margin, count)


def _valid_correlations(image: np.ndarray, *kernels: np.ndarray) -> list[np.ndarray]:
    """``sum(image[a + r, b + c] * kernel[r, c])`` over the kernel, for every (a, b) where it
    fits inside ``image`` (valid cross-correlations, (H - h + 1, W - w + 1) each), through one
    FFT of the image."""
    h, w = kernels[0].shape
    shape = image.shape
    spec = np.fft.rfft2(image)
    out = []
    for k in kernels:
        full = np.fft.irfft2(spec * np.conj(np.fft.rfft2(k, shape)), shape)
        out.append(full[:shape[0] - h + 1, :shape[1] - w + 1])
    return out


def _contrast(values: torch.Tensor) -> torch.Tensor:
    """The dots' contrast in a small in-focus field, float32 (H, W), zero mean, sign arbitrary:
    the field over its mean, projected on the principal direction of its complex deviation (a
    patch is small enough for one mean; :func:`holopose.pattern.contrast.contrast_image` does
    the same with a local mean for whole frames)."""
    d = values / values.mean() - 1
    re, im = d.real.double(), d.imag.double()
    cov = torch.stack([torch.stack([(re * re).mean(), (re * im).mean()]),
                       torch.stack([(re * im).mean(), (im * im).mean()])])
    _, vecs = torch.linalg.eigh(cov)
    u = vecs[:, -1]
    return (re * u[0] + im * u[1]).float()
