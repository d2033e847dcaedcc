"""Z calibration: the fit recovers a known bias, keeps Z increasing, and travels with the model."""
import json
import warnings

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from holopose.models import ZModel, load_model, save_model
from holopose.models.calibrate import ZCalibration, calibrate_model, fit_calibration


def _biased_pairs(n_frames=400, crops=5, noise=1.5, seed=0):
    rng = np.random.default_rng(seed)
    z_frame = rng.uniform(-90, 90, n_frames)
    z_true = np.repeat(z_frame, crops)
    bias = 2.5 * np.sin(2 * np.pi * z_true / 60.0)               # smooth, like the real one
    z_pred = z_true + bias + rng.normal(0, noise, z_true.size)
    return z_pred, z_true, np.repeat(np.arange(n_frames), crops)


def test_fit_removes_a_known_bias_and_cross_validation_sees_the_gain():
    p, t, g = _biased_pairs()
    cal, rep = fit_calibration(p, t, z_range_um=(-92.5, 92.5), groups=g)
    before = np.sqrt(((p - t) ** 2).mean())
    after = np.sqrt(((cal.apply(p) - t) ** 2).mean())
    assert before > 2.2 and after < 1.75                         # noise alone: 1.5 um
    assert rep["cv_rmse_um"]["none"] > rep["cv_rmse_um"][f"{rep['knot_um']:g}"] + 0.5
    assert rep["knot_um"] <= 10                                  # a 60 um sine needs fine knots
    # The fitted offset is the inverse of the bias, read at the predicted Z.
    zs = np.linspace(-80, 80, 33)
    truth_at = zs - 2.5 * np.sin(2 * np.pi * zs / 60.0)          # first-order inverse
    assert np.abs(cal.apply(zs) - truth_at).max() < 0.9


def test_no_bias_gives_a_near_identity():
    rng = np.random.default_rng(1)
    t = rng.uniform(-90, 90, 2000)
    p = t + rng.normal(0, 1.0, t.size)
    cal, rep = fit_calibration(p, t, z_range_um=(-92.5, 92.5), knot_um=20.0)
    assert np.abs(cal.offset_um).max() < 0.3
    assert rep["rmse_after_um"] <= rep["rmse_before_um"]


def test_calibration_is_increasing_so_the_median_commutes():
    p, t, g = _biased_pairs(seed=2)
    cal, _ = fit_calibration(p, t, z_range_um=(-92.5, 92.5), groups=g)
    assert (np.diff(cal.apply(np.linspace(-120, 120, 2001))) > 0).all()
    crops = np.random.default_rng(3).normal(10, 3, 49)
    assert cal.apply(np.median(crops)) == pytest.approx(np.median(cal.apply(crops)), abs=1e-12)
    # Beyond the end knots the offset stays constant.
    assert cal.apply(200.0) - 200.0 == pytest.approx(cal.offset_um[-1])


def test_cross_validation_passes_over_spacings_that_would_fold_z():
    # A model that saturates and turns back above 70 um: its predictions there fold onto
    # 60..70 um. Fine knots follow the fold (Z decreasing with the prediction); they must be
    # passed over in the automatic choice, and refused when asked for.
    rng = np.random.default_rng(5)
    t = rng.uniform(-90, 90, 3000)
    p = np.where(t < 70, t, 70 - 0.5 * (t - 70)) + rng.normal(0, 0.3, t.size)
    cal, rep = fit_calibration(p, t, z_range_um=(-92.5, 92.5))
    cv = rep["cv_rmse_um"]
    assert set(rep["not_monotone"]) >= {"2.5", "5"}
    assert all(v <= 0 for v in rep["not_monotone"].values())
    assert f"{rep['knot_um']:g}" not in rep["not_monotone"]
    # The chosen spacing is the best cross-validated one among those left.
    left = [k for k in cv if k != "none" and k not in rep["not_monotone"]]
    assert cv[f"{rep['knot_um']:g}"] == min(cv[k] for k in left)
    assert (np.diff(cal.apply(np.linspace(-120, 120, 2001))) > 0).all()
    with pytest.raises(ValueError, match="would not increase"):
        fit_calibration(p, t, z_range_um=(-92.5, 92.5), knot_um=2.5)
    # A model that folds everywhere leaves no candidate, and says why.
    with pytest.raises(ValueError, match="no knot spacing"):
        fit_calibration(-t, t, z_range_um=(-92.5, 92.5))


def test_bad_calibrations_are_refused():
    with pytest.raises(ValueError, match="would not increase"):
        ZCalibration(np.array([0.0, 1.0, 2.0]), np.array([0.0, -1.5, 0.0]))
    with pytest.raises(ValueError, match="strictly increasing"):
        ZCalibration(np.array([0.0, 0.0]), np.array([0.0, 0.0]))
    with pytest.raises(ValueError, match="knots_um"):
        ZCalibration.from_dict({"offset_um": [0, 1]})
    with pytest.raises(ValueError, match="finite"):
        ZCalibration.from_dict({"knots_um": [0, 1], "offset_um": [0, float("nan")]})
    with pytest.raises(ValueError, match="at least 50 frames"):
        fit_calibration(np.zeros(20), np.zeros(20), z_range_um=(-1, 1))
    with pytest.raises(ValueError, match="one length"):
        fit_calibration(np.zeros(20), np.zeros(21), z_range_um=(-1, 1))


