"""Learned XY against the classical decoder, on the same simulated holograms (issue 4, table).

    python benchmarks/xy_learned.py --model xynet-1 --n 200 --seed 21 --out runs/xy-learned.csv

Each hologram: the default set-up's 1024 x 1024 frame (camera noise), X and Y uniform over the
encoded area, alpha uniform over the full circle, Z uniform in +-70 um, tilts uniform in
+-3 mrad; every method gets its centre 768 x 768 window (the paper's input size), whose centre
pixel's pose is the truth. Methods:

- ``classical_truez``: demodulated with the set-up's carrier, refocused at the true Z, decoded;
- ``classical_af``: the same, refocused at the Z that the classical autofocus finds on the
  window over -80..80 um (a classical pipeline that does not know Z; tinygedanken-1 is not
  used: it was trained for |alpha| <= 0.07 rad and is wrong by tens of um at other angles);
- ``learned``: the learned-XY model's dot map from the raw window, decoded.

A decode is wrong when it is reported as decoded and its position is off by more than half a
period. One CSV row per hologram (flushed; the run resumes); prints the table as JSON and
Markdown. The seed must differ from the model's training seeds (11 and 1011 by default).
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

METHODS = ("classical_truez", "classical_af", "learned")


def main(argv: list[str] | None = None) -> int:
    ap = case_parser(seed=21, out="runs/xy-learned.csv", threads=1)
    ap.add_argument("--model", default="xynet-1")
    ap.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                    help="methods to run (the others' columns stay empty)")
    ap.add_argument("--model-setup", action="store_true",
                    help="simulate with the model's own training set-up, not today's default "
                         "(xynet-1 learned from holopose 0.1's)")
    ap.add_argument("--summary-only", action="store_true", help="Summarise an existing CSV.")
    args = ap.parse_args(argv)
    if args.summary_only:
        print_summary(args.out)
        return 0
    torch.set_num_threads(args.threads)
    from holopose.focus import estimate_z
    from holopose.models.xynet import load_xy_model
    from holopose.optics import reconstruct
    from holopose.optics.setup import SetUp
    from holopose.pattern import decode_pattern
    from holopose.pattern.code import dot_present
    from holopose.simulate.hologram import simulate_hologram
    from holopose.simulate.views import truth_for_window

    model = load_xy_model(args.model)
    setup = (model.training_setup.replace(shape=SetUp.default().shape) if args.model_setup
             else SetUp.default())
    train = model.metadata.get("training", {})
    if args.seed in (train.get("seed"), (train.get("seed") or 0) + 1000):
        raise SystemExit(f"--seed {args.seed} is one of the model's training seeds")
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    window = (128, 128, 768, 768)
    fields = ["k", *POSE_COLUMNS, "af_z_um"]
    for m in METHODS:
        fields += [f"{m}_decoded", f"{m}_reason", f"{m}_err_x_nm", f"{m}_err_y_nm",
                   f"{m}_err_alpha_urad", f"{m}_ms"]
    fields += ["thumb_cells", "thumb_wrong"]

    def measure(row: dict, pose, seed: int) -> None:
        holo = simulate_hologram(setup, pose, seed=seed)
        r0, c0, h, wd = window
        win = holo[r0:r0 + h, c0:c0 + wd]
        truth = truth_for_window(setup, pose, window)
        results = {}
        for m in args.methods:
            t0 = time.perf_counter()
            if m == "learned":
                res = model.decode(win)
            else:
                if m == "classical_truez":
                    z = pose.z_um
                else:
                    z = estimate_z(win, setup, method="classical", z_range_um=(-80.0, 80.0))
                    row["af_z_um"] = z
                field = reconstruct(win, setup, z, carrier_cpp=setup.carrier_cpp)
                res = decode_pattern(field, period_um=p, code_bits=bits, pixel_um=setup.pixel_um)
            row[f"{m}_ms"] = (time.perf_counter() - t0) * 1e3
            row[f"{m}_decoded"] = int(res.decoded)
            row[f"{m}_reason"] = res.reason[:60]
            (row[f"{m}_err_x_nm"], row[f"{m}_err_y_nm"],
             row[f"{m}_err_alpha_urad"]) = pose_errors(res, truth)
            results[m] = res
        res = results.get("learned")
        if res is not None and res.decoded:
            thumb = res.details["thumbnail"]
            i0, j0 = res.details["thumbnail_origin"]
            jj, ii = np.meshgrid(np.arange(j0, j0 + thumb.shape[0]),
                                 np.arange(i0, i0 + thumb.shape[1]), indexing="ij")
            seen = ~np.isnan(thumb)
            truth_bits = dot_present(ii, jj, bits).astype(bool)
            row["thumb_cells"] = int(seen.sum())
            row["thumb_wrong"] = int(((thumb > 0.5) != truth_bits)[seen].sum())

    run_cases(args, setup, fields, f"xy_learned model={args.model} seed={args.seed} "
              f"setup={'model' if args.model_setup else 'default'} "
              f"methods={','.join(args.methods)} "
              "units: um, rad, nm, urad, ms", measure)
    print_summary(args.out)
    return 0


def summarise(path: Path) -> dict:
    rows = read_rows(path)
    half_period_nm = 4500.0
    out: dict = {"n": len(rows)}
    for m in METHODS:
        if not any(r.get(f"{m}_decoded") for r in rows):
            continue                                    # not run
        dec = [r for r in rows if r[f"{m}_decoded"] == "1"]
        errs = [[float(r[f"{m}_err_x_nm"]), float(r[f"{m}_err_y_nm"])] for r in dec]
        wrong = [e for e in errs if max(abs(e[0]), abs(e[1])) > half_period_nm]
        right = [e for e in errs if max(abs(e[0]), abs(e[1])) <= half_period_nm]
        alpha = [float(r[f"{m}_err_alpha_urad"]) for r, e in zip(dec, errs)
                 if max(abs(e[0]), abs(e[1])) <= half_period_nm]
        by_z = {}
        for lo, hi in ((0, 20), (20, 45), (45, 70)):
            sel = [r for r in rows if lo <= abs(float(r["z_um"])) < hi]
            by_z[f"|Z| {lo}-{hi} um"] = (f"{sum(r[f'{m}_decoded'] == '1' for r in sel)}"
                                         f"/{len(sel)}")
        out[m] = {"decoded": len(dec), "wrong": len(wrong), **error_summary(right, alpha),
                  "median_ms": float(np.median([float(r[f"{m}_ms"]) for r in rows]))
                  if rows else None, "decoded_by_z": by_z}
    cells = sum(int(r["thumb_cells"]) for r in rows if r.get("thumb_cells"))
    wrong_cells = sum(int(r["thumb_wrong"]) for r in rows if r.get("thumb_wrong"))
    if "learned" in out:
        out["learned"]["thumbnail_cell_error"] = wrong_cells / cells if cells else None
    return out


def print_summary(path: Path) -> None:
    s = summarise(path)
    print(json.dumps(s, indent=1))
    n = s["n"]
    print("\n| method | decoded | wrong | xy RMS (nm) | xy max (nm) | alpha RMS (urad) | "
          "median time (ms) |\n| --- | --- | --- | --- | --- | --- | --- |")

    def fmt(v: float | None, nd: int = 1) -> str:
        return "-" if v is None else f"{v:.{nd}f}"
    for m in (m for m in METHODS if m in s):
        r = s[m]
        print(f"| {m} | {r['decoded']}/{n} | {r['wrong']} | {fmt(r['xy_rms_nm'])} | "
              f"{fmt(r['xy_max_nm'])} | {fmt(r['alpha_rms_urad'])} | {fmt(r['median_ms'], 0)} |")


if __name__ == "__main__":
    sys.exit(main())
