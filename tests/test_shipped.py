"""The model shipped in the package works on a fresh install, with no training."""
import numpy as np

import holopose as hp
from holopose.models import load_model, shipped_models


def test_tinygedanken_1_is_shipped_and_documented():
    assert "tinygedanken-1" in shipped_models()
    model = load_model("tinygedanken-1")
    assert model.arch == "tinygedanken-1" and model.input_size == 128
    meta = model.metadata
    # trained on holopose 0.1's set-up (carrier axes swapped); the model says so on others
    assert model.training_setup == hp.SetUp.legacy_v01()
    assert meta["recipe"]["weight_decay"] == 1e-4 and meta["loss"] == "log-cosh"
    assert meta["epochs_completed"] >= 1 and "train_data" in meta
    assert model.z_range_um == (-92.5, 92.5)


def test_estimate_z_with_the_shipped_model():
    setup = hp.SetUp.legacy_v01().replace(shape=(384, 384))   # the model's training set-up
    holo = hp.simulate_hologram(setup, hp.Pose(x_um=61_000, y_um=52_000, z_um=20.0), seed=2)
    z = hp.estimate_z(holo, setup, method="tinygedanken-1", grid=3)
    assert np.isfinite(float(z)) and z.method == "tinygedanken-1" and z.n_crops == 9
    assert -150 < float(z) < 150


def test_tinygedanken_1_v2_learned_the_default_set_up_at_any_angle():
    """The default Z model: today's default set-up, alpha over the full circle, calibrated on
    its validation bank; no set-up warning on a default frame, and a Z near the label at an
    angle far outside tinygedanken-1's +-0.07 rad."""
    import warnings
    from holopose.focus.estimate import DEFAULT_Z_MODEL
    assert DEFAULT_Z_MODEL == "tinygedanken-1-v2"
    model = load_model(DEFAULT_Z_MODEL)
    assert model.arch == "tinygedanken-1" and model.z_range_um == (-92.5, 92.5)
    assert model.training_setup == hp.SetUp.default()
    assert model.metadata["alpha_max_rad"] > 3.1
    assert model.metadata.get("calibration")
    setup = hp.SetUp.default().replace(shape=(512, 512))
    errors = []
    for k, (z_um, alpha) in enumerate(((30.0, 2.0), (-45.0, -1.1), (5.0, 0.6))):
        holo = hp.simulate_hologram(setup, hp.Pose(x_um=61_000 + 900 * k, y_um=52_000,
                                                   z_um=z_um, alpha_rad=alpha), seed=5 + k)
        with warnings.catch_warnings():
            warnings.simplefilter("error")          # no set-up mismatch on its own set-up
            z = hp.estimate_z(holo, setup, grid=3)
        assert z.method == DEFAULT_Z_MODEL and not z.setup_mismatch
        errors.append(abs(float(z) - z_um))
    # one-crop RMSE on its validation bank is 9.1 um; the median of 9 crops does better
    assert np.median(errors) < 12.0, errors
