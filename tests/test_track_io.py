"""Stream I/O of holopose.track: frame sources, pose sinks, truth files."""
import importlib.util
import io
import json
import math
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest
import tifffile
from PIL import Image

import holopose as hp
from holopose.demo import lissajous_poses
from holopose.track.records import FORMAT, POSE_COLUMNS, TRUTH_COLUMNS, blank_record
from holopose.track.sinks import (CsvSink, JsonLinesSink, read_poses, read_truth,
                                  write_truth)
from holopose.track.sources import (ArraySource, CameraSource, FolderSource, Frame,
                                    SimulatedSource, TiffStackSource, VideoSource, natural_key,
                                    open_source)

SHAPE = (64, 64)


def frame_image(k: int, shape=SHAPE, dtype=np.uint16) -> np.ndarray:
    """A small image that says which frame it is."""
    rng = np.random.default_rng(k)
    img = rng.integers(0, 1000, size=shape).astype(dtype)
    img[0, 0] = k
    return img


def corrupt_tiff_page(path: Path, page: int) -> None:
    with tifffile.TiffFile(path) as tif:
        offset = tif.pages[page].dataoffsets[0]
        count = tif.pages[page].databytecounts[0]
    with open(path, "r+b") as fh:
        fh.seek(offset)
        fh.write(b"\xff" * count)


# --------------------------------------------------------------------------- TIFF stacks
def test_tiff_stack_page_by_page_with_a_corrupt_page(tmp_path):
    p = tmp_path / "stack.tif"
    stack = np.stack([frame_image(k) for k in range(4)])
    tifffile.imwrite(p, stack, compression="zlib", photometric="minisblack")
    corrupt_tiff_page(p, 2)
    src = TiffStackSource(p, fps=10.0)
    assert len(src) == 4
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    bad = frames[2]
    assert bad.image is None and not bad.ok and "page 2" in bad.error
    for k in (0, 1, 3):
        assert frames[k].ok and frames[k].error == ""
        assert frames[k].image.dtype == np.uint16
        assert np.array_equal(frames[k].image, stack[k])
    assert [f.index for f in src] == [0, 1, 2, 3]  # a second pass starts again


def test_tiff_stack_wrong_size_page_names_both_shapes(tmp_path):
    p = tmp_path / "mixed.tif"
    with tifffile.TiffWriter(p) as tw:
        tw.write(frame_image(0), photometric="minisblack")
        tw.write(frame_image(1, shape=(32, 48)), photometric="minisblack")
        tw.write(frame_image(2), photometric="minisblack")
    frames = list(TiffStackSource(p))
    assert frames[0].ok and frames[2].ok
    assert frames[1].image is None
    assert frames[1].error == "frame 1 is 32 x 48, the stream's frames are 64 x 64"


def test_colour_pages_become_grey(tmp_path):
    rng = np.random.default_rng(3)
    colour = rng.integers(0, 256, size=(2, 16, 16, 3), dtype=np.uint8)
    grey_as_rgb = np.repeat(frame_image(1, (16, 16), np.uint8)[None, ..., None], 3, axis=-1)
    p = tmp_path / "rgb.tif"
    with tifffile.TiffWriter(p) as tw:
        tw.write(colour[0], photometric="rgb")
        tw.write(grey_as_rgb[0], photometric="rgb")
    a, b = list(TiffStackSource(p))
    assert a.image.dtype == np.float32
    np.testing.assert_allclose(a.image, colour[0].mean(axis=-1), rtol=1e-6)
    # Identical channels: the grey levels come back unchanged, with their dtype.
    assert b.image.dtype == np.uint8 and np.array_equal(b.image, grey_as_rgb[0, ..., 0])


def test_tiff_source_refuses_what_is_not_a_tiff(tmp_path):
    p = tmp_path / "fake.tif"
    p.write_bytes(b"not a tiff at all")
    with pytest.raises(ValueError, match="TIFF"):
        TiffStackSource(p)
    with pytest.raises(FileNotFoundError):
        TiffStackSource(tmp_path / "missing.tif")
    with pytest.raises(ValueError, match="fps"):
        TiffStackSource(p, fps=0)


