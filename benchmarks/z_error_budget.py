"""What limits the learned Z: the shipped model's error with one nuisance of the simulation
taken away at a time, on the same poses and the same crops.

    python benchmarks/z_error_budget.py --frames 120 --seed 77 --threads 2

Fresh poses are drawn like paper-test's (Z uniform in -70..70 um, X and Y anywhere in the
encoded area, |alpha| <= 0.07 rad, tilts up to 3 mrad) from their own seed, never from a
training, validation or test seed. Each pose is simulated as:

- ``as trained``: the paper-test conditions;
- ``no camera noise``: shot and read noise off (quantisation stays);
- ``alpha = 0, no tilt``: the pattern square to the camera;
- ``neither``: both of the above;
- ``neither, one XY``: also the same X, Y for every frame, so that only Z changes.

For each variant: the calibrated model's MAE and RMSE with one random 128 x 128 crop per frame
(the same corner in every variant) and with the 7 x 7 grid of crops (median), and the raw
network's one-crop MAE. The gap between a row and the first is what that nuisance costs the
network; what remains in the last row is the network's own floor at this training budget.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch
from tqdm import tqdm

import holopose as hp
from holopose.focus.estimate import crop_grid, random_crops
from holopose.simulate.dataset import DatasetSpec, sample_poses


def _variants(pose: hp.Pose, fixed_xy: tuple[float, float]) -> dict[str, tuple[hp.Pose, bool]]:
    square = dataclasses.replace(pose, alpha_rad=0.0, beta_rad=0.0, gamma_rad=0.0)
    return {"as trained": (pose, True),
            "no camera noise": (pose, False),
            "alpha = 0, no tilt": (square, True),
            "neither": (square, False),
            "neither, one XY": (dataclasses.replace(square, x_um=fixed_xy[0],
                                                    y_um=fixed_xy[1]), False)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--seed", type=int, default=77)
    ap.add_argument("--model", default="tinygedanken-1")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the per-frame errors here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    setup = hp.SetUp.default()
    model = hp.load_model(args.model)
    spec = DatasetSpec(args.frames, (-70.0, 70.0), seed=args.seed)
    poses = sample_poses(setup, spec)
    fixed_xy = (poses[0].x_um, poses[0].y_um)
    grid = crop_grid(setup.shape, 128, 7)
    names = list(_variants(poses[0], fixed_xy))
    err = {n: {"one": [], "one_raw": [], "grid": []} for n in names}
    t0 = time.perf_counter()
    for i, pose in enumerate(tqdm(poses, desc="frames", unit="frame")):
        corner = random_crops(setup.shape, 128, 1, seed=args.seed * 100_003 + i)[0]
        for name, (p, noise) in _variants(pose, fixed_xy).items():
            holo = hp.simulate_hologram(setup, p, seed=args.seed * 100_003 + i, noise=noise)
            crops = np.stack([holo[r:r + 128, c:c + 128] for r, c in [corner, *grid]])
            with torch.inference_mode():
                z_cal = model.predict_crops(crops)
                z_raw = model.predict_crops(crops[:1], raw=True)
            err[name]["one"].append(float(z_cal[0] - p.z_um))
            err[name]["one_raw"].append(float(z_raw[0] - p.z_um))
            err[name]["grid"].append(float(np.median(z_cal[1:]) - p.z_um))
    print(f"\n{args.frames} frames, model {args.model}, seed {args.seed}, "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("| simulation | one crop MAE / RMSE (um) | 7 x 7 crops MAE / RMSE (um) | one crop MAE, "
          "uncalibrated (um) |\n| --- | --- | --- | --- |")
    for name in names:
        one, grd, raw = (np.abs(err[name][k]) for k in ("one", "grid", "one_raw"))
        print(f"| {name} | {one.mean():.2f} / {np.sqrt((one ** 2).mean()):.2f} | "
              f"{grd.mean():.2f} / {np.sqrt((grd ** 2).mean()):.2f} | {raw.mean():.2f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "errors_um": err}, fh)


if __name__ == "__main__":
    main()
