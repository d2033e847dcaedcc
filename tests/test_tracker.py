"""The tracker: every frame of a stream, mostly from the lobes alone, the code re-read; losing
and finding the pattern; a ground-truth-free check on two overlapping regions; the CLI."""
from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest
from click.testing import CliRunner

import holopose as hp
from holopose.cli.main import cli
from holopose.demo import lissajous_poses
from holopose.pose import measure_pose
from holopose.track import CsvSink, PoseServer, SimulatedSource, Tracker, read_poses, run_tracking
from holopose.track.priority import fifo_refusal
from holopose.track.stream import iter_stream

SETUP = hp.SetUp.default()
SMALL = SETUP.replace(shape=(768, 768))   # 52 periods: enough for the 12-bit code


def _frames(setup, poses, seed=0):
    return [hp.simulate_hologram(setup, p, seed=seed + k) for k, p in enumerate(poses)]


def test_tracks_a_lissajous_path_with_rereads():
    poses = lissajous_poses(200)[:24]
    tracker = Tracker(SMALL, reread_every=8)
    out = [tracker.update(f) for f in _frames(SMALL, poses)]
    modes = [r.mode for r in out]
    assert modes[:2] == ["acquire", "acquire"]          # the second gives the velocity
    assert modes.count("track") >= 15 and modes.count("reread") >= 2, modes
    assert all(r.decoded for r in out)
    dx = [abs(r.x_um - p.x_um) for r, p in zip(out, poses)]
    dy = [abs(r.y_um - p.y_um) for r, p in zip(out, poses)]
    dz = [abs(r.z_um - p.z_um) for r, p in zip(out, poses)]
    da = [abs(math.remainder(r.alpha_rad - p.alpha_rad, 2 * math.pi)) for r, p in zip(out, poses)]
    assert max(dx + dy) < 0.02 and max(dz) < 0.3 and max(da) < 1e-4
    # every frame's tilt (the path's 1 and -0.5 mrad) from its phase ramp, within its sigma
    for r, p in zip(out, poses):
        assert 0 < r.sigma_tilt_rad < 1e-5
        assert abs(r.beta_rad - p.beta_rad) < 3 * r.sigma_tilt_rad
        assert abs(r.gamma_rad - p.gamma_rad) < 3 * r.sigma_tilt_rad
    assert tracker.rereads_corrected == 0
    rec = out[5].to_record()
    assert set(rec) == set(hp.track.POSE_COLUMNS) and rec["decoded"] == 1


def test_lost_pattern_then_reacquired():
    poses = lissajous_poses(200)[:10]
    frames = _frames(SMALL, poses, seed=40)
    blank = np.zeros_like(frames[0])
    bare = hp.simulate_hologram(SMALL, hp.Pose(x_um=-4_000.0, y_um=-4_000.0, z_um=5.0), seed=3)
    frames[4], frames[5] = blank, bare
    tracker = Tracker(SMALL, reread_every=0)
    out = [tracker.update(f) for f in frames]
    assert [r.decoded for r in out] == [True] * 4 + [False, False] + [True] * 4
    assert out[4].mode == out[5].mode == "lost" and math.isnan(out[4].x_um) and out[5].note
    assert out[6].mode == "acquire"
    assert all(abs(r.x_um - p.x_um) < 0.02 for r, p in zip(out[6:], poses[6:]))
    with pytest.raises(ValueError, match="768 x 768"):
        tracker.update(frames[0][:512, :512])


def test_two_overlapping_regions_differ_by_their_pixel_offset():
    """Without any truth: two 768 x 768 windows of one 1024 x 1024 frame measure absolute
    positions that differ exactly by the windows' offset, rotated into the pattern frame."""
    pose = hp.Pose(x_um=61_234.5, y_um=38_765.4, z_um=-33.0, alpha_rad=0.9, beta_rad=0.001,
                   gamma_rad=-0.002)
    frame = hp.simulate_hologram(SETUP, pose, seed=11)
    dr, dc = 96, 160
    # the set-up's curvature is centred on the full frame: each window says where it lies
    assert SETUP.curvature_per_um
    a = measure_pose(frame[:768, :768], SETUP, origin_px=(0, 0))
    b = measure_pose(frame[dr:dr + 768, dc:dc + 768], SETUP, origin_px=(dr, dc))
    assert a.decoded and b.decoded, (a.reason, b.reason)
    ca, sa = math.cos(a.alpha_rad), math.sin(a.alpha_rad)
    xc, yc = dc * SETUP.pixel_um, dr * SETUP.pixel_um
    expected = (ca * xc + sa * yc, -sa * xc + ca * yc)
    assert abs((b.x_um - a.x_um) - expected[0]) < 0.01
    assert abs((b.y_um - a.y_um) - expected[1]) < 0.01
    assert abs(b.z_um - a.z_um) < 0.2


