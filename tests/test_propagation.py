"""Physical identities of the angular-spectrum propagator."""
import math

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.optics import angular_spectrum

WL = 0.675


def band_limited_random(shape, band_c_per_um, pixel_um, seed=0, dtype=torch.complex128):
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(shape, generator=g, dtype=torch.float64) + 1j * torch.randn(
        shape, generator=g, dtype=torch.float64)
    fy = torch.fft.fftfreq(shape[0], d=pixel_um, dtype=torch.float64).reshape(-1, 1)
    fx = torch.fft.fftfreq(shape[1], d=pixel_um, dtype=torch.float64).reshape(1, -1)
    keep = (fx ** 2 + fy ** 2) <= band_c_per_um ** 2
    return torch.fft.ifft2(torch.fft.fft2(u) * keep).to(dtype)


@pytest.mark.parametrize("d", [15.0, 120.0, 400.0])
def test_round_trip_is_identity(d):
    s = hp.SetUp.default().replace(shape=(256, 256))
    u = band_limited_random((256, 256), s.na / WL, s.pixel_um, dtype=torch.complex64)
    back = hp.propagate(hp.propagate(u, d, s), -d, s).values
    err = float((back - u).abs().max() / u.abs().max())
    assert err < 1e-5
    assert float((hp.propagate(u, d, s).values - u).abs().max() / u.abs().max()) > 1e-2


def test_parseval_for_propagating_components():
    pixel = 0.5
    u = band_limited_random((256, 256), 0.6, pixel)  # inside the band limit at 200 um
    for d in (10.0, 200.0):
        v = angular_spectrum(u, d, wavelength_um=WL, pixel_um=pixel)
        assert float((v.abs() ** 2).sum() / (u.abs() ** 2).sum()) == pytest.approx(1, abs=1e-9)


def test_evanescent_components_are_removed():
    pixel = 0.2  # Nyquist 2.5 c/um > 1/lambda
    n = 128
    k = int(2.0 * n * pixel)  # 2.0 c/um: evanescent
    x = torch.arange(n, dtype=torch.float64)
    wave = torch.exp(2j * math.pi * k * x / n).reshape(1, -1).repeat(n, 1)
    out = angular_spectrum(wave, 5.0, wavelength_um=WL, pixel_um=pixel)
    assert float(out.abs().max()) < 1e-12


