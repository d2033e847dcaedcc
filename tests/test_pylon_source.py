"""The Basler pylon source (``pylon:``) on pylon's emulated cameras (``PYLON_CAMEMU``): a
simulated trajectory written to a folder, streamed by the emulated camera bit for bit and
tracked by ``holopose track``; feature errors, Mono16, the serial, block-id drops and the
camera's release.

The emulated camera streams the images of a folder (``TestImageSelector=Off``,
``ImageFileMode=On``, ``ImageFilename=FOLDER``) in the files' lexicographic order, as they are
when their size is the ROI's (8- or 16-bit PNG or TIFF; a 16-bit file is shifted to the pixel
format's depth, an 8-bit one shifted up). Its timestamps are 0: the tests that check camera
time give the grab results their own.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("pypylon", reason="pypylon is not installed (pip install holopose[pylon]): "
                    "the pylon source's tests run on its camera emulation")

import holopose as hp  # noqa: E402
from holopose.cli.main import cli  # noqa: E402
from holopose.io import write_image  # noqa: E402
from holopose.track import (CsvSink, PylonSource, SimulatedSource, Tracker,  # noqa: E402
                            open_source, read_poses, run_tracking)
from holopose.track.sources import _block_steps  # noqa: E402
from holopose.track.trajectory import lissajous_poses  # noqa: E402

SMALL = hp.SetUp.default().replace(shape=(768, 768))   # as tests/test_tracker.py
FRAMES = 8


@pytest.fixture(scope="module", autouse=True)
def _emulated_cameras():
    # pylon reads PYLON_CAMEMU when it enumerates: two emulated cameras, 0815-0000 and -0001.
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYLON_CAMEMU", "2")
        yield


def _file_spec(folder, shape, pixel_format="Mono8", serial="", **more):
    query = {"TestImageSelector": "Off", "ImageFileMode": "On",
             "ImageFilename": os.fspath(folder), "Width": shape[1], "Height": shape[0],
             "OffsetX": 0, "OffsetY": 0, "PixelFormat": pixel_format, **more}
    return f"pylon:{serial}?" + "&".join(f"{k}={v}" for k, v in query.items())


@pytest.fixture(scope="module")
def trajectory(tmp_path_factory):
    """(folder, poses, images): a short Lissajous path of 768 x 768 holograms as PNG files."""
    folder = tmp_path_factory.mktemp("pylon-frames")
    poses = lissajous_poses(200)[:FRAMES]
    images = [f.image for f in SimulatedSource(SMALL, poses, seed=3)]
    for k, image in enumerate(images):
        write_image(folder / f"frame{k:03d}.png", image)   # the camera reads them by name
    return folder, poses, images


def _assert_matches_truth(table, poses, rows):
    for k in rows:
        p = poses[k]
        assert table["decoded"][k] and table["frame"][k] == k
        assert abs(table["x_um"][k] - p.x_um) < 0.02 and abs(table["y_um"][k] - p.y_um) < 0.02
        assert abs(table["z_um"][k] - p.z_um) < 0.3
        assert abs(math.remainder(table["alpha_rad"][k] - p.alpha_rad, 2 * math.pi)) < 1e-4


def test_the_emulated_camera_streams_the_folder_bit_for_bit(trajectory):
    folder, _, images = trajectory
    src = open_source(_file_spec(folder, (768, 768), frames=FRAMES + 2))
    assert src.serial == "0815-0000" and src.frames == FRAMES + 2   # the first camera
    frames = list(src)
    assert [f.index for f in frames] == list(range(FRAMES + 2)) and all(f.ok for f in frames)
    for f in frames:        # and round again from the first file
        assert f.image.dtype == np.uint8 and np.array_equal(f.image, images[f.index % FRAMES])
    times = [f.t_s for f in frames]
    assert times[0] == 0.0 and all(b > a for a, b in zip(times, times[1:]))
    assert src.dropped == 0 and not src.is_open


def test_holopose_track_follows_the_trajectory_through_the_camera(trajectory, tmp_path):
    folder, poses, _ = trajectory
    out = tmp_path / "poses.csv"
    res = CliRunner().invoke(cli, ["track", _file_spec(folder, (768, 768), frames=FRAMES),
                                   "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["frames"] == FRAMES and summary["counts"]["error"] == 0
    table = read_poses(out)
    assert list(table["mode"][:2]) == ["acquire", "acquire"]
    assert list(table["mode"]).count("track") >= FRAMES - 3
    _assert_matches_truth(table, poses, range(FRAMES))


class _Result:
    """A grab result whose block id and timestamp the test chooses (the rest is pylon's)."""

    def __init__(self, result, block_id, ticks, ok=True):
        self._result, self._block_id, self._ticks, self._ok = result, block_id, ticks, ok

    def GetBlockID(self):
        return self._block_id

    def GetTimeStamp(self):
        return self._ticks

    def GrabSucceeded(self):
        return self._ok and self._result.GrabSucceeded()

    def GetErrorDescription(self):
        return "The buffer was incompletely grabbed (test)" if not self._ok else ""

    def GetErrorCode(self):
        return 0xE1000014 if not self._ok else 0

    def __getattr__(self, name):
        return getattr(self._result, name)


def _lose(src, lost, failed=(), tick_ns=10_000_000):
    """Make ``src`` lose the grab results of the block ids ``lost`` (released unseen) and see
    those of ``failed`` as failed grabs; every result gets the timestamp (block id + 1) x
    tick_ns (a camera's timestamp; 0 means none)."""
    real = src._retrieve
    seen = {"n": 0, "cameras": []}

    def retrieve(camera):
        seen["cameras"].append(camera)
        while True:
            result = real(camera)
            if result is None:
                return None
            block = seen["n"]
            seen["n"] += 1
            if block in lost:
                result.Release()
                continue
            return _Result(result, block, (block + 1) * tick_ns, ok=block not in failed)

    src._retrieve = retrieve
    return seen


def test_a_gap_in_the_block_ids_is_counted_and_tracked_across(trajectory, tmp_path):
    folder, poses, images = trajectory
    src = open_source(_file_spec(folder, (768, 768), frames=FRAMES))
    _lose(src, lost={3, 4})
    with CsvSink(tmp_path / "p.csv") as sink:
        summary = run_tracking(src, Tracker(SMALL), sinks=[sink], progress=False)
    assert src.dropped == 2 and summary["frames"] == FRAMES
    assert summary["counts"]["error"] == 2 and not src.is_open
    table = read_poses(tmp_path / "p.csv")
    assert list(table["frame"]) == list(range(FRAMES))
    assert list(table["mode"][3:5]) == ["error", "error"]
    assert all(n.startswith("dropped: frame") and "block ids 2 to 5" in n
               for n in table["note"][3:5])
    # camera time: 10 ms a block id, the lost ones in between
    assert np.allclose(table["t_s"], 0.01 * np.arange(FRAMES), atol=1e-12)
    _assert_matches_truth(table, poses, [0, 1, 2, 5, 6, 7])


def test_a_failed_grab_is_an_error_frame_and_the_stream_goes_on(tmp_path):
    rng = np.random.default_rng(5)
    images = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(3)]
    for k, image in enumerate(images):
        write_image(tmp_path / f"f{k}.png", image)
    src = open_source(_file_spec(tmp_path, (48, 64), frames=3))
    _lose(src, lost=(), failed={1}, tick_ns=1_000)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2] and src.dropped == 0
    assert frames[1].image is None and "failed grab" in frames[1].error
    assert "incompletely grabbed" in frames[1].error and "0xe1000014" in frames[1].error
    assert np.array_equal(frames[2].image, images[2]) and frames[2].t_s == pytest.approx(2e-6)


