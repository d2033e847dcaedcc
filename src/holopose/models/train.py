"""Training of the Z regressors: log-cosh loss, Adam (weight decay 1e-4), random crops.

Data come from a stored bank of simulated windows (an HDF5 dataset written by `holopose
simulate`, e.g. with --crop 256 --crop-position random) or are simulated on the fly. Every
epoch is check-pointed atomically, so a killed run resumes losing at most the current epoch.
Multi-process training: launch with `torchrun --nproc-per-node N -m holopose.cli.main train ...`
(gloo on CPU, NCCL on GPUs); rank 0 writes the log, checkpoints and the model.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import h5py
import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from holopose.models.registry import ARCHITECTURES, ZModel, standardise_crops
from holopose.models.store import git_commit, save_model
from holopose.optics.setup import SetUp
from holopose.simulate.dataset import finished_rows

__all__ = ["TrainConfig", "RECIPES", "CropBank", "SimulatedCrops", "train", "log_cosh",
           "model_from_checkpoint", "recalibrate_batchnorm", "init_provenance"]


def log_cosh(err: torch.Tensor) -> torch.Tensor:
    """Numerically stable log(cosh(err)), elementwise."""
    a = err.abs()
    return a + torch.nn.functional.softplus(-2 * a) - math.log(2.0)


@dataclass
class TrainConfig:
    """A training run.

    Attributes:
        arch: architecture name.
        out: run folder (checkpoint.pt, log.csv, loss.png, model.safetensors/.json).
        train_data: HDF5 bank of simulated windows, or "simulate" for on-the-fly frames.
        val_data: HDF5 bank for validation (or "simulate").
        z_range_um: label range (the model's output range); None takes the data's.
        epochs, samples_per_epoch, val_samples, batch_size: the schedule (paper: 5000, 500,
            16, -).
        lr, lr_final, weight_decay: Adam with a cosine decay from lr to lr_final.
        seed: seed of every random draw (crops, on-the-fly poses, initial weights).
        device: "cpu", "cuda", or "auto" (CUDA when present).
        threads: CPU threads per process (0 = torch's default).
        init: "physics" (spectral nets start as refocus filter banks, see
            :func:`holopose.models.gedanken.physics_init`), "random", or a model (a name or a
            path, see :func:`holopose.load_model`) of the same architecture and Z range whose
            weights start the run (to continue a finished run with a new schedule).
        freeze_batchnorm: keep the BatchNorm layers in eval mode while training: they
            normalise with fixed population statistics (measured on the training crops at the
            starting weights, or the starting model's) and only their scale and shift learn.
            With batch statistics, a batch of 16 moved the third run's predictions by
            4.6 um RMS, twice its error; frozen, the network trains the function it runs at
            inference. Meant for continuing a run (``init`` a model); the statistics are
            then not recalibrated, during or after the run.
    """

    arch: str = "tinygedanken-1"
    out: str = "runs/tinygedanken-1"
    train_data: str = "simulate"
    val_data: str = "simulate"
    z_range_um: tuple[float, float] | None = None
    epochs: int = 5000
    samples_per_epoch: int = 500
    val_samples: int = 16
    batch_size: int = 50
    lr: float = 1e-3
    lr_final: float = 1e-5
    weight_decay: float = 1e-4
    seed: int = 0
    device: str = "auto"
    threads: int = 0
    init: str = "physics"
    freeze_batchnorm: bool = False
    setup: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.arch not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {self.arch!r}; choose one of "
                             f"{', '.join(ARCHITECTURES)}")
        for name in ("epochs", "samples_per_epoch", "val_samples", "batch_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive integer, got {value!r}")
        if isinstance(self.z_range_um, list):
            self.z_range_um = tuple(self.z_range_um)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: The paper's recipe: 13,713 / 1,522 holograms (the paper-train / paper-val presets), 500
#: holograms an epoch, 16 validation holograms an epoch, 5,000 epochs, log-cosh, Adam with
#: weight decay 1e-4 (learning rate not given by the paper: 1e-3 with a cosine decay here).
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {"epochs": 5000, "samples_per_epoch": 500, "val_samples": 16, "batch_size": 50,
              "lr": 1e-3, "lr_final": 1e-5, "weight_decay": 1e-4},
    "smoke": {"epochs": 2, "samples_per_epoch": 8, "val_samples": 4, "batch_size": 4},
}


class CropBank:
    """Simulated windows held in memory; draws random (S x S) crops with their Z labels."""

    def __init__(self, path: str | os.PathLike[str], crop: int):
        with h5py.File(path, "r") as f:
            if "holograms" not in f or "poses" not in f:
                raise ValueError(f"{path} is not a holopose dataset (no /holograms, /poses)")
            rows = finished_rows(f)
            self.holograms = torch.from_numpy(f["holograms"][:][rows])
            self.z_um = torch.from_numpy(f["poses"]["z_um"][rows].astype(np.float32))
            self.setup = json.loads(f.attrs["setup"]) if "setup" in f.attrs else {}
        h, w = self.holograms.shape[-2:]
        if h < crop or w < crop:
            raise ValueError(f"{path} holds {h} x {w} windows, smaller than the {crop} crop")
        if len(self.z_um) == 0:
            raise ValueError(f"{path} holds no finished hologram")
        self.crop = crop
        self.path = str(path)

    def __len__(self) -> int:
        return len(self.z_um)

    @property
    def z_range_um(self) -> tuple[float, float]:
        return float(self.z_um.min()), float(self.z_um.max())

    def sample(self, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.randint(0, len(self), (n,), generator=gen)
        h, w = self.holograms.shape[-2:]
        r = torch.randint(0, h - self.crop + 1, (n,), generator=gen)
        c = torch.randint(0, w - self.crop + 1, (n,), generator=gen)
        crops = torch.stack([self.holograms[i, a:a + self.crop, b:b + self.crop]
                             for i, a, b in zip(idx.tolist(), r.tolist(), c.tolist())])
        return crops, self.z_um[idx]


class SimulatedCrops:
    """On-the-fly crops: random poses, a random (S x S) window of the full frame simulated
    directly (the simulator renders only that window plus its defocus padding)."""

    def __init__(self, setup: SetUp, crop: int, z_range_um: tuple[float, float]):
        from holopose.simulate.dataset import DatasetSpec, _encoded_span_um
        self.setup, self.crop = setup, crop
        self.z_range = (float(z_range_um[0]), float(z_range_um[1]))
        self.span = _encoded_span_um(setup, DatasetSpec(1, self.z_range))

    @property
    def z_range_um(self) -> tuple[float, float]:
        return self.z_range

    def sample(self, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        from holopose.pattern.frame import Pose
        from holopose.simulate.hologram import simulate_batch
        u = torch.rand(n, 8, generator=gen, dtype=torch.float64)
        h, w = self.setup.shape
        lo, hi = self.span
        crops, zs = [], []
        for k in range(n):
            z = self.z_range[0] + (self.z_range[1] - self.z_range[0]) * float(u[k, 0])
            pose = Pose(x_um=lo + (hi - lo) * float(u[k, 1]), y_um=lo + (hi - lo) * float(u[k, 2]),
                        z_um=z, alpha_rad=0.14 * (float(u[k, 3]) - 0.5),
                        beta_rad=0.006 * (float(u[k, 4]) - 0.5),
                        gamma_rad=0.006 * (float(u[k, 5]) - 0.5))
            r0 = int(float(u[k, 6]) * (h - self.crop))
            c0 = int(float(u[k, 7]) * (w - self.crop))
            seed = int(torch.randint(0, 2 ** 62, (1,), generator=gen))
            crops.append(simulate_batch(self.setup, [pose], seed=seed,
                                        window=(r0, c0, self.crop, self.crop))[0])
            zs.append(z)
        return torch.stack(crops), torch.tensor(zs, dtype=torch.float32)


def _source(spec: str, crop: int, setup: SetUp, z_range: tuple[float, float] | None):
    if spec == "simulate":
        if z_range is None:
            raise ValueError("on-the-fly simulation needs z_range_um")
        return SimulatedCrops(setup, crop, z_range)
    return CropBank(spec, crop)


def _atomic_torch_save(obj: Any, path: Path) -> None:
    tmp = path.with_name("." + path.name + ".part")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _plot(log_path: Path, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(line for line in log_path.open() if not line.startswith("#")))
    if not rows:
        return
    ep = [int(r["epoch"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].semilogy(ep, [float(r["train_loss"]) for r in rows], lw=0.8)
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("train log-cosh loss (normalised Z)")
    mae = np.array([float(r["val_mae_um"]) for r in rows])
    ax[1].semilogy(ep, mae, lw=0.4, alpha=0.4)
    k = max(1, len(mae) // 50)
    if len(mae) >= k:
        smooth = np.convolve(mae, np.ones(k) / k, mode="valid")
        ax[1].semilogy(ep[k - 1:], smooth, lw=1.2)
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation MAE (um)")
    fig.tight_layout()
    tmp = png.with_name("." + png.name + ".part.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, png)


def recalibrate_batchnorm(model: ZModel, source: Any, *, samples: int = 2048, batch: int = 32,
                          seed: int = 12345, device: str = "cpu") -> int:
    """Replace BatchNorm running statistics by population statistics of ``samples`` training
    crops at the final weights (the running averages lag behind a fast-moving network).

    Returns the number of BatchNorm layers recalibrated.
    """
    layers = _batchnorm_layers(model)
    if not layers:
        return 0
    saved = [(m.momentum,) for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    gen = torch.Generator().manual_seed(seed)
    was_training = model.training
    model.train()
    with torch.no_grad():
        done = 0
        while done < samples:
            n = min(batch, samples - done)
            crops, _ = source.sample(n, gen)
            model(standardise_crops(crops.to(device)))
            done += n
    for m, (momentum,) in zip(layers, saved):
        m.momentum = momentum
    model.train(was_training)
    return len(layers)


def _batchnorm_layers(model: nn.Module) -> list[nn.Module]:
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def _batchnorm_eval(model: nn.Module) -> None:
    """Put the BatchNorm layers of a model in training mode back into eval mode."""
    for m in _batchnorm_layers(model):
        m.eval()


def _warm_start(model: ZModel, source: str) -> None:
    """Copy the weights of the model ``source`` (name or path) into ``model``, in place."""
    from holopose.models.store import load_model
    try:
        start = load_model(source)
    except (FileNotFoundError, ValueError) as exc:
        raise ValueError(f"init must be 'physics', 'random' or a model of ours to start from; "
                         f"{source!r}: {exc}") from exc
    if start.arch != model.arch:
        raise ValueError(f"init model {source!r} is a {start.arch!r}, not a {model.arch!r}")
    if not np.allclose(start.z_range_um, model.z_range_um, atol=1e-3):
        raise ValueError(f"init model {source!r} was trained for Z in {start.z_range_um} um, "
                         f"this run for {model.z_range_um} um: its outputs would mean another "
                         f"Z; pass --z-range-um {start.z_range_um[0]}:{start.z_range_um[1]}")
    model.net.load_state_dict(start.net.state_dict())
    model.metadata["init_from"] = init_provenance(start, source)


def init_provenance(start: ZModel, source: str) -> dict[str, Any]:
    """What a warm-started model started from: the starting model's name or path, and its own
    recipe, epochs, commit and provenance (so the whole training history stays on record)."""
    keep = ("recipe", "epochs_completed", "git_commit", "train_data", "init_from")
    return {"model": str(source), **{k: start.metadata[k] for k in keep if k in start.metadata}}


def _restore_init_from(model: ZModel, ckpt: dict[str, Any]) -> None:
    """Put a checkpoint's warm-start provenance (if any) into the model's metadata."""
    init_from = json.loads(ckpt.get("init_from", "null"))
    if init_from is not None:
        model.metadata["init_from"] = init_from


def _bank_alpha_max_rad(path: str) -> float | None:
    """|alpha| bound of a simulated HDF5 bank's holograms (None if not a bank that says)."""
    try:
        with h5py.File(path, "r") as f:
            spec = json.loads(f.attrs["spec"])
    except (OSError, KeyError, ValueError, TypeError):
        return None
    if spec.get("alpha_rad") is not None:
        return abs(float(spec["alpha_rad"]))
    value = spec.get("alpha_max_rad")
    return None if value is None else float(value)


def _run_metadata(config: TrainConfig, setup: SetUp, *, epochs_completed: int
                  ) -> dict[str, Any]:
    """What a trained model records of its run (beside the architecture and normalisation);
    ``alpha_max_rad``, the training bank's angle bound, tells ``measure_pose`` which in-plane
    angles the model knows."""
    alpha = _bank_alpha_max_rad(config.train_data) if config.train_data else None
    return {**({"alpha_max_rad": alpha} if alpha is not None else {}),
            "setup": setup.to_dict(), "train_data": config.train_data,
            "val_data": config.val_data, "recipe": config.to_dict(),
            "epochs_completed": epochs_completed, "git_commit": git_commit(),
            "loss": "log-cosh", "optimizer": "Adam",
            "batchnorm": _FROZEN_BATCHNORM if config.freeze_batchnorm
            else "recalibrated on training crops at the final weights"}


#: Training crops whose population statistics a ``freeze_batchnorm`` run normalises with.
_FROZEN_STATS_CROPS = 2048
_FROZEN_BATCHNORM = (f"frozen: population statistics of {_FROZEN_STATS_CROPS:,} training crops "
                     f"at the run's starting weights, kept through the run")


def train(config: TrainConfig, *, resume: bool = True, progress: bool = True,
          on_epoch: Callable[[int, dict[str, float]], None] | None = None) -> Path:
    """Train (or resume) a run; returns the saved model's weights path."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if config.device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    else:
        device = config.device
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    rank = dist.get_rank() if distributed else 0
    world = dist.get_world_size() if distributed else 1
    if device.startswith("cuda") and distributed:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
    if config.threads:
        torch.set_num_threads(config.threads)
    setup = SetUp.from_dict(config.setup) if config.setup else SetUp.default()
    size = int(ARCHITECTURES[config.arch]["size"])
    train_src = _source(config.train_data, size, setup, config.z_range_um)
    val_src = _source(config.val_data, size, setup, config.z_range_um or train_src.z_range_um)
    z_range = config.z_range_um or train_src.z_range_um
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, log_path = out / "checkpoint.pt", out / "log.csv"

    ckpt = None
    if resume and ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if ckpt.get("arch") != config.arch:
            raise ValueError(f"{ckpt_path} holds a {ckpt.get('arch')!r} run, not "
                             f"{config.arch!r}; use another --out or remove it")
    torch.manual_seed(config.seed)
    model = ZModel(config.arch, z_range)
    if ckpt is not None:
        # The weights come from the checkpoint; so does what a warm start started from (the
        # named model may have changed or gone since).
        _restore_init_from(model, ckpt)
    elif config.init == "physics" and ARCHITECTURES[config.arch]["kind"] == "gedanken":
        from holopose.models.gedanken import physics_init
        physics_init(model.net, wavelength_um=setup.wavelength_um, pixel_um=setup.pixel_um,
                     na=setup.na, carrier_cpp=setup.carrier_cpp, z_range_um=z_range)
    elif config.init not in ("physics", "random"):
        _warm_start(model, config.init)
    model.to(device)
    if config.freeze_batchnorm and ckpt is None:
        # The statistics the whole run will normalise with: the population's at the start.
        recalibrate_batchnorm(model, train_src, samples=_FROZEN_STATS_CROPS,
                              batch=config.batch_size, seed=config.seed, device=device)
    # fused: one kernel for all parameters instead of ~10 small ops per tensor per step
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay,
                           fused=True)
    start = 0
    if ckpt is not None:
        model.net.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        start = int(ckpt["epoch"]) + 1
    net: nn.Module = model
    if distributed:
        net = nn.parallel.DistributedDataParallel(model)
    if rank == 0 and not log_path.exists():
        with log_path.open("w") as fh:
            fh.write(f"# {json.dumps({'arch': config.arch, 'z_range_um': list(z_range)})}\n")
            fh.write("epoch,train_loss,val_mae_um,val_max_um,lr,seconds\n")
    from tqdm.auto import tqdm
    bar = tqdm(total=config.epochs, initial=start, unit="epoch", desc=config.arch,
               disable=not progress or rank != 0)
    per_rank = max(1, config.samples_per_epoch // world)
    for epoch in range(start, config.epochs):
        t0 = time.perf_counter()
        lr = config.lr_final + 0.5 * (config.lr - config.lr_final) * (
            1 + math.cos(math.pi * epoch / max(1, config.epochs - 1)))
        for group in opt.param_groups:
            group["lr"] = lr
        gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch * 131 + rank)
        net.train()
        if config.freeze_batchnorm:
            _batchnorm_eval(model)
        losses = []
        done = 0
        while done < per_rank:
            n = min(config.batch_size, per_rank - done)
            crops, z = train_src.sample(n, gen)
            x = standardise_crops(crops.to(device))
            target = model.to_normalised(z.to(device))
            loss = log_cosh(net(x) - target).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()) * n)
            done += n
        train_loss = sum(losses) / per_rank
        # Running BatchNorm statistics lag behind the weights: refresh them on a few training
        # crops first, so the logged validation means what the saved model will do.
        if not config.freeze_batchnorm:
            recalibrate_batchnorm(model, train_src, samples=8 * config.batch_size,
                                  batch=config.batch_size, seed=epoch, device=device)
        vgen = torch.Generator().manual_seed(config.seed * 7_000_003 + epoch)
        crops, z = val_src.sample(config.val_samples, vgen)
        model.eval()
        with torch.no_grad():
            pred = model.to_um(model(standardise_crops(crops.to(device)))).cpu()
        err = (pred - z).abs()
        stats = {"train_loss": train_loss, "val_mae_um": float(err.mean()),
                 "val_max_um": float(err.max()), "lr": lr,
                 "seconds": time.perf_counter() - t0}
        if rank == 0:
            _atomic_torch_save({"arch": config.arch, "epoch": epoch,
                                "model": model.net.state_dict(),
                                "optimizer": opt.state_dict(),
                                "config": json.dumps(config.to_dict()),
                                "init_from": json.dumps(model.metadata.get("init_from"))},
                               ckpt_path)
            with log_path.open("a") as fh:
                fh.write(f"{epoch},{train_loss:.6g},{stats['val_mae_um']:.5g},"
                         f"{stats['val_max_um']:.5g},{lr:.4g},{stats['seconds']:.3f}\n")
                fh.flush()
            if epoch % 50 == 0 or epoch == config.epochs - 1:
                _plot(log_path, out / "loss.png")
        if on_epoch is not None:
            on_epoch(epoch, stats)
        bar.update(1)
        bar.set_postfix(loss=f"{train_loss:.3g}", val_mae=f"{stats['val_mae_um']:.3f}um")
    bar.close()
    weights = out / "model.safetensors"
    if rank == 0:
        if not config.freeze_batchnorm:
            recalibrate_batchnorm(model, train_src, samples=min(2048, 64 * config.batch_size),
                                  device=device)
        model.metadata.update(_run_metadata(config, setup, epochs_completed=config.epochs))
        model.metadata["world_size"] = world
        save_model(model, weights)
        _plot(log_path, out / "loss.png")
    if distributed:
        dist.barrier()
    return weights


def model_from_checkpoint(out: str | os.PathLike[str], *, save: bool = True) -> ZModel:
    """The model of a run's last finished epoch (e.g. to ship a run stopped early).

    With ``save``, also writes ``out/model.safetensors`` + ``.json`` with the run's metadata.
    """
    out = Path(out)
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    config = TrainConfig(**json.loads(ckpt["config"]))
    z_range = config.z_range_um
    if z_range is None:
        raise ValueError("the run has no explicit z_range_um; cannot rebuild its model")
    model = ZModel(config.arch, z_range)
    model.net.load_state_dict(ckpt["model"])
    setup = SetUp.from_dict(config.setup) if config.setup else SetUp.default()
    size = int(ARCHITECTURES[config.arch]["size"])
    if not config.freeze_batchnorm:  # a frozen run's statistics are part of what it learned
        recalibrate_batchnorm(model, _source(config.train_data, size, setup, z_range))
    model.eval()
    if save:
        _restore_init_from(model, ckpt)
        model.metadata.update(_run_metadata(config, setup,
                                            epochs_completed=int(ckpt["epoch"]) + 1))
        save_model(model, out / "model")
    return model
