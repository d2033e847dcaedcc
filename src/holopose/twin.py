"""A real frame beside its simulated twin: what the simulator (and the set-up) still miss.

The frame is measured (:func:`holopose.measure_pose` for X, Y, Z, alpha; the lattice lobes for
the surface tilt), the same pose is simulated with the same set-up, and the two are compared by
what the methods read: the histogram of the raw levels, the radial spectrum, and the lattice
lobes' amplitudes order by order (normalised by the fundamentals, so that the illumination
level cancels). A ratio far from 1 at some order says the simulated dots are not the real ones
(the dot model, ``PatternSpec``); a histogram of another width, that the reference level or
the envelope is not the instrument's; extra power at low frequency, dust or defects.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from holopose.optics._checks import as_real_image
from holopose.calibration_figure import save_figure_png
from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose
from holopose.pattern.lobes import LobeMeasurement
from holopose.pose.spectral import AbsoluteMeter
from holopose.simulate.hologram import simulate_hologram

__all__ = ["TwinComparison", "compare_with_twin", "twin_figure"]


@dataclass(frozen=True)
class TwinComparison:
    """A frame against its simulated twin.

    Attributes:
        pose: the pose the twin was simulated at (from the frame).
        levels: {"real": ..., "twin": ...}, each the mean, std and the 1, 50 and 99th
            percentiles of the raw levels, DN.
        radial_cpp: bin centres of the radial spectra, cycles/px (K,).
        radial_real, radial_twin: azimuthal means of |FFT| of the Hann-windowed frames minus
            their means (K,), arbitrary units (the same for both).
        lobe_orders: lattice orders (n1, n2) compared.
        lobe_real, lobe_twin: |lobe| / mean |fundamental| at each order.
        twin: the simulated frame (H, W), not part of :meth:`to_dict`.
    """

    pose: Pose
    levels: dict[str, dict[str, float]]
    radial_cpp: np.ndarray
    radial_real: np.ndarray
    radial_twin: np.ndarray
    lobe_orders: tuple[tuple[float, float], ...]
    lobe_real: np.ndarray
    lobe_twin: np.ndarray
    twin: np.ndarray = field(repr=False, compare=False)

    @property
    def lobe_ratio(self) -> np.ndarray:
        """real / twin normalised lobe amplitude per order."""
        return self.lobe_real / self.lobe_twin

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able record (no arrays of the frame's size)."""
        return {"pose": asdict(self.pose), "levels": self.levels,
                "radial_cpp": self.radial_cpp.tolist(), "radial_real": self.radial_real.tolist(),
                "radial_twin": self.radial_twin.tolist(),
                "lobes": [{"order": list(o), "real": float(r), "twin": float(t),
                           "ratio": float(r / t) if t > 0 else math.nan}
                          for o, r, t in zip(self.lobe_orders, self.lobe_real, self.lobe_twin)]}


def _levels(img: np.ndarray) -> dict[str, float]:
    p1, p50, p99 = np.percentile(img, [1, 50, 99])
    return {"mean": float(img.mean()), "std": float(img.std()), "p1": float(p1),
            "p50": float(p50), "p99": float(p99)}


def _radial(img: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = img.shape
    spec = np.abs(np.fft.fft2((img - img.mean()) * np.outer(np.hanning(h), np.hanning(w))))
    r = np.hypot(np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :])
    edges = np.linspace(0, 0.5, bins + 1)
    k = np.clip(np.digitize(r.ravel(), edges) - 1, 0, bins - 1)
    total = np.bincount(k, weights=spec.ravel(), minlength=bins)
    count = np.bincount(k, minlength=bins)
    return 0.5 * (edges[1:] + edges[:-1]), total / np.maximum(count, 1)


def _lobes(m: LobeMeasurement) -> tuple[list[tuple[float, float]], np.ndarray,
                                         LobeMeasurement]:
    """The orders of a lobe measurement and their amplitudes over the fundamentals' mean."""
    if not m.found:
        raise ValueError(f"no lattice lobes in the frame: {m.reason}")
    orders = [tuple(float(x) for x in np.round(o, 6)) for o in m.details["orders"]]
    amp = np.abs(np.asarray(m.details["amplitude"]))
    fund = np.mean([amp[orders.index(o)] for o in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0),
                                                    (0.0, -1.0))])
    return orders, amp / fund, m


