import threading

import numpy as np
import pytest
import torch

import holopose as hp


@pytest.fixture(autouse=True)
def _threads():
    # Two xdist workers on a 2-core machine: one thread each.
    torch.set_num_threads(1)


@pytest.fixture
def small_setup() -> hp.SetUp:
    """The reference set-up on a 256 x 256 frame with flat illumination."""
    return hp.SetUp.default().replace(shape=(256, 256), envelope_radius=100.0)


def synthetic_hologram(field: np.ndarray, carrier_cpp, reference_amplitude: float = 10.0,
                       reference_phase: np.ndarray | None = None) -> np.ndarray:
    """|R + O|^2 with R = a exp(-i (2 pi f.x + psi)), so that R* O sits at +carrier."""
    h, w = field.shape
    v, u = np.mgrid[0:h, 0:w]
    phase = 2 * np.pi * (carrier_cpp[0] * u + carrier_cpp[1] * v)
    if reference_phase is not None:
        phase = phase + reference_phase
    ref = reference_amplitude * np.exp(-1j * phase)
    return np.abs(ref + field) ** 2


def smooth_field(shape, band_cpp: float, seed: int = 0, n_modes: int = 12) -> np.ndarray:
    """A periodic complex field: a few integer-bin plane waves within |f| <= band_cpp."""
    rng = np.random.default_rng(seed)
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    out = np.full(shape, 1.0 + 0.2j)
    kmax = int(band_cpp * min(h, w))
    for _ in range(n_modes):
        while True:
            kx, ky = rng.integers(-kmax, kmax + 1, size=2)
            if kx * kx + ky * ky <= kmax * kmax:
                break
        amp = 0.3 * (rng.normal() + 1j * rng.normal())
        out = out + amp * np.exp(2j * np.pi * (kx * u / w + ky * v / h))
    return out


def corr(a: torch.Tensor, b: torch.Tensor) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b.conj()).sum().abs() / (a.abs().norm() * b.abs().norm()))


def in_a_thread(fn):
    """fn() on a fresh thread (a policy set there dies with it); its result or exception."""
    out: dict = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as exc:  # handed back to the test
            out["error"] = exc
    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in out:
        raise out["error"]
    return out["value"]
