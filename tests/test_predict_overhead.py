"""predict_crops on a frozen model: the same Z as the plain forward path, and a frozen copy that
follows the weights (it is called directly, without the module's mode switches)."""
import numpy as np
import pytest
import torch

import holopose as hp
from holopose.models import ZModel, standardise_crops


def _plain(model: ZModel, crops: np.ndarray, raw: bool = False) -> np.ndarray:
    """Z (um) through the plain path: standardise, the model's forward, to um, calibration."""
    with torch.inference_mode():
        out = model.to_um(model(standardise_crops(torch.from_numpy(crops).float())))
    z = out.double().numpy()
    return model.calibration.apply(z) if model.calibration is not None and not raw else z


@pytest.fixture(scope="module")
def shipped() -> ZModel:
    return hp.load_model("tinygedanken-1")


@pytest.fixture(scope="module")
def crops(shipped) -> np.ndarray:
    """Five simulated crops (float32) inside the model's Z range, its training set-up."""
    setup = shipped.training_setup.replace(shape=(128, 128))
    return np.stack([hp.simulate_hologram(setup, hp.Pose(x_um=40_000 + 50.0 * k, y_um=40_000,
                                                         z_um=z), seed=k)
                     for k, z in enumerate((-80.0, -30.0, 0.0, 25.0, 70.0))]).astype(np.float32)


def test_predict_crops_is_the_forward_path(shipped, crops):
    assert shipped.is_frozen and shipped.calibration is not None
    for raw in (False, True):
        one = shipped.predict_crops(crops[:1], raw=raw)
        assert one.shape == (1,) and one.dtype == np.float64
        assert np.allclose(one, _plain(shipped, crops[:1], raw), rtol=1e-6, atol=0)
        assert np.allclose(shipped.predict_crops(crops[0], raw=raw), one, rtol=1e-6, atol=0)
        batch = shipped.predict_crops(crops, raw=raw)
        assert np.allclose(batch, _plain(shipped, crops, raw), rtol=1e-6, atol=0)
        # in chunks: each chunk as the plain path gives it (the network's float32 sums depend
        # on the batch size, by ~1e-3 um)
        chunks = np.concatenate([_plain(shipped, crops[k:k + 2], raw) for k in (0, 2, 4)])
        assert np.allclose(shipped.predict_crops(crops, batch_size=2, raw=raw), chunks,
                           rtol=1e-6, atol=0)
        assert np.allclose(shipped.predict_crops(torch.from_numpy(crops), raw=raw), batch,
                           rtol=1e-6, atol=0)
    assert shipped.is_frozen and not shipped.training


@pytest.mark.filterwarnings("ignore:.*outside the training range")
def test_frozen_predictions_follow_in_place_edits(crops):
    model = hp.load_model("tinygedanken-1")
    before = model.predict_crops(crops, raw=True)
    frozen = model.inference_network
    # an in-place edit of a weight after a predict (as a continued training step makes)
    weight = model.net.blocks[0].layers[0].pointwise.weight
    with torch.no_grad():
        weight.add_(0.01)
    after = model.predict_crops(crops, raw=True)
    assert not np.allclose(after, before, atol=1e-3)
    assert model.inference_network is not frozen           # rebuilt from the new weights
    with torch.no_grad():  # the trainable module agrees (to the fold's float32 rounding)
        module = model.net(standardise_crops(torch.from_numpy(crops)))
    assert np.allclose(model.to_normalised(torch.from_numpy(after)), module, atol=1e-4)
    assert np.allclose(model.predict_crops(crops[:1], raw=True), _plain(model, crops[:1], True),
                       rtol=1e-6, atol=0)
    # a buffer (the BatchNorm's statistics) and a replaced parameter are followed too
    with torch.no_grad():
        model.net.head[1].running_mean.add_(0.5)
    moved = model.predict_crops(crops, raw=True)
    assert not np.allclose(moved, after, atol=1e-3)
    assert np.allclose(moved, _plain(model, crops, raw=True), rtol=1e-6, atol=0)
    last = model.net.head[-1]
    last.bias = torch.nn.Parameter(last.bias.detach() + 0.1)
    shifted = model.predict_crops(crops, raw=True)
    assert np.allclose(shifted - moved, 0.1 * model.z_half, atol=1e-4)
    # a load_state_dict copies in place: back to the shipped weights
    model.load_state_dict(hp.load_model("tinygedanken-1").state_dict())
    assert np.allclose(model.predict_crops(crops, raw=True), before, rtol=1e-6, atol=0)


def test_predict_crops_in_training_mode_restores_it(crops):
    model = hp.load_model("tinygedanken-1")
    frozen_z = model.predict_crops(crops)
    model.train()
    assert not model.is_frozen
    z = model.predict_crops(crops)
    assert model.training and model.net.head[1].training and not model.is_frozen
    # the module, not the copy: the same to the fold's float32 rounding
    assert np.allclose(z, frozen_z, atol=1e-4 * model.z_half)
    model.eval()
    assert np.allclose(model.predict_crops(crops), z, rtol=1e-6, atol=0)


def test_predict_crops_runs_forward_hooks(shipped, crops):
    seen = []
    handle = shipped.register_forward_hook(lambda mod, args, out: seen.append(out.shape))
    try:
        shipped.predict_crops(crops[:2])
    finally:
        handle.remove()
    assert seen == [torch.Size([2])]
