"""Real-frame effects (simulated one at a time), the carrier search that cannot pick the
pattern, and the set-up calibration end to end (issue: real frames)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import holopose as hp
from holopose.cli.main import cli
from holopose.optics.offaxis import _hann2d
from holopose.pose.calibrate import CalibrationError, calibrate_setup
from holopose.simulate import REAL_EFFECTS, with_effects
from holopose.simulate.hologram import illumination_envelope, infocus_field

SETUP = hp.SetUp.default()
KOALA = Path(__file__).resolve().parents[2] / "shared/reference/real/koala_example_holo.tif"


def _corr(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b.conj()).sum().abs() / (a.abs().norm() * b.abs().norm()))


def test_curvature_is_removed_by_demodulation_and_the_lobes_see_through_it():
    """The default set-up's curvature (the real instrument's) puts exp(i pi c r^2 / lambda) on
    the side band; demodulate removes it, so refocusing by the label Z gives the in-focus field
    (and does not without the removal), and the Talbot Z stays on the label."""
    s = SETUP.replace(shape=(512, 512), curvature_per_um=-2e-4, envelope_radius=100.0)
    pose = hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=40.0, alpha_rad=0.1)
    holo = hp.simulate_hologram(s, pose, noise=False, seed=0)
    truth = infocus_field(s, pose)[128:384, 128:384]
    fixed = hp.reconstruct(holo, s, 40.0, carrier_cpp=s.carrier_cpp).values[128:384, 128:384]
    plain = hp.propagate(hp.demodulate(holo, s, carrier_cpp=s.carrier_cpp,
                                       compensate_optics=False), 40.0, s).values[128:384, 128:384]
    assert _corr(fixed, truth) > 0.99
    assert _corr(plain, truth) < 0.9
    from holopose.pattern.lobes import LobeMeter
    res = LobeMeter(s).measure(holo)
    assert res.found, res.reason
    assert abs(res.z_um - 40.0) < 0.5


def test_aberrations_are_simulated_and_divided_out():
    ab = hp.optics.setup.Aberrations(spherical_rad=1.5, astigmatism_rad=1.0,
                                     astigmatism_angle_rad=0.4)
    s = SETUP.replace(shape=(256, 256), curvature_per_um=0.0, envelope_radius=100.0,
                      aberrations=ab)
    ideal = s.replace(aberrations=hp.optics.setup.Aberrations())
    pose = hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=0.0, alpha_rad=0.1)
    holo = hp.simulate_hologram(s, pose, noise=False)
    truth = infocus_field(ideal, pose)[64:192, 64:192]
    seen = infocus_field(s, pose)[64:192, 64:192]
    fixed = hp.demodulate(holo, s, carrier_cpp=s.carrier_cpp).values[64:192, 64:192]
    # the aberrations change the image, and demodulation takes them out again
    assert 1 - _corr(seen, truth) > 3 * (1 - _corr(fixed, truth))
    assert _corr(fixed, truth) > 0.995


def test_dust_moves_with_the_target_and_darkens_it():
    s = SETUP.replace(shape=(256, 256), dust=hp.optics.setup.Dust(density_per_mm2=400.0,
                                                                    seed=3))
    from holopose.simulate import dust_transmission
    a = dust_transmission(s, hp.Pose(x_um=1000.0, y_um=1000.0), shape=(256, 256),
                          centre_px=(128, 128))
    b = dust_transmission(s, hp.Pose(x_um=1000.0 + 10 * s.pixel_um, y_um=1000.0),
                          shape=(256, 256), centre_px=(128, 128))
    assert float(a.min()) < 0.5 and 0.001 < float((a < 0.9).float().mean()) < 0.3
    # the same particles, 10 px further left when the target moves 10 px of X
    assert torch.allclose(a[:, 20:200], b[:, 10:190], atol=1e-5)


def test_each_effect_switches_on_alone_and_the_real_envelope_ratio():
    for name in REAL_EFFECTS:
        s = with_effects(SETUP, name)
        assert s != SETUP, name
        assert [d.split(":")[0] for d in s.differences(SETUP)], name
    with pytest.raises(ValueError, match="unknown effect"):
        with_effects(SETUP, "fog")
    env = illumination_envelope(with_effects(SETUP, "envelope")).numpy()
    core = env[102:922, 102:922]
    assert core.max() / core.min() == pytest.approx(5.7, rel=0.1)   # FACTS-dhm: about 5.7 x
    dots = with_effects(SETUP, "dots").pattern
    assert dots.dot_amplitude == 0.4 and dots.rim_width_um > 0
    assert 4 * math.pi * dots.dot_height_um / SETUP.wavelength_um == pytest.approx(0.45)


def _lobes_outshine_the_carrier() -> tuple[hp.SetUp, np.ndarray]:
    """A strongly curved reference spreads the carrier; a bright object with dark dots makes
    the zero order's lattice lobes (|O|^2) the frame's strongest off-DC peaks."""
    s = SETUP.replace(shape=(512, 512), curvature_per_um=-5e-4, object_ratio=1.0,
                      reference_dn=40.0, envelope_radius=100.0,
                      pattern=hp.PatternSpec(dot_amplitude=0.1, dot_height_um=0.03))
    return s, hp.simulate_hologram(s, hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=40.0,
                                              alpha_rad=0.07), seed=1)


def test_carrier_search_passes_over_lattice_lobes_that_outshine_it():
    s, holo = _lobes_outshine_the_carrier()
    img = torch.as_tensor(holo, dtype=torch.float32)
    spec = torch.fft.fft2((img - img.mean()) * _hann2d(512, 512, None)).abs()
    fy, fx = torch.fft.fftfreq(512).reshape(-1, 1), torch.fft.fftfreq(512).reshape(1, -1)
    region = ((fx ** 2 + fy ** 2) > 0.06 ** 2) & ((fx * s.carrier_cpp[0] + fy * s.carrier_cpp[1]) > 0)
    iy, ix = divmod(int(torch.where(region, spec, torch.zeros_like(spec)).argmax()), 512)
    # the premise: the strongest peak outside DC is a lattice lobe at about 1 / 14.7 px
    assert math.hypot(float(fx[0, ix]), float(fy[iy, 0])) < 0.1
    near = hp.detect_carrier(holo, s)                       # around the set-up's carrier
    assert near.source == "set-up"
    assert math.hypot(near.fx - s.carrier_cpp[0], near.fy - s.carrier_cpp[1]) < 2e-4
    blind = hp.detect_carrier(holo, None)                   # anywhere: the lobes are refused
    assert blind.rejected and blind.source == "search"
    assert math.hypot(blind.fx - s.carrier_cpp[0], blind.fy - s.carrier_cpp[1]) < 0.02
    # demodulation and the classical autofocus use the same search
    field = hp.demodulate(holo, s)
    assert field.carrier_cpp == pytest.approx(near.cpp)


def test_background_frame_is_the_preferred_carrier_source():
    s = SETUP.replace(shape=(256, 256))
    mirror = hp.simulate_hologram(s, hp.Pose(x_um=-9_000.0, y_um=-9_000.0), seed=2)  # off-pattern
    holo = hp.simulate_hologram(s, hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=20.0), seed=3)
    peak = hp.detect_carrier(holo, s, background=mirror)
    assert peak.source == "background"
    assert math.hypot(peak.fx - s.carrier_cpp[0], peak.fy - s.carrier_cpp[1]) < 2e-4


def _other_instrument() -> hp.SetUp:
    return SETUP.replace(carrier_cpp=(0.2541, -0.2752), pixel_um=0.6150, curvature_per_um=-6e-5,
                         shape=(768, 768))


def test_calibrate_recovers_an_instrument_that_is_not_the_default():
    true = _other_instrument()
    pose = hp.Pose(x_um=55_000.0, y_um=61_000.0, z_um=80.0, alpha_rad=0.07)
    frames = [hp.simulate_hologram(true, pose, seed=0),
              hp.simulate_hologram(true, hp.Pose(x_um=55_040.0, y_um=61_010.0, z_um=60.0,
                                                 alpha_rad=0.07), seed=1)]
    setup, rep = calibrate_setup(frames, period_um=9.0, code_bits=12)
    assert math.hypot(setup.carrier_cpp[0] - 0.2541, setup.carrier_cpp[1] + 0.2752) < 2e-4
    assert setup.pixel_um == pytest.approx(0.6150, rel=2e-4)
    assert setup.curvature_per_um == pytest.approx(-6e-5, rel=0.05)
    assert rep.decoded and len(rep.frames) == 2
    assert abs(rep.frames[0].z_um - 80.0) < 0.5 and abs(rep.frames[1].z_um - 60.0) < 0.5
    assert abs(rep.frames[0].x_um - 55_000.0) < 0.02 and abs(rep.frames[0].y_um - 61_000.0) < 0.02
    # with the default set-up this frame does not decode at the right place
    wrong = hp.measure_pose(frames[0], SETUP.replace(shape=(768, 768)))
    assert not wrong.decoded or abs(wrong.x_um - 55_000.0) > 0.1


def test_calibrate_command_end_to_end(tmp_path):
    true = _other_instrument()
    import tifffile
    f = tmp_path / "frame.tif"
    tifffile.imwrite(f, hp.simulate_hologram(true, hp.Pose(x_um=55_000.0, y_um=61_000.0,
                                                            z_um=80.0, alpha_rad=0.07), seed=0))
    out = tmp_path / "cal" / "setup.toml"
    res = CliRunner().invoke(cli, ["calibrate", str(f), "--period-um", "9", "--code-bits", "12",
                                   "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    for key in ("carrier_cpp", "pixel_um", "z_um", "decoded", "warnings"):
        assert key in rec
    assert rec["decoded"] is True and out.exists() and out.with_suffix(".png").exists()
    assert hp.SetUp.from_toml(out).pixel_um == pytest.approx(0.6150, rel=2e-4)
    res = CliRunner().invoke(cli, ["pose", str(f), "--setup", str(out), "--json"])
    assert res.exit_code == 0, res.output
    pose = json.loads(res.output.strip().splitlines()[-1])
    assert abs(pose["x_um"] - 55_000.0) < 0.02 and abs(pose["z_um"] - 80.0) < 0.5


@pytest.mark.skipif(not KOALA.exists(), reason="the shared real frames are not beside the clone")
def test_calibrate_refuses_a_real_hologram_without_a_megarena():
    """The vendor's example frame (MIT, Lyncee Tec; shared/reference/real): a scratched surface
    with a strongly curved reference. Its carrier and curvature are measured, and the
    calibration refuses for the right reason: no lattice of the pattern."""
    from holopose.io import read_image
    img = read_image(KOALA)
    with pytest.raises(CalibrationError, match="no lattice") as info:
        calibrate_setup(img, period_um=9.0, code_bits=12)
    assert "curvature" in str(info.value)
    res = CliRunner().invoke(cli, ["calibrate", str(KOALA), "--out", "/nonexistent/x.toml",
                                   "--json"])
    assert res.exit_code == 1 and "no lattice" in json.loads(res.output)["error"]
