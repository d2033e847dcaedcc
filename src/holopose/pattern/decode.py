"""XY/alpha decoding of the megarena pattern: a fine spectral-phase part and an absolute part.

Implemented from the description in reference/FACTS-megarena.md (section 3), with these
departures, each measured in the README (``benchmarks/xy_accuracy.py``):

- **Contrast image.** A complex field is divided by its local mean (which removes the
  illumination envelope and the tilt/piston phase), and projected on the principal direction of
  its complex deviation: the linear combination of amplitude and phase in which the dots have the
  most contrast. A real image is divided by its local mean. The dot polarity (bright or dark
  dots) is not assumed: both are tried and the one whose 3 x 3 residue cell fits is kept.
- **Fine part.** The two fundamental lobes are demodulated by cropping a small block of the
  spectrum (a Gaussian pass band centred on the refined lobe frequency, narrower than the 1/3P
  spacing of the code's side lobes) and transforming it back: a decimated complex baseband whose
  phase is smooth. A plane fitted to it by least squares weighted by the squared baseband
  amplitude -- over the whole Hann-windowed view rather than its central half -- gives the lobe's
  frequency and its phase at the centre pixel. The angle averages both lobes.
- **Thumbnail.** Per-site contrast sampled at the lattice positions given by the fitted planes
  (dot centre minus the mean of the eight half-period neighbours), not by pixel binning.
- **Knowing when it does not know.** Soft bits (-1..1, by a local adaptive threshold between the
  site's neighbouring present dots and reference holes), a correlation margin between the best and
  the second-best code position in units of confidently read bits, a margin on the residue-cell
  fit, and refusals (``decoded=False`` with a reason) when any of them is too thin.
"""
from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from holopose.pattern.code import code_stream, sites_per_axis, LFSR_TAPS

__all__ = ["Lattice", "PatternPose", "measure_lattice", "decode_pattern", "contrast_image",
           "lattice_tilt", "log_parabola_offset", "min_view_periods"]

#: Expected dot presence by (row residue, column residue) mod 3, with 1/2 for a coding residue
#: (a code bit of unknown value).
_CELL_TEMPLATE = np.array([[0.0, 0.5, 1.0],
                           [0.5, 0.25, 0.5],
                           [1.0, 0.5, 1.0]])


