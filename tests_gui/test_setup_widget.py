"""The set-up panel: the reference set-up, a TOML file, a calibration from the current frame;
every other panel of the viewer uses what it chose."""
import pytest

import holopose as hp

from conftest import save_screenshot


def test_load_a_toml_and_the_refocus_panel_uses_it(make_napari_viewer, frame_512, tmp_path):
    viewer = make_napari_viewer()
    viewer.add_image(frame_512, name="holo")
    _, setup_w = viewer.window.add_plugin_dock_widget("holopose", "Set-up")
    _, refocus = viewer.window.add_plugin_dock_widget("holopose", "Refocus and Z")
    assert setup_w.session is refocus.session
    assert setup_w.session.setup == hp.SetUp.default()
    mine = hp.SetUp.default().replace(pixel_um=0.6145)
    mine.to_toml(tmp_path / "mine.toml")
    setup_w.load_toml(tmp_path / "mine.toml")
    assert setup_w.session.setup == mine
    assert "0.61450 um" in setup_w.summary.text()
    # The refocus panel rebuilt its engine on the new pixel (frame shape kept).
    assert refocus.engine.setup == mine.replace(shape=(512, 512))
    assert refocus.engine.pixel_um == pytest.approx(2 * 0.6145)
    setup_w.save_toml(tmp_path / "again.toml")
    assert hp.SetUp.from_toml(tmp_path / "again.toml") == mine
    setup_w.use_default()
    assert setup_w.session.setup == hp.SetUp.default()


def test_a_bad_toml_is_refused_in_words_and_changes_nothing(make_napari_viewer, tmp_path):
    viewer = make_napari_viewer()
    _, setup_w = viewer.window.add_plugin_dock_widget("holopose", "Set-up")
    (tmp_path / "bad.toml").write_text("wavelength_um = -3\nunknown_key = 1\n")
    setup_w.load_toml(tmp_path / "bad.toml")
    assert setup_w.status.text().startswith("cannot load")
    assert setup_w.session.setup == hp.SetUp.default()


def test_calibrate_from_the_current_frame(make_napari_viewer, frame_768, setup_768, qtbot,
                                          screenshot_dir):
    viewer = make_napari_viewer()
    viewer.add_image(frame_768, name="holo", colormap="gray")
    _, setup_w = viewer.window.add_plugin_dock_widget("holopose", "Set-up")
    # Start from a wrong carrier guess, as a new instrument would.
    start = hp.SetUp.default().replace(carrier_cpp=(0.25, -0.27))
    setup_w.session.set_setup(start, "a first guess")
    worker = setup_w.calibrate()
    with qtbot.waitSignal(worker.finished, timeout=120_000):
        pass
    qtbot.waitUntil(lambda: setup_w.session.source.startswith("calibrated"), timeout=10_000)
    # calibrate_setup on the same frame, here, gives the same set-up (to rounding: the worker
    # thread runs torch on its own thread count, whose sums differ in the last digits; the
    # fitted dot size once differed by 1.1e-9 of itself).
    expected, _ = hp.calibrate_setup(frame_768, period_um=9.0, code_bits=12,
                                     base=start.replace(shape=(768, 768)))
    got = setup_w.session.setup
    assert got.differences(expected, rtol=1e-7) == []
    assert got.carrier_cpp == pytest.approx(setup_768.carrier_cpp, abs=2e-4)
    assert "decoded: yes" in setup_w.status.text()
    save_screenshot(viewer, screenshot_dir, "setup.png")
