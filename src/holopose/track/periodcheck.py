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

__all__ = ["PeriodCheck", "PeriodSurvey", "PeriodVerdict", "MIN_CORRELATION", "MIN_MARGIN",
           "REACH", "CONTRAST_Z_TOLERANCE_UM", "SURVEY_TOLERANCE_PERIODS"]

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
#: Largest distance, periods, on either axis between a surveyed pose and the tracked one it
#: decides on: the contrast samples then stay within 0.15 of a period of the dots' centres.
SURVEY_TOLERANCE_PERIODS = 0.15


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


@dataclass(frozen=True)
class PeriodSurvey:
    """The code bits around one pose (:meth:`PeriodCheck.survey`).

    Attributes:
        site: (i, j), the site of the surveyed pose.
        score: (2 reach + 1, 2 reach + 1), the sign-fixed correlation of the contrasts with
            the layout at site (i + di, j + dj), at [di + reach, dj + reach]; None when too
            few sites were in the patch (``reason`` says so).
        count: sites sampled.
        pose_um: the surveyed (x, y, z), um.
        contrast: the contrast image it sampled.
        reason: why there are no scores ("" when there are).
    """

    site: tuple[int, int]
    score: np.ndarray | None
    count: int
    pose_um: tuple[float, float, float]
    contrast: torch.Tensor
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

    def contrast(self, img: torch.Tensor, z_um: float, tilt_cpp: Any, *,
                 patch: bool = False) -> torch.Tensor:
        """The patch's dot contrast in focus at ``z_um`` (float32, the focused grid): what
        :meth:`check` samples. It needs no lattice, so a tracker can compute it from its
        predicted Z and tilt while the frame's lobes are measured.

        Args:
            img: the frame, float32 (H, W), checked; with ``patch``, its central patch
                (``n`` x ``n``, rows ``r0`` and columns ``c0`` on: what a
                :class:`holopose.track.survey_worker.SurveyWorker` hands its child).
            z_um: refocus distance, um.
            tilt_cpp: the object wave's offset from the carrier (2,), cycles/px of the frame.
        """
        n = self.n
        if patch:
            if tuple(img.shape) != (n, n):
                raise ValueError(f"a patch must be {n} x {n} px, got {tuple(img.shape)}")
        else:
            img = img[self.r0:self.r0 + n, self.c0:self.c0 + n]
        field = self.focus.field(None, z_um, tilt_cpp=tuple(float(t) for t in tilt_cpp),
                                 block=self.focus._spectrum(img.contiguous()))
        return _contrast(field.values)

    def survey(self, img: torch.Tensor, *, x_um: float, y_um: float, z_um: float,
               g: tuple[np.ndarray, np.ndarray], tilt_cpp: Any,
               contrast: torch.Tensor | None = None, patch: bool = False) -> PeriodSurvey:
        """The code bits around a pose: the heavy half of :meth:`check`, which
        :meth:`decide` completes. The contrast is sampled at the sites that the pose puts in
        the patch and correlated with the layout at the pose's site and at every site up to
        ``reach`` periods away.

        A tracker surveys the frame at its predicted pose, on a worker thread, while the
        lobes are measured; the verdict on the measured pose then costs nothing, as long as
        the two are within :data:`SURVEY_TOLERANCE_PERIODS` (the samples stay near the dots'
        centres) and :data:`CONTRAST_Z_TOLERANCE_UM`.

        Args:
            img: the frame, float32 (H, W), checked.
            x_um: the pattern X of the centre pixel, um.
            y_um: the pattern Y of the centre pixel, um.
            z_um: the refocus distance, um.
            g: the lattice vectors along pattern +x and +y, cycles/px of the frame.
            tilt_cpp: the object wave's offset from the carrier, cycles/px of the frame.
            contrast: :meth:`contrast` of this frame, already computed (at a Z within
                :data:`CONTRAST_Z_TOLERANCE_UM` of ``z_um``); None computes it here.
            patch: ``img`` is the frame's central patch only (as :meth:`contrast`).
        """
        image = (self.contrast(img, z_um, tilt_cpp, patch=patch) if contrast is None
                 else contrast)
        p = self.setup.pattern.period_um
        ic, jc = round(x_um / p), round(y_um / p)
        phases = (2 * math.pi * (x_um / p - ic), 2 * math.pi * (y_um / p - jc))
        gs = tuple(tuple(float(c) * self.scale for c in v) for v in g)
        lat = Lattice(True, gs, phases, dot_phase=True)
        (t, m_min, n_min), = _thumbnails(image, lat, [phases], [1])
        ok = np.isfinite(t)
        count = int(ok.sum())
        values = t[ok]
        pose = (float(x_um), float(y_um), float(z_um))
        if count < 50 or float(values.std()) == 0.0:
            return PeriodSurvey((ic, jc), None, count, pose, image,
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
        return PeriodSurvey((ic, jc), score, count, pose, image)

    def decide(self, survey: PeriodSurvey, *, x_um: float, y_um: float) -> PeriodVerdict:
        """The verdict on a tracked position from a :meth:`survey` of its frame, made at this
        position or near it (within a fraction of a period: the survey sampled the dots where
        its own pose put them; a position a whole number of periods away from the surveyed
        one, within ``reach``, is judged too)."""
        if survey.score is None:
            return PeriodVerdict(False, (0, 0), math.nan, math.nan, survey.count,
                                 survey.reason)
        p = self.setup.pattern.period_um
        r = self.reach
        # The site the position claims for the survey's central dot (the one nearest the
        # centre pixel at the surveyed pose): the pose's own site only if the two poses round
        # to the same one (not across a half period).
        di = round((x_um - survey.pose_um[0]) / p)
        dj = round((y_um - survey.pose_um[1]) / p)
        if max(abs(di), abs(dj)) > r:
            return PeriodVerdict(False, (0, 0), math.nan, math.nan, survey.count,
                                 f"period check: the tracked position is {di:+d}, {dj:+d} "
                                 f"periods from the surveyed one (reach {r})")
        score = survey.score
        k = int(np.argmax(score))
        best = (k // score.shape[1] - r - di, k % score.shape[1] - r - dj)
        here = float(score[di + r, dj + r])
        others = score.copy()
        others[di + r, dj + r] = -np.inf
        margin = here - float(others.max())
        if best != (0, 0):
            return PeriodVerdict(False, best, here, margin, survey.count,
                                 f"period slip: the code bits fit {best[0]:+d}, {best[1]:+d} "
                                 f"periods away better ({float(score.max()):.2f} against "
                                 f"{here:.2f})")
        if here < MIN_CORRELATION or margin < MIN_MARGIN:
            return PeriodVerdict(False, best, here, margin, survey.count,
                                 f"period check unsure: correlation {here:.2f}, margin "
                                 f"{margin:.2f} (need {MIN_CORRELATION}, {MIN_MARGIN})")
        return PeriodVerdict(True, (0, 0), here, margin, survey.count)

    def check(self, img: torch.Tensor, *, x_um: float, y_um: float, z_um: float,
              g: tuple[np.ndarray, np.ndarray], tilt_cpp: np.ndarray,
              contrast: torch.Tensor | None = None) -> PeriodVerdict:
        """Check a tracked pose on its frame (:meth:`survey` at the pose, then
        :meth:`decide`).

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
        return self.decide(self.survey(img, x_um=x_um, y_um=y_um, z_um=z_um, g=g,
                                       tilt_cpp=tilt_cpp, contrast=contrast),
                           x_um=x_um, y_um=y_um)


def _valid_correlations(image: np.ndarray, *kernels: np.ndarray) -> list[np.ndarray]:
    """``sum(image[a + r, b + c] * kernel[r, c])`` over the kernel, for every (a, b) where it
    fits inside ``image`` (valid cross-correlations, (H - h + 1, W - w + 1) each), through one
    FFT of the image."""
    h, w = kernels[0].shape
    shape = image.shape
    spec = np.fft.rfft2(image)
    ks = np.conj(np.fft.rfft2(np.stack(kernels), shape))
    full = np.fft.irfft2(spec[None] * ks, shape)
    return list(full[:, :shape[0] - h + 1, :shape[1] - w + 1])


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
