"""XY/alpha decoding: lattice phase identities, absolute decoding at known poses over the whole
pattern and the full circle, polarity, the pose convention, and refusals (never a wrong pose)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.cli.main import cli
from holopose.io import write_image
from holopose.pattern import Pose, decode_pattern, measure_lattice
from holopose.simulate.views import (degrade, random_views, render_view, truth_for_window,
                                     view_at)

SETUP = hp.SetUp.default()
#: The stress test's views depend on the pixel: its regression cases were found with 0.1's.
LEGACY = hp.SetUp.legacy_v01()
P = SETUP.pattern.period_um
N = SETUP.pattern.code_bits
L = SETUP.pattern.sites_per_axis


def wrap(a):
    return math.remainder(a, 2 * math.pi)


@pytest.fixture(scope="module")
def frame():
    """One rendered 1024 x 1024 in-focus field at a pose with alpha in the third quadrant."""
    pose = Pose(x_um=71_234.567, y_um=12_345.678, alpha_rad=-2.2)
    from holopose.simulate.hologram import infocus_field
    return pose, infocus_field(SETUP, pose).numpy()


def test_lattice_phase_of_a_pure_grating_is_exact():
    h = w = 512
    v, u = np.mgrid[0:h, 0:w]
    du, dv = u - w // 2, v - h // 2
    for alpha, x0, y0, period in [(0.3, 1.1, 7.2, 13.0), (-2.5, 4.0, 0.5, 9.7), (1.9, 8, 2, 17)]:
        xp = math.cos(alpha) * du + math.sin(alpha) * dv + x0
        yp = -math.sin(alpha) * du + math.cos(alpha) * dv + y0
        img = np.cos(2 * np.pi * xp / period) + np.cos(2 * np.pi * yp / period)
        lat = measure_lattice(torch.from_numpy(img.astype(np.float32)))
        assert lat.found
        assert lat.period_px == pytest.approx(period, rel=3e-5)
        # Each lobe is +-x or +-y: its phase at the centre is +-2 pi x0 / P or +-2 pi y0 / P.
        truth = {wrap(s * 2 * math.pi * c / period) for s in (1, -1) for c in (x0, y0)}
        for ph, g in zip(lat.phase, lat.g):
            assert min(abs(wrap(ph - t)) for t in truth) < 1e-4   # 0.14 nm at P = 9 um
            ang = math.atan2(g[1], g[0]) - alpha
            # Limited by the Hann window's side lobes with only 30 periods across.
            assert abs(math.remainder(ang, math.pi / 2)) < 3e-5
        g1, g2 = lat.g
        assert g1[0] * g2[1] - g1[1] * g2[0] > 0            # right-handed pair


@pytest.mark.parametrize("window", [(0, 0, 1024, 1024), (100, 250, 640, 640),
                                    (384, 0, 640, 768)])
def test_decodes_windows_of_a_frame_to_their_own_centre(frame, window):
    pose, u = frame
    r0, c0, h, w = window
    truth = truth_for_window(SETUP, pose, window)
    crop = u[r0:r0 + h, c0:c0 + w]
    for data in (crop, np.abs(crop) ** 2):        # complex field; intensity (dark dots)
        res = decode_pattern(data, period_um=P, code_bits=N)
        assert res.decoded, res.reason
        assert abs(res.x_um - truth.x_um) < 0.015 and abs(res.y_um - truth.y_um) < 0.015
        assert abs(wrap(res.alpha_rad - pose.alpha_rad)) < 3e-5
        assert res.pixel_um == pytest.approx(SETUP.pixel_um, rel=2e-5)
        assert res.index == (round(truth.x_um / P), round(truth.y_um / P))


def test_overlapping_views_differ_by_their_pixel_offset(frame):
    """A ground-truth-free check: two windows of one frame decode to absolute positions whose
    difference is their pixel offset rotated into the pattern frame."""
    _, u = frame
    a = decode_pattern(np.abs(u[0:768, 0:768]) ** 2, period_um=P, code_bits=N)
    b = decode_pattern(np.abs(u[200:968, 256:1024]) ** 2, period_um=P, code_bits=N)
    assert a.decoded and b.decoded
    du, dv = 256 * a.pixel_um, 200 * a.pixel_um
    ca, sa = math.cos(a.alpha_rad), math.sin(a.alpha_rad)
    assert b.x_um - a.x_um == pytest.approx(ca * du + sa * dv, abs=0.02)
    assert b.y_um - a.y_um == pytest.approx(-sa * du + ca * dv, abs=0.02)


def test_polarity_and_scale_do_not_matter(frame):
    pose, u = frame
    img = np.abs(u[:768, :768]) ** 2
    ref = decode_pattern(img, period_um=P, code_bits=N)
    for variant in (-img, 3.0 * img + 40.0, (200 - 100 * img).astype(np.float32)):
        res = decode_pattern(variant, period_um=P, code_bits=N)
        assert res.decoded and abs(res.x_um - ref.x_um) < 1e-3 and abs(res.y_um - ref.y_um) < 1e-3


@pytest.mark.parametrize("alpha", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.8, -2.9])
def test_alpha_over_the_full_circle(alpha):
    pose = Pose(x_um=30_000.0, y_um=90_000.0, alpha_rad=alpha)
    view = render_view(SETUP, pose, 640, rng=np.random.default_rng(1))
    res = decode_pattern(view.data, period_um=P, code_bits=N)
    assert res.decoded, res.reason
    assert abs(wrap(res.alpha_rad - alpha)) < 1e-4
    assert abs(res.x_um - view.truth.x_um) < 0.02 and abs(res.y_um - view.truth.y_um) < 0.02


def test_vernier_convention_round_trip(frame):
    _, u = frame
    res = decode_pattern(u, period_um=P, code_bits=N)
    vx, vy, va = res.to_vernier()
    assert (vx, vy) == (-res.x_um, -res.y_um) and vx < 0 and vy < 0
    assert hp.PatternPose.from_vernier(vx, vy, va) == (res.x_um, res.y_um, res.alpha_rad)
    assert Pose(x_um=res.x_um, y_um=res.y_um, alpha_rad=res.alpha_rad).to_vernier() == \
        res.to_vernier()


# ------------------------------------------------------------------------ knowing it doesn't
def test_refusals_say_why(frame):
    pose, u = frame
    rng = np.random.default_rng(3)
    blank = rng.poisson(np.full((768, 768), 300.0)).astype(np.float32)
    cases = {
        "blank frame": (blank, {}, "no periodic pattern"),
        "view too small": (np.abs(u[:384, :384]) ** 2, {}, "3(N+1)"),
        "wrong period": (np.abs(u) ** 2, {"period_um": 7.0, "pixel_um": SETUP.pixel_um},
                         "wrong period_um"),
    }
    for name, (data, kw, msg) in cases.items():
        args = {"period_um": P, "code_bits": N, **kw}
        res = decode_pattern(data, **args)
        assert not res.decoded, name
        assert msg in res.reason, (name, res.reason)
        assert math.isnan(res.x_um) and math.isnan(res.y_um) and res.index is None


def test_wrong_code_depth_is_refused(frame):
    _, u = frame
    for bits in (8, 10, 11):
        res = decode_pattern(np.abs(u) ** 2, period_um=P, code_bits=bits)
        assert not res.decoded, bits


def test_saturated_frame_is_refused(frame):
    _, u = frame
    img = np.clip(np.abs(u) ** 2 * 400, 0, 255).astype(np.uint8)
    img[:, :300] = 255
    res = decode_pattern(img, period_um=P, code_bits=N)
    assert not res.decoded and "saturated" in res.reason


def test_uncertainty_is_reported_and_honest(frame):
    pose, u = frame
    rng = np.random.default_rng(8)
    img = rng.poisson(np.abs(u) ** 2 * 400).astype(np.float32)
    res = decode_pattern(img, period_um=P, code_bits=N)
    assert res.decoded
    assert all(0 < s < 0.005 for s in res.sigma_um) and 0 < res.sigma_alpha_rad < 5e-5
    assert abs(res.x_um - pose.x_um) < 6 * res.sigma_um[0]
    assert abs(res.y_um - pose.y_um) < 6 * res.sigma_um[1]


def test_a_mostly_hidden_pattern_is_refused_or_right(frame):
    """Only a thin frame of pattern left around an 80 % occluder: the fine part is then
    poorly determined, and the decoder must say so rather than report it."""
    pose, u = frame
    img = (np.abs(u) ** 2).astype(np.float32)
    img[100:920, 100:920] = img.mean()
    res = decode_pattern(img, period_um=P, code_bits=N)
    if res.decoded:
        assert abs(res.x_um - pose.x_um) < 0.05 and abs(res.y_um - pose.y_um) < 0.05
    else:
        assert res.reason


def test_noise_under_an_occluder_is_not_read_as_bits():
    """A band occluder (filled with photon noise) leaving two strips of pattern: before the
    visibility-run rule, noise rows passing the visibility test read as confident bits and this
    view (seed 3, view 927 of the stress test) came back decoded 56 mm off."""
    view = view_at(LEGACY, 3, 927)   # found with the 0.1 set-up's pixel
    assert view.kind == "occluded"
    res = decode_pattern(view.data, period_um=P, code_bits=N)
    if res.decoded:
        assert abs(res.x_um - view.truth.x_um) < 0.05 and abs(res.y_um - view.truth.y_um) < 0.05
    bits = np.array(res.details["axes"][0]["bits"])
    assert np.count_nonzero(bits[6:17]) == 0   # the coding lines under the band stay unknown


def test_one_misread_bit_in_a_noisy_view_is_not_trusted():
    """Seed 4, view 1814 of the stress test: 8 photons a pixel, one bit misread among scattered
    confident bits; the wrong position matched all of them (margin 0.97 bit). The bit model's
    probability of a wrong position refuses it; a clean view of the same size is still read."""
    view = view_at(LEGACY, 4, 1814)   # found with the 0.1 set-up's pixel
    assert view.kind == "noisy"
    res = decode_pattern(view.data, period_um=P, code_bits=N)
    assert not res.decoded and "not certain enough" in res.reason
    clean = render_view(LEGACY, view.truth, view.data.shape[0], rng=np.random.default_rng(0))
    assert clean.truth == view.truth
    ok = decode_pattern(clean.data, period_um=P, code_bits=N)
    assert ok.decoded and abs(ok.x_um - view.truth.x_um) < 0.02
    assert max(a["p_wrong"] for a in ok.details["axes"]) < 1e-6


def test_visible_runs():
    from holopose.pattern.decode import _in_runs
    flags = np.array([1, 1, 0, 1, 1, 1, 1, 1, 0, 0, 1, 1], dtype=bool)
    cand = np.array([1, 1, 1, 1, 1, 0, 1, 1, 1, 1, 1, 1], dtype=bool)   # row 5 is skipped
    assert _in_runs(flags, cand, 4).tolist() == [0, 0, 0, 1, 1, 0, 1, 1, 0, 0, 0, 0]
    assert _in_runs(flags, cand, 5).tolist() == [0] * 12


def test_views_rebuild_one_by_one():
    views = list(random_views(SETUP, 4, seed=77, sizes=(640,), small_sizes=(256,)))
    again = view_at(SETUP, 77, 3, sizes=(640,), small_sizes=(256,))
    assert np.array_equal(views[3].data, again.data) and views[3].truth == again.truth


def test_stress_sample_never_reports_a_wrong_position():
    """A small sample of the 2,000-view stress test (benchmarks/xy_stress.py): every kind of
    degradation, not one wrong position among the decoded views."""
    decoded = wrong = 0
    good_views = good_decoded = 0
    for view in random_views(SETUP, 42, seed=123):
        res = decode_pattern(view.data, period_um=P, code_bits=N)
        if view.kind == "blank":
            assert not res.decoded
        if res.decoded:
            decoded += 1
            ok = abs(res.x_um - view.truth.x_um) < P / 4 and abs(res.y_um - view.truth.y_um) < P / 4
            wrong += not ok
        if view.kind in ("clean", "field") and view.params["size"] >= 768:
            good_views += 1
            good_decoded += res.decoded
    assert wrong == 0
    assert decoded >= 15
    assert good_decoded == good_views


@pytest.mark.parametrize("bad, exc, msg", [
    (np.full((512, 512), np.nan, np.float32), ValueError, "NaN"),
    (np.zeros((4, 512, 512)), ValueError, "2-D"),
    (np.zeros((512, 512), bool), TypeError, "bool"),
    (np.array([["a"] * 300] * 300), TypeError, "dtype"),
    (np.full((512, 512), 7.0), ValueError, "constant"),
])
def test_bad_input_raises_clearly(bad, exc, msg):
    with pytest.raises(exc, match=msg):
        decode_pattern(bad, period_um=P, code_bits=N)


@pytest.mark.parametrize("kw, msg", [({"period_um": -9.0}, "period_um"),
                                      ({"code_bits": 13}, "code_bits"),
                                      ({"pixel_um": 0.0}, "pixel_um")])
def test_bad_parameters_raise(kw, msg):
    args = {"period_um": P, "code_bits": N, **kw}
    with pytest.raises(ValueError, match=msg):
        decode_pattern(np.ones((256, 256)), **args)


def test_degrade_kinds_are_checked():
    with pytest.raises(ValueError, match="kind"):
        degrade(SETUP, np.ones((64, 64), np.complex64), Pose(), "smudged",
                rng=np.random.default_rng(0))


# ------------------------------------------------------------------------------------- CLI
def test_cli_decode_hologram_and_image(tmp_path, frame):
    from click.testing import CliRunner
    runner = CliRunner()
    pose = Pose(x_um=55_000.0, y_um=61_000.0, z_um=42.0, alpha_rad=0.4, beta_rad=0.002)
    holo = hp.simulate_hologram(SETUP, pose, seed=4)
    path = write_image(tmp_path / "h.tif", holo)
    out = runner.invoke(cli, ["decode", str(path), "--z-um", "42", "--json"],
                        catch_exceptions=False)
    assert out.exit_code == 0, out.output
    rec = json.loads(out.output.strip().splitlines()[-1])
    assert rec["decoded"], rec["reason"]
    assert abs(rec["x_um"] - pose.x_um) < 0.02 and abs(rec["y_um"] - pose.y_um) < 0.02
    assert rec["time_ms"] > 0
    # The same through a reconstructed field file.
    npz = tmp_path / "f.npz"
    assert runner.invoke(cli, ["reconstruct", str(path), "--z-um", "42", "--out",
                               str(npz)]).exit_code == 0
    out = runner.invoke(cli, ["decode", str(npz), "--json"], catch_exceptions=False)
    rec2 = json.loads(out.output.strip().splitlines()[-1])
    assert rec2["decoded"] and abs(rec2["x_um"] - rec["x_um"]) < 0.5
    # A plain image is decoded as it is; a blank one says why.
    blank = write_image(tmp_path / "b.png", np.random.default_rng(0).integers(
        0, 255, (700, 700)).astype(np.uint8))
    out = runner.invoke(cli, ["decode", str(blank), "--period-um", "9", "--code-bits", "12"])
    assert out.exit_code == 0 and "not decoded" in out.output


REAL_140 = (Path(__file__).resolve().parents[2]
            / "shared/reference/real/megarena_8bits_140um.png")


def _tilted_view(pose, beta, gamma, size=768):
    """A camera image of the target tilted out of plane (``simulate.views.foreshorten`` of the
    in-focus field of a 1024 px frame about its centre): the centre pixel's pattern position
    is the pose's."""
    from holopose.simulate.hologram import infocus_field
    from holopose.simulate.views import foreshorten
    u = infocus_field(SETUP, pose).numpy()
    return np.abs(foreshorten(u, (512, 512), size, beta, gamma)) ** 2


