"""Tracking by acceleration: the motion model, the innovation gate, the period-slip check, the
frame queue's drop accounting and the sequence numbers of the live stream (issue 24)."""
from __future__ import annotations

import json
import math
import socket
import threading

import numpy as np
import pytest
import torch

import holopose as hp
from holopose.simulate.canvas import CanvasSimulator
from holopose.simulate.hologram import simulate_batch
from holopose.track import PoseServer, Tracker
from holopose.track.live import FrameQueue, PacedSource, QueuedFrame, run_live
from holopose.track.motion import MotionModel

SMALL = hp.SetUp.default().replace(shape=(768, 768))
P = SMALL.pattern.period_um
X0, Y0, ALPHA = 55_000.0, 55_000.0, 0.35


@pytest.fixture(scope="module")
def canvas():
    return CanvasSimulator(SMALL, x0_um=X0, y0_um=Y0, alpha_rad=ALPHA, reach_um=120.0,
                           max_z_um=20.0)


# --------------------------------------------------------------------------- motion model
def test_motion_model_predicts_constant_velocity_and_acceleration():
    """Constant velocity: exact with either model; constant acceleration: exact with the
    constant-acceleration model, a lag of the acceleration itself with the default one."""
    m = MotionModel()
    for k in range(5):
        m.update(k, (3.0 * k, -13.5 * k, 1.0, 0.1 - 0.02 * k), (1e-3, 1e-3, 1e-2, 1e-5))
    np.testing.assert_allclose(m.predict(5).mean, (15.0, -67.5, 1.0, 0.0), atol=1e-3)
    for k in range(5, 10):
        m.update(k, (15.0 + 3.0 * (k - 5) + 0.5 * (k - 5) ** 2, -13.5 * k, 1.0, 0.1 - 0.02 * k),
                 (1e-3, 1e-3, 1e-2, 1e-5))
    x10 = 15.0 + 15.0 + 12.5
    assert 0.5 < x10 - m.predict(10).mean[0] < 1.2      # lags by about a = 1
    m = MotionModel(order=2)
    with pytest.raises(RuntimeError):
        m.predict(0)
    assert not m.can_predict(1)

    def pose(k):   # X: constant acceleration; Y: constant speed; Z, alpha: still and turning
        return (10.0 + 2.0 * k + 0.3 * k * k, -5.0 - 13.5 * k, 7.0, 0.2 + 0.01 * k)
    for k in range(6):
        nu = m.update(k, pose(k), (1e-3, 1e-3, 1e-2, 1e-5))
        if k == 0:
            assert np.all(nu == 0)
    assert m.can_predict(6) and not m.can_predict(6 + m.max_gap + 1)
    pr = m.predict(6)
    np.testing.assert_allclose(pr.mean, pose(6), atol=0.02)
    np.testing.assert_allclose(pr.velocity[:2], (2.0 + 0.6 * 6, -13.5), atol=0.05)
    assert pr.acceleration[0] == pytest.approx(0.6, abs=0.02)
    # across a gap of three frames (dropped frames) too
    np.testing.assert_allclose(m.predict(8).mean, pose(8), atol=0.05)
    # the innovation of a change of speed
    nu = m.update(6, (pose(6)[0] + 4.0, *pose(6)[1:]), (1e-3, 1e-3, 1e-2, 1e-5))
    assert nu[0] == pytest.approx(4.0, abs=0.05) and abs(nu[1]) < 0.05
    # a gap longer than max_gap starts again
    m.update(6 + m.max_gap + 5, (0.0, 0.0, 0.0, 0.0), (1e-3,) * 4)
    assert m.updates == 1
    with pytest.raises(ValueError, match="4 finite"):
        MotionModel(process_sigma=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="order"):
        MotionModel(order=3)


# --------------------------------------------------------------------------- the tracker
def _track(canvas, positions, start_process=False, **kw):
    tracker = Tracker(SMALL, reread_every=0, **kw)
    out = []
    for k, (x, y) in enumerate(positions):
        out.append(tracker.update(canvas.frame(X0 + x, Y0 + y, 5.0, seed=k), index=k))
        if k == 0 and start_process:
            assert tracker.start_check_ahead(), tracker._worker and tracker._worker.failed
    return tracker, out


