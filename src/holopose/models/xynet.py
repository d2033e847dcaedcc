"""Learned XY (the seed paper's prospect, section 7): a UNet-like net from a raw off-axis hologram
to the in-focus map of the pattern's dots, read into an absolute position.

What the paper leaves open, and what we chose (README "Learned XY"):

- The paper's 64 x 64 output for a 768 x 768 hologram is 12 camera pixels a cell. At the default
  set-up's 0.6107 um pixels and 9 um period that is 0.81 cells per period, under the two cells a
  period that sampling the dot grid needs, so a 64 x 64 *image-frame* map cannot hold the dots.
  It can only be a *site-frame* thumbnail, one cell per dot site: 64 sites = 576 um, more than
  the view's 469 um (52 periods), and the 26-period inscribed disc fits at every angle.
- Producing that site-frame thumbnail directly would make the net learn the rotation (alpha over
  the full circle) and the sub-period registration. Instead the net does what is local: it
  demodulates, refocuses (Z unknown to it, within its training range) and segments the dots, on
  an image-frame map at stride 3 (1.83 um cells, 4.9 cells a period). The 64 x 64 site thumbnail
  is then sampled from that map on the lattice the spectral fit finds in it
  (:func:`site_thumbnail`), and the map is decoded like any image (:func:`decode_pattern`), which
  also gives the fine position and alpha that the paper's bit-index read-out (27 um a bit) has not.

Layout: stem (9 x 9 conv, stride 3) -> three stride-2 stages -> dilated bottleneck at stride 24 ->
upsampling with skips back to stride 3 -> one logit a cell. Input side a multiple of 24.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from holopose.models.store import (git_commit, model_paths, read_state, shipped_models,
                                   write_model_files)
from holopose.optics.setup import SetUp, SetUpMismatchWarning
from holopose.pattern.decode import PatternPose, decode_pattern
from holopose.pattern.frame import Pose, camera_to_pattern, pattern_to_camera
from holopose.pattern.render import dot_coverage
from holopose.simulate.hologram import simulate_batch
from holopose.simulate.views import truth_for_window

__all__ = ["STRIDE", "DotUNet", "XYModel", "XYTrainConfig", "dot_map_target", "site_thumbnail",
           "make_xy_bank", "train_xy", "load_xy_model", "save_xy_model"]

#: Output cells per input pixel along each axis.
STRIDE = 3
#: Map cells along each edge that the training loss leaves out (crops lack context there):
#: their values mean nothing, and they are neutralised before decoding.
BORDER = 8
#: Side of the input must be a multiple of this (stride 3 x three stride-2 stages).
MULTIPLE = 24
FORMAT = "holopose-xy-model-1"


def _conv(cin: int, cout: int, *, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation,
                                   dilation=dilation, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Up(nn.Module):
    """Upsample the deeper map to the skip's size, fuse by a 1 x 1 then a 3 x 3 convolution."""

    def __init__(self, cdeep: int, cskip: int, cout: int):
        super().__init__()
        self.fuse = nn.Sequential(nn.Conv2d(cdeep + cskip, cout, 1, bias=False),
                                  nn.BatchNorm2d(cout), nn.ReLU(inplace=True), _conv(cout, cout))

    def forward(self, deep: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        deep = F.interpolate(deep, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([deep, skip], dim=1))


class DotUNet(nn.Module):
    """Hologram (B, 1, H, W), normalised as ``I / mean(I) - 1`` -> dot logits (B, 1, H/3, W/3).

    Output cell (r, c) is centred on input pixel (3r + 1, 3c + 1).
    """

    def __init__(self, width: int = 16):
        super().__init__()
        w = width
        self.width = width
        self.stem = nn.Sequential(nn.Conv2d(1, w, 9, stride=STRIDE, padding=3, bias=False),
                                  nn.BatchNorm2d(w), nn.ReLU(inplace=True), _conv(w, w))
        self.down1 = nn.Sequential(_conv(w, 2 * w, stride=2), _conv(2 * w, 2 * w))
        self.down2 = nn.Sequential(_conv(2 * w, 3 * w, stride=2), _conv(3 * w, 3 * w))
        self.down3 = nn.Sequential(_conv(3 * w, 4 * w, stride=2), _conv(4 * w, 4 * w, dilation=2),
                                   _conv(4 * w, 4 * w, dilation=4))
        self.up2 = _Up(4 * w, 3 * w, 3 * w)
        self.up1 = _Up(3 * w, 2 * w, 2 * w)
        self.up0 = _Up(2 * w, w, w)
        self.head = nn.Conv2d(w, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s0 = self.stem(x)
        s1 = self.down1(s0)
        s2 = self.down2(s1)
        s3 = self.down3(s2)
        return self.head(self.up0(self.up1(self.up2(s3, s2), s1), s0))


def normalise_holograms(holograms: Any) -> torch.Tensor:
    """(N, H, W) or (H, W) holograms (any real dtype, DN) -> float32 (N, 1, H, W), I/mean - 1."""
    x = torch.as_tensor(np.asarray(holograms) if not torch.is_tensor(holograms) else holograms)
    if x.dim() == 2:
        x = x[None]
    if x.dim() != 3 or x.is_complex() or x.dtype == torch.bool:
        raise ValueError(f"holograms must be real (H, W) or (N, H, W) arrays, got shape "
                         f"{tuple(x.shape)} and dtype {x.dtype}")
    h, w = x.shape[-2:]
    if h % MULTIPLE or w % MULTIPLE or min(h, w) < 8 * MULTIPLE:
        raise ValueError(f"hologram sides must be multiples of {MULTIPLE} and >= {8 * MULTIPLE} "
                         f"px (e.g. 768 x 768), got {h} x {w}")
    x = x.float()
    if not torch.isfinite(x).all():
        raise ValueError("holograms hold NaN or infinite values")
    mean = x.mean(dim=(-2, -1), keepdim=True)
    if (mean <= 0).any():
        raise ValueError("a hologram has a non-positive mean: not a camera frame")
    return (x / mean - 1.0)[:, None]


def dot_map_target(setup: SetUp, pose: Pose, size: tuple[int, int]) -> np.ndarray:
    """The label of a hologram window of ``size`` (H, W) whose centre pixel has ``pose``: the
    fraction of each output cell covered by in-focus dots, float32 (H/3, W/3) in [0, 1]."""
    h, w = size
    centre = ((h // 2 - 1) / STRIDE, (w // 2 - 1) / STRIDE)  # cell r sits on pixel 3r + 1
    return dot_coverage(setup.pattern, pose, shape=(h // STRIDE, w // STRIDE),
                        pixel_um=setup.pixel_um * STRIDE, centre_px=centre, supersample=6
                        ).numpy()


def site_thumbnail(dot_map: np.ndarray, pose: Pose, *, period_um: float, map_pixel_um: float,
                   size: int = 64, border: int = 0) -> tuple[np.ndarray, tuple[int, int]]:
    """The paper's binary thumbnail: one cell per dot site, in the pattern frame.

    Samples ``dot_map`` (H, W), whose centre cell (H/2, W/2) has ``pose``, bilinearly at the
    centres of the size x size sites around the centre site. Returns (thumbnail (size, size)
    float32, NaN where the site is outside the map or within ``border`` cells of its edge; rows
    are pattern y, columns pattern x) and the (i, j) site index of its cell (0, 0).
    """
    h, w = dot_map.shape
    i0 = int(round(pose.x_um / period_um)) - size // 2
    j0 = int(round(pose.y_um / period_um)) - size // 2
    jj, ii = np.meshgrid(np.arange(j0, j0 + size), np.arange(i0, i0 + size), indexing="ij")
    xc, yc = pattern_to_camera(pose, ii * period_um, jj * period_um)
    col = xc / map_pixel_um + w // 2
    row = yc / map_pixel_um + h // 2
    grid = torch.from_numpy(np.stack([(2 * col + 1) / w - 1, (2 * row + 1) / h - 1], -1)
                            ).float()[None]
    t = F.grid_sample(torch.from_numpy(np.ascontiguousarray(dot_map, dtype=np.float32))[None, None],
                      grid, mode="bilinear", align_corners=False, padding_mode="zeros")[0, 0]
    t = t.numpy()
    t[(col < border) | (col > w - 1 - border) | (row < border) | (row > h - 1 - border)] = np.nan
    return t, (i0, j0)


@dataclass
class XYModel:
    """A trained :class:`DotUNet` with what it needs to turn a hologram into a pose."""

    net: DotUNet
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def pixel_um(self) -> float:
        return float(self.metadata["pixel_um"])

    @property
    def z_range_um(self) -> tuple[float, float]:
        return tuple(self.metadata["z_range_um"])  # type: ignore[return-value]

    @torch.no_grad()
    def predict_map(self, holograms: Any) -> np.ndarray:
        """Dot probability maps, float32 (N, H/3, W/3) (or (H/3, W/3) for one hologram)."""
        single = np.ndim(holograms) == 2
        self.net.eval()
        x = normalise_holograms(holograms).to(next(self.net.parameters()).device)
        p = torch.sigmoid(self.net(x))[:, 0].cpu().numpy()
        return p[0] if single else p

    @property
    def training_setup(self) -> SetUp | None:
        """The set-up of the training holograms (None if the metadata records none)."""
        return SetUp.from_training_record(self.metadata.get("setup"))

    def decode(self, hologram: Any, setup: SetUp | None = None, **decode_kwargs: Any
               ) -> PatternPose:
        """Absolute X, Y, alpha of the hologram's centre pixel (W/2, H/2) from its dot map.

        ``setup``, when given, is the frame's set-up: a :class:`SetUpMismatchWarning` names
        what differs from the training set-up (the net then sees fringes it never learned: on
        a frame of another carrier it decoded 0.55 um wrong). ``decode_kwargs`` go to
        :func:`decode_pattern` (thresholds). ``details`` adds ``dot_map``, ``thumbnail`` (64 x
        64 site frame, see :func:`site_thumbnail`), ``thumbnail_origin``, ``map_time_s`` and
        ``setup_mismatch`` (the differences, empty when none or unknown).
        """
        meta = self.metadata
        train = self.training_setup
        mismatch = tuple(setup.imaging_differences(train)) if (setup is not None
                                                               and train is not None) else ()
        if mismatch:
            warnings.warn(SetUpMismatchWarning(
                f"this XY model was trained on another set-up ({'; '.join(mismatch)}; this "
                f"set-up vs training): its positions here are not what its accuracy figures "
                f"describe"), stacklevel=2)
        t0 = time.perf_counter()
        dot_map = self.predict_map(hologram)
        map_time = time.perf_counter() - t0
        map_px = self.pixel_um * STRIDE
        inner = dot_map[BORDER:-BORDER, BORDER:-BORDER]
        dot_map = dot_map.copy()
        edge = np.ones(dot_map.shape, dtype=bool)
        edge[BORDER:-BORDER, BORDER:-BORDER] = False
        dot_map[edge] = float(inner.mean())
        res = decode_pattern(dot_map, period_um=meta["period_um"], code_bits=meta["code_bits"],
                             pixel_um=map_px, **{"max_saturated": None, **decode_kwargs})
        details = {**res.details, "dot_map": dot_map, "map_time_s": map_time,
                   "setup_mismatch": mismatch}
        if not res.decoded:
            return replace(res, details=details)
        # The map's centre cell (h/2, w/2) sits on hologram pixel (3 h/2 + 1, 3 w/2 + 1): one
        # pixel right of and below the hologram's centre pixel (H/2, W/2).
        map_pose = Pose(x_um=res.x_um, y_um=res.y_um, alpha_rad=res.alpha_rad)
        thumb, origin = site_thumbnail(dot_map, map_pose, period_um=meta["period_um"],
                                       map_pixel_um=map_px, border=BORDER)
        x, y = camera_to_pattern(map_pose, -self.pixel_um, -self.pixel_um)
        details.update(thumbnail=thumb, thumbnail_origin=origin)
        return replace(res, x_um=float(x), y_um=float(y), pixel_um=res.pixel_um / STRIDE,
                       details=details)


def save_xy_model(model: XYModel, path: str | os.PathLike[str]) -> Path:
    """Write ``path.safetensors`` and ``path.json`` atomically; returns the weights path."""
    meta = {**model.metadata, "format": FORMAT, "arch": "dotunet", "width": model.net.width}
    return write_model_files(model.net, meta, path, {"format": FORMAT})


def load_xy_model(name_or_path: str | os.PathLike[str], *, device: str | None = None
                  ) -> XYModel:
    """A shipped learned-XY model by name (e.g. "xynet-1") or a saved one by path.

    Raises FileNotFoundError (no such model) or ValueError (not a holopose XY model); nothing is
    ever unpickled.
    """
    shipped = shipped_models()
    key = str(name_or_path)
    weights, meta_path = model_paths(shipped[key] if key in shipped else name_or_path)
    if not weights.exists():
        raise FileNotFoundError(f"no XY model {key!r}: neither shipped nor a file {weights}")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path} is missing or not JSON: not a holopose XY model") from exc
    if meta.get("format") != FORMAT:
        raise ValueError(f"{meta_path} does not describe a holopose XY model (format "
                         f"{meta.get('format')!r}, expected {FORMAT!r})")
    state = read_state(weights)
    net = DotUNet(int(meta["width"]))
    expected = net.state_dict()
    if set(state) != set(expected) or any(state[k].shape != expected[k].shape for k in state):
        raise ValueError(f"{weights} does not hold DotUNet(width={meta['width']}) weights")
    net.load_state_dict(state)
    return XYModel(net.to(device or "cpu").eval(), meta)


# --------------------------------------------------------------------------- training


@dataclass
class XYTrainConfig:
    """What a learned-XY training run does. Sizes in px, Z in um."""

    out: str
    holograms: int = 1200            # simulated windows in the bank
    size: int = 768                  # window side
    z_range_um: tuple[float, float] = (-70.0, 70.0)
    tilt_rad: float = 0.003          # uniform in +-tilt for both tilts
    crop: int = 384                  # training crops of the windows (multiple of 24)
    batch: int = 8
    steps: int = 3000
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 11
    val_holograms: int = 16
    log_every: int = 50


def _bank_poses(setup: SetUp, n: int, rng: np.random.Generator, cfg: XYTrainConfig
                ) -> list[tuple[Pose, tuple[int, int, int, int]]]:
    p, length = setup.pattern.period_um, setup.pattern.sites_per_axis
    full_h, full_w = setup.shape
    out = []
    for _ in range(n):
        u = rng.uniform(size=8)
        pose = Pose(x_um=(100 + u[0] * (length - 200)) * p, y_um=(100 + u[1] * (length - 200)) * p,
                    z_um=cfg.z_range_um[0] + (cfg.z_range_um[1] - cfg.z_range_um[0]) * u[2],
                    alpha_rad=math.pi * (2 * u[3] - 1), beta_rad=cfg.tilt_rad * (2 * u[4] - 1),
                    gamma_rad=cfg.tilt_rad * (2 * u[5] - 1))
        r0 = int(u[6] * (full_h - cfg.size + 1))
        c0 = int(u[7] * (full_w - cfg.size + 1))
        out.append((pose, (r0, c0, cfg.size, cfg.size)))
    return out


def make_xy_bank(setup: SetUp, cfg: XYTrainConfig, *, n: int, seed: int, path: Path,
                 progress: bool = True, chunk: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """Simulated hologram windows and their dot-map labels, cached in ``path`` (``.npz``).

    Built in chunks written atomically (``path.chunk-K.npz``), so an interrupted build resumes.
    Returns (holograms uint8/uint16 (n, size, size), labels uint8 (n, size/3, size/3), coverage
    x 255).
    """
    from tqdm.auto import tqdm
    if path.exists():
        with np.load(path) as z:
            return z["holograms"], z["labels"]
    rng = np.random.default_rng(seed)
    plan = _bank_poses(setup, n, rng, cfg)
    dtype = np.uint8 if setup.camera.bit_depth <= 8 else np.uint16
    holos, labels = [], []
    for k0 in tqdm(range(0, n, chunk), desc=f"bank {path.name}", disable=not progress):
        cpath = path.with_name(f"{path.stem}.chunk-{k0 // chunk}.npz")
        if cpath.exists():
            with np.load(cpath) as z:
                holos.append(z["holograms"])
                labels.append(z["labels"])
            continue
        hs, ls = [], []
        for j, (pose, window) in enumerate(plan[k0:k0 + chunk]):
            frame = simulate_batch(setup, [pose], seed=seed * 1_000_003 + k0 + j, window=window)
            hs.append(frame[0].numpy().astype(dtype))
            truth = truth_for_window(setup, pose, window)
            ls.append(np.round(dot_map_target(setup, truth, window[2:]) * 255).astype(np.uint8))
        tmp = cpath.with_name("." + cpath.name + ".part.npz")
        np.savez(tmp, holograms=np.stack(hs), labels=np.stack(ls))
        os.replace(tmp, cpath)
        holos.append(np.stack(hs))
        labels.append(np.stack(ls))
    h, lab = np.concatenate(holos), np.concatenate(labels)
    tmp = path.with_name("." + path.name + ".part.npz")
    np.savez(tmp, holograms=h, labels=lab)
    os.replace(tmp, path)
    for k0 in range(0, n, chunk):
        path.with_name(f"{path.stem}.chunk-{k0 // chunk}.npz").unlink(missing_ok=True)
    return h, lab


def _crop_batch(holos: np.ndarray, labels: np.ndarray, crop: int, batch: int,
                rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    n, size = holos.shape[0], holos.shape[-1]
    idx = rng.integers(0, n, batch)
    cells = crop // STRIDE
    xs, ys = [], []
    for k in idx:
        a, b = rng.integers(0, (size - crop) // STRIDE + 1, 2)
        xs.append(holos[k, STRIDE * a:STRIDE * a + crop, STRIDE * b:STRIDE * b + crop])
        ys.append(labels[k, a:a + cells, b:b + cells])
    return normalise_holograms(np.stack(xs)), torch.from_numpy(np.stack(ys)).float()[:, None] / 255


def _masked_bce(logits: torch.Tensor, target: torch.Tensor, border: int) -> torch.Tensor:
    # The crops' borders lack the context the full window has; leave them out of the loss.
    sl = (slice(None), slice(None), slice(border, -border), slice(border, -border))
    return F.binary_cross_entropy_with_logits(logits[sl], target[sl])


def _learning_rate(step: int, cfg: XYTrainConfig) -> float:
    """Linear warm-up over the first 5 % of the steps, then a cosine to zero at ``cfg.steps``
    (a function of the step alone, so a resumed or extended run needs no scheduler state)."""
    warm = max(1, cfg.steps // 20)
    if step < warm:
        return cfg.lr * (step + 1) / warm
    t = min(1.0, (step - warm) / max(1, cfg.steps - warm))
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * t))


def train_xy(cfg: XYTrainConfig, setup: SetUp | None = None, *, progress: bool = True,
             resume: bool = True) -> Path:
    """Train a :class:`DotUNet` on simulated holograms; returns the saved weights' path.

    Writes into ``cfg.out``: ``bank-train.npz``/``bank-val.npz`` (simulated windows, reused),
    ``log.csv`` (step, train loss, val loss, lr, seconds), ``checkpoint.pt`` (every log step,
    atomic; loaded with ``weights_only=True``) and ``model.safetensors`` + ``.json``.
    """
    from tqdm.auto import tqdm
    setup = setup or SetUp.default()
    if cfg.crop % MULTIPLE or cfg.crop > cfg.size:
        raise ValueError(f"crop must be a multiple of {MULTIPLE} and <= size, got {cfg.crop}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    holos, labels = make_xy_bank(setup, cfg, n=cfg.holograms, seed=cfg.seed,
                                 path=out / "bank-train.npz", progress=progress)
    vh, vl = make_xy_bank(setup, cfg, n=cfg.val_holograms, seed=cfg.seed + 1000,
                          path=out / "bank-val.npz", progress=progress)
    torch.manual_seed(cfg.seed)
    net = DotUNet(cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed = 0, 0.0
    ckpt_path, log_path = out / "checkpoint.pt", out / "log.csv"
    if resume and ckpt_path.exists():
        ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if ckpt.get("width") != cfg.width:
            raise ValueError(f"{ckpt_path} is a width-{ckpt.get('width')} run, not {cfg.width}")
        net.load_state_dict(ckpt["net"])
        opt.load_state_dict(ckpt["opt"])
        step, elapsed = int(ckpt["step"]), float(ckpt["elapsed_s"])
    elif log_path.exists():
        log_path.unlink()
    rng = np.random.default_rng([cfg.seed, step])
    vx, vy = _crop_batch(vh, vl, cfg.size, len(vh), np.random.default_rng(0))
    new_log = not log_path.exists()
    log = log_path.open("a", newline="")
    writer = csv.writer(log)
    if new_log:
        writer.writerow(["step", "train_bce", "val_bce", "lr", "elapsed_s"])
    running, t0 = [], time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=step, desc="train xy", disable=not progress)
    while step < cfg.steps:
        net.train()
        lr = _learning_rate(step, cfg)
        for group in opt.param_groups:
            group["lr"] = lr
        x, y = _crop_batch(holos, labels, cfg.crop, cfg.batch, rng)
        loss = _masked_bce(net(x), y, border=8)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        running.append(loss.item())
        bar.update(1)
        if step % cfg.log_every == 0 or step == cfg.steps:
            net.eval()
            with torch.no_grad():
                val = sum(_masked_bce(net(vx[i:i + 2]), vy[i:i + 2], border=8).item()
                          for i in range(0, len(vx), 2)) / math.ceil(len(vx) / 2)
            elapsed += time.perf_counter() - t0
            t0 = time.perf_counter()
            writer.writerow([step, f"{np.mean(running):.5f}", f"{val:.5f}",
                             f"{lr:.3e}", f"{elapsed:.1f}"])
            log.flush()
            bar.set_postfix(train=f"{np.mean(running):.4f}", val=f"{val:.4f}")
            running = []
            tmp = ckpt_path.with_name(".checkpoint.pt.part")
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(),
                        "step": step, "elapsed_s": elapsed,
                        "width": cfg.width}, tmp)
            os.replace(tmp, ckpt_path)
    bar.close()
    log.close()
    meta = {"pixel_um": setup.pixel_um, "period_um": setup.pattern.period_um,
            "code_bits": setup.pattern.code_bits, "z_range_um": list(cfg.z_range_um),
            "stride": STRIDE, "input": "raw hologram, side a multiple of 24, I/mean - 1",
            "output": "logits of the dot coverage of each 3 x 3 px cell",
            "training": {**asdict(cfg), "elapsed_s": round(elapsed, 1)},
            "setup": setup.to_dict() if hasattr(setup, "to_dict") else str(setup),
            "git_commit": git_commit()}
    return save_xy_model(XYModel(net.eval(), meta), out / "model")
