"""The decoder's fine part: the pattern's periodic frame (two fundamental lobes) in a contrast
image, their frequencies and phases from plane fits to demodulated basebands.

Part of :func:`holopose.pattern.decode.decode_pattern` (see its module for the method). The
lobes of a *raw hologram*, which also give Z, are :mod:`holopose.pattern.lobes`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

__all__ = ["Lattice", "measure_lattice", "log_parabola_offset", "COMBINED_LOBES"]


@dataclass(frozen=True)
class Lattice:
    """The pattern's periodic frame in an image: two fundamental lobes.

    ``g`` are the lobes' frequency vectors (cycles/px, (along columns, along rows)), ``phase``
    their phases at the centre pixel (W/2, H/2) (rad, in (-pi, pi]); the pair is right-handed
    (g1 x g2 > 0 with rows downwards), as pattern x and y are. Which lobe is pattern x, and its
    sign, is what the code reading tells (4 rotations). ``sigma_phase`` (rad) and
    ``sigma_angle`` (rad) are 1-sigma uncertainties from the plane fits' residuals.
    ``dot_phase`` says that the phases are those of the dot centres modulo 2 pi (as the lobes of
    the raw hologram give them), not modulo pi as a contrast image's lobes do. ``curvature``:
    for a view in perspective (``measure_lattice(..., projective=True)``), each lobe's phase
    has the quadratic terms (a du^2 + b du dv + c dv^2, rad, du, dv the pixel offsets from the
    centre pixel) given here, (a, b, c) per lobe, with their 1-sigma ``sigma_curvature``; None
    for an affine lattice.
    """

    found: bool
    g: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    phase: tuple[float, float] = (0.0, 0.0)
    strength: tuple[float, float] = (0.0, 0.0)
    fit_rms_rad: tuple[float, float] = (0.0, 0.0)
    reason: str = ""
    sigma_phase: tuple[float, float] = (float("nan"), float("nan"))
    sigma_angle: tuple[float, float] = (float("nan"), float("nan"))
    dot_phase: bool = False
    curvature: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    sigma_curvature: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    @property
    def period_px(self) -> float:
        """Mean apparent period of the two lobes, px."""
        return 0.5 * sum(1.0 / math.hypot(*g) for g in self.g) if self.found else float("nan")


def _hann(n: int) -> torch.Tensor:
    return torch.hann_window(n, periodic=True, dtype=torch.float32)


def log_parabola_offset(left: float, centre: float, right: float) -> float:
    """Sub-bin offset (bins, in [-0.5, 0.5]) of a spectral peak from the magnitudes of its bin
    and its two neighbours: the vertex of the parabola through their logarithms (exact for a
    Gaussian peak); 0 when the three do not make a peak."""
    a, b, c = (math.log(max(float(x), 1e-30)) for x in (left, centre, right))
    den = a - 2 * b + c
    return 0.0 if den >= 0 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def _parabolic(m: torch.Tensor, r: int, c: int) -> tuple[float, float]:
    """Sub-bin offset of a peak of |m| by parabolas through log magnitudes (rows wrap)."""
    h, w = m.shape

    def mag(rr: int, cc: int) -> float:
        return float(m[rr % h, cc].abs())

    dr = log_parabola_offset(mag(r - 1, c), mag(r, c), mag(r + 1, c))
    dc = 0.0
    if 0 < c < w - 1:
        dc = log_parabola_offset(mag(r, c - 1), mag(r, c), mag(r, c + 1))
    return dr, dc


def measure_lattice(image: torch.Tensor, *, min_period_px: float = 4.0,
                    max_period_px: float = 40.0, min_strength: float = 12.0,
                    refinements: int = 2, diagonals: bool = True,
                    max_tilt_rad: float = 0.0, projective: bool = False) -> Lattice:
    """The two fundamental lobes of a contrast image (see :func:`contrast_image`).

    Args:
        image: real zero-mean image (H, W).
        min_period_px, max_period_px: search band of the apparent period.
        min_strength: a lobe's peak must exceed this many times the median spectral magnitude of
            the band.
        refinements: refits of each lobe with the pass band re-centred on the last estimate.
        diagonals: also fit the combined lobes m g1 + n g2 (diagonals, second harmonics) and
            combine them with the fundamentals.
        max_tilt_rad: the out-of-plane tilt the lattice may show: the two lobes' lengths may
            then differ by up to 1 / cos(max_tilt) - 1 and their angle depart from 90 deg by
            up to max_tilt^2 / 2 (a tilt about an axis between the lattice axes), each plus
            the square lattice's tolerance (1 % and 0.5 deg). 0: a square lattice only.
        projective: also fit each fundamental lobe's phase with quadratic terms (a view in
            mild perspective, whose lattice frequency changes across the view); the
            combined lobes are then not used. Gives ``Lattice.curvature``.
    """
    h, w = image.shape
    win = _hann(h)[:, None] * _hann(w)[None, :]
    spec = torch.fft.rfft2(image * win)
    # Search only the low-frequency block that holds the band (rows wrap around).
    rmax = min(h // 2, int(math.ceil(h / min_period_px)) + 2)
    cmax = min(spec.shape[1], int(math.ceil(w / min_period_px)) + 3)
    row_idx = torch.cat([torch.arange(0, rmax), torch.arange(h - rmax, h)]) if 2 * rmax < h \
        else torch.arange(h)
    mag = spec[row_idx, :cmax].abs()
    fy = torch.fft.fftfreq(h)[row_idx].reshape(-1, 1)
    fx = torch.fft.rfftfreq(w)[:cmax].reshape(1, -1)
    rad = torch.sqrt(fx ** 2 + fy ** 2)
    band = (rad >= 1.0 / max_period_px) & (rad <= 1.0 / min_period_px)
    if not bool(band.any()):
        return Lattice(False, reason=f"the image ({h} x {w}) is too small for periods up to "
                                     f"{max_period_px:g} px")
    masked = torch.where(band, mag, torch.zeros_like(mag))
    noise = float(mag[band].median()) + 1e-30
    # The rfft2 half plane holds each lobe once, except on the fx = 0 column (+-fy twins).
    ang = torch.atan2(fy.expand_as(rad), fx.expand_as(rad))
    r1, c1 = divmod(int(torch.argmax(masked)), mag.shape[1])
    a1 = float(ang[r1, c1])
    # Lobe 2: the strongest peak away (> 30 deg, modulo 180 deg) from lobe 1's direction.
    d = torch.remainder(ang - a1 + math.pi / 2, math.pi) - math.pi / 2
    masked2 = torch.where(d.abs() > math.radians(30), masked, torch.zeros_like(masked))
    r2, c2 = divmod(int(torch.argmax(masked2)), mag.shape[1])
    r1, r2 = int(row_idx[r1]), int(row_idx[r2])
    (r1, c1), (r2, c2), switched = _fundamental_pair(spec, h, w, (r1, c1), (r2, c2))
    peaks = []
    for r, c in ((r1, c1), (r2, c2)):
        strength = float(spec[r, c].abs()) / noise
        dr, dc = _parabolic(spec, r, c)
        kr = (r if r <= h // 2 else r - h) + dr
        peaks.append((kr, c + dc, strength))
    strengths = (peaks[0][2], peaks[1][2])
    if min(strengths) < min_strength:
        return Lattice(False, strength=strengths,
                       reason=f"no periodic pattern: spectral lobes {strengths[0]:.1f}x and "
                              f"{strengths[1]:.1f}x the median (need {min_strength:g}x)")
    lobes = []
    for kr, kc, _ in peaks:
        # The pass band must be centred on the true lobe frequency for the code's gaps (real
        # dips of the baseband amplitude) to leave its phase alone: refine, then refit there.
        for _ in range(refinements):
            (g_col, g_row), *_ = _fit_lobe(spec, h, w, kr, kc)
            kr, kc = g_row * h, g_col * w
        lobes.append(_fit_lobe(spec, h, w, kr, kc, quadratic=projective))
    (g1, c1_, rms1, pow1, sp1, ss1, q1, sq1), (g2, c2_, rms2, pow2, sp2, ss2, q2, sq2) = lobes
    n1, n2 = math.hypot(*g1), math.hypot(*g2)
    cos12 = (g1[0] * g2[0] + g1[1] * g2[1]) / (n1 * n2)
    aspect_tol = 0.01 + (1 / math.cos(max_tilt_rad) - 1 if max_tilt_rad else 0.0)
    skew_tol = math.radians(0.5) + 0.5 * max_tilt_rad ** 2
    if abs(max(n1, n2) / min(n1, n2) - 1) > aspect_tol or abs(cos12) > math.sin(skew_tol):
        what = ("a square lattice" if not max_tilt_rad else
                f"a lattice a tilt of up to {max_tilt_rad:g} rad can give")
        return Lattice(False, strength=strengths,
                       reason=f"the two spectral lobes do not form {what} (periods "
                              f"{1 / n1:.2f} and {1 / n2:.2f} px, "
                              f"{math.degrees(math.acos(max(-1, min(1, cos12)))):.1f} deg apart)"
                              + ("" if max_tilt_rad else "; a tilted view needs max_tilt_rad"))
    if g1[0] * g2[1] - g1[1] * g2[0] < 0:
        g2, c2_, q2 = (-g2[0], -g2[1]), -c2_, tuple(-v for v in q2)
    if diagonals and not projective:
        g1, g2, c1_, c2_ = _with_combined_lobes(spec, h, w, (g1, c1_, pow1), (g2, c2_, pow2),
                                                math.hypot(*g1))
    # Uncertainties of the two fundamentals alone (conservative when diagonals are used).
    sigma_angle = tuple(ss / (2 * math.pi * math.hypot(*g)) for ss, g in ((ss1, g1), (ss2, g2)))
    return Lattice(True, (g1, g2), (_wrap(c1_), _wrap(c2_)), strengths, (rms1, rms2),
                   sigma_phase=(sp1, sp2), sigma_angle=sigma_angle,
                   curvature=(q1, q2) if projective else None,
                   sigma_curvature=(sq1, sq2) if projective else None)


def _wrap(p: float) -> float:
    return math.remainder(p, 2 * math.pi)


#: Combined lobes m g1 + n g2 fitted beside the fundamentals (see :func:`_with_combined_lobes`):
#: the diagonals, the second harmonics and their neighbours. On intensity images (seed-2 views
#: of benchmarks/xy_stress.py) the second harmonics halve the X/Y and alpha errors against the
#: diagonals alone; on complex fields they change nothing measurable. Third harmonics did not
#: help further.
COMBINED_LOBES: tuple[tuple[int, int], ...] = ((1, 1), (1, -1), (2, 0), (0, 2), (2, 1), (2, -1),
                                               (1, 2), (1, -2))


def _with_combined_lobes(spec: torch.Tensor, h: int, w: int, lobe1: tuple, lobe2: tuple,
                         band: float
                         ) -> tuple[tuple[float, float], tuple[float, float], float, float]:
    """Refine the two fundamentals with the combined lobes m g1 + n g2 (``COMBINED_LOBES``).

    They carry the same lattice at |m g1 + n g2| (a longer lever for the angle and the
    position): a least-squares over all lobes, weighted by their baseband power. A combined
    lobe's phase equals m c1 + n c2 up to a constant 0 or pi (the sign of the dot's transfer at
    that frequency, and the polarity), snapped; a lobe whose phase does not then agree to
    0.5 rad is left out, and so is one beyond the Nyquist limit.
    """
    (g1, c1, p1), (g2, c2, p2) = lobe1, lobe2
    g1a, g2a = np.array(g1), np.array(g2)
    rows, rhs_g, rhs_c, weights = [[1, 0], [0, 1]], [g1a, g2a], [0.0, 0.0], [p1, p2]
    for m, n in COMBINED_LOBES:
        gd = m * g1a + n * g2a
        flip = -1 if gd[0] < 0 else 1        # the rfft half plane holds -gd then
        kc, kr = flip * gd[0] * w, flip * gd[1] * h
        if kc >= spec.shape[1] - 2 or abs(kr) >= h / 2 - 2:
            continue
        fit = _fit_lobe(spec, h, w, kr, kc, band_cpp=band)
        g, phase, power = fit.g, fit.phase, fit.power
        g, phase = flip * np.array(g), flip * phase
        r = _wrap(phase - m * c1 - n * c2)
        r = _wrap(r - math.pi) if abs(r) > math.pi / 2 else r
        if abs(r) > 0.5:
            continue
        rows.append([m, n])
        rhs_g.append(g)
        rhs_c.append(r)
        weights.append(power)
    if len(weights) == 2:
        return g1, g2, c1, c2
    # Weights by baseband power: weighting by the fits' own sigmas was tried and did worse
    # (seed-2 views: 1.3x the alpha error on fields).
    a = np.array(rows, dtype=float)
    sw = np.sqrt(np.array(weights) / max(weights))[:, None]
    sol_g = np.linalg.lstsq(a * sw, np.array(rhs_g) * sw, rcond=None)[0]
    sol_c = np.linalg.lstsq(a * sw, np.array(rhs_c)[:, None] * sw, rcond=None)[0].ravel()
    return (tuple(float(v) for v in sol_g[0]), tuple(float(v) for v in sol_g[1]),
            c1 + float(sol_c[0]), c2 + float(sol_c[1]))


class _LobeFit(NamedTuple):
    g: tuple[float, float]       # (along columns, along rows), cycles/px
    phase: float                 # at the centre pixel, rad
    rms: float                   # weighted residual of the plane, rad
    power: float                 # mean baseband power (weights lobes against each other)
    sigma_phase: float           # 1-sigma uncertainty of the centre phase, rad
    sigma_slope: float           # 1-sigma uncertainty of the phase slope, rad/px
    quad: tuple[float, float, float] = (0.0, 0.0, 0.0)   # du^2, du dv, dv^2 terms, rad/px^2
    sigma_quad: tuple[float, float, float] = (0.0, 0.0, 0.0)   # their 1-sigma, rad/px^2


def _local_peak(spec: torch.Tensor, h: int, kr: float, kc: float, radius: int = 2,
                context: int = 8) -> tuple[int, int, float, float]:
    """Strongest bin within +-radius of the (signed-row, any-sign column) position (kr, kc),
    folded into the rfft half plane, and the median magnitude within +-context around it:
    (row index, column, magnitude, median)."""
    if kc < 0:
        kr, kc = -kr, -kc
    offsets = torch.arange(-context, context + 1)
    dr, dc = torch.meshgrid(offsets, offsets, indexing="ij")
    r, c = int(round(kr)) + dr.flatten(), int(round(kc)) + dc.flatten()
    flip = c < 0                         # the rfft half plane holds the mirrored bin
    r, c = torch.where(flip, -r, r), torch.where(flip, -c, c)
    ok = c < spec.shape[1]
    near = ((dr.flatten().abs() <= radius) & (dc.flatten().abs() <= radius))[ok]
    r, c = r[ok] % h, c[ok]
    m = spec[r, c].abs()
    if not bool(near.any()):
        return 0, 0, -1.0, float(np.median(m.numpy())) if len(m) else 0.0
    # the first maximum in row-major (dr, dc) order, as a scan would find it
    k = int(torch.argmax(torch.where(near, m, torch.full_like(m, -1.0))))
    return int(r[k]), int(c[k]), float(m[k]), float(np.median(m.numpy()))


def _fundamental_pair(spec: torch.Tensor, h: int, w: int, p1: tuple[int, int],
                      p2: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int], int]:
    """Make sure the two lobes are the lattice's fundamentals, not a harmonic pair.

    Defocus (rings) or a transfer-function zero can make the second harmonics (2 g) or the
    diagonal lobes (g1 +- g2) stronger than the fundamentals. Both pairs leave a clear lobe at
    half of them -- g, or (d1 +- d2) / 2 -- where a true fundamental pair has none (the code's
    structure puts energy only at multiples of g / 3). Returns the pair and how many times it
    was replaced.
    """
    def signed(p: tuple[int, int]) -> np.ndarray:
        r, c = p
        return np.array([r if r <= h // 2 else r - h, c], dtype=float)

    switched = 0
    for _ in range(3):
        a, b = signed(p1), signed(p2)
        ref = min(float(spec[p1].abs()), float(spec[p2].abs()))
        halves = [(a / 2, b / 2), ((a + b) / 2, (a - b) / 2)]
        for u, v in halves:
            pu, pv = _local_peak(spec, h, *u), _local_peak(spec, h, *v)
            # A lattice lobe is sharp: far above its neighbourhood, unlike the broadband
            # low-frequency content of the code itself.
            sharp = min(pu[2] / (pu[3] + 1e-30), pv[2] / (pv[3] + 1e-30))
            if min(pu[2], pv[2]) > 0.35 * ref and sharp > 40 \
                    and min(np.hypot(*u), np.hypot(*v)) >= 3:
                p1, p2 = (pu[0], pu[1]), (pv[0], pv[1])
                switched += 1
                break
        else:
            break
    return p1, p2, switched


def _fit_lobe(spec: torch.Tensor, h: int, w: int, kr: float, kc: float,
              band_cpp: float | None = None, quadratic: bool = False) -> _LobeFit:
    """Demodulate one lobe (spectrum crop -> decimated baseband) and fit its phase plane.

    ``band_cpp`` sets the pass band (default: the lobe's own frequency; the fundamental's for
    a diagonal lobe, whose neighbours are as close). ``quadratic`` adds the terms du^2, du dv,
    dv^2 to the plane (a lattice in perspective).
    Returns the fit with its uncertainties (see :class:`_LobeFit`).

    In NumPy: the crop is a few thousand samples, where torch's per-operation overhead would
    cost more than the arithmetic (``spec.numpy()`` shares the tensor's memory).
    """
    spec_np = spec.numpy() if isinstance(spec, torch.Tensor) else spec
    f = math.hypot(kr / h, kc / w) if band_cpp is None else band_cpp
    # Pass band: Gaussian of sigma f/12 (the code's side lobes sit f/3 away), crop of +-f/3.
    half_r = max(2, int(math.ceil(h * f / 3)))
    half_c = max(2, int(math.ceil(w * f / 3)))
    r0, c0 = int(round(kr)), int(round(kc))
    rows_signed = np.arange(r0 - half_r, r0 + half_r)
    cols_signed = np.arange(c0 - half_c, c0 + half_c)
    # Negative rfft columns are the conjugates of mirrored bins.
    sub = np.zeros((2 * half_r, 2 * half_c), dtype=np.complex128)
    pos = (cols_signed >= 0) & (cols_signed < spec_np.shape[1])
    sub[:, pos] = spec_np[np.ix_(rows_signed % h, cols_signed[pos])]
    neg = cols_signed < 0
    if neg.any():
        sub[:, neg] = spec_np[np.ix_((-rows_signed) % h, -cols_signed[neg])].conj()
    dr = (np.arange(-half_r, half_r, dtype=np.float64) + r0 - kr) / h
    dc = (np.arange(-half_c, half_c, dtype=np.float64) + c0 - kc) / w
    sigma = f / 12
    sub *= np.exp(-(dr[:, None] ** 2 + dc[None, :] ** 2) / (2 * sigma ** 2))
    # Baseband at the integer bin (r0, c0): ifft of the crop, rolled so that the crop centre is
    # frequency 0; sample (a, b) of it sits at full-frame pixel (a h / M, b w / N).
    base = np.fft.ifft2(np.fft.ifftshift(sub))
    mr, mc = base.shape
    yy = (np.arange(mr, dtype=np.float64) * h / mr)[:, None]
    xx = (np.arange(mc, dtype=np.float64) * w / mc)[None, :]
    # Remove the refined residual frequency, then the phase left is nearly flat.
    z = base * np.exp(-2j * math.pi * ((kr - r0) / h * yy + (kc - c0) / w * xx))
    wgt = np.abs(z) ** 2
    power = float(wgt.mean())
    # What is left of the lobe's frequency, from the mean phase step between neighbouring
    # samples (robust to wraps and to pattern split into disconnected parts, which no
    # unwrapping can join): remove it, then the phase left is small everywhere.
    step_c = float(np.angle((z[:, 1:] * z[:, :-1].conj()).sum())) / (w / mc)
    step_r = float(np.angle((z[1:, :] * z[:-1, :].conj()).sum())) / (h / mr)
    z = z * np.exp(-1j * (step_c * xx + step_r * yy))
    kc, kr = kc + step_c * w / (2 * math.pi), kr + step_r * h / (2 * math.pi)
    wgt = np.abs(z) ** 2
    wgt = wgt / wgt.max()
    ref = z.flat[int(np.argmax(wgt))]
    phi = np.angle(z * (ref.conjugate() / abs(ref)))
    sel = wgt > 1e-3
    du = np.broadcast_to(xx - w // 2, (mr, mc))[sel]
    dv = np.broadcast_to(yy - h // 2, (mr, mc))[sel]
    columns = [du, dv, np.ones_like(du)]
    if quadratic:
        # scaled to the view's half size, for a well-conditioned fit
        su, sv = du / (w / 2), dv / (h / 2)
        columns += [su * su, su * sv, sv * sv]
    a_mat = np.stack(columns, 1)
    sw = np.sqrt(wgt[sel])
    aw = a_mat * sw[:, None]
    # Weighted least squares by the normal equations, whose inverse is also the covariance.
    normal_inv = np.linalg.inv(aw.T @ aw)
    phi_sel = phi[sel]
    start = np.zeros(a_mat.shape[1])
    if quadratic:
        # A curved phase wraps towards the view's edges: fit the central half first, take that
        # model out (its extrapolation is good to well under pi), then fit all of it.
        inner = (np.abs(du) < w / 4) & (np.abs(dv) < h / 4)
        if inner.sum() > 4 * a_mat.shape[1]:
            ai = aw[inner]
            start = np.linalg.solve(ai.T @ ai, ai.T @ (phi_sel[inner] * sw[inner]))
            phi_sel = np.angle(np.exp(1j * (phi_sel - a_mat @ start)))
    sol = start + normal_inv @ (aw.T @ (phi_sel * sw))
    res = (phi_sel + a_mat @ start - a_mat @ sol) * sw
    rms = float(math.sqrt(float((res ** 2).sum()) / float(wgt[sel].sum())))
    # Covariance of (a, b, c): residual variance x (A^T W A)^-1, inflated by the
    # oversampling of the decimated baseband (its samples are correlated over the inverse
    # width of the Gaussian pass band).
    s2 = float((res ** 2).sum()) / max(1, int(sel.sum()) - a_mat.shape[1])
    oversampling = (mr * mc) / (4 * math.pi * (sigma * h) * (sigma * w))
    cov = s2 * max(1.0, oversampling) * normal_inv
    a, b, c = (float(v) for v in sol[:3])
    quad = sigma_quad = (0.0, 0.0, 0.0)
    if quadratic:
        scales = ((w / 2) ** 2, (w / 2) * (h / 2), (h / 2) ** 2)
        quad = tuple(float(sol[3 + k]) / scales[k] for k in range(3))
        sigma_quad = tuple(math.sqrt(float(cov[3 + k, 3 + k])) / scales[k] for k in range(3))
    g_col = kc / w + a / (2 * math.pi)
    g_row = kr / h + b / (2 * math.pi)
    # Phase at the centre pixel: the carrier's (kr, kc) part plus the fitted offset.
    phase = c + float(np.angle(ref)) + 2 * math.pi * (kc / w * (w // 2) + kr / h * (h // 2))
    return _LobeFit((g_col, g_row), phase, rms, power, math.sqrt(float(cov[2, 2])),
                    math.sqrt(0.5 * float(cov[0, 0] + cov[1, 1])), quad, sigma_quad)
