"""A stress test of the tracker's motion limits: speeds, accelerations, stops, jumps, rotation.

:func:`stress_trajectories` builds the motions (all in the pattern frame, positions in um,
frames as the time unit) and :func:`run_track_stress` tracks simulated frames of each and
compares every pose with its truth. Frames of the fixed-angle motions come from one
:class:`holopose.simulate.canvas.CanvasSimulator` (the same physics as ``simulate_batch``,
about 90 ms a 768 x 768 frame with noise instead of 500 ms); the rotating one from
:func:`holopose.simulate.simulate_batch` itself.

The full run (``frames=None``) is 10,560 frames; ``frames`` scales every motion down to about
that many in all (each keeps at least 40). ``benchmarks/track_stress.py`` and
``holopose bench track-stress`` print the table.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose
from holopose.track.tracker import Tracker

__all__ = ["Motion", "stress_trajectories", "run_track_stress", "FULL_FRAMES",
           "STRESS_SHAPE", "WRONG_PERIODS"]

#: Frames of the full run.
FULL_FRAMES = 10_560
#: Frame size of the stress run (the smallest the code reader takes with margin: 52 periods).
STRESS_SHAPE = (768, 768)
#: An X or Y error above this many periods is a wrong pose (a period slip that was output).
WRONG_PERIODS = 0.5

_X0, _Y0, _ALPHA = 55_000.0, 55_000.0, 0.35
_REACH_UM = 560.0


@dataclass
class Motion:
    """One motion of the stress test: its poses (um, rad) and what it exercises."""

    name: str
    what: str
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    alpha: np.ndarray | None = None     # None: the canvas angle throughout
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.x)

    def poses(self) -> list[Pose]:
        a = np.full(self.frames, _ALPHA) if self.alpha is None else self.alpha
        return [Pose(x_um=float(x), y_um=float(y), z_um=float(z), alpha_rad=float(t))
                for x, y, z, t in zip(self.x, self.y, self.z, a)]

    def speed_acc(self, period_um: float) -> tuple[float, float]:
        """Largest speed (periods/frame) and acceleration (periods/frame^2), excluding jumps
        (steps above 3 periods)."""
        v = np.hypot(np.diff(self.x), np.diff(self.y)) / period_um
        keep = v <= 3
        vmax = float(v[keep].max()) if keep.any() else 0.0
        dv = np.stack([np.diff(self.x, 2), np.diff(self.y, 2)])
        a = np.hypot(*dv) / period_um
        ok = keep[1:] & keep[:-1]
        amax = float(a[ok].max()) if ok.any() else 0.0
        return vmax, amax


def _trapezoid(distance: float, v_max: float, a_max: float) -> np.ndarray:
    """Positions (from 0 to ``distance``) of a point-to-point move, frame by frame, with a
    trapezoidal (or triangular) speed profile; units of distance, per frame."""
    t_acc = v_max / a_max
    if a_max * t_acc ** 2 > distance:              # triangular
        t_acc = math.sqrt(distance / a_max)
        v_max = a_max * t_acc
    t_flat = (distance - a_max * t_acc ** 2) / v_max
    total = 2 * t_acc + t_flat
    n = max(1, int(math.ceil(total)))
    t = np.linspace(0, total, n + 1)[1:]
    s = np.where(t < t_acc, 0.5 * a_max * t ** 2,
                 np.where(t < t_acc + t_flat, 0.5 * a_max * t_acc ** 2 + v_max * (t - t_acc),
                          distance - 0.5 * a_max * np.clip(total - t, 0, None) ** 2))
    return s


def _hexapod(n: int, rng: np.random.Generator, p: float, v_max: float, a_max: float,
             stop_abruptly: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point-to-point moves to random targets in the box (any direction), trapezoidal speed
    profiles (v_max periods/frame, a_max periods/frame^2), dwells of 0-8 frames, Z moves of
    up to +-30 um (0.1 um per um of travel); ``stop_abruptly``: each move ends at full speed
    (an emergency stop: the speed drops to 0 in one frame)."""
    xs, ys, zs = [0.0], [0.0], [0.0]
    while len(xs) < n:
        tx, ty = rng.uniform(-_REACH_UM, _REACH_UM, 2)
        dx, dy = tx - xs[-1], ty - ys[-1]
        dist = math.hypot(dx, dy)
        if dist < 5 * p:
            continue
        # Z moves with the stage, at most 0.1 um per um of travel, within +-30 um
        dz = float(np.clip(rng.uniform(-30, 30) - zs[-1], -0.1 * dist, 0.1 * dist))
        if stop_abruptly:
            # accelerate to full speed, cruise, stop dead somewhere on the way
            t_acc = v_max / a_max
            steps = int(rng.integers(int(t_acc) + 5, int(t_acc) + 40))
            t = np.arange(1, steps + 1, dtype=float)
            s = np.where(t < t_acc, 0.5 * a_max * p * t ** 2,
                         0.5 * a_max * p * t_acc ** 2 + v_max * p * (t - t_acc))
            s = s[s < dist]
        else:
            s = _trapezoid(dist, v_max * p, a_max * p)
        frac = s / dist
        zt = zs[-1] + dz * frac
        xs += list(xs[-1] + dx * frac)
        ys += list(ys[-1] + dy * frac)
        zs += list(zt)
        dwell = int(rng.integers(0, 9))
        xs += [xs[-1]] * dwell
        ys += [ys[-1]] * dwell
        zs += [zs[-1]] * dwell
    return np.array(xs[:n]), np.array(ys[:n]), np.array(zs[:n])