# --------------------------------------------------------------------------- folders
def test_natural_sort_key():
    names = ["frame10.png", "frame2.png", "Frame1.png", "frame1b.png", "frame100.png"]
    assert sorted(names, key=natural_key) == ["Frame1.png", "frame1b.png", "frame2.png",
                                              "frame10.png", "frame100.png"]


def test_folder_natural_order_errors_and_shapes(tmp_path):
    for k in (1, 2, 10, 11):
        Image.fromarray(frame_image(k, dtype=np.uint8)).save(tmp_path / f"frame{k}.png")
    np.save(tmp_path / "frame20.npy", frame_image(20))
    (tmp_path / "frame3.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")   # corrupt
    Image.fromarray(frame_image(4, (32, 32), np.uint8)).save(tmp_path / "frame4.png")
    (tmp_path / "notes.txt").write_text("not an image")                     # not taken
    (tmp_path / ".hidden.png").write_bytes(b"junk")                          # not taken
    src = FolderSource(tmp_path)
    assert [p.name for p in src.paths] == ["frame1.png", "frame2.png", "frame3.png",
                                           "frame4.png", "frame10.png", "frame11.png",
                                           "frame20.npy"]
    frames = list(src)
    assert len(frames) == len(src) == 7
    good = [f for f in frames if f.ok]
    assert [int(f.image[0, 0]) for f in good] == [1, 2, 10, 11, 20]
    assert frames[2].image is None and "frame3.png" in frames[2].error
    assert frames[3].image is None
    assert "frame 3 is 32 x 32, the stream's frames are 64 x 64" in frames[3].error
    assert frames[6].image.dtype == np.uint16  # as stored
    only_tens = FolderSource(tmp_path, pattern="frame1?.png")
    assert [p.name for p in only_tens.paths] == ["frame10.png", "frame11.png"]


def test_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="no image file"):
        FolderSource(tmp_path)
    with pytest.raises(FileNotFoundError):
        FolderSource(tmp_path / "nope")


# --------------------------------------------------------------------------- arrays
def test_array_source_from_memory_and_npy(tmp_path):
    stack = np.stack([frame_image(k) for k in range(3)])
    frames = list(ArraySource(stack, fps=5.0))
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.2, 0.4])
    assert all(np.array_equal(f.image, stack[f.index]) for f in frames)
    np.save(tmp_path / "s.npy", stack)
    src = ArraySource(tmp_path / "s.npy")
    assert isinstance(src.array, np.memmap) and len(src) == 3
    frames = list(src)
    assert all(np.array_equal(f.image, stack[f.index]) and f.image.dtype == np.uint16
               for f in frames)
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        ArraySource(stack[0])
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="object arrays are refused"):
        ArraySource(tmp_path / "obj.npy")


# --------------------------------------------------------------------------- video
def test_video_source_round_trip(tmp_path):
    pytest.importorskip("av")
    iio = pytest.importorskip("imageio.v3")
    stack = np.stack([frame_image(k, dtype=np.uint8) for k in range(5)])
    p = tmp_path / "clip.mkv"
    # ffv1 in grey is lossless: the frames must come back exactly.
    iio.imwrite(p, stack, plugin="pyav", codec="ffv1", fps=10, in_pixel_format="gray",
                out_pixel_format="gray")
    src = VideoSource(p)
    assert src.fps == pytest.approx(10.0)
    frames = list(src)
    assert len(frames) == 5 and all(f.ok for f in frames)
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert frames[0].image.dtype == np.uint8
    assert all(np.array_equal(f.image, stack[f.index]) for f in frames)
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="video"):
        VideoSource(bad)


def test_video_source_without_the_package(tmp_path, monkeypatch):
    real = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        if name in ("av", "imageio_ffmpeg"):
            return None
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    p = tmp_path / "clip.mp4"
    p.write_bytes(b"\x00")
    with pytest.raises(ImportError, match=r"pip install holopose\[video\]"):
        VideoSource(p)


# --------------------------------------------------------------------------- simulation
@pytest.fixture
def tiny_setup() -> hp.SetUp:
    return hp.SetUp.default().replace(shape=(128, 128))


