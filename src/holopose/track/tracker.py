"""`Tracker`: the pose of every frame of a stream, at a fraction of an absolute measurement.

The first frame (and any frame after a doubt) gets a full absolute measurement
(:class:`holopose.pose.spectral.AbsoluteMeter`: Talbot-phase Z, a reduced reconstruction, the
code). Later frames are measured from their lattice lobes alone (:class:`holopose.pattern.lobes.
LobeMeter`), around the pose a motion model predicts (:class:`holopose.track.motion.
MotionModel`, a constant-acceleration Kalman filter on X, Y, Z and alpha):

- Z from the Talbot phases, on the branch nearest the predicted Z;
- X, Y: the code-period lobes (1/3 and 2/3 of the lattice frequency) give the position modulo
  three periods, unwrapped around the prediction; the fine phases (modulo one period) then on
  the period nearest that;
- alpha from the lattice vectors (predicted by the model's rotation), whose labelling (which
  one is pattern x) is carried along.

So a fast but steady motion is tracked: what is gated is the *innovation* (measured minus
predicted), i.e. a change of speed, not the speed. A tracked position is then checked for a
period slip by a few code bits read at the tracked site (:class:`holopose.track.periodcheck.
PeriodCheck`); a slip is never output: the frame is measured again absolutely, and the
record says why (``remeasure``). The code is also read in full every ``reread_every`` frames
from the same lobes. A frame without the pattern gives ``decoded = False`` and the next frames
try to acquire it again.
"""
from __future__ import annotations

import math
import os
import sys
import time
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from holopose.optics._checks import as_real_image
from holopose.optics.setup import SetUp
from holopose.pattern.tilt import ramp_tilt
from holopose.pose.spectral import AbsoluteMeter, AbsoluteResult
from holopose.track.motion import MotionModel
from holopose.track.periodcheck import (CONTRAST_Z_TOLERANCE_UM, SURVEY_TOLERANCE_PERIODS,
                                        PeriodCheck)
from holopose.track.priority import check_priority
from holopose.track.records import POSE_COLUMNS, REMEASURE_REASONS
from holopose.track.survey_worker import START_TIMEOUT_S, RereadWorker, SurveyWorker

__all__ = ["Tracker", "TrackedPose"]

#: Largest RMS residual of the Talbot fit over the lobe pairs before the frame is doubted, rad.
MAX_TALBOT_RESIDUAL = 0.3
#: Largest X/Y innovation (tracked minus predicted position) accepted, in periods. The
#: code-period lobes measure it unambiguously within +-1.5 periods; a larger one is a change
#: of speed (or a jump) and gets a full measurement.
GATE_PERIODS = 1.0
#: An absolute measurement farther than this from the motion model's prediction (periods)
#: starts the model again from it (a jump: the velocity before it means nothing after it).
RESTART_PERIODS = 0.25
#: Tracked frames before a ``check_ahead="process"`` tracker starts its child process (a
#: second or two to start, on the thread path meanwhile); :meth:`Tracker.start_check_ahead`
#: starts it at once.
PROCESS_AFTER_TRACKED = 10
#: Frames a code re-read handed to its child process may wait for an answer (at least; four
#: re-read intervals if longer) before the tracker re-reads on its own thread again: the child
#: runs in the cores' idle time, which a fully loaded machine does not have.
REREAD_AHEAD_LATE_FRAMES = 100
#: Largest Z innovation accepted without a full measurement, um.
MAX_Z_STEP_UM = 10.0
#: Largest change of a lattice vector from its prediction in one frame, cycles/px (the lobes'
#: Newton step reaches about 2e-3; on the default set-up 2e-4 is 0.17 degrees of rotation
#: rate change, or 0.3 % of scale).
MAX_LATTICE_STEP_CPP = 2e-4
#: Fastest rotation tracked, rad per frame: the lattice lobes are read in one product at the
#: predicted lattice; faster rotations are measured absolutely every frame.
MAX_TURN_RAD = 0.05
#: Weakest code-period lobe (signal to noise) used for the three-period unwrap; weaker, the
#: fine phases are unwrapped around the prediction directly (the gate is then half a period).
MIN_CODE_SNR = 6.0


