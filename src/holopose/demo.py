"""`holopose demo`, first version: a simulated trajectory, refocused frame by frame.

The pose pipeline issue turns this into the full demo (estimated Z, X, Y, alpha; report.html).
For now it shows the simulator and the refocusing identity on a Lissajous path: every frame is
refocused by its label Z and compared with the rendered in-focus field.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from holopose.io.writers import atomic_path, write_image
from holopose.optics import demodulate, propagate
from holopose.optics.setup import SetUp, atomic_write_bytes
from holopose.pattern.frame import Pose
from holopose.simulate.hologram import illumination_envelope, infocus_field, simulate_batch

__all__ = ["run_demo", "lissajous_poses", "field_correlation"]


def lissajous_poses(frames: int, *, x0_um: float = 55_000.0, y0_um: float = 55_000.0,
                    amplitude_um: float = 20.0, z_amplitude_um: float = 40.0) -> list[Pose]:
    """A 3:2 Lissajous path in X, Y with a slower sine in Z and a small rotation."""
    t = np.linspace(0, 2 * math.pi, frames, endpoint=False)
    return [Pose(x_um=x0_um + amplitude_um * math.sin(3 * ti + math.pi / 2),
                 y_um=y0_um + amplitude_um * math.sin(2 * ti),
                 z_um=z_amplitude_um * math.sin(ti), alpha_rad=0.05 + 0.01 * math.sin(ti),
                 beta_rad=0.001, gamma_rad=-0.0005) for ti in t]


def field_correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """|<a - mean a, b - mean b>| / (||a - mean a|| ||b - mean b||) for complex or real maps."""
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b.conj()).sum().abs() / (a.abs().norm() * b.abs().norm()))


def run_demo(out: str | os.PathLike[str], *, frames: int = 8, seed: int = 0,
             setup: SetUp | None = None, progress: bool = True) -> dict[str, Any]:
    """Simulate ``frames`` holograms on a Lissajous path, refocus each by its label, write
    holograms.tif, truth.csv, refocused.png, trajectory.png and summary.json into ``out``."""
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    setup = setup or SetUp.default()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    poses = lissajous_poses(frames)
    from tqdm.auto import tqdm
    holos, corr, amps = [], [], []
    h, w = setup.shape
    m = h // 4
    envelope = illumination_envelope(setup)
    for k, pose in enumerate(tqdm(poses, desc="demo", unit="frame", disable=not progress)):
        holo = simulate_batch(setup, [pose], seed=seed + k)[0].numpy().astype(np.uint8)
        holos.append(holo)
        field = propagate(demodulate(holo, setup), pose.z_um, setup).values
        truth = infocus_field(setup, pose) * envelope
        corr.append(field_correlation(field[m:-m, m:-m].abs(), truth[m:-m, m:-m].abs()))
        amps.append(field[m:-m, m:-m].abs().numpy())
    write_image(out / "holograms.tif", np.stack(holos))
    buf = io.StringIO()
    writer = csv.writer(buf)
    buf.write("# units: um, um, um, rad, rad, rad; amplitude correlation of the refocused field "
              "with the rendered in-focus field x illumination envelope (central half)\n")
    writer.writerow(["frame", "x_um", "y_um", "z_um", "alpha_rad", "beta_rad", "gamma_rad",
                     "refocus_correlation"])
    for k, (p, c) in enumerate(zip(poses, corr)):
        writer.writerow([k, f"{p.x_um:.4f}", f"{p.y_um:.4f}", f"{p.z_um:.4f}",
                         f"{p.alpha_rad:.6f}", f"{p.beta_rad:.6f}", f"{p.gamma_rad:.6f}",
                         f"{c:.5f}"])
    atomic_write_bytes(out / "truth.csv", buf.getvalue().encode())
    _plots(out, poses, amps, corr)
    summary = {"frames": frames, "setup": setup.to_dict(), "refocus_correlation_min": min(corr),
               "refocus_correlation_median": float(np.median(corr)),
               "files": ["holograms.tif", "truth.csv", "refocused.png", "trajectory.png",
                         "summary.json"]}
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    summary["summary"] = (f"demo: {frames} simulated holograms in {out}/; refocused by their "
                          f"label Z, amplitude correlation with the in-focus truth: min "
                          f"{min(corr):.4f}, median {np.median(corr):.4f}")
    return summary


def _plots(out: Path, poses: list[Pose], amps: list[np.ndarray], corr: list[float]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = min(len(amps), 8)
    fig, axes = plt.subplots(1, n, figsize=(2.2 * n, 2.6), squeeze=False)
    for k in range(n):
        ax = axes[0, k]
        ax.imshow(amps[k][:160, :160], cmap="gray")
        ax.set_title(f"Z={poses[k].z_um:+.1f} um\nr={corr[k]:.3f}", fontsize=8)
        ax.axis("off")
    fig.suptitle("refocused amplitude (by the label Z)", fontsize=9)
    fig.tight_layout()
    with atomic_path(out / "refocused.png") as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.5))
    a1.plot([p.x_um - poses[0].x_um for p in poses], [p.y_um - poses[0].y_um for p in poses],
            "o-")
    a1.set_xlabel("X - X0 (um)")
    a1.set_ylabel("Y - Y0 (um)")
    a1.invert_yaxis()
    a1.set_title("simulated path (y down)")
    a2.plot([p.z_um for p in poses], "o-")
    a2.set_xlabel("frame")
    a2.set_ylabel("Z (um)")
    fig.tight_layout()
    with atomic_path(out / "trajectory.png") as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
