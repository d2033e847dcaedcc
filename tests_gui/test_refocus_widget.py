"""The refocus panel: the Z slider refocuses live, each Z method moves it to its answer."""
import numpy as np
import pytest

import holopose as hp
from holopose.optics.offaxis import FocusedSideband

from conftest import TRUTH_512, save_screenshot


def _panel(viewer, name):
    _, widget = viewer.window.add_plugin_dock_widget("holopose", name)
    return widget


@pytest.fixture
def refocus(make_napari_viewer, frame_512, setup_512):
    viewer = make_napari_viewer()
    viewer.add_image(frame_512, name="holo", colormap="gray")
    widget = _panel(viewer, "Refocus and Z")
    return viewer, widget


def test_the_slider_refocuses_the_frame_as_the_library_does(refocus, frame_512, setup_512):
    viewer, widget = refocus
    fs = FocusedSideband(setup_512)
    # The phase layer starts hidden and is brought up to date when it is shown.
    assert not viewer.layers["holo phase"].visible
    widget.slider.setValue(-12.5)
    viewer.layers["holo phase"].visible = True
    for z in (-12.5, 0.0, TRUTH_512["z_um"]):
        widget.slider.setValue(z)
        amp = viewer.layers["holo amplitude"].data
        phase = viewer.layers["holo phase"].data
        ref = fs.field(frame_512, z, tilt_cpp=widget.engine.tilt_cpp).values.numpy()
        assert viewer.layers["holo amplitude"].metadata["holopose"]["z_um"] == pytest.approx(z)
        assert np.allclose(amp, np.abs(ref), atol=1e-4 * np.abs(ref).max())
        # The phase where the field is not dark (its angle is noise where |field| ~ 0).
        strong = np.abs(ref) > 0.1 * np.abs(ref).max()
        diff = np.angle(np.exp(1j * (phase - np.angle(ref))))
        assert np.abs(diff[strong]).max() < 1e-3
    # The planes differ: the slider does refocus.
    widget.slider.setValue(-100.0)
    far = viewer.layers["holo amplitude"].data.copy()
    widget.slider.setValue(TRUTH_512["z_um"])
    assert not np.allclose(far, viewer.layers["holo amplitude"].data)
    # The output sits over the hologram: twice its pixel, the same centre.
    assert tuple(viewer.layers["holo amplitude"].scale) == (2.0, 2.0)


def test_a_flattened_tilt_leaves_a_flat_background_phase(make_napari_viewer, setup_512):
    tilted = hp.Pose(**TRUTH_512, beta_rad=0.004, gamma_rad=-0.003)
    frame = hp.simulate_hologram(setup_512, tilted, seed=5)
    viewer = make_napari_viewer()
    viewer.add_image(frame, name="holo")
    widget = _panel(viewer, "Refocus and Z")
    widget.slider.setValue(TRUTH_512["z_um"])
    # Reflection: a tilt beta gives a phase ramp of 2 tan(beta) / lambda cycles/um.
    expected = (2 * np.tan(0.004) / setup_512.wavelength_um * setup_512.pixel_um,
                2 * np.tan(-0.003) / setup_512.wavelength_um * setup_512.pixel_um)
    assert widget.engine.tilt_cpp == pytest.approx(expected, abs=2e-4)
    widget.flatten.setChecked(False)
    assert widget.engine.tilt_cpp == (0.0, 0.0)


def test_each_z_method_moves_the_slider_to_its_answer(refocus, frame_512, setup_512, qtbot,
                                                      screenshot_dir):
    viewer, widget = refocus
    for method in ("talbot", "classical", "learned"):
        widget.slider.setValue(0.0)
        worker = widget.run_z(method)
        with qtbot.waitSignal(worker.finished, timeout=120_000):
            pass
        qtbot.waitUntil(lambda: method in widget.results, timeout=10_000)
        z = widget.results[method]
        # The same call, made here, gives the same Z: the panel shows the library's answer.
        name = widget.model.text() if method == "learned" else method
        kw = {"z_range_um": (-200.0, 200.0)} if method == "classical" else {}
        again = hp.estimate_z(frame_512, setup_512, method=name, **kw)
        assert float(z) == pytest.approx(float(again), abs=1e-6)
        assert widget.z_um == pytest.approx(float(z), abs=0.006)
        assert viewer.layers["holo amplitude"].metadata["holopose"]["z_um"] == \
            pytest.approx(float(z), abs=0.006)
        assert widget.labels[method].text().startswith(f"{z.method}: Z = {float(z):.3f} um")
    # The physics methods find the simulated Z; the label of Talbot gives its 1-sigma.
    assert float(widget.results["talbot"]) == pytest.approx(TRUTH_512["z_um"], abs=0.5)
    assert float(widget.results["classical"]) == pytest.approx(TRUTH_512["z_um"], abs=0.5)
    assert f"+- {widget.results['talbot'].spread_um:.3f} um" in widget.labels["talbot"].text()
    save_screenshot(viewer, screenshot_dir, "refocus.png")


def test_a_stack_refocuses_the_frame_the_viewer_shows(make_napari_viewer, frame_512,
                                                      setup_512):
    other = hp.simulate_hologram(setup_512, hp.Pose(**{**TRUTH_512, "z_um": -60.0}), seed=6)
    viewer = make_napari_viewer()
    viewer.add_image(np.stack([frame_512, other]), name="stack")
    widget = _panel(viewer, "Refocus and Z")
    widget.slider.setValue(-60.0)
    first = viewer.layers["stack amplitude"].data.copy()
    viewer.dims.set_current_step(0, 1)
    assert viewer.layers["stack amplitude"].metadata["holopose"]["frame"] == 1
    ref = FocusedSideband(setup_512).field(other, -60.0, tilt_cpp=widget.engine.tilt_cpp)
    assert np.allclose(viewer.layers["stack amplitude"].data, ref.amplitude.numpy(),
                       atol=1e-4 * float(ref.amplitude.max()))
    assert not np.allclose(first, viewer.layers["stack amplitude"].data)


def test_a_layer_that_is_not_a_hologram_is_refused_in_words(make_napari_viewer):
    viewer = make_napari_viewer()
    viewer.add_image(np.zeros((40, 40), np.uint8), name="tiny")
    widget = _panel(viewer, "Refocus and Z")
    assert widget.engine is None
    assert "cannot refocus 'tiny'" in widget.status.text()
