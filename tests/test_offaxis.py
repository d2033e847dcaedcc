"""Off-axis demodulation: recovery of a known field, carrier detection, crop, compensation."""
import math

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.optics import remove_tilt, unwrap_phase
from conftest import smooth_field, synthetic_hologram

CARRIER = (70 / 256, -66 / 256)  # integer bins on a 256 grid, |f| = 0.376 c/px


@pytest.fixture
def small_setup(small_setup):
    """The synthetic holograms here are point-sampled (a camera without pixel integration) and
    have a plane reference wave (no curvature)."""
    return small_setup.replace(camera=hp.CameraModel(fill_factor=0.0), curvature_per_um=0.0)


def test_pixel_integration_is_compensated():
    setup = hp.SetUp.default().replace(shape=(256, 256), curvature_per_um=0.0)
    obj = smooth_field((256, 256), 0.08, seed=9)
    holo = synthetic_hologram(obj, CARRIER)
    from holopose.simulate.hologram import _integrate_pixels
    integrated = _integrate_pixels(torch.from_numpy(holo).float(), 1.0).numpy()
    plain = hp.demodulate(integrated, setup, carrier_cpp=CARRIER, compensate_pixels=False)
    fixed = hp.demodulate(integrated, setup, carrier_cpp=CARRIER)
    assert rel_err(plain.numpy() / 10, obj) > 0.05
    assert rel_err(fixed.numpy() / 10, obj) < 2e-3


def rel_err(a, b):
    a, b = torch.as_tensor(np.asarray(a)), torch.as_tensor(np.asarray(b))
    return float((a - b).abs().norm() / b.abs().norm())


def test_recovers_a_known_smooth_field(small_setup):
    obj = smooth_field((256, 256), 0.08, seed=1)
    holo = synthetic_hologram(obj, CARRIER, reference_amplitude=10.0)
    field = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER)
    assert field.pixel_um == small_setup.pixel_um
    assert rel_err(field.numpy() / 10.0, obj) < 1e-3


def test_detected_carrier_gives_the_same_field(small_setup):
    obj = smooth_field((256, 256), 0.08, seed=2)
    holo = synthetic_hologram(obj, CARRIER)
    peak = hp.detect_carrier(holo, small_setup)
    assert peak.fx == pytest.approx(CARRIER[0], abs=1e-4)
    assert peak.fy == pytest.approx(CARRIER[1], abs=1e-4)
    field = hp.demodulate(holo, small_setup)
    assert rel_err(field.numpy() / 10.0, obj) < 1e-3


@pytest.mark.parametrize("carrier", [(0.27431, -0.25693), (0.2611, -0.2702)])
def test_subpixel_carrier_detection(small_setup, carrier):
    obj = smooth_field((256, 256), 0.05, seed=3)
    holo = synthetic_hologram(obj * 0 + 1.0, carrier)  # a flat object: a pure tone
    peak = hp.detect_carrier(holo, small_setup)
    # 0.01 bin on a 256 grid
    assert abs(peak.fx - carrier[0]) < 0.01 / 256 and abs(peak.fy - carrier[1]) < 0.01 / 256


def test_spectrum_crop_changes_the_pixel_and_keeps_the_field(small_setup):
    obj = smooth_field((256, 256), 0.08, seed=4)
    holo = synthetic_hologram(obj, CARRIER)
    full = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER)
    small = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, crop=128)
    assert small.shape == (128, 128)
    assert small.pixel_um == pytest.approx(2 * small_setup.pixel_um)
    assert rel_err(small.numpy(), full.numpy()[::2, ::2]) < 1e-4
    with pytest.raises(ValueError, match="too small for the side band"):
        hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, crop=64)
    with pytest.raises(ValueError, match="aspect ratio"):
        hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, crop=(128, 100))


def test_background_hologram_compensates_the_reference_phase(small_setup):
    h = w = 256
    v, u = np.mgrid[0:h, 0:w]
    psi = 0.8 * np.cos(2 * np.pi * 3 * u / w) + 0.5 * np.sin(2 * np.pi * 2 * v / h)
    obj = smooth_field((h, w), 0.06, seed=5)
    holo = synthetic_hologram(obj, CARRIER, reference_phase=psi)
    mirror = synthetic_hologram(np.ones((h, w), complex), CARRIER, reference_phase=psi)
    raw = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER)
    assert rel_err(raw.numpy() / 10, obj) > 0.1
    fixed = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, background=mirror)
    assert rel_err(fixed.numpy() / 10, obj) < 1e-3
    # the same from a phase map
    ref_phase = hp.demodulate(mirror, small_setup, carrier_cpp=CARRIER).phase
    again = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, reference_phase=ref_phase)
    assert rel_err(again.numpy() / 10, obj) < 1e-3