@dataclass(frozen=True)
class Lattice:
    """The pattern's periodic frame in an image: two fundamental lobes.

    ``g`` are the lobes' frequency vectors (cycles/px, (along columns, along rows)), ``phase``
    their phases at the centre pixel (W/2, H/2) (rad, in (-pi, pi]); the pair is right-handed
    (g1 x g2 > 0 with rows downwards), as pattern x and y are. Which lobe is pattern x, and its
    sign, is what the code reading tells (4 rotations). ``sigma_phase`` (rad) and
    ``sigma_angle`` (rad) are 1-sigma uncertainties from the plane fits' residuals.
    ``dot_phase`` says that the phases are those of the dot centres modulo 2 pi (as the lobes of
    the raw hologram give them), not modulo pi as a contrast image's lobes do.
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

    @property
    def period_px(self) -> float:
        """Mean apparent period of the two lobes, px."""
        return 0.5 * sum(1.0 / math.hypot(*g) for g in self.g) if self.found else float("nan")


@dataclass(frozen=True)
class PatternPose:
    """The decoded in-plane pose (DESIGN.md section 2) and how much to trust it.

    Attributes:
        x_um, y_um: pattern-frame coordinates of the image centre pixel (W/2, H/2), um (NaN
            unless decoded).
        alpha_rad: angle from the image +x (column) axis to the pattern +x axis, positive towards
            image +y, in (-pi, pi] (NaN unless decoded).
        pixel_um: object-space pixel size measured from the apparent period, um (NaN if no
            lattice was found).
        decoded: True only when the absolute position was read with enough bits and margins.
        bits_read: code bits read with confidence, the smaller of the two axes.
        margin: correlation margin between the best and second-best code positions, in
            confidently read bits, the smaller of the two axes (0 when not reached).
        reason: why ``decoded`` is False ("" when decoded).
        period_px: apparent period, px.
        fine_um: the sub-period position (x, y) within a period, um, in [-P/2, P/2) -- known
            whenever the lattice is (and the orientation), useful for tracking.
        index: absolute site indices (i, j) of the site nearest the centre (None unless decoded).
        sigma_um: 1-sigma uncertainty of (x, y) from the phase fits' residuals, um.
        sigma_alpha_rad: 1-sigma uncertainty of alpha, rad.
        details: per-axis bits, margins, polarity, lattice and timings.
    """

    x_um: float
    y_um: float
    alpha_rad: float
    pixel_um: float
    decoded: bool
    bits_read: int
    margin: float
    reason: str
    period_px: float = float("nan")
    fine_um: tuple[float, float] = (float("nan"), float("nan"))
    index: tuple[int, int] | None = None
    sigma_um: tuple[float, float] = (float("nan"), float("nan"))
    sigma_alpha_rad: float = float("nan")
    details: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["fine_um"] = list(self.fine_um)
        d["sigma_um"] = list(self.sigma_um)
        d["index"] = list(self.index) if self.index is not None else None
        return d

    def to_vernier(self) -> tuple[float, float, float]:
        """(x, y, alpha) in the Vernier library's convention: its x and y are minus ours (it
        reports the pattern origin in the camera frame's rotated axes, Rot(alpha)(x, y), and
        the image centre sits at pattern point (-x, -y)); alpha is the same."""
        return (-self.x_um, -self.y_um, self.alpha_rad)

    @staticmethod
    def from_vernier(x: float, y: float, alpha: float) -> tuple[float, float, float]:
        """Vernier (x, y, alpha) -> our (x_um, y_um, alpha_rad)."""
        return (-x, -y, alpha)


# --------------------------------------------------------------------------- contrast image
def _block_mean(x: torch.Tensor, block: int) -> torch.Tensor:
    """Local mean by block averaging and bilinear upsampling (cheap low-pass)."""
    h, w = x.shape
    bh, bw = max(1, h // block), max(1, w // block)
    trimmed = x[: bh * block, : bw * block] if h >= block and w >= block else x
    if h >= block and w >= block:
        small = trimmed.reshape(bh, block, bw, block).mean(dim=(1, 3))
    else:
        small = x.mean().reshape(1, 1)
    if small.is_complex():
        parts = torch.stack([small.real, small.imag])[None]
        up = torch.nn.functional.interpolate(parts, size=(h, w), mode="bilinear",
                                             align_corners=False)[0]
        return torch.complex(up[0], up[1])
    return torch.nn.functional.interpolate(small[None, None], size=(h, w), mode="bilinear",
                                           align_corners=False)[0, 0]


def contrast_image(image_or_field: Any) -> tuple[torch.Tensor, dict[str, Any]]:
    """The real image in which the dots have contrast, zero-mean, float32 (H, W).

    A real image is divided by its local mean. A complex field is divided by its local mean
    (removing the envelope and the background phase), then projected on the principal direction
    of its complex deviation. Polarity is arbitrary (resolved by the decoder).

    Returns:
        (image, info) where info holds "kind" ("real"/"complex"), "saturated" (fraction of pixels
        at the maximum, real integer input only) and, for fields, "direction_rad".
    """
    info: dict[str, Any] = {}
    x = image_or_field
    if isinstance(x, np.ndarray):
        if x.dtype.kind in "ui":
            info["saturated"] = float(np.mean(x == np.iinfo(x.dtype).max)) if x.size else 0.0
        if x.dtype.kind not in "uifc":
            raise TypeError(f"image_or_field must hold real or complex numbers, got dtype "
                            f"{x.dtype}")
        x = np.ascontiguousarray(x)
        x = torch.from_numpy(x if x.flags.writeable else x.copy())
    elif hasattr(x, "values") and hasattr(x, "pixel_um"):  # an optics.Field
        x = x.values
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"image_or_field must be a numpy array, a torch tensor or a Field, got "
                        f"{type(image_or_field).__name__}")
    x = x.detach().cpu()
    if x.ndim != 2:
        raise ValueError(f"image_or_field must be 2-D (H, W), got shape {tuple(x.shape)}")
    if x.dtype == torch.bool:
        raise TypeError("image_or_field must be real or complex numbers, got bool")
    if x.is_complex():
        finite = torch.isfinite(torch.view_as_real(x))
    elif x.is_floating_point():
        finite = torch.isfinite(x)
    else:
        finite = torch.ones((), dtype=torch.bool)
    if not bool(finite.all()):
        raise ValueError(f"image_or_field contains {int((~finite).sum())} NaN or infinite "
                         "value(s)")
    block = 32 if min(x.shape) >= 256 else 16
    if x.is_complex():
        info["kind"] = "complex"
        # Real arithmetic throughout: complex64 division and reductions are several times
        # slower on the CPU, and only the projection is needed.
        parts = torch.view_as_real(x.to(torch.complex64)).permute(2, 0, 1).contiguous()
        ur, ui = parts[0], parts[1]
        mr, mi = _block_mean(ur, block), _block_mean(ui, block)
        power = mr * mr + mi * mi
        top = float(power.max())
        if top == 0.0:
            raise ValueError("image_or_field is zero everywhere: nothing to decode")
        keep = power > 1e-24 * top
        mr = torch.where(keep, mr, torch.full_like(mr, math.sqrt(top)))
        mi = torch.where(keep, mi, torch.zeros_like(mi))
        inv = 1.0 / (mr * mr + mi * mi)
        nr = (ur * mr + ui * mi) * inv
        ni = (ui * mr - ur * mi) * inv
        nr = nr - nr.mean()
        ni = ni - ni.mean()
        step = max(1, nr.numel() // 65536)
        sr, si = nr.flatten()[::step], ni.flatten()[::step]
        cov = torch.tensor([[float((sr * sr).mean()), float((sr * si).mean())],
                            [float((sr * si).mean()), float((si * si).mean())]])
        evals, evecs = torch.linalg.eigh(cov)
        cr, ci = float(evecs[0, 1]), float(evecs[1, 1])
        info["direction_rad"] = math.atan2(ci, cr)
        out = cr * nr + ci * ni
    else:
        info["kind"] = "real"
        # No envelope normalisation is needed: a slowly varying gain multiplies the lobes'
        # basebands by a real factor (phases unchanged) and the bit thresholds are local.
        r = x.to(torch.float32)
        lo, hi = float(r.min()), float(r.max())
        if hi == lo:
            raise ValueError("image_or_field is constant: nothing to decode")
        info.setdefault("saturated", float((r == hi).float().mean()))
        out = r - r.mean()
    return out.float().contiguous(), info


# --------------------------------------------------------------------------- fine part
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


def min_view_periods(code_bits: int) -> int:
    """Pattern periods the shorter side of a view must span for the code to be read: 3(N+1)
    (N + 1 bits of 3 sites each on each axis)."""
    return 3 * (code_bits + 1)


def measure_lattice(image: torch.Tensor, *, min_period_px: float = 4.0,
                    max_period_px: float = 40.0, min_strength: float = 12.0,
                    refinements: int = 2, diagonals: bool = True,
                    max_tilt_rad: float = 0.0) -> Lattice:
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
        lobes.append(_fit_lobe(spec, h, w, kr, kc))
    (g1, c1_, rms1, pow1, sp1, ss1), (g2, c2_, rms2, pow2, sp2, ss2) = lobes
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
        g2, c2_ = (-g2[0], -g2[1]), -c2_
    if diagonals:
        g1, g2, c1_, c2_ = _with_combined_lobes(spec, h, w, (g1, c1_, pow1), (g2, c2_, pow2),
                                                math.hypot(*g1))
    # Uncertainties of the two fundamentals alone (conservative when diagonals are used).
    sigma_angle = tuple(ss / (2 * math.pi * math.hypot(*g)) for ss, g in ((ss1, g1), (ss2, g2)))
    return Lattice(True, (g1, g2), (_wrap(c1_), _wrap(c2_)), strengths, (rms1, rms2),
                   sigma_phase=(sp1, sp2), sigma_angle=sigma_angle)


def lattice_tilt(gx: Any, gy: Any) -> dict[str, float]:
    """The out-of-plane tilt that an affine lattice shows, up to its mirror.

    ``gx``, ``gy``: the lattice frequency vectors of pattern x and y (cycles/px, (along
    columns, along rows)). For a target surface z = x tan(beta) + y tan(gamma) seen
    orthographically, a camera displacement d spans |d|^2 + (t . d)^2 on the target,
    t = (tan beta, tan gamma); the lattice gives that metric up to the pixel's scale,
    G^T G = s^2 (I + t t^T) with G = [gx; gy]. Its eigenvalues give |t|^2 = l2 / l1 - 1, its
    second eigenvector t's direction, but not t's sign: (beta, gamma) and (-beta, -gamma) give
    the same image (the mirror ambiguity of an orthographic view; a hologram's phase ramp
    resolves it).

    Returns tilt_rad (atan |t|), beta_rad and gamma_rad (for the sign with beta >= 0) and
    aspect (sqrt(l2 / l1)).
    """
    g = np.array([gx, gy], dtype=np.float64)
    lam, vec = np.linalg.eigh(g.T @ g)
    ratio = max(float(lam[1] / lam[0]), 1.0)
    t = math.sqrt(ratio - 1.0) * vec[:, 1]
    if t[0] < 0 or (t[0] == 0 and t[1] < 0):
        t = -t
    return {"tilt_rad": math.atan(math.hypot(*t)), "beta_rad": math.atan(t[0]),
            "gamma_rad": math.atan(t[1]), "aspect": math.sqrt(ratio)}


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


def _local_peak(spec: torch.Tensor, h: int, kr: float, kc: float, radius: int = 2,
                context: int = 8) -> tuple[int, int, float, float]:
    """Strongest bin within +-radius of the (signed-row, any-sign column) position (kr, kc),
    folded into the rfft half plane, and the median magnitude within +-context around it:
    (row index, column, magnitude, median)."""
    if kc < 0:
        kr, kc = -kr, -kc
    best = (0, 0, -1.0)
    around = []
    for dr in range(-context, context + 1):
        for dc in range(-context, context + 1):
            r, c = int(round(kr)) + dr, int(round(kc)) + dc
            if c < 0:
                r, c = -r, -c
            if c >= spec.shape[1]:
                continue
            m = float(spec[r % h, c].abs())
            around.append(m)
            if abs(dr) <= radius and abs(dc) <= radius and m > best[2]:
                best = (r % h, c, m)
    return best + (float(np.median(around)),)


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
              band_cpp: float | None = None) -> _LobeFit:
    """Demodulate one lobe (spectrum crop -> decimated baseband) and fit its phase plane.

    ``band_cpp`` sets the pass band (default: the lobe's own frequency; the fundamental's for
    a diagonal lobe, whose neighbours are as close).
    Returns the fit with its uncertainties (see :class:`_LobeFit`).
    """
    f = math.hypot(kr / h, kc / w) if band_cpp is None else band_cpp
    # Pass band: Gaussian of sigma f/12 (the code's side lobes sit f/3 away), crop of +-f/3.
    half_r = max(2, int(math.ceil(h * f / 3)))
    half_c = max(2, int(math.ceil(w * f / 3)))
    r0, c0 = int(round(kr)), int(round(kc))
    rows = torch.arange(r0 - half_r, r0 + half_r) % h
    cols_signed = torch.arange(c0 - half_c, c0 + half_c)
    # Negative rfft columns are the conjugates of mirrored bins.
    sub = torch.zeros(2 * half_r, 2 * half_c, dtype=spec.dtype)
    pos = (cols_signed >= 0) & (cols_signed < spec.shape[1])
    sub[:, pos] = spec[rows][:, cols_signed[pos]]
    neg = cols_signed < 0
    if bool(neg.any()):
        mrows = (-torch.arange(r0 - half_r, r0 + half_r)) % h
        sub[:, neg] = spec[mrows][:, (-cols_signed[neg])].conj()
    dr = (torch.arange(-half_r, half_r, dtype=torch.float64) + r0 - kr) / h
    dc = (torch.arange(-half_c, half_c, dtype=torch.float64) + c0 - kc) / w
    sigma = f / 12
    gauss = torch.exp(-(dr[:, None] ** 2 + dc[None, :] ** 2) / (2 * sigma ** 2))
    sub = sub * gauss.to(sub.dtype)
    # Baseband at the integer bin (r0, c0): ifft of the crop, rolled so that the crop centre is
    # frequency 0; sample (a, b) of it sits at full-frame pixel (a h / M, b w / N).
    base = torch.fft.ifft2(torch.fft.ifftshift(sub))
    mr, mc = base.shape
    yy = (torch.arange(mr, dtype=torch.float64) * h / mr)[:, None]
    xx = (torch.arange(mc, dtype=torch.float64) * w / mc)[None, :]
    # Remove the refined residual frequency, then the phase left is nearly flat.
    resid = torch.polar(torch.ones(1, dtype=torch.float64),
                        -2 * math.pi * ((kr - r0) / h * yy + (kc - c0) / w * xx))
    z = base.to(torch.complex128) * resid
    wgt = z.abs() ** 2
    power = float(wgt.mean())
    wgt = wgt / wgt.max()
    # What is left of the lobe's frequency, from the mean phase step between neighbouring
    # samples (robust to wraps and to pattern split into disconnected parts, which no
    # unwrapping can join): remove it, then the phase left is small everywhere.
    step_c = float(torch.angle((z[:, 1:] * z[:, :-1].conj()).sum())) / (w / mc)
    step_r = float(torch.angle((z[1:, :] * z[:-1, :].conj()).sum())) / (h / mr)
    z = z * torch.polar(torch.ones(1, dtype=torch.float64), -(step_c * xx + step_r * yy))
    kc, kr = kc + step_c * w / (2 * math.pi), kr + step_r * h / (2 * math.pi)
    wgt = z.abs() ** 2
    wgt = wgt / wgt.max()
    ref = z.flatten()[int(torch.argmax(wgt))]
    phi = torch.angle(z * ref.conj() / ref.abs())
    du = (xx - w // 2).expand(mr, mc)
    dv = (yy - h // 2).expand(mr, mc)
    sel = wgt > 1e-3
    a_mat = torch.stack([du[sel], dv[sel], torch.ones_like(du[sel])], 1)
    sw = wgt[sel].sqrt()[:, None]
    sol = torch.linalg.lstsq(a_mat * sw, (phi[sel] * sw.flatten())[:, None]).solution.flatten()
    res = (phi[sel] - a_mat @ sol) * sw.flatten()
    rms = float(torch.sqrt((res ** 2).sum() / (wgt[sel].sum())))
    # Covariance of (a, b, c): residual variance x (A^T W A)^-1, inflated by the
    # oversampling of the decimated baseband (its samples are correlated over the inverse
    # width of the Gaussian pass band).
    aw = a_mat * sw
    s2 = float((res ** 2).sum()) / max(1, int(sel.sum()) - 3)
    oversampling = (mr * mc) / (4 * math.pi * (sigma * h) * (sigma * w))
    cov = s2 * max(1.0, oversampling) * torch.linalg.inv(aw.T @ aw)
    a, b, c = (float(v) for v in sol)
    g_col = kc / w + a / (2 * math.pi)
    g_row = kr / h + b / (2 * math.pi)
    # Phase at the centre pixel: the carrier's (kr, kc) part plus the fitted offset.
    phase = c + float(torch.angle(ref)) + 2 * math.pi * (kc / w * (w // 2) + kr / h * (h // 2))
    return _LobeFit((g_col, g_row), phase, rms, power, math.sqrt(float(cov[2, 2])),
                    math.sqrt(0.5 * float(cov[0, 0] + cov[1, 1])))


# --------------------------------------------------------------------------- thumbnail
_DOT_OFFSETS = [(0.0, 0.0), (-0.125, 0.0), (0.125, 0.0), (0.0, -0.125), (0.0, 0.125)]
_RING_OFFSETS = [(a, b) for a in (-0.5, 0.0, 0.5) for b in (-0.5, 0.0, 0.5) if (a, b) != (0, 0)]


def _thumbnails(image: torch.Tensor, lat: Lattice, phase_sets: list[tuple[float, float]],
                signs: list[int]) -> list[tuple[np.ndarray, int, int]]:
    """Per-site contrast thumbnails, one per (phases, sign) hypothesis, sampled in one pass.

    T[n, m] = sign * (mean of the dot-centre samples - mean of the eight half-period
    neighbours) for the site (m, n) relative to the centre site (lattice coordinates from the
    fitted phase planes); NaN where a site's samples leave the image. Returns, per hypothesis,
    (T, m_min, n_min) with site (m, n) at T[n - n_min, m - m_min].
    """
    h, w = image.shape
    mat = np.array(lat.g, dtype=np.float64)          # rows: g1, g2 (cycles per px)
    inv = np.linalg.inv(mat)                           # lattice cycles -> (du, dv) px
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [-w / 2, h / 2], [w / 2, h / 2]])
    offsets = np.array(_DOT_OFFSETS + _RING_OFFSETS)   # (13, 2) in lattice cycles
    n_dot = len(_DOT_OFFSETS)
    grids, pts_all = [], []
    for phases in phase_sets:
        p = corners @ mat.T + np.array(phases) / (2 * math.pi)
        m_min, m_max = int(math.floor(p[:, 0].min())), int(math.ceil(p[:, 0].max()))
        n_min, n_max = int(math.floor(p[:, 1].min())), int(math.ceil(p[:, 1].max()))
        mm, nn = np.meshgrid(np.arange(m_min, m_max + 1), np.arange(n_min, n_max + 1))
        # Lattice cycles -> pixels, written out per component: a stack of 2 x 2 products
        # through matmul is several times slower for ~10^5 points.
        b0 = (mm - phases[0] / (2 * math.pi))[None] + offsets[:, 0, None, None]
        b1 = (nn - phases[1] / (2 * math.pi))[None] + offsets[:, 1, None, None]
        pts = np.stack([b0 * inv[0, 0] + b1 * inv[0, 1] + w // 2,
                        b0 * inv[1, 0] + b1 * inv[1, 1] + h // 2], -1)
        grids.append((pts.shape, m_min, n_min))
        pts_all.append(pts.reshape(-1, 2))
    flat = np.concatenate(pts_all)
    inside = ((flat[:, 0] >= 0) & (flat[:, 0] <= w - 1) & (flat[:, 1] >= 0)
              & (flat[:, 1] <= h - 1))
    norm = torch.from_numpy(np.stack([2 * flat[:, 0] / (w - 1) - 1,
                                      2 * flat[:, 1] / (h - 1) - 1], -1)).float()
    vals = torch.nn.functional.grid_sample(image[None, None], norm[None, None], mode="bilinear",
                                           align_corners=True)[0, 0, 0].double().numpy()
    out, start = [], 0
    for (shape, m_min, n_min), sign in zip(grids, signs):
        count = int(np.prod(shape[:-1]))
        v = vals[start:start + count].reshape(shape[:-1])
        ok = inside[start:start + count].reshape(shape[:-1]).all(0)
        start += count
        t = sign * (v[:n_dot].mean(0) - v[n_dot:].mean(0))
        t[~ok] = np.nan
        out.append((t, m_min, n_min))
    return out


def _orient(t: np.ndarray, m_min: int, n_min: int) -> dict[str, Any]:
    """Fit the 3 x 3 residue cell: which residue of each thumbnail axis is which pattern
    residue, and the reading direction (the 36 (shift, direction)^2 hypotheses)."""
    cell = np.full((3, 3), np.nan)
    rows = (np.arange(t.shape[0]) + n_min) % 3
    cols = (np.arange(t.shape[1]) + m_min) % 3
    for a in range(3):
        for b in range(3):
            block = t[np.ix_(rows == a, cols == b)]
            vals = block[np.isfinite(block)]
            if vals.size:
                cell[a, b] = vals.mean()
    if not np.isfinite(cell).all():
        return {"ok": False, "score": 0.0, "margin": 0.0, "cell": cell}
    scores = []
    c0 = cell - cell.mean()
    for sm in range(3):
        for dm in (1, -1):
            for sn in range(3):
                for dn in (1, -1):
                    res_m = (sm + dm * np.arange(3)) % 3  # thumbnail residue -> pattern residue
                    res_n = (sn + dn * np.arange(3)) % 3
                    pred = _CELL_TEMPLATE[np.ix_(res_n, res_m)]
                    p0 = pred - pred.mean()
                    denom = math.sqrt(float((c0 ** 2).sum() * (p0 ** 2).sum())) or 1.0
                    scores.append((float((c0 * p0).sum()) / denom, sm, dm, sn, dn))
    scores.sort(reverse=True)
    best, second = scores[0], scores[1]
    return {"ok": True, "score": best[0], "margin": best[0] - second[0], "cell": cell,
            "sm": best[1], "dm": best[2], "sn": best[3], "dn": best[4]}


#: A coding line is read only on runs of at least this many consecutive visible rows (of the
#: rows that carry the full line's dots): a visible part of the pattern is a connected region,
#: while noise under an occluder passes the visibility test on scattered rows only.
VISIBLE_RUN = 4


def _in_runs(flags: np.ndarray, candidates: np.ndarray, run: int) -> np.ndarray:
    """``flags`` (rows, or rows x lines) kept only where they belong to ``run`` or more
    consecutive True values down the ``candidates`` rows (the others are skipped, not breaks)."""
    idx = np.flatnonzero(candidates)
    f = flags[idx].astype(np.int8)
    flat = f.ndim == 1
    f = f[:, None] if flat else f
    edges = np.diff(np.pad(f, ((1, 1), (0, 0))), axis=0)      # (n + 1, lines)
    # Column by column, in row order: starts and ends pair up.
    s_col, s_row = np.nonzero(edges.T == 1)
    e_col, e_row = np.nonzero(edges.T == -1)
    long = (e_row - s_row) >= run
    marks = np.zeros(edges.shape, dtype=np.int64)
    np.add.at(marks, (s_row[long], s_col[long]), 1)
    np.add.at(marks, (e_row[long], e_col[long]), -1)
    keep = np.cumsum(marks, axis=0)[:-1] > 0
    out = np.zeros((flags.shape[0], f.shape[1]), dtype=bool)
    out[idx] = keep
    return out[:, 0] if flat else out


def _axis_bits(t: np.ndarray, offset_line: int, offset_cross: int, shift: int, direction: int,
               shift_cross: int, direction_cross: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Soft bits of the coding lines along one thumbnail axis (axis 1 of ``t``).

    Pattern residue of thumbnail line m: (shift + direction * m) mod 3 (1 = coding, 2 = full,
    0 = reference). A coding line is read only on the rows where its neighbouring full line
    visibly carries its dots (so occluded, blank or out-of-view parts say nothing), against a
    local threshold halfway between those neighbouring dots and the nearby reference holes.
    Returns (first coding line's thumbnail index m0, soft bits b[t] in [-1, 1] for lines
    m0 + 3t (0 = unknown), number of confidently read bits (|b| >= 0.5)).
    """
    n_lines = t.shape[1]
    res = (shift + direction * (np.arange(n_lines) + offset_line)) % 3
    cross = (shift_cross + direction_cross * (np.arange(t.shape[0]) + offset_cross)) % 3
    coding = np.flatnonzero(res == 1)
    bits = np.zeros(len(coding))
    m0 = int(coding[0]) + offset_line if len(coding) else offset_line
    always = t[np.ix_(cross == 2, res == 2)]
    always = always[np.isfinite(always)]
    holes_all = t[np.ix_(cross == 0, res == 0)]
    holes_all = holes_all[np.isfinite(holes_all)]
    if always.size < 4 or holes_all.size < 1:
        return np.array([m0]), bits, 0
    level, hole_level = float(np.median(always)), float(np.median(holes_all))
    if level - hole_level <= 0:
        return np.array([m0]), bits, 0
    visible_cut = hole_level + 0.5 * (level - hole_level)
    # Each coding line with its neighbouring full line (fc) and reference line (rc); all
    # lines are read at once, column by column.
    lines, fcs, rcs = [], [], []
    for k, col in enumerate(coding):
        full = [c for c in (col - 1, col + 1) if 0 <= c < n_lines and res[c] == 2]
        ref = [c for c in (col - 1, col + 1) if 0 <= c < n_lines and res[c] == 0]
        if full and ref:
            lines.append(k)
            fcs.append(full[0])
            rcs.append(ref[0])
    if not lines:
        return np.array([m0]), bits, 0
    cols, fcs_a, rcs_a = coding[lines], np.array(fcs), np.array(rcs)
    n_rows = t.shape[0]
    # A row counts only where the dots on *both* sides of the line are seen: the full line's
    # at that row and the reference line's at the adjacent always-present row, so that an
    # occlusion edge running along the line cannot read as a 0 bit.
    rows2 = np.flatnonzero(cross == 2)
    with np.errstate(invalid="ignore"):
        seen2 = t[np.ix_(rows2, rcs_a)] > visible_cut
        ref_vis = np.zeros((n_rows, len(lines)), dtype=bool)
        for shift_r in (-1, 0, 1):
            idx = rows2 + shift_r
            ok = (idx >= 0) & (idx < n_rows)
            ref_vis[idx[ok]] |= seen2[ok]
        line_vals, full_vals, ref_vals = t[:, cols], t[:, fcs_a], t[:, rcs_a]
        vis = ((cross != 1)[:, None] & np.isfinite(line_vals) & (full_vals > visible_cut)
               & ref_vis)
    vis = _in_runs(vis, cross != 1, VISIBLE_RUN)
    usable = vis.sum(0) >= VISIBLE_RUN
    nan = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns: unusable lines
        hi = np.nanmedian(np.where(vis, full_vals, nan), axis=0)
        holes = np.where(vis & (cross == 0)[:, None], ref_vals, nan)
        lo = np.where(np.isfinite(holes).any(0), np.nanmedian(holes, axis=0), hole_level)
        mid = np.nanmedian(np.where(vis, line_vals, nan), axis=0)
    scale = 0.5 * (hi - lo)
    good = usable & (scale > 0.25 * (level - hole_level))
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.clip((mid - 0.5 * (hi + lo)) / scale, -1, 1)
    bits[np.array(lines)[good]] = b[good]
    confident = int((np.abs(b[good]) >= 0.5).sum())
    return np.array([m0]), bits, confident


