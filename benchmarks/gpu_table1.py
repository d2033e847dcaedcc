"""Paper Table 1 on a CUDA GPU: simulate the banks, train TinyGedanken-1, -2 and -4, evaluate.

    python benchmarks/gpu_table1.py --out runs/gpu-table1 --epochs 1500,1000,600
    python benchmarks/gpu_table1.py --out runs/tg1-v2 --archs tinygedanken-1 --epochs 5000 \
        --alpha-max-rad 3.14159      # tinygedanken-1 again: today's default, alpha anywhere

Everything happens on the card, from nothing but this repository (the device machine has no
network and no data): the paper-train / paper-val windows (256 x 256, random positions) and the
first ``--test-holograms`` frames of the held-out paper-test preset are simulated there, each
architecture is trained on the paper's recipe (500 holograms an epoch, 16 validation holograms,
log-cosh, Adam with weight decay 1e-4) for its share of ``--epochs``. The last
``--frozen-share`` of each run's epochs continues with frozen BatchNorm statistics
(``TrainConfig.freeze_batchnorm``, lr 1e-4 to 5e-6; on the CPU, 60 epochs from the third
CPU run's weights gave a validation MAE of 2.24 um against 2.49 um with batch statistics).
Each finished model is calibrated on the validation bank (``calibrate_model``, never the test
set; a calibration that fails is recorded and the model goes on uncalibrated). All are then
evaluated, with and without their correction, by ``holopose evaluate``'s two protocols (one
random crop; the median of a 7 x 7 grid).

Writes to ``--out``: ``table1.json`` (the card's name, the wall time of every stage, the
errors), ``table1.md``, each run's folder (log.csv, loss.png, model.safetensors + .json) and
the evaluation's errors.csv and fig3.png. The banks are written to ``--data`` (default: a
``data`` folder inside ``--out``; pass a scratch folder so that they do not come back).

Without CUDA it says so and exits with status 2; ``--dry-run`` runs the same stages on the CPU
at toy sizes, to check the script itself.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--data", default=None, help="folder for the simulated banks")
    ap.add_argument("--archs", default="tinygedanken-1,tinygedanken-2,tinygedanken-4")
    ap.add_argument("--epochs", default="1500,1000,600",
                    help="epochs per architecture (one value, or one per --archs entry)")
    ap.add_argument("--frozen-share", type=float, default=0.2,
                    help="share of each run's epochs trained last with frozen BatchNorm "
                         "statistics (0: none)")
    ap.add_argument("--batch-size", type=int, default=50)
    ap.add_argument("--train-holograms", type=int, default=13713)
    ap.add_argument("--val-holograms", type=int, default=1522)
    ap.add_argument("--test-holograms", type=int, default=600)
    ap.add_argument("--grid", type=int, default=7)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--alpha-max-rad", type=float, default=None,
                    help="|alpha| bound of every bank (default the presets' 0.07 rad; pi for "
                         "the full circle, as a model that serves any angle needs)")
    ap.add_argument("--dry-run", action="store_true", help="CPU, toy sizes: check the script")
    args = ap.parse_args(argv)

    if args.dry_run:
        device = "cpu"
        # the calibration's cross-validation needs 50 frames
        args.train_holograms, args.val_holograms, args.test_holograms = 8, 50, 2
        args.epochs, args.batch_size, args.grid = "3", 4, 2
    elif not torch.cuda.is_available():
        print("no CUDA device: this script needs one (or --dry-run)", file=sys.stderr)
        return 2
    else:
        device = "cuda"
    from holopose.models.calibrate import calibrate_model
    from holopose.models.evaluate import evaluate_models
    from holopose.models.train import RECIPES, TrainConfig, train
    from holopose.optics.setup import SetUp
    from holopose.simulate.dataset import preset, write_dataset

    archs = args.archs.split(",")
    epochs = [int(e) for e in args.epochs.split(",")]
    if len(epochs) == 1:
        epochs *= len(archs)
    if len(epochs) != len(archs):
        raise SystemExit(f"--epochs needs one value or {len(archs)}, got {args.epochs!r}")
    if not 0.0 <= args.frozen_share < 1.0:
        raise SystemExit(f"--frozen-share must be in [0, 1), got {args.frozen_share}")
    out = Path(args.out)
    data = Path(args.data) if args.data else out / "data"
    out.mkdir(parents=True, exist_ok=True)
    data.mkdir(parents=True, exist_ok=True)
    setup = SetUp.default()
    record: dict = {"device": torch.cuda.get_device_name(0) if device == "cuda" else "cpu",
                    "torch": torch.__version__, "args": vars(args), "seconds": {}}

    @contextlib.contextmanager
    def stage(name: str):
        t0 = time.perf_counter()
        yield
        record["seconds"][name] = round(time.perf_counter() - t0, 1)
        print(f"{name}: {record['seconds'][name]} s", flush=True)

    def bank(name: str, n: int, crop: int | None) -> str:
        spec = preset(name, crop=crop)
        spec = dataclasses.replace(spec, indices=tuple(int(i) for i in spec.rows[:n]))
        if args.alpha_max_rad is not None:
            spec = dataclasses.replace(spec, alpha_max_rad=float(args.alpha_max_rad))
        if crop is not None:
            spec = dataclasses.replace(spec, crop_position="random")
        with stage(f"simulate {name} ({n} holograms)"):
            path = write_dataset(data / f"{name}.h5", setup, spec, progress=False,
                                 device=device)
        return str(path)

    train_h5 = bank("paper-train", args.train_holograms, 256)
    val_h5 = bank("paper-val", args.val_holograms, 256)
    test_h5 = bank("paper-test", args.test_holograms, None)

    recipe = dict(RECIPES["paper"], batch_size=args.batch_size)
    if args.dry_run:
        recipe.update(samples_per_epoch=8, val_samples=4)
    # evaluate lists a calibrated model twice, with and without its correction
    final = []
    for arch, n_epochs in zip(archs, epochs):
        n_frozen = round(n_epochs * args.frozen_share)
        phases = [(arch, n_epochs - n_frozen, {})]
        if n_frozen:
            phases.append((f"{arch}-frozen", n_frozen,
                           {"freeze_batchnorm": True, "lr": 1e-4, "lr_final": 5e-6}))
        init = "physics"
        for name, n, extra in phases:
            cfg = TrainConfig(arch=arch, out=str(out / name), train_data=train_h5,
                              val_data=val_h5, z_range_um=(-92.5, 92.5), seed=args.seed,
                              device=device, setup=setup.to_dict(), init=init,
                              **dict(recipe, epochs=n, **extra))
            with stage(f"train {name} ({n} epochs)"):
                init = str(train(cfg, progress=False))
        # a failed calibration (say, a model whose error folds Z back) must not cost the
        # evaluation of everything trained so far on a card lent for minutes
        with stage(f"calibrate {arch}"):
            try:
                rep = calibrate_model(init, val_h5, out / f"{arch}-cal" / "model",
                                      progress=False)
            except ValueError as err:
                rep = {"error": str(err)}
        record.setdefault("calibration", {})[arch] = {
            k: rep[k] for k in ("knot_um", "cv_rmse_um", "rmse_before_um", "rmse_after_um",
                                "error") if k in rep}
        if "out" in rep:
            final.append(rep["out"])
        else:
            final.append(init)
            print(f"calibrate {arch}: {rep['error']}", flush=True)

    with stage("evaluate"):
        result = evaluate_models(test_h5, final, out=out / "eval", grid=args.grid,
                                 seed=args.seed, progress=False)
    record["evaluation"] = result
    (out / "table1.md").write_text(result["table"] + "\n")
    tmp = out / ".table1.json.part"
    tmp.write_text(json.dumps(record, indent=1, default=str))
    tmp.replace(out / "table1.json")
    print(result["table"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
