"""Stress test of the absolute XY decoder: random views over the whole 11 cm pattern, alpha over
the full circle, clean and degraded on purpose (heavy noise, defocus, occlusion, small views,
noisy complex fields, blank frames). Counts right decodes, refusals and -- the failure that must
never happen -- wrong positions reported as decoded.

    python benchmarks/xy_stress.py --views 2000 --seed 2 --out runs/xy-stress.csv
    python benchmarks/xy_stress.py --views 400 --seed 3 --tilted --max-tilt-rad 0.25 \
        --out runs/xy-stress-tilted.csv     # with tilted views, decoded with tilts allowed

``--calibrate`` decodes with every refusal threshold off (min_margin 0, min_bits 0) and writes
each view's margins, so that thresholds can be chosen on a calibration seed and then checked on
another seed.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from _records import error_summary, open_log, pose_errors, read_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("runs/xy-stress.csv"))
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--summary-only", action="store_true", help="Summarise an existing CSV.")
    ap.add_argument("--max-tilt-rad", type=float, default=0.0,
                    help="decode with this max_tilt_rad (0: square lattices only)")
    ap.add_argument("--tilted", action="store_true",
                    help="add foreshortened views (targets tilted by up to 0.2 rad) to the kinds")
    args = ap.parse_args(argv)
    if args.summary_only:
        print_tables(args.out)
        return 0
    torch.set_num_threads(args.threads)
    from holopose.optics.setup import SetUp
    from holopose.pattern.decode import decode_pattern
    from holopose.simulate.views import DEGRADATIONS, TILTED, random_views
    from tqdm.auto import tqdm

    setup = SetUp.default()
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    kw = {"min_margin": 0.0, "min_bits": 0, "max_mismatches": 10 ** 6,
          "min_cell_margin": 0.0, "max_sigma_um": float("inf")} if args.calibrate else {}
    fields = ["view", "kind", "size", "decoded", "correct", "reason", "bits_read", "margin",
              "cell_margin", "polarity_margin", "mismatches", "err_x_nm", "err_y_nm",
              "err_alpha_urad", "sigma_x_nm", "sigma_y_nm", "sigma_alpha_urad", "seconds",
              "params"]
    if args.max_tilt_rad:
        kw["max_tilt_rad"] = args.max_tilt_rad
    kinds = DEGRADATIONS + ((TILTED,) if args.tilted else ())
    fh, writer, done = open_log(args.out, fields, f"xy_stress seed={args.seed} "
                                f"calibrate={args.calibrate} max_tilt_rad={args.max_tilt_rad} "
                                f"tilted={args.tilted} units: nm, urad, s")
    gen = random_views(setup, args.views, seed=args.seed, start=done, kinds=kinds)
    for k, view in enumerate(tqdm(gen, total=args.views, initial=done, unit="view"), done):
        r = decode_pattern(view.data, period_um=p, code_bits=bits, **kw)
        t = view.truth
        ex, ey, ea = pose_errors(r, t)
        # A decode is right when it lands within a quarter period of the truth.
        correct = r.decoded and abs(ex) < 250 * p and abs(ey) < 250 * p
        d = r.details
        writer.writerow({"view": k, "kind": view.kind, "size": view.params.get("size"),
                         "decoded": int(r.decoded), "correct": int(correct),
                         "reason": r.reason[:80], "bits_read": r.bits_read,
                         "margin": f"{r.margin:.3f}",
                         "cell_margin": f"{d.get('cell_margin', float('nan')):.4f}",
                         "polarity_margin": f"{d.get('polarity_margin', float('nan')):.4f}",
                         "mismatches": max((a["mismatches"] for a in d.get("axes", [])),
                                           default=-1),
                         "err_x_nm": f"{ex:.3f}", "err_y_nm": f"{ey:.3f}",
                         "err_alpha_urad": f"{ea:.3f}",
                         "sigma_x_nm": f"{r.sigma_um[0] * 1e3:.3f}",
                         "sigma_y_nm": f"{r.sigma_um[1] * 1e3:.3f}",
                         "sigma_alpha_urad": f"{r.sigma_alpha_rad * 1e6:.3f}",
                         "seconds": f"{d.get('seconds', 0):.4f}",
                         "params": json.dumps(view.params)})
        fh.flush()
    fh.close()
    print(json.dumps(summarise(args.out), indent=1))
    print_tables(args.out)
    return 0


def summarise(path: Path) -> dict:
    rows = read_rows(path)
    out: dict = {"views": len(rows)}
    for kind in sorted({r["kind"] for r in rows}) + ["all"]:
        sel = [r for r in rows if kind == "all" or r["kind"] == kind]
        dec = [r for r in sel if r["decoded"] == "1"]
        right = [r for r in dec if r["correct"] == "1"]
        out[kind] = {"views": len(sel), "decoded": len(dec), "wrong": len(dec) - len(right),
                     **error_summary([[float(r["err_x_nm"]), float(r["err_y_nm"])]
                                      for r in right],
                                     [float(r["err_alpha_urad"]) for r in right])}
    return out


def print_tables(path: Path) -> None:
    """The README's two Markdown tables: by kind, and by view size for the full-size kinds."""
    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"
    s = summarise(path)
    print("| kind | views | decoded | wrong | xy RMS (nm) | xy max (nm) | alpha RMS (urad) | "
          "alpha max (urad) |\n| --- | --- | --- | --- | --- | --- | --- | --- |")
    for kind, v in s.items():
        if kind != "views":
            print(f"| {kind} | {v['views']} | {v['decoded']} | {v['wrong']} | "
                  f"{fmt(v['xy_rms_nm'])} | {fmt(v['xy_max_nm'])} | {fmt(v['alpha_rms_urad'])} | "
                  f"{fmt(v['alpha_max_urad'])} |")
    rows = read_rows(path)
    print("\n| kind | view size | decoded | xy RMS (nm) | xy max (nm) | alpha RMS (urad) |\n"
          "| --- | --- | --- | --- | --- | --- |")
    for kind in ("clean", "field", "defocus"):
        for size in ("640", "768", "1024"):
            sel = [r for r in rows if r["kind"] == kind and r["size"] == size]
            right = [r for r in sel if r["decoded"] == "1" and r["correct"] == "1"]
            e = error_summary([[float(r["err_x_nm"]), float(r["err_y_nm"])] for r in right],
                              [float(r["err_alpha_urad"]) for r in right])
            print(f"| {kind} | {size} | {len(right)}/{len(sel)} | {fmt(e['xy_rms_nm'])} | "
                  f"{fmt(e['xy_max_nm'])} | {fmt(e['alpha_rms_urad'])} |")


if __name__ == "__main__":
    sys.exit(main())