def _search(bits: np.ndarray, direction: int, code_bits: int) -> tuple[int, float, float]:
    """Best code index q0 of the first coding line (line t reads code bit q0 + direction t),
    its score and the margin (best - second best) / 2, in confident-bit units."""
    code = code_stream(code_bits).astype(np.float64) * 2 - 1
    n = len(bits)
    if n == 0 or n > len(code):
        return -1, 0.0, 0.0
    b = bits if direction == 1 else bits[::-1]
    scores = np.correlate(code, b, mode="valid")  # scores[s] = sum_t code[s + t] b[t]
    order = np.argsort(scores)[::-1]
    best = int(order[0])
    second = float(scores[order[1]]) if len(scores) > 1 else -float(np.abs(b).sum())
    q0 = best if direction == 1 else best + n - 1
    return q0, float(scores[best]), 0.5 * (float(scores[best]) - second)


#: Outlier rate of the bit model of :func:`_p_wrong`: a floor, plus a share of the fraction of
#: read bits whose soft value is below ``WEAK_BIT`` (the view's own measure of how noisy its
#: bits are). Measured on seed-2 stress views (benchmarks/xy_stress.py): none of 19,648
#: confident bits of clean, field, defocus and occluded views was wrong (95 % upper bound
#: 1.5e-4); 18 of 5,278 of noisy views were (0.34 %), where 26 % of the read bits were weak.
#: The floor is twice that bound, the share 3.8 times the noisy views' ratio.
BIT_OUTLIER_FLOOR = 3e-4
BIT_OUTLIER_PER_WEAK_BIT = 0.05
WEAK_BIT = 0.8


