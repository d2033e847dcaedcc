"""Commands that make holograms: ``simulate`` (one, or a dataset) and ``merge`` (shards)."""
from __future__ import annotations

import json
from pathlib import Path

import click

from holopose import __version__
from holopose.cli.common import (_emit, _friendly, _json_opt, _load_setup, _parse_range,
                                  _setup_opt)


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


@click.command()
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="f.tif/.png/.npy for one hologram (plus f.json), f.h5 for a dataset.")
@click.option("--pose", "pose_text", default=None, help="One hologram: x,y,z,alpha[,beta,gamma].")
@click.option("--z-um", "z_range", default=None, help="Dataset: Z range A:B, um.")
@click.option("--n", type=int, default=None, help="Dataset: number of holograms.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--preset", type=click.Choice(["paper-full", "paper-train", "paper-val",
                                             "paper-test", "sweep-train", "sweep-val",
                                             "sweep-test"]), default=None,
              help="A paper dataset: random scenes (paper-*) or one scene's Z sweep "
                   "(sweep-*; see the Z results page).")
@click.option("--crop", type=int, default=None, help="Store only a CROP x CROP window.")
@click.option("--crop-position", type=click.Choice(["centre", "random"]), default="centre",
              show_default=True, help="Where the stored window sits (random: a bank for "
                                      "training).")
@click.option("--alpha-rad", type=float, default=None, help="Fixed in-plane angle (dataset).")
@click.option("--alpha-max-rad", type=float, default=None,
              help="Uniform |alpha| bound when --alpha-rad is not given (default 0.07 rad, "
                   "and a preset's own; pi: the full circle).")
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
             alpha_max_rad: float | None, shard_text: str | None, no_noise: bool, overwrite: bool,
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
        import dataclasses
        spec = get_preset(preset, crop=crop)
        # The pose draws and the noise follow what was asked; the preset fixes only Z, N,
        # the seed and the rows.
        changes: dict = {"crop_position": crop_position}
        if alpha_rad is not None:
            changes["alpha_rad"] = alpha_rad
        if alpha_max_rad is not None:
            changes["alpha_max_rad"] = alpha_max_rad
        if no_noise:
            changes["noise"] = False
        spec = dataclasses.replace(spec, **changes)
    else:
        if z_range is None or n is None:
            raise ValueError("a dataset needs --z-um A:B and --n N (or --preset NAME); one "
                             "hologram needs --pose x,y,z,alpha")
        # DatasetSpec's own default bound applies when none is given (no second 0.07 here).
        bound = {} if alpha_max_rad is None else {"alpha_max_rad": alpha_max_rad}
        spec = DatasetSpec(n, _parse_range(z_range), seed=seed, crop=crop,
                           crop_position=crop_position, alpha_rad=alpha_rad,
                           noise=not no_noise, **bound)
    path = write_dataset(out_path, setup, spec, shard=_parse_shard(shard_text),
                         progress=not as_json, overwrite=overwrite, device=device)
    from holopose.simulate.dataset import read_dataset_info
    summary = read_dataset_info(path)
    summary.pop("setup")
    _emit(as_json, {"out": str(path), **summary},
          f"wrote {path}: {summary['n']} holograms {summary['shape']}, Z in {summary['z_um']}")


@click.command()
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