def compare_with_twin(frame: Any, setup: SetUp, *, seed: int = 0, bins: int = 64,
                      origin_px: tuple[int, int] | None = None) -> TwinComparison:
    """Measure ``frame`` (H, W, raw DN), simulate its twin at that pose, and compare them.

    Args:
        frame: the real frame.
        setup: the set-up of the frame (a calibrated one, ``holopose calibrate``); the twin is
            simulated with it, so every difference is something the set-up or the simulator
            does not hold.
        seed: the twin's camera-noise seed.
        bins: radial spectrum bins over 0..0.5 cycles/px.
        origin_px: where the frame lies in the set-up's full frame (as ``measure_pose``).

    Raises:
        ValueError: the frame does not decode (the twin needs its pose), with the reason.
    """
    img = as_real_image(frame).numpy().astype(np.float64)
    s = setup.replace(shape=img.shape)
    # One measurement gives the pose and the real frame's lobes (what measure_pose does).
    meter = AbsoluteMeter(s, img.shape, origin_px=origin_px)
    res = meter.measure(img)
    if not res.decoded:
        raise ValueError(f"the frame does not decode, so its twin has no pose: {res.reason}")
    orders, real_lobes, lm = _lobes(res.lobes)
    # The surface tilt from the DC lobe's offset: a ramp of (2 / lambda) tan(beta) cycles/um in
    # reflection (1 / lambda in transmission).
    per = (2.0 if s.reflection else 1.0) / s.wavelength_um
    fx, fy = (t / s.pixel_um for t in lm.tilt_cpp)
    pose = Pose(x_um=res.x_um, y_um=res.y_um, z_um=res.z_um, alpha_rad=res.alpha_rad,
                beta_rad=math.atan(fx / per), gamma_rad=math.atan(fy / per))
    twin = simulate_hologram(s, pose, seed=seed).astype(np.float64)
    t_orders, twin_lobes, _ = _lobes(meter.lobes.measure(twin))
    twin_lobes = np.array([twin_lobes[t_orders.index(o)] for o in orders])
    cpp, rad_real = _radial(img, bins)
    _, rad_twin = _radial(twin, bins)
    return TwinComparison(pose=pose, levels={"real": _levels(img), "twin": _levels(twin)},
                          radial_cpp=cpp, radial_real=rad_real, radial_twin=rad_twin,
                          lobe_orders=tuple(orders), lobe_real=real_lobes, lobe_twin=twin_lobes,
                          twin=twin)


def twin_figure(frame: Any, comparison: TwinComparison, path: str | os.PathLike[str]) -> Path:
    """The frame and its twin side by side, with their histograms, radial spectra and lattice
    lobes, as PNG (written atomically). Returns the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    img = as_real_image(frame).numpy().astype(np.float64)
    c = comparison
    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    h, w = img.shape
    cut = (slice(h // 2 - 64, h // 2 + 64), slice(w // 2 - 64, w // 2 + 64))
    lo, hi = np.percentile(img, [1, 99])
    for ax, data, name in ((axes[0, 0], img, "real"), (axes[0, 1], c.twin, "twin")):
        ax.imshow(data[cut], cmap="gray", vmin=lo, vmax=hi)
        ax.set_title(f"{name}: central 128 x 128 px")
        ax.set_xticks([])
        ax.set_yticks([])
    ax = axes[0, 2]
    top = max(img.max(), c.twin.max())
    step = max(1, int(math.ceil(top / 96)))    # whole DN per bin: no beat with the levels
    edges = np.arange(-0.5, top + step + 0.5, step)
    ax.hist(img.ravel(), bins=edges, histtype="step", label="real", density=True)
    ax.hist(c.twin.ravel(), bins=edges, histtype="step", label="twin", density=True)
    ax.set_xlabel("level (DN)")
    ax.set_title("histograms")
    ax.legend()
    ax = axes[1, 0]
    ax.semilogy(c.radial_cpp, c.radial_real, label="real")
    ax.semilogy(c.radial_cpp, c.radial_twin, label="twin")
    ax.set_xlabel("radius (cycles/px)")
    ax.set_title("radial spectrum")
    ax.legend()
    ax = axes[1, 1]
    k = np.arange(len(c.lobe_orders))
    ax.bar(k - 0.2, c.lobe_real, 0.4, label="real")
    ax.bar(k + 0.2, c.lobe_twin, 0.4, label="twin")
    ax.set_xticks(k, [f"{o[0]:+.2g},{o[1]:+.2g}" for o in c.lobe_orders], rotation=90,
                  fontsize=7)
    ax.set_yscale("log")
    ax.set_title("lattice lobes / fundamentals")
    ax.legend()
    ax = axes[1, 2]
    ax.bar(k, c.lobe_ratio)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(k, [f"{o[0]:+.2g},{o[1]:+.2g}" for o in c.lobe_orders], rotation=90,
                  fontsize=7)
    ax.set_title("real / twin, per lobe")
    p = c.pose
    fig.suptitle(f"twin at X {p.x_um:.3f} um, Y {p.y_um:.3f} um, Z {p.z_um:.2f} um, "
                 f"alpha {p.alpha_rad:.4f} rad, tilt ({p.beta_rad * 1e3:.2f}, "
                 f"{p.gamma_rad * 1e3:.2f}) mrad")
    return save_figure_png(fig, path, dpi=80)
