"""Stress test of the absolute XY decoder: random views over the whole 11 cm pattern, alpha over
the full circle, clean and degraded on purpose (heavy noise, defocus, occlusion, small views,
noisy complex fields, blank frames, and with ``--tilted`` targets tilted out of plane by up to
0.2 rad). Counts right decodes, refusals and -- the failure that must never happen -- wrong
positions reported as decoded; the X, Y, alpha errors; the lattice's tilt (beta, gamma) against
the truth with the fraction within its stated sigma; the time per view.

    python benchmarks/xy_stress.py --views 2000 --seed 2 --out runs/xy-stress.csv
    python benchmarks/xy_stress.py --views 2000 --seed 2 --tilted --out runs/xy-stress-tilted.csv
    python benchmarks/xy_stress.py --views 900 --seed 3 --tilted --perspective --projective \
        --out runs/xy-stress-projective.csv  # views in perspective, decoded with projective=True

``--calibrate`` decodes with every refusal threshold off (min_margin 0, min_bits 0) and writes
each view's margins, so that thresholds can be chosen on a calibration seed and then checked on
another seed.
"""
from __future__ import annotations

import argparse
import json
import math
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
    ap.add_argument("--max-tilt-rad", type=float, default=None,
                    help="decode with this max_tilt_rad (default: the decoder's, 0.25 rad; "
                         "0: square lattices only, the default before holopose 0.2)")
    ap.add_argument("--tilted", action="store_true",
                    help="add foreshortened views (targets tilted by up to 0.2 rad) to the kinds")
    ap.add_argument("--perspective", action="store_true",
                    help="add tilted targets seen by a pinhole camera (perspective: the scale "
                         "changes by up to 4 %% across the view) to the kinds")
    ap.add_argument("--projective", action="store_true",
                    help="decode with projective=True (quadratic lattice phases)")
    args = ap.parse_args(argv)
    if args.summary_only:
        print_tables(args.out)
        return 0
    torch.set_num_threads(args.threads)
    from holopose.optics.setup import SetUp
    from holopose.pattern.decode import decode_pattern
    from holopose.simulate.views import DEGRADATIONS, PERSPECTIVE, TILTED, random_views
    from tqdm.auto import tqdm

    setup = SetUp.default()
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    kw = {"min_margin": 0.0, "min_bits": 0, "max_mismatches": 10 ** 6,
          "min_cell_margin": 0.0, "max_sigma_um": float("inf")} if args.calibrate else {}
    fields = ["view", "kind", "size", "decoded", "correct", "reason", "bits_read", "margin",
              "cell_margin", "polarity_margin", "mismatches", "err_x_nm", "err_y_nm",
              "err_alpha_urad", "sigma_x_nm", "sigma_y_nm", "sigma_alpha_urad", "seconds",
              "err_beta_mrad", "err_gamma_mrad", "sigma_beta_mrad", "sigma_gamma_mrad",
              "mirror", "sign_wrong", "lattice", "params"]
    if args.max_tilt_rad is not None:
        kw["max_tilt_rad"] = args.max_tilt_rad
    if args.projective:
        kw["projective"] = True
    kinds = DEGRADATIONS + ((TILTED,) if args.tilted else ()) \
        + ((PERSPECTIVE,) if args.perspective else ())
    fh, writer, done = open_log(args.out, fields, f"xy_stress seed={args.seed} "
                                f"calibrate={args.calibrate} max_tilt_rad={args.max_tilt_rad} "
                                f"tilted={args.tilted} perspective={args.perspective} "
                                f"projective={args.projective} units: nm, urad, s")
    gen = random_views(setup, args.views, seed=args.seed, start=done, kinds=kinds)
    for k, view in enumerate(tqdm(gen, total=args.views, initial=done, unit="view"), done):
        r = decode_pattern(view.data, period_um=p, code_bits=bits, **kw)
        t = view.truth
        ex, ey, ea = pose_errors(r, t)
        # A decode is right when it lands within a quarter period of the truth.
        correct = r.decoded and abs(ex) < 250 * p and abs(ey) < 250 * p
        d = r.details
        eb, eg = tilt_errors(r, view.params, mirror=r.tilt_mirror)
        # a sign the decoder claims to know (perspective) and got wrong
        ab, ag = tilt_errors(r, view.params)
        sign_wrong = int(not r.tilt_mirror and math.isfinite(eb)
                         and math.hypot(eb, eg) > math.hypot(ab, ag) + 1e-9)
        lat = d.get("lattice")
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
                         "err_beta_mrad": f"{eb * 1e3:.4f}", "err_gamma_mrad": f"{eg * 1e3:.4f}",
                         "sigma_beta_mrad": f"{r.sigma_tilt_rad[0] * 1e3:.4f}",
                         "sigma_gamma_mrad": f"{r.sigma_tilt_rad[1] * 1e3:.4f}",
                         "mirror": int(r.tilt_mirror), "sign_wrong": sign_wrong,
                         # the lattice vectors and their 1-sigma (cycles/px): the tilt's
                         # uncertainty model can be refitted from the log alone
                         "lattice": json.dumps({"g": lat.g, "sigma_angle": lat.sigma_angle})
                         if lat is not None and lat.found else "",
                         "params": json.dumps(view.params)})
        fh.flush()
    fh.close()
    print(json.dumps(summarise(args.out), indent=1))
    print_tables(args.out)
    return 0


