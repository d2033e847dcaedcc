"""`holopose` command line: info, reconstruct, simulate, merge, focus, decode, pose, track,
report, train, evaluate, export, demo, bench."""
from __future__ import annotations

import functools
import json
import math
import sys
from pathlib import Path
from typing import Any, Callable

import click
import numpy as np

from holopose import __version__


def _load_setup(path: str | None, shape: tuple[int, int] | None = None):
    from holopose.optics.setup import SetUp
    setup = SetUp.from_toml(path) if path else SetUp.default()
    if shape is not None and tuple(shape) != setup.shape:
        setup = setup.replace(shape=tuple(int(s) for s in shape))
    return setup


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.generic,)):
        return value.item()
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def _emit(as_json: bool, record: dict[str, Any], text: str) -> None:
    if as_json:
        click.echo(json.dumps(record, indent=None, default=_json_default))
    else:
        click.echo(text)


def _friendly(fn: Callable) -> Callable:
    """Turn library errors into one clear line and exit code 1 (JSON with --json)."""
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (ValueError, TypeError, FileNotFoundError, FileExistsError, OSError) as exc:
            if kwargs.get("as_json"):
                click.echo(json.dumps({"error": str(exc), "type": type(exc).__name__}))
                sys.exit(1)
            raise click.ClickException(str(exc)) from exc
    return wrapper


_json_opt = click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
_setup_opt = click.option("--setup", "setup_path", type=click.Path(dir_okay=False),
                          default=None, help="Set-up TOML (default: the reference set-up).")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="holopose")
def cli() -> None:
    """holopose: 3D pose of a megarena pattern from off-axis digital holograms.

    Lengths are object-space micrometres, angles radians. Every command takes --setup
    FILE.toml (default: the 10x reference set-up) and --json for machine-readable output.
    """


