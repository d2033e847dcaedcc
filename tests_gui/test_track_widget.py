"""The tracking panel: a short stream tracked in a worker thread while the window keeps
handling its events; the trajectory, the plot, the pose file and the live stream."""
import threading

import numpy as np
import pytest
from qtpy.QtCore import QTimer

import holopose as hp
from holopose.pattern.frame import pattern_to_camera
from holopose.track import iter_stream, read_poses
from holopose.track.trajectory import lissajous_poses

from conftest import save_screenshot

FRAMES = 12


@pytest.fixture
def panel(make_napari_viewer, setup_768):
    viewer = make_napari_viewer()
    _, widget = viewer.window.add_plugin_dock_widget("holopose", "Track")
    widget.session.set_setup(setup_768, "768 x 768 for the tests")
    return viewer, widget


def test_a_simulated_stream_is_tracked_with_the_window_responsive(panel, setup_768, qtbot,
                                                                  tmp_path, screenshot_dir):
    viewer, widget = panel
    widget.set_source("simulated")
    widget.frames.setValue(FRAMES)
    widget.out.setText(str(tmp_path / "poses.csv"))
    widget.serve.setChecked(True)
    widget.serve_at.setText("tcp://127.0.0.1:0")        # any free port, this machine only
    # The window's event loop: a timer that ticks while the worker tracks.
    ticks, seen = [0], []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.__setitem__(0, ticks[0] + 1))
    timer.start(5)
    main = threading.get_ident()
    worker = widget.start()
    assert worker is not None, widget.status.text()
    worker.yielded.connect(lambda _: seen.append((ticks[0], worker.is_running,
                                                 threading.get_ident() == main)))
    # A client of the live stream, as a robot controller would be.
    host, port = widget.server.address
    received = []
    client = threading.Thread(target=lambda: received.extend(iter_stream(host, port)),
                              daemon=True)
    client.start()
    widget.server.wait_for_clients(1, timeout_s=10)
    with qtbot.waitSignal(worker.finished, timeout=180_000):
        pass
    timer.stop()
    client.join(timeout=10)
    assert len(widget.records) == FRAMES
    # The yields reached the window while the worker was still running, and the timer fired
    # between the first and the last frame: the window was not frozen.
    assert all(on_main for _, _, on_main in seen)
    assert sum(running for _, running, _ in seen[:-1]) >= FRAMES - 2
    assert seen[-1][0] > seen[0][0]
    # The tracked poses are the simulated ones.
    truth = lissajous_poses(FRAMES)
    rec = widget.records
    assert all(r["decoded"] for r in rec)
    assert np.abs([r["x_um"] - p.x_um for r, p in zip(rec, truth)]).max() < 0.02
    assert np.abs([r["z_um"] - p.z_um for r, p in zip(rec, truth)]).max() < 0.5
    # The pose file holds every record; the stream client got them too.
    poses = read_poses(tmp_path / "poses.csv")
    assert list(poses["frame"]) == list(range(FRAMES))
    assert np.allclose(poses["x_um"], [r["x_um"] for r in rec], atol=1e-6)
    assert [r["frame"] for r in received] == list(range(FRAMES))
    # The trajectory: the pattern point at the first frame's centre, seen in every frame.
    tracks = viewer.layers["trajectory"]
    assert len(tracks.data) == FRAMES
    x0, y0 = truth[0].x_um, truth[0].y_um
    for row, pose in zip(tracks.data, truth):
        dx, dy = pattern_to_camera(pose, np.array(x0), np.array(y0))
        expected = (384 + float(dy) / setup_768.pixel_um, 384 + float(dx) / setup_768.pixel_um)
        assert row[2:] == pytest.approx(expected, abs=0.05)
    assert np.allclose(tracks.features["z_um"], [r["z_um"] for r in rec])
    # The plot shows the same Z.
    assert np.allclose(widget.plot.lines[2].get_ydata(), [r["z_um"] for r in rec])
    assert "live frame" in viewer.layers
    assert widget.status.text().startswith(f"done: {FRAMES} frames")
    save_screenshot(viewer, screenshot_dir, "track.png")


