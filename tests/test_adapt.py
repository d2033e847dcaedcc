"""Refocused copies of a frame (the physics `holopose adapt` rests on) and the adaptation itself
on a tiny budget: end to end, its metadata, resuming, refusals, the command."""
import json
import warnings

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import holopose as hp
from holopose.cli.main import cli
from holopose.focus.adapt import AdaptConfig, adapt_model, remap_z_range
from holopose.focus.estimate import DEFAULT_Z_MODEL
from holopose.io import write_image
from holopose.models.store import load_model
from holopose.optics.refocus import HologramRefocus, refocus_hologram
from holopose.optics.setup import Aberrations

# 512 px: the Talbot Z needs at least 16 periods (313 um here, 35 periods).
SETUP = hp.SetUp.default().replace(shape=(512, 512))
POSE = dict(x_um=2000.0, y_um=2100.0, alpha_rad=0.03)


def _frame(setup: hp.SetUp, z: float, noise: bool = False, seed: int = 1) -> torch.Tensor:
    holo = hp.simulate_hologram(setup, hp.Pose(z_um=z, **POSE), seed=seed, noise=noise)
    return torch.as_tensor(np.asarray(holo), dtype=torch.float32)


def _talbot(holo, setup) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(hp.estimate_z(holo, setup, method="talbot"))


def test_a_copy_refocused_by_zero_is_the_frame():
    holo = _frame(SETUP, 20.0, noise=True)
    refocus = HologramRefocus(holo, SETUP)
    assert torch.equal(refocus(0.0), holo)
    # a vanishing dz changes the frame by a vanishing amount (only the side band's soft edge)
    assert float((refocus(1e-6) - holo).abs().max()) < 0.5


@pytest.mark.parametrize("dz", [30.0, -45.0])
def test_a_refocused_copy_is_the_frame_simulated_at_z_plus_dz(dz):
    z0 = 20.0
    copy = refocus_hologram(_frame(SETUP, z0), SETUP, dz)
    direct = _frame(SETUP, z0 + dz)
    m = HologramRefocus(direct, SETUP).margin_px(dz)
    inner = (slice(m, -m), slice(m, -m))
    diff = float((copy - direct)[inner].std())
    unmoved = float((_frame(SETUP, z0) - direct)[inner].std())
    # The same hologram to a few percent of what refocusing changes (what differs: the
    # envelope moves with the wave, and the border's missing light).
    assert diff < 0.12 * unmoved, (diff, unmoved)
    assert abs(_talbot(copy, SETUP) - (z0 + dz)) < 0.05
    assert abs(_talbot(copy, SETUP) - _talbot(direct, SETUP)) < 0.05


@pytest.mark.parametrize("dz", [40.0, -50.0])
def test_a_copys_own_intensity_term_changes_as_a_recorded_frames(dz):
    """The |O|^2 term (the spectrum near DC, outside the side bands) of a copy changes with dz
    as that of a frame recorded at Z + dz: its change is 0.85-1.1 times the recorded one and
    the rest of it small. Squaring the pixel-blurred band instead gave about half: a learned
    Z adapted on such copies read Z from that term's level and failed on recorded frames."""
    z0 = 20.0
    frame = _frame(SETUP, z0).double()
    copy = refocus_hologram(frame.float(), SETUP, dz).double()
    direct = _frame(SETUP, z0 + dz).double()
    h, w = SETUP.shape
    fy = torch.fft.fftfreq(h, dtype=torch.float64).reshape(-1, 1)
    fx = torch.fft.fftfreq(w, dtype=torch.float64).reshape(1, -1)
    cx, cy = SETUP.carrier_cpp
    r = SETUP.passband_radius_cpp
    band = torch.minimum(torch.hypot(fx - cx, fy - cy), torch.hypot(fx + cx, fy + cy))
    rho = torch.hypot(fx, fy)
    low = (rho < 2 * r) & (band > 1.1 * r) & (rho > 0.004)
    a = (torch.fft.fft2(copy) - torch.fft.fft2(frame))[low]
    b = (torch.fft.fft2(direct) - torch.fft.fft2(frame))[low]
    k = complex(torch.vdot(b, a) / torch.vdot(b, b))
    rest = float(torch.linalg.vector_norm(a - k * b) / torch.linalg.vector_norm(b))
    assert 0.85 < k.real < 1.1 and abs(k.imag) < 0.05, k
    assert rest < 0.35, rest


