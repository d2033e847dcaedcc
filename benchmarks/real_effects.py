"""Z error of each method and the decode rate, with the real-frame effects on one at a time.

    python benchmarks/real_effects.py --frames 6 --seed 0 --out real_effects.json

For each variant (none, curvature only, each effect of holopose.simulate.REAL_EFFECTS alone,
the real tilt, all together), ``--frames`` poses (Z uniform in -90..90 um, alpha anywhere, X, Y
anywhere on the 12-bit pattern) are simulated on the full 1024 x 1024 default frame, and:

- talbot: ``measure_pose`` (Talbot-phase Z, then the code): Z error, refusals, decode rate;
- classical: ``estimate_z(method="classical")`` over -100..100 um: Z error.

The set-up given to the measurement is the simulating one (its curvature and aberrations are
known to it, as after a calibration); ``--blind-optics`` gives it the default's optics instead,
to see what an uncalibrated instrument does. Prints a table and writes the records as JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

import holopose as hp
from holopose.simulate import REAL_EFFECTS, REAL_TILT_RAD, with_effects


def variants(base: hp.SetUp) -> dict[str, tuple[hp.SetUp, float]]:
    out = {"none": (base.replace(curvature_per_um=0.0), 0.0), "curvature": (base, 0.0)}
    for name in REAL_EFFECTS:
        out[name] = (with_effects(base.replace(curvature_per_um=0.0), name), 0.0)
    out["tilt"] = (base.replace(curvature_per_um=0.0), REAL_TILT_RAD)
    out["all"] = (with_effects(base), REAL_TILT_RAD)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", default=None, help="variants to run")
    ap.add_argument("--no-classical", action="store_true")
    ap.add_argument("--blind-optics", action="store_true")
    ap.add_argument("--out", default="real_effects.json")
    args = ap.parse_args()
    base = hp.SetUp.default()
    rng = np.random.default_rng(args.seed)
    length = base.pattern.sites_per_axis * base.pattern.period_um
    poses = []
    for _ in range(args.frames):
        tilt = rng.uniform(-1, 1, 2)
        poses.append((rng.uniform(2000, length - 2000), rng.uniform(2000, length - 2000),
                      rng.uniform(-90, 90), rng.uniform(-math.pi, math.pi), tilt))
    records = []
    for name, (setup, tilt) in variants(base).items():
        if args.only and name not in args.only:
            continue
        meas_setup = setup
        if args.blind_optics:
            meas_setup = setup.replace(curvature_per_um=base.curvature_per_um,
                                       aberrations=base.aberrations)
        for k, (x, y, z, a, t) in enumerate(poses):
            pose = hp.Pose(x_um=x, y_um=y, z_um=z, alpha_rad=a, beta_rad=tilt * t[0],
                           gamma_rad=tilt * t[1])
            holo = hp.simulate_hologram(setup, pose, seed=args.seed * 1000 + k)
            t0 = time.perf_counter()
            res = hp.measure_pose(holo, meas_setup)
            rec = {"variant": name, "frame": k, "z_true": z,
                   "talbot_z": res.z_um, "decoded": res.decoded, "reason": res.reason,
                   "xy_err_um": (math.hypot(res.x_um - x, res.y_um - y) if res.decoded
                                 else math.nan), "talbot_s": time.perf_counter() - t0}
            if not args.no_classical:
                zc = float(hp.estimate_z(holo, meas_setup, method="classical",
                                         z_range_um=(-100.0, 100.0)))
                rec["classical_z"] = zc
            records.append(rec)
            print(json.dumps(rec), flush=True)
    print(f"\n| variant | talbot |dZ| median / max (um) | refused | decoded | "
          f"classical |dZ| median / max (um) | XY error max (nm) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in dict.fromkeys(r["variant"] for r in records):
        rs = [r for r in records if r["variant"] == name]
        dz = np.array([abs(r["talbot_z"] - r["z_true"]) for r in rs])
        ok = np.isfinite(dz)
        dc = np.array([abs(r.get("classical_z", math.nan) - r["z_true"]) for r in rs])
        xy = np.array([r["xy_err_um"] for r in rs if r["decoded"]])
        tal = (f"{np.median(dz[ok]):.3f} / {dz[ok].max():.3f}" if ok.any() else "-")
        cla = (f"{np.nanmedian(dc):.3f} / {np.nanmax(dc):.3f}" if np.isfinite(dc).any() else "-")
        print(f"| {name} | {tal} | {int((~ok).sum())}/{len(rs)} | "
              f"{sum(r['decoded'] for r in rs)}/{len(rs)} | {cla} | "
              f"{1e3 * xy.max() if len(xy) else float('nan'):.1f} |")
    with open(args.out, "w") as fh:
        json.dump(records, fh, indent=1)


if __name__ == "__main__":
    main()