def test_fast_steady_motion_is_tracked_and_a_change_of_speed_remeasured(canvas):
    """1.3 periods a frame (three times the old speed limit, and beyond the fine phases'
    half period), then a dead stop: tracked from the third frame; the stop (an innovation of
    1.3 periods) is re-measured, then tracked again. A stop from 0.85 periods a frame on each
    axis is tracked through (within the gate, and measured right)."""
    v = 1.3 * P
    pos = [(-60 + v * k, -20 + 0.1 * v * k) for k in range(9)]
    pos += [pos[-1]] * 4                                   # stops dead
    tracker, out = _track(canvas, pos)
    modes = [r.mode for r in out]
    assert modes[:9].count("track") >= 6, [(r.mode, r.remeasure, r.note) for r in out]
    assert out[9].mode == "acquire" and out[9].remeasure == "innovation"
    assert out[9].innovation_xy_um > P
    assert modes[-1] == "track"
    for r, (x, y) in zip(out, pos):
        assert r.decoded and max(abs(r.x_um - X0 - x), abs(r.y_um - Y0 - y)) < 0.02
    assert [r.seq for r in out] == list(range(len(out)))
    tracked = [r for r in out if r.mode == "track"]
    assert all(r.remeasure == "" and r.innovation_xy_um < P for r in tracked)
    v = 0.85 * P
    pos = [(-50 + v * k, -50 + v * k) for k in range(7)] + [(-50 + 6 * v, -50 + 6 * v)] * 2
    _, out = _track(canvas, pos)
    assert [r.mode for r in out[-3:]] == ["track"] * 3
    assert out[-2].innovation_xy_um == pytest.approx(v, abs=0.3)
    assert all(abs(r.x_um - X0 - x) < 0.02 for r, (x, _) in zip(out, pos))


@pytest.mark.parametrize("jump_periods, code_lobes", [(1, False), (3, True), (1, True)])
def test_a_period_slip_is_caught_and_never_output(canvas, monkeypatch, jump_periods,
                                                   code_lobes):
    """Steady motion, then the true position jumps by exactly one (three) periods in one
    frame. The fine phases cannot see it (modulo one period): without the code-period lobes
    (forced off here) a one-period jump is a slip, and so is a three-period one with them
    (modulo three periods). The code bits at the tracked site catch both: the frame is
    re-measured and no output is wrong. With the code-period lobes a one-period jump is no
    slip: they measure it (an innovation of one period, within the gate)."""
    if not code_lobes:
        monkeypatch.setattr("holopose.track.tracker.MIN_CODE_SNR", math.inf)
    v = 0.3 * P
    pos = [(-40 + v * k, 10.0) for k in range(6)]
    x_last = pos[-1][0]
    pos += [(x_last + v * k + jump_periods * P, 10.0) for k in range(1, 5)]
    tracker, out = _track(canvas, pos)
    for r, (x, y) in zip(out, pos):
        assert r.decoded and abs(r.x_um - X0 - x) < 0.02 and abs(r.y_um - Y0 - y) < 0.02, \
            [(q.mode, q.remeasure, q.note) for q in out]
    hit = out[6]
    if code_lobes and jump_periods == 1:
        assert hit.mode == "track" and hit.innovation_xy_um == pytest.approx(P, abs=0.1)
        assert tracker.slips_caught == 0
    else:
        assert hit.mode == "acquire" and hit.remeasure == "slip", (hit.mode, hit.note)
        assert tracker.slips_caught == 1 and "period slip" in hit.note
        assert hit.innovation_xy_um < 0.5 * P     # the lobes alone saw no jump
    assert out[-1].mode == "track"


def test_without_the_period_check_a_three_period_jump_would_be_output(canvas):
    """Why the check exists: with it off, the same jump of three periods passes the lobes."""
    v = 0.3 * P
    pos = [(-40 + v * k, 10.0) for k in range(6)]
    pos += [(pos[-1][0] + v + 3 * P, 10.0)]
    _, out = _track(canvas, pos, period_check=False)
    assert out[6].mode == "track" and abs(out[6].x_um - X0 - pos[6][0]) == pytest.approx(
        3 * P, abs=0.05)


