"""Simulated hologram datasets in HDF5: deterministic, shardable, resumable, atomic.

Layout (DESIGN.md section 5):
    /holograms   uint8 or uint16 (N, H, W), one hologram per chunk
    /poses       compound (N,) with x_um, y_um, z_um, alpha_rad, beta_rad, gamma_rad, piston_um
    /index       int64 (N,): the hologram's index in the full preset (for subsets and shards)
    /done        bool (N,): which rows are written (resuming skips those)
    /windows     int64 (N, 4): (row0, col0, rows, cols) of each stored window in the frame
    attrs        setup (JSON), spec (JSON), window, units, holopose version, complete

Hologram i is fully determined by (spec, i): its pose comes from a generator seeded with
(seed, i) and its camera noise from another, so shards, subsets and resumed runs give the same
bytes as one uninterrupted run.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import h5py
import numpy as np

from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose
from holopose.simulate.hologram import simulate_batch

__all__ = ["DatasetSpec", "PRESETS", "preset", "sample_poses", "write_dataset",
           "merge_shards", "read_dataset_info", "finished_rows", "shard_path", "POSE_DTYPE"]

POSE_FIELDS = ("x_um", "y_um", "z_um", "alpha_rad", "beta_rad", "gamma_rad", "piston_um")
POSE_DTYPE = np.dtype([(name, "<f8") for name in POSE_FIELDS])
CHUNK = 32  # holograms per resumable unit


@dataclass(frozen=True)
class DatasetSpec:
    """What a dataset holds.

    Attributes:
        n_total: number of holograms in the full (parent) set.
        z_range_um: (min, max) of the uniformly drawn refocus distance Z, um.
        seed: master seed.
        indices: rows of the parent set to write (None = all); subsets share their parent's
            holograms bit for bit.
        alpha_max_rad: |alpha| bound (uniform), unless ``alpha_rad`` is fixed.
        alpha_rad: fixed in-plane angle, or None.
        tilt_max_rad: |beta|, |gamma| bound (uniform).
        x_um, y_um: fixed position, or None for uniform in the encoded area.
        crop: store only a (crop x crop) window instead of the full frame.
        crop_position: "centre" (the centred window) or "random" (a window anywhere in the
            frame, drawn per row; stored in /windows) -- a bank of crops for training.
        noise: camera noise on.
        name: a label (the preset name).
        z_sweep: Z of parent row i is the i-th of ``n_total`` evenly spaced values over
            ``z_range_um`` (a dense sweep of one scene, the seed paper's protocol read as a
            sweep) instead of a uniform draw.
    """

    n_total: int
    z_range_um: tuple[float, float]
    seed: int = 0
    indices: tuple[int, ...] | None = None
    alpha_max_rad: float = 0.07
    alpha_rad: float | None = None
    tilt_max_rad: float = 0.003
    x_um: float | None = None
    y_um: float | None = None
    crop: int | None = None
    crop_position: str = "centre"
    noise: bool = True
    name: str = "custom"
    z_sweep: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.z_range_um, list):
            object.__setattr__(self, "z_range_um", tuple(self.z_range_um))
        if isinstance(self.indices, list):
            object.__setattr__(self, "indices", tuple(self.indices))
        if not isinstance(self.n_total, int) or self.n_total <= 0:
            raise ValueError(f"DatasetSpec.n_total must be a positive integer, got "
                             f"{self.n_total!r}")
        z0, z1 = self.z_range_um
        if not (math.isfinite(z0) and math.isfinite(z1) and z0 <= z1):
            raise ValueError(f"DatasetSpec.z_range_um must be (min, max) with min <= max, got "
                             f"{self.z_range_um!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"DatasetSpec.seed must be a non-negative integer, got {self.seed!r}")
        if self.indices is not None:
            idx = np.asarray(self.indices)
            if idx.size == 0 or idx.min() < 0 or idx.max() >= self.n_total:
                raise ValueError(f"DatasetSpec.indices must lie in 0..{self.n_total - 1}")
        if self.crop is not None and (not isinstance(self.crop, int) or self.crop < 16):
            raise ValueError(f"DatasetSpec.crop must be an integer >= 16 or None, got "
                             f"{self.crop!r}")
        if self.crop_position not in ("centre", "random"):
            raise ValueError(f"DatasetSpec.crop_position must be 'centre' or 'random', got "
                             f"{self.crop_position!r}")
        if not 0 <= self.tilt_max_rad < 0.1:
            raise ValueError(f"DatasetSpec.tilt_max_rad must be in [0, 0.1), got "
                             f"{self.tilt_max_rad!r}")

    @property
    def rows(self) -> np.ndarray:
        """Parent indices written, in order."""
        if self.indices is None:
            return np.arange(self.n_total, dtype=np.int64)
        return np.asarray(self.indices, dtype=np.int64)

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        if not self.z_sweep:
            # Banks written before the field existed keep their spec text (and resume).
            del data["z_sweep"]
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "DatasetSpec":
        data = json.loads(text)
        return cls(**data)


def _split(seed: int, n_total: int, sizes: Iterable[int]) -> list[tuple[int, ...]]:
    perm = np.random.default_rng([seed, 0x5EED]).permutation(n_total)
    out, start = [], 0
    for size in sizes:
        out.append(tuple(int(i) for i in np.sort(perm[start:start + size])))
        start += size
    return out


_PAPER_SEED, _TEST_SEED = 2025, 2026
_FULL_Z = (-92.5, 92.5)
_SWEEP_SEED = 2027
_SWEEP_XY_UM = (1003.7, 998.2)
_SWEEP_ALPHA_RAD = 0.02


def _presets() -> dict[str, Callable[[], DatasetSpec]]:
    def full() -> DatasetSpec:
        return DatasetSpec(65665, _FULL_Z, seed=_PAPER_SEED, name="paper-full")

    def train() -> DatasetSpec:
        idx = _split(_PAPER_SEED, 65665, (13713, 1522))[0]
        return DatasetSpec(65665, _FULL_Z, seed=_PAPER_SEED, indices=idx, name="paper-train")

    def val() -> DatasetSpec:
        idx = _split(_PAPER_SEED, 65665, (13713, 1522))[1]
        return DatasetSpec(65665, _FULL_Z, seed=_PAPER_SEED, indices=idx, name="paper-val")

    def test() -> DatasetSpec:
        # Its own seed stream: no pose or noise draw is shared with the training sets.
        return DatasetSpec(1791, (-70.0, 70.0), seed=_TEST_SEED, name="paper-test")

    # The sweep reading of the paper: one scene (X, Y, alpha fixed, no tilt), 65,665 Z evenly
    # spaced over 185 um (2.8 nm apart); training, validation and test holograms are disjoint
    # rows of that one sweep, the test rows those within the paper's 140 um.
    sweep = dict(x_um=_SWEEP_XY_UM[0], y_um=_SWEEP_XY_UM[1], alpha_rad=_SWEEP_ALPHA_RAD,
                 tilt_max_rad=0.0, z_sweep=True)

    def sweep_rows() -> list[tuple[int, ...]]:
        perm = np.random.default_rng([_SWEEP_SEED, 0x5EED]).permutation(65665)
        train_rows, val_rows = perm[:13713], perm[13713:13713 + 1522]
        z = _FULL_Z[0] + (_FULL_Z[1] - _FULL_Z[0]) * perm[13713 + 1522:] / 65664
        test_rows = perm[13713 + 1522:][np.abs(z) <= 70.0][:1791]
        return [tuple(int(i) for i in np.sort(r)) for r in (train_rows, val_rows, test_rows)]

    def sweep_set(k: int, name: str) -> Callable[[], DatasetSpec]:
        return lambda: DatasetSpec(65665, _FULL_Z, seed=_SWEEP_SEED, indices=sweep_rows()[k],
                                   name=name, **sweep)

    return {"paper-full": full, "paper-train": train, "paper-val": val, "paper-test": test,
            "sweep-train": sweep_set(0, "sweep-train"), "sweep-val": sweep_set(1, "sweep-val"),
            "sweep-test": sweep_set(2, "sweep-test")}


PRESETS = _presets()


def preset(name: str, *, crop: int | None = None) -> DatasetSpec:
    """A named preset: paper-full (65,665 over 185 um), paper-train (13,713) and paper-val
    (1,522) -- together the 15,235 subset of paper-full -- and paper-test (1,791 over 140 um,
    its own seed): random scenes. sweep-train (13,713), sweep-val (1,522) and sweep-test
    (1,791 within +-70 um): disjoint rows of one scene's 65,665-step Z sweep over 185 um (the
    paper's protocol read as a sweep)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    spec = PRESETS[name]()
    return dataclasses.replace(spec, crop=crop) if crop is not None else spec