def test_simulated_source_matches_simulate_hologram(tiny_setup):
    poses = lissajous_poses(3)
    src = SimulatedSource(tiny_setup, poses, seed=7, fps=50.0)
    assert len(src) == 3 and src.truth == poses
    frames = list(src)
    assert [f.t_s for f in frames] == pytest.approx([0.0, 0.02, 0.04])
    for f, pose in zip(frames, poses):
        assert f.ok and f.image.dtype == np.uint8 and f.image.shape == (128, 128)
        expected = hp.simulate_hologram(tiny_setup, pose, seed=7 + f.index)
        assert np.array_equal(f.image, expected)
    again = list(SimulatedSource(tiny_setup, poses, seed=7, realtime=True, fps=1000.0))
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, again))
    with pytest.raises(ValueError, match="poses is empty"):
        SimulatedSource(tiny_setup, [])
    with pytest.raises(TypeError, match="Pose"):
        SimulatedSource(tiny_setup, [(0, 0, 0)])


# --------------------------------------------------------------------------- open_source
def test_open_source_dispatch(tmp_path, tiny_setup):
    stack = np.stack([frame_image(k) for k in range(2)])
    tifffile.imwrite(tmp_path / "s.tif", stack)
    np.save(tmp_path / "s.npy", stack)
    folder = tmp_path / "imgs"
    folder.mkdir()
    Image.fromarray(frame_image(0, dtype=np.uint8)).save(folder / "a.png")
    assert isinstance(open_source(str(tmp_path / "s.tif")), TiffStackSource)
    assert isinstance(open_source(tmp_path / "s.npy"), ArraySource)
    assert isinstance(open_source(str(folder)), FolderSource)
    assert open_source(str(tmp_path / "s.tif"), fps=5.0).fps == 5.0
    sim = open_source("sim:lissajous?frames=3&seed=1&noise=0", setup=tiny_setup)
    assert isinstance(sim, SimulatedSource)
    assert len(sim) == 3 and sim.seed == 1 and sim.noise is False
    assert sim.truth == lissajous_poses(3) and sim.setup is tiny_setup
    with pytest.raises(ValueError, match="sim:lissajous"):
        open_source("sim:spiral")
    with pytest.raises(ValueError, match="unknown parameter 'speed'"):
        open_source("sim:lissajous?speed=3")
    with pytest.raises(ValueError, match="not an integer"):
        open_source("sim:lissajous?frames=many")
    for bad in ("holograms.xyz", "nothing-here", ""):
        with pytest.raises(ValueError, match="expected"):
            open_source(bad)
    with pytest.raises(ValueError, match=r"camera:PATH\.cti"):
        open_source("camera:")


# --------------------------------------------------------------------------- camera
def test_camera_source_arguments_and_missing_package(tmp_path, monkeypatch):
    cti = tmp_path / "producer.cti"
    cti.write_bytes(b"")
    with pytest.raises(ValueError, match=r"\.cti"):
        CameraSource(tmp_path / "producer.dll")
    with pytest.raises(FileNotFoundError):
        CameraSource(tmp_path / "missing.cti")
    for kwargs, match in (({"device_index": -1}, "device_index"), ({"frames": 0}, "frames"),
                          ({"timeout_s": 0}, "timeout_s"), ({"max_timeouts": 0},
                                                            "max_timeouts")):
        with pytest.raises(ValueError, match=match):
            CameraSource(cti, **kwargs)
    monkeypatch.setitem(sys.modules, "harvesters", None)   # import harvesters fails
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(ImportError, match=r"pip install holopose\[camera\]"):
        CameraSource(cti)
    with pytest.raises(ImportError, match=r"holopose\[camera\]"):
        open_source(f"camera:{cti}?device=0&frames=5")


class _FakeComponent:
    def __init__(self, image):
        self.data = image.ravel()
        self.height, self.width = image.shape


class _FakeBuffer:
    def __init__(self, log, image, t_ns):
        self.payload = types.SimpleNamespace(components=[_FakeComponent(image)])
        self.timestamp_ns = t_ns
        self._log = log

    def queue(self):
        self._log.append("queue")


