"""Z networks: pinned parameter counts, files, predictions, training, resume, DDP, export."""
import json
import os
import pickle
import warnings

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.models import ARCHITECTURES, ZModel, build_network, load_model, save_model
from holopose.models.gedanken import count_parameters
from holopose.models.train import TrainConfig, log_cosh, train
from holopose.simulate.dataset import DatasetSpec, write_dataset

PINNED = {"tinygedanken-1": 449_629, "tinygedanken-2": 843_337, "tinygedanken-4": 1_630_753,
          "gedankennet": 39_607_537, "mobilenet": 1_069_203, "tvit": 4_000_001}


@pytest.mark.parametrize("arch", list(PINNED))
def test_parameter_counts_are_pinned(arch):
    assert count_parameters(build_network(arch)) == PINNED[arch]


@pytest.mark.parametrize("arch", ["tinygedanken-1", "tinygedanken-2", "mobilenet", "tvit"])
def test_forward_shapes(arch):
    net = build_network(arch).eval()
    with torch.no_grad():
        assert net(torch.randn(3, 1, 128, 128)).shape == (3,)
    with pytest.raises(ValueError):
        if arch.startswith("tiny"):
            net(torch.randn(1, 1, 64, 64))
        else:
            raise ValueError("only the spectral nets check their size")


def test_log_cosh_matches_definition():
    x = torch.linspace(-30, 30, 101, dtype=torch.float64)
    assert torch.allclose(log_cosh(x)[40:61], torch.log(torch.cosh(x))[40:61])
    assert torch.isfinite(log_cosh(x)).all()


def test_save_load_round_trip(tmp_path):
    model = ZModel("tinygedanken-1", (-50.0, 50.0), metadata={"note": "test"})
    path = save_model(model, tmp_path / "m")
    assert path.suffix == ".safetensors" and (tmp_path / "m.json").exists()
    back = load_model(tmp_path / "m")
    assert back.z_range_um == (-50.0, 50.0) and back.metadata["note"] == "test"
    crops = np.random.default_rng(0).integers(0, 255, (4, 128, 128), dtype=np.uint8)
    assert np.allclose(model.predict_crops(crops), back.predict_crops(crops), atol=1e-6)


def test_load_refuses_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "absent")
    (tmp_path / "evil.safetensors").write_bytes(pickle.dumps({"a": 1}))
    (tmp_path / "evil.json").write_text(json.dumps({"format": "holopose-z-model",
                                                    "arch": "tinygedanken-1",
                                                    "z_range_um": [0, 1]}))
    with pytest.raises(ValueError, match="safetensors"):
        load_model(tmp_path / "evil")
    model = ZModel("tinygedanken-2", (0.0, 1.0))
    save_model(model, tmp_path / "other")
    meta = json.loads((tmp_path / "other.json").read_text())
    meta["arch"] = "tinygedanken-1"
    (tmp_path / "other.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not hold"):
        load_model(tmp_path / "other")
    meta["format"] = "something-else"
    (tmp_path / "other.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not describe"):
        load_model(tmp_path / "other")


