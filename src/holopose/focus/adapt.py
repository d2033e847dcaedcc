"""Bring a learned Z model to the user's instrument, from the user's own frames, with no label
from outside (`holopose adapt`).

Each frame's object wave is refocused by known dz over the model's range and put back into
the frame (:class:`holopose.optics.refocus.HologramRefocus`): every property of the real frame
stays (dots, dust, envelope, aberrations, noise). Each copy is labelled by the frame's Talbot Z
(:func:`holopose.estimate_z`, ``method="talbot"``: the one definition of Z that the set-up's
dot model gives every method) plus its dz. The base model is fine-tuned on random crops of the
copies (batch-norm statistics measured on them), then calibrated on copies at dz
between the training ones, and written with a model card that says what it was adapted on.

Every step resumes: the labels, the two banks (chunk by chunk), the training (by epoch); a
finished step is skipped when the same frames and options are given again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import h5py
import numpy as np
import torch

from holopose.focus.estimate import DEFAULT_Z_MODEL, estimate_z
from holopose.optics._checks import as_real_image
from holopose.optics.refocus import HologramRefocus
from holopose.optics.setup import SetUp, atomic_write_bytes

__all__ = ["AdaptConfig", "AdaptResult", "adapt_model", "remap_z_range"]

#: Fewest validation copies a Z calibration is fitted on (its cross-validation's need).
MIN_CALIBRATION_COPIES = 50

#: Format tag of the state file that ties an adaptation folder to its frames and options.
STATE_FORMAT = "holopose-adapt-1"


@dataclass(frozen=True)
class AdaptConfig:
    """What an adaptation does (defaults: about 20-25 min for one 1024 x 1024 frame on two free
    CPU cores, estimated from the network's 4-4.5 s an epoch; 83 min measured on a shared
    machine). Adapt on several frames at different X, Y and alpha: one frame teaches its scene,
    not the instrument (docs: Adapt a learned Z).

    Attributes:
        base: the model to start from (a shipped name or a path).
        z_range_um: the adapted model's range; None: the base's width, centred on the frames'
            mean Talbot Z (so that the instrument's working Z sits mid-range).
        copies: refocused copies per frame for training, their labels evenly spaced over the
            range.
        val_every: one validation copy (at a dz halfway between two training ones) per this
            many training copies.
        epochs, samples_per_epoch, batch_size, lr, lr_final, weight_decay: the fine-tuning
            (Adam, cosine decay, log-cosh, random crops): the shipped tinygedanken-1-v2's
            schedule.
        freeze_batchnorm: keep the batch-norm statistics measured on the copies at the start
            (:attr:`TrainConfig.freeze_batchnorm`) instead of training with batch statistics
            (refreshed every epoch and at the end). Off: moving tinygedanken-1 to a new set-up,
            the batch-statistics pilot learned faster (docs/models/tinygedanken-1.md).
        seed: every random draw.
        threads: CPU threads (0: torch's default).
        check_frames: refocused full frames at random dz on which the adapted and the base
            model are compared and the crop spread of the model card is measured.
    """

    base: str = DEFAULT_Z_MODEL
    z_range_um: tuple[float, float] | None = None
    copies: int = 240
    val_every: int = 4
    epochs: int = 300
    samples_per_epoch: int = 500
    batch_size: int = 16
    lr: float = 1e-3
    lr_final: float = 1e-5
    weight_decay: float = 1e-4
    freeze_batchnorm: bool = False
    seed: int = 0
    threads: int = 0
    check_frames: int = 24

    def __post_init__(self) -> None:
        for name in ("copies", "val_every", "epochs", "samples_per_epoch", "batch_size",
                     "check_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"AdaptConfig.{name} must be a positive integer, got {value!r}")
        if self.copies < 2:
            raise ValueError(f"AdaptConfig.copies must be at least 2, got {self.copies}")
        if self.z_range_um is not None:
            lo, hi = (float(v) for v in self.z_range_um)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"AdaptConfig.z_range_um must be (min, max) with min < max, "
                                 f"got {self.z_range_um!r}")
            object.__setattr__(self, "z_range_um", (lo, hi))


@dataclass
class AdaptResult:
    """What :func:`adapt_model` wrote and measured.

    Attributes:
        model: the adapted model's path (give it as ``method=`` / ``--method``).
        z_range_um: its range.
        frames_z_um, frames_sigma_um: each frame's Talbot Z and its sigma (the labels' origin).
        check: the base and the adapted model on ``check_frames`` refocused copies at random dz
            (MAE, max, median crop spread, um): copies of the same frames, so an in-instrument
            but not an independent figure.
        seconds: wall time of this call.
    """

    model: str
    z_range_um: tuple[float, float]
    frames_z_um: list[float]
    frames_sigma_um: list[float]
    check: dict[str, Any] = field(default_factory=dict)
    seconds: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def remap_z_range(model: Any, z_range_um: tuple[float, float]) -> Any:
    """The same function of the crops under another output range: the final linear layer is
    rescaled so that Z = mid' + half' net'(x) equals the old mid + half net(x) (in place;
    returns the model). A fine-tuning for a range that holds Z beyond the base's starts where
    the base stands instead of from a shifted guess."""
    lo, hi = (float(v) for v in z_range_um)
    last = [m for m in model.net.modules() if isinstance(m, torch.nn.Linear)]
    if not last or last[-1].out_features != 1:
        raise ValueError(f"{model.arch} has no final linear layer to rescale; adapt it within "
                         f"its own range {model.z_range_um}")
    mid, half = model.z_mid, model.z_half
    new_mid, new_half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    with torch.no_grad():
        last[-1].weight.mul_(half / new_half)
        last[-1].bias.copy_((mid + half * last[-1].bias - new_mid) / new_half)
    model.z_range_um = (lo, hi)
    if "z_range_um" in model.metadata:
        model.metadata["z_range_um"] = [lo, hi]
    return model


def _frame_digest(img: torch.Tensor) -> str:
    return hashlib.sha256(img.numpy().tobytes()).hexdigest()[:16]


def _atomic_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_bytes(path, json.dumps(data, indent=2, default=str).encode())


def _labels(frames: list[torch.Tensor], setup: SetUp, progress: bool
            ) -> tuple[list[float], list[float]]:
    from tqdm.auto import tqdm
    zs, sigmas = [], []
    for k, img in enumerate(tqdm(frames, desc="Talbot Z of the frames", unit="frame",
                                 disable=not progress)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            z = estimate_z(img, setup, method="talbot", checked=True)
        if not math.isfinite(float(z)):
            raise ValueError(f"frame {k}: no Talbot Z (the lattice lobes were not found); "
                             f"adapt needs frames of the pattern, of at least 16 periods")
        if z.z_ambiguous:
            raise ValueError(f"frame {k}: its Talbot Z is ambiguous ({float(z):.2f} um or "
                             f"{z.z_runner_up_um:.2f} um); adapt labels every copy by it. "
                             f"Calibrate the set-up first "
                             f"(holopose calibrate) or leave this frame out")
        zs.append(float(z))
        sigmas.append(float(z.sigma_z_um))
    return zs, sigmas


def _write_bank(path: Path, refocusers: list[HologramRefocus], frame_z: list[float],
                labels: np.ndarray, margin: int, setup: SetUp, spec: dict[str, Any],
                progress: bool, desc: str) -> Path:
    """Refocused copies of every frame at the given Z labels, in holopose's dataset layout
    (float16 DN, the border ``margin`` cut off), written and resumed copy by copy."""
    from tqdm.auto import tqdm

    from holopose.simulate.dataset import POSE_DTYPE
    if path.exists():
        return path
    part = path.with_name(path.name + ".part")
    rows = [(f, float(z)) for f in range(len(refocusers)) for z in labels]
    h, w = refocusers[0].shape
    hh, ww = h - 2 * margin, w - 2 * margin
    spec_text = json.dumps(spec, sort_keys=True)
    if part.exists():
        with h5py.File(part, "r") as f:
            same = f.attrs.get("spec") == spec_text and len(f["done"]) == len(rows)
        if not same:
            part.unlink()
    if not part.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(part, "w") as f:
            f.create_dataset("holograms", shape=(len(rows), hh, ww), dtype=np.float16,
                             chunks=(1, hh, ww))
            f.create_dataset("poses", shape=(len(rows),), dtype=POSE_DTYPE)
            f.create_dataset("index", data=np.arange(len(rows), dtype=np.int64))
            f.create_dataset("done", shape=(len(rows),), dtype=bool, fillvalue=False)
            f.create_dataset("windows", data=np.tile(np.array([margin, margin, hh, ww],
                                                              dtype=np.int64), (len(rows), 1)))
            f.attrs["setup"] = json.dumps(setup.to_dict(), sort_keys=True)
            f.attrs["spec"] = spec_text
            f.attrs["units"] = json.dumps({"z_um": "um", "holograms": "DN"})
            f.attrs["complete"] = False
    with h5py.File(part, "r+") as f:
        done = f["done"][:]
        bar = tqdm(total=len(rows), initial=int(done.sum()), unit="copy", desc=desc,
                   disable=not progress)
        for k, (fi, z) in enumerate(rows):
            if done[k]:
                continue
            holo = refocusers[fi](z - frame_z[fi])
            f["holograms"][k] = holo[margin:h - margin, margin:w - margin].numpy().astype(
                np.float16)
            pose = np.zeros((), dtype=POSE_DTYPE)
            for name in POSE_DTYPE.names:
                pose[name] = np.nan
            pose["z_um"] = z
            f["poses"][k] = pose
            f["done"][k] = True
            f.flush()
            bar.update(1)
        bar.close()
        f.attrs["complete"] = True
    os.replace(part, path)
    return path


def _check(model_path: str, base: str, refocusers: list[HologramRefocus], frame_z: list[float],
           setup: SetUp, z_range: tuple[float, float], n: int, seed: int, progress: bool
           ) -> dict[str, Any]:
    """The base and the adapted model on full refocused frames at random dz."""
    from tqdm.auto import tqdm

    from holopose.models.store import load_model
    rng = np.random.default_rng([seed, 0xADA])
    lo, hi = z_range
    out: dict[str, Any] = {"frames": n, "seed": seed, "z_range_um": list(z_range)}
    targets = [(int(rng.integers(len(refocusers))), float(rng.uniform(lo, hi))) for _ in range(n)]
    holos = [refocusers[fi](z - frame_z[fi]) for fi, z in targets]
    truth = np.array([z for _, z in targets])
    for key, name in (("base", base), ("adapted", model_path)):
        model = load_model(name)
        zs, spreads = [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for holo in tqdm(holos, desc=f"check ({key})", unit="frame", disable=not progress):
                z = estimate_z(holo, setup, method=name, checked=True)
                zs.append(float(z))
                spreads.append(float(z.spread_um))
        err = np.array(zs) - truth
        inside = (truth >= model.z_range_um[0]) & (truth <= model.z_range_um[1])
        out[key] = {"model": str(name), "mae_um": float(np.mean(np.abs(err))),
                    "max_um": float(np.max(np.abs(err))),
                    "mae_in_own_range_um": (float(np.mean(np.abs(err[inside])))
                                            if inside.any() else None),
                    "frames_in_own_range": int(inside.sum()),
                    "spread_median_um": float(np.median(spreads)),
                    "spread_p95_um": float(np.percentile(spreads, 95))}
    return out


def adapt_model(frames: Sequence[Any], setup: SetUp, out: str | os.PathLike[str],
                config: AdaptConfig | None = None, *, frame_names: Sequence[str] | None = None,
                progress: bool = True) -> AdaptResult:
    """Fine-tune a learned Z model on refocused copies of the user's frames.

    Args:
        frames: recorded holograms (H, W) of the pattern, all of one shape (numpy or torch).
        setup: the instrument's set-up, calibrated (``holopose calibrate``): its dot model
            defines the Talbot Z that labels the copies.
        out: the adaptation folder: ``model.safetensors`` + ``model.json`` (the adapted model),
            ``data/`` (the banks), ``run/`` (training log, checkpoint, loss plot),
            ``adapt.json`` (what was adapted on; ties a resumed call to the same frames).
        config: options (:class:`AdaptConfig`).
        frame_names: how the model card names the frames (default frame-0, frame-1, ...).
        progress: progress bars.

    Returns:
        :class:`AdaptResult`; ``result.model`` works as ``estimate_z(method=...)``,
        ``holopose focus --method`` and ``measure_pose(z_method=...)``.

    Raises:
        ValueError: no frame, frames of different shapes, a frame without a Talbot Z or with
            an ambiguous one, or an ``out`` that holds an adaptation of other frames.
    """
    from holopose.models.calibrate import calibrate_model
    from holopose.models.store import git_commit, load_model, save_model
    from holopose.models.train import TrainConfig, train
    t0 = time.perf_counter()
    config = config or AdaptConfig()
    if not isinstance(setup, SetUp):
        raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
    imgs = [as_real_image(f, name=f"frame {k}") for k, f in enumerate(frames)]
    if not imgs:
        raise ValueError("adapt needs at least one frame")
    shapes = {tuple(i.shape) for i in imgs}
    if len(shapes) > 1:
        raise ValueError(f"the frames must share one shape, got {sorted(shapes)}")
    names = list(frame_names) if frame_names is not None else [f"frame-{k}"
                                                               for k in range(len(imgs))]
    if len(names) != len(imgs):
        raise ValueError(f"{len(imgs)} frames but {len(names)} frame names")
    base = load_model(config.base)
    if min(imgs[0].shape) < base.input_size + 8:
        raise ValueError(f"frames of {tuple(imgs[0].shape)} px are too small for "
                         f"{base.arch}'s {base.input_size} px crops")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    digests = [_frame_digest(i) for i in imgs]
    state_path = out / "adapt.json"
    # Threads change the speed, not the result: a resumed call may use others.
    identity = {"format": STATE_FORMAT, "frames": digests, "setup": setup.to_dict(),
                "config": {k: v for k, v in dataclasses.asdict(config).items()
                           if k != "threads"}}
    state: dict[str, Any] = {}
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if {k: state.get(k) for k in identity} != json.loads(json.dumps(identity)):
            raise ValueError(f"{out} holds an adaptation of other frames, set-up or options "
                             f"({state_path}); give another --out or remove it")
    if "frames_z_um" not in state:
        zs, sigmas = _labels(imgs, setup, progress)
        state = {**identity, "frame_names": names, "frames_z_um": zs, "frames_sigma_um": sigmas}
        _atomic_json(state_path, state)
    zs, sigmas = state["frames_z_um"], state["frames_sigma_um"]
    if config.z_range_um is not None:
        z_range = config.z_range_um
    else:
        centre = round(float(np.mean(zs)), 1)
        z_range = (centre - base.z_half, centre + base.z_half)
    lo, hi = z_range
    refocusers = [HologramRefocus(i, setup) for i in imgs]
    labels = np.linspace(lo, hi, config.copies)
    mids = 0.5 * (labels[:-1] + labels[1:])
    val_labels = mids[config.val_every // 2::config.val_every]
    max_dz = max(max(abs(lo - z), abs(hi - z)) for z in zs)
    margin = refocusers[0].margin_px(max_dz)
    if min(imgs[0].shape) - 2 * margin < base.input_size:
        raise ValueError(f"refocusing these {tuple(imgs[0].shape)} px frames by up to "
                         f"{max_dz:.0f} um leaves less than a {base.input_size} px crop inside "
                         f"the {margin} px border; give a narrower z_range_um or larger frames")
    spec = {"adapt": True, "frames": digests, "frames_z_um": zs, "z_range_um": list(z_range),
            "margin_px": margin}
    train_bank = _write_bank(out / "data" / "train.h5", refocusers, zs, labels, margin, setup,
                             {**spec, "labels": "train", "copies": config.copies}, progress,
                             "training copies")
    val_bank = _write_bank(out / "data" / "val.h5", refocusers, zs, val_labels, margin, setup,
                           {**spec, "labels": "val", "copies": len(val_labels)}, progress,
                           "validation copies")
    start_path = out / "run" / "start"
    if not (start_path.with_suffix(".json")).exists():
        start = load_model(config.base)
        start.metadata.pop("calibration", None)  # the base's correction is for its own frames
        start.metadata.pop("crop_spread_um", None)
        remap_z_range(start, z_range)
        save_model(start, start_path)
    if config.threads:
        torch.set_num_threads(config.threads)
    train_config = TrainConfig(arch=base.arch, out=str(out / "run"), train_data=str(train_bank),
                               val_data=str(val_bank), z_range_um=z_range, epochs=config.epochs,
                               samples_per_epoch=config.samples_per_epoch, val_samples=16,
                               batch_size=config.batch_size, lr=config.lr,
                               lr_final=config.lr_final, weight_decay=config.weight_decay,
                               seed=config.seed, threads=config.threads, init=str(start_path),
                               freeze_batchnorm=config.freeze_batchnorm,
                               setup=setup.to_dict())
    trained = out / "run" / "model.safetensors"
    if not trained.exists():
        train(train_config, progress=progress)
    model_stem = out / "model"
    n_val = len(val_labels) * len(imgs)
    if n_val >= MIN_CALIBRATION_COPIES:
        calibrate_model(str(trained), str(val_bank), str(model_stem), progress=progress)
        calibration_note = f"fitted on {n_val} validation copies"
    else:
        save_model(load_model(str(trained)), model_stem)
        calibration_note = (f"none: {n_val} validation copies, a calibration needs "
                            f"{MIN_CALIBRATION_COPIES}")
    check = _check(str(model_stem), config.base, refocusers, zs, setup, z_range,
                   config.check_frames, config.seed, progress)
    meta_path = model_stem.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["crop_spread_um"] = {"median": round(check["adapted"]["spread_median_um"], 4),
                              "p95": round(check["adapted"]["spread_p95_um"], 4),
                              "frames": config.check_frames, "seed": config.seed,
                              "shape": list(imgs[0].shape), "grid": 7,
                              "command": "holopose adapt (refocused copies of its frames)"}
    if "alpha_max_rad" in base.metadata:
        # The copies hold the frames' own angle; the angles the base learned are kept as the
        # bound measure_pose checks (benchmarks/adapt_instruments.py tests other angles).
        meta["alpha_max_rad"] = base.metadata["alpha_max_rad"]
    meta["adapted_on"] = {
        "frames": [{"name": n, "sha256_16": d, "shape": list(imgs[0].shape),
                    "talbot_z_um": z, "talbot_sigma_um": s}
                   for n, d, z, s in zip(names, digests, zs, sigmas)],
        "labels": "each frame's Talbot Z (its set-up's dot model) plus the dz of its copy",
        "copies_per_frame": config.copies, "validation_copies_per_frame": len(val_labels),
        "margin_px": margin, "calibration": calibration_note, "base": str(config.base),
        "config": dataclasses.asdict(config),
        "check": check, "git_commit": git_commit(),
        "note": ("trained, calibrated and checked on refocused copies of these frames only: "
                 "the check is not an independent test of the instrument")}
    _atomic_json(meta_path, meta)
    seconds = time.perf_counter() - t0
    return AdaptResult(model=str(model_stem), z_range_um=tuple(z_range), frames_z_um=list(zs),
                       frames_sigma_um=list(sigmas), check=check, seconds=seconds)
