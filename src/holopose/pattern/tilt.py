"""The out-of-plane tilt that a decoded lattice's distortion shows."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["lattice_tilt", "ramp_tilt", "perspective_gradient", "TILT_SAMPLES",
           "LATTICE_FREQUENCY_FLOOR", "RAMP_TILT_FLOOR_RAD", "PERSPECTIVE_SIGNIFICANCE"]

#: Draws of the lattice vectors within their uncertainty that give the tilt's uncertainty.
TILT_SAMPLES = 256
#: Relative error of a lattice frequency that no noise explains (the code's own spectrum
#: around the lobes, defocus, noise the fits do not see), added in quadrature to each vector's
#: sigma before the tilt's: the smallest that puts 95 % of the tilts within 2 sigma on the
#: calibration seed 1 of ``benchmarks/xy_stress.py --tilted`` (all kinds of view together:
#: 7.5e-5; clean images alone 3.2e-5, complex fields 1.2e-4; holograms' lobes, seed 1 of
#: ``benchmarks/tilt_hologram.py``, 1.3e-5), checked on seed 2 (docs: results/xy.md). It makes
#: the lattice blind to tilts below about 10 mrad, and says so in the sigma.
LATTICE_FREQUENCY_FLOOR = 7.5e-5
#: The same for the phase ramp's tilt, rad: the DC lobe's frequency is pulled by a few urad
#: by the code's spectrum beside it (it changes with the pose, not with the noise); 2.9 urad
#: on seed 1 of ``benchmarks/tilt_hologram.py``.
RAMP_TILT_FLOOR_RAD = 3e-6
#: How many sigmas the perspective's scale gradient along the tilt must reach before it
#: decides the tilt's sign (:func:`perspective_gradient`). The sigma is the fits' and
#: underestimates the scatter on views without perspective: on the orthographic views of
#: ``benchmarks/xy_stress.py --tilted --perspective --projective`` seed 3 (386 decoded), the
#: ratio reached 7.9 (8 above 5), and 98 of the 100 views in perspective gave more than 10;
#: checked on seed 4 (docs: results/xy.md).
PERSPECTIVE_SIGNIFICANCE = 12.0


def _tilt_vectors(gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """t = (tan beta, tan gamma) with t[0] >= 0, and the aspect, for lattice vectors of shape
    (..., 2) (see :func:`lattice_tilt`)."""
    g = np.stack([gx, gy], axis=-2)                       # (..., 2, 2): rows gx, gy
    lam, vec = np.linalg.eigh(np.swapaxes(g, -1, -2) @ g)
    ratio = np.maximum(lam[..., 1] / lam[..., 0], 1.0)
    t = np.sqrt(ratio - 1.0)[..., None] * vec[..., :, 1]
    flip = (t[..., 0] < 0) | ((t[..., 0] == 0) & (t[..., 1] < 0))
    return np.where(flip[..., None], -t, t), np.sqrt(ratio)


def lattice_tilt(gx: Any, gy: Any, sigma_g: Any = None, *,
                 samples: int = TILT_SAMPLES,
                 floor: float | None = None) -> dict[str, float]:
    """The out-of-plane tilt that an affine lattice shows, up to its mirror.

    ``gx``, ``gy``: the lattice frequency vectors of pattern x and y (cycles/px, (along
    columns, along rows)). For a target surface z = x tan(beta) + y tan(gamma) seen
    orthographically, a camera displacement d spans |d|^2 + (t . d)^2 on the target,
    t = (tan beta, tan gamma); the lattice gives that metric up to the pixel's scale,
    G^T G = s^2 (I + t t^T) with G = [gx; gy]. Its eigenvalues give |t|^2 = l2 / l1 - 1, its
    second eigenvector t's direction, but not t's sign: (beta, gamma) and (-beta, -gamma) give
    the same image (the mirror ambiguity of an orthographic view; a hologram's phase ramp
    resolves it, :func:`ramp_tilt`).

    ``sigma_g``: the 1-sigma uncertainty of each vector's components, cycles/px (a number, or
    one per vector); the tilt's uncertainty is the scatter of the tilt over ``samples`` draws
    of the vectors within it (a fixed seed: the same input gives the same answer), with
    ``floor`` (default :data:`LATTICE_FREQUENCY_FLOOR`) times each vector's length added in
    quadrature. Near zero
    tilt the magnitude is biased upwards by about that scatter: a square lattice reads as a
    small tilt in a random direction, within its sigma.

    Returns tilt_rad (atan |t|), beta_rad and gamma_rad (for the sign with beta >= 0), aspect
    (sqrt(l2 / l1)), and sigma_beta_rad, sigma_gamma_rad, sigma_tilt_rad (NaN without
    ``sigma_g``).
    """
    gx = np.asarray(gx, dtype=np.float64)
    gy = np.asarray(gy, dtype=np.float64)
    t, aspect = _tilt_vectors(gx, gy)
    out = {"tilt_rad": math.atan(math.hypot(*t)), "beta_rad": math.atan(t[0]),
           "gamma_rad": math.atan(t[1]), "aspect": float(aspect),
           "sigma_beta_rad": math.nan, "sigma_gamma_rad": math.nan,
           "sigma_tilt_rad": math.nan}
    if sigma_g is None:
        return out
    s = np.broadcast_to(np.asarray(sigma_g, dtype=np.float64), (2,))
    if not np.all(np.isfinite(s)):
        return out
    floor = LATTICE_FREQUENCY_FLOOR if floor is None else float(floor)
    s = np.hypot(s, floor * np.hypot(*np.stack([gx, gy]).T))
    rng = np.random.default_rng(20261221)
    noise = rng.standard_normal((samples, 2, 2)) * s[None, :, None]
    ts, _ = _tilt_vectors(gx[None] + noise[:, 0], gy[None] + noise[:, 1])
    # Each draw on the nominal answer's side of the mirror.
    ts = np.where((ts @ t >= 0)[:, None], ts, -ts)
    angles = np.arctan(ts)
    out["sigma_beta_rad"], out["sigma_gamma_rad"] = (float(v) for v in angles.std(axis=0))
    out["sigma_tilt_rad"] = float(np.arctan(np.hypot(ts[:, 0], ts[:, 1])).std())
    return out


def ramp_tilt(tilt_cpp: Any, sigma_tilt_cpp: Any, *, wavelength_um: float, pixel_um: float,
              reflection: bool = True, floor_rad: float | None = None) -> dict[str, float]:
    """The tilt that the object wave's phase ramp shows: sign and all.

    ``tilt_cpp``: the wave's frequency offset from the carrier (cycles/px, (along columns,
    along rows)), as :class:`holopose.pattern.lobes.LobeMeasurement` gives it, with its
    1-sigma ``sigma_tilt_cpp``. A surface z = x tan(beta) + y tan(gamma) adds the phase
    k 2 pi (x tan(beta) + y tan(gamma)) / lambda (k = 2 in reflection, 1 in transmission):
    tan(beta) = f_x lambda / (k pixel). The ramp is measured against the carrier, so the tilt is
    the surface's against the one whose wave comes back along it (on a set-up calibrated on a
    frame of the target, that frame's surface). The sigmas add ``floor_rad`` (default
    :data:`RAMP_TILT_FLOOR_RAD`) in quadrature to the noise's.

    Returns beta_rad, gamma_rad, tilt_rad and sigma_beta_rad, sigma_gamma_rad.
    """
    k = 2.0 if reflection else 1.0
    scale = wavelength_um / (k * pixel_um)
    tx, ty = (float(f) * scale for f in tilt_cpp)
    sx, sy = (float(s) * scale for s in sigma_tilt_cpp)
    floor = RAMP_TILT_FLOOR_RAD if floor_rad is None else float(floor_rad)
    return {"beta_rad": math.atan(tx), "gamma_rad": math.atan(ty),
            "tilt_rad": math.atan(math.hypot(tx, ty)),
            "sigma_beta_rad": math.hypot(sx / (1 + tx * tx), floor),
            "sigma_gamma_rad": math.hypot(sy / (1 + ty * ty), floor)}


def perspective_gradient(g: Any, curvature: Any, sigma_curvature: Any
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The scale gradient p (1/px) of a lattice seen in perspective, and its covariance.

    A camera at a finite distance sees the farther parts of a tilted target smaller: each
    lobe's local frequency grows as g_k (1 + p . x) + (g_k . x) p, x the pixel offset from the
    centre, so that its phase has the quadratic terms 2 pi (g_k . x)(p . x): a du^2 + b du dv
    + c dv^2 with (a, b, c) = 2 pi (g_x p_x, g_x p_y + g_y p_x, g_y p_y). The two lobes' six
    fitted terms (``Lattice.curvature``, with their 1-sigma) give p by weighted least squares.
    For a pinhole camera at D px from a surface of tilt t = (tan beta, tan gamma), p = t / D:
    p points to the far side, which the lattice's metric alone cannot tell from the near one.

    Returns:
        (p (2,), its covariance (2, 2)).
    """
    rows, rhs, sig = [], [], []
    for (gx, gy), q, sq in zip(g, curvature, sigma_curvature):
        rows += [[gx, 0.0], [gy, gx], [0.0, gy]]
        rhs += [v / (2 * math.pi) for v in q]
        sig += [max(float(v), 1e-30) / (2 * math.pi) for v in sq]
    a = np.array(rows) / np.array(sig)[:, None]
    b = np.array(rhs) / np.array(sig)
    cov = np.linalg.inv(a.T @ a)
    return cov @ (a.T @ b), cov