class _FakeAcquirer:
    def __init__(self, log, script):
        self._log, self._script = log, list(script)

    def start(self):
        self._log.append("start")

    def try_fetch(self, timeout):
        item = self._script.pop(0)
        return None if item is None else _FakeBuffer(self._log, *item)

    def stop(self):
        self._log.append("stop")

    def destroy(self):
        self._log.append("destroy")


def _fake_harvesters(log, script, n_devices=1):
    class Harvester:
        def __init__(self):
            self.device_info_list = []

        def add_file(self, path):
            log.append(("add_file", Path(path).name))

        def update(self):
            self.device_info_list = [object()] * n_devices

        def create(self, index):
            log.append(("create", index))
            return _FakeAcquirer(log, script)

        def reset(self):
            log.append("reset")

    core = types.ModuleType("harvesters.core")
    core.Harvester = Harvester
    pkg = types.ModuleType("harvesters")
    pkg.core = core
    return pkg, core


def test_camera_source_frame_loop_with_a_fake_harvesters(tmp_path, monkeypatch):
    cti = tmp_path / "producer.cti"
    cti.write_bytes(b"")
    log: list = []
    t0 = 5_000_000_000
    script = [(frame_image(0), t0), None, (frame_image(2), t0 + 40_000_000),
              (frame_image(3, (32, 32)), t0 + 80_000_000), (frame_image(4), t0 + 120_000_000),
              (frame_image(5), t0 + 160_000_000)]
    pkg, core = _fake_harvesters(log, script)
    monkeypatch.setitem(sys.modules, "harvesters", pkg)
    monkeypatch.setitem(sys.modules, "harvesters.core", core)
    src = CameraSource(cti, 0, frames=5, timeout_s=0.5)
    frames = list(src)
    assert len(frames) == 5
    assert frames[0].ok and np.array_equal(frames[0].image, frame_image(0))
    assert frames[1].image is None and "within 0.5 s" in frames[1].error
    assert frames[2].ok and frames[2].t_s == pytest.approx(0.04)
    assert frames[3].error == "frame 3 is 32 x 32, the stream's frames are 64 x 64"
    assert frames[4].ok and frames[4].t_s == pytest.approx(0.12)
    assert log[:3] == [("add_file", "producer.cti"), ("create", 0), "start"]
    assert log.count("queue") == 4                    # every fetched buffer went back
    assert log[-3:] == ["stop", "destroy", "reset"]   # camera released at the end

    log.clear()
    script[:] = [(frame_image(k), t0 + k) for k in range(3)]
    for f in CameraSource(cti):       # the consumer stops early: the camera is released too
        break
    assert log[-3:] == ["stop", "destroy", "reset"]

    log.clear()
    script[:] = [None, None, None]
    frames = list(CameraSource(cti, max_timeouts=3))  # a camera that stopped ends the stream
    assert len(frames) == 3 and all(f.image is None for f in frames)

    with pytest.raises(ValueError, match="lists 1 device"):
        list(CameraSource(cti, device_index=3))


# --------------------------------------------------------------------------- sinks
def sample_records(n: int = 4) -> list[dict]:
    out = []
    for k in range(n):
        if k == 2:
            out.append(blank_record(k, k * 0.04, "lost", note='no pattern, "dark" frame'))
            out[-1].update(seq=2, frames_dropped=4)
            continue
        out.append({"frame": k, "t_s": k * 0.04, "x_um": 55000.123456 + k,
                    "y_um": np.float64(-12.5), "z_um": 3.25 * k, "alpha_rad": 0.05,
                    "beta_rad": 0.0123 - 1e-4 * k, "gamma_rad": -0.004, "decoded": np.int64(1),
                    "mode": "acquire" if k == 0 else "track", "sigma_xy_um": 0.01,
                    "sigma_z_um": 0.2, "sigma_tilt_rad": 5e-6, "z_chi2_dof": 2.5,
                    "z_pairs": 8 if k == 0 else 4, "z_ambiguous": 0, "time_ms": 12.0,
                    "note": "", "seq": k, "frames_dropped": 2 * k,
                    "innovation_xy_um": math.nan if k == 0 else 0.25 * k,
                    "innovation_z_um": -0.5, "remeasure": "start" if k == 0 else ""})
    return out