def test_stream_through_sinks_and_live_server(tmp_path):
    poses = lissajous_poses(200)[:6]
    source = SimulatedSource(SMALL, poses, seed=2)
    received: list[dict] = []

    def client(address):
        for rec in iter_stream(*address, timeout_s=60.0):
            received.append(rec)
            if len(received) == len(poses):
                return
    with PoseServer() as server, CsvSink(tmp_path / "poses.csv") as sink:
        assert server.address[0] == "127.0.0.1"
        reader = threading.Thread(target=client, args=(server.address,), daemon=True)
        reader.start()
        server.wait_for_clients(1, timeout_s=20.0)
        summary = run_tracking(source, Tracker(SMALL), sinks=[sink], publishers=[server],
                               progress=False)
        reader.join(timeout=60.0)
    assert summary["frames"] == 6 and summary["counts"]["lost"] == 0
    table = read_poses(tmp_path / "poses.csv")
    assert list(table["frame"]) == list(range(6)) and table["decoded"].all()
    assert [r["frame"] for r in received] == list(range(6))
    assert abs(received[3]["x_um"] - poses[3].x_um) < 0.02


def test_cli_pose_and_track(tmp_path):
    runner = CliRunner()
    pose = hp.Pose(x_um=12_345.6, y_um=65_432.1, z_um=20.0, alpha_rad=-1.2)
    frame = hp.simulate_hologram(SMALL, pose, seed=8)
    path = tmp_path / "frame.tif"
    hp.io.write_image(path, frame)
    res = runner.invoke(cli, ["pose", str(path), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output.strip().splitlines()[-1])
    assert rec["decoded"] and abs(rec["x_um"] - pose.x_um) < 0.02
    assert abs(rec["z_um"] - pose.z_um) < 0.2 and rec["z_method"] == "talbot"
    stack = np.stack(_frames(SMALL, lissajous_poses(200)[:5], seed=9))
    stack[2, :10] = 0                               # still a frame
    hp.io.write_image(tmp_path / "stack.tif", stack)
    bad = np.stack([stack[0][:512, :512]])
    out = tmp_path / "poses.csv"
    res = runner.invoke(cli, ["track", str(tmp_path / "stack.tif"), "--out", str(out),
                              "--realtime-priority", "5", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["frames"] == 5
    assert summary["realtime"] == (fifo_refusal() == "")     # else a warning said why
    table = read_poses(out)
    assert table["decoded"].sum() == 5
    res = runner.invoke(cli, ["track", str(tmp_path / "stack.tif"), "--out", str(out)])
    assert res.exit_code != 0 and "exists" in res.output
    np.save(tmp_path / "mixed.npy", np.concatenate([stack[:2], np.zeros((1, 768, 768),
                                                                        np.uint8)]))
    del bad
    res = runner.invoke(cli, ["track", str(tmp_path / "mixed.npy"), "--out",
                              str(tmp_path / "m.jsonl"), "--json"])
    assert res.exit_code == 0, res.output
    lines = (tmp_path / "m.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["format"] == hp.track.FORMAT and len(lines) == 4
    assert json.loads(lines[3])["mode"] == "lost"


def test_a_corrupt_or_odd_frame_is_reported_and_skipped(tmp_path):
    from holopose.track import Frame
    poses = lissajous_poses(200)[:4]
    images = _frames(SMALL, poses, seed=60)
    frames = [Frame(0, 0.0, images[0], ""), Frame(1, 0.04, None, "frame 1: bad TIFF page"),
              Frame(2, 0.08, images[1][:512, :512], ""), Frame(3, 0.12, images[2], ""),
              Frame(4, 0.16, images[3], "")]
    with CsvSink(tmp_path / "p.csv") as sink:
        summary = run_tracking(frames, Tracker(SMALL), sinks=[sink], progress=False)
    table = read_poses(tmp_path / "p.csv")
    assert list(table["mode"][:3]) == ["acquire", "error", "error"]
    assert "bad TIFF page" in table["note"][1] and "512 x 512" in table["note"][2]
    assert table["decoded"][[0, 3, 4]].all() and summary["counts"]["error"] == 2


def test_fast_jumps_are_measured_absolutely():
    """Four frames per Lissajous loop: 20 um and 40 um jumps between frames. The tracker must
    not trust its prediction (a period or a Talbot branch away) and measures every frame."""
    poses = lissajous_poses(4)
    tracker = Tracker(SMALL)
    out = [tracker.update(f) for f in _frames(SMALL, poses, seed=70)]
    assert [r.mode for r in out] == ["acquire"] * 4
    assert all(abs(r.x_um - p.x_um) < 0.02 and abs(r.z_um - p.z_um) < 0.3
               for r, p in zip(out, poses))
