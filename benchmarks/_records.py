"""Shared by the benchmark scripts: resumable CSV logs (one flushed row per record) and error
summaries."""
from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import IO

import numpy as np


def interleaved(calls: dict, repeats: int, warmup: int) -> dict[str, list[float]]:
    """Seconds of each call, ``repeats`` times: round k calls every entry once, in order, so
    that a shared machine's load weighs on all of them alike."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for k in range(warmup + repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            if k >= warmup:
                times[name].append(time.perf_counter() - t0)
    return times


def open_log(path: Path, fields: list[str], comment: str) -> tuple[IO[str], csv.DictWriter, int]:
    """Open (or resume) a CSV log; returns (file, writer, rows already written)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    done = 0
    if path.exists():
        done = max(0, sum(1 for line in path.open() if not line.startswith("#")) - 1)
    fh = path.open("a", newline="")
    writer = csv.DictWriter(fh, fieldnames=fields)
    if done == 0:
        fh.write(f"# {comment}\n")
        writer.writeheader()
    return fh, writer, done


def pose_errors(result, truth) -> tuple[float, float, float]:
    """(X, Y errors in nm, alpha error in urad) of a decoded PatternPose; NaN if not decoded."""
    import math
    if not result.decoded:
        return float("nan"), float("nan"), float("nan")
    return ((result.x_um - truth.x_um) * 1e3, (result.y_um - truth.y_um) * 1e3,
            math.remainder(result.alpha_rad - truth.alpha_rad, 2 * math.pi) * 1e6)


def random_hologram_pose(u: np.ndarray, setup) -> tuple:
    """(Pose, camera-noise seed) from 7 uniform draws ``u``: X, Y uniform over the encoded area
    (100 sites from its edges), Z uniform in +-70 um, alpha uniform over the full circle, tilts
    uniform in +-3 mrad."""
    import math

    from holopose.pattern import Pose
    p, length = setup.pattern.period_um, setup.pattern.sites_per_axis
    pose = Pose(x_um=(100 + u[0] * (length - 200)) * p, y_um=(100 + u[1] * (length - 200)) * p,
                z_um=-70 + 140 * u[2], alpha_rad=math.pi * (2 * u[3] - 1),
                beta_rad=0.003 * (2 * u[4] - 1), gamma_rad=0.003 * (2 * u[5] - 1))
    return pose, int(u[6] * 2 ** 31)


POSE_COLUMNS = ("x_um", "y_um", "z_um", "alpha_rad", "beta_rad", "gamma_rad")


def random_hologram_cases(setup, n: int, seed: int, start: int = 0):
    """(k, Pose, camera-noise seed) for k = start .. n - 1, from ``random_hologram_pose``; the
    cases before ``start`` are drawn and skipped, so a resumed run sees the same poses."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        pose, cam_seed = random_hologram_pose(rng.uniform(size=7), setup)
        if k >= start:
            yield k, pose, cam_seed


def pose_row(k: int, pose) -> dict:
    """The leading CSV columns of a hologram case: its index and its pose."""
    return {"k": k, **{f: getattr(pose, f) for f in POSE_COLUMNS}}


def read_rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(line for line in path.open() if not line.startswith("#")))


def error_summary(xy_nm: list[list[float]], alpha_urad: list[float]) -> dict[str, float | None]:
    """RMS and max of X/Y errors (nm, both axes pooled) and of alpha errors (urad)."""
    e = np.asarray(xy_nm, dtype=float).reshape(-1, 2)
    a = np.asarray(alpha_urad, dtype=float)
    return {"xy_rms_nm": float(np.sqrt((e ** 2).mean())) if e.size else None,
            "xy_max_nm": float(np.abs(e).max()) if e.size else None,
            "alpha_rms_urad": float(np.sqrt((a ** 2).mean())) if a.size else None,
            "alpha_max_urad": float(np.abs(a).max()) if a.size else None}


def case_parser(*, seed: int, out: str, threads: int):
    """The arguments every hologram-case benchmark takes: --n, --seed, --out, --threads."""
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=seed)
    ap.add_argument("--out", type=Path, default=Path(out))
    ap.add_argument("--threads", type=int, default=threads)
    return ap


def run_cases(args, setup, fields: list[str], comment: str, measure) -> None:
    """``measure(row, pose, camera_seed)`` for each random hologram case, one flushed CSV row
    each (``row`` holds the case's leading columns; ``measure`` fills in the rest). Resumes."""
    from tqdm.auto import tqdm
    fh, w, done = open_log(args.out, fields, comment)
    for k, pose, seed in tqdm(random_hologram_cases(setup, args.n, args.seed, done),
                              total=args.n - done, unit="holo"):
        row = pose_row(k, pose)
        measure(row, pose, seed)
        w.writerow(row)
        fh.flush()
    fh.close()
