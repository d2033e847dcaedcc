"""Commands on learned models: ``train``, ``train-xy``, ``evaluate``, ``calibrate-z``,
``adapt``, ``export``."""
from __future__ import annotations

import click

from holopose.focus.estimate import DEFAULT_Z_MODEL

from holopose.cli.common import (_emit, _friendly, _json_opt, _load_setup, _parse_range,
                                  _setup_opt)


# ----------------------------------------------------------------------------------- train
@click.command()
@click.option("--arch", default="tinygedanken-1", show_default=True)
@click.option("--train", "train_data", default="simulate", show_default=True,
              help="HDF5 bank of simulated windows (holopose simulate --crop 256 "
                   "--crop-position random), or 'simulate' for on-the-fly frames.")
@click.option("--val", "val_data", default="simulate", show_default=True)
@click.option("--out", required=True, type=click.Path(file_okay=False))
@click.option("--recipe", type=click.Choice(["paper", "smoke"]), default="paper",
              show_default=True)
@click.option("--epochs", type=int, default=None)
@click.option("--batch-size", type=int, default=None)
@click.option("--lr", type=float, default=None, help="Starting learning rate (cosine decay).")
@click.option("--lr-final", type=float, default=None, help="Final learning rate.")
@click.option("--z-range-um", "z_range", default=None, help="Label range A:B (default: data's).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="auto", show_default=True)
@click.option("--threads", type=int, default=0)
@click.option("--init", default="physics", show_default=True,
              help="Starting weights: physics (refocus filter bank), random, or a model name "
                   "or path of the same architecture and Z range (continue a finished run).")
@click.option("--freeze-batchnorm", is_flag=True,
              help="Normalise with fixed population statistics instead of batch statistics "
                   "(for continuing a run: see TrainConfig.freeze_batchnorm).")
@click.option("--no-resume", is_flag=True, help="Start afresh even if a checkpoint exists.")
@_setup_opt
@_json_opt
@_friendly
def train(arch: str, train_data: str, val_data: str, out: str, recipe: str,
          epochs: int | None, batch_size: int | None, lr: float | None, lr_final: float | None,
          z_range: str | None, seed: int, device: str, threads: int, init: str,
          freeze_batchnorm: bool, no_resume: bool, setup_path: str | None,
          as_json: bool) -> None:
    """Train a Z model (resumes from OUT/checkpoint.pt). Multi-process: torchrun
    --nproc-per-node N -m holopose.cli.main train ..."""
    from holopose.models.train import RECIPES, TrainConfig, train as run_training
    params = dict(RECIPES[recipe])
    params["freeze_batchnorm"] = freeze_batchnorm
    for key, value in (("epochs", epochs), ("batch_size", batch_size), ("lr", lr),
                       ("lr_final", lr_final)):
        if value is not None:
            params[key] = value
    setup = _load_setup(setup_path)
    cfg = TrainConfig(arch=arch, out=out, train_data=train_data, val_data=val_data,
                      z_range_um=_parse_range(z_range) if z_range else None, seed=seed,
                      device=device, threads=threads, init=init, setup=setup.to_dict(),
                      **params)
    weights = run_training(cfg, resume=not no_resume, progress=not as_json)
    _emit(as_json, {"model": str(weights), "out": out}, f"trained {arch}: {weights}")


@click.command("train-xy")
@click.option("--out", required=True, type=click.Path(file_okay=False))
@click.option("--holograms", type=int, default=1200, show_default=True,
              help="Simulated 768 x 768 windows in the training bank.")
@click.option("--steps", type=int, default=3000, show_default=True)
@click.option("--batch-size", type=int, default=8, show_default=True)
@click.option("--crop", type=int, default=384, show_default=True)
@click.option("--lr", type=float, default=2e-3, show_default=True)
@click.option("--z-range-um", "z_range", default="-70:70", show_default=True)
@click.option("--seed", type=int, default=11, show_default=True)
@click.option("--threads", type=int, default=0, help="torch threads (0: torch's default).")
@click.option("--no-resume", is_flag=True, help="Start afresh even if a checkpoint exists.")
@_setup_opt
@_json_opt
@_friendly
def train_xy_cmd(out: str, holograms: int, steps: int, batch_size: int, crop: int, lr: float,
                 z_range: str, seed: int, threads: int, no_resume: bool, setup_path: str | None,
                 as_json: bool) -> None:
    """Train a learned-XY model (hologram -> dot map; resumes from OUT/checkpoint.pt)."""
    import torch
    from holopose.models.xynet import XYTrainConfig, train_xy
    if threads:
        torch.set_num_threads(threads)
    cfg = XYTrainConfig(out=out, holograms=holograms, steps=steps, batch=batch_size, crop=crop,
                        lr=lr, z_range_um=_parse_range(z_range), seed=seed)
    weights = train_xy(cfg, _load_setup(setup_path), progress=not as_json, resume=not no_resume)
    _emit(as_json, {"model": str(weights), "out": out}, f"trained learned XY: {weights}")


# -------------------------------------------------------------------------------- evaluate
@click.command()
@click.argument("dataset", type=click.Path(dir_okay=False))
@click.option("--model", "models", multiple=True, default=[DEFAULT_Z_MODEL],
              show_default=True,
              help="Model name/path, or talbot (lattice lobes, full frame); repeat for a table.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Folder for errors.csv, fig3.png, table1.md.")
@click.option("--limit", type=int, default=None, help="Only the first N holograms.")
@click.option("--grid", type=int, default=7, show_default=True, help="Crops per axis (default "
                                                                    "protocol).")
@click.option("--seed", type=int, default=0, show_default=True)
@_json_opt
@_friendly
def evaluate(dataset: str, models: tuple[str, ...], out: str | None, limit: int | None,
             grid: int, seed: int, as_json: bool) -> None:
    """Z errors on a held-out DATASET: MAE, RMSE, max, one-crop and default protocols."""
    from holopose.models.evaluate import evaluate_models
    rec = evaluate_models(dataset, list(models), out=out, limit=limit, grid=grid, seed=seed,
                          progress=not as_json)
    _emit(as_json, rec, rec["table"])


# ----------------------------------------------------------------------------- calibrate-z
@click.command("calibrate-z")
@click.argument("model")
@click.argument("dataset", type=click.Path(dir_okay=False))
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="Path (stem) of the calibrated model: the same weights, the correction in "
                   "its JSON.")
