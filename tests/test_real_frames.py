"""Real-frame effects (simulated one at a time), the carrier search that cannot pick the
pattern, and the set-up calibration end to end (issue: real frames)."""
from __future__ import annotations

import dataclasses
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
    # the uniform simulated dots are the base's dot model: the two checks of it stay quiet
    assert not any("dot model" in w for w in rep.warnings)
    assert rep.frames[0].lobe_ratio == pytest.approx(rep.frames[0].lobe_ratio_model, rel=0.05)
    assert abs(rep.frames[0].z_classical_um - rep.frames[0].z_um) < 0.3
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
    assert rec["dots"]["fitted"] and "focus_sigma_um" in rec["dots"]
    assert hp.SetUp.from_toml(out).pattern.focus_sigma_um == pytest.approx(
        rec["dots"]["focus_sigma_um"])
    res = CliRunner().invoke(cli, ["pose", str(f), "--setup", str(out), "--json"])
    assert res.exit_code == 0, res.output
    pose = json.loads(res.output.strip().splitlines()[-1])
    assert abs(pose["x_um"] - 55_000.0) < 0.02 and abs(pose["z_um"] - 80.0) < 0.5
    assert pose["z_pairs"] == 8 and pose["sigma_z_um"] >= rec["dots"]["focus_sigma_um"]
    res = CliRunner().invoke(cli, ["calibrate", str(f), "--out", str(out), "--steps-um", "0,8"])
    assert res.exit_code == 1 and "2 steps for 1 frames" in res.output
    res = CliRunner().invoke(cli, ["calibrate", str(f), "--out", str(out), "--steps-um", "a"])
    assert res.exit_code == 1 and "comma-separated" in res.output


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