@pytest.mark.parametrize("beta, gamma, alpha", [(0.15, 0.0, 0.6), (0.18, -0.05, 2.3),
                                                (0.0, 0.2, -1.0)])
def test_tilted_views_decode_when_allowed_and_are_refused_otherwise(beta, gamma, alpha):
    """A view foreshortened by a tilt (an affine lattice) is refused as not square by default
    and decoded with max_tilt_rad: the centre's absolute position right to 0.1 um."""
    pose = Pose(x_um=41_234.5, y_um=23_456.7, alpha_rad=alpha)
    img = _tilted_view(pose, beta, gamma)
    plain = decode_pattern(img, period_um=P, code_bits=N)
    assert not plain.decoded and "square lattice" in plain.reason
    res = decode_pattern(img, period_um=P, code_bits=N, max_tilt_rad=0.25)
    assert res.decoded, res.reason
    assert abs(res.x_um - pose.x_um) < 0.1 and abs(res.y_um - pose.y_um) < 0.1
    assert abs(wrap(res.alpha_rad - alpha)) < 0.05
    # the tilt from the lattice's distortion, up to the mirror (beta, gamma) -> (-beta, -gamma)
    tilt = res.details["tilt"]
    sign = 1.0 if beta > 0 or (beta == 0 and gamma > 0) else -1.0
    assert abs(tilt["beta_rad"] - sign * beta) < 0.01
    assert abs(tilt["gamma_rad"] - sign * gamma) < 0.01


