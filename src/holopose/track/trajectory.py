"""Trajectories to track: pose sequences that simulated streams and the demo render."""
from __future__ import annotations

import math

import numpy as np

from holopose.pattern.frame import Pose

__all__ = ["lissajous_poses"]


def lissajous_poses(frames: int, *, x0_um: float = 55_000.0, y0_um: float = 55_000.0,
                    amplitude_um: float = 20.0, z_amplitude_um: float = 40.0,
                    alpha0_rad: float = 0.35, alpha_amplitude_rad: float = 0.25
                    ) -> list[Pose]:
    """A 3D Lissajous path (3:2 in X, Y; one slow period in Z) with an in-plane rotation.

    Frame k of ``frames`` is at t = 2 pi k / frames: X = x0 + A cos 3t, Y = y0 + A sin 2t,
    Z = Az sin t, alpha = alpha0 + Aa sin t, and a small fixed tilt (1, -0.5 mrad).
    """
    if not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    t = np.linspace(0, 2 * math.pi, int(frames), endpoint=False)
    return [Pose(x_um=x0_um + amplitude_um * math.sin(3 * ti + math.pi / 2),
                 y_um=y0_um + amplitude_um * math.sin(2 * ti),
                 z_um=z_amplitude_um * math.sin(ti),
                 alpha_rad=alpha0_rad + alpha_amplitude_rad * math.sin(ti),
                 beta_rad=0.001, gamma_rad=-0.0005) for ti in t]