# ------------------------------------------------------------------------------------ info
@cli.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--page", type=int, default=0, show_default=True, help="Page of a TIFF stack.")
@_setup_opt
@_json_opt
@_friendly
def info(file: str, page: int, setup_path: str | None, as_json: bool) -> None:
    """Shape, dtype, statistics and the detected off-axis carrier of a hologram FILE."""
    from holopose.io import read_image
    from holopose.optics import NoCarrierError, detect_carrier
    img = read_image(file, page=page)
    setup = _load_setup(setup_path)
    arr = img.astype(np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{file} contains NaN or infinite values")
    max_dn = np.iinfo(img.dtype).max if img.dtype.kind in "ui" else None
    sat = float((img >= max_dn).mean() * 100) if max_dn is not None else None
    rec: dict[str, Any] = {
        "file": file, "shape": list(img.shape), "dtype": str(img.dtype),
        "min": float(arr.min()), "max": float(arr.max()), "mean": float(arr.mean()),
        "std": float(arr.std()), "p1": float(np.percentile(arr, 1)),
        "p99": float(np.percentile(arr, 99)), "saturated_percent": sat}
    try:
        peak = detect_carrier(img, setup)
        rec["carrier"] = {"fx_cpp": peak.fx, "fy_cpp": peak.fy,
                          "magnitude_cpp": math.hypot(peak.fx, peak.fy),
                          "fringe_period_px": peak.fringe_period_px,
                          "angle_deg": math.degrees(math.atan2(peak.fy, peak.fx)),
                          "peak_to_median": peak.ratio, "source": peak.source,
                          "margin": peak.margin if math.isfinite(peak.margin) else None,
                          "width_bins": peak.width_bins,
                          "offset_from_setup_cpp": peak.offset_cpp,
                          "lattice_lobes_passed_over": [list(r) for r in peak.rejected]}
        ctext = (f"carrier   (fx, fy) = ({peak.fx:+.5f}, {peak.fy:+.5f}) cycles/px, "
                 f"|f| = {math.hypot(peak.fx, peak.fy):.4f}, fringe {peak.fringe_period_px:.3f}"
                 f" px, {peak.ratio:.0f}x the median spectrum, found {peak.source}"
                 f" ({peak.offset_cpp:.4f} cycles/px from the set-up's), {peak.margin:.1f}x the"
                 f" next peak" + (f"; passed over {len(peak.rejected)} stronger lattice lobe(s)"
                                  if peak.rejected else ""))
    except NoCarrierError as exc:
        rec["carrier"] = None
        rec["carrier_error"] = str(exc)
        ctext = f"carrier   none: {exc}"
    sat_text = "n/a" if sat is None else f"{sat:.3f} %"
    _emit(as_json, rec,
          f"{file}\nshape     {img.shape[0]} x {img.shape[1]} (rows x cols), {img.dtype}\n"
          f"values    min {rec['min']:g}, max {rec['max']:g}, mean {rec['mean']:.2f}, "
          f"std {rec['std']:.2f}, p1-p99 {rec['p1']:g}-{rec['p99']:g}\n"
          f"saturated {sat_text}\n{ctext}")


# ----------------------------------------------------------------------------- reconstruct
def _to_uint8(x: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    lo = float(np.percentile(x, 0.5)) if lo is None else lo
    hi = float(np.percentile(x, 99.5)) if hi is None else hi
    if hi <= lo:
        hi = lo + 1.0
    return np.clip((x - lo) / (hi - lo) * 255.0 + 0.5, 0, 255).astype(np.uint8)


@cli.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--z-um", type=float, required=True, help="Refocus distance Z, um.")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="recon.png (amplitude, plus recon_phase.png), .npz (complex field), .npy "
                   "or .tif (amplitude and phase pages).")
@click.option("--crop", type=int, default=None, help="Crop the spectrum to CROP x CROP.")
@click.option("--remove-tilt", is_flag=True, help="Remove the best-fit phase ramp.")
@click.option("--page", type=int, default=0, show_default=True)
@_setup_opt
@_json_opt
@_friendly
def reconstruct(file: str, z_um: float, out: str, crop: int | None, remove_tilt: bool,
                page: int, setup_path: str | None, as_json: bool) -> None:
    """Demodulate hologram FILE and refocus it by --z-um; write the field to --out."""
    import holopose
    from holopose.io import read_image, write_image
    from holopose.io.writers import atomic_path
    out_path = Path(out)
    suffix = out_path.suffix.lower()
    if suffix not in (".png", ".npz", ".npy", ".tif", ".tiff"):
        raise ValueError(f"--out must end in .png, .npz, .npy or .tif, got {out!r}")
    img = read_image(file, page=page)
    setup = _load_setup(setup_path, img.shape)
    field = holopose.demodulate(img, setup, crop=crop, remove_tilt=remove_tilt)
    field = holopose.propagate(field, z_um, setup)
    values = field.numpy()
    amp, phase = np.abs(values), np.angle(values)
    written = [str(out_path)]
    if suffix == ".png":
        write_image(out_path, _to_uint8(amp))
        phase_path = out_path.with_name(out_path.stem + "_phase.png")
        write_image(phase_path, _to_uint8(phase, -math.pi, math.pi))
        written.append(str(phase_path))
    elif suffix == ".npz":
        with atomic_path(out_path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, field=values, pixel_um=field.pixel_um, z_um=z_um,
                                    carrier_cpp=np.asarray(field.carrier_cpp),
                                    wavelength_um=setup.wavelength_um)
    elif suffix == ".npy":
        write_image(out_path, values)
    else:
        write_image(out_path, np.stack([amp, phase]).astype(np.float32))
    rec = {"file": file, "z_um": z_um, "out": written, "shape": list(values.shape),
           "pixel_um": field.pixel_um, "carrier_cpp": list(field.carrier_cpp or ())}
    _emit(as_json, rec, f"refocused {file} by Z = {z_um:g} um -> {', '.join(written)} "
                        f"({values.shape[0]} x {values.shape[1]}, {field.pixel_um:.4f} um/px)")


# -------------------------------------------------------------------------------- simulate
def _parse_pose(text: str):
    from holopose.pattern.frame import Pose
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (4, 6):
        raise ValueError(f"--pose takes x,y,z,alpha (um, um, um, rad) or "
                         f"x,y,z,alpha,beta,gamma, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"--pose values must be numbers, got {text!r}") from None
    names = ["x_um", "y_um", "z_um", "alpha_rad", "beta_rad", "gamma_rad"]
    return Pose(**dict(zip(names, values)))


def _parse_range(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise ValueError(f"--z-um takes A:B (um), got {text!r}") from None
    if a > b:
        raise ValueError(f"--z-um A:B needs A <= B, got {text!r}")
    return a, b


def _parse_shard(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard takes i/n (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard i/n needs 0 <= i < n, got {text!r}")
    return i, n


@cli.command()
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="f.tif/.png/.npy for one hologram (plus f.json), f.h5 for a dataset.")
@click.option("--pose", "pose_text", default=None, help="One hologram: x,y,z,alpha[,beta,gamma].")
@click.option("--z-um", "z_range", default=None, help="Dataset: Z range A:B, um.")
@click.option("--n", type=int, default=None, help="Dataset: number of holograms.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--preset", type=click.Choice(["paper-full", "paper-train", "paper-val",
                                             "paper-test"]), default=None,
              help="A paper dataset (see README for sizes).")
@click.option("--crop", type=int, default=None, help="Store only a CROP x CROP window.")
@click.option("--crop-position", type=click.Choice(["centre", "random"]), default="centre",
              show_default=True, help="Where the stored window sits (random: a bank for "
                                      "training).")
@click.option("--alpha-rad", type=float, default=None, help="Fixed in-plane angle (dataset).")
@click.option("--alpha-max-rad", type=float, default=0.07, show_default=True,
              help="Uniform |alpha| bound when --alpha-rad is not given.")
@click.option("--shard", "shard_text", default=None, help="Write shard i/n of the dataset.")
@click.option("--no-noise", is_flag=True, help="No shot/read noise.")
@click.option("--overwrite", is_flag=True)
@click.option("--device", default=None, help="torch device (cpu, cuda).")
@_setup_opt
@_json_opt
@_friendly
def simulate(out: str, pose_text: str | None, z_range: str | None, n: int | None, seed: int,
             preset: str | None, crop: int | None, crop_position: str,
             alpha_rad: float | None,
             alpha_max_rad: float, shard_text: str | None, no_noise: bool, overwrite: bool,
             device: str | None, setup_path: str | None, as_json: bool) -> None:
    """Simulate one hologram (--pose) or a dataset (--z-um A:B --n N, or --preset)."""
    from holopose.io import write_image
    from holopose.optics.setup import atomic_write_bytes
    setup = _load_setup(setup_path)
    out_path = Path(out)
    if pose_text is not None:
        if z_range or n or preset or shard_text:
            raise ValueError("--pose makes one hologram; do not combine it with --z-um, --n, "
                             "--preset or --shard")
        pose = _parse_pose(pose_text)
        if out_path.suffix.lower() not in (".tif", ".tiff", ".png", ".npy"):
            raise ValueError(f"one hologram is written as .tif, .png or .npy, got {out!r}")
        if out_path.exists() and not overwrite:
            raise FileExistsError(f"{out_path} exists; pass --overwrite")
        from holopose.simulate import simulate_hologram
        holo = simulate_hologram(setup, pose, seed=seed, noise=not no_noise)
        side = out_path.with_suffix(".json")
        meta = {"pose": pose.to_dict(), "seed": seed, "noise": not no_noise,
                "setup": setup.to_dict(), "units": "um, rad", "holopose_version": __version__}
        write_image(out_path, holo)
        atomic_write_bytes(side, json.dumps(meta, indent=2).encode())
        _emit(as_json, {"out": str(out_path), "json": str(side), **meta},
              f"wrote {out_path} ({holo.shape[0]} x {holo.shape[1]} {holo.dtype}, mean "
              f"{holo.mean():.1f} DN) and {side}")
        return
    from holopose.simulate.dataset import DatasetSpec, preset as get_preset, write_dataset
    if out_path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"a dataset is written as .h5, got {out!r}")
    if preset:
        if z_range or n:
            raise ValueError("--preset fixes Z and N; do not give --z-um or --n")
        spec = get_preset(preset, crop=crop)
        if crop_position != "centre":
            import dataclasses
            spec = dataclasses.replace(spec, crop_position=crop_position)
    else:
        if z_range is None or n is None:
            raise ValueError("a dataset needs --z-um A:B and --n N (or --preset NAME); one "
                             "hologram needs --pose x,y,z,alpha")
        spec = DatasetSpec(n, _parse_range(z_range), seed=seed, crop=crop,
                           crop_position=crop_position, alpha_rad=alpha_rad,
                           alpha_max_rad=alpha_max_rad, noise=not no_noise)
    path = write_dataset(out_path, setup, spec, shard=_parse_shard(shard_text),
                         progress=not as_json, overwrite=overwrite, device=device)
    from holopose.simulate.dataset import read_dataset_info
    summary = read_dataset_info(path)
    summary.pop("setup")
    _emit(as_json, {"out": str(path), **summary},
          f"wrote {path}: {summary['n']} holograms {summary['shape']}, Z in {summary['z_um']}")


@cli.command()
@click.argument("out", type=click.Path(dir_okay=False))
@click.argument("shards", nargs=-1, type=click.Path(dir_okay=False), required=True)
@click.option("--overwrite", is_flag=True)
@_json_opt
@_friendly
def merge(out: str, shards: tuple[str, ...], overwrite: bool, as_json: bool) -> None:
    """Merge dataset shards (from `simulate --shard i/n`) into OUT."""
    from holopose.simulate.dataset import merge_shards, read_dataset_info
    path = merge_shards(out, shards, overwrite=overwrite)
    summary = read_dataset_info(path)
    summary.pop("setup")
    _emit(as_json, {"out": str(path), **summary},
          f"merged {len(shards)} shard(s) into {path}: {summary['n']} holograms")


# ----------------------------------------------------------------------------------- focus
@cli.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--method", default="tinygedanken-1", show_default=True,
              help="A model name or path, or 'classical'.")
@click.option("--crops", type=int, default=None,
              help="1 = one random crop (the paper's protocol); default: a grid of crops.")
@click.option("--seed", type=int, default=None, help="Seed of the random crops.")
@click.option("--z-range-um", "z_range", default=None, help="A:B (classical search range).")
@click.option("--page", type=int, default=0, show_default=True)
@_setup_opt
@_json_opt
@_friendly
def focus(file: str, method: str, crops: int | None, seed: int | None, z_range: str | None,
          page: int, setup_path: str | None, as_json: bool) -> None:
    """Estimate the in-focus distance Z of hologram FILE."""
    import warnings
    from holopose.focus import estimate_z
    from holopose.io import read_image
    img = read_image(file, page=page)
    setup = _load_setup(setup_path, img.shape)
    rng = _parse_range(z_range) if z_range else None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z = estimate_z(img, setup, method=method, crops=crops, seed=seed, z_range_um=rng)
    rec = z.as_dict()
    rec["warnings"] = [str(w.message) for w in caught]
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    _emit(as_json, rec, f"Z = {float(z):.3f} um ({method}, {z.n_crops} crop(s), "
                        f"{z.time_ms:.1f} ms)" + (" EXTRAPOLATED" if z.extrapolated else ""))


# ---------------------------------------------------------------------------------- decode
@cli.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--z-um", type=float, default=None,
              help="FILE is a hologram: reconstruct it at Z (um) first. Without it, FILE is "
                   "an in-focus image decoded as it is.")
@click.option("--period-um", type=float, default=None, help="Pattern period P (default: the "
              "set-up's).")
@click.option("--code-bits", type=int, default=None, help="Code depth N (default: the set-up's).")
@click.option("--pixel-um", type=float, default=None, help="Expected pixel size: refuse a "
              "decode whose measured pixel size differs by more than 3 %.")
@click.option("--detect-carrier", is_flag=True, help="Detect the off-axis carrier on FILE "
              "instead of using the set-up's (the detected one absorbs the target's tilt, which "
              "then shifts the refocused image by Z tan(2 tilt)).")
@click.option("--learned", default=None, metavar="MODEL", help="FILE is a hologram: read it "
              "with a learned-XY model (e.g. xynet-2) instead of reconstructing it.")
@click.option("--page", type=int, default=0, show_default=True)
@click.option("--max-tilt-rad", type=float, default=0.0, show_default=True,
              help="Accept the affine lattice of a target tilted out of plane by up to this "
                   "(0: square lattices only; a camera image of a tilted target needs it).")
@_setup_opt
@_json_opt
@_friendly
def decode(file: str, z_um: float | None, period_um: float | None, code_bits: int | None,
           pixel_um: float | None, detect_carrier: bool, learned: str | None, page: int,
           max_tilt_rad: float, setup_path: str | None, as_json: bool) -> None:
    """Absolute X, Y and alpha of the megarena pattern in FILE.

    FILE: a hologram (with --z-um, or --learned MODEL), an in-focus image, or a complex field
    (.npz from `holopose reconstruct`, or a complex .npy).
    """
    import time
    from holopose.io import read_image
    from holopose.pattern.decode import decode_pattern
    if learned is not None:
        if z_um is not None:
            raise ValueError("--learned reads the raw hologram: drop --z-um")
        from holopose.models.xynet import load_xy_model
        model = load_xy_model(learned)
        img = read_image(file, page=page)
        t0 = time.perf_counter()
        res = model.decode(img, _load_setup(setup_path, img.shape))
        rec = res.to_dict()
        mismatch = res.details.get("setup_mismatch", ())
        rec.pop("details", None)
        rec.update(time_ms=(time.perf_counter() - t0) * 1e3, model=learned,
                   setup_mismatch=list(mismatch))
        text = (f"X = {res.x_um:.4f} um, Y = {res.y_um:.4f} um, alpha = {res.alpha_rad:.6f} rad "
                f"({res.bits_read} bits, margin {res.margin:.1f}, {rec['time_ms']:.0f} ms, "
                f"{learned})" if res.decoded else f"not decoded: {res.reason}")
        _emit(as_json, rec, text)
        return
    if Path(file).suffix.lower() == ".npz":   # a complex field from `holopose reconstruct`
        try:
            with np.load(file, allow_pickle=False) as npz:
                img = npz["field"]
                if pixel_um is None and "pixel_um" in npz:
                    pixel_um = float(npz["pixel_um"])
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{file} is not a field written by `holopose reconstruct --out "
                             f"F.npz` ({exc})") from exc
        if z_um is not None:
            raise ValueError(f"{file} holds a reconstructed field already; drop --z-um")
    else:
        img = read_image(file, page=page)
    setup = _load_setup(setup_path, img.shape[-2:])
    t0 = time.perf_counter()
    data: Any = img
    if z_um is not None:
        from holopose.optics import reconstruct as _reconstruct
        carrier = None if detect_carrier else setup.carrier_cpp
        data = _reconstruct(img, setup, z_um, carrier_cpp=carrier)
        if pixel_um is None:
            pixel_um = setup.pixel_um
    res = decode_pattern(data, period_um=period_um or setup.pattern.period_um,
                         code_bits=code_bits or setup.pattern.code_bits, pixel_um=pixel_um,
                         max_tilt_rad=max_tilt_rad)
    rec = res.to_dict()
    rec.pop("details", None)
    rec["time_ms"] = (time.perf_counter() - t0) * 1e3
    rec["reconstructed_at_z_um"] = z_um
    if res.decoded:
        text = (f"X = {res.x_um:.4f} um, Y = {res.y_um:.4f} um, alpha = {res.alpha_rad:.6f} rad,"
                f" pixel {res.pixel_um:.5f} um ({res.bits_read} bits, margin {res.margin:.1f}, "
                f"{rec['time_ms']:.0f} ms)")
    else:
        text = f"not decoded: {res.reason}"
    _emit(as_json, rec, text)


# ----------------------------------------------------------------------------------- train
@cli.command()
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


@cli.command("train-xy")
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
@cli.command()
@click.argument("dataset", type=click.Path(dir_okay=False))
@click.option("--model", "models", multiple=True, default=["tinygedanken-1"],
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


# ----------------------------------------------------------------------------- calibrate
@cli.command()
@click.argument("frames", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--period-um", type=float, default=9.0, show_default=True,
              help="The pattern's period, um.")
@click.option("--code-bits", type=int, default=12, show_default=True,
              help="The pattern's code depth.")
@click.option("--background", type=click.Path(dir_okay=False), default=None,
              help="A frame without the specimen (flat mirror): the preferred source of the "
                   "carrier.")
@click.option("--z-range-um", default=None, help="MIN:MAX, where the target may be when beyond "
              "the Talbot range (about +-180 um).")
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="The calibrated set-up (TOML); its figure goes beside it (.png).")
@click.option("--no-fit-spherical", is_flag=True, help="Do not fit the spherical aberration "
              "from the agreement of the Talbot and classical Z (a model-based estimate).")
@_setup_opt
@_json_opt
@_friendly
def calibrate(frames: tuple[str, ...], period_um: float, code_bits: int,
              background: str | None, z_range_um: str | None, out: str,
              no_fit_spherical: bool, setup_path: str | None, as_json: bool) -> None:
    """Measure a set-up (carrier, pixel, curvature) from real FRAMES of a known megarena, check
    it by decoding, and write it as TOML for every command's --setup. The base set-up
    (--setup, default the reference one) gives the wavelength, NA and camera."""
    from holopose.calibration_figure import calibration_figure
    from holopose.io import read_image
    from holopose.pose.calibrate import calibrate_setup
    imgs = [read_image(f) for f in frames]
    base = _load_setup(setup_path, imgs[0].shape)
    bg = read_image(background) if background else None
    zr = _parse_range(z_range_um) if z_range_um else None
    setup, report = calibrate_setup(imgs, period_um=period_um, code_bits=code_bits, base=base,
                                    background=bg, z_range_um=zr,
                                    fit_spherical=not no_fit_spherical)
    path = setup.to_toml(out)
    figure = calibration_figure(imgs[0], report, Path(out).with_suffix(".png"))
    rec = {**report.to_dict(), "out": str(path), "figure": str(figure)}
    lines = [f"calibrated on {len(imgs)} frame(s) -> {path} (figure {figure})",
             f"  carrier   ({setup.carrier_cpp[0]:+.5f}, {setup.carrier_cpp[1]:+.5f}) cycles/px,"
             f" found {report.carrier_source}",
             f"  pixel     {setup.pixel_um:.5f} um (from the {period_um:g} um lattice)",
             f"  curvature {setup.curvature_per_um:.3g} /um (removed by demodulation)"]
    ast = report.astigmatism
    if ast.get("fitted"):
        lines.append(f"  astigmatism {ast['astigmatism_rad']:.3f} rad at "
                     f"{ast['astigmatism_angle_rad']:.3f} rad (from the lattice lobes)")
    sph = report.spherical
    if sph.get("fitted"):
        lines.append(f"  spherical aberration {sph['spherical_rad']:.3f} rad (closes a "
                     f"{sph['gap_before_um']:+.2f} um gap between the classical and Talbot Z "
                     f"to {sph['gap_after_um']:+.2f} um; holds if the dot model is right)")
    elif sph.get("skipped"):
        lines.append(f"  spherical aberration not fitted: {sph['skipped']}")
    if "cos_rad" in ast and not ast.get("fitted"):
        lines.append(f"  astigmatism below what the lobes resolve ("
                     f"{math.hypot(ast['cos_rad'], ast['sin_rad']):.3f} rad, sigma "
                     f"{math.hypot(ast['sigma_cos_rad'], ast['sigma_sin_rad']):.3f}): not set")
    for i, f in enumerate(report.frames):
        state = (f"decoded X {f.x_um:.3f} um, Y {f.y_um:.3f} um, alpha {f.alpha_rad:.5f} rad"
                 if f.decoded else f"not decoded: {f.reason}")
        lines.append(f"  frame {i}: Z {f.z_um:.2f} um (talbot), {f.z_classical_um:.2f} um "
                     f"(classical), {state}; side band {f.sideband_radius_cpp:.3f} cycles/px, "
                     f"envelope {f.envelope_ratio:.1f}x; diagonal/axial lobes "
                     f"{f.lobe_ratio:.3f} (dot model {f.lobe_ratio_model:.3f})")
    lines += [f"  warning: {w}" for w in report.warnings]
    _emit(as_json, rec, "\n".join(lines))


# ----------------------------------------------------------------------------- twin
@cli.command()
@click.argument("frame", type=click.Path(dir_okay=False))
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="The comparison figure (PNG).")
@click.option("--seed", type=int, default=0, show_default=True, help="The twin's noise seed.")
@_setup_opt
@_json_opt
@_friendly
def twin(frame: str, out: str, seed: int, setup_path: str | None, as_json: bool) -> None:
    """Compare a real FRAME with its simulated twin at the pose measured on it: histograms,
    radial spectra, lattice lobes order by order (what the set-up's dot model, envelope and
    levels still miss)."""
    from holopose.io import read_image
    from holopose.twin import compare_with_twin, twin_figure
    img = read_image(frame)
    setup = _load_setup(setup_path, img.shape)
    comp = compare_with_twin(img, setup, seed=seed)
    path = twin_figure(img, comp, out)
    rec = {**comp.to_dict(), "figure": str(path)}
    worst = int(np.argmax(np.abs(np.log(comp.lobe_ratio))))
    lv = comp.levels
    lines = [f"twin at X {comp.pose.x_um:.3f} um, Y {comp.pose.y_um:.3f} um, Z "
             f"{comp.pose.z_um:.2f} um -> {path}",
             f"  levels: real mean {lv['real']['mean']:.1f} DN, std {lv['real']['std']:.1f}; "
             f"twin mean {lv['twin']['mean']:.1f}, std {lv['twin']['std']:.1f}",
             f"  lattice lobes real / twin: {np.min(comp.lobe_ratio):.3f} .. "
             f"{np.max(comp.lobe_ratio):.3f} (furthest from 1 at order "
             f"{comp.lobe_orders[worst]})"]
    _emit(as_json, rec, "\n".join(lines))


