"""Where a Z model's input crops lie in a frame: a covering grid, or random corners.

Estimation (:func:`holopose.focus.estimate_z`), calibration and evaluation place their crops
with these, so that a model is calibrated and evaluated on the crops it is used on.
"""
from __future__ import annotations

import numpy as np

__all__ = ["crop_grid", "random_crops"]


def crop_grid(shape: tuple[int, int], size: int, per_axis: int) -> list[tuple[int, int]]:
    """Top-left corners of a per_axis x per_axis grid of (size x size) crops covering a frame."""
    h, w = shape
    rows = np.linspace(0, h - size, per_axis).round().astype(int)
    cols = np.linspace(0, w - size, per_axis).round().astype(int)
    return [(int(r), int(c)) for r in rows for c in cols]


def random_crops(shape: tuple[int, int], size: int, n: int, seed: int | None
                 ) -> list[tuple[int, int]]:
    """Top-left corners of ``n`` (size x size) crops drawn uniformly inside a frame.

    ``seed`` is anything :func:`numpy.random.default_rng` takes (None, an integer, a sequence
    of integers): the same seed gives the same corners.
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    return [(int(rng.integers(0, h - size + 1)), int(rng.integers(0, w - size + 1)))
            for _ in range(n)]
