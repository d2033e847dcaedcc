"""How far the classical Z sits from the Talbot Z when the set-up is right: the error of
`calibrate`'s spherical-aberration fit, which assumes the two agree.

    python benchmarks/z_gap_scatter.py --instruments 6 --frames 4 --seed 2 --out z_gap_scatter.json

`calibrate` fits a spherical aberration the lobes did not show by making the classical and the
Talbot Z agree on the calibration frames (`holopose.pose.calibrate._fit_spherical`). That holds
only if the two agree when the set-up is the instrument's. This script measures what they
differ by then: instruments drawn as `dot_calibration.py`'s random ones (relief dots with rims
and sloped edges, 1 rad of spherical aberration, astigmatism, envelope, dust), ``--frames``
frames each at random poses (Z in 60..150 um, the real tilt), each measured with the very
set-up that simulated it. Classical minus Talbot is then the gap's systematic error, which the
fitted spherical aberration, and so Z's definition, inherit (about 1.2 um of Talbot Z per um of
gap on the reference set-up). The classical Z is measured as the fit measures it: the whole
frame's, within 10 um of the Talbot Z. `autofocus(refine_criterion="binary-coherence")` in
place of the default gives the gap before the dust fix.

Use a seed other than the benchmark that checks the calibration (`dot_calibration.py` uses
seed 1) so the constant is not tuned on its test frames.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

import holopose as hp
from holopose.focus.search import autofocus
from holopose.pattern.lobes import LobeMeter

from dot_calibration import _pose, instruments


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--instruments", type=int, default=6)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--out", default="z_gap_scatter.json")
    args = ap.parse_args()
    base = hp.SetUp.default()
    rng = np.random.default_rng(args.seed)
    length = base.pattern.sites_per_axis * base.pattern.period_um
    # instruments() returns real-look and sloped first; only the random ones are drawn here
    drawn = instruments(base, args.instruments + 2, rng)
    records = []
    for name, inst in list(drawn.items())[2:]:
        for k in range(args.frames):
            pose = _pose(rng, length, float(rng.uniform(60, 150)))
            holo = hp.simulate_hologram(inst, pose, seed=1000 + k)
            lm = LobeMeter(inst, tuple(holo.shape)).measure(holo, z_prior_um=pose.z_um)
            # as calibrate's fit measures it (holopose.pose.calibrate._z_disagreement)
            zc = autofocus(holo, inst, z_range_um=(lm.z_um - 10.0, lm.z_um + 10.0)).z_um
            rec = {"instrument": name, "z_true": pose.z_um, "talbot_err": lm.z_um - pose.z_um,
                   "classical_err": zc - pose.z_um, "gap": zc - lm.z_um}
            records.append(rec)
            print(json.dumps(rec), flush=True)
    with open(args.out, "w") as fh:
        json.dump(records, fh, indent=1)
    gaps = np.array([r["gap"] for r in records])
    per = {n: float(np.mean([r["gap"] for r in records if r["instrument"] == n]))
           for n in dict.fromkeys(r["instrument"] for r in records)}
    print(f"classical - Talbot with the true set-up, {len(gaps)} frames: mean {gaps.mean():+.3f} "
          f"um, RMS {math.sqrt(float(np.mean(gaps ** 2))):.3f} um, max |gap| "
          f"{np.abs(gaps).max():.3f} um")
    print("mean per instrument (um): " + ", ".join(f"{n} {v:+.3f}" for n, v in per.items()))


if __name__ == "__main__":
    main()