@dataclass(frozen=True)
class TrackedPose:
    """The pose of one frame of a stream (see :mod:`holopose.track.records` for the columns).

    ``mode`` is "acquire" (full absolute measurement), "track" (lobes only), "reread" (lobes,
    and the code read again and found in agreement), "lost" or "error". ``beta_rad``,
    ``gamma_rad``: the out-of-plane tilt from every frame's phase ramp
    (:func:`holopose.pattern.tilt.ramp_tilt`), ``sigma_tilt_rad`` the larger of their sigmas.
    ``sigma_z_um`` includes the Talbot fit's misfit (and, on an acquisition whose two best
    branches were not told apart, both of them: ``z_ambiguous``); ``z_chi2_dof`` and
    ``z_pairs`` are the fit's chi^2 / dof and its lobe pairs (:mod:`holopose.pattern.talbot`).

    ``seq``: the record's sequence number in its stream (0, 1, 2, ... without gaps, whatever
    happened to the frames); ``frames_dropped``: frames the stream dropped before tracking so
    far (a bounded frame queue, :class:`holopose.track.live.FrameQueue`; 0 without one).
    ``innovation_xy_um``: the larger of the X and Y innovations (measured minus predicted by
    the motion model), um, and ``innovation_z_um`` the Z one (signed), um; NaN without a
    prediction. ``remeasure``: why this frame got a full measurement ("" when it did not; see
    :data:`holopose.track.records.REMEASURE_REASONS`).
    """

    frame: int
    t_s: float
    x_um: float
    y_um: float
    z_um: float
    alpha_rad: float
    decoded: bool
    mode: str
    sigma_xy_um: float
    sigma_z_um: float
    time_ms: float
    note: str = ""
    beta_rad: float = math.nan
    gamma_rad: float = math.nan
    sigma_tilt_rad: float = math.nan
    z_chi2_dof: float = math.nan
    z_pairs: int = 0
    z_ambiguous: bool = False
    seq: int = 0
    frames_dropped: int = 0
    innovation_xy_um: float = math.nan
    innovation_z_um: float = math.nan
    remeasure: str = ""

    def to_record(self) -> dict[str, Any]:
        """The flat record every sink writes (keys: ``POSE_COLUMNS``)."""
        d = asdict(self)
        d["decoded"] = int(self.decoded)
        d["z_ambiguous"] = int(self.z_ambiguous)
        return {k: d[k] for k in POSE_COLUMNS}


@dataclass
class _State:
    frame: int
    x: float
    y: float
    z: float
    alpha: float
    gx: np.ndarray
    gy: np.ndarray
    tilt: np.ndarray


def _rotate(g: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * g[0] - s * g[1], s * g[0] + c * g[1]])