def test_block_ids_that_wrap_or_restart():
    assert _block_steps(None, 7) == 1 and _block_steps(7, 8) == 1 and _block_steps(7, 10) == 3
    assert _block_steps(65535, 1) == 1 and _block_steps(65534, 2) == 3   # GigE Vision 1 ids
    assert _block_steps(100, 5) == 1 and _block_steps(8, 8) == 1          # a restart: no drop
    assert _block_steps(7, 2 ** 64 - 1) == 1                              # no block id


def test_mono16_and_mono12_frames_are_uint16(tmp_path):
    rng = np.random.default_rng(6)
    images = [rng.integers(0, 65536, (48, 64), dtype=np.uint16) for _ in range(2)]
    for k, image in enumerate(images):
        write_image(tmp_path / f"f{k}.tif", image)
    frames = list(open_source(_file_spec(tmp_path, (48, 64), "Mono16", frames=2)))
    assert all(f.image.dtype == np.uint16 and np.array_equal(f.image, images[f.index])
               for f in frames)
    # Mono12: the camera's 12-bit DN (the emulation takes the file's top 12 bits)
    frames = list(open_source(_file_spec(tmp_path, (48, 64), "Mono12", frames=2)))
    assert all(f.image.dtype == np.uint16 and np.array_equal(f.image, images[f.index] >> 4)
               for f in frames)