def _encoded_span_um(setup: SetUp, spec: DatasetSpec) -> tuple[float, float]:
    """Range of X (and Y) that keeps the whole view inside the pattern."""
    extent = (setup.pattern.sites_per_axis - 1) * setup.pattern.period_um
    h, w = setup.shape
    half_diag = 0.5 * math.hypot(h, w) * setup.pixel_um
    margin = half_diag + 2 * setup.pattern.period_um
    if extent <= 2 * margin:
        raise ValueError(f"the pattern ({extent:.0f} um) is smaller than the field of view "
                         f"({2 * margin:.0f} um with margins); use more code bits")
    return margin, extent - margin


def sample_poses(setup: SetUp, spec: DatasetSpec, rows: np.ndarray | None = None) -> list[Pose]:
    """The poses of the given parent rows (default: the spec's rows), deterministic per row."""
    rows = spec.rows if rows is None else np.asarray(rows)
    lo, hi = _encoded_span_um(setup, spec)
    poses = []
    for i in rows:
        rng = np.random.default_rng([spec.seed, int(i), 1])
        z = rng.uniform(*spec.z_range_um)
        if spec.z_sweep:
            z0, z1 = spec.z_range_um
            z = z0 + (z1 - z0) * int(i) / max(1, spec.n_total - 1)
        x = spec.x_um if spec.x_um is not None else rng.uniform(lo, hi)
        y = spec.y_um if spec.y_um is not None else rng.uniform(lo, hi)
        a = spec.alpha_rad if spec.alpha_rad is not None else rng.uniform(-spec.alpha_max_rad,
                                                                          spec.alpha_max_rad)
        b, g = rng.uniform(-spec.tilt_max_rad, spec.tilt_max_rad, size=2)
        poses.append(Pose(x_um=x, y_um=y, z_um=z, alpha_rad=a, beta_rad=b, gamma_rad=g))
    return poses


