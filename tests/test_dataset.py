"""Datasets: determinism, shards and merge, resume after a kill, presets."""
import h5py
import numpy as np
import pytest

import holopose as hp
from holopose.simulate import dataset as ds
from holopose.simulate.dataset import (DatasetSpec, merge_shards, preset, shard_path,
                                       write_dataset)


@pytest.fixture
def spec():
    return DatasetSpec(7, (-20.0, 20.0), seed=3, crop=64)


def read_all(path):
    with h5py.File(path, "r") as f:
        return f["holograms"][:], f["poses"][:], f["index"][:], dict(f.attrs)


def test_write_and_content(tmp_path, spec):
    setup = hp.SetUp.default()
    p = write_dataset(tmp_path / "a.h5", setup, spec, progress=False)
    holos, poses, index, attrs = read_all(p)
    assert holos.shape == (7, 64, 64) and holos.dtype == np.uint8
    assert np.array_equal(index, np.arange(7))
    assert poses["z_um"].min() >= -20 and poses["z_um"].max() <= 20
    assert bool(attrs["complete"])
    assert hp.SetUp.from_dict(__import__("json").loads(attrs["setup"])) == setup
    with h5py.File(p) as f:
        assert f["holograms"].chunks == (1, 64, 64)
    # the label of row k regenerates the same hologram
    k = 4
    pose = hp.Pose(**{name: float(poses[name][k]) for name in ds.POSE_FIELDS})
    assert pose == ds.sample_poses(setup, spec, [k])[0]


def test_shards_merge_to_the_same_bytes(tmp_path, spec):
    setup = hp.SetUp.default()
    one = write_dataset(tmp_path / "one.h5", setup, spec, progress=False)
    parts = [write_dataset(tmp_path / "s.h5", setup, spec, shard=(i, 3), progress=False)
             for i in (2, 0, 1)]
    assert parts[0] == shard_path(tmp_path / "s.h5", (2, 3))
    with pytest.raises(ValueError, match="do not cover"):
        merge_shards(tmp_path / "m.h5", parts[:2])
    merged = merge_shards(tmp_path / "m.h5", parts)
    a, b = read_all(one), read_all(merged)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_resume_after_a_kill(tmp_path, spec, monkeypatch):
    setup = hp.SetUp.default()
    ref = read_all(write_dataset(tmp_path / "ref.h5", setup, spec, progress=False))
    real = ds.simulate_batch
    calls = {"n": 0}

    def dying(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ds, "CHUNK", 2)
    monkeypatch.setattr(ds, "simulate_batch", dying)
    target = tmp_path / "r.h5"
    with pytest.raises(KeyboardInterrupt):
        write_dataset(target, setup, spec, progress=False)
    assert not target.exists()                        # nothing half-written under the name
    part = target.with_name("r.h5.part")
    with h5py.File(part) as f:
        assert f["done"][:].sum() == 2                # one finished chunk of 2
    monkeypatch.setattr(ds, "simulate_batch", real)
    counted = {"n": 0}

    def counting(*args, **kwargs):
        counted["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(ds, "simulate_batch", counting)
    write_dataset(target, setup, spec, progress=False)
    assert counted["n"] == 5                          # the 2 finished ones were skipped
    got = read_all(target)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    assert not part.exists()


def test_existing_different_dataset_is_not_overwritten(tmp_path, spec):
    setup = hp.SetUp.default()
    p = write_dataset(tmp_path / "a.h5", setup, spec, progress=False)
    assert write_dataset(p, setup, spec, progress=False) == p   # same: a no-op
    other = DatasetSpec(7, (-20.0, 20.0), seed=4, crop=64)
    with pytest.raises(FileExistsError):
        write_dataset(p, setup, other, progress=False)


def test_presets():
    full, train, val, test = (preset(n) for n in ("paper-full", "paper-train", "paper-val",
                                                  "paper-test"))
    assert full.n_total == 65665 and full.z_range_um[1] - full.z_range_um[0] == 185
    assert len(train.rows) == 13713 and len(val.rows) == 1522
    assert len(train.rows) + len(val.rows) == 15235
    assert not set(train.rows) & set(val.rows)
    assert set(train.rows) <= set(full.rows)
    assert len(test.rows) == 1791 and test.z_range_um[1] - test.z_range_um[0] == 140
    assert test.seed != full.seed
    setup = hp.SetUp.default()
    a = ds.sample_poses(setup, test, np.arange(50))
    b = ds.sample_poses(setup, full, np.arange(50))
    assert not {(p.x_um, p.z_um) for p in a} & {(p.x_um, p.z_um) for p in b}
    assert preset("paper-test", crop=256).crop == 256
    with pytest.raises(ValueError, match="unknown preset"):
        preset("imagenet")


@pytest.mark.parametrize("kwargs, msg", [
    ({"n_total": 0, "z_range_um": (0, 1)}, "n_total"),
    ({"n_total": 5, "z_range_um": (3, 1)}, "z_range_um"),
    ({"n_total": 5, "z_range_um": (0, 1), "crop": 4}, "crop"),
    ({"n_total": 5, "z_range_um": (0, 1), "indices": (7,)}, "indices"),
])
def test_bad_specs(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        DatasetSpec(**kwargs)


def test_the_sweep_presets_are_disjoint_rows_of_one_scenes_z_sweep():
    from holopose.simulate.dataset import preset, sample_poses
    setup = hp.SetUp.default()
    sets = {name: preset(name) for name in ("sweep-train", "sweep-val", "sweep-test")}
    rows = {name: set(spec.rows.tolist()) for name, spec in sets.items()}
    assert [len(r) for r in rows.values()] == [13713, 1522, 1791]
    assert not (rows["sweep-train"] & rows["sweep-test"]) and not (
        rows["sweep-val"] & rows["sweep-test"]) and not (rows["sweep-train"] & rows["sweep-val"])
    test = sets["sweep-test"]
    poses = sample_poses(setup, test, test.rows[:50])
    # one scene: the same X, Y, alpha, no tilt; Z on the sweep's grid of 185 um / 65,664
    assert {(p.x_um, p.y_um, p.alpha_rad, p.beta_rad, p.gamma_rad) for p in poses} == {
        (poses[0].x_um, poses[0].y_um, poses[0].alpha_rad, 0.0, 0.0)}
    step = 185.0 / 65664
    for row, p in zip(test.rows[:50], poses):
        assert p.z_um == pytest.approx(-92.5 + row * step, abs=1e-9)
        assert abs(p.z_um) <= 70.0
    # a spec without the sweep keeps the JSON that banks written before it carry
    assert "z_sweep" not in preset("paper-train").to_json()
    assert "z_sweep" in test.to_json()