def test_gaussian_beam_width_and_gouy_phase():
    n, pixel, w0, d = 512, 0.25, 4.0, 100.0
    c = torch.arange(n, dtype=torch.float64) - n // 2
    yy, xx = torch.meshgrid(c * pixel, c * pixel, indexing="ij")
    u0 = torch.exp(-(xx ** 2 + yy ** 2) / w0 ** 2).to(torch.complex128)
    u = angular_spectrum(u0, d, wavelength_um=WL, pixel_um=pixel)
    zr = math.pi * w0 ** 2 / WL
    w_expected = w0 * math.sqrt(1 + (d / zr) ** 2)
    inten = u.abs() ** 2
    w_measured = 2 * math.sqrt(float((inten * xx ** 2).sum() / inten.sum()))
    assert w_measured == pytest.approx(w_expected, rel=0.01)
    gouy_measured = float(torch.angle(u[n // 2, n // 2] * np.exp(-2j * math.pi * d / WL)))
    gouy_expected = -math.atan(d / zr)
    assert gouy_measured == pytest.approx(gouy_expected, rel=0.01)
    # and the on-axis amplitude falls as w0 / w
    assert float(u[n // 2, n // 2].abs()) == pytest.approx(w0 / w_expected, rel=0.01)


def test_talbot_self_imaging_at_the_exact_distance():
    n, pixel, p = 256, 0.5, 4.0          # 32 periods in the window
    x = torch.arange(n, dtype=torch.float64) * pixel
    grating = (1 + 0.5 * torch.cos(2 * math.pi * x / p)).reshape(1, -1).repeat(n, 1)
    grating = grating.to(torch.complex128)
    z_exact = 1 / (1 / WL - math.sqrt(1 / WL ** 2 - 1 / p ** 2))
    z_paraxial = 2 * p ** 2 / WL

    def err(z):
        u = angular_spectrum(grating, z, wavelength_um=WL, pixel_um=pixel)
        u = u * np.exp(-2j * math.pi * z / WL)
        return float((u - grating).abs().max())

    assert err(z_exact) < 1e-9
    assert err(z_paraxial) > 5e-3
    # Half the Talbot distance: the image is shifted by half a period.
    half = angular_spectrum(grating, z_exact / 2, wavelength_um=WL, pixel_um=pixel)
    half = half * np.exp(-2j * math.pi * z_exact / 2 / WL)
    shifted = torch.roll(grating, shifts=int(p / pixel / 2), dims=1)
    assert float((half - shifted).abs().max()) < 1e-9


def test_sign_convention_moves_a_tilted_wave_forward():
    # A plane wave tilted towards +x, propagated by +d, keeps its angle; a Gaussian spot
    # carried by it moves by +d tan(theta) along x (kernel exp(+i 2 pi d kz)).
    n, pixel, w0, d = 512, 0.25, 4.0, 60.0
    c = torch.arange(n, dtype=torch.float64) - n // 2
    yy, xx = torch.meshgrid(c * pixel, c * pixel, indexing="ij")
    fx = 20 / (n * pixel)  # 20 bins
    u0 = torch.exp(-(xx ** 2 + yy ** 2) / w0 ** 2) * torch.exp(2j * math.pi * fx * xx)
    u = angular_spectrum(u0, d, wavelength_um=WL, pixel_um=pixel)
    inten = u.abs() ** 2
    shift = float((inten * xx).sum() / inten.sum())
    expected = d * fx * WL / math.sqrt(1 - (fx * WL) ** 2)
    assert shift == pytest.approx(expected, rel=0.01)


def test_batched_distances():
    s = hp.SetUp.default().replace(shape=(64, 64))
    u = band_limited_random((64, 64), 0.2, s.pixel_um, dtype=torch.complex64)
    stack = hp.propagate(u, [0.0, 10.0, -10.0], s).values
    assert stack.shape == (3, 64, 64)
    assert torch.allclose(stack[0], u, atol=1e-6)
    assert torch.allclose(stack[1], hp.propagate(u, 10.0, s).values, atol=1e-6)
    per_frame = hp.propagate(stack, torch.tensor([0.0, -10.0, 10.0]), s).values
    assert torch.allclose(per_frame[1], u, atol=1e-5) and torch.allclose(per_frame[2], u,
                                                                         atol=1e-5)
    with pytest.raises(ValueError, match="distances"):
        hp.propagate(stack, [1.0, 2.0], s)


def test_band_limit_only_acts_at_large_distances():
    s = hp.SetUp.default().replace(shape=(128, 128), pixel_um=0.3)
    from holopose.optics.propagate import band_limit_cpu
    assert band_limit_cpu(10.0, 128, 0.3, WL) > 1 / WL * 0.95
    assert band_limit_cpu(5000.0, 128, 0.3, WL) < 1 / (2 * 0.3)
    u = band_limited_random((128, 128), 1.5, 0.3, dtype=torch.complex128)
    far = hp.propagate(u, 5000.0, s, band_limit=True).values
    spec = torch.fft.fft2(far).abs()
    fx = torch.fft.fftfreq(128, d=0.3).abs()
    assert float(spec[:, fx > band_limit_cpu(5000.0, 128, 0.3, WL)].max()) < 1e-9


def test_propagate_rejects_bad_input():
    s = hp.SetUp.default().replace(shape=(64, 64))
    u = torch.ones(64, 64, dtype=torch.complex64)
    with pytest.raises(ValueError, match="z_um"):
        hp.propagate(u, float("nan"), s)
    with pytest.raises(ValueError, match="2-D"):
        hp.propagate(torch.ones(64, dtype=torch.complex64), 1.0, s)
    with pytest.raises(ValueError, match="NaN"):
        hp.propagate(torch.full((64, 64), float("nan"), dtype=torch.complex64), 1.0, s)
    with pytest.raises(TypeError):
        hp.propagate("field", 1.0, s)
    with pytest.raises(TypeError, match="SetUp"):
        hp.propagate(u, 1.0, None)  # type: ignore[arg-type]