class Tracker:
    """Follows the pattern's pose through a stream of frames of one shape.

    Args:
        setup: the set-up.
        shape: (H, W) of the frames; default the set-up's (the first frame fixes it if None
            and it differs: every later frame must have the same shape).
        reread_every: frames between two code readings while tracking (0: never, only on
            doubt).
        z_prior_um: a Z to start from (within +-30 um) when the target may sit beyond the
            Talbot-phase Z range (+-``AbsoluteMeter.z_span_um``); None measures Z absolutely.
        crop: the reduced reconstruction used for code readings (see
            :class:`holopose.pose.spectral.AbsoluteMeter`; "auto": half the frame's rows and
            columns on the default set-up, for any frame size).
        motion: the motion model (default :class:`holopose.track.motion.MotionModel()`).
        gate_periods: largest X/Y innovation tracked, periods (default :data:`GATE_PERIODS`;
            at most 1.4: the code-period lobes measure it within +-1.5).
        period_check: check every tracked frame's period with a few code bits
            (:class:`holopose.track.periodcheck.PeriodCheck`, about 3 ms a frame on a CPU).
            Off, a jump of a multiple of three periods that the motion model did not expect
            (27 um on the default set-up, in one frame) is caught only by the next code
            re-read.
        check_ahead: survey the period check's code bits at the predicted pose while the
            frame's lobes are measured (:meth:`holopose.track.periodcheck.PeriodCheck.survey`:
            the two overlap on a second core), and decide on the measured pose from it when
            the two agree within ``SURVEY_TOLERANCE_PERIODS`` in X, Y and
            ``CONTRAST_Z_TOLERANCE_UM`` in Z (else the check runs again at the measured pose,
            reusing the contrast image when Z agrees). ``"process"`` (or True): in a child
            process (:class:`holopose.track.survey_worker.SurveyWorker`, started after
            :data:`PROCESS_AFTER_TRACKED` tracked frames or by :meth:`start_check_ahead`;
            until it is ready, a second or two, on a worker thread); on a
            thread the survey and the lobes wait on each other for the interpreter's lock and
            save little (on the default set-up 8.6-9.9 ms for both against 5.5 ms for the
            lobes alone). ``"thread"``: on a worker thread. False: after the lobes, on the
            calling thread. None (default): ``"process"`` when the process has a core beyond
            torch's intra-op threads (the cores it may run on, ``os.sched_getaffinity``,
            against ``torch.get_num_threads()``), else False: the survey would fight the
            lobes' matrix product for the cores (``torch.set_num_threads(1)`` on 2 cores).
            :meth:`close` ends the child (so does the tracker's garbage collection, and the
            end of this process).
        reread_ahead: the periodic code re-read (``reread_every``) in a child process too
            (:class:`holopose.track.survey_worker.RereadWorker`, in the cores' idle time), so
            that a live loop never waits the tens of ms a full code reading takes: the frame
            due for it is handed over and tracking goes on; when the answer comes (a few
            frames later) the code's position of that frame is compared with the one tracked
            for it, and a disagreement re-measures the frame at hand absolutely
            (``remeasure = "reread"``). Frames re-read this way keep the mode "track" (their
            note says so); ``rereads_ahead`` counts the answers. Needs ``check_ahead`` in a
            process (else ignored); until the child is ready the re-read waits; a child that
            has not answered within :data:`REREAD_AHEAD_LATE_FRAMES` frames (it runs in the
            cores' idle time) hands the re-read back to the tracking thread. Off by
            default: the answers' timing depends on the machine, so a file tracked twice
            could differ in its notes; ``holopose track`` turns it on for live sources.
        realtime_priority: the survey's child process at Linux ``SCHED_FIFO`` with this
            priority (1..49, :mod:`holopose.track.priority`), and :func:`holopose.track.live.
            run_live`'s tracking thread too: the threads a pose waits for preempt everything
            else that runs. None (default): the normal policy. Without the right to it (root,
            ``CAP_SYS_NICE`` or ``ulimit -r``) a :class:`RuntimeWarning` says so and all runs
            at the normal policy. The code re-read's child stays in the idle time.

    ``counts`` holds the number of frames of each mode, ``remeasures`` the full measurements by
    reason (:data:`holopose.track.records.REMEASURE_REASONS`), ``slips_caught`` the tracked
    positions the period check found on a wrong period (re-measured, never output), and
    ``rereads_corrected`` the code readings that disagreed with the tracked position (the
    tracked one was replaced).
    """

    def __init__(self, setup: SetUp, *, shape: tuple[int, int] | None = None,
                 reread_every: int = 25, z_prior_um: float | None = None,
                 crop: int | tuple[int, int] | str = "auto",
                 motion: MotionModel | None = None, gate_periods: float = GATE_PERIODS,
                 period_check: bool = True, check_ahead: bool | str | None = None,
                 reread_ahead: bool = False, realtime_priority: int | None = None):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        self.realtime_priority = check_priority(realtime_priority)
        if not isinstance(reread_every, int) or reread_every < 0:
            raise ValueError(f"reread_every must be an integer >= 0, got {reread_every!r}")
        if not (isinstance(gate_periods, (int, float)) and 0 < gate_periods <= 1.4):
            raise ValueError(f"gate_periods must be in (0, 1.4], got {gate_periods!r}")
        if motion is not None and not isinstance(motion, MotionModel):
            raise TypeError(f"motion must be a holopose.track.motion.MotionModel, got "
                            f"{type(motion).__name__}")
        self.setup = setup
        self.reread_every = reread_every
        self.z_prior_um = z_prior_um
        self.crop = crop
        self.gate_periods = float(gate_periods)
        self.use_period_check = bool(period_check)
        if check_ahead not in (None, True, False, "process", "thread"):
            raise ValueError(f"check_ahead must be None, True, False, 'process' or 'thread', "
                             f"got {check_ahead!r}")
        if check_ahead is None:
            cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                     else os.cpu_count() or 1)
            check_ahead = cores > torch.get_num_threads()
        if check_ahead is True:
            check_ahead = "process"
        if check_ahead == "process" and sys.platform == "win32":
            check_ahead = "thread"     # the worker's pipes are waited on with select()
        self.check_ahead = bool(check_ahead)
        #: where the survey ahead runs: "process", "thread", or "" (no survey ahead)
        self.check_ahead_in = check_ahead if check_ahead else ""
        self._pool: ThreadPoolExecutor | None = None
        self._worker: SurveyWorker | None = None
        self.reread_ahead = bool(reread_ahead) and self.check_ahead_in == "process"
        self._rereader: RereadWorker | None = None
        self._reread_pending: tuple[int, float, float, int] | None = None
        self._absolutes = 0
        self.shape: tuple[int, int] | None = tuple(shape) if shape is not None else None
        self.meter: AbsoluteMeter | None = None
        self.period_check: PeriodCheck | None = None
        self.motion = motion if motion is not None else MotionModel()
        self.reset_counters()
        self.reset()

    def reset_counters(self) -> None:
        """Zero every counter (``counts``, ``remeasures``, ``rereads_corrected``,
        ``slips_caught``, ``checks_ahead``) and the records' ``seq``; the stream's history
        stays (see :meth:`reset`)."""
        self.counts: dict[str, int] = {"acquire": 0, "track": 0, "reread": 0, "lost": 0,
                                       "error": 0}
        self.remeasures: dict[str, int] = {k: 0 for k in REMEASURE_REASONS}
        self.rereads_corrected = 0
        self.slips_caught = 0
        #: period checks decided from the survey made ahead, and those made again after the
        #: lobes (the measured pose too far from the prediction)
        self.checks_ahead = {"decided": 0, "redone": 0, "in_process": 0}
        #: answers of the code re-reads made in a child process (``reread_ahead``): agreed
        #: with the tracked position, corrected it (the frame at hand re-measured), failed
        #: to read, or stale (an absolute measurement came first)
        self.rereads_ahead = {"agreed": 0, "corrected": 0, "failed": 0, "stale": 0}
        self._seq = 0

    def start_check_ahead(self, wait_s: float = START_TIMEOUT_S) -> bool:
        """Start the check-ahead child processes now (the survey's, and the code re-read's
        with ``reread_ahead``; they start by themselves after :data:`PROCESS_AFTER_TRACKED`
        tracked frames) and wait up to ``wait_s`` for them: a live loop that must not begin
        on the slower thread path calls it after its first frame. False if there is none to
        start (``check_ahead_in`` is not "process", or no frame has fixed the shape yet) or
        one did not start (its ``failed`` says why)."""
        if self.check_ahead_in != "process" or self.shape is None or not self.use_period_check:
            return False
        self._meter(self.shape)
        worker = self._survey_worker()
        rereader = self._reread_worker()
        ok = worker is not None and worker.wait_ready(wait_s)
        if rereader is not None:
            ok = rereader.wait_ready(wait_s) and ok
        return ok

    def close(self) -> None:
        """End the check-ahead workers (child processes or thread); the tracker stays usable
        (a later tracked frame starts new ones)."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
        if self._rereader is not None:
            self._rereader.close()
            self._rereader = None
            self._reread_pending = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> "Tracker":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _survey_worker(self, start: bool = True) -> "SurveyWorker | None":
        if self._worker is None and self.check_ahead_in == "process" and start:
            assert self.shape is not None
            try:
                self._worker = SurveyWorker(self.setup, self.shape,
                                            realtime_priority=self.realtime_priority)
            except OSError as exc:
                self._worker_failed(f"could not start ({exc})")
        return self._worker

    def _reread_worker(self, start: bool = True) -> "RereadWorker | None":
        if self._rereader is None and self.reread_ahead and start:
            assert self.shape is not None
            try:
                self._rereader = RereadWorker(self.setup, self.shape, crop=self.crop)
            except OSError as exc:
                self._rereader_failed(f"could not start ({exc})")
        return self._rereader

    def _rereader_failed(self, why: str) -> None:
        warnings.warn(f"the code re-read process {why}: re-reading on the tracking thread "
                      f"from now on", RuntimeWarning, stacklevel=3)
        if self._rereader is not None:
            self._rereader.close()
        self._rereader = None
        self._reread_pending = None
        self.reread_ahead = False

    def _worker_failed(self, why: str) -> None:
        warnings.warn(f"the period check's survey process {why}: surveying on a thread "
                      f"from now on", RuntimeWarning, stacklevel=3)
        if self._worker is not None:
            self._worker.close()
        self._worker = None
        self.check_ahead_in = "thread"

    def note_error(self) -> None:
        """Count a frame that could not be measured (unreadable, or refused by :meth:`update`);
        the stream's history is kept, so the next good frame is tracked from the last pose."""
        self.counts["error"] += 1
        self._seq += 1

    def reset(self) -> None:
        """Forget the stream's history: the next frame is measured absolutely."""
        self._last: _State | None = None
        self._since_read = 0
        self._frame = -1
        self._offsets = (0.0, 0.0)
        self._code_offsets = (math.nan, math.nan)
        self.motion.reset()

    # ------------------------------------------------------------------ helpers
    def _meter(self, shape: tuple[int, int]) -> AbsoluteMeter:
        if self.shape is None:
            self.shape = shape
        if shape != self.shape:
            raise ValueError(f"frame of {shape[0]} x {shape[1]} px in a stream of "
                             f"{self.shape[0]} x {self.shape[1]} px frames")
        if self.meter is None:
            self.meter = AbsoluteMeter(self.setup, self.shape, crop=self.crop)
            if self.use_period_check:
                self.period_check = PeriodCheck(self.setup, self.shape)
        return self.meter

    def _lose(self) -> None:
        self._last = None
        self.motion.reset()

    def _record(self, frame: int, t_s: float, state: _State | None, mode: str, t0: float,
                sigma_xy: float = math.nan, sigma_z: float = math.nan, note: str = "",
                z_um: float = math.nan,
                sigma_tilt_cpp: tuple[float, float] = (math.nan, math.nan),
                lobes: Any = None, innovation: tuple[float, float] = (math.nan, math.nan),
                remeasure: str = "") -> TrackedPose:
        self.counts[mode] += 1
        if remeasure:
            self.remeasures[remeasure] = self.remeasures.get(remeasure, 0) + 1
        seq = self._seq
        self._seq += 1
        ms = (time.perf_counter() - t0) * 1e3
        fit = ({"z_chi2_dof": lobes.z_chi2_dof, "z_pairs": lobes.z_pairs,
                "z_ambiguous": lobes.z_ambiguous} if lobes is not None and lobes.found else {})
        extra = dict(seq=seq, innovation_xy_um=float(innovation[0]),
                     innovation_z_um=float(innovation[1]), remeasure=remeasure)
        if state is None:
            return TrackedPose(frame, t_s, math.nan, math.nan, z_um, math.nan, False, mode,
                               math.nan, sigma_z, ms, note, **fit, **extra)
        s = self.setup
        tilt = ramp_tilt(state.tilt, sigma_tilt_cpp, wavelength_um=s.wavelength_um,
                         pixel_um=s.pixel_um, reflection=s.reflection)
        return TrackedPose(frame, t_s, state.x, state.y, state.z,
                           math.remainder(state.alpha, 2 * math.pi), True, mode,
                           sigma_xy, sigma_z, ms, note, tilt["beta_rad"], tilt["gamma_rad"],
                           max(tilt["sigma_beta_rad"], tilt["sigma_gamma_rad"]), **fit,
                           **extra)

    def _calibrate_code(self, state: _State, code_single: tuple[float, float]) -> None:
        """The code-period lobes' constants (rad) that map their phases to the position
        modulo three periods, from a position known to be right."""
        p3 = 3 * self.setup.pattern.period_um
        self._code_offsets = tuple(
            math.remainder(c - 2 * math.pi * (pos % p3) / p3, 2 * math.pi)
            if math.isfinite(c) else math.nan
            for c, pos in zip(code_single, (state.x, state.y)))

    def _accept(self, state: _State, sigmas: tuple[float, float, float, float],
                restart: bool) -> None:
        """A pose taken as right: the motion model learns it."""
        if restart:
            self.motion.reset()
        meas = (state.x, state.y, state.z, state.alpha)
        if self.motion.started and self.motion.frame is not None:
            # alpha continuous for the filter (the lattice labelling is carried along)
            pred = self.motion.predict(max(state.frame, self.motion.frame)).mean[3]
            meas = (state.x, state.y, state.z,
                    pred + math.remainder(state.alpha - pred, 2 * math.pi))
        self.motion.update(state.frame, meas, sigmas)
        self._last = state

    def _reread_answer(self) -> dict[str, Any] | None:
        """The code re-read's answer, if one has come for the current track (a stale one,
        from before an absolute measurement, is counted and dropped)."""
        rereader = self._rereader
        if rereader is None or self._reread_pending is None:
            return None
        try:
            msg = rereader.poll()
        except RuntimeError:
            self._rereader_failed(rereader.failed)
            return None
        if msg is None:
            return None
        frame, x, y, absolutes = self._reread_pending
        self._reread_pending = None
        if absolutes != self._absolutes or msg["index"] != frame:
            self.rereads_ahead["stale"] += 1
            return None
        return {**msg, "frame": frame, "x_tracked": x, "y_tracked": y}

    def _accept_absolute(self, frame: int, res: AbsoluteResult, restart: bool) -> _State:
        gx, gy, tilt = res.axes
        state = _State(frame, res.x_um, res.y_um, res.z_um, res.alpha_rad, gx, gy, tilt)
        pp = res.pattern
        sxy = max(pp.sigma_um) if pp is not None else 1e-3
        lm = res.lobes
        self._accept(state, (sxy, sxy, lm.sigma_z_fit_um, 1e-4), restart)
        self._since_read = 0
        self._absolutes += 1       # a code re-read handed over before this one is stale
        # 0 or pi (dark dots): snapped, so that the phase noise of one frame is not carried.
        self._offsets = tuple(math.pi * round(o / math.pi) for o in res.phase_offsets)
        self._code_offsets = (math.nan, math.nan)   # set by the next tracked frame's lobes
        return state

    # ------------------------------------------------------------------ update
    def update(self, frame: Any, *, index: int | None = None, t_s: float | None = None
               ) -> TrackedPose:
        """The pose of the next frame (H, W), raw DN.

        Args:
            frame: the camera frame.
            index: its frame number (default: one more than the last); the motion model
                predicts across a gap in the numbers (a dropped frame) with its real length.
            t_s: its timestamp, s (default: NaN).

        Raises:
            ValueError: a frame of another shape than the stream's, NaN values, a constant
                frame.
        """
        t0 = time.perf_counter()
        index = self._frame + 1 if index is None else int(index)
        self._frame = index
        t_s = math.nan if t_s is None else float(t_s)
        img = as_real_image(frame, name="frame", allow_constant=True)
        meter = self._meter(tuple(img.shape))
        p = self.setup.pattern.period_um
        sample = img[::8, ::8]    # a blank frame is blank everywhere; 1/64 of it says so
        low, high = torch.aminmax(sample)
        if float(low) == float(high):
            self._lose()
            return self._record(index, t_s, None, "lost", t0, note="blank frame (constant)")

        last = self._last
        if last is None:
            return self._acquire(img, index, t_s, t0, self.z_prior_um, note="",
                                 remeasure="start")
        ahead = index - last.frame
        if not (0 < ahead <= self.motion.max_gap) or not self.motion.started:
            return self._acquire(img, index, t_s, t0, last.z, note="", remeasure="gap",
                                 restart=True)
        if self.motion.updates >= 2:
            pr = self.motion.predict(index)
            px, py, pz, pa = (float(v) for v in pr.mean)
            turn = abs(float(pr.velocity[3]))
        else:
            # One pose and no velocity yet: predicted to stay; the code-period lobes measure
            # the step within +-1.5 periods, the gate and the period check do the rest.
            px, py, pz, pa = last.x, last.y, last.z, last.alpha
            turn = 0.0
        if turn > MAX_TURN_RAD:
            return self._acquire(img, index, t_s, t0, pz, note="", remeasure="turn")
        dalpha = pa - last.alpha
        gx_p, gy_p = _rotate(last.gx, dalpha), _rotate(last.gy, dalpha)
        ahead: Future | None = None
        in_process = False
        if self.period_check is not None and self.check_ahead:
            survey_at = dict(x_um=px, y_um=py, z_um=pz, g=(gx_p, gy_p), tilt_cpp=last.tilt)
            # A stream, not a handful of frames, is worth a child process.
            start = self.counts["track"] >= PROCESS_AFTER_TRACKED
            worker = self._survey_worker(start=start)
            self._reread_worker(start=start)
            if worker is not None and worker.poll_ready():
                try:
                    worker.submit(img, **survey_at)
                    in_process = True
                except RuntimeError:
                    self._worker_failed(worker.failed)
            elif worker is not None and worker.failed:
                self._worker_failed(worker.failed)
            if not in_process:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(1,
                                                    thread_name_prefix="holopose-period-check")
                ahead = self._pool.submit(self.period_check.survey, img, **survey_at)
        # A frame due for its code re-read here keeps every code lobe for it (a full
        # product); one re-read in a child process is measured there.
        reread_due = (bool(self.reread_every) and not self.reread_ahead
                      and self._since_read + 1 >= self.reread_every)
        lm = meter.lobes._measure(img, time.perf_counter(), (gx_p, gy_p, last.tilt), pz,
                                  None, None, code_phases=True, lean=not reread_due)
        # Waited for on every path: the next frame's survey must not queue behind it.
        survey = ahead.result() if ahead is not None else None
        if in_process:
            assert self._worker is not None
            try:
                survey = self._worker.result()
                self.checks_ahead["in_process"] += 1
            except RuntimeError:
                self._worker_failed(self._worker.failed)
        if survey is not None and not (lm.found
                                       and abs(lm.z_um - pz) <= CONTRAST_Z_TOLERANCE_UM):
            survey = None
        if not lm.found:
            self._lose()
            return self._record(index, t_s, None, "lost", t0, note=lm.reason)
        two_pi = 2 * math.pi
        p3 = 3 * p
        use_code = (lm.code_snr >= MIN_CODE_SNR
                    and all(math.isfinite(c) for c in self._code_offsets))
        gate = self.gate_periods if use_code else min(self.gate_periods, 0.45)
        xs = []
        for theta, offset, c3, k3, predicted in zip(lm.theta, self._offsets, lm.code_single,
                                                    self._code_offsets, (px, py)):
            centre = predicted
            if use_code:
                coarse = p3 * (math.remainder(c3 - k3, two_pi) / two_pi)     # mod 3 periods
                centre = coarse + p3 * round((predicted - coarse) / p3)
            fine = p * ((theta + offset) / two_pi)
            xs.append(fine + p * round((centre - fine) / p))
        x, y = xs
        nu_xy = max(abs(x - px), abs(y - py))
        nu_z = lm.z_um - pz
        innovation = (nu_xy, nu_z)
        doubt, why = "", ""
        if lm.residual_rad > MAX_TALBOT_RESIDUAL:
            doubt, why = f"Talbot fit residual {lm.residual_rad:.2f} rad", "talbot"
        elif abs(nu_z) > MAX_Z_STEP_UM:
            doubt, why = f"Z moved {nu_z:+.1f} um from its prediction", "z"
        elif nu_xy > gate * p:
            doubt, why = (f"moved {nu_xy / p:.2f} periods from its prediction (gate "
                          f"{gate:.2f})"), "innovation"
        g1, g2 = (np.asarray(g, dtype=np.float64) for g in lm.g)
        moved = max(float(np.hypot(*(g1 - gx_p))), float(np.hypot(*(g2 - gy_p))))
        if not doubt and moved > MAX_LATTICE_STEP_CPP:
            doubt, why = f"the lattice changed by {moved:.1e} cycles/px in one frame", "lattice"
        if not doubt and self.period_check is not None:
            near = p * SURVEY_TOLERANCE_PERIODS
            if survey is not None and max(abs(x - px), abs(y - py)) <= near:
                verdict = self.period_check.decide(survey, x_um=x, y_um=y)
                self.checks_ahead["decided"] += 1
            else:
                self.checks_ahead["redone"] += int(ahead is not None or in_process)
                verdict = self.period_check.check(
                    img, x_um=x, y_um=y, z_um=lm.z_um, g=(g1, g2),
                    tilt_cpp=np.asarray(lm.tilt_cpp),
                    contrast=survey.contrast if survey is not None else None)
            if not verdict.ok:
                doubt = verdict.reason
                why = "slip" if verdict.shift != (0, 0) else "period"
                if verdict.shift != (0, 0):
                    self.slips_caught += 1
        if doubt:
            return self._acquire(img, index, t_s, t0, pz, note=f"re-acquired: {doubt}",
                                 remeasure=why, innovation=innovation)

        ax = math.atan2(g1[1], g1[0])
        ay = math.atan2(-g2[0], g2[1])
        alpha = math.remainder(ax + 0.5 * math.remainder(ay - ax, two_pi), two_pi)
        state = _State(index, x, y, lm.z_um, alpha, g1, g2, np.asarray(lm.tilt_cpp))
        sigma_xy = p * max(lm.sigma_theta) / two_pi
        self._since_read += 1
        mode, note, remeasure = "track", "", ""
        if self.reread_ahead and self._reread_pending is not None \
                and index - self._reread_pending[0] > max(4 * self.reread_every,
                                                          REREAD_AHEAD_LATE_FRAMES):
            self._rereader_failed(f"has not answered in {index - self._reread_pending[0]} "
                                  f"frames (no idle core time for it)")
        if self.reread_ahead:
            answer = self._reread_answer()
            if answer is not None:
                k, xk, yk = answer["frame"], answer["x_tracked"], answer["y_tracked"]
                if not answer["decoded"]:
                    self.rereads_ahead["failed"] += 1
                    self._since_read = max(self._since_read, self.reread_every - 5)
                    note = f"code re-read of frame {k} failed: {answer['reason']}"
                else:
                    dx, dy = answer["x_um"] - xk, answer["y_um"] - yk
                    if max(abs(dx), abs(dy)) > p / 4:
                        self.rereads_ahead["corrected"] += 1
                        self.rereads_corrected += 1
                        return self._acquire(
                            img, index, t_s, t0, pz, remeasure="reread",
                            note=f"code re-read of frame {k} put it ({dx:+.3f}, {dy:+.3f}) "
                                 f"um from its tracked position", innovation=innovation)
                    self.rereads_ahead["agreed"] += 1
                    note = f"code re-read of frame {k} agreed ({dx:+.3f}, {dy:+.3f} um)"
            if self.reread_every and self._since_read >= self.reread_every:
                rereader = self._reread_worker()
                if rereader is not None and rereader.poll_ready() and not rereader.busy:
                    try:
                        rereader.submit(img, lattice=(g1, g2, np.asarray(lm.tilt_cpp)),
                                        z_um=lm.z_um, index=index)
                        self._reread_pending = (index, x, y, self._absolutes)
                        self._since_read = 0
                    except RuntimeError:
                        self._rereader_failed(rereader.failed)
                elif rereader is not None and rereader.failed:
                    self._rereader_failed(rereader.failed)
                # else: the child is starting or busy: the re-read waits a frame
        if not self.reread_ahead and self.reread_every \
                and self._since_read >= self.reread_every:
            res = meter.measure(img, lobes=lm)
            if res.decoded:
                dx, dy = res.x_um - x, res.y_um - y
                if max(abs(dx), abs(dy)) > p / 4:
                    self.rereads_corrected += 1
                    note = f"code re-read moved the pose by ({dx:+.3f}, {dy:+.3f}) um"
                    state = self._accept_absolute(index, res, restart=True)
                    mode, remeasure = "acquire", "reread"
                else:
                    mode = "reread"
                self._since_read = 0
            else:
                # Keep tracking; try again a few frames later.
                self._since_read = max(0, self.reread_every - 5)
                note = f"code re-read failed: {res.reason}"
        if mode != "acquire":
            sig_a = max(float(np.mean(lm.sigma_theta)) / 2 / math.pi, 1e-6)
            self._accept(state, (sigma_xy, sigma_xy, lm.sigma_z_fit_um, sig_a), False)
        if mode != "acquire" and lm.code_snr >= MIN_CODE_SNR:
            self._calibrate_code(state, lm.code_single)   # follows the code content in view
        return self._record(index, t_s, state, mode, t0, sigma_xy, lm.sigma_z_um, note,
                            sigma_tilt_cpp=lm.sigma_tilt_cpp, lobes=lm, innovation=innovation,
                            remeasure=remeasure)

    def _acquire(self, img: Any, index: int, t_s: float, t0: float, z_prior: float | None,
                 note: str, remeasure: str, restart: bool | None = None,
                 innovation: tuple[float, float] = (math.nan, math.nan)) -> TrackedPose:
        meter = self.meter
        # Inside the Talbot span the code-period lobes give Z absolutely: a predicted Z is
        # used only near or beyond its edge (a wrong prediction must not pick a wrong branch),
        # and a failed reading with a prior is tried again without it.
        if z_prior is not None and abs(z_prior) < 0.8 * meter.z_span_um \
                and z_prior != self.z_prior_um:
            z_prior = None
        res = meter.measure(img, z_prior_um=z_prior)
        if not res.decoded and z_prior is not None and res.lobes.found:
            res = meter.measure(img)
        if not res.decoded:
            self._lose()
            lost_note = res.reason if not note else f"{note}; {res.reason}"
            return self._record(index, t_s, None, "lost", t0, sigma_z=res.sigma_z_um,
                                note=lost_note, z_um=res.z_um, lobes=res.lobes,
                                innovation=innovation, remeasure=remeasure)
        if restart is None:
            # The velocity survives a re-measurement that agrees with the motion model; one
            # that does not (a jump, a change of speed) starts the model again from here,
            # unless the model holds one pose only (this one then gives the velocity).
            restart = False
            if self.motion.updates >= 2 and index > self.motion.frame:
                pr = self.motion.predict(index)
                off = max(abs(res.x_um - pr.mean[0]), abs(res.y_um - pr.mean[1]))
                restart = off > RESTART_PERIODS * self.setup.pattern.period_um
        state = self._accept_absolute(index, res, restart)
        # The code-period lobes' constants along pattern x and y, for the next tracked frame's
        # three-period unwrap: one more product of the lobes, at the decoded lattice.
        lm = meter.lobes._measure(img, time.perf_counter(), (state.gx, state.gy, state.tilt),
                                  state.z, None, None, code_phases=True)
        if lm.found and lm.code_snr >= MIN_CODE_SNR:
            self._calibrate_code(state, lm.code_single)
        pp = res.pattern
        sigma_xy = max(pp.sigma_um) if pp is not None else math.nan
        if res.lobes.ambiguity:
            note = "; ".join(filter(None, (note, res.lobes.ambiguity)))
        return self._record(index, t_s, state, "acquire", t0, sigma_xy, res.sigma_z_um, note,
                            sigma_tilt_cpp=res.lobes.sigma_tilt_cpp, lobes=res.lobes,
                            innovation=innovation, remeasure=remeasure)