@click.option("--knot-um", type=float, default=None,
              help="Knot spacing of the correction, um (default: chosen by cross-validation).")
@click.option("--grid", type=int, default=3, show_default=True, help="Crops per axis of each "
              "frame.")
@click.option("--limit", type=int, default=None, help="Only the first N holograms.")
@_json_opt
@_friendly
def calibrate_z(model: str, dataset: str, out: str, knot_um: float | None, grid: int,
                limit: int | None, as_json: bool) -> None:
    """Fit MODEL's systematic Z error on a labelled DATASET (a validation bank or a stage
    sweep, never the test set) and write the calibrated model."""
    from holopose.models.calibrate import calibrate_model
    rep = calibrate_model(model, dataset, out, knot_um=knot_um, grid=grid, limit=limit,
                          progress=not as_json)
    cv = ", ".join(f"{k}: {v:.3f}" for k, v in rep["cv_rmse_um"].items())
    folded = rep["not_monotone"]
    passed = (f"; passed over, since Z would not increase: {', '.join(folded)} um"
              if folded else "")
    _emit(as_json, rep, f"calibrated {model} on {rep['n_frames']} frames: RMSE "
                        f"{rep['rmse_before_um']:.3f} -> {rep['rmse_after_um']:.3f} um (knots "
                        f"every {rep['knot_um']:g} um; cross-validated RMSE by spacing: {cv}"
                        f"{passed})\nwrote {rep['out']}")


