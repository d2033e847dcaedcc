"""Frames of any size a camera gives, square or not (issue 14 item 6): the reduced grid of the
code reading scales with the frame and holds the side band; ``measure_pose`` and the Tracker
decode a 2048 x 2048 frame and a non-square one where the plain decoder does; a frame too small
is refused with a message that says what was expected."""
from __future__ import annotations

import math

import numpy as np
import pytest

import holopose as hp
from holopose.demo import lissajous_poses
from holopose.optics.offaxis import sideband_crop_shape
from holopose.pattern.decode import decode_pattern
from holopose.pose import measure_pose
from holopose.pose.spectral import MIN_PERIOD_PX, AbsoluteMeter
from holopose.track import Tracker

SETUP = hp.SetUp.default()


def _close(res, pose, xy_um=0.02, z_um=0.2):
    assert res.decoded, res.reason
    assert abs(res.x_um - pose.x_um) < xy_um and abs(res.y_um - pose.y_um) < xy_um
    assert abs(res.z_um - pose.z_um) < z_um
    assert abs(math.remainder(res.alpha_rad - pose.alpha_rad, 2 * math.pi)) < 1e-4


@pytest.mark.parametrize("shape, crop", [((1024, 1024), (512, 512)), ((2048, 2048), (1024, 1024)),
                                         ((768, 1024), (384, 512)), ((1536, 2048), (768, 1024)),
                                         ((1001, 1001), (504, 504)), ((1023, 1024), (1023, 1024))])
def test_reduced_grid_scales_with_the_frame(shape, crop):
    # Half the sides where the aspect ratio allows it (the full frame for 1023 x 1024), on
    # FFT-friendly sides (504 = 2^3 3^2 7, not 501 = 3 x 167), always holding the passband.
    assert sideband_crop_shape(SETUP, shape) == crop
    need = 2 * SETUP.passband_radius_cpp * 1.1
    assert crop[0] >= need * shape[0] and crop[1] >= need * shape[1]
    assert crop[0] * shape[1] == crop[1] * shape[0]


def test_reduced_grid_keeps_the_pattern_period_on_a_coarse_pixel():
    coarse = SETUP.replace(pixel_um=1.2, na=0.1)          # 7.5 px a period on the camera
    meter = AbsoluteMeter(coarse, (1024, 1024))
    oh, ow = meter.focus.out_shape
    assert 512 < oh == ow < 1024
    assert coarse.pattern.period_um / meter.focus.pixel_um >= MIN_PERIOD_PX


def test_measure_pose_and_the_tracker_on_a_2048_frame():
    setup = SETUP.replace(shape=(2048, 2048))
    pose = hp.Pose(x_um=2500.0, y_um=2500.0, z_um=30.0, alpha_rad=0.3)
    holo = hp.simulate_hologram(setup, pose, seed=1)    # ~14 s of the file's ~20 s
    res = measure_pose(holo, setup)        # raised "crop (512, 512) is too small" before
    _close(res, pose)
    tracked = Tracker(setup).update(holo)
    assert tracked.mode == "acquire"
    _close(tracked, pose)
    assert tracked.x_um == pytest.approx(res.x_um, abs=1e-9)
    # The fixed crop of before is refused with the size the side band needs.
    with pytest.raises(ValueError, match=r"too small for the side band of a 2048 x 2048 frame: "
                                         r"it needs at least \d+ x \d+ pixels"):
        AbsoluteMeter(setup, crop=512)


def test_non_square_frames_measured_and_tracked():
    setup = SETUP.replace(shape=(768, 1024))
    poses = lissajous_poses(200)[:3]                    # moves of about 2 um a frame
    frames = [hp.simulate_hologram(setup, p, seed=20 + k) for k, p in enumerate(poses)]
    plain = decode_pattern(hp.propagate(hp.demodulate(frames[0], setup,
                                                      carrier_cpp=setup.carrier_cpp),
                                        poses[0].z_um, setup),
                           period_um=9.0, code_bits=12, pixel_um=setup.pixel_um)
    assert plain.decoded, plain.reason
    _close(measure_pose(frames[0], setup), poses[0])
    tracker = Tracker(setup, reread_every=0)
    out = [tracker.update(f) for f in frames]
    assert [r.mode for r in out] == ["acquire", "acquire", "track"]
    for r, p in zip(out, poses):
        _close(r, p)
    with pytest.raises(ValueError, match=r"crop=384 on a non-square 768 x 1024 hologram: give "
                                         r"\(rows, cols\)"):
        AbsoluteMeter(setup, crop=384)


def test_a_frame_too_small_is_refused_with_what_was_expected():
    noise = np.random.default_rng(0).poisson(60.0, (200, 300)).astype(np.uint8)
    with pytest.raises(ValueError, match=r"frames of 200 x 300 px hold fewer than 16 periods"):
        measure_pose(noise, SETUP)
    # Big enough for the lobes, too small for the 12-bit code: the reason names the frame.
    small = SETUP.replace(shape=(400, 400))
    res = measure_pose(hp.simulate_hologram(small, hp.Pose(x_um=2500.0, y_um=2500.0, z_um=30.0),
                                            seed=2), small)
    assert not res.decoded and math.isnan(res.x_um)
    assert "400 x 400 px frame; decoding needs at least 3(N+1) = 39" in res.reason
    assert "frames of at least 57" in res.reason      # 39 periods of 14.7 px


def test_classical_autofocus_on_a_non_square_frame_keeps_its_aspect_ratio():
    """The classical search crops a non-square frame's spectrum to a grid of the same aspect
    ratio (one pixel pitch on both axes) and finds the label."""
    from holopose.focus.search import autofocus
    s = hp.SetUp.default().replace(shape=(768, 1024))
    holo = hp.simulate_hologram(s, hp.Pose(x_um=20_000.0, y_um=20_000.0, z_um=25.0,
                                           alpha_rad=0.3), seed=1)
    assert abs(autofocus(holo, s, z_range_um=(0.0, 50.0)).z_um - 25.0) < 0.2
