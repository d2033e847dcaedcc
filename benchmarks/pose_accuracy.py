"""Accuracy of the full absolute measurement (Talbot-phase Z, reduced reconstruction, code) on
simulated holograms at random poses; no prior of any kind.

    python benchmarks/pose_accuracy.py --n 200 --seed 31 --z-max-um 150 --out runs/pose.csv

Each hologram: the default set-up (1024 x 1024, camera noise), X and Y uniform over the encoded
area, alpha uniform over the full circle, tilts uniform in +-3 mrad, and Z uniform in
+-``--z-max-um`` (the poses of ``_records.random_hologram_pose``, with Z rescaled from its
+-70 um). Each frame goes through ``holopose.pose.spectral.AbsoluteMeter.measure``. Writes one
CSV row per hologram (flushed; the run resumes) and prints the decode rate, the errors and the
median time.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from _records import (POSE_COLUMNS, case_parser, error_summary, pose_errors, read_rows,
                      run_cases)


def main(argv: list[str] | None = None) -> int:
    ap = case_parser(seed=31, out="runs/pose-accuracy.csv", threads=2)
    ap.add_argument("--z-max-um", type=float, default=150.0)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from holopose.optics.setup import SetUp
    from holopose.pose.spectral import AbsoluteMeter
    from holopose.simulate.hologram import simulate_hologram

    setup = SetUp.default()
    meter = AbsoluteMeter(setup)
    fields = ["k", *POSE_COLUMNS, "decoded", "reason", "err_x_nm", "err_y_nm",
              "err_alpha_urad", "err_z_um", "sigma_z_um", "time_ms"]
    scale = args.z_max_um / 70.0

    def measure(row: dict, pose, seed: int) -> None:
        # The case's Z is drawn in +-70 um; rescaled here (the row is rewritten to match).
        pose = pose.replace(z_um=pose.z_um * scale)
        row["z_um"] = pose.z_um
        holo = simulate_hologram(setup, pose, seed=seed)
        t0 = time.perf_counter()
        r = meter.measure(holo)
        row["time_ms"] = (time.perf_counter() - t0) * 1e3
        row["decoded"], row["reason"] = int(r.decoded), r.reason
        row["err_x_nm"], row["err_y_nm"], row["err_alpha_urad"] = pose_errors(r, pose)
        row["err_z_um"], row["sigma_z_um"] = r.z_um - pose.z_um, r.sigma_z_um

    run_cases(args, setup, fields, f"pose_accuracy seed={args.seed} z_max_um={args.z_max_um} "
              "units: um, rad, nm, urad, ms", measure)
    print(json.dumps(summarise(args.out), indent=1))
    return 0


def summarise(path: Path) -> dict:
    rows = read_rows(path)
    dec = [r for r in rows if r["decoded"] == "1"]
    z = np.array([float(r["err_z_um"]) for r in rows if r["err_z_um"] not in ("", "nan")])
    zn = np.array([float(r["err_z_um"]) / float(r["sigma_z_um"]) for r in rows
                   if r["err_z_um"] not in ("", "nan")])
    return {"n": len(rows), "decoded": len(dec),
            "refusals": sorted({r["reason"][:60] for r in rows if r["decoded"] != "1"}),
            **error_summary([[float(r["err_x_nm"]), float(r["err_y_nm"])] for r in dec],
                            [float(r["err_alpha_urad"]) for r in dec]),
            "z_mae_um": float(np.abs(z).mean()), "z_rms_um": float(np.sqrt((z ** 2).mean())),
            "z_max_um": float(np.abs(z).max()),
            "z_error_over_sigma_rms": float(np.sqrt((zn ** 2).mean())),
            "time_ms_median": float(np.median([float(r["time_ms"]) for r in rows]))}


if __name__ == "__main__":
    sys.exit(main())