def test_the_check_ahead_and_the_lean_product_change_no_pose(canvas, monkeypatch):
    """The tracker's two shortcuts for speed (the period check surveyed at the predicted pose
    on a worker thread or in a child process, and the lean lobe product of a tracked frame)
    give the poses of the plain path: to the bit without the lean product, within picometres
    with it (its noise floor and Newton-step scales come from earlier frames)."""
    import holopose.pattern.lobes as lobes
    v = 0.7 * P
    pos = [(-50 + v * k, -30 + 0.4 * v * k) for k in range(10)]
    plain_measure = lobes.LobeMeter._measure

    def never_lean(self, *a, **k):
        return plain_measure(self, *a, **{**k, "lean": False})
    runs = {}
    for ahead, lean in ((False, False), ("thread", False), ("process", False),
                        ("process", True)):
        if not lean:
            monkeypatch.setattr(lobes.LobeMeter, "_measure", never_lean)
        else:
            monkeypatch.setattr(lobes.LobeMeter, "_measure", plain_measure)
        tracker, out = _track(canvas, pos, check_ahead=ahead,
                              start_process=ahead == "process")
        assert [r.mode for r in out].count("track") >= 8
        runs[ahead, lean] = np.array([(r.x_um, r.y_um, r.z_um, r.sigma_xy_um) for r in out])
        assert (tracker.checks_ahead["decided"] >= 8) == bool(ahead)
        if ahead == "thread":
            assert tracker._pool is not None and tracker.checks_ahead["in_process"] == 0
        if ahead == "process":       # every tracked frame surveyed by the child
            assert tracker.check_ahead_in == "process"
            assert tracker.checks_ahead["in_process"] == tracker.counts["track"]
        tracker.close()
        state = tracker.meter.lobes._lean
        assert (state["turn"] >= 7) == lean      # lean products were measured, or none
    np.testing.assert_array_equal(runs["thread", False], runs[False, False])
    np.testing.assert_array_equal(runs["process", False], runs[False, False])
    np.testing.assert_allclose(runs["process", True][:, :3], runs[False, False][:, :3],
                               atol=1e-4)
    np.testing.assert_allclose(runs["process", True][:, 3], runs[False, False][:, 3],
                               rtol=0.5)


def test_a_survey_worker_that_dies_hands_the_check_back(canvas):
    """The child process killed mid-stream: the tracker warns once, surveys on a thread from
    then on, and no frame is lost or wrong."""
    v = 0.5 * P
    pos = [(-40 + v * k, 5.0) for k in range(8)]
    tracker = Tracker(SMALL, reread_every=0, check_ahead="process")
    out = []
    with pytest.warns(RuntimeWarning, match="survey process"):
        for k, (x, y) in enumerate(pos):
            out.append(tracker.update(canvas.frame(X0 + x, Y0 + y, 5.0, seed=k), index=k))
            if k == 0:
                assert tracker.start_check_ahead()
            if k == 3:
                tracker._worker._proc.kill()
                tracker._worker._proc.wait()
    assert tracker.check_ahead_in == "thread" and tracker._worker is None
    assert [r.mode for r in out].count("track") >= 6
    for r, (x, y) in zip(out, pos):
        assert abs(r.x_um - X0 - x) < 0.05 and abs(r.y_um - Y0 - y) < 0.05
    tracker.close()


def test_the_survey_worker_answers_as_the_check_does(canvas):
    """The child's survey of a frame is the parent's, bit for bit; bad use is refused; its
    map's file is gone once it has started, and the child ends with close()."""
    import os
    from holopose.optics._checks import as_real_image
    from holopose.track.survey_worker import SurveyWorker
    tracker, out = _track(canvas, [(0.0, 0.0), (0.3, 0.1)], check_ahead=False)
    last = tracker._last
    img = as_real_image(canvas.frame(X0 + 0.6, Y0 + 0.2, 5.0, seed=3))
    at = dict(x_um=last.x, y_um=last.y, z_um=last.z, g=(last.gx, last.gy), tilt_cpp=last.tilt)
    mine = tracker.period_check.survey(img, **at)
    with SurveyWorker(SMALL, SMALL.shape) as worker:
        made = worker._path
        with pytest.raises(RuntimeError, match="not started"):
            worker.submit(img, **at)
        assert worker.wait_ready()
        assert not os.path.exists(made)    # unlinked as soon as the child held the map
        worker.submit(img, **at)
        with pytest.raises(RuntimeError, match="one survey at a time"):
            worker.submit(img, **at)
        theirs = worker.result()
        proc = worker._proc
    assert proc.poll() is not None
    assert theirs.site == mine.site and theirs.count == mine.count
    np.testing.assert_array_equal(theirs.score, mine.score)
    assert torch.equal(theirs.contrast, mine.contrast)