# ----------------------------------------------------------------------------- calibrate-z
@cli.command("calibrate-z")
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
@cli.command()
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


# ------------------------------------------------------------------------------------ pose
@cli.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--z-method", default="talbot", show_default=True,
              help="talbot (lattice lobes), a Z model (tinygedanken-1), or classical.")
@click.option("--z-range-um", "z_range", default=None, help="A:B, um (see measure_pose).")
@click.option("--page", type=int, default=0, show_default=True)
@click.option("--check-z", is_flag=True, help="Also run the classical autofocus near the Talbot "
              "Z and say if the two differ by more than 1 um (about 1 s more).")
@_setup_opt
@_json_opt
@_friendly
def pose(file: str, z_method: str, z_range: str | None, page: int, check_z: bool,
         setup_path: str | None, as_json: bool) -> None:
    """The pose (X, Y, Z, alpha) of the pattern in one hologram FILE."""
    from holopose.io import read_image
    from holopose.pose import measure_pose
    img = read_image(file, page=page)
    setup = _load_setup(setup_path, img.shape[-2:])
    rng = _parse_range(z_range) if z_range else None
    res = measure_pose(img, setup, z_method=z_method, z_range_um=rng, check_z=check_z)
    rec = res.to_dict()
    text = (f"X = {res.x_um:.4f} um, Y = {res.y_um:.4f} um, Z = {res.z_um:.3f} um, alpha = "
            f"{res.alpha_rad:.6f} rad ({res.z_method} Z, {res.bits_read} bits, "
            f"{res.times_ms['total']:.0f} ms)" if res.decoded else
            f"not decoded: {res.reason} (Z = {res.z_um:.3f} um, {res.z_method})")
    if math.isfinite(res.z_check_um):
        text += f"\n  classical Z near it: {res.z_check_um:.3f} um"
    if res.z_note:
        text += f"\n  note: {res.z_note}"
    _emit(as_json, rec, text)


