"""The stress benchmark's parts: the canvas simulator agrees with simulate_batch, and the
motions are what the table says (speeds, accelerations, frame counts)."""
from __future__ import annotations

import numpy as np
import pytest

import holopose as hp
from holopose.simulate.canvas import CanvasSimulator
from holopose.simulate.hologram import simulate_batch
from holopose.track.stress import FULL_FRAMES, stress_table, stress_trajectories

SMALL = hp.SetUp.default().replace(shape=(768, 768))


def test_canvas_frames_agree_with_simulate_batch():
    sim = CanvasSimulator(SMALL, x0_um=40_000.0, y0_um=61_000.0, alpha_rad=-0.8,
                          reach_um=60.0, max_z_um=30.0)
    assert sim.check_kernel() < 1e-5
    for x, y, z in ((40_000.0, 61_000.0, 0.0), (40_031.7, 60_952.2, 25.0),
                    (39_955.5, 61_040.1, -30.0)):
        a = sim.frame(x, y, z, noise=False).astype(np.float64)
        b = simulate_batch(SMALL, [hp.Pose(x_um=x, y_um=y, z_um=z, alpha_rad=-0.8)],
                           noise=False)[0].numpy()
        assert np.abs(a - b).max() <= 1.0 and np.abs(a - b).mean() < 0.1
    noisy = sim.frame(40_000.0, 61_000.0, 5.0, seed=1)
    assert noisy.dtype == np.uint8 and np.array_equal(noisy, sim.frame(40_000.0, 61_000.0, 5.0,
                                                                        seed=1))
    with pytest.raises(ValueError, match="beyond the canvas"):
        sim.frame(40_100.0, 61_000.0, 0.0)


def test_stress_motions_reach_what_the_table_says():
    motions = stress_trajectories()
    assert sum(m.frames for m in motions) == FULL_FRAMES >= 10_000
    by = {m.name: m for m in motions}
    p = 9.0
    for v in (0.5, 1.0, 1.5, 2.0):
        vmax, amax = by[f"constant {v:g} P/frame"].speed_acc(p)
        assert vmax == pytest.approx(v, rel=0.01) and amax < 0.07
    vmax, amax = by["hexapod 1.5 P/f, 0.2 P/f^2"].speed_acc(p)
    assert vmax == pytest.approx(1.5, rel=0.01) and amax <= 0.2 + 1e-6
    vmax, amax = by["hexapod 2 P/f, 0.3 P/f^2"].speed_acc(p)
    assert vmax == pytest.approx(2.0, rel=0.01) and amax <= 0.3 + 1e-6
    vmax, amax = by["reversals"].speed_acc(p)
    assert vmax <= 1.5 and amax <= 0.2
    rot = np.diff(by["rotation"].alpha)
    assert rot.max() == pytest.approx(0.06, rel=0.02)
    quick = stress_trajectories(frames=600)
    assert all(m.frames >= 40 for m in quick) and sum(m.frames for m in quick) < 700
    row = {"motion": "m", "frames": 3, "v_max_periods": 1.0, "a_max_periods": 0.1,
           "tracked": 1.0, "remeasured": 0.0, "lost": 0.0, "xy_rms_um": 0.001,
           "xy_max_um": 0.002, "z_rms_um": 0.01, "z_max_um": 0.02, "wrong": 0,
           "slips_caught": 0, "reasons": {"start": 1}}
    assert "| m | 3 | 1.00 | 0.100 | 100.00 % |" in stress_table({"rows": [row]})
