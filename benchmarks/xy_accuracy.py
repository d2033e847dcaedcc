"""Accuracy of X, Y and alpha on reconstructed simulated holograms at known poses.

    python benchmarks/xy_accuracy.py --n 200 --seed 7 --out runs/xy-accuracy.csv

Each hologram: the default set-up (1024 x 1024, camera noise), X and Y uniform over the encoded
area, alpha uniform over the full circle, Z uniform in +-70 um, tilts uniform in +-3 mrad. It is
demodulated with the set-up's carrier, refocused at its true Z and decoded. A second column set
decodes the noiseless in-focus intensity image of the same pose (shot noise at 400 photons per
background pixel). Writes one CSV row per hologram (flushed; the run resumes) and prints RMS and
max errors.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from _records import (POSE_COLUMNS, case_parser, error_summary, pose_errors, read_rows,
                      run_cases)


def main(argv: list[str] | None = None) -> int:
    args = case_parser(seed=7, out="runs/xy-accuracy.csv", threads=1).parse_args(argv)
    torch.set_num_threads(args.threads)
    from holopose.optics import reconstruct
    from holopose.optics.setup import SetUp
    from holopose.pattern import decode_pattern
    from holopose.simulate.hologram import simulate_hologram
    from holopose.simulate.views import render_view

    setup = SetUp.default()
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    fields = ["k", *POSE_COLUMNS, "holo_decoded", "holo_err_x_nm", "holo_err_y_nm", "holo_err_alpha_urad",
              "img_decoded", "img_err_x_nm", "img_err_y_nm", "img_err_alpha_urad"]

    def measure(row: dict, pose, seed: int) -> None:
        holo = simulate_hologram(setup, pose, seed=seed)
        field = reconstruct(holo, setup, pose.z_um, carrier_cpp=setup.carrier_cpp)
        view = render_view(setup, pose.replace(z_um=0.0), 1024, rng=np.random.default_rng(seed))
        for tag, data in (("holo", field), ("img", view.data)):
            r = decode_pattern(data, period_um=p, code_bits=bits)
            row[f"{tag}_decoded"] = int(r.decoded)
            (row[f"{tag}_err_x_nm"], row[f"{tag}_err_y_nm"],
             row[f"{tag}_err_alpha_urad"]) = pose_errors(r, pose)

    run_cases(args, setup, fields, f"xy_accuracy seed={args.seed} units: um, rad, nm, urad",
              measure)
    print(json.dumps(summarise(args.out), indent=1))
    return 0


def summarise(path: Path) -> dict:
    rows = read_rows(path)
    out: dict = {"n": len(rows)}
    for tag in ("holo", "img"):
        dec = [r for r in rows if r[f"{tag}_decoded"] == "1"]
        out[tag] = {"decoded": len(dec), **error_summary(
            [[float(r[f"{tag}_err_x_nm"]), float(r[f"{tag}_err_y_nm"])] for r in dec],
            [float(r[f"{tag}_err_alpha_urad"]) for r in dec])}
    return out


if __name__ == "__main__":
    sys.exit(main())