def test_tilt_removal_and_unwrapping():
    h = w = 128
    v, u = np.mgrid[0:h, 0:w]
    a, b = 0.31, -0.17  # rad/px: several fringes across the field
    base = np.exp(1j * 0.3 * np.cos(2 * np.pi * u / 32))
    tilted = torch.from_numpy((base * np.exp(1j * (a * (u - w // 2) + b * (v - h // 2))))
                              .astype(np.complex64))
    out, (fa, fb) = remove_tilt(tilted)
    assert fa == pytest.approx(a, abs=5e-4) and fb == pytest.approx(b, abs=5e-4)
    assert float((out.angle() - torch.from_numpy(np.angle(base))).abs().max()) < 0.02
    ramp = torch.from_numpy(a * u + b * v).float()
    wrapped = torch.angle(torch.exp(1j * ramp))
    un = unwrap_phase(wrapped)
    assert float(((un - un[0, 0]) - (ramp - ramp[0, 0])).abs().max()) < 1e-4


def test_demodulate_with_remove_tilt(small_setup):
    obj = np.ones((256, 256), complex)
    holo = synthetic_hologram(obj, (CARRIER[0] + 0.3 / 256, CARRIER[1]))  # off-bin carrier
    field = hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, remove_tilt=True)
    core = field.phase[64:192, 64:192]
    assert float((core - core.mean()).abs().max()) < 0.05


def test_no_carrier_reports_the_strongest_peak(small_setup):
    rng = np.random.default_rng(0)
    noise = rng.normal(100, 10, size=(256, 256))
    with pytest.raises(hp.NoCarrierError, match=r"strongest peak .* at \(fx, fy\)"):
        hp.demodulate(noise, small_setup)
    inline = 100 + 20 * np.cos(2 * np.pi * np.arange(256) / 40)[None, :].repeat(256, 0)
    inline = inline + rng.normal(0, 2, size=inline.shape)  # an in-line frame with noise
    with pytest.raises(hp.NoCarrierError):  # only a low-frequency pattern: no carrier
        hp.detect_carrier(inline, small_setup)


@pytest.mark.parametrize("bad, exc, msg", [
    (np.zeros((256,)), ValueError, "2-D"),
    (np.zeros((0, 0)), ValueError, "empty|2-D"),
    (np.full((64, 64), 7.0), ValueError, "constant"),
    (np.full((64, 64), np.nan), ValueError, "NaN"),
    (np.ones((64, 64), dtype=complex), TypeError, "dtype"),
    (np.ones((64, 64), dtype=bool), TypeError, "dtype"),
    (np.array([["a"] * 64] * 64), TypeError, "dtype"),
    ("hologram.tif", TypeError, "numpy array"),
])
def test_demodulate_rejects_bad_input(small_setup, bad, exc, msg):
    with pytest.raises(exc, match=msg):
        hp.demodulate(bad, small_setup)


def test_demodulate_rejects_inf_and_bad_setup(small_setup):
    img = np.random.default_rng(0).normal(size=(64, 64))
    img[3, 3] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        hp.demodulate(img, small_setup)
    with pytest.raises(TypeError, match="SetUp"):
        hp.demodulate(np.ones((64, 64)), {"na": 0.2})  # type: ignore[arg-type]
    holo = synthetic_hologram(np.ones((256, 256), complex), CARRIER)
    with pytest.raises(ValueError, match="background must have"):
        hp.demodulate(holo, small_setup, carrier_cpp=CARRIER, background=np.ones((64, 64)) +
                      np.eye(64))


def test_batch_demodulation(small_setup):
    objs = [smooth_field((256, 256), 0.08, seed=k) for k in range(3)]
    holos = np.stack([synthetic_hologram(o, CARRIER) for o in objs])
    field = hp.demodulate(holos, small_setup)
    assert field.shape == (3, 256, 256)
    for k in range(3):
        assert rel_err(field.numpy()[k] / 10, objs[k]) < 1e-3


def test_reconstruct_is_demodulate_then_propagate(small_setup):
    obj = smooth_field((256, 256), 0.08, seed=7)
    holo = synthetic_hologram(obj, CARRIER)
    a = hp.reconstruct(holo, small_setup, 12.5, carrier_cpp=CARRIER)
    b = hp.propagate(hp.demodulate(holo, small_setup, carrier_cpp=CARRIER), 12.5, small_setup)
    assert torch.allclose(a.values, b.values)
    assert math.isclose(a.pixel_um, small_setup.pixel_um)
