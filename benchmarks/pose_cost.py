"""Cost of ``measure_pose`` and of a tracked frame against one FFT of the frame's size.

    python benchmarks/pose_cost.py [--sizes 768 1024 1536 2048] [--frames 6] [--repeats 3]
                                   [--threads 2] [--seed 0] [--json out.json]

For each size N (square N x N frames, the default set-up with ``shape=(N, N)``), the frames of
a short Lissajous path with small moves (``holopose.demo.lissajous_poses(200)[:frames]``,
about 2 um and 1 um of Z a frame) are simulated once, then, ``repeats`` times over the path:

- (a) one complex FFT: ``torch.fft.fft2`` of a complex64 N x N tensor;
- (b) ``measure_pose(frame, setup)`` (Talbot Z, no prior; its grids are built in each call,
  as a user of the function pays them);
- (c) one tracked frame: ``Tracker.update`` of a tracker that has locked on (its first two
  frames, the absolute acquisitions, are not timed; ``reread_every=0``, so every timed frame
  is a "track" frame: the lattice lobes alone);

interleaved frame by frame (a, b, c, a, b, c, ...), so that a load that changes during the run
weighs on all three alike. The table gives the medians and the multiples of (a); a second
table gives ``measure_pose``'s own stages (``times_ms``; "grids" is the rest of its total:
building the lobe and side-band grids for the frame's shape). Timings are wall-clock and are
as noisy as the machine is busy.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

import torch


def _simulate(setup, poses, seed: int) -> list:
    from holopose.simulate.hologram import simulate_hologram
    return [simulate_hologram(setup, p, seed=seed + k) for k, p in enumerate(poses)]


def bench_size(n: int, *, frames: int, repeats: int, seed: int) -> dict:
    from holopose.demo import lissajous_poses
    from holopose.optics.offaxis import sideband_crop_shape
    from holopose.optics.setup import SetUp
    from holopose.pose.measure import measure_pose
    from holopose.track.tracker import Tracker

    setup = SetUp.default().replace(shape=(n, n))
    poses = lissajous_poses(200)[:frames]
    t0 = time.perf_counter()
    holos = _simulate(setup, poses, seed)
    sim_s = time.perf_counter() - t0
    x = torch.randn(n, n, dtype=torch.complex64)
    for _ in range(3):
        torch.fft.fft2(x)
    measure_pose(holos[0], setup)                   # warm-up (first-call allocations)

    fft_s, measure_s, track_s = [], [], []
    stages: dict[str, list[float]] = {}
    modes: dict[str, int] = {}
    worst = {"xy_nm": 0.0, "z_um": 0.0, "measure_decoded": 0, "measure_calls": 0}
    for _ in range(repeats):
        tracker = Tracker(setup, reread_every=0)
        for k in range(2):                          # the two acquisitions: lock on
            tracker.update(holos[k], index=k)
        for k, (holo, pose) in enumerate(zip(holos, poses)):
            t = time.perf_counter()
            torch.fft.fft2(x)
            fft_s.append(time.perf_counter() - t)
            t = time.perf_counter()
            m = measure_pose(holo, setup)
            measure_s.append(time.perf_counter() - t)
            worst["measure_calls"] += 1
            worst["measure_decoded"] += int(m.decoded)
            if m.decoded:
                worst["xy_nm"] = max(worst["xy_nm"], 1e3 * abs(m.x_um - pose.x_um),
                                     1e3 * abs(m.y_um - pose.y_um))
                worst["z_um"] = max(worst["z_um"], abs(m.z_um - pose.z_um))
            parts = dict(m.times_ms)
            parts["grids"] = parts["total"] - sum(v for key, v in parts.items()
                                                  if key != "total")
            for key, v in parts.items():
                stages.setdefault(key, []).append(v)
            if k < 2:
                continue
            t = time.perf_counter()
            r = tracker.update(holo, index=k)
            dt = time.perf_counter() - t
            modes[r.mode] = modes.get(r.mode, 0) + 1
            if r.mode == "track":
                track_s.append(dt)
            if r.decoded:
                worst["xy_nm"] = max(worst["xy_nm"], 1e3 * abs(r.x_um - pose.x_um),
                                     1e3 * abs(r.y_um - pose.y_um))
                worst["z_um"] = max(worst["z_um"], abs(r.z_um - pose.z_um))
    fft = statistics.median(fft_s)
    meas = statistics.median(measure_s)
    track = statistics.median(track_s) if track_s else math.nan
    return {"size": n, "crop": list(sideband_crop_shape(setup)), "simulate_s": sim_s,
            "fft_ms": fft * 1e3, "measure_pose_ms": meas * 1e3, "measure_pose_x_fft": meas / fft,
            "track_ms": track * 1e3, "track_x_fft": track / fft,
            "samples": {"fft": len(fft_s), "measure_pose": len(measure_s), "track": len(track_s)},
            "tracker_modes": modes,
            "measure_pose_stages_ms": {k: statistics.median(v) for k, v in stages.items()},
            "max_error": worst}


def table(rows: list[dict]) -> str:
    lines = ["| size (px) | FFT (ms) | measure_pose (ms) | x FFT | tracked frame (ms) | x FFT |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['size']} x {r['size']} | {r['fft_ms']:.1f} | "
                     f"{r['measure_pose_ms']:.0f} | {r['measure_pose_x_fft']:.1f} | "
                     f"{r['track_ms']:.1f} | {r['track_x_fft']:.2f} |")
    return "\n".join(lines)


def stage_table(rows: list[dict]) -> str:
    keys = ["grids", "z", "reconstruct", "decode", "total"]
    lines = ["| size (px) | reduced grid | " + " | ".join(f"{k} (ms)" for k in keys) + " |",
             "| --- | --- | " + " | ".join("---" for _ in keys) + " |"]
    for r in rows:
        st = r["measure_pose_stages_ms"]
        lines.append(f"| {r['size']} | {r['crop'][0]} x {r['crop'][1]} | "
                     + " | ".join(f"{st.get(k, math.nan):.0f}" for k in keys) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[768, 1024, 1536, 2048])
    ap.add_argument("--frames", type=int, default=6, help="frames of the path per size (>= 3)")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the path")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    if args.frames < 3:
        ap.error("--frames must be >= 3 (two acquisitions, then tracked frames)")
    torch.set_num_threads(args.threads)
    load = [os.getloadavg()[0]]
    rows = []
    for n in args.sizes:
        row = bench_size(n, frames=args.frames, repeats=args.repeats, seed=args.seed)
        rows.append(row)
        print(f"{n}: {json.dumps(row)}", file=sys.stderr, flush=True)
    load.append(os.getloadavg()[0])
    print(f"threads: {torch.get_num_threads()} of {os.cpu_count()} CPUs, frames: {args.frames}, "
          f"repeats: {args.repeats}, seed: {args.seed}, 1-min load average at the start and "
          f"the end: {load[0]:.1f}, {load[1]:.1f}\n")
    print(table(rows))
    print()
    print(stage_table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "load_average": load, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