def _window(setup: SetUp, spec: DatasetSpec, row: int | None = None
            ) -> tuple[int, int, int, int]:
    h, w = setup.shape
    if spec.crop is None:
        return (0, 0, h, w)
    if spec.crop > min(h, w):
        raise ValueError(f"crop {spec.crop} is larger than the hologram {setup.shape}")
    if spec.crop_position == "random" and row is not None:
        rng = np.random.default_rng([spec.seed, int(row), 3])
        return (int(rng.integers(0, h - spec.crop + 1)), int(rng.integers(0, w - spec.crop + 1)),
                spec.crop, spec.crop)
    return ((h - spec.crop) // 2, (w - spec.crop) // 2, spec.crop, spec.crop)


def shard_path(out: str | os.PathLike[str], shard: tuple[int, int]) -> Path:
    """File name of shard i of n for the output ``out``: ``stem.shard-i-of-n.h5``."""
    out = Path(out)
    i, n = shard
    return out.with_name(f"{out.stem}.shard-{i}-of-{n}{out.suffix}")


def _shard_rows(spec: DatasetSpec, shard: tuple[int, int] | None) -> np.ndarray:
    rows = spec.rows
    if shard is None:
        return rows
    i, n = shard
    if not (isinstance(i, int) and isinstance(n, int) and n >= 1 and 0 <= i < n):
        raise ValueError(f"shard must be i/n with 0 <= i < n, got {i}/{n}")
    bounds = np.linspace(0, len(rows), n + 1).round().astype(int)
    return rows[bounds[i]:bounds[i + 1]]


def _create(tmp: Path, setup: SetUp, spec: DatasetSpec, rows: np.ndarray,
            window: tuple[int, int, int, int], shard: tuple[int, int] | None) -> None:
    _, _, h, w = window
    dtype = np.uint8 if setup.camera.bit_depth <= 8 else np.uint16
    with h5py.File(tmp, "w") as f:
        f.create_dataset("holograms", shape=(len(rows), h, w), dtype=dtype,
                         chunks=(1, h, w))
        f.create_dataset("poses", shape=(len(rows),), dtype=POSE_DTYPE)
        f.create_dataset("index", data=rows.astype(np.int64))
        f.create_dataset("done", shape=(len(rows),), dtype=bool, fillvalue=False)
        f.create_dataset("windows", data=np.asarray([_window(setup, spec, int(r)) for r in rows],
                                                    dtype=np.int64))
        f.attrs["setup"] = json.dumps(setup.to_dict(), sort_keys=True)
        f.attrs["spec"] = spec.to_json()
        f.attrs["window"] = np.asarray(window, dtype=np.int64)
        f.attrs["shard"] = json.dumps(list(shard) if shard else None)
        f.attrs["units"] = json.dumps({"x_um": "um", "y_um": "um", "z_um": "um",
                                       "alpha_rad": "rad", "beta_rad": "rad",
                                       "gamma_rad": "rad", "piston_um": "um",
                                       "holograms": "DN"})
        f.attrs["complete"] = False
        from holopose import __version__
        f.attrs["holopose_version"] = __version__


def _matches(path: Path, setup: SetUp, spec: DatasetSpec, rows: np.ndarray) -> bool:
    try:
        with h5py.File(path, "r") as f:
            return (f.attrs["setup"] == json.dumps(setup.to_dict(), sort_keys=True)
                    and f.attrs["spec"] == spec.to_json()
                    and np.array_equal(f["index"][:], rows))
    except (OSError, KeyError):
        return False


def write_dataset(out: str | os.PathLike[str], setup: SetUp, spec: DatasetSpec, *,
                  shard: tuple[int, int] | None = None, progress: bool = True,
                  overwrite: bool = False, device: str | None = None) -> Path:
    """Simulate a dataset (or one shard of it) into an HDF5 file.

    The work goes to ``<out>.part`` and is renamed to ``out`` when complete; re-running after
    an interruption resumes from the finished chunks (if set-up and spec are unchanged).

    Returns:
        the path written (``shard_path(out, shard)`` for a shard).
    """
    target = shard_path(out, shard) if shard else Path(out)
    rows = _shard_rows(spec, shard)
    if len(rows) == 0:
        raise ValueError(f"shard {shard} of {len(spec.rows)} rows is empty")
    if target.exists() and not overwrite:
        if _matches(target, setup, spec, rows):
            return target
        raise FileExistsError(f"{target} exists and holds a different dataset; pass "
                              f"overwrite=True (--overwrite) to replace it")
    window = _window(setup, spec)
    part = target.with_name(target.name + ".part")
    if part.exists() and not _matches(part, setup, spec, rows):
        part.unlink()
    if not part.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        _create(part, setup, spec, rows, window, shard)
    poses = sample_poses(setup, spec, rows)
    from tqdm.auto import tqdm
    with h5py.File(part, "r+") as f:
        done = f["done"][:]
        bar = tqdm(total=len(rows), initial=int(done.sum()), unit="holo",
                   desc=target.name, disable=not progress)
        for start in range(0, len(rows), CHUNK):
            stop = min(len(rows), start + CHUNK)
            if done[start:stop].all():
                continue
            for k in range(start, stop):
                if done[k]:
                    continue
                noise_seed = int(np.random.SeedSequence([spec.seed, int(rows[k]), 2])
                                 .generate_state(1, dtype=np.uint64)[0] >> 1)
                frame = simulate_batch(setup, [poses[k]], seed=noise_seed, noise=spec.noise,
                                       window=_window(setup, spec, int(rows[k])),
                                       device=device)[0]
                f["holograms"][k] = frame.cpu().numpy().astype(f["holograms"].dtype)
                p = poses[k]
                f["poses"][k] = tuple(getattr(p, name) for name in POSE_FIELDS)
                bar.update(1)
            f["done"][start:stop] = True
            f.flush()
        bar.close()
        f.attrs["complete"] = True
    os.replace(part, target)
    return target


def merge_shards(out: str | os.PathLike[str], shards: Iterable[str | os.PathLike[str]], *,
                 overwrite: bool = False) -> Path:
    """Concatenate complete shards of one dataset (any order) into ``out``, atomically."""
    paths = [Path(p) for p in shards]
    if not paths:
        raise ValueError("no shard files given")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True (--overwrite)")
    infos = []
    for p in paths:
        with h5py.File(p, "r") as f:
            if not bool(f.attrs.get("complete", False)):
                raise ValueError(f"{p} is not a complete shard (resume it first)")
            infos.append((p, f.attrs["setup"], f.attrs["spec"], f["index"][:]))
    setups, specs = {i[1] for i in infos}, {i[2] for i in infos}
    if len(setups) != 1 or len(specs) != 1:
        raise ValueError("the shards come from different set-ups or specs; cannot merge")
    spec = DatasetSpec.from_json(specs.pop())
    order = sorted(infos, key=lambda i: int(i[3][0]) if len(i[3]) else -1)
    rows = np.concatenate([i[3] for i in order])
    if not np.array_equal(np.sort(rows), np.sort(spec.rows)) or len(rows) != len(spec.rows):
        missing = len(np.setdiff1d(spec.rows, rows))
        raise ValueError(f"the shards do not cover the dataset exactly: {missing} row(s) "
                         f"missing, {len(rows) - len(np.unique(rows))} duplicated")
    setup = SetUp.from_dict(json.loads(setups.pop()))
    part = out.with_name(out.name + ".part")
    first = order[0][0]
    with h5py.File(first, "r") as f0:
        window = tuple(int(v) for v in f0.attrs["window"])
    _create(part, setup, spec, spec.rows, window, None)
    position = {int(r): k for k, r in enumerate(spec.rows)}
    try:
        with h5py.File(part, "r+") as f:
            for p, *_ in order:
                with h5py.File(p, "r") as s:
                    idx = s["index"][:]
                    for k, r in enumerate(idx):
                        dst = position[int(r)]
                        f["holograms"][dst] = s["holograms"][k]
                        f["windows"][dst] = s["windows"][k]
                        f["poses"][dst] = s["poses"][k]
            f["done"][:] = True
            f.attrs["complete"] = True
        os.replace(part, out)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return out


def finished_rows(f: h5py.File) -> np.ndarray:
    """Indices of the frames of an open dataset that were written (all of them when the file
    has no ``done`` mask, e.g. one written by another tool)."""
    done = f["done"][:] if "done" in f else np.ones(len(f["poses"]), bool)
    return np.flatnonzero(done)


def read_dataset_info(path: str | os.PathLike[str]) -> dict:
    """Summary of a dataset file: count, shape, spec, set-up, Z range, completeness."""
    with h5py.File(path, "r") as f:
        poses = f["poses"][:]
        done = f["done"][:]
        return {"n": int(len(done)), "done": int(done.sum()),
                "shape": list(f["holograms"].shape[1:]), "dtype": str(f["holograms"].dtype),
                "complete": bool(f.attrs["complete"]), "spec": json.loads(f.attrs["spec"]),
                "setup": json.loads(f.attrs["setup"]),
                "z_um": [float(poses["z_um"][done].min()), float(poses["z_um"][done].max())]
                if done.any() else None}
