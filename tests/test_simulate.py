"""The simulator: real-frame statistics, label meaning, determinism, physical look."""
import math

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.simulate import illumination_envelope, infocus_field, simulate_batch
from holopose.simulate.dataset import DatasetSpec, sample_poses
from conftest import corr


@pytest.fixture(scope="module")
def default_frames():
    setup = hp.SetUp.default()
    poses = sample_poses(setup, DatasetSpec(3, (-90.0, 90.0), seed=11))
    return setup, poses, [hp.simulate_hologram(setup, p, seed=k) for k, p in enumerate(poses)]


def test_default_frames_match_the_real_statistics(default_frames):
    # Real frame (FACTS-dhm.md): mean 62 DN, std 28, p1-p99 15-155, 0.015 % saturated.
    setup, _, frames = default_frames
    for h in frames:
        assert h.dtype == np.uint8 and h.shape == (1024, 1024)
        assert 56 <= h.mean() <= 68
        assert 24 <= h.std() <= 33
        p1, p99 = np.percentile(h, [1, 99])
        assert 8 <= p1 <= 22 and 120 <= p99 <= 170
        assert (h == 255).mean() < 1e-3


def test_default_frames_carrier_and_pattern_period(default_frames):
    setup, poses, frames = default_frames
    for pose, h in zip(poses, frames):
        peak = hp.detect_carrier(h, setup)
        # The carrier seen includes the target tilt: 2 tan(beta) / lambda * pixel.
        tilt_fx = 2 * math.tan(pose.beta_rad) / setup.wavelength_um * setup.pixel_um
        tilt_fy = 2 * math.tan(pose.gamma_rad) / setup.wavelength_um * setup.pixel_um
        assert peak.fx == pytest.approx(setup.carrier_cpp[0] + tilt_fx, abs=2e-4)
        assert peak.fy == pytest.approx(setup.carrier_cpp[1] + tilt_fy, abs=2e-4)
        assert math.hypot(peak.fx, peak.fy) == pytest.approx(0.376, abs=0.006)
    pose, h = poses[0], frames[0]
    amp = hp.reconstruct(h, setup, pose.z_um).amplitude[256:768, 256:768]
    spec = torch.fft.fft2(amp - amp.mean()).abs()
    f = torch.fft.fftfreq(512)
    rho = torch.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    ring = (rho > 1 / 20) & (rho < 1 / 11)
    k = int(torch.where(ring, spec, torch.zeros_like(spec)).argmax())
    period_px = 1 / float(rho.flatten()[k])
    assert period_px == pytest.approx(14.74, abs=0.3)


def test_refocusing_by_the_label_recovers_the_in_focus_field(small_setup):
    pose = hp.Pose(x_um=40_000.3, y_um=50_000.7, z_um=40.0, alpha_rad=0.07)
    holo = hp.simulate_hologram(small_setup, pose, noise=False)
    field = hp.demodulate(holo, small_setup)
    truth = infocus_field(small_setup, pose)
    core = (slice(48, 208), slice(48, 208))
    at_label = hp.propagate(field, pose.z_um, small_setup).values
    assert corr(at_label[core], truth[core]) > 0.99
    assert corr(at_label[core].abs(), truth[core].abs()) > 0.99
    for dz in (-5.0, 5.0):
        off = hp.propagate(field, pose.z_um + dz, small_setup).values
        assert corr(off[core].abs(), truth[core].abs()) < 0.99
    # and the camera plane itself is not in focus
    assert corr(field.values[core].abs(), truth[core].abs()) < 0.9


def test_refocusing_with_noise_and_envelope():
    setup = hp.SetUp.default().replace(shape=(384, 384))
    pose = hp.Pose(x_um=60_000.0, y_um=30_000.0, z_um=-55.0, alpha_rad=-0.04, beta_rad=0.002)
    holo = hp.simulate_hologram(setup, pose, seed=3)
    refocused = hp.reconstruct(holo, setup, pose.z_um).values
    truth = infocus_field(setup, pose) * illumination_envelope(setup)
    core = (slice(64, 320), slice(64, 320))
    assert corr(refocused[core].abs(), truth[core].abs()) > 0.97