def _p_wrong(bits: np.ndarray, direction: int, code_bits: int, q0: int) -> float:
    """Probability that the code position ``q0`` is wrong, given the soft bits.

    Bit model, fitted to the view's own bits: a read bit b of code value c = +-1 is
    N(c mu, sigma^2) with probability 1 - eps, and uniform on [-1, 1] otherwise (an outlier).
    mu and sigma are the median and the scaled median absolute deviation of b c at ``q0``;
    eps = ``BIT_OUTLIER_FLOOR`` + ``BIT_OUTLIER_PER_WEAK_BIT`` x (fraction of read bits with
    |b| < ``WEAK_BIT``). With a uniform prior over the positions, the posterior of
    ``q0`` against all the others gives the probability returned. A single outlier can then
    move the likelihood by at most log((1 - eps) N(mu; mu, sigma) / (eps / 2)), so a position
    that only one bit tells from another is doubted as much as the bits deserve: little in a
    clean view, much in a noisy one.
    """
    code = code_stream(code_bits).astype(np.float64)
    n = len(bits)
    if n == 0 or n > len(code) or q0 < 0:
        return 1.0
    b = bits if direction == 1 else bits[::-1]
    start = q0 if direction == 1 else q0 - n + 1
    read = b != 0
    if not read.any() or start < 0 or start + n > len(code):
        return 1.0
    c = code[start:start + n] * 2 - 1
    r = (b * c)[read]
    mu = max(float(np.median(r)), 0.05)
    sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 0.05)
    weak = float(np.mean(np.abs(b[read]) < WEAK_BIT))
    eps = BIT_OUTLIER_FLOOR + BIT_OUTLIER_PER_WEAK_BIT * weak

    def loglik(value: float) -> np.ndarray:
        gauss = np.exp(-0.5 * ((b - value) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
        return np.log((1 - eps) * gauss + eps / 2)

    d = np.where(read, loglik(mu) - loglik(-mu), 0.0)   # log-likelihood of c = 1 against -1
    ll = np.correlate(code, d, mode="valid")            # + a constant, for each start
    best = ll[start]
    others = np.exp(np.delete(ll, start) - best).sum()
    return float(others / (1.0 + others))


def decode_pattern(image_or_field: Any, *, period_um: float, code_bits: int,
                   pixel_um: float | None = None, min_bits: int | None = None,
                   min_margin: float = 0.75, max_mismatches: int = 1,
                   min_cell_margin: float = 0.15, pixel_tolerance: float = 0.03,
                   max_sigma_um: float | None = None, max_saturated: float | None = 0.05,
                   max_p_wrong: float = 1e-3, lattice: Lattice | None = None,
                   max_tilt_rad: float = 0.0) -> PatternPose:
    """Absolute in-plane pose of the megarena pattern in an in-focus image or complex field.

    Args:
        image_or_field: a real image (H, W) (intensity or amplitude; bright or dark dots) or a
            complex field (H, W) (numpy, torch, or an ``optics.Field``) in focus.
        period_um: the pattern period P, um.
        code_bits: the code depth N (4..12).
        pixel_um: the expected object-space pixel size, um; when given, a measured pixel size
            off by more than ``pixel_tolerance`` (relative) refuses the decode (a wrong period,
            pixel size or pattern).
        min_bits: confident code bits needed on each axis (default N + 1: one more than the
            shortest unique word, so that a single misread bit shows as a mismatch).
        min_margin: correlation margin needed on each axis, in confidently read bits.
        max_mismatches: confident bits allowed to disagree with the code at the chosen
            position, per axis.
        min_cell_margin: margin needed between the best and second-best residue-cell fits.
        max_sigma_um: largest 1-sigma uncertainty of the fine position (from the phase fits)
            accepted, um (default 0.02 um per 9 um of period: 20 nm on the reference target,
            0.31 um on a 140 um one).
        max_p_wrong: largest probability of a wrong code position accepted on each axis, from
            a bit model fitted to the view's own soft bits with outliers (see ``_p_wrong``).
        max_saturated: largest fraction of pixels at the image's maximum value accepted (a
            clipped camera frame); None turns the check off (maps that reach their maximum by
            design, such as the learned dot maps).
        lattice: the pattern's lattice in this image, when it is already known (for example
            from :class:`holopose.pattern.lobes.LobeMeter`, scaled to this image's pixels):
            the spectral fit is skipped and only the code is read. Its phases may be known
            modulo pi only: both dot polarities are tried anyway.
        max_tilt_rad: accept the affine lattice of a target tilted out of plane by up to this
            (see :func:`measure_lattice`); 0 (the default) accepts square lattices only. The
            position is read in the pattern's own frame (the lattice phases and the code), so
            it holds for the affine lattice; alpha is the mean direction of the two axes. Not
            yet checked by the stress test: opt in.

    The default thresholds were chosen on a calibration run of ``benchmarks/xy_stress.py``
    (seed 1, 700 views) and checked on a different seed; see the README.

    Returns:
        A :class:`PatternPose`; ``decoded`` is False, with a reason, whenever the absolute
        position is not known for sure (x_um, y_um, alpha_rad are then NaN).
    """
    t0 = time.perf_counter()
    if not isinstance(period_um, (int, float)) or isinstance(period_um, bool) \
            or not math.isfinite(period_um) or period_um <= 0:
        raise ValueError(f"period_um must be a finite number > 0, got {period_um!r}")
    if code_bits not in LFSR_TAPS:
        raise ValueError(f"code_bits must be an integer in 4..12, got {code_bits!r}")
    if pixel_um is not None and (not isinstance(pixel_um, (int, float)) or pixel_um <= 0
                                 or not math.isfinite(pixel_um)):
        raise ValueError(f"pixel_um must be a finite number > 0 or None, got {pixel_um!r}")
    min_bits = code_bits + 1 if min_bits is None else int(min_bits)
    nan = float("nan")
    img, info = contrast_image(image_or_field)
    h, w = img.shape
    details: dict[str, Any] = {"input": info}

    def refuse(reason: str, **extra: Any) -> PatternPose:
        details["seconds"] = time.perf_counter() - t0
        return PatternPose(nan, nan, nan, extra.pop("pixel", nan), False,
                           extra.pop("bits", 0), extra.pop("margin", 0.0), reason,
                           period_px=extra.pop("period", nan),
                           fine_um=extra.pop("fine", (nan, nan)), details=details)

    if max_saturated is not None and info.get("saturated", 0.0) > max_saturated:
        return refuse(f"saturated: {100 * info['saturated']:.1f} % of the pixels are at the "
                      "maximum value")
    min_view = min_view_periods(code_bits)
    if min(h, w) < min_view * 4:
        return refuse(f"the image ({h} x {w} px) is smaller than the minimum view of "
                      f"3(N+1) = {min_view} periods at the smallest period of 4 px")
    if lattice is None:
        lat = measure_lattice(img, max_period_px=min(40.0, min(h, w) / 4),
                              max_tilt_rad=max_tilt_rad)
    elif isinstance(lattice, Lattice):
        lat = lattice
    else:
        raise TypeError(f"lattice must be a holopose.pattern.decode.Lattice or None, got "
                        f"{type(lattice).__name__}")
    details["lattice"] = lat
    if not lat.found:
        return refuse(lat.reason)
    period_px = lat.period_px
    measured_pixel = period_um / period_px
    details["t_fine_s"] = time.perf_counter() - t0
    if pixel_um is not None and abs(measured_pixel / pixel_um - 1) > pixel_tolerance:
        return refuse(f"the apparent period ({period_px:.3f} px) gives {measured_pixel:.4f} "
                      f"um/px, not the expected {pixel_um:.4f} um/px: wrong period_um or "
                      "pixel_um, or another target", pixel=measured_pixel, period=period_px)
    views = min(h, w) / period_px
    if views < min_view:
        return refuse(f"only {views:.1f} periods across the view; decoding needs at least "
                      f"3(N+1) = {min_view}", pixel=measured_pixel, period=period_px)

    # Both polarities: dots brighter or darker than the background. A dark-dot image puts the
    # lobes' phase 0 between the dots; the other hypothesis shifts it by half a period.
    if lat.dot_phase:
        # The phases are the dots' centres (known modulo 2 pi): only the sign of the contrast
        # is open, and the dark-dot thumbnail is the bright one negated.
        phase_sets = [lat.phase, lat.phase]
        (t1, m1, n1), = _thumbnails(img, lat, [lat.phase], [1])
        thumbs = [(t1, m1, n1), (-t1, m1, n1)]
    else:
        phase_sets = [lat.phase,
                      tuple(math.remainder(p + math.pi, 2 * math.pi) for p in lat.phase)]
        thumbs = _thumbnails(img, lat, phase_sets, [1, -1])
    candidates = []
    for polarity, ph, (t, m_min, n_min) in zip((1, -1), phase_sets, thumbs):
        orient = _orient(t, m_min, n_min)
        candidates.append((orient["score"] if orient["ok"] else -1.0, polarity, ph, t, m_min,
                           n_min, orient))
    candidates.sort(key=lambda c: c[0], reverse=True)
    _, polarity, phases, t, m_min, n_min, orient = candidates[0]
    details.update(polarity=polarity, thumbnail=t, thumbnail_origin=(m_min, n_min),
                   cell=orient.get("cell"), cell_score=orient["score"],
                   cell_margin=orient["margin"],
                   polarity_margin=candidates[0][0] - candidates[1][0])
    if not orient["ok"] or orient["score"] < 0.5 or orient["margin"] < min_cell_margin:
        return refuse(f"the 3 x 3 residue cell does not fit the megarena layout (score "
                      f"{orient['score']:.2f}, margin {orient['margin']:.3f})",
                      pixel=measured_pixel, period=period_px)

    # Axis 1 (thumbnail columns, lobe g1) and axis 2 (rows, lobe g2).
    axes = []
    for axis in (0, 1):
        tt = t if axis == 0 else t.T
        off_line, off_cross = (m_min, n_min) if axis == 0 else (n_min, m_min)
        sh, dr = (orient["sm"], orient["dm"]) if axis == 0 else (orient["sn"], orient["dn"])
        shc, drc = (orient["sn"], orient["dn"]) if axis == 0 else (orient["sm"], orient["dm"])
        m0, bits, confident = _axis_bits(tt, off_line, off_cross, sh, dr, shc, drc)
        q0, score, margin = _search(bits, dr, code_bits)
        # Site index of the centre site along this axis: line t (thumbnail m0 + 3t) has
        # pattern index 3 (q0 + dr t) + 1 = i_c + dr (m0 + 3t).
        i_c = 3 * q0 + 1 - dr * int(m0[0])
        # Confident bits that disagree with the code at the chosen position: a clean read has
        # none; a garbled one (rings of a defocused view, a smudge) has several.
        code = code_stream(code_bits).astype(np.int64) * 2 - 1
        q = q0 + dr * np.arange(len(bits))
        inside = (q >= 0) & (q < len(code))
        expected = np.where(inside, code[np.clip(q, 0, len(code) - 1)], 0)
        mismatches = int(((np.abs(bits) >= 0.5) & (np.sign(bits) != expected)).sum())
        axes.append({"direction": dr, "bits": bits.round(3).tolist(), "bits_read": confident,
                     "margin": margin, "score": score, "index": i_c, "q0": q0,
                     "mismatches": mismatches, "p_wrong": _p_wrong(bits, dr, code_bits, q0)})
    details["axes"] = axes
    # Which lobe is pattern x (DESIGN: right-handed pair, 4 rotations).
    d1, d2 = axes[0]["direction"], axes[1]["direction"]
    if d1 == d2:
        ax_x, ax_y = 0, 1
    else:
        ax_x, ax_y = 1, 0
    gx = np.array(lat.g[ax_x]) * axes[ax_x]["direction"]
    gy = np.array(lat.g[ax_y]) * axes[ax_y]["direction"]
    cx = phases[ax_x] * axes[ax_x]["direction"]
    cy = phases[ax_y] * axes[ax_y]["direction"]
    ax_ = math.atan2(gx[1], gx[0])
    ay_ = math.atan2(gy[1], gy[0]) - math.pi / 2
    alpha = math.remainder(ax_ + 0.5 * math.remainder(ay_ - ax_, 2 * math.pi), 2 * math.pi)
    details["tilt"] = lattice_tilt(gx, gy)
    fine = (period_um * cx / (2 * math.pi), period_um * cy / (2 * math.pi))
    sigma_um = (period_um * lat.sigma_phase[ax_x] / (2 * math.pi),
                period_um * lat.sigma_phase[ax_y] / (2 * math.pi))
    sigma_alpha = 0.5 * math.hypot(*lat.sigma_angle)
    bits_read = min(a["bits_read"] for a in axes)
    margin = min(a["margin"] for a in axes)
    details["seconds"] = time.perf_counter() - t0
    length = sites_per_axis(code_bits)
    if bits_read < min_bits:
        return refuse(f"only {bits_read} code bits read with confidence on the weaker axis "
                      f"(need {min_bits})", pixel=measured_pixel, period=period_px,
                      bits=bits_read, margin=margin, fine=fine)
    mismatches = max(a["mismatches"] for a in axes)
    if mismatches > max_mismatches:
        return refuse(f"{mismatches} confidently read bits disagree with the code at the best "
                      f"position (allowed {max_mismatches}): a garbled reading",
                      pixel=measured_pixel, period=period_px, bits=bits_read, margin=margin,
                      fine=fine)
    if margin < min_margin:
        return refuse(f"the best code position beats the second best by only {margin:.2f} "
                      f"bits (need {min_margin:g})", pixel=measured_pixel, period=period_px,
                      bits=bits_read, margin=margin, fine=fine)
    p_wrong = max(a["p_wrong"] for a in axes)
    if p_wrong > max_p_wrong:
        return refuse(f"the code position is not certain enough: probability {p_wrong:.1e} "
                      f"that it is wrong, from the scatter of the bits read (allowed "
                      f"{max_p_wrong:g})", pixel=measured_pixel, period=period_px,
                      bits=bits_read, margin=margin, fine=fine)
    i_x, i_y = axes[ax_x]["index"], axes[ax_y]["index"]
    if not (0 <= i_x < length and 0 <= i_y < length):
        return refuse("the decoded position lies outside the pattern", pixel=measured_pixel,
                      period=period_px, bits=bits_read, margin=margin, fine=fine)
    if max_sigma_um is None:
        max_sigma_um = 0.02 * period_um / 9.0
    if max(sigma_um) > max_sigma_um:
        return refuse(f"the fine position is poorly measured (1-sigma {max(sigma_um) * 1e3:.0f}"
                      f" nm > {max_sigma_um * 1e3:.0f} nm): too little of the pattern is seen "
                      "with contrast", pixel=measured_pixel, period=period_px, bits=bits_read,
                      margin=margin, fine=fine)
    x_um = period_um * i_x + fine[0]
    y_um = period_um * i_y + fine[1]
    return PatternPose(x_um, y_um, alpha, measured_pixel, True, bits_read, margin, "",
                       period_px=period_px, fine_um=fine, index=(i_x, i_y), sigma_um=sigma_um,
                       sigma_alpha_rad=sigma_alpha, details=details)