def test_the_reference_intensity_is_read_from_the_frame():
    """|R|^2 (times the envelope), which scales a copy's |O|^2 term, is the frame's smooth
    level less the object's own intensity before the pixels' blur: within 1 % of the
    simulator's. (Taking out the squared blurred band instead left it 4.9 % high.)"""
    from holopose.optics.offaxis import sideband_filter
    from holopose.optics.refocus import _REFERENCE_LOWPASS_CPP
    from holopose.simulate.hologram import illumination_envelope
    refocus = HologramRefocus(_frame(SETUP, 20.0, noise=True), SETUP)
    truth = SETUP.reference_dn * illumination_envelope(SETUP).double()
    low = sideband_filter(SETUP.shape, _REFERENCE_LOWPASS_CPP, edge=1.0).double()
    truth = torch.fft.ifft2(torch.fft.fft2(truth) * low).real
    inner = (slice(64, -64), slice(64, -64))
    rel = (refocus._ref / truth - 1)[inner]
    assert abs(float(rel.mean())) < 0.01 and float(rel.abs().max()) < 0.02, \
        (float(rel.mean()), float(rel.abs().max()))


def test_refocusing_keeps_the_instruments_aberrations_and_curvature():
    setup = SETUP.replace(aberrations=Aberrations(spherical_rad=1.0, astigmatism_rad=0.6,
                                                  astigmatism_angle_rad=0.5),
                          curvature_per_um=-6e-5)
    copies = refocus_hologram(_frame(setup, 10.0, noise=True), setup, [25.0, 60.0])
    assert copies.shape == (2, 512, 512)
    for copy, z in zip(copies, (35.0, 70.0)):
        assert abs(_talbot(copy, setup) - z) < 0.15


def test_refocus_refuses_what_it_was_not_padded_for():
    refocus = HologramRefocus(_frame(SETUP, 0.0), SETUP)
    with pytest.raises(ValueError, match="padded"):
        refocus(5000.0)
    with pytest.raises(ValueError):
        refocus(float("nan"))


def test_remapping_the_range_keeps_the_models_answers():
    model = load_model(DEFAULT_Z_MODEL)
    crops = _frame(SETUP, 40.0)[:256, :256].unfold(0, 128, 128).unfold(1, 128, 128)
    crops = crops.reshape(-1, 128, 128)
    before = model.predict_crops(crops, raw=True)
    remap_z_range(model, (20.0, 205.0))
    assert model.z_range_um == (20.0, 205.0)
    after = model.predict_crops(crops, raw=True)
    np.testing.assert_allclose(after, before, atol=2e-3)


TINY = AdaptConfig(copies=12, epochs=2, samples_per_epoch=16, batch_size=8, check_frames=3)


@pytest.fixture(autouse=True)
def _few_statistics_crops(monkeypatch):
    # the batch-norm statistics of a tiny run: 64 crops, not 2,048
    import holopose.models.train as train
    monkeypatch.setattr(train, "_FROZEN_STATS_CROPS", 64)