def _pair_product(refl: torch.Tensor, pixel_um: float, f_cpum: tuple[float, float]) -> complex:
    """A(f) A(-f) of a field's windowed DFT at f (cycles/um): the structure factor cancels."""
    h, w = refl.shape
    y = (torch.arange(h, dtype=torch.float64) - h // 2) * pixel_um
    x = (torch.arange(w, dtype=torch.float64) - w // 2) * pixel_um
    win = (torch.cos(math.pi * y / (h * pixel_um))[:, None] ** 2
           * torch.cos(math.pi * x / (w * pixel_um))[None, :] ** 2)
    r = (refl.to(torch.complex128) - refl.mean()) * win

    def dft(fx: float, fy: float) -> complex:
        return complex((r * torch.exp(-2j * math.pi * (fy * y[:, None] + fx * x[None, :]))).sum())
    return dft(*f_cpum) * dft(-f_cpum[0], -f_cpum[1])


@pytest.mark.parametrize("edge_um", [0.0, 0.6])
def test_dot_spectrum_is_the_lattice_lobes_of_the_rendered_relief_dots(edge_um):
    """Physical identity: a pair of opposite lobes of the rendered reflectance is the dot's
    spectrum squared times |structure factor|^2 (the same for every fine order), so ratios of
    pair products across orders are ratios of dot_spectrum^2 -- with a rim of another phase
    they are complex, which is what biased the Talbot Z. The same with a sloped edge (its
    terraces), at the (1, 1) and the (2, 1) orders."""
    from holopose.pattern.render import dot_spectrum, render_reflectance
    spec = dataclasses.replace(with_effects(SETUP, "dots").pattern, edge_width_um=edge_um)
    px = 0.25
    refl = render_reflectance(spec, hp.Pose(x_um=20_000.0, y_um=20_000.0, alpha_rad=0.0),
                              shape=(576, 576), pixel_um=px, wavelength_um=SETUP.wavelength_um)
    f0 = 1 / spec.period_um
    got = _pair_product(refl, px, (f0, f0)) / _pair_product(refl, px, (f0, 0.0))
    want = (dot_spectrum(spec, SETUP.wavelength_um, np.array(f0), np.array(f0))
            / dot_spectrum(spec, SETUP.wavelength_um, np.array(f0), np.array(0.0))) ** 2
    assert abs(got / complex(want) - 1) < 0.02
    assert abs(np.angle(complex(want))) > 0.05   # the rim makes it complex (the test can fail)
    got = _pair_product(refl, px, (2 * f0, f0)) / _pair_product(refl, px, (f0, 0.0))
    want = (dot_spectrum(spec, SETUP.wavelength_um, np.array(2 * f0), np.array(f0))
            / dot_spectrum(spec, SETUP.wavelength_um, np.array(f0), np.array(0.0))) ** 2
    assert abs(got / complex(want) - 1) < 0.05


@pytest.mark.parametrize("use_model", [True, False])
def test_talbot_and_classical_z_with_the_real_dots_need_the_dot_model(use_model):
    """With the real dots' look (dots effect: a core and a rim of different phase) both Z
    methods land on the label when the set-up holds the dot model, and are microns off when the
    measurement assumes uniform dots: the mechanism of the real frame's disagreement."""
    from holopose.focus.search import autofocus
    from holopose.pattern.lobes import LobeMeter
    sim = with_effects(SETUP.replace(shape=(512, 512)), "dots")
    meas = sim if use_model else sim.replace(pattern=SETUP.pattern)
    pose = hp.Pose(x_um=15_000.0, y_um=22_000.0, z_um=-35.0, alpha_rad=0.7)
    holo = hp.simulate_hologram(sim, pose, seed=3)
    lob = LobeMeter(meas).measure(holo)
    assert lob.found, lob.reason
    cla = autofocus(holo, meas, z_range_um=(-45.0, -25.0))
    if use_model:
        assert abs(lob.z_um - pose.z_um) < 0.25
        assert abs(cla.z_um - pose.z_um) < 0.5
    else:
        assert abs(lob.z_um - pose.z_um) > 2.0
        assert abs(cla.z_um - pose.z_um) > 3.0


def test_calibrate_says_when_the_dots_are_not_the_dot_model():
    """Relief dots with a rim, calibrated with the uniform-dot model and no dot fit: the
    Talbot and classical Z part and the diagonal / axial lobe ratio is not the model's; both
    are reported, and Z carries the assumed model's uncertainty."""
    from holopose.pose.calibrate import DOT_PRIOR_SIGMA_UM
    sim = with_effects(SETUP.replace(shape=(640, 640)), "dots")
    holo = hp.simulate_hologram(sim, hp.Pose(x_um=12_000.0, y_um=15_000.0, z_um=40.0,
                                             alpha_rad=0.4), seed=2)
    assumed, rep = calibrate_setup(holo, period_um=9.0, code_bits=12,
                                   base=sim.replace(pattern=SETUP.pattern), fit_dots=False)
    f = rep.frames[0]
    assert abs(f.z_classical_um - f.z_um) > 1.0
    assert abs(f.lobe_ratio / f.lobe_ratio_model - 1) > 0.15
    assert sum("dots are not" in w for w in rep.warnings) == 2
    assert any("assumed" in w for w in rep.warnings)
    assert assumed.pattern.focus_sigma_um == DOT_PRIOR_SIGMA_UM
    _, good = calibrate_setup(holo, period_um=9.0, code_bits=12, base=sim, fit_dots=False)
    assert not any("dots are not" in w for w in good.warnings)
    assert abs(good.frames[0].z_um - 40.0) < 0.25 and abs(good.frames[0].z_classical_um - 40.0) < 0.5


def test_calibrate_fits_the_dots_and_both_z_methods_land_on_the_label():
    """The same frame, the same wrong dot model to start from, with the dot fit (the
    default): the fitted dots pass the lobe-ratio check, the Talbot and classical Z are
    within 0.3 um of the label and of each other, and the set-up states how well its dot
    model defines Z."""
    from holopose.pattern.dotfit import FOCUS_SIGMA_FLOOR_UM
    sim = with_effects(SETUP.replace(shape=(640, 640)), "dots")
    holo = hp.simulate_hologram(sim, hp.Pose(x_um=12_000.0, y_um=15_000.0, z_um=40.0,
                                             alpha_rad=0.4), seed=2)
    setup, rep = calibrate_setup(holo, period_um=9.0, code_bits=12,
                                 base=sim.replace(pattern=SETUP.pattern))
    assert rep.dots["fitted"] and rep.dots["chi2_dof"] < 5
    f = rep.frames[0]
    assert abs(f.lobe_ratio / f.lobe_ratio_model - 1) < 0.05
    assert abs(f.z_um - 40.0) < 0.3 and abs(f.z_classical_um - 40.0) < 0.3
    assert abs(f.z_um - f.z_classical_um) < 0.3
    assert not any("dots are not" in w or "assumed" in w for w in rep.warnings)
    assert setup.pattern.focus_sigma_um >= FOCUS_SIGMA_FLOOR_UM
    assert abs(setup.pattern.dot_size_um - sim.pattern.dot_size_um) < 0.3
    pose = hp.measure_pose(holo, setup)
    assert abs(pose.z_um - 40.0) <= 2 * pose.sigma_z_um


def test_twin_of_a_frame_finds_its_pose_and_the_dots_it_does_not_model(tmp_path):
    """The twin is simulated at the measured pose (tilt included); a frame of the set-up's own
    dots has lobe ratios of 1, one with the real dots' look does not (the diagonals, the code
    lobes), which is what the comparison is for. The command writes its figure and JSON."""
    from holopose.twin import compare_with_twin
    s = SETUP.replace(shape=(640, 640))
    pose = hp.Pose(x_um=20_000.0, y_um=21_000.0, z_um=30.0, alpha_rad=0.5, beta_rad=0.002,
                   gamma_rad=-0.001)
    same = compare_with_twin(hp.simulate_hologram(s, pose, seed=4), s)
    assert abs(same.pose.beta_rad - 0.002) < 5e-5 and abs(same.pose.gamma_rad + 0.001) < 5e-5
    assert abs(same.pose.z_um - 30.0) < 0.25
    assert np.all(np.abs(same.lobe_ratio - 1) < 0.03)
    assert abs(same.levels["real"]["std"] / same.levels["twin"]["std"] - 1) < 0.02
    real = hp.simulate_hologram(with_effects(s, "dots"), pose, seed=4)
    other = compare_with_twin(real, s)
    diag = other.lobe_orders.index((1.0, 1.0))
    assert abs(other.lobe_ratio[diag] - 1) > 0.08
    import tifffile
    f = tmp_path / "real.tif"
    tifffile.imwrite(f, real)
    res = CliRunner().invoke(cli, ["twin", str(f), "--out", str(tmp_path / "twin.png"), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert (tmp_path / "twin.png").exists() and len(rec["lobes"]) == len(other.lobe_orders)


def test_tracker_follows_a_stream_with_every_real_frame_effect():
    """Dots with rims, envelope, dust, aberrations, curvature and the real tilt, known to the
    set-up as after a calibration: the tracker decodes every frame, as the plain path does,
    with Z on the label within 0.5 um and X, Y within 20 nm."""
    from holopose.demo import lissajous_poses
    from holopose.track import Tracker
    s = with_effects(SETUP.replace(shape=(768, 768)), "all")
    poses = [dataclasses.replace(p, beta_rad=0.0022, gamma_rad=-0.001)
             for p in lissajous_poses(200)[:6]]
    tracker = Tracker(s, reread_every=3)
    out = [tracker.update(hp.simulate_hologram(s, p, seed=k)) for k, p in enumerate(poses)]
    assert all(r.decoded for r in out), [r.reason for r in out]
    assert {r.mode for r in out} >= {"track"}
    assert max(abs(r.z_um - p.z_um) for r, p in zip(out, poses)) < 0.5
    assert max(math.hypot(r.x_um - p.x_um, r.y_um - p.y_um) for r, p in zip(out, poses)) < 0.02


def test_dot_model_corrections_vanish_for_uniform_dots():
    """The default target's dots have one contrast: the Talbot pair phases are exactly zero and
    the classical path's field is left as it is; the real dots' are not."""
    from holopose.focus.dots import dot_phase_varies, flatten_dot_phase
    from holopose.pattern.lobes import LobeMeter
    s = SETUP.replace(shape=(512, 512))
    assert all(abs(v) < 1e-12 for v in LobeMeter(s).dot_pair_phase.values())
    field = hp.demodulate(hp.simulate_hologram(s, hp.Pose(x_um=9_000.0, y_um=9_000.0)), s)
    assert flatten_dot_phase(field, s) is field and not dot_phase_varies(s.pattern, 0.675)
    real = with_effects(s, "dots")
    assert dot_phase_varies(real.pattern, real.wavelength_um)
    assert max(abs(v) for v in LobeMeter(real).dot_pair_phase.values()) > 0.1
    flat = flatten_dot_phase(field, real)
    assert flat.shape == field.shape and flat is not field


def test_measure_pose_checks_talbot_against_classical_and_says_which_it_keeps(tmp_path):
    """check_z: with the set-up's own dot model the two Z agree (no note); with relief dots
    measured as uniform ones they part by microns and the result says the Talbot Z is kept."""
    sim = with_effects(SETUP.replace(shape=(768, 768)), "dots")
    holo = hp.simulate_hologram(sim, hp.Pose(x_um=31_000.0, y_um=17_000.0, z_um=-20.0,
                                             alpha_rad=1.2), seed=6)
    good = hp.measure_pose(holo, sim, check_z=True)
    assert good.decoded and good.z_note == ""
    assert abs(good.z_check_um + 20.0) < 0.5 and abs(good.z_um + 20.0) < 0.25
    wrong = hp.measure_pose(holo, sim.replace(pattern=SETUP.pattern), check_z=True)
    assert abs(wrong.z_check_um - wrong.z_um) > 1.0 and "Talbot Z is kept" in wrong.z_note
    assert math.isnan(hp.measure_pose(holo, sim).z_check_um)     # off by default
    import tifffile
    f = tmp_path / "h.tif"
    tifffile.imwrite(f, holo)
    res = CliRunner().invoke(cli, ["pose", str(f), "--check-z"])
    assert res.exit_code == 0 and "classical Z near it" in res.output and "note:" in res.output


def test_overlapping_windows_agree_with_the_calibrated_pixel():
    """An instrument that is not the default (carrier, pixel 0.6150 um, curvature -6e-5 /um):
    calibrated from the full frame, two overlapping 768 px windows of it measure absolute
    positions that differ by their offset (in calibrated pixels) within 20 nm, and one Z."""
    true = _other_instrument().replace(shape=(1024, 1024))
    pose = hp.Pose(x_um=47_321.0, y_um=52_789.0, z_um=36.0, alpha_rad=2.4, beta_rad=0.0008,
                   gamma_rad=-0.0011)
    frame = hp.simulate_hologram(true, pose, seed=21)
    setup, rep = calibrate_setup(frame, period_um=9.0, code_bits=12)
    assert rep.decoded
    dr, dc = 200, 120
    a = hp.measure_pose(frame[:768, :768], setup, origin_px=(0, 0))
    b = hp.measure_pose(frame[dr:dr + 768, dc:dc + 768], setup, origin_px=(dr, dc))
    assert a.decoded and b.decoded, (a.reason, b.reason)
    ca, sa = math.cos(a.alpha_rad), math.sin(a.alpha_rad)
    xc, yc = dc * setup.pixel_um, dr * setup.pixel_um
    assert abs((b.x_um - a.x_um) - (ca * xc + sa * yc)) < 0.02
    assert abs((b.y_um - a.y_um) - (-sa * xc + ca * yc)) < 0.02
    assert abs(b.z_um - a.z_um) < 0.3


def test_calibrate_measures_the_astigmatism_from_the_lattice_lobes():
    """Astigmatism (0.6 rad at 30 deg) has opposite signs on the lattice's two axes, so the pair
    sums of one frame give it; calibrate puts it into the set-up. A frame without it gets none.
    (Spherical aberration is not separable from defocus at these orders: not fitted.)"""
    from holopose.optics.setup import Aberrations
    sim = SETUP.replace(shape=(768, 768), aberrations=Aberrations(
        astigmatism_rad=0.6, astigmatism_angle_rad=0.5236))
    pose = hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=40.0, alpha_rad=0.3)
    setup, rep = calibrate_setup(hp.simulate_hologram(sim, pose, seed=0), period_um=9.0,
                                 code_bits=12, base=SETUP)
    assert rep.astigmatism["fitted"]
    assert setup.aberrations.astigmatism_rad == pytest.approx(0.6, abs=0.02)
    assert setup.aberrations.astigmatism_angle_rad == pytest.approx(0.5236, abs=0.02)
    assert abs(rep.frames[0].z_um - 40.0) < 0.25 and rep.decoded
    _, clean = calibrate_setup(hp.simulate_hologram(SETUP.replace(shape=(768, 768)), pose, seed=0),
                               period_um=9.0, code_bits=12, base=SETUP)
    assert not clean.astigmatism["fitted"]


def test_calibrate_fits_the_spherical_aberration_that_makes_the_z_methods_agree():
    """1 rad of spherical aberration, unknown to the base set-up, moves the Talbot and classical
    Z apart (the lobes see rho <= 0.9, the criterion the whole pupil). With the dot fit, the
    lobes find it (a phase rho^4 the dots' magnitudes do not follow); without the dot fit, the
    Z methods' agreement does. Either way the Talbot Z lands near the label, within its
    sigma; without any spherical fit it does not."""
    from holopose.optics.setup import Aberrations
    sim = SETUP.replace(shape=(768, 768), aberrations=Aberrations(spherical_rad=1.0))
    holo = hp.simulate_hologram(sim, hp.Pose(x_um=20_000.0, y_um=30_000.0, z_um=30.0,
                                             alpha_rad=0.3), seed=0)
    setup, rep = calibrate_setup(holo, period_um=9.0, code_bits=12, base=SETUP)
    assert rep.spherical["fitted"] and rep.spherical["source"] == "lobes"
    assert setup.aberrations.spherical_rad == pytest.approx(1.0, abs=0.3)
    f = rep.frames[0]
    # uniform 4.5 um dots show no (2, 0) and (2, 1) lobes: the spherical trades with Z more
    # than on the real dots, and the fitted model says so in its focus sigma
    assert abs(f.z_um - 30.0) < 0.75 and abs(f.z_um - 30.0) <= 2 * f.sigma_z_um
    assert abs(f.z_classical_um - f.z_um) < 0.3
    _, agree = calibrate_setup(holo, period_um=9.0, code_bits=12, base=SETUP, fit_dots=False)
    assert agree.spherical["fitted"] and abs(agree.spherical["gap_before_um"]) > 0.6
    # the Talbot Z of these uniform dots is 0.12 um low even at the true aberration, and the
    # classical criterion's own offset (0.04-0.09 um here) moves the agreement: 0.28 um off
    # with the unclipped refinement, 0.34 um with the clipped one
    assert abs(agree.frames[0].z_um - 30.0) < 0.4
    _, plain = calibrate_setup(holo, period_um=9.0, code_bits=12, base=SETUP,
                               fit_spherical=False, fit_dots=False)
    assert abs(plain.frames[0].z_um - 30.0) > 1.0 and not plain.spherical.get("fitted")


@pytest.mark.parametrize("effects", ["curvature", "dots", "envelope", "dust", "aberrations",
                                     "tilt", "all"])
def test_the_z_methods_agree_under_each_real_frame_effect(effects):
    """Each effect alone (and all together), known to the set-up as after a calibration: the
    Talbot Z and the classical Z are each within 0.5 um of the label, and decoding works."""
    from holopose.focus.search import autofocus
    base = SETUP.replace(shape=(768, 768))
    flat = base.replace(curvature_per_um=0.0)
    s = {"curvature": base, "tilt": flat, "all": with_effects(base, "all")}.get(
        effects) or with_effects(flat, effects)
    tilt = 0.0022 if effects in ("tilt", "all") else 0.0
    pose = hp.Pose(x_um=33_000.0, y_um=27_000.0, z_um=-47.0, alpha_rad=2.0, beta_rad=tilt,
                   gamma_rad=-0.5 * tilt)
    holo = hp.simulate_hologram(s, pose, seed=8)
    res = hp.measure_pose(holo, s)
    assert res.decoded, res.reason
    assert abs(res.z_um - pose.z_um) < 0.5
    assert abs(autofocus(holo, s, z_range_um=(-57.0, -37.0)).z_um - pose.z_um) < 0.5
