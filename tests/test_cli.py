"""The command line: every command, --json, and clear failures that leave no file behind."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import holopose as hp
from holopose.cli.main import cli
from holopose.io import read_image, write_image


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def small_toml(tmp_path, small_setup):
    return str(small_setup.to_toml(tmp_path / "small.toml"))


@pytest.fixture
def holo_file(tmp_path, small_setup):
    h = hp.simulate_hologram(small_setup, hp.Pose(x_um=40_000, y_um=40_000, z_um=25.0), seed=1)
    return str(write_image(tmp_path / "h.tif", h))


def run(runner, args):
    return runner.invoke(cli, args, catch_exceptions=False)


def test_help_from_the_installed_entry_point():
    exe = shutil.which("holopose") or str(Path(sys.executable).with_name("holopose"))
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, check=True)
    for cmd in ("info", "reconstruct", "simulate", "merge", "demo", "bench", "pose", "track",
                "report"):
        assert cmd in out.stdout


def test_info(runner, holo_file, small_toml):
    res = run(runner, ["info", holo_file, "--setup", small_toml, "--json"])
    assert res.exit_code == 0
    rec = json.loads(res.output)
    assert rec["shape"] == [256, 256] and rec["dtype"] == "uint8"
    assert rec["carrier"]["fx_cpp"] == pytest.approx(hp.SetUp.default().carrier_cpp[0], abs=0.005)
    assert rec["carrier"]["fringe_period_px"] == pytest.approx(2.66, abs=0.05)
    text = run(runner, ["info", holo_file, "--setup", small_toml]).output
    assert "carrier" in text and "mean" in text


def test_reconstruct_png_and_npz(runner, holo_file, small_toml, tmp_path):
    res = run(runner, ["reconstruct", holo_file, "--z-um", "25", "--out",
                       str(tmp_path / "r.png"), "--setup", small_toml, "--json"])
    assert res.exit_code == 0, res.output
    assert read_image(tmp_path / "r.png").shape == (256, 256)
    assert (tmp_path / "r_phase.png").exists()
    res = run(runner, ["reconstruct", holo_file, "--z-um", "25", "--out",
                       str(tmp_path / "r.npz"), "--setup", small_toml, "--crop", "128"])
    assert res.exit_code == 0, res.output
    with np.load(tmp_path / "r.npz") as z:
        assert z["field"].shape == (128, 128) and np.iscomplexobj(z["field"])
        assert float(z["pixel_um"]) == pytest.approx(2 * hp.SetUp.default().pixel_um)


def test_simulate_one_and_dataset(runner, tmp_path, small_toml):
    out = tmp_path / "one.tif"
    res = run(runner, ["simulate", "--pose", "40000,41000,12.5,0.03", "--out", str(out),
                       "--setup", small_toml, "--seed", "3"])
    assert res.exit_code == 0, res.output
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["pose"]["z_um"] == 12.5 and meta["pose"]["alpha_rad"] == 0.03
    assert np.array_equal(read_image(out), hp.simulate_hologram(
        hp.SetUp.from_toml(small_toml), hp.Pose(x_um=40000, y_um=41000, z_um=12.5,
                                                 alpha_rad=0.03), seed=3))
    res = run(runner, ["simulate", "--z-um", "-10:10", "--n", "4", "--seed", "1", "--crop",
                       "64", "--out", str(tmp_path / "d.h5"), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["n"] == 4 and rec["shape"] == [64, 64]
    for i in range(2):
        assert run(runner, ["simulate", "--z-um", "-10:10", "--n", "4", "--seed", "1",
                            "--crop", "64", "--out", str(tmp_path / "s.h5"), "--shard",
                            f"{i}/2"]).exit_code == 0
    res = run(runner, ["merge", str(tmp_path / "m.h5"), str(tmp_path / "s.shard-0-of-2.h5"),
                       str(tmp_path / "s.shard-1-of-2.h5")])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("args, msg", [
    (["simulate", "--pose", "1,2,3", "--out", "x.tif"], "x,y,z,alpha"),
    (["simulate", "--z-um", "5:1", "--n", "3", "--out", "x.h5"], "A <= B"),
    (["simulate", "--z-um", "0:1", "--out", "x.h5"], "--n"),
    (["simulate", "--z-um", "0:1", "--n", "2", "--out", "x.h5", "--shard", "3/2"], "shard"),
    (["simulate", "--pose", "1,2,3,0", "--out", "x.jpg"], ".tif"),
])
def test_simulate_bad_arguments(runner, tmp_path, args, msg, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(cli, args)
    assert res.exit_code != 0 and msg in res.output
    assert not list(tmp_path.iterdir())


def test_bad_files_give_clear_errors(runner, tmp_path, small_toml):
    const = write_image(tmp_path / "const.tif", np.full((64, 64), 9, np.uint8))
    res = runner.invoke(cli, ["reconstruct", str(const), "--z-um", "1", "--out",
                              str(tmp_path / "o.png")])
    assert res.exit_code == 1 and "constant" in res.output
    assert not (tmp_path / "o.png").exists()
    noise = write_image(tmp_path / "noise.tif",
                        np.random.default_rng(0).integers(0, 255, (256, 256), dtype=np.uint8))
    res = runner.invoke(cli, ["reconstruct", str(noise), "--z-um", "1", "--out",
                              str(tmp_path / "o.png"), "--setup", small_toml])
    assert res.exit_code == 1 and "no off-axis carrier" in res.output
    assert "strongest peak" in res.output and not (tmp_path / "o.png").exists()
    res = runner.invoke(cli, ["info", str(noise), "--setup", small_toml, "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["carrier"] is None
    res = runner.invoke(cli, ["info", str(tmp_path / "missing.tif"), "--json"])
    assert res.exit_code == 1 and "no such file" in json.loads(res.output)["error"]
    (tmp_path / "cut.tif").write_bytes(const.read_bytes()[:50])
    res = runner.invoke(cli, ["info", str(tmp_path / "cut.tif")])
    assert res.exit_code == 1 and "cannot read" in res.output
    bad_setup = tmp_path / "bad.toml"
    bad_setup.write_text("[setup]\nna = 1.5\n")
    res = runner.invoke(cli, ["info", str(noise), "--setup", str(bad_setup)])
    assert res.exit_code == 1 and "SetUp.na" in res.output


def test_demo_tracks_and_reports(runner, tmp_path):
    res = run(runner, ["demo", "--out", str(tmp_path / "demo"), "--frames", "6", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["errors"]["n_decoded"] == 6 and rec["errors"]["n_outliers"] == 0
    for name in ("poses.csv", "truth.csv", "report.html", "axes.png", "errors.png",
                 "trajectory_3d.png", "hologram.png", "summary.json", "hologram-0000.tif"):
        assert (tmp_path / "demo" / name).exists(), name
    from holopose.report import compare_to_truth
    stats = compare_to_truth(tmp_path / "demo" / "poses.csv", tmp_path / "demo" / "truth.csv")
    axes = stats["axes"]
    assert axes["x"]["max_abs"] < 50 and axes["y"]["max_abs"] < 50   # nm
    assert axes["z"]["mae"] < 0.3                                     # um
    assert read_image(tmp_path / "demo" / "hologram-0000.tif").shape == (1024, 1024)
    html = (tmp_path / "demo" / "report.html").read_text()
    assert "data:image/png;base64" in html
    res = run(runner, ["report", str(tmp_path / "demo" / "poses.csv"), "--out",
                       str(tmp_path / "rep"), "--truth", str(tmp_path / "demo" / "truth.csv"),
                       "--json"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "rep" / "report.html").exists()
