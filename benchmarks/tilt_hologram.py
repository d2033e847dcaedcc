"""The target's out-of-plane tilt (beta, gamma) measured two ways on simulated holograms of
known tilt: from the object wave's phase ramp (sign and all) and from the lattice's distortion
(up to the mirror), each with its stated 1-sigma.

    python benchmarks/tilt_hologram.py --n 200 --seed 2 --out runs/tilt-hologram.csv
    python benchmarks/tilt_hologram.py --n 200 --seed 1 --out runs/tilt-hologram-s1.csv \
        --fit-floors    # calibration seed: the floors that put 95 % within 2 sigma

Each hologram: the default set-up (1024 x 1024, camera noise), X and Y uniform over the encoded
area, alpha uniform over the full circle, Z uniform in +-70 um and beta, gamma uniform in
+-``--tilt-max-rad`` (default 0.04: the specular wave stays in the pupil with its lattice lobes
up to about 0.05 rad on this set-up). The simulator foreshortens the pattern and adds the
surface's phase ramp; it does not defocus the parts of the field that the tilt raises or lowers
(the target is thin and flat in its model), so the figures hold for tilts whose height change
across the field stays within the depth of field. Every frame goes through
``holopose.pose.spectral.AbsoluteMeter.measure``. One flushed CSV row per hologram (the run
resumes); prints errors, the fraction within 2 and 3 stated sigmas, and the median time.
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
import torch
from _records import POSE_COLUMNS, case_parser, pose_errors, read_rows, run_cases


def main(argv: list[str] | None = None) -> int:
    ap = case_parser(seed=2, out="runs/tilt-hologram.csv", threads=2)
    ap.add_argument("--tilt-max-rad", type=float, default=0.04)
    ap.add_argument("--fit-floors", action="store_true",
                    help="also print the floors that put 95 %% of the tilts within 2 sigma")
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args(argv)
    if not args.summary_only:
        run(args)
    s = summarise(read_rows(args.out), fit=args.fit_floors)
    print(json.dumps(s, indent=1))
    return 0


def run(args) -> None:
    torch.set_num_threads(args.threads)
    from holopose.optics.setup import SetUp
    from holopose.pattern.tilt import ramp_tilt
    from holopose.pose.spectral import AbsoluteMeter
    from holopose.simulate.hologram import simulate_hologram

    setup = SetUp.default()
    meter = AbsoluteMeter(setup)
    scale = args.tilt_max_rad / 0.003     # the case poses draw tilts in +-3 mrad
    fields = ["k", *POSE_COLUMNS, "decoded", "reason", "err_x_nm", "err_y_nm",
              "err_alpha_urad", "err_z_um",
              "ramp_err_beta_urad", "ramp_err_gamma_urad", "ramp_sigma_urad",
              "ramp_stat_sigma_urad",
              "lat_err_beta_mrad", "lat_err_gamma_mrad", "lat_sigma_beta_mrad",
              "lat_sigma_gamma_mrad", "lattice", "time_ms"]

    def measure(row: dict, pose, cam_seed: int) -> None:
        pose = pose.replace(beta_rad=pose.beta_rad * scale, gamma_rad=pose.gamma_rad * scale)
        row["beta_rad"], row["gamma_rad"] = pose.beta_rad, pose.gamma_rad
        holo = simulate_hologram(setup, pose, seed=cam_seed)
        t0 = time.perf_counter()
        res = meter.measure(holo)
        row["time_ms"] = f"{(time.perf_counter() - t0) * 1e3:.1f}"
        row["decoded"], row["reason"] = int(res.decoded), res.reason[:80]
        ex, ey, ea = pose_errors(res, pose)
        row.update(err_x_nm=f"{ex:.2f}", err_y_nm=f"{ey:.2f}", err_alpha_urad=f"{ea:.2f}",
                   err_z_um=f"{res.z_um - pose.z_um:.4f}")
        lm = res.lobes
        if lm.found:
            kw = dict(wavelength_um=setup.wavelength_um, pixel_um=setup.pixel_um,
                      reflection=setup.reflection)
            ramp = ramp_tilt(lm.tilt_cpp, lm.sigma_tilt_cpp, **kw)
            stat = ramp_tilt(lm.tilt_cpp, lm.sigma_tilt_cpp, floor_rad=0.0, **kw)
            row.update(ramp_err_beta_urad=f"{(ramp['beta_rad'] - pose.beta_rad) * 1e6:.3f}",
                       ramp_err_gamma_urad=f"{(ramp['gamma_rad'] - pose.gamma_rad) * 1e6:.3f}",
                       ramp_sigma_urad=f"{ramp['sigma_beta_rad'] * 1e6:.3f}",
                       ramp_stat_sigma_urad=f"{stat['sigma_beta_rad'] * 1e6:.4f}")
        pp = res.pattern
        if pp is not None and "lattice" in pp.details and math.isfinite(pp.beta_rad):
            lat = pp.details["lattice"]
            sig_g = [sa * math.hypot(*g) for sa, g in zip(lat.sigma_angle, lat.g)]
            mb, mg = pp.beta_rad, pp.gamma_rad
            if math.hypot(mb + pose.beta_rad, mg + pose.gamma_rad) \
                    < math.hypot(mb - pose.beta_rad, mg - pose.gamma_rad):
                mb, mg = -mb, -mg
            row.update(lat_err_beta_mrad=f"{(mb - pose.beta_rad) * 1e3:.4f}",
                       lat_err_gamma_mrad=f"{(mg - pose.gamma_rad) * 1e3:.4f}",
                       lat_sigma_beta_mrad=f"{pp.sigma_tilt_rad[0] * 1e3:.4f}",
                       lat_sigma_gamma_mrad=f"{pp.sigma_tilt_rad[1] * 1e3:.4f}",
                       lattice=json.dumps({"g": lat.g, "sigma_g": sig_g}))

    run_cases(args, setup, fields, f"tilt_hologram seed={args.seed} "
              f"tilt_max_rad={args.tilt_max_rad} units: nm, urad, mrad, ms", measure)


def _coverage(err: np.ndarray, sigma: np.ndarray) -> dict[str, float]:
    r = np.abs(err) / sigma
    return {"within_2_sigma": float((r <= 2).mean()), "within_3_sigma": float((r <= 3).mean())}


def lattice_floor(rows: list[dict], truth: list[tuple[float, float]]) -> float:
    """The smallest relative frequency floor that puts 95 % of the lattice tilts (both
    components) within 2 sigma, by bisection on a log scale."""
    from holopose.pattern.tilt import lattice_tilt

    def coverage(floor: float) -> float:
        ok = []
        for r, (b, g) in zip(rows, truth):
            lat = json.loads(r["lattice"])
            t = lattice_tilt(*lat["g"], lat["sigma_g"], floor=floor)
            mb, mg = t["beta_rad"], t["gamma_rad"]
            if math.hypot(mb + b, mg + g) < math.hypot(mb - b, mg - g):
                mb, mg = -mb, -mg
            ok += [abs(mb - b) <= 2 * t["sigma_beta_rad"], abs(mg - g) <= 2 * t["sigma_gamma_rad"]]
        return float(np.mean(ok))

    lo, hi = 1e-8, 1e-2
    if coverage(lo) >= 0.95:
        return 0.0
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if coverage(mid) >= 0.95 else (mid, hi)
    return hi


def summarise(rows: list[dict], fit: bool = False) -> dict:
    dec = [r for r in rows if r["decoded"] == "1"]
    out: dict = {"holograms": len(rows), "decoded": len(dec)}
    if dec:
        xy = np.array([[float(r["err_x_nm"]), float(r["err_y_nm"])] for r in dec])
        out["xy_rms_nm"] = float(np.sqrt((xy ** 2).mean()))
        out["z_rms_um"] = float(np.sqrt(np.mean([float(r["err_z_um"]) ** 2 for r in dec])))
        out["median_time_ms"] = float(np.median([float(r["time_ms"]) for r in rows]))
    ramp = [r for r in rows if r.get("ramp_err_beta_urad")]
    if ramp:
        e = np.array([[float(r["ramp_err_beta_urad"]), float(r["ramp_err_gamma_urad"])]
                      for r in ramp]).ravel()
        s = np.repeat([float(r["ramp_sigma_urad"]) for r in ramp], 2)
        out["ramp"] = {"frames": len(ramp), "rms_urad": float(np.sqrt((e ** 2).mean())),
                       "max_urad": float(np.abs(e).max()),
                       "median_sigma_urad": float(np.median(s)), **_coverage(e, s)}
        if fit:
            stat = np.repeat([float(r["ramp_stat_sigma_urad"]) for r in ramp], 2)
            # the floor f with 95 % of |e| <= 2 hypot(stat, f)
            need = np.sqrt(np.maximum((np.abs(e) / 2) ** 2 - stat ** 2, 0.0))
            out["ramp"]["fitted_floor_rad"] = float(np.quantile(need, 0.95)) * 1e-6
    lat = [r for r in rows if r.get("lattice")]
    if lat:
        e = np.array([[float(r["lat_err_beta_mrad"]), float(r["lat_err_gamma_mrad"])]
                      for r in lat]).ravel()
        s = np.array([[float(r["lat_sigma_beta_mrad"]), float(r["lat_sigma_gamma_mrad"])]
                      for r in lat]).ravel()
        out["lattice"] = {"frames": len(lat), "rms_mrad": float(np.sqrt((e ** 2).mean())),
                          "max_mrad": float(np.abs(e).max()),
                          "median_sigma_mrad": float(np.median(s)), **_coverage(e, s)}
        if fit:
            truth = [(float(r["beta_rad"]), float(r["gamma_rad"])) for r in lat]
            out["lattice"]["fitted_floor"] = lattice_floor(lat, truth)
    return out


if __name__ == "__main__":
    sys.exit(main())