def _dataset_labelled_by(model, path, n=60, offset=1.0, name="paper-val"):
    """Frames whose label is the model's own raw Z plus ``offset``: the calibration must learn
    to add exactly that offset."""
    frames = np.random.default_rng(4).integers(0, 255, (n, 128, 128), dtype=np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = model.predict_crops(frames)
    poses = np.zeros(n, dtype=[("z_um", "f8")])
    poses["z_um"] = raw + offset
    with h5py.File(path, "w") as f:
        f["holograms"] = frames
        f["poses"] = poses
        f.attrs["spec"] = json.dumps({"name": name, "seed": 9})
    return frames, raw


def test_calibrated_model_file_round_trip_and_evaluate(tmp_path):
    from holopose.cli.main import cli
    from holopose.models.evaluate import evaluate_models
    base = ZModel("tinygedanken-1", (-20.0, 20.0))
    src = save_model(base, tmp_path / "base")
    frames, raw = _dataset_labelled_by(load_model(src), tmp_path / "val.h5")
    res = CliRunner().invoke(cli, ["calibrate-z", str(src), str(tmp_path / "val.h5"),
                                   "--out", str(tmp_path / "cal"), "--grid", "1",
                                   "--knot-um", "10", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.output.strip().splitlines()[-1])
    assert rep["n_frames"] == 60 and rep["rmse_after_um"] < 1e-3 < rep["rmse_before_um"]
    cal = load_model(tmp_path / "cal")
    meta = json.loads((tmp_path / "cal.json").read_text())
    assert meta["calibration"]["fit"]["data_spec"]["name"] == "paper-val"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.allclose(cal.predict_crops(frames), raw + 1.0, atol=1e-3)
        assert np.allclose(cal.predict_crops(frames, raw=True), raw, atol=1e-6)
    res = evaluate_models(tmp_path / "val.h5", [str(tmp_path / "cal")], grid=1, progress=False)
    both = res["models"]
    assert both[str(tmp_path / "cal")]["default"]["mae_um"] < 1e-3
    assert both[f"{tmp_path / 'cal'} (uncalibrated)"]["default"]["mae_um"] == pytest.approx(1.0,
                                                                                          abs=1e-3)


def test_calibrating_on_a_test_preset_warns_and_bad_input_is_refused(tmp_path):
    src = save_model(ZModel("tinygedanken-1", (-20.0, 20.0)), tmp_path / "base")
    _dataset_labelled_by(load_model(src), tmp_path / "t.h5", name="paper-test")
    with pytest.warns(UserWarning, match="test set"):
        calibrate_model(src, tmp_path / "t.h5", tmp_path / "cal", grid=1, knot_um=10,
                        progress=False)
    with pytest.raises(ValueError, match="grid must be a positive integer"):
        calibrate_model(src, tmp_path / "t.h5", tmp_path / "cal2", grid=0, progress=False)
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(ValueError, match="not a holopose dataset"):
        calibrate_model(src, tmp_path / "empty.h5", tmp_path / "cal3", progress=False)


def test_a_model_file_with_a_broken_calibration_is_refused(tmp_path):
    src = save_model(ZModel("tinygedanken-1", (-20.0, 20.0)), tmp_path / "base")
    meta_path = tmp_path / "base.json"
    meta = json.loads(meta_path.read_text())
    meta["calibration"] = {"knots_um": [0, 1], "offset_um": [0, -2]}
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="would not increase"):
        load_model(src)


def test_onnx_export_carries_the_calibration(tmp_path):
    onnx = pytest.importorskip("onnx")
    from holopose.models.export import export_onnx
    src = save_model(ZModel("tinygedanken-1", (-20.0, 20.0)), tmp_path / "base")
    _dataset_labelled_by(load_model(src), tmp_path / "val.h5")
    calibrate_model(src, tmp_path / "val.h5", tmp_path / "cal", grid=1, knot_um=10,
                    progress=False)
    path = export_onnx(tmp_path / "cal", tmp_path / "m.onnx")
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    cal = ZCalibration.from_dict(json.loads(props["calibration"]))
    assert np.allclose(cal.offset_um, 1.0, atol=1e-3)


def test_shipped_model_is_calibrated_on_validation_data_and_estimate_z_says_so():
    import holopose as hp
    from holopose.focus.estimate import crop_grid
    model = load_model("tinygedanken-1")
    assert model.calibration is not None
    fit = model.metadata["calibration"]["fit"]
    assert fit["data_spec"]["name"] == "paper-val" and fit["n_frames"] >= 1000
    setup = hp.SetUp.default().replace(shape=(256, 256))
    holo = hp.simulate_hologram(setup, hp.Pose(x_um=40_000, y_um=40_000, z_um=10.0), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z = hp.estimate_z(holo, setup, method="tinygedanken-1", grid=2)
        crops = np.stack([holo[r:r + 128, c:c + 128] for r, c in crop_grid((256, 256), 128, 2)])
        raw = model.predict_crops(crops, raw=True)
    assert z.calibrated and z.as_dict()["calibrated"] is True
    assert float(z) == pytest.approx(np.median(model.calibration.apply(raw)), abs=1e-4)
    assert float(z) != pytest.approx(np.median(raw), abs=1e-3)


def test_error_stats_split_the_rmse_into_bias_and_scatter():
    from holopose.models.evaluate import error_stats
    rng = np.random.default_rng(5)
    z = rng.uniform(-70, 70, 5000)
    err = 2.0 * np.sign(z) + rng.normal(0, 0.5, z.size)           # a bias by Z, plus noise
    s = error_stats(err, z)
    assert s["bias_rms_um"] ** 2 + s["scatter_rms_um"] ** 2 == pytest.approx(s["rmse_um"] ** 2)
    assert s["bias_rms_um"] == pytest.approx(2.0, abs=0.05)
    assert s["scatter_rms_um"] == pytest.approx(0.5, abs=0.03)
    assert "bias_rms_um" not in error_stats(err)
