"""The decode overlay: its numbers are decode_pattern's, its sites sit on the pattern's dots."""
import re

import numpy as np
import pytest

import holopose as hp
from holopose.optics.offaxis import FocusedSideband
from holopose.pattern.code import dot_present
from holopose.pattern.frame import pattern_to_camera

from conftest import TRUTH_768, save_screenshot

NUMBER = r"([-+]?\d+\.\d+)"


def _panels(viewer):
    _, refocus = viewer.window.add_plugin_dock_widget("holopose", "Refocus and Z")
    _, decode = viewer.window.add_plugin_dock_widget("holopose", "Decode X, Y, alpha")
    return refocus, decode


def _decode(widget, qtbot):
    worker = widget.decode()
    assert worker is not None
    with qtbot.waitSignal(worker.returned, timeout=60_000):
        pass
    qtbot.waitUntil(lambda: widget.result is not None, timeout=10_000)
    return widget.result


def test_the_overlay_shows_what_decode_pattern_reads(make_napari_viewer, frame_768, setup_768,
                                                     qtbot, screenshot_dir):
    viewer = make_napari_viewer()
    viewer.add_image(frame_768, name="holo", colormap="gray")
    refocus, decode = _panels(viewer)
    z = TRUTH_768["z_um"]
    refocus.set_z(z)
    res = _decode(decode, qtbot)
    # decode_pattern on the same field, made here with the library's own refocus.
    field = FocusedSideband(setup_768).field(frame_768, z, tilt_cpp=refocus.engine.tilt_cpp)
    ref = hp.decode_pattern(field.values.numpy(), period_um=9.0, code_bits=12,
                            pixel_um=field.pixel_um)
    assert ref.decoded and res.decoded
    text = decode.text.text()
    assert viewer.text_overlay.text.split() == text.split()     # the canvas shows the same
    x, y, alpha = (float(re.search(name + r" = " + NUMBER, text).group(1))
                   for name in ("X", "Y", "alpha"))
    assert x == pytest.approx(ref.x_um, abs=1e-4)
    assert y == pytest.approx(ref.y_um, abs=1e-4)
    assert alpha == pytest.approx(ref.alpha_rad, abs=1e-6)
    assert f"({ref.bits_read} bits, margin {ref.margin:.1f})" in text
    # ... and the pose simulated, to the decoder's accuracy.
    assert x == pytest.approx(TRUTH_768["x_um"], abs=0.01)
    assert y == pytest.approx(TRUTH_768["y_um"], abs=0.01)
    assert alpha == pytest.approx(TRUTH_768["alpha_rad"], abs=1e-4)

    # Every site drawn lies on the true centre of the pattern site it is labelled with.
    sites = viewer.layers["lattice sites"]
    world = np.asarray(sites.data) * sites.scale + sites.translate      # hologram px
    truth = hp.Pose(**TRUTH_768)
    dx, dy = pattern_to_camera(truth, sites.features["i"].to_numpy() * 9.0,
                               sites.features["j"].to_numpy() * 9.0)
    h, w = frame_768.shape
    expected = np.stack([h / 2 + dy / setup_768.pixel_um, w / 2 + dx / setup_768.pixel_um], -1)
    assert len(world) > 1000
    assert np.abs(world - expected).max() < 0.2
    # The site nearest the centre is the decoder's index.
    centre = np.argmin(np.hypot(*(world - [h / 2, w / 2]).T))
    assert (sites.features["i"][centre], sites.features["j"][centre]) == tuple(ref.index)

    # The coding lines: every bit read is the code's bit at the decoded position.
    lines = viewer.layers["coding lines"]
    read = lines.features[lines.features["bit"] != "?"]
    assert len(read) >= 2 * (12 + 1)
    assert (read["bit"] == read["expected"]).all()
    # The sites' roles and contrasts against the pattern itself (its dots at the true indices).
    present = dot_present(sites.features["i"].to_numpy(), sites.features["j"].to_numpy(), 12)
    present = np.asarray(present, dtype=bool)
    role = sites.features["role"].to_numpy()
    assert not present[role == "rr"].any()                       # reference holes: no dot
    always = np.isin(role, ["ff", "fr", "rf"])
    assert present[always].all()                                 # always a dot there
    contrast = sites.features["contrast"].to_numpy()
    assert contrast[present].min() > contrast[~present].max()    # dots told from holes
    save_screenshot(viewer, screenshot_dir, "decode.png")


def test_a_refused_decode_shows_the_reason(make_napari_viewer, frame_768, setup_768, qtbot):
    viewer = make_napari_viewer()
    viewer.add_image(frame_768, name="holo")
    refocus, decode = _panels(viewer)
    refocus.set_z(TRUTH_768["z_um"] + 120.0)          # far out of focus
    res = _decode(decode, qtbot)
    field = FocusedSideband(setup_768).field(frame_768, TRUTH_768["z_um"] + 120.0,
                                             tilt_cpp=refocus.engine.tilt_cpp)
    ref = hp.decode_pattern(field.values.numpy(), period_um=9.0, code_bits=12,
                            pixel_um=field.pixel_um)
    assert decode.z_um == pytest.approx(TRUTH_768["z_um"] + 120.0, abs=0.01), decode.status.text()
    assert not ref.decoded and not res.decoded
    assert res.reason == ref.reason
    assert decode.text.text().endswith(f"not decoded: {ref.reason}")
    assert viewer.text_overlay.text.split() == decode.text.text().split()


def test_without_a_refocus_it_decodes_at_the_talbot_z(make_napari_viewer, frame_768, qtbot):
    viewer = make_napari_viewer()
    viewer.add_image(frame_768, name="holo")
    _, decode = viewer.window.add_plugin_dock_widget("holopose", "Decode X, Y, alpha")
    res = _decode(decode, qtbot)
    assert res.decoded
    assert decode.z_um == pytest.approx(TRUTH_768["z_um"], abs=0.5)