def _older_file(path, fmt: str, cols: list[str], rec: dict) -> None:
    """A pose CSV of an older format: its columns only, one record."""
    row = ",".join("" if c == "note" else str(rec[c]) for c in cols)
    path.write_text(f"# {fmt}\n# units: x_um=um\n" + ",".join(cols) + "\n" + row + "\n")


def test_pose_files_of_format_1_read_with_nan_tilts(tmp_path):
    """holopose 0.1 wrote holopose-poses-1 files without the tilt columns (nor the Z-fit
    columns of -3): they still read, those NaN; a file of an unknown format is refused by
    name."""
    from holopose.track.records import OPTIONAL_COLUMNS, TILT_COLUMNS
    old_cols = [c for c in POSE_COLUMNS if c not in OPTIONAL_COLUMNS]
    rec = sample_records(1)[0]
    _older_file(tmp_path / "old.csv", "holopose-poses-1", old_cols, rec)
    table = read_poses(tmp_path / "old.csv")
    assert list(table) == list(POSE_COLUMNS)
    assert table["x_um"][0] == pytest.approx(rec["x_um"])
    assert all(math.isnan(table[c][0]) for c in TILT_COLUMNS)
    head = {"format": "holopose-poses-1", "units": {}, "columns": old_cols}
    body = {c: (int(rec[c]) if c in ("frame", "decoded") else rec[c]) for c in old_cols}
    (tmp_path / "old.jsonl").write_text(json.dumps(head) + "\n" + json.dumps(body) + "\n")
    table = read_poses(tmp_path / "old.jsonl")
    assert table["z_um"][0] == 0.0 and math.isnan(table["beta_rad"][0])
    (tmp_path / "future.csv").write_text("# holopose-poses-9\n" + ",".join(old_cols) + "\n")
    with pytest.raises(ValueError, match=f"holopose-poses-9 file; expected {FORMAT}"):
        read_poses(tmp_path / "future.csv")


def test_pose_files_of_format_2_read_with_nan_z_fit_columns(tmp_path):
    """holopose-poses-2 files (tilts, no Z-fit quality) read, the Z-fit columns NaN; a -3
    file keeps them."""
    from holopose.track.records import STREAM_COLUMNS, Z_FIT_COLUMNS
    cols = [c for c in POSE_COLUMNS if c not in Z_FIT_COLUMNS + STREAM_COLUMNS]
    rec = sample_records(1)[0]
    _older_file(tmp_path / "v2.csv", "holopose-poses-2", cols, rec)
    table = read_poses(tmp_path / "v2.csv")
    assert table["beta_rad"][0] == pytest.approx(rec["beta_rad"])
    assert all(math.isnan(table[c][0]) for c in Z_FIT_COLUMNS)
    with CsvSink(tmp_path / "v3.csv") as sink:
        for r in sample_records(2):
            sink.write(r)
    table = read_poses(tmp_path / "v3.csv")
    assert list(table["z_pairs"]) == [8, 4] and table["z_chi2_dof"][1] == 2.5
    assert list(table["z_ambiguous"]) == [0, 0]