def test_period_check_takes_a_contrast_computed_ahead(canvas):
    """The verdict from a contrast image computed beforehand, or decided from a survey made
    at a predicted pose near the tracked one, is the verdict computed inside: a three- or a
    one-period shift is still a slip, found where it is."""
    from holopose.optics._checks import as_real_image
    from holopose.track.periodcheck import PeriodCheck
    # The last frame sits half way between two sites in X: the predicted and the tracked
    # positions may round to different sites.
    half = (math.floor(X0 / P) + 0.5) * P - X0
    tracker, out = _track(canvas, [(half - 0.3, 0.0), (half, 0.2)])
    r = out[-1]
    assert r.mode == "track"
    img = as_real_image(canvas.frame(X0 + half, Y0 + 0.2, 5.0, seed=1))
    check = PeriodCheck(SMALL, SMALL.shape)
    lm = tracker.meter.lobes.measure(img, lattice=(tracker._last.gx, tracker._last.gy,
                                                   tracker._last.tilt), z_prior_um=r.z_um)
    kw = dict(z_um=lm.z_um, g=tuple(np.asarray(g) for g in lm.g),
              tilt_cpp=np.asarray(lm.tilt_cpp))
    contrast = check.contrast(img, lm.z_um + 0.3, lm.tilt_cpp)
    # A survey made ahead at a pose 0.1 periods off (a prediction), on the other side of the
    # half period, decided on the pose.
    survey = check.survey(img, x_um=X0 + half - 0.1 * P, y_um=r.y_um - 0.1 * P,
                          contrast=contrast, **kw)
    for dx in (0.0, 3 * P, -P):
        inside = check.check(img, x_um=r.x_um + dx, y_um=r.y_um, **kw)
        ahead = check.check(img, x_um=r.x_um + dx, y_um=r.y_um, contrast=contrast, **kw)
        decided = check.decide(survey, x_um=X0 + half + 0.1 * P + dx, y_um=r.y_um)
        assert inside.ok == ahead.ok == decided.ok == (dx == 0.0)
        assert inside.shift == ahead.shift == decided.shift
        assert ahead.correlation == pytest.approx(inside.correlation, abs=0.02)
        assert decided.correlation == pytest.approx(inside.correlation, abs=0.1)
    assert inside.shift == (1, 0)
    assert "periods from the surveyed" in check.decide(survey, x_um=r.x_um + 40 * P,
                                                       y_um=r.y_um).reason


def test_valid_correlations_match_a_direct_sum():
    from holopose.track.periodcheck import _valid_correlations
    rng = np.random.default_rng(3)
    image = (rng.random((31, 27)) > 0.5).astype(float)
    k1, k2 = rng.normal(size=(9, 8)), rng.normal(size=(9, 8))
    got = _valid_correlations(image, k1, k2)
    for k, g in zip((k1, k2), got):
        want = np.array([[np.sum(image[a:a + 9, b:b + 8] * k) for b in range(20)]
                         for a in range(23)])
        np.testing.assert_allclose(g, want, atol=1e-10)


def test_switch_interval_is_set_for_a_block_and_restored():
    import sys
    from holopose.track.run import switch_interval
    before = sys.getswitchinterval()
    with switch_interval(0.0007):
        assert sys.getswitchinterval() == pytest.approx(0.0007)
    assert sys.getswitchinterval() == before
    with switch_interval(None):
        assert sys.getswitchinterval() == before
    with pytest.raises(ValueError, match="switch interval"):
        with switch_interval(0.0):
            pass


def test_rotation_is_predicted(canvas):
    """A steady rotation of 0.03 rad a frame (beyond the old 0.02 limit) is tracked."""
    poses = [hp.Pose(x_um=X0, y_um=Y0, z_um=3.0, alpha_rad=ALPHA + 0.03 * k) for k in range(6)]
    frames = simulate_batch(SMALL, poses, seed=5).numpy().astype(np.uint8)
    tracker = Tracker(SMALL, reread_every=0)
    out = [tracker.update(f, index=k) for k, f in enumerate(frames)]
    assert [r.mode for r in out[3:]] == ["track"] * 3, [(r.mode, r.note) for r in out]
    for r, p in zip(out, poses):
        assert abs(math.remainder(r.alpha_rad - p.alpha_rad, 2 * math.pi)) < 1e-4
        assert abs(r.x_um - p.x_um) < 0.02


