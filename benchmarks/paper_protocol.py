"""The seed paper's protocol under the sweep reading: tinygedanken-1 trained and tested on one
scene's dense Z sweep (issue 25, item 3).

    python benchmarks/paper_protocol.py --stage data            # the sweep banks + a random one
    python benchmarks/paper_protocol.py --stage train --threads 2  # resumes; stop any time
    python benchmarks/paper_protocol.py --stage eval [--json]   # the last finished epoch

The paper trains on "65,665 simulated holograms ranging along a distance Z of 185 um" (one every
2.8 nm) and tests on 1,791 over 140 um. Read as a sweep: one scene (X, Y, alpha fixed, no tilt),
Z evenly spaced; the presets sweep-train (13,713), sweep-val (1,522) and sweep-test (1,791 with
|Z| <= 70 um) are disjoint rows of that one sweep (`holopose.simulate.dataset`). Every bank
stores the same centred ``--crop`` window of the frame (the scene does not move), and training
draws random 128 x 128 crops from it: 500 holograms an epoch, 16 validation holograms an epoch,
log-cosh, Adam with weight decay 1e-4. The default budget and schedule are those of the shipped
tinygedanken-1-v2 (330 epochs, batches of 16, learning rate 1e-3 to 1e-5, physics start, the
same default set-up), so that the two runs differ only in their data: one scene's sweep here,
random scenes (X, Y anywhere, alpha over the full circle, tilts) there. ``--epochs 5000
--batch-size 50`` is the paper's budget.

The evaluation takes the run's last finished epoch (``model_from_checkpoint``, batch-norm
statistics refreshed on training crops) and reports the one-crop MAE and max error on
sweep-test (the paper's 280 nm and 1.3 um), with the grid-of-crops median beside them, and the
same for the shipped tinygedanken-1-v2; both are also tested on random scenes (the first 300
rows of paper-test, |alpha| <= 0.07 rad, the same ``--crop`` window): what each figure means
outside its own protocol. It writes ``OUT/eval-epoch-N.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import h5py
import numpy as np
import torch

from holopose.focus.estimate import DEFAULT_Z_MODEL
from holopose.models.evaluate import evaluate_models
from holopose.models.store import save_model
from holopose.models.train import RECIPES, TrainConfig, model_from_checkpoint, train
from holopose.optics.setup import SetUp
from holopose.simulate.dataset import preset, write_dataset

BANKS = ("sweep-train", "sweep-val", "sweep-test")
RANDOM_TEST = "random-test"
RANDOM_ROWS = 300


def bank_path(out: Path, name: str, crop: int) -> Path:
    return out / "data" / f"{name}-{crop}.h5"


def make_data(out: Path, crop: int) -> None:
    setup = SetUp.default()
    specs = {name: preset(name, crop=crop) for name in BANKS}
    test = preset("paper-test", crop=crop)
    specs[RANDOM_TEST] = dataclasses.replace(test, indices=tuple(range(RANDOM_ROWS)))
    for name, spec in specs.items():
        path = bank_path(out, name, crop)
        path.parent.mkdir(parents=True, exist_ok=True)
        # write_dataset resumes a partial bank chunk by chunk and skips a complete one.
        write_dataset(path, setup, spec, progress=True)


def config(out: Path, crop: int, epochs: int, batch: int, threads: int, seed: int
           ) -> TrainConfig:
    recipe = dict(RECIPES["paper"], epochs=epochs, batch_size=batch)
    return TrainConfig(arch="tinygedanken-1", out=str(out / "tg1"),
                       train_data=str(bank_path(out, "sweep-train", crop)),
                       val_data=str(bank_path(out, "sweep-val", crop)),
                       z_range_um=(-92.5, 92.5), seed=seed, threads=threads, **recipe)


def _every(path: Path, every: int) -> Path:
    """A bank of every ``every``-th row of ``path`` (its rows are in Z order: a stride keeps
    the whole range), written once beside it."""
    if every == 1:
        return path
    sub = path.with_name(f"{path.stem}-every{every}.h5")
    if sub.exists():
        return sub
    part = sub.with_name(sub.name + ".part")
    with h5py.File(path, "r") as f, h5py.File(part, "w") as g:
        rows = np.flatnonzero(f["done"][:])[::every]
        for name in ("holograms", "poses", "index", "done", "windows"):
            g.create_dataset(name, data=f[name][:][rows] if name != "holograms"
                             else np.stack([f[name][int(r)] for r in rows]))
        for key, value in f.attrs.items():
            g.attrs[key] = value
    part.rename(sub)
    return sub


def evaluate(out: Path, crop: int, every: int = 1) -> dict:
    run = out / "tg1"
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    epochs_done = int(ckpt["epoch"]) + 1
    model = model_from_checkpoint(run, save=False)
    model.metadata["epochs_completed"] = epochs_done
    model.metadata["protocol"] = "sweep reading of the seed paper (benchmarks/paper_protocol.py)"
    snapshot = out / f"model-epoch-{epochs_done}"
    save_model(model, snapshot)
    record: dict = {"epochs_completed": epochs_done, "model": str(snapshot), "every": every,
                    "tests": {}}
    for name in ("sweep-test", RANDOM_TEST):
        bank = _every(bank_path(out, name, crop), every)
        res = evaluate_models(str(bank), [str(snapshot), DEFAULT_Z_MODEL], progress=True)
        record["tests"][name] = {key: {"n": res["n"], "one_crop": stats["one_crop"],
                                       "default": stats["default"]}
                                 for key, stats in res["models"].items()}
    path = out / f"eval-epoch-{epochs_done}.json"
    path.write_text(json.dumps(record, indent=2))
    return record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stage", choices=["data", "train", "eval"], required=True)
    ap.add_argument("--out", type=Path, default=Path("runs/paper-protocol"))
    ap.add_argument("--crop", type=int, default=384, help="stored window side, px")
    ap.add_argument("--epochs", type=int, default=330)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seed", type=int, default=25)
    ap.add_argument("--every", type=int, default=1, help="evaluate every N-th test row (the "
                    "7 x 7 grid costs about 0.4 s a hologram and model)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.stage == "data":
        make_data(args.out, args.crop)
        print(json.dumps({"stage": "data", "seconds": round(time.perf_counter() - t0, 1)}))
    elif args.stage == "train":
        if args.threads:
            torch.set_num_threads(args.threads)
        train(config(args.out, args.crop, args.epochs, args.batch_size, args.threads, args.seed))
    else:
        rec = evaluate(args.out, args.crop, args.every)
        print(f"sweep-trained tinygedanken-1 at epoch {rec['epochs_completed']}")
        print("| test bank | model | one-crop MAE (um) | one-crop max (um) | 7 x 7 median MAE "
              "(um) | 7 x 7 max (um) |\n| --- | --- | --- | --- | --- | --- |")
        for bank, models in rec["tests"].items():
            for name, r in models.items():
                one, grid = r["one_crop"], r["default"]
                print(f"| {bank} ({r['n']}) | {name} | {one['mae_um']:.3f} | {one['max_um']:.2f} "
                      f"| {grid['mae_um']:.3f} | {grid['max_um']:.2f} |")
        if args.json:
            print(json.dumps(rec))
        first = next(iter(rec["tests"]["sweep-test"].values()))
        if not math.isfinite(first["one_crop"]["mae_um"]):
            raise SystemExit("evaluation gave no finite error")


if __name__ == "__main__":
    main()
