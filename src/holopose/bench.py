"""Benchmarks (interface layer; never run by the tests' assertions on time)."""
from __future__ import annotations

import platform
import statistics
import time
from typing import Any

import torch

from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose
from holopose.simulate.hologram import simulate_batch

__all__ = ["bench_simulate"]


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def bench_simulate(*, size: int = 1024, repeats: int = 7, z_um: float = 90.0,
                   device: str = "cpu", threads: int | None = None) -> dict[str, Any]:
    """Throughput of :func:`simulate_batch` on (size x size) frames with the default set-up.

    Returns a dict with the median seconds per hologram, holograms per second, the median time
    of one complex (size x size) FFT in the same process and the ratio of the two.
    """
    if threads:
        torch.set_num_threads(threads)
    setup = SetUp.default().replace(shape=(size, size))
    pose = Pose(x_um=50_000.0, y_um=60_000.0, z_um=z_um, alpha_rad=0.05, beta_rad=0.002,
                gamma_rad=-0.001)

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    def one() -> None:
        simulate_batch(setup, [pose], seed=0, device=device)
        sync()

    x = torch.randn(size, size, dtype=torch.complex64, device=device)

    def fft() -> None:
        torch.fft.fft2(x)
        sync()

    one()
    fft()
    t_sim, times = _median_time(one, repeats)
    t_fft, _ = _median_time(fft, max(repeats, 20))
    return {"benchmark": "simulate", "size": size, "z_um": z_um, "device": device,
            "threads": torch.get_num_threads(), "repeats": repeats,
            "median_s_per_hologram": t_sim, "holograms_per_s": 1.0 / t_sim,
            "all_s": times, "median_fft2_s": t_fft, "ratio_to_fft2": t_sim / t_fft,
            "cpu": platform.processor() or platform.machine(), "torch": torch.__version__}