def test_dots_read_as_rings_in_amplitude_and_stand_out_in_phase():
    setup = hp.SetUp.default().replace(shape=(128, 128))
    i = j = 3 * 2000 + 2
    pose = hp.Pose(x_um=i * 9.0, y_um=j * 9.0)          # a dot at the centre pixel (64, 64)
    u = infocus_field(setup, pose)
    amp = u.abs()
    r = torch.arange(128) - 64
    rr = torch.sqrt(r[:, None] ** 2 + r[None, :] ** 2).float()
    half = 4.5 / 2 / setup.pixel_um                     # dot half-width, px
    centre = amp[rr <= 1.0].mean()
    edge = amp[(rr > half - 1.5) & (rr < half + 0.5)].mean()
    # background: the middle between four dots of full lines
    bg = amp[64 - 7:64 - 6, 64 - 7:64 - 6].mean()
    assert edge < 0.9 * centre and edge < 0.9 * bg
    dphi = float(torch.angle(u[64, 64] / u[57, 57]))
    assert abs(dphi) > 0.5


def test_defocus_sign_is_minus_z(small_setup):
    pose = hp.Pose(x_um=40_000.0, y_um=40_000.0, z_um=30.0)
    obj = hp.simulate.object_field(small_setup, pose)
    truth = infocus_field(small_setup, pose)
    core = (slice(48, 208), slice(48, 208))
    plus = hp.propagate(obj, +30.0, small_setup).values
    minus = hp.propagate(obj, -30.0, small_setup).values
    assert corr(plus[core], truth[core]) > 0.995
    assert corr(minus[core].abs(), truth[core].abs()) < 0.9


def test_same_seed_same_frame_and_batch_equals_singles(small_setup):
    poses = [hp.Pose(x_um=40_000.0 + 3 * k, y_um=40_000.0, z_um=10.0 * k) for k in range(3)]
    a = hp.simulate_hologram(small_setup, poses[0], seed=5)
    b = hp.simulate_hologram(small_setup, poses[0], seed=5)
    c = hp.simulate_hologram(small_setup, poses[0], seed=6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    batch = simulate_batch(small_setup, poses, seed=9, noise=False)
    for k, p in enumerate(poses):
        assert np.array_equal(batch[k].numpy(), hp.simulate_hologram(small_setup, p,
                                                                      noise=False))


def test_window_keeps_the_full_frame_meaning(small_setup):
    pose = hp.Pose(x_um=40_000.0, y_um=40_000.0, z_um=20.0, alpha_rad=0.05)
    full = hp.simulate_hologram(small_setup, pose, noise=False).astype(int)
    win = hp.simulate_hologram(small_setup, pose, noise=False, window=(40, 72, 96, 128))
    diff = np.abs(full[40:136, 72:200] - win.astype(int))
    assert diff.mean() < 0.3 and diff.max() <= 3


def test_twelve_bit_camera():
    setup = hp.SetUp.default().replace(shape=(128, 128), reference_dn=84 * 16,
                                       camera=hp.CameraModel(bit_depth=12, offset_dn=32))
    h = hp.simulate_hologram(setup, hp.Pose(x_um=50_000, y_um=50_000), seed=0)
    assert h.dtype == np.uint16 and h.max() <= 4095 and 600 < h.mean() < 1400


def test_simulate_rejects_bad_input(small_setup):
    with pytest.raises(TypeError, match="Pose"):
        hp.simulate_hologram(small_setup, (1.0, 2.0, 3.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="SetUp"):
        hp.simulate_hologram(None, hp.Pose())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        hp.simulate_hologram(small_setup, hp.Pose(), seed=-1)
    with pytest.raises(ValueError, match="empty"):
        simulate_batch(small_setup, [])
    with pytest.raises(ValueError, match="window"):
        hp.simulate_hologram(small_setup, hp.Pose(), window=(0, 0, 4, 4))