# ----------------------------------------------------------------------------------- track
@cli.command()
@click.argument("source")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="Pose file: .csv, or .jsonl for JSON lines.")
@click.option("--serve", default=None, metavar="tcp://HOST:PORT",
              help="Also stream the poses live: JSON lines over TCP (tcp://127.0.0.1:PORT), or "
                   "ZeroMQ PUB with zmq+tcp://HOST:PORT.")
@click.option("--reread-every", type=int, default=25, show_default=True,
              help="Frames between two code readings while tracking (0: only on doubt).")
@click.option("--max-frames", type=int, default=None)
@click.option("--z-prior-um", type=float, default=None,
              help="Z of the first frame to within +-30 um, if it may lie beyond the Talbot range.")
@click.option("--fps", type=float, default=None,
              help="Frame rate for the timestamps of files without any.")
@click.option("--wait-clients", type=int, default=0, show_default=True,
              help="With --serve: wait (up to 30 s) for this many clients before starting.")
@click.option("--overwrite", is_flag=True)
@_setup_opt
@_json_opt
@_friendly
def track(source: str, out: str, serve: str | None, reread_every: int, max_frames: int | None,
          z_prior_um: float | None, fps: float | None, wait_clients: int, overwrite: bool,
          setup_path: str | None, as_json: bool) -> None:
    """Track the pattern through SOURCE and write one pose per frame.

    SOURCE: a multi-page TIFF, a folder of images, a .npy stack (N, H, W), a video (.mp4,
    .avi, ...), sim:lissajous?frames=N&seed=S (a simulated live stream), or camera:CTI_FILE
    (GenICam through harvesters).
    """
    from holopose.runtime import tune_allocator
    from holopose.track import CsvSink, JsonLinesSink, Tracker, open_source, run_tracking
    tune_allocator()  # frame by frame: keep freed buffers rather than re-fault fresh pages
    out_path = Path(out)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    setup = _load_setup(setup_path)
    kw = {"fps": fps} if fps is not None and not source.startswith(("sim:", "camera:")) else {}
    src = open_source(source, setup=setup, **kw)
    first = None
    frames = iter(src)
    # The set-up's shape follows the stream's frames (a cropped camera, a 768 x 768 stack).
    for frame in frames:
        first = frame
        break
    if first is None:
        raise ValueError(f"{source} holds no frames")
    if first.image is not None and tuple(first.image.shape) != setup.shape:
        setup = setup.replace(shape=tuple(int(s) for s in first.image.shape))

    def all_frames():
        yield first
        yield from frames

    tracker = Tracker(setup, reread_every=reread_every, z_prior_um=z_prior_um)
    publishers = []
    if serve:
        publishers.append(_publisher(serve, wait_clients, as_json))
    sink = JsonLinesSink(out_path) if out_path.suffix.lower() in (".jsonl", ".ndjson") \
        else CsvSink(out_path)
    try:
        total = len(src) if hasattr(src, "__len__") else None
        summary = run_tracking(all_frames(), tracker, sinks=[sink], publishers=publishers,
                               max_frames=max_frames, progress=not as_json, total=total)
    finally:
        sink.close()
        for pub in publishers:
            summary_stats = pub.stats()
            pub.close()
    summary["out"] = str(out_path)
    if serve:
        summary["stream"] = summary_stats
    modes = ", ".join(f"{k} {v}" for k, v in summary["counts"].items() if v)
    _emit(as_json, summary, f"{summary['frames']} frames -> {out_path} ({modes}); tracker "
                            f"{summary['tracker_fps']:.0f} frames/s, median "
                            f"{summary['time_ms_median_all']:.1f} ms per frame")