def test_pose_files_of_format_3_read_with_stream_defaults(tmp_path):
    """holopose-poses-3 files (no stream columns) read: seq is the row number, no frame
    dropped, no innovation, no re-measurement reason; a -4 file keeps them."""
    from holopose.track.records import STREAM_COLUMNS
    from holopose.track.sinks import json_record
    cols = [c for c in POSE_COLUMNS if c not in STREAM_COLUMNS]
    recs = sample_records(3)
    path = tmp_path / "v3.csv"
    rows = [",".join("" if c == "note" else str(r[c]) for c in cols) for r in recs]
    path.write_text("# holopose-poses-3\n" + ",".join(cols) + "\n" + "\n".join(rows) + "\n")
    table = read_poses(path)
    assert list(table) == list(POSE_COLUMNS)
    assert list(table["seq"]) == [0, 1, 2] and list(table["frames_dropped"]) == [0, 0, 0]
    assert table["seq"].dtype == np.int64 and list(table["remeasure"]) == ["", "", ""]
    assert np.isnan(table["innovation_xy_um"]).all()
    head = {"format": "holopose-poses-3", "units": {}, "columns": cols}
    lines = [json.dumps(head)] + [json.dumps(json_record(r)) for r in recs]
    lines = [lines[0]] + [json.dumps({c: v for c, v in json.loads(x).items() if c in cols})
                          for x in lines[1:]]
    (tmp_path / "v3.jsonl").write_text("\n".join(lines) + "\n")
    table = read_poses(tmp_path / "v3.jsonl")
    assert list(table["seq"]) == [0, 1, 2] and list(table["remeasure"]) == ["", "", ""]
    with CsvSink(tmp_path / "v4.csv") as sink:
        for r in recs:
            sink.write(r)
    table = read_poses(tmp_path / "v4.csv")
    assert list(table["frames_dropped"]) == [0, 2, 4]
    assert list(table["remeasure"]) == ["start", "", ""]


def assert_same_records(table: dict, records: list[dict]) -> None:
    assert list(table) == list(POSE_COLUMNS)
    assert table["frame"].dtype == np.int64 and table["decoded"].dtype == np.int64
    assert table["x_um"].dtype == np.float64 and table["mode"].dtype.kind == "U"
    assert len(table["frame"]) == len(records)
    for k, rec in enumerate(records):
        for c in POSE_COLUMNS:
            got, want = table[c][k], rec[c]
            if isinstance(want, str):
                assert got == want
            elif isinstance(want, float) and math.isnan(want):
                assert math.isnan(got)
            else:
                assert got == pytest.approx(float(want), abs=1e-9)


def test_csv_round_trip_with_units_header(tmp_path):
    records = sample_records()
    with CsvSink(tmp_path / "out" / "poses.csv") as sink:
        for r in records:
            sink.write(r)
    assert sink.closed and sink.count == len(records)
    lines = (tmp_path / "out" / "poses.csv").read_text().splitlines()
    assert lines[0] == f"# {FORMAT}"
    assert lines[1].startswith("# units: ") and "x_um=um" in lines[1] and \
        "alpha_rad=rad" in lines[1] and "t_s=s" in lines[1] and "time_ms=ms" in lines[1]
    assert lines[2] == ",".join(POSE_COLUMNS)
    assert_same_records(read_poses(tmp_path / "out" / "poses.csv"), records)


def test_jsonl_round_trip_file_and_stream(tmp_path):
    records = sample_records()
    with JsonLinesSink(tmp_path / "poses.jsonl") as sink:
        for r in records:
            sink.write(r)
    lines = (tmp_path / "poses.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    assert header["format"] == FORMAT and header["units"]["z_um"] == "um"
    assert header["columns"] == list(POSE_COLUMNS)
    assert json.loads(lines[3])["x_um"] is None          # NaN written as null
    assert_same_records(read_poses(tmp_path / "poses.jsonl"), records)
    buf = io.StringIO()
    with JsonLinesSink(buf) as sink:
        sink.write(records[0])
    assert not buf.closed                               # the caller's stream stays open
    assert json.loads(buf.getvalue().splitlines()[1])["frame"] == 0


def test_sinks_refuse_bad_records(tmp_path):
    with CsvSink(tmp_path / "p.csv") as sink:
        rec = sample_records(1)[0]
        with pytest.raises(ValueError, match="missing"):
            sink.write({k: v for k, v in rec.items() if k != "z_um"})
        with pytest.raises(ValueError, match="unexpected"):
            sink.write({**rec, "speed": 1.0})
    with pytest.raises(ValueError, match="closed"):
        sink.write(rec)


KILLED_WRITER = textwrap.dedent("""
    import os, sys
    from holopose.track.records import blank_record
    from holopose.track.sinks import CsvSink, JsonLinesSink
    csv_sink = CsvSink(sys.argv[1])
    json_sink = JsonLinesSink(sys.argv[2])
    for k in range(int(sys.argv[3])):
        rec = blank_record(k, k * 0.04, "track")
        rec["x_um"] = 100.0 + k
        csv_sink.write(rec)
        json_sink.write(rec)
    os._exit(0)   # killed: no close, no flush at exit
""")


def test_a_killed_writer_leaves_every_record_readable(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(hp.__file__).parents[1])}
    subprocess.run([sys.executable, "-c", KILLED_WRITER, str(tmp_path / "p.csv"),
                    str(tmp_path / "p.jsonl"), "7"], check=True, env=env, timeout=120)
    for name in ("p.csv", "p.jsonl"):
        table = read_poses(tmp_path / name)
        assert list(table["frame"]) == list(range(7))
        assert list(table["x_um"]) == [100.0 + k for k in range(7)]