def test_a_lattice_no_tilt_can_give_is_refused_even_when_tilts_are_allowed():
    pose = Pose(x_um=41_234.5, y_um=23_456.7, alpha_rad=0.3)
    res = decode_pattern(_tilted_view(pose, 0.6, 0.0), period_um=P, code_bits=N,
                         max_tilt_rad=0.25)
    assert not res.decoded and "a tilt of up to 0.25 rad" in res.reason


@pytest.mark.skipif(not REAL_140.exists(), reason="the shared real images are not beside the clone")
def test_the_real_140um_camera_image_decodes_as_the_vernier_library_reads_it():
    """The real 8-bit, 140 um megarena seen slightly out of plane (reference/real/README: GPL,
    read from shared/, never copied): the Vernier library reads X, Y = 55420.94, 56188.88 um,
    alpha -1.56755 rad. holopose, with tilts allowed, agrees within 1.5 um (0.011 period)."""
    from holopose.io import read_image
    img = read_image(REAL_140).astype(np.float32)
    assert not decode_pattern(img, period_um=140.0, code_bits=8).decoded
    res = decode_pattern(img, period_um=140.0, code_bits=8, max_tilt_rad=0.25)
    assert res.decoded, res.reason
    assert abs(res.x_um - 55420.94) < 1.5 and abs(res.y_um - 56188.88) < 1.5
    assert abs(wrap(res.alpha_rad + 1.56755)) < 0.02
    # the tilt from the lattice's distortion: the same magnitude as Vernier's 3-D option
    # (beta, gamma = -0.1780, +0.1248 rad in its own axis convention)
    assert abs(res.details["tilt"]["tilt_rad"] - math.hypot(0.1780, 0.1248)) < 0.01