# ---------------------------------------------------------------------------------- export
@click.command()
@click.argument("model")
@click.option("--onnx", "onnx_path", required=True, type=click.Path(dir_okay=False))
@click.option("--batch", type=int, default=1, show_default=True)
@_json_opt
@_friendly
def export(model: str, onnx_path: str, batch: int, as_json: bool) -> None:
    """Export MODEL (name or path) to ONNX (input: standardised crops (B, 1, S, S))."""
    from holopose.models.export import export_onnx
    path = export_onnx(model, onnx_path, batch=batch)
    _emit(as_json, {"onnx": str(path)}, f"wrote {path}")


# ----------------------------------------------------------------------------------- adapt
@click.command()
@click.argument("frames", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--setup", "setup_path", required=True, type=click.Path(dir_okay=False),
              help="The instrument's set-up TOML, calibrated (holopose calibrate): its dot "
                   "model defines the Talbot Z that labels the copies.")
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="Adaptation folder (the model, its banks and its run); resumes there.")
@click.option("--model", "base", default=DEFAULT_Z_MODEL, show_default=True,
              help="The learned model to start from (a name or a path).")
@click.option("--z-range-um", "z_range", default=None,
              help="The adapted model's range A:B (default: the base's width, centred on the "
                   "frames' Talbot Z).")
@click.option("--copies", type=int, default=240, show_default=True,
              help="Refocused copies per frame for training.")
@click.option("--epochs", type=int, default=300, show_default=True)
@click.option("--threads", type=int, default=0, help="CPU threads (default: torch's).")
@click.option("--check-frames", type=int, default=24, show_default=True,
              help="Refocused copies at random dz on which the base and the adapted model are "
                   "compared (and the model card's crop spread is measured).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--page", type=int, default=0, show_default=True,
              help="Page of multi-page frame files.")
@_json_opt
@_friendly
def adapt(frames: tuple[str, ...], setup_path: str, out: str, base: str, z_range: str | None,
          copies: int, epochs: int, threads: int, check_frames: int, seed: int, page: int,
          as_json: bool) -> None:
    """Bring a learned Z model to your instrument from your own FRAMES: their object waves,
    refocused by known dz and put back into the frames, labelled by each frame's Talbot Z plus
    dz, fine-tune MODEL (300 epochs at 4-4.5 s an epoch on two free CPU cores). Use the result
    with `holopose focus --method OUT` or `pose --z-method OUT`."""
    from pathlib import Path

    from holopose.focus.adapt import AdaptConfig, adapt_model
    from holopose.io import read_image
    imgs = [read_image(f, page=page) for f in frames]
    setup = _load_setup(setup_path, imgs[0].shape)
    config = AdaptConfig(base=base, z_range_um=_parse_range(z_range) if z_range else None,
                         copies=copies, epochs=epochs, threads=threads, seed=seed,
                         check_frames=check_frames)
    res = adapt_model(imgs, setup, out, config, frame_names=[Path(f).name for f in frames],
                      progress=not as_json)
    chk = res.check
    text = (f"adapted model: {res.model} (Z {res.z_range_um[0]:.1f}..{res.z_range_um[1]:.1f} "
            f"um; frames' Talbot Z "
            + ", ".join(f"{z:.2f} +- {s:.2f}" for z, s in zip(res.frames_z_um,
                                                               res.frames_sigma_um))
            + f" um; {res.seconds / 60:.1f} min)\n"
            f"  check on {chk['frames']} refocused copies of these frames (not an independent "
            f"test): base MAE {chk['base']['mae_um']:.2f} um, adapted "
            f"{chk['adapted']['mae_um']:.2f} um (max {chk['adapted']['max_um']:.2f} um)")
    _emit(as_json, res.to_dict(), text)