def test_a_partial_last_line_is_dropped_with_a_warning(tmp_path):
    with CsvSink(tmp_path / "p.csv") as sink, JsonLinesSink(tmp_path / "p.jsonl") as jsink:
        for r in sample_records(2):
            sink.write(r)
            jsink.write(r)
    with open(tmp_path / "p.csv", "a") as fh:
        fh.write("2,0.08,55002.1")            # a row cut short
    with open(tmp_path / "p.jsonl", "a") as fh:
        fh.write('{"frame": 2, "t_s": 0.')
    for name in ("p.csv", "p.jsonl"):
        with pytest.warns(RuntimeWarning, match="incomplete last"):
            table = read_poses(tmp_path / name)
        assert list(table["frame"]) == [0, 1]


def test_read_poses_refuses_other_files(tmp_path):
    (tmp_path / "junk.csv").write_text("hello\nworld\n")
    with pytest.raises(ValueError, match=FORMAT):
        read_poses(tmp_path / "junk.csv")
    write_truth(tmp_path / "truth.csv", lissajous_poses(2))
    with pytest.raises(ValueError, match=f"holopose-truth-1 file; expected {FORMAT}"):
        read_poses(tmp_path / "truth.csv")
    with CsvSink(tmp_path / "p.csv") as sink:
        for r in sample_records(3):
            sink.write(r)
    text = (tmp_path / "p.csv").read_text().splitlines(keepends=True)
    text[4] = "1,abc,1\n"
    (tmp_path / "bad.csv").write_text("".join(text))
    with pytest.raises(ValueError, match="data row 2 is malformed"):
        read_poses(tmp_path / "bad.csv")
    (tmp_path / "bad.jsonl").write_text('{"format": "something-else"}\n')
    with pytest.raises(ValueError, match="header object"):
        read_poses(tmp_path / "bad.jsonl")


def test_truth_round_trip(tmp_path):
    poses = lissajous_poses(6)
    p = write_truth(tmp_path / "truth.csv", poses)
    assert p.read_text().startswith("# holopose-truth-1\n# units: x_um=um")
    assert sorted(os.listdir(tmp_path)) == ["truth.csv"]        # nothing left from the write
    table = read_truth(p)
    assert list(table) == list(TRUTH_COLUMNS)
    assert list(table["frame"]) == list(range(6))
    for c in TRUTH_COLUMNS[1:]:
        np.testing.assert_allclose(table[c], [getattr(q, c) for q in poses], atol=1e-9)
    # holopose demo's truth.csv (other comment line, more columns) reads too.
    (tmp_path / "demo.csv").write_text("# units: um, um, um, rad\n"
                                       "frame,x_um,y_um,z_um,alpha_rad,beta_rad\n"
                                       "0,1.5,2.5,-3.0,0.05,0.001\n")
    assert read_truth(tmp_path / "demo.csv")["z_um"][0] == -3.0
    (tmp_path / "short.csv").write_text("frame,x_um\n0,1.0\n")
    with pytest.raises(ValueError, match="lacks"):
        read_truth(tmp_path / "short.csv")
    with pytest.raises(TypeError, match="Pose"):
        write_truth(tmp_path / "t2.csv", [1, 2])


def test_frame_is_a_small_frozen_record():
    f = Frame(3, 0.12, None, "frame 3: unreadable")
    assert not f.ok
    with pytest.raises(AttributeError):
        f.index = 4