# --------------------------------------------------------------------------- frame queue
def test_frame_queue_drops_the_oldest_and_counts_every_drop():
    q = FrameQueue(2)
    assert [q.put(QueuedFrame(k, 0.0, None)) for k in range(5)] == [0, 0, 1, 1, 1]
    assert q.dropped == 3 and q.dropped_indices == [0, 1, 2] and len(q) == 2
    item, dropped = q.get()
    assert item.index == 3 and dropped == 3
    q.close()
    assert q.get()[0].index == 4 and q.get() is None
    with pytest.raises(RuntimeError):
        q.put(QueuedFrame(9, 0.0, None))
    assert q.stats() == {"put": 5, "dropped": 3, "skipped": 0, "got": 2, "max_depth": 2,
                         "maxsize": 2}
    with pytest.raises(ValueError):
        FrameQueue(0)
    # After a stall: the newest frame, the older ones dropped and counted.
    q = FrameQueue(3)
    for k in range(3):
        q.put(QueuedFrame(k, 0.0, None))
    item, dropped = q.get(newest=True)
    assert item.index == 2 and dropped == 2 and q.dropped_indices == [0, 1] and len(q) == 0
    assert q.stats()["skipped"] == 2
    q.put(QueuedFrame(3, 0.0, None))
    assert q.get(newest=True) == (QueuedFrame(3, 0.0, None), 2)     # nothing older: no drop


def test_paced_source_delivers_in_order_and_closes():
    q = FrameQueue(100)
    src = PacedSource([np.zeros(2)] * 3, q, fps=500.0, count=7).start()
    src.join(5.0)
    got = []
    while (item := q.get(timeout_s=1.0)) is not None:
        got.append(item[0].index)
    assert got == list(range(7)) and len(src.late_ms) == 7


# --------------------------------------------------------------------------- live stream
def test_live_stream_carries_seq_and_frame_drops(canvas):
    """Frames through a queue that drops (a slow tracker), tracked and published: the client
    sees seq without gaps, the dropped frames as gaps in ``frame`` and in
    ``frames_dropped``. After the first frame (measured absolutely) the loop takes the
    newest frame held, the older one dropped and counted."""
    pos = [(-30 + 0.2 * P * k, 0.0) for k in range(8)]
    frames = [canvas.frame(X0 + x, Y0 + y, 5.0, seed=k) for k, (x, y) in enumerate(pos)]
    q = FrameQueue(3)
    for k in range(6):                     # 0, 1, 2 dropped: the tracker was not there yet
        q.put(QueuedFrame(k, float(k), frames[k]))
    received: list[dict] = []
    with PoseServer() as server:
        host, port = server.address

        def client() -> None:
            with socket.create_connection((host, port), timeout=30) as sock:
                lines = sock.makefile("r", encoding="utf-8")
                json.loads(lines.readline())
                for line in lines:
                    received.append(json.loads(line))
        th = threading.Thread(target=client)
        th.start()
        assert server.wait_for_clients(1, 10.0)
        tracker = Tracker(SMALL, reread_every=0)
        done = threading.Event()

        def later() -> None:               # two more frames while the tracker works
            done.wait(30)
            q.put(QueuedFrame(6, 6.0, frames[6]))
            q.put(QueuedFrame(7, 7.0, frames[7]))
            q.close()
        feeder = threading.Thread(target=later)
        feeder.start()

        class Signal:
            def publish(self, record):
                if record["frame"] == 5:
                    done.set()
        summary = run_live(q, tracker, publishers=[server, Signal()])
        feeder.join()
        server.close(timeout_s=5.0)
        th.join(10.0)
    assert [r["seq"] for r in received] == list(range(len(received))) == list(range(4))
    assert [r["frame"] for r in received] == [3, 5, 6, 7]       # 4 skipped after 3's acquire
    assert received[0]["mode"] == "acquire"
    assert [r["frames_dropped"] for r in received] == [3, 4, 4, 4]
    assert summary["queue"]["dropped"] == q.dropped == 4 and q.dropped_indices == [0, 1, 2, 4]
    assert summary["queue"]["skipped"] == 1
    assert all(r["dropped"] == 0 for r in received)       # none lost on the socket
    assert all(r["decoded"] for r in received) and received[-1]["mode"] == "track"
    assert summary["frames"] == 4


