"""How the Z estimate depends on the pattern's in-plane angle alpha.

    python benchmarks/z_vs_alpha.py --per-angle 6 --seed 5

The shipped tinygedanken-1 was trained on the paper's recipe, whose holograms keep
|alpha| <= 0.07 rad. This measures its error (default protocol, 7 x 7 crops) against alpha on
simulated 1024 x 1024 holograms (Z uniform in +-70 um, X, Y uniform, tilts 0), beside the
classical autofocus on the same frames. Prints a Markdown table of median and max |error|.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-angle", type=int, default=6)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--angles", default="0,0.035,0.07,0.1,0.2,0.5,1.5,3.0")
    ap.add_argument("--model", default="tinygedanken-1")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from holopose.focus import estimate_z
    from holopose.optics.setup import SetUp
    from holopose.pattern import Pose
    from holopose.simulate.hologram import simulate_hologram

    setup = SetUp.default()
    p, length = setup.pattern.period_um, setup.pattern.sites_per_axis
    rng = np.random.default_rng(args.seed)
    print(f"| alpha (rad) | {args.model} median / max abs error (um) | classical median / max "
          f"(um) |\n| --- | --- | --- |")
    for alpha in (float(a) for a in args.angles.split(",")):
        net, classical = [], []
        for _ in range(args.per_angle):
            u = rng.uniform(size=4)
            pose = Pose(x_um=(100 + u[0] * (length - 200)) * p,
                        y_um=(100 + u[1] * (length - 200)) * p, z_um=-70 + 140 * u[2],
                        alpha_rad=alpha)
            holo = simulate_hologram(setup, pose, seed=int(u[3] * 2 ** 31))
            net.append(abs(float(estimate_z(holo, setup, method=args.model)) - pose.z_um))
            classical.append(abs(float(estimate_z(holo, setup, method="classical",
                                                  z_range_um=(-80.0, 80.0))) - pose.z_um))
        print(f"| {alpha:g} | {np.median(net):.2f} / {max(net):.2f} | "
              f"{np.median(classical):.3f} / {max(classical):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
