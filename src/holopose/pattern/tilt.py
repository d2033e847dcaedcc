"""The out-of-plane tilt that a decoded lattice's distortion shows."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["lattice_tilt"]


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