def tilt_errors(result, params: dict, mirror: bool = True) -> tuple[float, float]:
    """(beta, gamma) errors of the lattice's tilt, rad; with ``mirror`` (the decoder does not
    know the sign) on the side of the mirror nearer the truth; NaN without a lattice."""
    b, g = params.get("beta_rad", 0.0), params.get("gamma_rad", 0.0)
    mb, mg = result.beta_rad, result.gamma_rad
    if not (math.isfinite(mb) and math.isfinite(mg)):
        return math.nan, math.nan
    if mirror and math.hypot(mb + b, mg + g) < math.hypot(mb - b, mg - g):
        mb, mg = -mb, -mg
    return mb - b, mg - g


def tilt_summary(rows: list[dict]) -> dict:
    """The lattice tilt of decoded views against the truth (mirror-aligned), recomputed from
    the logged lattice vectors with the library's current uncertainty model: RMS and max error
    of beta and gamma (mrad, pooled), median stated sigma, fraction within 2 and 3 sigma."""
    import math

    import numpy as np
    from holopose.pattern.tilt import lattice_tilt
    e, s = [], []
    decided = wrong = 0
    for r in rows:
        if r.get("mirror") == "0":
            # the decoder told the sign (perspective): its own answer, as logged
            decided += 1
            wrong += int(r.get("sign_wrong") == "1")
            e += [float(r["err_beta_mrad"]) * 1e-3, float(r["err_gamma_mrad"]) * 1e-3]
            s += [float(r["sigma_beta_mrad"]) * 1e-3, float(r["sigma_gamma_mrad"]) * 1e-3]
            continue
        if not r.get("lattice"):
            continue
        lat, params = json.loads(r["lattice"]), json.loads(r["params"])
        sig = [sa * math.hypot(*g) for sa, g in zip(lat["sigma_angle"], lat["g"])]
        t = lattice_tilt(*lat["g"], sig)

        class _R:     # tilt_errors reads a result's beta_rad, gamma_rad
            beta_rad, gamma_rad = t["beta_rad"], t["gamma_rad"]
        e += list(tilt_errors(_R, params))
        s += [t["sigma_beta_rad"], t["sigma_gamma_rad"]]
    if not e:
        return {"tilt_rms_mrad": None, "tilt_max_mrad": None, "tilt_sigma_mrad": None,
                "within_2_sigma": None, "within_3_sigma": None, "sign_decided": 0,
                "sign_wrong": 0}
    ea, sa = np.abs(np.array(e)), np.array(s)
    return {"sign_decided": decided, "sign_wrong": wrong,
            "tilt_rms_mrad": float(np.sqrt((ea ** 2).mean())) * 1e3,
            "tilt_max_mrad": float(ea.max()) * 1e3, "tilt_sigma_mrad": float(np.median(sa)) * 1e3,
            "within_2_sigma": float((ea <= 2 * sa).mean()),
            "within_3_sigma": float((ea <= 3 * sa).mean())}


def summarise(path: Path) -> dict:
    import numpy as np
    rows = read_rows(path)
    out: dict = {"views": len(rows)}
    for kind in sorted({r["kind"] for r in rows}) + ["all"]:
        sel = [r for r in rows if kind == "all" or r["kind"] == kind]
        dec = [r for r in sel if r["decoded"] == "1"]
        right = [r for r in dec if r["correct"] == "1"]
        out[kind] = {"views": len(sel), "decoded": len(dec), "wrong": len(dec) - len(right),
                     **error_summary([[float(r["err_x_nm"]), float(r["err_y_nm"])]
                                      for r in right],
                                     [float(r["err_alpha_urad"]) for r in right]),
                     **tilt_summary(right),
                     "median_ms": float(np.median([float(r["seconds"]) for r in sel])) * 1e3}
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
    if any(r.get("lattice") for r in read_rows(path)):
        print("\n| kind | tilt RMS (mrad) | tilt max (mrad) | median sigma (mrad) | within 2 sigma "
              "| within 3 sigma | sign told (wrong) | median time (ms) |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- |")
        pct = (lambda v: "-" if v is None else f"{100 * v:.1f} %")
        for kind, v in s.items():
            if kind != "views":
                print(f"| {kind} | {fmt(v['tilt_rms_mrad'])} | {fmt(v['tilt_max_mrad'])} | "
                      f"{fmt(v['tilt_sigma_mrad'])} | {pct(v['within_2_sigma'])} | "
                      f"{pct(v['within_3_sigma'])} | {v['sign_decided']} ({v['sign_wrong']}) | "
                      f"{v['median_ms']:.0f} |")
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