def test_adapt_end_to_end_on_a_tiny_budget(tmp_path):
    holo = _frame(SETUP, 60.0, noise=True)
    out = tmp_path / "adapted"
    res = adapt_model([holo], SETUP, out, TINY, frame_names=["stage-60.tif"], progress=False)
    assert abs(res.frames_z_um[0] - 60.0) < 0.3
    # the range: the base's width, centred on the frame's Talbot Z
    lo, hi = res.z_range_um
    assert hi - lo == pytest.approx(185.0) and (lo + hi) / 2 == pytest.approx(60.0, abs=0.3)
    model = load_model(out)                      # the folder is a model
    assert model.z_range_um == pytest.approx(res.z_range_um)
    card = model.metadata["adapted_on"]
    assert card["frames"][0]["name"] == "stage-60.tif"
    assert card["frames"][0]["talbot_z_um"] == pytest.approx(res.frames_z_um[0])
    assert card["base"] == DEFAULT_Z_MODEL and card["copies_per_frame"] == 12
    assert "not an independent test" in card["note"]
    assert card["calibration"].startswith("none")     # 3 validation copies are too few
    assert model.metadata["crop_spread_um"]["shape"] == [512, 512]
    assert model.metadata["setup"] == SETUP.to_dict()  # no set-up mismatch warning
    assert set(res.check) >= {"base", "adapted"} and res.check["frames"] == 3
    # the training banks: refocused copies labelled Talbot Z + dz, border cut off
    import h5py
    with h5py.File(out / "data" / "train.h5") as f:
        z = f["poses"]["z_um"][:]
        assert f["holograms"].shape[0] == 12 and f["done"][:].all()
        np.testing.assert_allclose(z, np.linspace(lo, hi, 12))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z = hp.estimate_z(holo, SETUP, method=str(out))
    assert np.isfinite(float(z)) and z.n_crops == 49 and np.isfinite(z.sigma_z_um)
    assert not z.setup_mismatch                     # adapted on this very set-up
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pose = hp.measure_pose(holo, SETUP, z_method=str(out))
    # the adapted model is used, or refused for a stated reason (two epochs teach little)
    assert pose.z_method == str(out) or pose.z_fallback
    # resuming: every step is found done, nothing is trained again
    mtime = (out / "run" / "model.safetensors").stat().st_mtime_ns
    again = adapt_model([holo], SETUP, out, TINY, progress=False)
    assert again.frames_z_um == res.frames_z_um
    assert (out / "run" / "model.safetensors").stat().st_mtime_ns == mtime
    # another frame into the same folder is refused, not mixed in
    with pytest.raises(ValueError, match="other frames"):
        adapt_model([_frame(SETUP, 30.0, noise=True)], SETUP, out, TINY, progress=False)


def test_adapt_refuses_bad_frames(tmp_path):
    with pytest.raises(ValueError, match="at least one frame"):
        adapt_model([], SETUP, tmp_path / "a", TINY, progress=False)
    with pytest.raises(ValueError, match="one shape"):
        adapt_model([np.ones((512, 512)) + np.eye(512), np.ones((256, 512)) + 1e-3 *
                     np.arange(512)], SETUP, tmp_path / "b", TINY, progress=False)
    with pytest.raises(ValueError, match="positive integer"):
        AdaptConfig(epochs=0)


def test_the_adapt_command(tmp_path):
    path = write_image(tmp_path / "f.tif", np.asarray(_frame(SETUP, 45.0, noise=True)))
    toml = SETUP.to_toml(tmp_path / "s.toml")
    res = CliRunner().invoke(cli, ["adapt", str(path), "--setup", str(toml), "--out",
                                   str(tmp_path / "m"), "--copies", "12", "--epochs", "1",
                                   "--check-frames", "2", "--json"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["model"].endswith("m/model") and abs(rec["frames_z_um"][0] - 45.0) < 0.3
    focus = CliRunner().invoke(cli, ["focus", str(path), "--setup", str(toml), "--method",
                                     str(tmp_path / "m"), "--json"], catch_exceptions=False)
    assert focus.exit_code == 0, focus.output
    assert json.loads(focus.output.strip().splitlines()[-1])["method"] == str(tmp_path / "m")


def test_a_model_card_rewritten_in_the_same_process_is_read_again(tmp_path):
    import os
    import shutil

    from holopose.models.store import model_paths, shipped_models
    weights, meta = model_paths(shipped_models()[DEFAULT_Z_MODEL])
    shutil.copy(weights, tmp_path / "m.safetensors")
    shutil.copy(meta, tmp_path / "m.json")
    holo = _frame(SETUP, 20.0, noise=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = hp.estimate_z(holo, SETUP, method=str(tmp_path / "m"))
        card = json.loads((tmp_path / "m.json").read_text())
        card["crop_spread_um"] = {"median": 1e-4, "p95": 1e-4, "shape": [512, 512], "grid": 7}
        (tmp_path / "m.json").write_text(json.dumps(card))
        stat = (tmp_path / "m.json").stat()
        os.utime(tmp_path / "m.json", ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
        second = hp.estimate_z(holo, SETUP, method=str(tmp_path / "m"))
    assert first.spread_limit_um == float("inf")   # the shipped card's spread is for 1024 px
    assert second.spread_limit_um == pytest.approx(2e-4) and second.crops_disagree