def test_the_code_re_read_in_a_child_process(canvas):
    """reread_ahead: the frames due for a code re-read are read by a child process while
    tracking goes on; its answers are compared with the positions tracked for those frames.
    A tracked position three periods off (forced here) is caught when its answer comes: the
    frame at hand is measured absolutely, with remeasure "reread"."""
    import select
    v = 0.4 * P
    tracker = Tracker(SMALL, reread_every=3, check_ahead="process", reread_ahead=True)
    out = []
    forced = False
    for k in range(30):
        x, y = -40 + v * k, 5.0
        out.append(tracker.update(canvas.frame(X0 + x, Y0 + y, 5.0, seed=k), index=k))
        if k == 0:
            assert tracker.start_check_ahead()
        if tracker.rereads_ahead["agreed"] >= 2 and not forced \
                and tracker._reread_pending is not None:
            frame, xt, yt, n = tracker._reread_pending
            tracker._reread_pending = (frame, xt + 3 * P, yt, n)    # as if it had slipped
            forced = True
        if tracker._reread_pending is not None and tracker._rereader is not None:
            # Its answer, before the next frame (the child runs in the idle time only, which
            # a loaded machine may not leave it for a while).
            select.select([tracker._rereader._proc.stdout], [], [], 120.0)
    tracker.close()
    assert tracker.rereads_ahead["agreed"] >= 2, tracker.rereads_ahead
    assert tracker.rereads_ahead["corrected"] == 1 and forced
    assert [r.remeasure for r in out].count("reread") == 1
    assert "reread" not in [r.mode for r in out]      # the frames read there stay "track"
    assert any("code re-read of frame" in r.note and "agreed" in r.note for r in out)
    for r, k in zip(out, range(30)):
        assert abs(r.x_um - X0 - (-40 + v * k)) < 0.05


def test_a_code_re_read_overtaken_by_an_absolute_measurement_is_dropped(canvas):
    """An answer that comes after the track was measured absolutely again is stale: counted,
    not applied."""
    import select
    tracker = Tracker(SMALL, reread_every=2, check_ahead="process", reread_ahead=True)
    tracker.update(canvas.frame(X0, Y0, 5.0, seed=0), index=0)
    assert tracker.start_check_ahead()
    k = 1
    while tracker._reread_pending is None and k < 12:
        tracker.update(canvas.frame(X0 + 0.3 * k, Y0, 5.0, seed=k), index=k)
        k += 1
    assert tracker._reread_pending is not None
    tracker.reset()                       # the next frame is measured absolutely
    # The child runs in the idle time only: on a loaded machine its answer takes a while.
    out = tracker._rereader._proc.stdout
    assert select.select([out], [], [], 120.0)[0], "the re-read child never answered"
    for j in range(k, k + 3):
        tracker.update(canvas.frame(X0 + 0.3 * j, Y0, 5.0, seed=j), index=j)
    tracker.close()
    assert tracker.rereads_ahead["stale"] == 1 and tracker.rereads_ahead["corrected"] == 0


def test_a_code_re_read_that_never_answers_goes_back_to_the_tracking_thread(canvas):
    """The re-read child runs in idle time only; one that has not answered for
    REREAD_AHEAD_LATE_FRAMES frames (a machine without idle time) is given up, with a warning,
    and the re-reads are made on the tracking thread again (mode "reread")."""
    from holopose.track.tracker import REREAD_AHEAD_LATE_FRAMES
    tracker = Tracker(SMALL, reread_every=2, check_ahead="process", reread_ahead=True)
    tracker.update(canvas.frame(X0, Y0, 5.0, seed=0), index=0)
    assert tracker.start_check_ahead()
    late = 10 + REREAD_AHEAD_LATE_FRAMES
    tracker._reread_pending = (-late, X0, Y0, tracker._absolutes)     # as if never answered
    out = []
    with pytest.warns(RuntimeWarning, match="has not answered"):
        for k in range(1, 8):
            out.append(tracker.update(canvas.frame(X0 + 0.3 * k, Y0, 5.0, seed=k), index=k))
    tracker.close()
    assert not tracker.reread_ahead and tracker._rereader is None
    assert "reread" in [r.mode for r in out]
