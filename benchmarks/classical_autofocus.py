"""Classical autofocus accuracy and time over a +-250 um search on simulated holograms.

    .venv/bin/python benchmarks/classical_autofocus.py [DATASET.h5] [--n 12]

Default: holograms simulated here with random poses, Z in -90..90 um (so the search range holds
Talbot self-images on both sides). Prints one JSON record with the errors of every criterion.
"""
import argparse
import json

import h5py
import numpy as np
import torch

import holopose as hp
from holopose.focus import autofocus
from holopose.simulate.dataset import DatasetSpec, sample_poses

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--criteria", default="binary-coherence,gradient-tamura,gradient-gini")
    args = ap.parse_args()
    setup = hp.SetUp.default()
    if args.dataset:
        with h5py.File(args.dataset) as f:
            frames = f["holograms"][:args.n]
            z_true = f["poses"]["z_um"][:args.n]
    else:
        poses = sample_poses(setup, DatasetSpec(args.n, (-90.0, 90.0), seed=77))
        frames = [hp.simulate_hologram(setup, p, seed=k) for k, p in enumerate(poses)]
        z_true = np.array([p.z_um for p in poses])
    out = {"n": len(z_true), "search_um": [-250, 250], "threads": torch.get_num_threads(),
           "criteria": {}}
    for name in args.criteria.split(","):
        errs, times = [], []
        for h, z in zip(frames, z_true):
            r = autofocus(h, setup, z_range_um=(-250.0, 250.0), criterion=name)
            errs.append(r.z_um - z)
            times.append(r.time_ms)
        errs = np.abs(errs)
        out["criteria"][name] = {"mae_um": float(errs.mean()), "max_um": float(errs.max()),
                                 "within_0.2um": int((errs < 0.2).sum()),
                                 "median_time_ms": float(np.median(times))}
    print(json.dumps(out, indent=1))
