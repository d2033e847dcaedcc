"""What JPEG compression costs a hologram: Z and X/Y errors of ``measure_pose`` against quality.

    python benchmarks/jpeg_quality.py --frames 3 --qualities 95 90 75

Each frame: the default 1024 x 1024 set-up, a random pose (Z uniform in -60..60 um), camera
noise; saved as JPEG by Pillow at each quality, read back with ``holopose.io.read_image`` and
measured. Prints one line a frame and quality, then the medians and maxima.
"""
from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

import holopose as hp
from holopose.io import read_image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--qualities", type=int, nargs="+", default=[95, 90, 75])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    setup = hp.SetUp.default()
    rng = np.random.default_rng(args.seed)
    rows: dict[int, list[tuple[float, float, bool]]] = {q: [] for q in args.qualities}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.frames):
            pose = hp.Pose(x_um=float(rng.uniform(3000, 60000)),
                           y_um=float(rng.uniform(3000, 60000)),
                           z_um=float(rng.uniform(-60, 60)),
                           alpha_rad=float(rng.uniform(-math.pi, math.pi)))
            holo = hp.simulate_hologram(setup, pose, seed=args.seed * 1000 + k)
            for q in args.qualities:
                path = Path(tmp) / f"h{k}_{q}.jpg"
                Image.fromarray(holo).save(path, quality=q)
                res = hp.measure_pose(read_image(path), setup)
                dz = abs(res.z_um - pose.z_um)
                dxy = math.hypot(res.x_um - pose.x_um, res.y_um - pose.y_um) * 1e3
                rows[q].append((dz, dxy, res.decoded))
                print(f"frame {k} quality {q}: decoded {res.decoded}, |dZ| {dz:.3f} um, "
                      f"|dXY| {dxy:.1f} nm", flush=True)
    print("\n| JPEG quality | decoded | \\|dZ\\| median / max (um) | \\|dXY\\| max (nm) |")
    print("| --- | --- | --- | --- |")
    for q, r in rows.items():
        dz = np.array([x[0] for x in r])
        dxy = np.array([x[1] for x in r if x[2]])
        print(f"| {q} | {sum(x[2] for x in r)}/{len(r)} | {np.median(dz):.3f} / {dz.max():.3f} "
              f"| {dxy.max() if len(dxy) else float('nan'):.1f} |")


if __name__ == "__main__":
    main()