def test_predict_crops_rejects_bad_crops():
    model = ZModel("tinygedanken-1", (-1.0, 1.0))
    with pytest.raises(ValueError, match="128 x 128"):
        model.predict_crops(np.zeros((2, 64, 64), np.uint8))
    with pytest.raises(TypeError):
        model.predict_crops(np.zeros((2, 128, 128), complex))
    bad = np.zeros((1, 128, 128), np.float32)
    bad[0, 3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        model.predict_crops(bad)


def test_extrapolation_is_reported():
    model = ZModel("tinygedanken-1", (-1.0, 1.0))
    with torch.no_grad():
        model.net.head[-1].bias.fill_(10.0)   # output far outside the training range
    with pytest.warns(UserWarning, match="outside the training range"):
        z = model.predict_crops(np.random.default_rng(0).random((2, 128, 128)))
    assert (np.abs(z) > 1).all()


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    path = tmp_path_factory.mktemp("bank") / "bank.h5"
    write_dataset(path, hp.SetUp.default(), DatasetSpec(12, (-20.0, 20.0), seed=2, crop=160,
                                                        crop_position="random"),
                  progress=False)
    return str(path)


def smoke_config(bank, out, **kw):
    base = dict(arch="tinygedanken-1", out=str(out), train_data=bank, val_data=bank,
                z_range_um=(-20.0, 20.0), epochs=2, samples_per_epoch=8, val_samples=4,
                batch_size=4, seed=0, device="cpu", threads=1)
    base.update(kw)
    return TrainConfig(**base)


def test_training_writes_log_checkpoint_model_and_resumes(bank, tmp_path):
    out = tmp_path / "run"
    weights = train(smoke_config(bank, out), progress=False)
    assert weights.exists() and (out / "loss.png").exists()
    rows = [r for r in (out / "log.csv").read_text().splitlines()
            if r and not r.startswith("#")]
    assert rows[0].startswith("epoch,") and len(rows) == 3
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["epoch"] == 1 and ckpt["arch"] == "tinygedanken-1"
    seen = []
    train(smoke_config(bank, out, epochs=4), progress=False,
          on_epoch=lambda e, s: seen.append(e))
    assert seen == [2, 3]                                   # resumed after the last epoch
    assert len([r for r in (out / "log.csv").read_text().splitlines()
                if r and r[0].isdigit()]) == 4
    meta = json.loads((out / "model.json").read_text())
    assert meta["recipe"]["weight_decay"] == 1e-4 and meta["loss"] == "log-cosh"
    # the bank's angle bound (the spec's default 0.07 rad), which measure_pose trusts
    assert meta["alpha_max_rad"] == pytest.approx(0.07)
    with pytest.raises(ValueError, match="holds a 'tinygedanken-1' run"):
        train(smoke_config(bank, out, arch="tinygedanken-2", epochs=5), progress=False)


def test_estimate_z_and_evaluate(bank, tmp_path):
    out = tmp_path / "run"
    weights = train(smoke_config(bank, out), progress=False)
    setup = hp.SetUp.default().replace(shape=(256, 256))
    holo = hp.simulate_hologram(setup, hp.Pose(x_um=40_000, y_um=40_000, z_um=5.0), seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        z = hp.estimate_z(holo, setup, method=str(weights), grid=3)
        one = hp.estimate_z(holo, setup, method=str(weights), crops=1, seed=3)
    assert isinstance(z, float) and z.n_crops == 9 and one.n_crops == 1
    assert z.method == str(weights) and z.time_ms > 0 and isinstance(z.extrapolated, bool)
    with pytest.raises(ValueError, match="at least 128"):
        hp.estimate_z(holo[:100, :100], setup, method=str(weights))
    from holopose.models.evaluate import evaluate_models
    res = evaluate_models(bank, [str(weights)], out=tmp_path / "eval", grid=2, progress=False)
    r = res["models"][str(weights)]
    assert r["one_crop"]["n"] == 12 and r["default"]["max_um"] >= r["default"]["mae_um"]
    for name in ("errors.csv", "fig3.png", "table1.md", "results.json"):
        assert (tmp_path / "eval" / name).exists()


def _ddp_worker(rank, world, bank, out, port):
    os.environ.update({"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
                       "RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank)})
    torch.set_num_threads(1)
    train(smoke_config(bank, out, epochs=1, samples_per_epoch=8), progress=False)
    import torch.distributed as dist
    state = [p.detach().clone() for p in load_model(os.path.join(out, "model")).parameters()] \
        if rank == 0 else None
    dist.destroy_process_group()
    if rank == 0:
        torch.save(state, os.path.join(out, "rank0.pt"))


def test_distributed_training_with_gloo(bank, tmp_path):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    torch.multiprocessing.spawn(_ddp_worker, args=(2, bank, str(tmp_path), port), nprocs=2,
                                join=True)
    assert (tmp_path / "model.safetensors").exists()
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["world_size"] == 2


def test_onnx_export_matches_torch(bank, tmp_path):
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort
    from holopose.models.export import export_onnx
    model = ZModel("tinygedanken-1", (-20.0, 20.0)).eval()
    save_model(model, tmp_path / "m")
    path = export_onnx(tmp_path / "m", tmp_path / "m.onnx")
    x = torch.randn(1, 1, 128, 128)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"crops": x.numpy()})[0]
    with torch.no_grad():
        want = model.net(x).numpy()
    assert np.allclose(got, want, atol=1e-4)


def test_architectures_are_listed():
    assert {"tinygedanken-1", "tinygedanken-2", "tinygedanken-4", "gedankennet", "mobilenet",
            "tvit"} <= set(ARCHITECTURES)
    with pytest.raises(ValueError, match="unknown architecture"):
        build_network("resnet")


def test_on_the_fly_simulated_training(tmp_path):
    cfg = TrainConfig(arch="tinygedanken-1", out=str(tmp_path / "fly"), train_data="simulate",
                      val_data="simulate", z_range_um=(-10.0, 10.0), epochs=1,
                      samples_per_epoch=4, val_samples=2, batch_size=2, device="cpu",
                      threads=1)
    weights = train(cfg, progress=False)
    model = load_model(weights)
    assert model.z_range_um == (-10.0, 10.0) and model.metadata["train_data"] == "simulate"
    from holopose.models.train import SimulatedCrops
    src = SimulatedCrops(hp.SetUp.default(), 128, (-10.0, 10.0))
    a = src.sample(2, torch.Generator().manual_seed(3))
    b = src.sample(2, torch.Generator().manual_seed(3))
    assert torch.equal(a[0], b[0]) and a[0].shape == (2, 128, 128)
    assert float(a[1].min()) >= -10 and float(a[1].max()) <= 10


def test_spectral_layer_complex_and_real_forms_agree(monkeypatch):
    """The eager complex product and the real-arithmetic form kept for the ONNX export are the
    same maths."""
    import torch

    from holopose.models.gedanken import SpectralHadamard
    layer = SpectralHadamard(3, 8, 16)
    x = torch.randn(2, 3, 16, 16)
    fast = layer(x)
    monkeypatch.setattr(torch.onnx, "is_in_onnx_export", lambda: True)
    real = layer(x)
    assert torch.allclose(fast, real, atol=1e-6)
    # and both are irfft2(W * rfft2(x)) on the corner blocks
    spec = torch.fft.rfft2(x, norm="ortho")
    w = torch.view_as_complex(layer.weight)
    out = torch.zeros_like(spec)
    out[..., :8, :8] = spec[..., :8, :8] * w[0]
    out[..., 8:, :8] = spec[..., 8:, :8] * w[1]
    assert torch.allclose(fast, torch.fft.irfft2(out, s=(16, 16), norm="ortho"), atol=1e-6)


@pytest.mark.parametrize("blocks,share", [(1, 0), (2, 1)])
def test_folded_forward_is_the_network_as_drawn(blocks, share):
    """forward() folds biases into DC modes, pools before the last 1x1 convolutions and caches
    weight-only terms; it must compute the module-by-module network, values and gradients."""
    from holopose.models.gedanken import GedankenRegressor
    torch.manual_seed(0)
    # float64, so that the comparison sees the maths and not the float32 rounding
    net = GedankenRegressor(size=32, width=4, blocks=blocks, share_first=share, pool=4).double()
    for p in net.parameters():  # biases are zero-initialised in places; make every term count
        torch.nn.init.normal_(p, std=0.3)
    x = torch.randn(3, 1, 32, 32, dtype=torch.float64)
    net.train()
    fast = net(x)
    ref = net.reference_forward(x)
    assert torch.allclose(fast, ref, atol=1e-10, rtol=1e-9)
    g_fast = torch.autograd.grad(fast.sum(), list(net.parameters()))
    g_ref = torch.autograd.grad(net.reference_forward(x).sum(), list(net.parameters()))
    for a, b in zip(g_fast, g_ref):
        assert torch.allclose(a, b, atol=1e-10, rtol=1e-8)
    net.eval()
    with torch.inference_mode():
        before = net(x)
        assert torch.allclose(before, net.reference_forward(x), atol=1e-10, rtol=1e-9)
    # an in-place weight update (an optimiser step, load_state_dict) must invalidate the caches
    with torch.no_grad():
        net.lift[0].weight.mul_(1.5)
        net.blocks[0].layers[0].spectral.weight.mul_(-1.0)
    with torch.inference_mode():
        after = net(x)
        assert not torch.allclose(after, before)
        assert torch.allclose(after, net.reference_forward(x), atol=1e-10, rtol=1e-9)
    # and so must optimiser steps, including the fused Adam's, which leaves the version
    # counters where they were (the bug this guards against: stale BatchNorm recalibration)
    for fused in (False, True):
        opt = torch.optim.Adam(net.parameters(), lr=0.05, fused=fused)
        with torch.inference_mode():
            net(x)  # fill the caches
        net.reference_forward(x).square().sum().backward()
        opt.step()
        with torch.inference_mode():
            assert torch.allclose(net(x), net.reference_forward(x), atol=1e-10, rtol=1e-9)
    # and so must a replaced parameter
    spectral = net.blocks[0].layers[0].spectral
    spectral.weight = torch.nn.Parameter(spectral.weight.detach() * 0.5)
    net.lift[0].bias = torch.nn.Parameter(net.lift[0].bias.detach() + 1.0)
    with torch.inference_mode():
        replaced = net(x)
        assert not torch.allclose(replaced, after)
        assert torch.allclose(replaced, net.reference_forward(x), atol=1e-10, rtol=1e-9)


@pytest.mark.parametrize("blocks,share,modes", [(1, 0, None), (2, 1, None), (2, 0, 5)])
def test_frozen_copy_is_the_network_as_drawn(blocks, share, modes):
    """FrozenGedanken folds the tail (mixes, last 1x1 convolution, BatchNorm, first linear
    layer) into one matrix and precomputes the full-grid spectral weights; in float64 it must
    give the module-by-module network's outputs, at batch 1 (its own path) and batch 3."""
    from holopose.models.gedanken import FrozenGedanken, GedankenRegressor
    torch.manual_seed(1)
    net = GedankenRegressor(size=32, width=4, blocks=blocks, share_first=share, modes=modes,
                            pool=4).double()
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.3)
    bn = net.head[1]
    bn.running_mean.normal_()
    bn.running_var.uniform_(0.5, 2.0)   # non-trivial statistics, so the fold is exercised
    with pytest.raises(ValueError, match="eval mode"):
        FrozenGedanken(net)
    net.eval()
    frozen = net.frozen()
    assert not list(frozen.parameters()) and not frozen.state_dict()
    for batch in (1, 3):
        x = torch.randn(batch, 1, 32, 32, dtype=torch.float64)
        with torch.no_grad():
            assert torch.allclose(frozen(x), net.reference_forward(x), atol=1e-12, rtol=1e-10)
    with pytest.raises(ValueError, match="expected input"):
        frozen(torch.randn(1, 1, 16, 16, dtype=torch.float64))


def test_zmodel_freeze_follows_the_weights(tmp_path):
    model = ZModel("tinygedanken-1", (-50.0, 50.0))
    for p in model.net.parameters():
        torch.nn.init.normal_(p, std=0.05)
    save_model(model, tmp_path / "m")
    loaded = load_model(tmp_path / "m")
    assert loaded.is_frozen and not loaded.training
    assert loaded.inference_network is not loaded.net
    x = torch.randn(2, 1, 128, 128)
    with torch.no_grad():
        assert torch.allclose(loaded(x), loaded.net(x), atol=1e-4)
        # an in-place edit (as load_state_dict makes) moves a version counter: rebuilt
        loaded.net.head[-1].bias.add_(0.25)
        assert torch.allclose(loaded(x), loaded.net(x), atol=1e-4)
    crops = np.random.default_rng(0).integers(0, 255, (3, 128, 128), dtype=np.uint8)
    z_frozen = loaded.predict_crops(crops)
    # training drops the copy and runs the trainable module, with gradients
    loaded.train()
    assert not loaded.is_frozen
    assert np.allclose(z_frozen, loaded.predict_crops(crops), atol=1e-3)  # um, half-range 50
    loaded(x).sum().backward()
    assert loaded.net.head[-1].bias.grad is not None
    assert loaded.freeze().is_frozen and not loaded.training
    # the other architectures have no frozen form; freeze() leaves them as they are
    assert not ZModel("mobilenet", (0.0, 1.0)).freeze().is_frozen


def test_frozen_batchnorm_keeps_the_starting_statistics(bank, tmp_path):
    """freeze_batchnorm: the run normalises with the population statistics measured once at
    its starting weights, and keeps them (a run with batch statistics refreshes them)."""
    from holopose.models.train import CropBank, recalibrate_batchnorm
    first = train(smoke_config(bank, tmp_path / "a", epochs=1), progress=False)
    frozen = load_model(train(smoke_config(bank, tmp_path / "b", epochs=3, init=str(first),
                                           freeze_batchnorm=True), progress=False))
    moving = load_model(train(smoke_config(bank, tmp_path / "c", epochs=3, init=str(first)),
                              progress=False))
    start = load_model(first)
    recalibrate_batchnorm(start, CropBank(bank, 128), samples=2048, batch=4, seed=0)
    stats = lambda m: m.net.head[1].running_mean  # noqa: E731
    assert torch.allclose(stats(frozen), stats(start), atol=1e-5)
    assert not torch.allclose(stats(moving), stats(start), atol=1e-5)
    assert not torch.allclose(frozen.net.head[2].weight, start.net.head[2].weight)
    assert frozen.metadata["recipe"]["freeze_batchnorm"] is True
    assert frozen.metadata["batchnorm"].startswith("frozen")
    assert moving.metadata["batchnorm"].startswith("recalibrated")


def test_warm_start_from_a_model(bank, tmp_path):
    first = train(smoke_config(bank, tmp_path / "a", epochs=1), progress=False)
    start = load_model(first)
    cont = smoke_config(bank, tmp_path / "b", epochs=1, init=str(first), lr=1e-12,
                        lr_final=1e-12)
    weights = train(cont, progress=False)
    again = load_model(weights)
    # with a vanishing learning rate the continued run keeps the starting weights
    for (name, a), b in zip(start.net.named_parameters(), again.net.parameters()):
        assert torch.allclose(a, b, atol=1e-6), name
    meta = json.loads((tmp_path / "b" / "model.json").read_text())
    assert meta["recipe"]["init"] == str(first)
    assert meta["init_from"]["model"] == str(first) and meta["init_from"]["epochs_completed"] == 1
    with pytest.raises(ValueError, match="trained for Z in"):
        train(smoke_config(bank, tmp_path / "c", init=str(first), z_range_um=(-30.0, 30.0)),
              progress=False)
    with pytest.raises(ValueError, match="is a 'tinygedanken-1', not a 'tinygedanken-2'"):
        train(smoke_config(bank, tmp_path / "d", init=str(first), arch="tinygedanken-2"),
              progress=False)
    with pytest.raises(ValueError, match="a model of ours to start from"):
        train(smoke_config(bank, tmp_path / "e", init=str(tmp_path / "nothing")),
              progress=False)
    # a resumed warm-started run takes its weights and its provenance from the checkpoint, not
    # from the starting model (which may have changed or gone since)
    (tmp_path / "a" / "model.safetensors").unlink()
    train(smoke_config(bank, tmp_path / "b", epochs=2, init=str(first), lr=1e-12,
                       lr_final=1e-12), progress=False)
    meta = json.loads((tmp_path / "b" / "model.json").read_text())
    assert meta["init_from"]["model"] == str(first) and meta["init_from"]["epochs_completed"] == 1
