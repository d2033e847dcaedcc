"""Learned XY: label meaning, the site-frame thumbnail, the net's geometry, training, files."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from holopose.models.xynet import (STRIDE, DotUNet, XYModel, XYTrainConfig, dot_map_target,
                                   load_xy_model, normalise_holograms, save_xy_model,
                                   site_thumbnail, train_xy)
from holopose.optics.setup import SetUp
from holopose.pattern import Pose, decode_pattern
from holopose.pattern.code import dot_present
from holopose.pattern.frame import camera_to_pattern
from holopose.simulate.views import truth_for_window


@pytest.fixture(scope="module")
def setup() -> SetUp:
    return SetUp.default()


@pytest.mark.parametrize("alpha", [0.3, -2.4])
def test_label_map_decodes_to_its_window_pose(setup, alpha):
    """The label of a window, decoded as an image at 3 px cells and moved from the map's centre
    cell to the window's centre pixel, is the window's own pose: the label means what it says."""
    pose = Pose(x_um=31000.7, y_um=52000.2, alpha_rad=alpha)
    window = (64, 192, 768, 768)
    truth = truth_for_window(setup, pose, window)
    label = dot_map_target(setup, truth, (768, 768))
    assert label.shape == (256, 256) and label.min() >= 0 and label.max() <= 1
    res = decode_pattern(label, period_um=9.0, code_bits=12, pixel_um=STRIDE * setup.pixel_um,
                         max_saturated=None)
    assert res.decoded, res.reason
    map_pose = Pose(x_um=res.x_um, y_um=res.y_um, alpha_rad=res.alpha_rad)
    x, y = camera_to_pattern(map_pose, -setup.pixel_um, -setup.pixel_um)
    assert abs(x - truth.x_um) < 0.005 and abs(y - truth.y_um) < 0.005
    assert abs(math.remainder(res.alpha_rad - alpha, 2 * math.pi)) < 2e-5


def test_site_thumbnail_is_the_dot_grid(setup):
    pose = Pose(x_um=20000.0 + 2.0, y_um=40000.0 - 1.5, alpha_rad=0.9)
    label = dot_map_target(setup, pose.replace(), (768, 768))
    # The map's centre cell is one pixel off the window centre: give the pose of that cell.
    x, y = camera_to_pattern(pose, setup.pixel_um, setup.pixel_um)
    thumb, (i0, j0) = site_thumbnail(label, pose.replace(x_um=float(x), y_um=float(y)),
                                     period_um=9.0, map_pixel_um=STRIDE * setup.pixel_um)
    assert thumb.shape == (64, 64)
    seen = ~np.isnan(thumb)
    # The 26-period inscribed disc is always inside; corners of the 64 x 64 sites are not.
    assert 0.5 < seen.mean() < 1.0
    jj, ii = np.meshgrid(np.arange(j0, j0 + 64), np.arange(i0, i0 + 64), indexing="ij")
    truth = dot_present(ii, jj, 12).astype(bool)
    assert ((thumb > 0.5) == truth)[seen].mean() > 0.99


def test_net_geometry_and_bad_input():
    net = DotUNet(8).eval()
    with torch.no_grad():
        out = net(normalise_holograms(np.full((2, 192, 240), 100, np.uint8)))
    assert out.shape == (2, 1, 64, 80)
    with pytest.raises(ValueError, match="multiples of 24"):
        normalise_holograms(np.ones((200, 200)))
    with pytest.raises(ValueError, match="NaN"):
        normalise_holograms(np.full((192, 192), np.nan))
    with pytest.raises(ValueError, match="real"):
        normalise_holograms(np.ones((192, 192), np.complex64))
    with pytest.raises(ValueError, match="non-positive mean"):
        normalise_holograms(np.zeros((192, 192)))


def test_train_resume_save_load(tmp_path, setup):
    cfg = XYTrainConfig(out=str(tmp_path / "run"), holograms=3, size=384, crop=192, batch=2,
                        steps=4, log_every=2, val_holograms=2, width=4)
    weights = train_xy(cfg, setup, progress=False)
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert log[0].startswith("step") and len(log) == 3
    model = load_xy_model(weights)
    meta = json.loads(weights.with_suffix(".json").read_text())
    assert meta["training"]["steps"] == 4 and meta["pixel_um"] == setup.pixel_um
    holo = np.random.default_rng(0).integers(50, 200, (384, 384)).astype(np.uint8)
    p = model.predict_map(holo)
    assert p.shape == (128, 128) and np.all((p >= 0) & (p <= 1))
    # More steps resume from the checkpoint instead of starting again.
    cfg.steps = 6
    train_xy(cfg, setup, progress=False)
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in log[1:]] == ["2", "4", "6"]
    cfg.width = 8
    with pytest.raises(ValueError, match="width-4 run"):
        train_xy(cfg, setup, progress=False)
    # Both spellings of the path load the same (extended) model; a noise frame gives no pose.
    extended = load_xy_model(tmp_path / "run" / "model").predict_map(holo)
    assert np.abs(extended - p).max() > 1e-5
    again = load_xy_model(tmp_path / "run" / "model.safetensors")
    np.testing.assert_allclose(again.predict_map(holo), extended, atol=1e-6)
    assert not again.decode(holo).decoded


def test_load_refuses_other_files(tmp_path):
    from holopose.models.store import shipped_models
    with pytest.raises(FileNotFoundError):
        load_xy_model(tmp_path / "nothing")
    with pytest.raises(ValueError, match="not describe a holopose XY model"):
        load_xy_model(shipped_models()["tinygedanken-1"])
    save_xy_model(XYModel(DotUNet(4), {"pixel_um": 0.61}), tmp_path / "m")
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["width"] = 8
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not hold DotUNet"):
        load_xy_model(tmp_path / "m")
    (tmp_path / "m.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="not a readable safetensors"):
        load_xy_model(tmp_path / "m")


def _three_views_right_or_refused(model, setup):
    """Three raw 768 x 768 windows (camera noise, Z and tilts within the training range, alpha
    anywhere) of ``setup``, decoded with ``setup`` given: at least two decoded, all right.
    Returns the last window and its result."""
    from holopose.simulate.hologram import simulate_hologram
    window = (128, 128, 768, 768)
    decoded = 0
    for k, (z, alpha) in enumerate([(-35.0, 2.2), (12.0, -0.6), (50.0, 1.1)]):
        pose = Pose(x_um=30_000.0 + 7_000 * k, y_um=80_000.0 - 9_000 * k, z_um=z,
                    alpha_rad=alpha, beta_rad=0.001, gamma_rad=-0.002)
        holo = simulate_hologram(setup, pose, seed=100 + k)[128:896, 128:896]
        truth = truth_for_window(setup, pose, window)
        res = model.decode(holo, setup)
        if res.decoded:
            decoded += 1
            assert abs(res.x_um - truth.x_um) < 0.5 and abs(res.y_um - truth.y_um) < 0.5
            assert abs(math.remainder(res.alpha_rad - alpha, 2 * math.pi)) < 1e-3
            assert res.details["thumbnail"].shape == (64, 64)
    assert decoded >= 2
    return holo, res


def test_shipped_xynet_reads_raw_holograms(tmp_path, setup):
    """The shipped model, on raw 768 x 768 windows of simulated holograms (camera noise, Z and
    tilts within its training range, alpha anywhere): right or refused, never wrong; and the
    command line gives the same result."""
    from click.testing import CliRunner

    from holopose.cli.main import cli
    from holopose.io import write_image
    model = load_xy_model("xynet-1")
    assert model.z_range_um == (-70.0, 70.0)
    # xynet-1 learned from holopose 0.1's set-up (carrier axes swapped): on today's default
    # it reads wrong positions (0.55 um off in one view), so it is tested on its own set-up
    setup = SetUp.legacy_v01()
    holo, res = _three_views_right_or_refused(model, setup)
    write_image(tmp_path / "h.tif", holo)
    out = CliRunner().invoke(cli, ["decode", str(tmp_path / "h.tif"), "--learned", "xynet-1",
                                   "--json"])
    assert out.exit_code == 0, out.output
    rec = json.loads(out.output.strip().splitlines()[-1])
    assert rec["decoded"] == res.decoded and rec["model"] == "xynet-1"
    if res.decoded:
        assert abs(rec["x_um"] - res.x_um) < 1e-6
    bad = CliRunner().invoke(cli, ["decode", str(tmp_path / "h.tif"), "--learned", "xynet-1",
                                   "--z-um", "10"])
    assert bad.exit_code == 1 and "drop --z-um" in bad.output


def test_xynet_says_when_the_frame_set_up_is_not_its_training_set_up():
    """xynet-1 learned from holopose 0.1's set-up: given today's default it warns and names the
    carrier; given its own, it does not."""
    import warnings as _w

    from holopose.optics.setup import SetUpMismatchWarning
    from holopose.simulate.hologram import simulate_hologram
    model = load_xy_model("xynet-1")
    own = SetUp.legacy_v01()
    holo = simulate_hologram(own, Pose(x_um=30_000.0, y_um=80_000.0, z_um=10.0),
                             seed=1)[128:896, 128:896]
    with pytest.warns(SetUpMismatchWarning, match="carrier_cpp"):
        res = model.decode(holo, SetUp.default())
    assert any(d.startswith("carrier_cpp") for d in res.details["setup_mismatch"])
    with _w.catch_warnings():
        _w.simplefilter("error", SetUpMismatchWarning)
        assert model.decode(holo, own).details["setup_mismatch"] == ()


def test_shipped_xynet2_reads_todays_default_set_up():
    """xynet-2, trained on today's default (the reference instrument's carrier, pixel and
    curvature): right or refused, never wrong, on raw 768 x 768 windows; no set-up warning."""
    import warnings as _w

    from holopose.optics.setup import SetUpMismatchWarning
    with _w.catch_warnings():
        _w.simplefilter("error", SetUpMismatchWarning)
        _three_views_right_or_refused(load_xy_model("xynet-2"), SetUp.default())