def test_a_stack_layer_is_tracked_and_saved_as_json_lines(panel, setup_768, qtbot, tmp_path):
    viewer, widget = panel
    truth = [hp.Pose(55_000.0 + 0.3 * k, 55_000.0, 10.0, 0.2) for k in range(4)]
    stack = np.stack([hp.simulate_hologram(setup_768, p, seed=k) for k, p in enumerate(truth)])
    viewer.add_image(stack, name="stack")
    widget.layer_combo.refresh()
    widget.set_source("layer")
    worker = widget.start()
    with qtbot.waitSignal(worker.finished, timeout=120_000):
        pass
    assert [r["x_um"] for r in widget.records] == pytest.approx([p.x_um for p in truth],
                                                                abs=0.01)
    out = widget.save(tmp_path / "poses.jsonl")
    assert np.allclose(read_poses(out)["x_um"], [r["x_um"] for r in widget.records])


def test_stop_ends_a_long_stream_early(panel, qtbot):
    viewer, widget = panel
    widget.set_source("simulated")
    widget.frames.setValue(500)
    worker = widget.start()
    qtbot.waitUntil(lambda: len(widget.records) >= 2, timeout=60_000)
    widget.stop()
    with qtbot.waitSignal(worker.finished, timeout=60_000):
        pass
    assert 2 <= len(widget.records) < 500
    assert widget.start_button.isEnabled()


def test_bad_sources_and_addresses_are_refused_in_words(panel, tmp_path):
    viewer, widget = panel
    widget.set_source("file", str(tmp_path / "missing.tif"))
    assert widget.start() is None and "missing.tif" in widget.status.text()
    widget.set_source("simulated")
    widget.serve.setChecked(True)
    widget.serve_at.setText("udp://somewhere")
    assert widget.start() is None and "tcp://HOST:PORT" in widget.status.text()
    widget.serve.setChecked(False)
    (tmp_path / "taken.csv").write_text("x")
    widget.out.setText(str(tmp_path / "taken.csv"))
    assert widget.start() is None and "exists" in widget.status.text()


def test_a_basler_camera_is_tracked_through_pylon(panel, setup_768, qtbot, tmp_path,
                                                 monkeypatch):
    """The pylon choice: an emulated Basler camera (PYLON_CAMEMU) streams a folder of
    simulated holograms; a serial that no camera has is refused with the serials found."""
    pytest.importorskip("pypylon", reason="pypylon is not installed (holopose[pylon])")
    monkeypatch.setenv("PYLON_CAMEMU", "1")
    viewer, widget = panel
    truth = lissajous_poses(200)[:4]
    for k, pose in enumerate(truth):
        hp.io.write_image(tmp_path / f"f{k}.png", hp.simulate_hologram(setup_768, pose, seed=k))
    features = (f"TestImageSelector=Off&ImageFileMode=On&ImageFilename={tmp_path}&Width=768"
                f"&Height=768&OffsetX=0&OffsetY=0&PixelFormat=Mono8")
    widget.set_source("pylon", serial="4711", features=features)
    assert widget.serial.isEnabled() and widget.features.isEnabled()
    assert widget.start() is None and "0815-0000" in widget.status.text()
    widget.set_source("pylon", features=features)
    widget.frames.setValue(len(truth))
    worker = widget.start()
    assert worker is not None, widget.status.text()
    with qtbot.waitSignal(worker.finished, timeout=120_000):
        pass
    assert [r["frame"] for r in widget.records] == [0, 1, 2, 3]
    assert all(r["decoded"] for r in widget.records)
    assert np.abs([r["x_um"] - p.x_um for r, p in zip(widget.records, truth)]).max() < 0.02
    widget.set_source("simulated")
    assert not widget.serial.isEnabled()