def _publisher(spec: str, wait_clients: int, quiet: bool):
    from holopose.track import PoseServer, ZmqPublisher
    if spec.startswith("zmq+tcp://"):
        return ZmqPublisher(spec[len("zmq+"):])
    if not spec.startswith("tcp://"):
        raise ValueError(f"--serve takes tcp://HOST:PORT or zmq+tcp://HOST:PORT, got {spec!r}")
    host, _, port = spec[len("tcp://"):].rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--serve takes tcp://HOST:PORT, got {spec!r}")
    server = PoseServer(host=host, port=int(port)).start()
    if not quiet:
        click.echo(f"streaming poses on tcp://{server.address[0]}:{server.address[1]}", err=True)
    if wait_clients:
        server.wait_for_clients(wait_clients, timeout_s=30.0)
    return server


# ----------------------------------------------------------------------------------- report
@cli.command()
@click.argument("poses", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), required=True)
@click.option("--truth", type=click.Path(dir_okay=False), default=None,
              help="truth.csv of a simulated run (same frames).")
@click.option("--hologram", type=click.Path(dir_okay=False), default=None,
              help="One hologram of the run, shown beside its reconstruction and decoding.")
@click.option("--frame", "frame_row", type=int, default=None,
              help="Row of POSES whose Z reconstructs --hologram (default: the first decoded).")
