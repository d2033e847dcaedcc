"""`holopose adapt` on simulated instruments the shipped model never saw: the learned Z before
and after, on held-out frames of each instrument (issue 25, item 2).

    python benchmarks/adapt_instruments.py [--instruments real-look random-0] [--frames 1]
        [--stack-um 0] [--copies 240] [--epochs 300] [--test 24] [--seed 1]
        [--out runs/adapt-bench]

Each instrument is the default set-up with real-frame effects (``benchmarks/dot_calibration.py``'s
instruments: relief dots with rims, the measured envelope, dust, 1 rad of spherical aberration
and 0.6 rad of astigmatism; "random-k" draws its dot model) working at Z = ``--z0`` (110 um, as
the reference instrument). The set-up given to adapt is the instrument's own (a calibration
assumed exact: the labels' error is then the Talbot Z's, about 0.1 um).

Adaptation: ``--frames`` frames (default one) at Z0 (or spread evenly over ``--stack-um``
around it: a stage stack), X, Y, alpha and the tilt drawn at random,
adapted with the default options (``AdaptConfig``; ``--copies`` per frame and ``--epochs`` to
change them: several frames with fewer copies each keep the training set's size). Test:
``--test`` frames of
the same instrument at other X, Y, alpha, tilt and noise, Z uniform in Z0 +- 60 um (inside the
Talbot Z's +-180 um window), never seen
by the adaptation. For the shipped default model (before) and the adapted one (after): MAE, max,
the share within 2 sigma, frames whose crops disagree; for the base also the MAE on the test
frames inside its own -92.5..92.5 um range. The Talbot Z on the same frames is the reference.
Resumable: the adaptation resumes in its folder; test rows are appended to ``results.jsonl``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import holopose as hp
from holopose.focus.adapt import AdaptConfig, adapt_model
from holopose.focus.estimate import DEFAULT_Z_MODEL

sys.path.insert(0, str(Path(__file__).parent))
from dot_calibration import _pose, instruments  # noqa: E402


def _measure(holo, setup, method: str, z_true: float) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z = hp.estimate_z(holo, setup, method=method)
    return {"z_um": float(z), "err_um": float(z) - z_true, "sigma_um": float(z.sigma_z_um),
            "disagree": bool(getattr(z, "crops_disagree", False))}


def run(name: str, setup: hp.SetUp, args: argparse.Namespace) -> list[dict]:
    rng = np.random.default_rng([args.seed, sum(map(ord, name))])
    length = setup.pattern.sites_per_axis * setup.pattern.period_um
    # A stage stack: the frames spread evenly over --stack-um around Z0 (0: all at Z0).
    zs = args.z0 + (np.linspace(-args.stack_um / 2, args.stack_um / 2, args.frames)
                    if args.frames > 1 else np.zeros(1))
    adapt_frames = [hp.simulate_hologram(setup, _pose(rng, length, float(z)), seed=1000 + k)
                    for k, z in enumerate(zs)]
    t0 = time.perf_counter()
    config = AdaptConfig(epochs=args.epochs, copies=args.copies, threads=args.threads,
                         seed=args.seed)
    res = adapt_model(adapt_frames, setup, args.out / name, config, progress=True)
    adapt_s = time.perf_counter() - t0
    rows = []
    # The test frames have their own random stream: runs with other --frames or --copies are
    # tested on the same held-out frames.
    rng = np.random.default_rng([args.seed, sum(map(ord, name)), 7])
    for k in range(args.test):
        z_true = float(rng.uniform(args.z0 - 60, args.z0 + 60))
        pose = _pose(rng, length, z_true)
        holo = hp.simulate_hologram(setup, pose, seed=5000 + k)
        row = {"instrument": name, "k": k, "z_true_um": z_true,
               "before": _measure(holo, setup, DEFAULT_Z_MODEL, z_true),
               "after": _measure(holo, setup, res.model, z_true),
               "talbot": _measure(holo, setup, "talbot", z_true)}
        rows.append(row)
    summary = {"instrument": name, "adapt_seconds": adapt_s, "result": res.to_dict(),
               "epochs": args.epochs, "frames": args.frames, "copies": args.copies,
               "stack_um": args.stack_um,
               "seed": args.seed}
    with (args.out / "results.jsonl").open("a") as fh:
        fh.write(json.dumps({"summary": summary, "rows": rows}) + "\n")
    return rows


def table(name: str, rows: list[dict]) -> list[str]:
    out = []
    base_lo, base_hi = hp.load_model(DEFAULT_Z_MODEL).z_range_um
    for key, label in (("before", f"{DEFAULT_Z_MODEL} (shipped)"), ("after", "adapted"),
                       ("talbot", "Talbot (reference)")):
        err = np.array([r[key]["err_um"] for r in rows])
        sig = np.array([r[key]["sigma_um"] for r in rows])
        cover = np.mean(np.abs(err) <= 2 * sig) if np.all(np.isfinite(sig)) else math.nan
        inside = np.array([base_lo <= r["z_true_um"] <= base_hi for r in rows])
        own = (f"{np.mean(np.abs(err[inside])):.2f} ({inside.sum()})" if key == "before"
               and inside.any() else "")
        dis = sum(r[key]["disagree"] for r in rows)
        out.append(f"| {name} | {label} | {len(rows)} | {np.mean(np.abs(err)):.2f} | "
                   f"{np.max(np.abs(err)):.2f} | {own} | {100 * cover:.0f} % | {dis} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instruments", nargs="*", default=["real-look", "random-0"])
    ap.add_argument("--frames", type=int, default=1, help="adaptation frames per instrument")
    ap.add_argument("--test", type=int, default=24, help="held-out test frames per instrument")
    ap.add_argument("--stack-um", type=float, default=0.0,
                    help="spread of the adaptation frames' Z around --z0 (a stage stack), um")
    ap.add_argument("--copies", type=int, default=AdaptConfig().copies,
                    help="refocused training copies per adaptation frame")
    ap.add_argument("--epochs", type=int, default=AdaptConfig().epochs)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--z0", type=float, default=110.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("runs/adapt-bench"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    insts = instruments(hp.SetUp.default(), 3, np.random.default_rng(args.seed))
    lines = ["| instrument | model | test frames | MAE (um) | max (um) | before, MAE inside "
             "its range (frames) | within 2 sigma | crops disagree |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in args.instruments:
        if name not in insts:
            raise SystemExit(f"unknown instrument {name!r}; choose from {sorted(insts)}")
        lines += table(name, run(name, insts[name], args))
        print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
