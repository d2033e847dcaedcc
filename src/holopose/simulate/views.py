"""In-focus views of the pattern at known poses, clean or degraded on purpose, for testing the
XY/alpha decoder (small views, heavy noise, defocus, occlusion, blank frames).

Every view is a window of the full frame of a set-up, so that its truth is the pose of the
window's own centre pixel (W/2, H/2): ``truth_for_window``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np
import torch

from holopose.optics.propagate import angular_spectrum
from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose, camera_to_pattern
from holopose.simulate.hologram import infocus_field

__all__ = ["View", "DEGRADATIONS", "TILTED", "truth_for_window", "render_view", "degrade",
           "random_views", "view_at", "foreshorten", "perspective", "PERSPECTIVE"]

#: Kinds of views :func:`random_views` draws.
DEGRADATIONS = ("clean", "noisy", "defocus", "occluded", "small", "field", "blank")
#: A kind :func:`random_views` also draws when asked (``kinds=DEGRADATIONS + (TILTED,)``): the
#: target tilted out of plane by up to :data:`TILT_MAX_RAD` about each camera axis, seen as a
#: camera image (foreshortened, an affine lattice).
TILTED = "tilted"
TILT_MAX_RAD = 0.2
#: A kind :func:`random_views` also draws when asked: a target tilted as :data:`TILTED` seen
#: by a pinhole camera (``foreshorten(..., distance_px=D)``), D log-uniform in
#: :data:`PERSPECTIVE_DISTANCE_PX` pixels, and at least what keeps the scale change from the
#: centre to the far corner within :data:`PERSPECTIVE_MAX`.
PERSPECTIVE = "perspective"
PERSPECTIVE_MAX = 0.04
PERSPECTIVE_DISTANCE_PX = (3000.0, 60000.0)


def foreshorten(field_np: np.ndarray, centre: tuple[int, int], size: int, beta: float,
                gamma: float, distance_px: float | None = None) -> np.ndarray:
    """A size x size window of an in-focus field whose target is tilted out of plane, seen
    orthographically by the camera.

    The surface is z = x tan(beta) + y tan(gamma) (the pose convention's tilts, x along
    columns, y along rows). A camera displacement d then spans the in-plane length
    |d|^2 + (t . d)^2 on the target, t = (tan beta, tan gamma): the camera pixel d from the
    window's centre pixel (W/2, H/2) sees the target point M d, M = I + (sqrt(1 + |t|^2) - 1)
    t t^T / |t|^2 (the symmetric root of I + t t^T). The centre pixel's pattern position is the
    untilted one's. ``centre`` is that pixel in ``field_np`` (row, col); bilinear on the
    band-limited field.

    ``distance_px``: a pinhole camera at this distance (in pixels of the centre's scale)
    instead of an orthographic one: the ray of pixel d meets the surface at d / (1 - t . d / D)
    (the far side, t . d > 0, is seen smaller), then M as above."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    du, dv = u - size // 2, v - size // 2
    t = np.array([math.tan(beta), math.tan(gamma)])
    n2 = float(t @ t)
    k = (math.sqrt(1 + n2) - 1) / n2 if n2 > 0 else 0.0
    proj = t[0] * du + t[1] * dv
    if distance_px is not None:
        stretch = 1.0 / (1.0 - proj / float(distance_px))
        du, dv, proj = du * stretch, dv * stretch, proj * stretch
    return _resample(field_np, centre[1] + du + k * t[0] * proj,
                     centre[0] + dv + k * t[1] * proj, "the foreshortened window")


def _resample(field_np: np.ndarray, x: np.ndarray, y: np.ndarray, what: str) -> np.ndarray:
    """The field at the points (x, y) (columns, rows), bilinear, complex64; a point outside
    the field is an error naming ``what``."""
    h, w = field_np.shape
    if x.min() < 0 or y.min() < 0 or x.max() > w - 1 or y.max() > h - 1:
        raise ValueError(f"{what} leaves the field")
    grid = torch.from_numpy(np.stack([2 * x / (w - 1) - 1, 2 * y / (h - 1) - 1], -1))[None]
    src = torch.from_numpy(np.stack([field_np.real, field_np.imag]).astype(np.float64))[None]
    out = torch.nn.functional.grid_sample(src, grid, mode="bilinear", align_corners=True)[0]
    return (out[0] + 1j * out[1]).numpy().astype(np.complex64)


def perspective(field_np: np.ndarray, centre: tuple[int, int], size: int,
                scale_change: tuple[float, float]) -> np.ndarray:
    """A size x size window of an in-focus field seen in mild perspective: the camera pixel d
    (from the window's centre pixel) sees the field's point d / (1 + p . d), p such that the
    scale changes by ``scale_change`` (x, y: fractions, e.g. 0.02) from the centre to the
    window's edge along each axis. The centre pixel and the scale there are the untouched
    field's: its pose is the window's centre's. Bilinear on the band-limited field."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    du, dv = u - size // 2, v - size // 2
    p = np.asarray(scale_change, dtype=np.float64) / (size / 2)
    den = 1 + p[0] * du + p[1] * dv
    return _resample(field_np, centre[1] + du / den, centre[0] + dv / den,
                     "the window in perspective")


@dataclass
class View:
    """One test view: the data, its truth and how it was made."""

    data: np.ndarray            # (H, W) float32 intensity, or complex64 field
    truth: Pose                 # pose of the view's own centre pixel (W/2, H/2)
    kind: str
    params: dict[str, Any] = field(default_factory=dict)


def truth_for_window(setup: SetUp, pose: Pose, window: tuple[int, int, int, int]) -> Pose:
    """The pose of a window's centre pixel (W/2, H/2), given the pose of the full frame's."""
    r0, c0, h, w = window
    full_h, full_w = setup.shape
    dv = (r0 + h // 2 - full_h // 2) * setup.pixel_um
    du = (c0 + w // 2 - full_w // 2) * setup.pixel_um
    x, y = camera_to_pattern(pose, du, dv)
    return pose.replace(x_um=float(x), y_um=float(y))


def render_view(setup: SetUp, pose: Pose, size: int, *, rng: np.random.Generator,
                kind: str = "clean", photons: float = 400.0) -> View:
    """Render one view (size x size, the top-left window of the frame) of kind ``kind``."""
    if kind not in DEGRADATIONS:
        raise ValueError(f"kind must be one of {DEGRADATIONS}, got {kind!r}")
    if size > min(setup.shape):
        setup = setup.replace(shape=(size, size))
    window = (0, 0, size, size)
    truth = truth_for_window(setup, pose, window)
    u = infocus_field(setup, pose, window=window).numpy().astype(np.complex64)
    return degrade(setup, u, truth, kind, rng=rng, photons=photons)


def degrade(setup: SetUp, field_np: np.ndarray, truth: Pose, kind: str, *,
            rng: np.random.Generator, photons: float = 400.0) -> View:
    """Turn an in-focus field (unit background) into a view of kind ``kind``."""
    if kind not in DEGRADATIONS:
        raise ValueError(f"kind must be one of {DEGRADATIONS}, got {kind!r}")
    size = field_np.shape[0]
    params: dict[str, Any] = {"size": size}
    if kind == "blank":
        level = photons * rng.uniform(0.5, 1.5)
        data = rng.poisson(np.full(field_np.shape, level)).astype(np.float32)
        return View(data, truth, kind, params)
    if kind == "defocus":
        dz = float(rng.choice([-1, 1]) * rng.uniform(2.0, 40.0))
        params["defocus_um"] = dz
        field_np = angular_spectrum(torch.from_numpy(field_np), dz,
                                    wavelength_um=setup.wavelength_um,
                                    pixel_um=setup.pixel_um).numpy().astype(np.complex64)
    if kind == "field":
        sigma = float(rng.uniform(0.02, 0.3))
        params["noise_sigma"] = sigma
        noise = (rng.standard_normal(field_np.shape) + 1j * rng.standard_normal(field_np.shape))
        data = (field_np + sigma / math.sqrt(2) * noise).astype(np.complex64)
        return View(data, truth, kind, params)
    intensity = np.abs(field_np) ** 2
    if kind == "noisy":
        # Photon-starved frames plus strong read noise: the dot contrast is near the noise.
        level = float(rng.uniform(3.0, 30.0))
        read = float(rng.uniform(1.0, 6.0))
        params.update(photons=level, read_noise=read)
        data = rng.poisson(intensity * level) + read * rng.standard_normal(intensity.shape)
    else:
        data = rng.poisson(intensity * photons).astype(np.float64)
    if kind == "occluded":
        frac = float(rng.uniform(0.3, 0.9))
        params["occluded_fraction"] = frac
        side = int(round(size * frac))
        if rng.random() < 0.5:   # a band across the view
            r0 = int(rng.integers(0, size - side + 1))
            sl = (slice(r0, r0 + side), slice(None)) if rng.random() < 0.5 else \
                (slice(None), slice(r0, r0 + side))
        else:                    # a square
            side = int(round(size * math.sqrt(frac)))
            a, b = (int(rng.integers(0, size - side + 1)) for _ in range(2))
            sl = (slice(a, a + side), slice(b, b + side))
        data[sl] = rng.poisson(np.full(data[sl].shape, photons * float(intensity.mean())))
    return View(data.astype(np.float32), truth, kind, params)


def random_views(setup: SetUp, n: int, *, seed: int, kinds: tuple[str, ...] = DEGRADATIONS,
                 sizes: tuple[int, ...] = (640, 768, 1024), small_sizes: tuple[int, ...] =
                 (160, 256, 384, 512), views_per_render: int = 3, margin_sites: int = 100,
                 start: int = 0) -> Iterator[View]:
    """``n`` views at random poses over the whole encoded area, alpha over the full circle.

    Each rendered (1024 x 1024) in-focus field gives ``views_per_render`` views: windows of
    random size and position, each with its own degradation (cycling through ``kinds``).
    View k depends only on (seed, k): ``view_at(setup, seed, k)`` rebuilds it alone, and
    ``start`` skips the views before it (resuming a run).
    """
    p, length = setup.pattern.period_um, setup.pattern.sites_per_axis
    lo, hi = margin_sites * p, (length - margin_sites) * p
    full = max(sizes + small_sizes)
    frame = setup.replace(shape=(full, full))
    k = start - start % views_per_render
    while k < n:
        # Per-render and per-view generators: any view can be rebuilt alone (view_at).
        prng = np.random.default_rng([seed, k // views_per_render])
        pose = Pose(x_um=float(prng.uniform(lo, hi)), y_um=float(prng.uniform(lo, hi)),
                    alpha_rad=float(prng.uniform(-math.pi, math.pi)))
        u = infocus_field(frame, pose).numpy().astype(np.complex64)
        for _ in range(min(views_per_render, n - k)):
            rng = np.random.default_rng([seed, k, 1])
            kind = kinds[k % len(kinds)]
            size = int(rng.choice(small_sizes if kind == "small" else sizes))
            if kind in (TILTED, PERSPECTIVE):
                # the foreshortened window reaches further out (see foreshorten), and further
                # still seen by a pinhole camera (PERSPECTIVE)
                stretch = math.sqrt(1 + 2 * math.tan(TILT_MAX_RAD) ** 2)   # M's largest
                if kind == PERSPECTIVE:
                    stretch /= 1 - PERSPECTIVE_MAX
                size = min(size, int((full - 4) / stretch) // 2 * 2)
                reach = int(math.ceil(0.5 * size * stretch)) + 1
                r0, c0 = (int(rng.integers(reach, full - reach + 1)) - size // 2
                          for _ in range(2))
                beta, gamma = (float(rng.uniform(-TILT_MAX_RAD, TILT_MAX_RAD))
                               for _ in range(2))
                distance = None
                if kind == PERSPECTIVE:
                    near, far = PERSPECTIVE_DISTANCE_PX
                    distance = float(np.exp(rng.uniform(math.log(near), math.log(far))))
                    # the far corner's scale change stays within PERSPECTIVE_MAX
                    distance = max(distance, math.hypot(math.tan(beta), math.tan(gamma))
                                   * size / math.sqrt(2) / PERSPECTIVE_MAX)
                data = foreshorten(u, (r0 + size // 2, c0 + size // 2), size, beta, gamma,
                                   distance_px=distance)
            else:
                r0, c0 = (int(rng.integers(0, full - size + 1)) for _ in range(2))
                data = u[r0:r0 + size, c0:c0 + size].copy()
            truth = truth_for_window(frame, pose, (r0, c0, size, size))
            view = degrade(frame, data, truth,
                           "clean" if kind in ("small", TILTED, PERSPECTIVE) else kind, rng=rng)
            if kind == TILTED:
                view.params.update(beta_rad=beta, gamma_rad=gamma)
            if kind == PERSPECTIVE:
                view.params.update(beta_rad=beta, gamma_rad=gamma, distance_px=distance)
            view.kind = kind
            view.params["window"] = [r0, c0]
            view.params["index"] = k
            if k >= start:
                yield view
            k += 1


def view_at(setup: SetUp, seed: int, index: int, **kwargs: Any) -> View:
    """View ``index`` of ``random_views(setup, ..., seed=seed, **kwargs)``, rebuilt alone."""
    return next(random_views(setup, index + 1, seed=seed, start=index, **kwargs))