@pytest.mark.parametrize("query, words", [
    ("ExposureTme=500", ["no feature 'ExposureTme'", "did you mean ExposureTime"]),
    ("Width=99999", ["Width='99999'", "1..4096"]),
    ("ExposureTime=1e9", ["ExposureTime='1e9'", "1..1e+07 us"]),
    ("Gain=loud", ["Gain='loud'", "is not a number in 0..48 dB"]),
    ("PixelFormat=Mono9", ["PixelFormat='Mono9'", "Mono8, Mono10, Mono12, Mono16"]),
    ("PixelFormat=RGB8Packed", ["RGB8Packed is not grey", "give PixelFormat=Mono8",
                                "offers Mono8, Mono10, Mono12, Mono16"]),
    ("SensorWidth=640", ["feature SensorWidth is read-only"]),
    ("ReverseX=maybe", ["ReverseX='maybe' is not a boolean"]),
])
def test_a_bad_feature_is_refused_before_grabbing(query, words):
    src = open_source(f"pylon:0815-0001?{query}")
    with pytest.raises(ValueError) as info:
        next(iter(src))
    message = str(info.value)
    assert "pylon camera 0815-0001" in message and all(w in message for w in words), message
    assert not src.is_open


def test_features_are_set_in_order_and_typed():
    # Given order, OffsetX=3500 would exceed the 1024 px wide ROI's largest offset (3072).
    src = open_source("pylon:?OffsetX=3500&OffsetY=8&ReverseX=false&Width=512&Height=64"
                      "&TestImageSelector=Testimage1&ImageFileMode=Off&PixelFormat=Mono8"
                      "&ExposureTime=250.5&frames=2&timeout_s=2")
    assert [n for n, _ in src.features][:5] == ["PixelFormat", "Width", "Height", "OffsetX",
                                                "OffsetY"]
    assert src.frames == 2 and src.timeout_s == 2.0
    frames = list(src)
    assert [f.image.shape for f in frames] == [(64, 512)] * 2
    with pytest.raises(ValueError, match="frames must be None or an integer >= 1"):
        PylonSource(frames=0)
    with pytest.raises(ValueError, match="parameter timeout_s='soon' is not a number"):
        open_source("pylon:?timeout_s=soon")


def test_a_camera_that_cannot_be_opened_is_refused_in_words(monkeypatch):
    from pypylon import genicam, pylon

    def busy(camera):
        raise genicam.RuntimeException("The device is controlled by another application. "
                                       ": RuntimeException thrown (test)")
    monkeypatch.setattr(pylon.InstantCamera, "Open", busy)
    src = open_source("pylon:0815-0001")
    with pytest.raises(OSError, match=r"cannot open pylon camera 0815-0001 \(Emulation\): "
                                      r"The device is controlled by another application"):
        next(iter(src))
    assert not src.is_open


def test_the_serial_chooses_the_camera():
    assert PylonSource("0815-0001").serial == "0815-0001"
    assert open_source("pylon:").serial == "0815-0000"
    with pytest.raises(ValueError, match=r"no pylon camera with serial '4711'; pylon finds "
                                         r"0815-0000 \(Emulation\), 0815-0001 \(Emulation\)"):
        open_source("pylon:4711")


def test_the_camera_is_released_on_keyboard_interrupt_and_early_stops(tmp_path):
    write_image(tmp_path / "f0.png", np.arange(48 * 64, dtype=np.uint16).reshape(48, 64)
                .astype(np.uint8))
    src = open_source(_file_spec(tmp_path, (48, 64)))      # frames=None: until stopped
    seen = _lose(src, lost=())

    class Interrupting:
        def write(self, record):
            if record["frame"] == 2:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tracking(src, Tracker(SMALL.replace(shape=(48, 64))), sinks=[Interrupting()],
                     progress=False)
    camera = seen["cameras"][-1]
    assert not src.is_open and not camera.IsGrabbing() and not camera.IsPylonDeviceAttached()
    frames = iter(src)                       # a consumer that stops after one frame
    assert next(frames).ok and src.is_open
    frames.close()
    camera = seen["cameras"][-1]
    assert not src.is_open and not camera.IsGrabbing() and not camera.IsPylonDeviceAttached()
