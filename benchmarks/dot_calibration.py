"""Z after `calibrate` on simulated instruments whose dots and spherical aberration it does not
know: one frame, and a 5-frame Z stack; Talbot and classical Z on held-out frames.

    python benchmarks/dot_calibration.py --instruments 5 --held-out 6 --seed 1 \
        --out dot_calibration.json

Each instrument has every real-frame effect (envelope, dust, astigmatism 0.6 rad at 30 deg,
the curvature, the real tilt) and 1 rad of spherical aberration, and its own dots:

- ``real-look``: the dots effect of holopose.simulate (a dark core, a bright rim, both raised);
- ``sloped``: the same with a 0.6 um sloped edge outside the rim (terraces), which the fitted
  model (a core and a rim) does not hold;
- ``random-k``: relief dots drawn at random (size 4-5.5 um, amplitude 0.3-0.9, relief
  0-0.8 rad, a rim of 0-1 um, a sloped edge of 0-0.6 um).

The base set-up given to calibrate is the default (uniform square 4.5 um dots, no aberrations).
Calibrated on one frame (Z = 110 um) and on a stack (Z = 94..126 um, steps of 8 um, not given),
then measured on ``--held-out`` frames elsewhere on the pattern (Z in 60..150 um) with
``measure_pose(check_z=True)``: the Talbot and classical errors against the label, their
difference, and the share of Talbot errors within 2 sigma. "uncalibrated": the same held-out
frames measured with the default set-up's optics known but its dots assumed.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np

import holopose as hp
from holopose.optics.setup import Aberrations
from holopose.pose.calibrate import calibrate_setup
from holopose.simulate import REAL_TILT_RAD, with_effects


def instruments(base: hp.SetUp, n: int, rng: np.random.Generator) -> dict[str, hp.SetUp]:
    optics = with_effects(base, ["envelope", "dust"]).replace(aberrations=Aberrations(
        spherical_rad=1.0, astigmatism_rad=0.6, astigmatism_angle_rad=0.5236))
    look = with_effects(base, "dots").pattern
    out = {"real-look": optics.replace(pattern=look),
           "sloped": optics.replace(pattern=dataclasses.replace(look, edge_width_um=0.6))}
    per_h = 1.0 / base.phase_per_height
    for k in range(max(0, n - 2)):
        size = rng.uniform(4.0, 5.5)
        rim = rng.uniform(0.0, 1.0) if rng.random() < 0.75 else 0.0
        edge = rng.uniform(0.0, min(0.6, size / 2 - rim - 0.2))
        out[f"random-{k}"] = optics.replace(pattern=dataclasses.replace(
            base.pattern, dot_size_um=size, dot_amplitude=rng.uniform(0.3, 0.9),
            dot_height_um=rng.uniform(0.0, 0.8) * per_h, rim_width_um=rim,
            rim_amplitude=rng.uniform(0.8, 1.3), rim_height_um=rng.uniform(0.0, 0.8) * per_h,
            edge_width_um=edge))
    return dict(list(out.items())[:n])


def _pose(rng: np.random.Generator, length: float, z: float) -> hp.Pose:
    t = rng.uniform(-1, 1, 2) * REAL_TILT_RAD
    return hp.Pose(x_um=rng.uniform(2000, length - 2000), y_um=rng.uniform(2000, length - 2000),
                   z_um=z, alpha_rad=rng.uniform(-math.pi, math.pi), beta_rad=t[0],
                   gamma_rad=t[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--instruments", type=int, default=5)
    ap.add_argument("--held-out", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="dot_calibration.json")
    args = ap.parse_args()
    base = hp.SetUp.default()
    rng = np.random.default_rng(args.seed)
    length = base.pattern.sites_per_axis * base.pattern.period_um
    records = []
    for name, inst in instruments(base, args.instruments, rng).items():
        x0 = _pose(rng, length, 110.0)
        one = [hp.simulate_hologram(inst, x0, seed=1)]
        stack = [hp.simulate_hologram(inst, dataclasses.replace(x0, z_um=94.0 + 8 * k),
                                      seed=10 + k) for k in range(5)]
        held = [_pose(rng, length, rng.uniform(60, 150)) for _ in range(args.held_out)]
        held_holo = [hp.simulate_hologram(inst, p, seed=100 + k) for k, p in enumerate(held)]
        setups = {"uncalibrated": inst.replace(pattern=dataclasses.replace(
            base.pattern, focus_sigma_um=0.0))}
        for label, frames in (("one frame", one), ("stack", stack)):
            t0 = time.perf_counter()
            setup, rep = calibrate_setup(frames, period_um=9.0, code_bits=12, base=base)
            setups[label] = setup
            records.append({"instrument": name, "calibration": label, "seconds":
                            time.perf_counter() - t0, "dots": rep.dots.get("parameters"),
                            "model": rep.dots.get("model"),
                            "focus_sigma_um": setup.pattern.focus_sigma_um,
                            "spherical_rad": setup.aberrations.spherical_rad,
                            "spherical": rep.spherical,
                            "warnings": list(rep.warnings)})
            print(json.dumps(records[-1]), flush=True)
        for label, setup in setups.items():
            for p, holo in zip(held, held_holo):
                res = hp.measure_pose(holo, setup, check_z=True)
                rec = {"instrument": name, "setup": label, "z_true": p.z_um,
                       "talbot_err": res.z_um - p.z_um, "classical_err": res.z_check_um - p.z_um,
                       "sigma": res.sigma_z_um, "classical_sigma": res.z_check_sigma_um,
                       "disagree": res.z_disagree, "decoded": res.decoded}
                records.append(rec)
                print(json.dumps(rec), flush=True)
    with open(args.out, "w") as fh:
        json.dump(records, fh, indent=1)
    print(table(records))


def table(records: list[dict]) -> str:
    rows = [r for r in records if "setup" in r]
    lines = ["| instrument | set-up | held-out | Talbot |dZ| max (um) | classical |dZ| max (um) | "
             "|Talbot - classical| max (um) | Talbot within 2 sigma | median sigma (um) | "
             "z_disagree |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in dict.fromkeys(r["instrument"] for r in rows):
        for label in ("uncalibrated", "one frame", "stack"):
            rs = [r for r in rows if r["instrument"] == name and r["setup"] == label]
            if not rs:
                continue
            t = np.array([r["talbot_err"] for r in rs])
            c = np.array([r["classical_err"] for r in rs])
            s = np.array([r["sigma"] for r in rs])
            lines.append(f"| {name} | {label} | {len(rs)} | {np.abs(t).max():.2f} | "
                         f"{np.abs(c).max():.2f} | {np.abs(t - c).max():.2f} | "
                         f"{100 * np.mean(np.abs(t) <= 2 * s):.0f} % | {np.median(s):.2f} | "
                         f"{sum(r['disagree'] for r in rs)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
