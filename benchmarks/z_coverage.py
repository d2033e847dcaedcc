"""Z error, sigma coverage and branch ambiguity, per real-frame effect and dot model.

    python benchmarks/z_coverage.py --frames 40 --seed 1 --out z_coverage_seed1.json
    python benchmarks/z_coverage.py --frames 40 --seed 2 --classical --out z_coverage_seed2.json

Variants (each on ``--frames`` poses: X, Y anywhere on the 12-bit pattern, alpha anywhere,
Z uniform in -150..150 um, the full 1024 x 1024 default frame):

- ``default``: the default set-up, measured with itself;
- ``effects``: every real-frame effect (relief dots with rims, envelope, dust, spherical
  aberration and astigmatism, the real tilt), measured with the simulating set-up (the dot
  model known, as after a calibration);
- ``dots-unknown``: the same frames' set-up, measured with the default dot model (uniform
  square 4.5 um dots) stated as assumed (``focus_sigma_um`` = the calibration's prior,
  :data:`holopose.pose.calibrate.DOT_PRIOR_SIGMA_UM`): the real frame's situation before a
  dot-model calibration;
- ``dots-random``: dots drawn at random per frame (size 4-5.5 um, amplitude 0.3-0.9, relief
  phase 0-0.8 rad, a rim of 0-1 um with its own amplitude and phase), measured so, the other
  effects known. Seed 1 of this variant set the prior itself (its RMS error with the prior at
  0); other seeds check it.

For every frame the Talbot Z (:class:`holopose.pattern.lobes.LobeMeter`) is measured with the
default search (+-span) and again with three other search ranges that hold the truth (a
narrow one, one cut at the truth + 40 um, and one centred on a prior 14 um off): "one answer"
counts the frames whose four answers agree within 0.01 um. With ``--classical`` the classical
Z and its sigma (:func:`holopose.estimate_z`) are measured too, over -160..160 um.

Prints a table (|dZ| median and max, the share of errors within 2 sigma and 3 sigma, the
median sigma, chi^2 / dof, ambiguous frames) and writes every record as JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np

import holopose as hp
from holopose.pattern.lobes import LobeMeter
from holopose.pose.calibrate import DOT_PRIOR_SIGMA_UM
from holopose.simulate import REAL_TILT_RAD, with_effects


def random_dots(pattern: hp.PatternSpec, rng: np.random.Generator, setup: hp.SetUp
                ) -> hp.PatternSpec:
    """A relief dot the default model does not know."""
    size = rng.uniform(4.0, 5.5)
    rim = rng.uniform(0.0, 1.0) if rng.random() < 0.75 else 0.0
    per_h = 1.0 / setup.phase_per_height
    return dataclasses.replace(
        pattern, dot_size_um=size, dot_amplitude=rng.uniform(0.3, 0.9),
        dot_height_um=rng.uniform(0.0, 0.8) * per_h, rim_width_um=rim,
        rim_amplitude=rng.uniform(0.8, 1.3), rim_height_um=rng.uniform(0.0, 0.8) * per_h)


def frames(name: str, base: hp.SetUp, n: int, seed: int):
    """(simulating set-up, measuring set-up, pose) for each frame of a variant."""
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    length = base.pattern.sites_per_axis * base.pattern.period_um
    effects = with_effects(base)
    no_dots = with_effects(base, ["envelope", "dust", "aberrations"])
    # An assumed dot model states its uncertainty, as holopose calibrate's set-ups do.
    assumed = no_dots.replace(pattern=dataclasses.replace(
        no_dots.pattern, focus_sigma_um=DOT_PRIOR_SIGMA_UM))
    for _ in range(n):
        t = rng.uniform(-1, 1, 2)
        tilt = REAL_TILT_RAD if name != "default" else 0.0
        pose = hp.Pose(x_um=rng.uniform(2000, length - 2000), y_um=rng.uniform(2000, length - 2000),
                       z_um=rng.uniform(-150, 150), alpha_rad=rng.uniform(-math.pi, math.pi),
                       beta_rad=tilt * t[0], gamma_rad=tilt * t[1])
        if name == "default":
            yield base, base, pose
        elif name == "effects":
            yield effects, effects, pose
        elif name == "dots-unknown":
            yield effects, assumed, pose
        elif name == "dots-random":
            sim = no_dots.replace(pattern=random_dots(base.pattern, rng, base))
            yield sim, assumed, pose
        else:
            raise ValueError(name)


VARIANTS = ("default", "effects", "dots-unknown", "dots-random")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", nargs="*", default=None, help="variants to run")
    ap.add_argument("--classical", action="store_true", help="also the classical Z (slow)")
    ap.add_argument("--classical-floor-um", type=float, default=None,
                    help="try another floor of the classical sigma (holopose.focus.search."
                         "CLASSICAL_SIGMA_FLOOR_UM) for this run, um")
    ap.add_argument("--out", default="z_coverage.json")
    args = ap.parse_args()
    if args.classical_floor_um is not None:
        import holopose.focus.search as search
        search.CLASSICAL_SIGMA_FLOOR_UM = args.classical_floor_um
    base = hp.SetUp.default()
    records = []
    for name in VARIANTS:
        if args.only and name not in args.only:
            continue
        for k, (sim, meas, pose) in enumerate(frames(name, base, args.frames, args.seed)):
            holo = hp.simulate_hologram(sim, pose, seed=args.seed * 10_000 + k)
            meter = LobeMeter(meas)
            t0 = time.perf_counter()
            res = meter.measure(holo)
            ms = (time.perf_counter() - t0) * 1e3
            z = pose.z_um
            rec = {"variant": name, "frame": k, "z_true": z, "found": res.found,
                   "reason": res.reason, "ms": ms}
            if res.found:
                others = [meter.measure(holo, z_range_um=(z - 30.0, z + 30.0)).z_um,
                          meter.measure(holo, z_range_um=(-200.0, z + 40.0)).z_um,
                          meter.measure(holo, z_prior_um=z + 14.0).z_um]
                fit = res.details["talbot_fit"]
                rec.update(talbot_z=res.z_um, err=res.z_um - z, sigma=res.sigma_z_um,
                           sigma_noise=res.sigma_z_noise_um, chi2_dof=res.z_chi2_dof,
                           residual=res.residual_rad, pairs=res.z_pairs,
                           noise_rms=float(np.sqrt(np.mean(res.details["pairs"]["sigma"] ** 2))),
                           runner_up=res.z_runner_up_um, margin=res.z_margin,
                           ambiguous=res.z_ambiguous, branches=len(fit.branches),
                           one_answer=bool(max(abs(o - res.z_um) for o in others) < 0.01),
                           others=others)
            if args.classical:
                zc = hp.estimate_z(holo, meas, method="classical", z_range_um=(-160.0, 160.0))
                rec.update(classical_z=float(zc), classical_err=float(zc) - z,
                           classical_sigma=float(zc.sigma_z_um))
            records.append(rec)
            print(json.dumps(rec), flush=True)
    with open(args.out, "w") as fh:
        json.dump(records, fh, indent=1)
    print(table(records))


def _share(err: np.ndarray, sig: np.ndarray, k: float) -> str:
    return f"{100 * float(np.mean(np.abs(err) <= k * sig)):.0f} %"


def _row(name: str, method: str, frames: int, err: list[float], sig: list[float],
         fit: str = " | | ") -> str:
    e, s = np.array(err), np.array(sig)
    return (f"| {name} | {method} | {frames} | {len(e)} | {np.median(np.abs(e)):.3f} / "
            f"{np.abs(e).max():.3f} | {np.median(s):.3f} | {_share(e, s, 2)} | "
            f"{_share(e, s, 3)} | {fit} |")


def table(records: list[dict]) -> str:
    lines = ["| variant | method | frames | found | |dZ| median / max (um) | median sigma (um) | "
             "within 2 sigma | within 3 sigma | median chi2/dof | ambiguous | one answer |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in VARIANTS:
        rs = [r for r in records if r["variant"] == name]
        ok = [r for r in rs if r["found"]]
        if ok:
            fit = (f"{np.median([r['chi2_dof'] for r in ok]):.1f} | "
                   f"{sum(r['ambiguous'] for r in ok)} | {sum(r['one_answer'] for r in ok)}")
            lines.append(_row(name, "talbot", len(rs), [r["err"] for r in ok],
                              [r["sigma"] for r in ok], fit))
        cl = [r for r in rs if "classical_err" in r]
        if cl:
            lines.append(_row(name, "classical", len(rs), [r["classical_err"] for r in cl],
                              [r["classical_sigma"] for r in cl]))
    return "\n".join(lines)


if __name__ == "__main__":
    main()
