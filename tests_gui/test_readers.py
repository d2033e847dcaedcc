"""The readers (holograms, pose files) and the sample data, through napari's own open calls."""
import math

import numpy as np
import pytest
from PIL import Image

from holopose.io import write_image, write_koala_bin
from holopose.napari_plugin._reader import napari_get_reader
from holopose.track.records import blank_record
from holopose.track.sinks import CsvSink, JsonLinesSink


@pytest.fixture(scope="module")
def small_stack():
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, size=(3, 40, 48), dtype=np.uint8)


def _open(viewer, path):
    layers = viewer.open(str(path), plugin="holopose")
    assert len(layers) == 1
    return layers[0]


def test_tiff_stack_npy_png_and_jpeg_open_as_image_layers(make_napari_viewer, tmp_path,
                                                          small_stack):
    viewer = make_napari_viewer()
    write_image(tmp_path / "stack.tif", small_stack)
    np.save(tmp_path / "stack.npy", small_stack)
    Image.fromarray(small_stack[0]).save(tmp_path / "frame.png")
    Image.fromarray(small_stack[1]).save(tmp_path / "frame.jpg", quality=95)
    tif = _open(viewer, tmp_path / "stack.tif")
    assert tif.data.shape == (3, 40, 48) and np.array_equal(tif.data, small_stack)
    assert tif.metadata["holopose"]["kind"] == "hologram"
    assert np.array_equal(_open(viewer, tmp_path / "stack.npy").data, small_stack)
    png = _open(viewer, tmp_path / "frame.png")
    assert png.data.shape == (40, 48) and np.array_equal(png.data, small_stack[0])
    jpg = _open(viewer, tmp_path / "frame.jpg")
    assert jpg.data.shape == (40, 48)
    assert np.abs(jpg.data.astype(float) - small_stack[1]).mean() < 40   # lossy, but this frame


def test_koala_bin_opens_scaled_by_its_header_pixel(make_napari_viewer, tmp_path):
    viewer = make_napari_viewer()
    data = np.linspace(-1, 1, 30 * 20, dtype=np.float32).reshape(30, 20)
    write_koala_bin(tmp_path / "phase.bin", data, pixel_um=0.6107, height_conversion=2.5e-8)
    layer = _open(viewer, tmp_path / "phase.bin")
    assert np.array_equal(layer.data, data)
    assert np.allclose(layer.scale, [0.6107, 0.6107], rtol=1e-6)
    meta = layer.metadata["holopose"]
    assert math.isclose(meta["pixel_um"], 0.6107, rel_tol=1e-6)
    assert math.isclose(meta["height_conversion"], 2.5e-8, rel_tol=1e-6)


def test_a_truncated_koala_file_gives_a_clear_error(tmp_path):
    write_koala_bin(tmp_path / "cut.bin", np.zeros((30, 20), np.float32), pixel_um=1.0)
    raw = (tmp_path / "cut.bin").read_bytes()
    (tmp_path / "cut.bin").write_bytes(raw[:100])
    reader = napari_get_reader(str(tmp_path / "cut.bin"))
    with pytest.raises(ValueError, match="truncated"):
        reader(str(tmp_path / "cut.bin"))


def _records():
    out = []
    for k in range(5):
        if k == 2:
            out.append(blank_record(k, k / 25, "lost", "no pattern"))
            continue
        r = blank_record(k, k / 25, "acquire" if k == 0 else "track")
        r.update(x_um=55_000 + 0.5 * k, y_um=61_000.0 - k, z_um=40 + 0.1 * k,
                 alpha_rad=0.07 + 1e-3 * k, decoded=1, sigma_xy_um=0.001, sigma_z_um=0.02,
                 time_ms=5.0)
        out.append(r)
    return out


@pytest.mark.parametrize("suffix, sink", [(".csv", CsvSink), (".jsonl", JsonLinesSink)])
def test_pose_files_open_as_tracks_in_the_pattern_frame(make_napari_viewer, tmp_path, suffix,
                                                        sink):
    viewer = make_napari_viewer()
    path = tmp_path / f"poses{suffix}"
    records = _records()
    with sink(path) as s:
        for r in records:
            s.write(r)
    layer = _open(viewer, path)
    assert layer._type_string == "tracks"
    good = [r for r in records if r["decoded"]]
    expected = np.array([[0, r["frame"], r["y_um"], r["x_um"]] for r in good], dtype=float)
    assert np.allclose(layer.data, expected)
    assert np.allclose(layer.features["z_um"], [r["z_um"] for r in good])
    assert list(layer.features["mode"]) == [r["mode"] for r in good]


def test_other_csv_and_json_files_are_left_to_other_readers(tmp_path):
    (tmp_path / "table.csv").write_text("a,b\n1,2\n")
    (tmp_path / "log.jsonl").write_text('{"format": "something-else"}\n')
    (tmp_path / "notes.txt").write_text("hello")
    for name in ("table.csv", "log.jsonl", "notes.txt"):
        assert napari_get_reader(str(tmp_path / name)) is None


def test_sample_hologram_and_stream(make_napari_viewer):
    import holopose as hp
    from holopose.napari_plugin._sample_data import SAMPLE_POSE, STREAM_FRAMES
    viewer = make_napari_viewer()
    viewer.open_sample("holopose", "hologram")
    holo = viewer.layers["simulated hologram"]
    assert holo.data.shape == (1024, 1024) and holo.data.dtype == np.uint8
    assert holo.metadata["holopose"]["truth"]["z_um"] == SAMPLE_POSE["z_um"]
    # The sample is what simulate_hologram renders for that pose and seed.
    again = hp.simulate_hologram(hp.SetUp.default(), hp.Pose(**SAMPLE_POSE), seed=0)
    assert np.array_equal(holo.data, again)
    viewer.open_sample("holopose", "stream")
    stream = viewer.layers["simulated stream"]
    assert stream.data.shape == (STREAM_FRAMES, 1024, 1024)
    assert len(stream.metadata["holopose"]["truth"]) == STREAM_FRAMES
    assert not np.array_equal(stream.data[0], stream.data[-1])