def stress_trajectories(period_um: float = 9.0, *, frames: int | None = None, seed: int = 0
                        ) -> list[Motion]:
    """The motions of the stress test (positions about the canvas centre, um; Z in um).

    Args:
        period_um: the pattern period, um.
        frames: about this many frames in all (None: the full run, :data:`FULL_FRAMES`).
        seed: the random targets, directions and jumps.
    """
    p = period_um
    scale = 1.0 if frames is None else max(0.0, frames / FULL_FRAMES)
    rng = np.random.default_rng(seed)

    def count(n: int) -> int:
        return max(40, int(round(n * scale)))

    out: list[Motion] = []
    n = count(400)
    k = np.arange(n)
    out.append(Motion("still", "at rest, Z = 5 um", np.zeros(n), np.zeros(n),
                      np.full(n, 5.0)))
    radius = 540.0
    for v in (0.5, 1.0, 1.5, 2.0):
        n = count(1000)
        k = np.arange(n)
        phi = v * p / radius * k + rng.uniform(0, 2 * math.pi)
        out.append(Motion(f"constant {v:g} P/frame", f"constant speed {v:g} periods/frame on a "
                          f"circle of {radius:.0f} um (every direction; centripetal "
                          f"{(v * p) ** 2 / radius / p:.3f} P/frame^2), Z +-20 um slowly",
                          radius * np.cos(phi), radius * np.sin(phi),
                          20 * np.sin(2 * math.pi * k / 400)))
    x, y, z = _hexapod(count(2000), rng, p, 1.5, 0.2)
    out.append(Motion("hexapod 1.5 P/f, 0.2 P/f^2", "point-to-point moves in any direction, "
                      "up to 1.5 periods/frame and 0.2 periods/frame^2 (trapezoids), dwells, "
                      "Z moves", x, y, z))
    x, y, z = _hexapod(count(1000), rng, p, 2.0, 0.3)
    out.append(Motion("hexapod 2 P/f, 0.3 P/f^2", "as above, up to 2 periods/frame and "
                      "0.3 periods/frame^2", x, y, z))
    # reversals: each axis back and forth (x = A cos(w k), y = A sin(0.9 w k)), together at
    # most 1.5 periods/frame and 0.2 periods/frame^2: the direction turns continuously
    n = count(1000)
    k = np.arange(n)
    v_pk, a_pk = 1.5 * p / math.sqrt(2), 0.2 * p / math.sqrt(2)
    amp, w = v_pk ** 2 / a_pk, a_pk / v_pk
    out.append(Motion("reversals", f"back and forth on both axes (x = A cos wk, y = A sin "
                      f"0.9wk, A = {amp:.0f} um), up to 1.5 periods/frame and 0.2 "
                      f"periods/frame^2, Z +-10 um", amp * np.cos(w * k),
                      amp * np.sin(0.9 * w * k), 10 * np.sin(2 * math.pi * k / 250)))
    x, y, z = _hexapod(count(1000), rng, p, 1.5, 0.2, stop_abruptly=True)
    out.append(Motion("emergency stops", "accelerate at 0.2 periods/frame^2 to 1.5 "
                      "periods/frame, then stop dead in one frame; dwell; again", x, y, z))
    # jumps: a slow drift and a sudden jump every 50 frames, exact multiples of a period
    # (the worst case: the fine phases do not see them) among others
    n = count(1000)
    k = np.arange(n)
    # a drift of 0.1 periods/frame back and forth over 250 um, and 0.05 along y
    tri = 250.0 * (2 / math.pi) * np.arcsin(np.sin(2 * math.pi * k * 0.9 / 1000.0))
    xs, ys = tri.copy(), 0.5 * tri
    sizes = [p, 3 * p, 6 * p, 0.5 * p, 2 * p, 12 * p, 1.5 * p, 30.0, 45.0, 4.5]
    dirs = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1)]
    jumps = 0
    for j, start in enumerate(range(50, n, 50)):
        size, d = sizes[j % len(sizes)], dirs[j % len(dirs)]
        sign = 1 if (j // len(dirs)) % 2 == 0 else -1
        xs[start:] += sign * size * d[0]
        ys[start:] += sign * size * d[1]
        jumps += 1
    out.append(Motion("jumps", "drift 0.1 periods/frame; a sudden jump every 50 frames of "
                      "1, 3, 6, 0.5, 2, 12, 1.5 periods, 30, 45, 4.5 um (x, y, diagonal)",
                      xs - xs.mean(), ys - ys.mean(), np.full(n, -12.0),
                      details={"jumps": jumps}))
    # rotation (the real simulator): the rate ramps from 0 to 0.06 rad/frame, past the limit
    n = count(160) if frames is None else max(40, min(160, count(160)))
    k = np.arange(n)
    rate = 0.06 * k / max(1, n - 1)
    alpha = _ALPHA + np.cumsum(rate)
    out.append(Motion("rotation", "alpha rate ramping 0 to 0.06 rad/frame (the tracker "
                      "follows up to 0.05), drift 0.3 periods/frame", 0.3 * p * k - 0.15 * p * n,
                      np.zeros(n), np.full(n, 8.0), alpha=alpha))
    for m in out:
        reach = max(float(np.abs(m.x).max()), float(np.abs(m.y).max()))
        assert reach <= _REACH_UM + 50, (m.name, reach)
    return out


def run_track_stress(setup: SetUp | None = None, *, frames: int | None = None, seed: int = 0,
                     progress: bool = True, only: list[str] | None = None
                     ) -> dict[str, Any]:
    """Track every motion of :func:`stress_trajectories` and compare with the truth.

    Args:
        setup: the set-up (default ``SetUp.default()``), at :data:`STRESS_SHAPE`.
        frames: about this many frames in all (None: the full run).
        seed: motions and camera noise.
        progress: print one line per motion as it finishes.
        only: names of the motions to run (default all).

    Returns:
        {"rows": one dict per motion (frames, tracked/remeasured/lost shares, errors, wrong
        poses, slips caught, re-measurement reasons, speed and acceleration reached), "frames",
        "seconds"}.
    """
    from holopose.simulate.canvas import CanvasSimulator
    from holopose.simulate.hologram import simulate_batch
    base = SetUp.default() if setup is None else setup
    s = base.replace(shape=STRESS_SHAPE)
    p = s.pattern.period_um
    motions = stress_trajectories(p, frames=frames, seed=seed)
    if only:
        motions = [m for m in motions if m.name in only]
    t_start = time.perf_counter()
    canvas = None
    rows = []
    total = 0
    for mi, m in enumerate(motions):
        if m.alpha is None and canvas is None:
            canvas = CanvasSimulator(s, x0_um=_X0, y0_um=_Y0, alpha_rad=_ALPHA,
                                     reach_um=_REACH_UM + 60, max_z_um=45)
        tracker = Tracker(s)
        err_xy, err_z, modes, track_ms = [], [], [], []
        wrong = 0
        for k, pose in enumerate(m.poses()):
            frame_seed = seed * 1_000_003 + mi * 100_000 + k
            x, y = pose.x_um + _X0, pose.y_um + _Y0
            if m.alpha is None:
                img = canvas.frame(x, y, pose.z_um, seed=frame_seed)
            else:
                img = simulate_batch(s, [Pose(x_um=x, y_um=y, z_um=pose.z_um,
                                              alpha_rad=pose.alpha_rad)],
                                     seed=frame_seed)[0].numpy()
            r = tracker.update(img, index=k)
            modes.append(r.mode)
            if r.mode in ("track", "reread"):
                track_ms.append(r.time_ms)
            if r.decoded:
                ex, ey = r.x_um - x, r.y_um - y
                err_xy.append(max(abs(ex), abs(ey)))
                err_z.append(abs(r.z_um - pose.z_um))
                if max(abs(ex), abs(ey)) > WRONG_PERIODS * p:
                    wrong += 1
        total += m.frames
        c = Counter(modes)
        vmax, amax = m.speed_acc(p)
        reasons = {k: v for k, v in tracker.remeasures.items() if v}
        exy = np.array(err_xy) if err_xy else np.array([math.nan])
        ez = np.array(err_z) if err_z else np.array([math.nan])
        row = {"motion": m.name, "what": m.what, "frames": m.frames,
               "v_max_periods": vmax, "a_max_periods": amax,
               "tracked": (c["track"] + c["reread"]) / m.frames,
               "remeasured": c["acquire"] / m.frames, "lost": c["lost"] / m.frames,
               "xy_rms_um": float(np.sqrt(np.mean(exy ** 2))), "xy_max_um": float(exy.max()),
               "z_rms_um": float(np.sqrt(np.mean(ez ** 2))), "z_max_um": float(ez.max()),
               "wrong": wrong, "slips_caught": tracker.slips_caught, "reasons": reasons,
               "track_ms_median": float(np.median(track_ms)) if track_ms else math.nan}
        rows.append(row)
        if progress:
            print(f"{m.name}: {m.frames} frames, tracked {100 * row['tracked']:.1f} %, "
                  f"re-measured {100 * row['remeasured']:.1f} %, wrong {wrong}, "
                  f"X/Y max {row['xy_max_um']:.4f} um, reasons {reasons} "
                  f"({time.perf_counter() - t_start:.0f} s)", flush=True)
    return {"rows": rows, "frames": total, "seconds": time.perf_counter() - t_start,
            "shape": STRESS_SHAPE, "seed": seed}


def stress_table(result: dict[str, Any]) -> str:
    """The stress result as a Markdown table."""
    lines = ["| motion | frames | max speed (P/frame) | max accel. (P/frame^2) | tracked | "
             "re-measured | lost | X/Y error RMS / max (um) | Z error RMS / max (um) | wrong "
             "| slips caught | re-measured because |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in result["rows"]:
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(r["reasons"].items(),
                                                         key=lambda kv: -kv[1]))
        lines.append(f"| {r['motion']} | {r['frames']} | {r['v_max_periods']:.2f} | "
                     f"{r['a_max_periods']:.3f} | {100 * r['tracked']:.2f} % | "
                     f"{100 * r['remeasured']:.2f} % | {100 * r['lost']:.2f} % | "
                     f"{r['xy_rms_um']:.4f} / {r['xy_max_um']:.4f} | "
                     f"{r['z_rms_um']:.3f} / {r['z_max_um']:.3f} | {r['wrong']} | "
                     f"{r['slips_caught']} | {reasons} |")
    return "\n".join(lines)
