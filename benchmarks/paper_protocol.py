"""The seed paper's protocol under the sweep reading: tinygedanken-1 trained and tested on one
scene's dense Z sweep (issue 25, item 3).

    python benchmarks/paper_protocol.py --stage data            # the three sweep banks
    python benchmarks/paper_protocol.py --stage train --threads 1  # resumes; stop any time
    python benchmarks/paper_protocol.py --stage eval [--json]   # the last finished epoch

The paper trains on "65,665 simulated holograms ranging along a distance Z of 185 um" (one every
2.8 nm) and tests on 1,791 over 140 um. Read as a sweep: one scene (X, Y, alpha fixed, no tilt),
Z evenly spaced; the presets sweep-train (13,713), sweep-val (1,522) and sweep-test (1,791 with
|Z| <= 70 um) are disjoint rows of that one sweep (`holopose.simulate.dataset`). Every bank
stores the same centred ``--crop`` window of the frame (the scene does not move), and training
draws random 128 x 128 crops from it: 500 holograms an epoch, 16 validation holograms an epoch,
log-cosh, Adam with weight decay 1e-4 (the "paper" recipe, 5,000 epochs).

The evaluation takes the run's last finished epoch (``model_from_checkpoint``, batch-norm
statistics refreshed on training crops) and reports the one-crop MAE and max error on
sweep-test (the paper's 280 nm and 1.3 um), with the grid-of-crops median beside them; it writes
``OUT/eval-epoch-N.json``. A test against random scenes (the paper-test preset) can be added
with ``--also-random BANK`` (a bank of random scenes at the same set-up, e.g. written by
``holopose simulate --preset paper-test --crop 384``).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from holopose.models.evaluate import evaluate_models
from holopose.models.store import save_model
from holopose.models.train import RECIPES, TrainConfig, model_from_checkpoint, train
from holopose.optics.setup import SetUp
from holopose.simulate.dataset import preset, write_dataset

BANKS = ("sweep-train", "sweep-val", "sweep-test")


def bank_path(out: Path, name: str, crop: int) -> Path:
    return out / "data" / f"{name}-{crop}.h5"


def make_data(out: Path, crop: int) -> None:
    setup = SetUp.default()
    for name in BANKS:
        path = bank_path(out, name, crop)
        path.parent.mkdir(parents=True, exist_ok=True)
        # write_dataset resumes a partial bank chunk by chunk and skips a complete one.
        write_dataset(path, setup, preset(name, crop=crop), progress=True)


def config(out: Path, crop: int, epochs: int, threads: int, seed: int) -> TrainConfig:
    recipe = dict(RECIPES["paper"], epochs=epochs)
    return TrainConfig(arch="tinygedanken-1", out=str(out / "tg1"),
                       train_data=str(bank_path(out, "sweep-train", crop)),
                       val_data=str(bank_path(out, "sweep-val", crop)),
                       z_range_um=(-92.5, 92.5), seed=seed, threads=threads, **recipe)


def evaluate(out: Path, crop: int, also_random: str | None) -> dict:
    run = out / "tg1"
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    epochs_done = int(ckpt["epoch"]) + 1
    model = model_from_checkpoint(run, save=False)
    model.metadata["epochs_completed"] = epochs_done
    model.metadata["protocol"] = "sweep reading of the seed paper (benchmarks/paper_protocol.py)"
    snapshot = out / f"model-epoch-{epochs_done}"
    save_model(model, snapshot)
    banks = [str(bank_path(out, "sweep-test", crop))] + ([also_random] if also_random else [])
    record: dict = {"epochs_completed": epochs_done, "model": str(snapshot), "tests": {}}
    for bank in banks:
        res = evaluate_models(bank, [str(snapshot)], progress=True)
        stats = next(iter(res["models"].values()))
        record["tests"][bank] = {"n": res["n"], "one_crop": stats["one_crop"],
                                 "default": stats["default"]}
    path = out / f"eval-epoch-{epochs_done}.json"
    path.write_text(json.dumps(record, indent=2))
    return record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stage", choices=["data", "train", "eval"], required=True)
    ap.add_argument("--out", type=Path, default=Path("runs/paper-protocol"))
    ap.add_argument("--crop", type=int, default=384, help="stored window side, px")
    ap.add_argument("--epochs", type=int, default=5000)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--seed", type=int, default=25)
    ap.add_argument("--also-random", default=None, help="a bank of random scenes to test on too")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.stage == "data":
        make_data(args.out, args.crop)
        print(json.dumps({"stage": "data", "seconds": round(time.perf_counter() - t0, 1)}))
    elif args.stage == "train":
        if args.threads:
            torch.set_num_threads(args.threads)
        train(config(args.out, args.crop, args.epochs, args.threads, args.seed))
    else:
        rec = evaluate(args.out, args.crop, args.also_random)
        for bank, r in rec["tests"].items():
            one = r["one_crop"]
            print(f"{bank}: epoch {rec['epochs_completed']}, one-crop MAE "
                  f"{one['mae_um'] * 1e3:.0f} nm, max {one['max_um'] * 1e3:.0f} nm; grid median "
                  f"MAE {r['default']['mae_um'] * 1e3:.0f} nm (n = {r['n']})")
        if args.json:
            print(json.dumps(rec))
        if not math.isfinite(next(iter(rec["tests"].values()))["one_crop"]["mae_um"]):
            raise SystemExit("evaluation gave no finite error")


if __name__ == "__main__":
    main()
