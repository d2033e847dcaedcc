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
    z = hp.estimate_z(holo, setup, grid=3)
    assert np.isfinite(float(z)) and z.method == "tinygedanken-1" and z.n_crops == 9
    assert -150 < float(z) < 150
