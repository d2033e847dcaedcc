"""The figure of ``holopose calibrate``: the spectrum with the carrier and the lattice lobes
marked, the refocused frame, and the background phase left after the curvature fit."""
from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from holopose.optics.setup import atomic_write_bytes

__all__ = ["calibration_figure", "save_figure_png"]


def calibration_figure(frame: Any, report: Any, path: str | os.PathLike[str]) -> Path:
    """Write the calibration figure of the first frame as PNG (atomically). Returns the path.

    Args:
        frame: the first calibration frame (H, W), DN.
        report: the :class:`holopose.pose.calibrate.CalibrationReport` it gave.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from holopose.optics import reconstruct
    img = np.asarray(frame, dtype=np.float64)
    h, w = img.shape
    setup = report.setup
    spec = np.fft.fftshift(np.abs(np.fft.fft2((img - img.mean()) * np.outer(
        np.hanning(h), np.hanning(w)))))
    figs = report.figures
    z = figs.get("z_um", report.frames[0].z_um)
    field = reconstruct(img, setup, z, carrier_cpp=setup.carrier_cpp).values.numpy()
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    ax = axes[0]
    ax.imshow(np.log10(spec + 1e-3), cmap="magma", extent=(-0.5, 0.5, 0.5, -0.5))
    cx, cy = setup.carrier_cpp
    ax.plot([cx], [cy], "c+", ms=16, mew=2, label="carrier")
    lobes = figs.get("lobe_freqs_cpp")
    if lobes is not None and len(lobes):
        lobes = np.asarray(lobes)
        ax.plot(lobes[:, 0], lobes[:, 1], "o", mfc="none", mec="lime", ms=7, label="lattice lobes")
    circle = plt.Circle((cx, cy), setup.passband_radius_cpp, fill=False, ec="w", ls="--",
                        label="NA / lambda")
    ax.add_patch(circle)
    ax.set_title("hologram spectrum (log), cycles/px")
    ax.legend(loc="lower left", fontsize=8)
    axes[1].imshow(np.abs(field), cmap="gray")
    axes[1].set_title(f"refocused amplitude at Z = {z:.2f} um")
    resid = figs.get("residual_phase")
    if resid is not None:
        im = axes[2].imshow(resid, cmap="twilight", vmin=-math.pi, vmax=math.pi)
        fig.colorbar(im, ax=axes[2], fraction=0.046, label="rad")
    f0 = report.frames[0]
    axes[2].set_title(f"background phase after the fit (RMS {f0.residual_phase_rad:.3f} rad)")
    for a in axes[1:]:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(f"carrier ({cx:+.5f}, {cy:+.5f}) cycles/px, pixel {setup.pixel_um:.5f} um, "
                 f"curvature {setup.curvature_per_um:.3g} /um, decoded: {report.decoded}")
    return save_figure_png(fig, path, dpi=90)


def save_figure_png(fig: Any, path: str | os.PathLike[str], *, dpi: int = 90) -> Path:
    """Lay out a matplotlib figure, write it as PNG atomically and close it. Returns the path."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path