@click.option("--title", default="holopose run", show_default=True)
@_setup_opt
@_json_opt
@_friendly
def report(poses: str, out: str, truth: str | None, hologram: str | None, frame_row: int | None,
           title: str, setup_path: str | None, as_json: bool) -> None:
    """Figures and a self-contained report.html from POSES (a pose CSV)."""
    from holopose.report import make_report
    img, setup = None, None
    if hologram is not None:
        from holopose.io import read_image
        img = read_image(hologram)
        setup = _load_setup(setup_path, img.shape[-2:])
    rec = make_report(poses, out, truth_csv=truth, title=title, hologram=img, setup=setup,
                      pose_index=frame_row)
    rec = {"summary": rec["summary"], "paths": {k: str(v) for k, v in rec["paths"].items()}}
    _emit(as_json, rec, rec["summary"] + f"\nwrote {Path(out) / 'report.html'}")


# ------------------------------------------------------------------------------------ demo
@cli.command()
@click.option("--out", type=click.Path(file_okay=False), default="demo-out", show_default=True)
@click.option("--frames", type=int, default=200, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--reread-every", type=int, default=25, show_default=True)
@_setup_opt
@_json_opt
@_friendly
def demo(out: str, frames: int, seed: int, reread_every: int, setup_path: str | None,
         as_json: bool) -> None:
    """Render a 3D Lissajous trajectory as a hologram stream, track it, report against truth."""
    from holopose.demo import run_demo
    rec = run_demo(out, frames=frames, seed=seed, setup=_load_setup(setup_path),
                   reread_every=reread_every, progress=not as_json)
    _emit(as_json, {k: v for k, v in rec.items() if k != "run"} | {"run": rec["run"]},
          rec["summary"])


# ----------------------------------------------------------------------------------- bench
@cli.group()
def bench() -> None:
    """Benchmarks (medians; see benchmarks/)."""


@bench.command("simulate")
@click.option("--size", type=int, default=1024, show_default=True)
@click.option("--repeats", type=int, default=7, show_default=True)
@click.option("--device", default="cpu", show_default=True)
@_json_opt
@_friendly
def bench_simulate_cmd(size: int, repeats: int, device: str, as_json: bool) -> None:
    """Simulated (SIZE x SIZE) holograms per second."""
    from holopose.bench import bench_simulate
    rec = bench_simulate(size=size, repeats=repeats, device=device)
    _emit(as_json, rec, f"simulate {size}x{size} on {device} ({rec['threads']} threads): "
                        f"{rec['median_s_per_hologram'] * 1e3:.0f} ms/hologram (median of "
                        f"{repeats}), {rec['holograms_per_s']:.2f} holograms/s, "
                        f"= {rec['ratio_to_fft2']:.0f} x one complex FFT2")


@bench.command("z")
@click.option("--models", default="tinygedanken-1,tinygedanken-2,tinygedanken-4,gedankennet,"
              "mobilenet,tvit", show_default=True)
@click.option("--repeats", type=int, default=50, show_default=True)
@click.option("--device", default="cpu", show_default=True)
@click.option("--no-onnx", is_flag=True)
@click.option("--no-compile", is_flag=True)
@click.option("--default-malloc", is_flag=True,
              help="Keep the C library's allocator settings (default: holopose.runtime."
                   "tune_allocator(), which keeps freed blocks and so avoids page faults).")
@click.option("--warmup", type=int, default=50, show_default=True,
              help="Batch-1 calls before each timing.")
@_json_opt
@_friendly
def bench_z_cmd(models: str, repeats: int, device: str, no_onnx: bool, no_compile: bool,
                default_malloc: bool, warmup: int, as_json: bool) -> None:
    """Z speed: batch-1 latency and throughput per model (eager, compile, ONNX), classical."""
    from holopose.bench import bench_z
    rec = bench_z(models.split(","), repeats=repeats, device=device, onnx=not no_onnx,
                  compile=not no_compile, tune_malloc=not default_malloc, warmup=warmup)
    alloc = rec["allocator"]
    _emit(as_json, rec, rec["table"] + f"\nallocator: {alloc['allocator']}, tuned: "
                        f"{alloc['applied']}; page faults per batch-1 call: " + ", ".join(
                            f"{r['model']} {r['eager_faults_per_call']:.0f}" for r in rec["rows"]))


@bench.command("xy")
@click.option("--size", type=int, default=1024, show_default=True)
@click.option("--repeats", type=int, default=21, show_default=True)
@click.option("--threads", type=int, default=None, help="torch threads (default: torch's).")
@click.option("--learned", default=None, metavar="MODEL",
              help="Also time a learned-XY model (e.g. xynet-2) on a 768 x 768 hologram.")
@_json_opt
@_friendly
def bench_xy_cmd(size: int, repeats: int, threads: int | None, learned: str | None,
                 as_json: bool) -> None:
    """XY/alpha decoding time per (SIZE x SIZE) image and field, against one complex FFT."""
    from holopose.bench import bench_xy
    rec = bench_xy(size=size, repeats=repeats, threads=threads, learned=learned)
    extra = "" if learned is None else (
        f"\n768x768 hologram: learned {rec['learned_768_s'] * 1e3:.1f} ms (map "
        f"{rec['learned_map_768_s'] * 1e3:.1f} ms), classical reconstruct + decode "
        f"{rec['classical_768_s'] * 1e3:.1f} ms")
    _emit(as_json, rec, f"decode {size}x{size} ({rec['threads']} threads): image "
                        f"{rec['image_s'] * 1e3:.1f} ms ({rec['image_ratio_to_fft2']:.1f} x FFT2), "
                        f"field {rec['field_s'] * 1e3:.1f} ms ({rec['field_ratio_to_fft2']:.1f} x"
                        f" FFT2); one complex FFT2 {rec['fft2_s'] * 1e3:.2f} ms (medians of "
                        f"{repeats})" + extra)


@bench.command("pipeline")
@click.option("--frames", type=int, default=60, show_default=True)
@click.option("--repeats", type=int, default=3, show_default=True)
@click.option("--threads", type=int, default=None, help="torch threads (default: torch's).")
@click.option("--reread-every", type=int, default=25, show_default=True)
@_json_opt
@_friendly
def bench_pipeline_cmd(frames: int, repeats: int, threads: int | None, reread_every: int,
                       as_json: bool) -> None:
    """Tracking and full absolute measurement: time per 1024 x 1024 frame against one FFT."""
    from holopose.bench import bench_pipeline
    from holopose.runtime import tune_allocator
    tune_allocator()  # as `holopose track` does
    rec = bench_pipeline(frames=frames, repeats=repeats, threads=threads,
                         reread_every=reread_every, progress=not as_json)
    modes = ", ".join(f"{k} {v:.1f} ms (x{rec['mode_counts_per_pass'][k]})"
                      for k, v in rec["mode_median_ms"].items())
    _emit(as_json, rec, f"tracking {rec['shape'][0]}x{rec['shape'][1]} ({rec['threads']} threads):"
                        f" {rec['tracking_s_per_frame'] * 1e3:.2f} ms per frame = "
                        f"{rec['tracking_ratio_to_fft2']:.2f} x one complex FFT2 "
                        f"({rec['fft2_s'] * 1e3:.2f} ms), {rec['tracking_fps']:.0f} frames/s; "
                        f"by mode: {modes}\nfull absolute measurement: "
                        f"{rec['absolute_s_per_frame'] * 1e3:.1f} ms = "
                        f"{rec['absolute_ratio_to_fft2']:.1f} x FFT2, "
                        f"{rec['absolute_fps']:.0f} frames/s\naccuracy over the {rec['frames']} "
                        f"frames: {rec['decoded']} decoded, max |X|,|Y| error "
                        f"{rec['max_xy_error_nm']:.1f} nm, Z MAE {rec['z_mae_um']:.3f} um")


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
