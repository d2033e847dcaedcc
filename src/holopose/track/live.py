"""A live loop as a controller sees it: a paced source, a bounded frame queue, the tracker, the
pose stream, and the latency from a frame's arrival to its pose at a client.

- :class:`FrameQueue`: between the source (a camera's callback, a thread) and the tracker.
  Bounded; when full, its **oldest** frame is dropped and counted (a controller wants the
  newest pose, not a backlog): ``put`` never blocks the source, and nothing is dropped
  silently: every record says how many frames were dropped so far (``frames_dropped``), and
  the dropped frames leave a gap in ``frame``.
- :class:`PacedSource`: frames made beforehand (simulation is far slower than a camera),
  delivered by a thread at a fixed rate, each stamped with its arrival time.
- :func:`run_live`: the tracker loop over a queue, publishing each pose (``seq`` numbers
  without gaps, ``frames_dropped``) to the publishers (e.g. :class:`holopose.track.PoseServer`).
- :func:`latency_benchmark`: all of it on 1024 x 1024 frames of the default set-up with a
  client in another process, which measures frame arrival to pose received.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from holopose.optics.setup import SetUp
from holopose.track.priority import realtime
from holopose.track.run import SWITCH_INTERVAL_S, switch_interval
from holopose.track.tracker import Tracker

__all__ = ["FrameQueue", "QueuedFrame", "PacedSource", "run_live", "latency_benchmark",
           "robot_path"]


@dataclass(frozen=True)
class QueuedFrame:
    """A frame in the queue: its number in the source, its arrival (Unix time, s) and image."""

    index: int
    arrival_unix_s: float
    image: Any


class FrameQueue:
    """A bounded, thread-safe frame queue that drops its oldest frame when full.

    Args:
        maxsize: frames held at most (>= 1). 2 keeps the latency low: a tracker that fell
            behind by one frame catches up with the newest, not a backlog.

    ``put`` never blocks; ``get`` waits. Counters: ``put_count``, ``dropped`` (frames dropped
    because the queue was full, or skipped by ``get(newest=True)``, each one counted when it
    is dropped), ``skipped`` (those of ``get(newest=True)``), ``got`` and ``max_depth``.
    """

    def __init__(self, maxsize: int = 2):
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
            raise ValueError(f"maxsize must be an integer >= 1, got {maxsize!r}")
        self.maxsize = maxsize
        self._items: deque[QueuedFrame] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.put_count = 0
        self.dropped = 0
        self.dropped_indices: list[int] = []
        self.got = 0
        self.max_depth = 0
        self.skipped = 0

    def put(self, item: QueuedFrame) -> int:
        """Add a frame; drop the oldest first if the queue is full. Returns the frames dropped
        by this call (0 or 1). Never blocks.

        Raises:
            RuntimeError: the queue is closed.
        """
        with self._cond:
            if self._closed:
                raise RuntimeError("the frame queue is closed")
            dropped = 0
            while len(self._items) >= self.maxsize:
                self._drop_oldest()
                dropped += 1
            self._items.append(item)
            self.put_count += 1
            self.max_depth = max(self.max_depth, len(self._items))
            self._cond.notify()
            return dropped

    def get(self, timeout_s: float | None = None, *, newest: bool = False
            ) -> tuple[QueuedFrame, int] | None:
        """The oldest frame held and the frames dropped so far; None when the queue is closed
        and empty, or after ``timeout_s`` s without a frame. ``newest``: the newest frame
        instead, the older ones held dropped (counted in ``dropped`` and ``skipped``)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items or self._closed, timeout=timeout_s):
                return None
            if not self._items:
                return None
            while newest and len(self._items) > 1:
                self._drop_oldest()
                self.skipped += 1
            self.got += 1
            return self._items.popleft(), self.dropped

    def _drop_oldest(self) -> None:
        """Drop the oldest frame held and count it (the lock held)."""
        self.dropped_indices.append(self._items.popleft().index)
        self.dropped += 1

    def close(self) -> None:
        """No more frames: ``get`` returns what is held, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def stats(self) -> dict[str, int]:
        """put, dropped, skipped, got, max_depth, maxsize."""
        with self._cond:
            return {"put": self.put_count, "dropped": self.dropped, "skipped": self.skipped,
                    "got": self.got, "max_depth": self.max_depth, "maxsize": self.maxsize}


class PacedSource:
    """Delivers frames made beforehand into a :class:`FrameQueue` at ``fps``, from a thread.

    Frame k is put at start + k / fps (never earlier; later only if the thread was not
    scheduled in time, which the ``late_ms`` statistics show) and stamped with the Unix time
    at which it was put: its arrival. ``frames`` may be shorter than ``count``: it is then
    delivered cyclically (a periodic motion), or in the order ``order`` gives (frame k is
    ``frames[order[k]]``).
    """

    def __init__(self, frames: Sequence[Any], queue: FrameQueue, *, fps: float,
                 count: int | None = None, order: Sequence[int] | None = None):
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
        if not len(frames):
            raise ValueError("frames is empty")
        self.frames, self.queue, self.fps = frames, queue, float(fps)
        self.count = (len(order) if order is not None else len(frames)) if count is None \
            else int(count)
        self.order = order
        self.late_ms: list[float] = []
        self._thread = threading.Thread(target=self._run, name="holopose-paced-source",
                                        daemon=True)
        self._stop = threading.Event()

    def start(self) -> "PacedSource":
        self._thread.start()
        return self

    def join(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)

    def stop(self) -> None:
        self._stop.set()

    def _run(self) -> None:
        start = time.perf_counter() + 0.05
        n = len(self.frames)
        try:
            for k in range(self.count):
                due = start + k / self.fps
                # One sleep a frame, as a camera driver's thread wakes once a frame: polling
                # would take the interpreter from the tracker every few hundred us.
                left = due - time.perf_counter()
                if left > 0:
                    self._stop.wait(left)
                if self._stop.is_set():
                    break
                self.late_ms.append((time.perf_counter() - due) * 1e3)
                j = self.order[k % len(self.order)] if self.order is not None else k % n
                self.queue.put(QueuedFrame(k, time.time(), self.frames[j]))
        finally:
            self.queue.close()


def run_live(queue: FrameQueue, tracker: Tracker, *, publishers: Sequence[Any] = (),
             sinks: Sequence[Any] = (), switch_interval_s: float | None = SWITCH_INTERVAL_S,
             realtime_priority: int | None = None) -> dict[str, Any]:
    """Track the frames of a queue until it is closed and empty; publish every pose.

    Each record gets ``seq`` (0, 1, 2, ... without gaps: the records of this loop),
    ``frames_dropped`` (the queue's drop count when the frame was taken) and ``t_s`` = the
    frame's arrival (Unix time, s), so that a client computes its latency as its own clock
    minus ``t_s`` (same host). After a frame measured absolutely (mode "acquire" or "reread":
    tens of ms) the next frame taken is the queue's newest, the older ones it holds dropped
    and counted (``FrameQueue.get(newest=True)``), so that the loop does not spend frames on
    a backlog. The interpreter's thread switch interval is
    ``switch_interval_s`` during the loop (:data:`holopose.track.run.SWITCH_INTERVAL_S`; None:
    the process's own). The calling thread runs at Linux ``SCHED_FIFO`` with
    ``realtime_priority`` during the loop (default: the tracker's ``realtime_priority``;
    :func:`holopose.track.priority.realtime`: a :class:`RuntimeWarning` where it is refused).

    Returns:
        frames tracked, the queue's statistics, the counts per mode, the re-measurements by
        reason, the tracker's time per frame (median, p99, max, ms) and the first tracked
        frame's number (``first_track_frame``, -1 if none).
    """
    priority = tracker.realtime_priority if realtime_priority is None else realtime_priority
    with switch_interval(switch_interval_s), realtime(priority) as got:
        summary = _run_live(queue, tracker, publishers, sinks)
    summary["realtime"] = bool(got)
    return summary


def _run_live(queue: FrameQueue, tracker: Tracker, publishers: Sequence[Any],
              sinks: Sequence[Any]) -> dict[str, Any]:
    seq = 0
    times: list[float] = []
    first_track = -1
    drops_before_first_track = 0
    stalled = False
    while True:
        # After an absolute measurement (tens of ms, frames queued meanwhile) the newest
        # frame: a stale one's pose would reach the controller a frame late and be overtaken
        # by the next at once, and catching up through it cost a dropped frame just after.
        got = queue.get(timeout_s=5.0, newest=stalled)
        if got is None:
            break
        item, dropped = got
        stalled = False
        try:
            pose = tracker.update(item.image, index=item.index, t_s=item.arrival_unix_s)
            record = pose.to_record()
            stalled = pose.mode in ("acquire", "reread")
            times.append(pose.time_ms)
            if first_track < 0 and pose.mode == "track":
                first_track = item.index
                drops_before_first_track = dropped
        except (ValueError, TypeError) as exc:
            from holopose.track.records import blank_record
            record = blank_record(item.index, item.arrival_unix_s, "error", str(exc))
            tracker.note_error()
        record["seq"] = seq
        record["frames_dropped"] = dropped
        seq += 1
        for sink in sinks:
            sink.write(record)
        for pub in publishers:
            pub.publish(record)
    t = np.array(times) if times else np.array([math.nan])
    return {"frames": seq, "queue": queue.stats(), "counts": dict(tracker.counts),
            "remeasures": {k: v for k, v in tracker.remeasures.items() if v},
            "slips_caught": tracker.slips_caught, "checks_ahead": dict(tracker.checks_ahead),
            "rereads_ahead": dict(tracker.rereads_ahead),
            "tracker_ms": {"p50": float(np.percentile(t, 50)), "p99": float(np.percentile(t, 99)),
                           "max": float(t.max())},
            "first_track_frame": first_track,
            "dropped_before_first_track": drops_before_first_track}


def robot_path(count: int, *, x0_um: float = 55_000.0, y0_um: float = 55_000.0,
               amplitude_um: float = 100.0, z_amplitude_um: float = 10.0) -> np.ndarray:
    """A periodic motion at a robot's speed: (count, 3) of X, Y, Z (um) over one period of
    ``count`` frames, X = x0 + A (cos t - 1), Y = y0 + A (1 - cos 2t) / 2, Z = Az (1 - cos t),
    starting at rest at (x0, y0, 0): up to about A 2 pi sqrt(2) / count um a frame (2.2 um at
    400 frames: 0.22 mm/s at 100 frames/s)."""
    t = 2 * math.pi * np.arange(count) / count
    return np.stack([x0_um + amplitude_um * (np.cos(t) - 1),
                     y0_um + amplitude_um * 0.5 * (1 - np.cos(2 * t)),
                     z_amplitude_um * (1 - np.cos(t))], 1)


_CLIENT = r"""
import json, socket, sys, time
host, port, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rows = []
with socket.create_connection((host, port), timeout=30.0) as sock:
    lines = sock.makefile("r", encoding="utf-8", newline="\n")
    header = json.loads(lines.readline())
    print("ready", flush=True)
    for line in lines:
        now = time.time()
        r = json.loads(line)
        rows.append((r["frame"], r["seq"], r["frames_dropped"], r["dropped"],
                     (now - r["t_s"]) * 1e3, r["mode"]))
with open(out, "w") as fh:
    json.dump({"header": header["format"], "rows": rows}, fh)
"""


def latency_benchmark(*, fps: float = 100.0, frames: int = 1000, queue_size: int = 2,
                      unique_frames: int = 400, setup: SetUp | None = None, seed: int = 0,
                      reread_every: int = 25, period_check: bool = True,
                      reread_ahead: bool = True,
                      amplitude_um: float = 200.0, rest_s: float = 1.0,
                      check_ahead: bool | str | None = None,
                      switch_interval_s: float | None = SWITCH_INTERVAL_S,
                      realtime_priority: int | None = None,
                      progress: bool = True) -> dict[str, Any]:
    """Frame arrival to pose received, through the whole live path, on this machine.

    ``unique_frames`` frames of 1024 x 1024 px (the default set-up) along :func:`robot_path`
    (amplitude ``amplitude_um``) and 10 at its start are simulated first
    (:class:`holopose.simulate.canvas.CanvasSimulator`, about 0.1 s each), then delivered at
    ``fps`` by a :class:`PacedSource`: ``rest_s`` s at rest (the robot waits for the tracker
    to lock on), then the motion (cyclically, ``frames`` in all)
    into a :class:`FrameQueue` of ``queue_size``; the tracker takes them in this process and
    publishes each pose on a :class:`holopose.track.PoseServer` (TCP, 127.0.0.1); a client in
    another Python process reads the stream and notes, per record, its clock minus the
    frame's arrival time.

    Args:
        reread_every: the tracker's periodic code re-read (0: none; each costs a full decode,
            tens of ms).
        reread_ahead: the re-read in a child process, off the tracking thread (the
            tracker's ``reread_ahead``; False: on the tracking thread, which then misses
            frames at each re-read).
        check_ahead: the tracker's :class:`~holopose.track.Tracker` ``check_ahead``.
        switch_interval_s: :func:`run_live`'s (None: the interpreter's own, 5 ms by default).
        realtime_priority: the tracking thread, the survey's child and the stream's sender
            at ``SCHED_FIFO`` with this priority (:mod:`holopose.track.priority`; the
            controller's client stays at the normal policy). None: all at the normal policy.

    Returns:
        The record of the last JSON line: ``p50_ms``, ``p99_ms``, ``max_ms`` over the frames
        after the tracker first tracked (``all_p99_ms``, ``all_max_ms``: every frame, the
        first absolute measurements included), ``dropped`` (frames the queue dropped),
        ``dropped_once_tracking`` (after the first tracked frame), ``moving_p99_ms``,
        ``moving_max_ms``, ``dropped_moving`` (once the motion started), ``frames`` (delivered),
        ``received``, ``records_lost`` (seq gaps at the client), the tracker's own time per
        frame, the counts per mode, the source's lateness, and the set-up of the run.
    """
    import torch
    from holopose.simulate.canvas import CanvasSimulator
    from holopose.track.stream import PoseServer
    s = SetUp.default() if setup is None else setup
    n_unique = max(2, int(unique_frames))
    path = robot_path(n_unique, amplitude_um=amplitude_um)
    # At rest for rest_s first (the robot waits for the tracker to lock on: each absolute
    # measurement costs tens of frames at 100 frames/s), then the periodic motion.
    n_rest = 10
    rest = int(round(rest_s * fps))
    order = [k % n_rest for k in range(min(rest, int(frames)))]
    order += [n_rest + (j % n_unique) for j in range(int(frames) - len(order))]
    t0 = time.perf_counter()
    reach = float(np.abs(path[:, :2] - path[:1, :2]).max()) / 2 + 20
    centre = path[:, :2].min(0) / 2 + path[:, :2].max(0) / 2
    sim = CanvasSimulator(s, x0_um=float(centre[0]), y0_um=float(centre[1]), alpha_rad=0.35,
                          reach_um=reach, max_z_um=float(np.abs(path[:, 2]).max()) + 5)
    imgs = [sim.frame(float(path[0, 0]), float(path[0, 1]), float(path[0, 2]),
                      seed=seed + 10_000 + k) for k in range(n_rest)]
    imgs += [sim.frame(float(x), float(y), float(z), seed=seed + k)
             for k, (x, y, z) in enumerate(path)]
    del sim
    sim_s = time.perf_counter() - t0
    if progress:
        print(f"simulated {len(imgs)} frames of {s.shape[0]} x {s.shape[1]} px in {sim_s:.0f} s",
              file=sys.stderr, flush=True)
    tracker = Tracker(s, reread_every=reread_every, period_check=period_check,
                      check_ahead=check_ahead, reread_ahead=reread_ahead,
                      realtime_priority=realtime_priority)
    for k in range(4):     # warm the meters (their grids, every path)
        tracker.update(imgs[n_rest + k], index=k)
    tracker.start_check_ahead()    # its child process ready before the first paced frame
    tracker.reset()
    tracker.reset_counters()
    import os
    import tempfile
    with tempfile.TemporaryDirectory() as tmp, \
            PoseServer(queue_size=256, realtime_priority=realtime_priority) as server:
        out = os.path.join(tmp, "client.json")
        host, port = server.address
        client = subprocess.Popen([sys.executable, "-c", _CLIENT, host, str(port), out],
                                  stdout=subprocess.PIPE, text=True)
        assert client.stdout is not None
        client.stdout.readline()      # "ready": connected, header read
        if not server.wait_for_clients(1, timeout_s=30.0):
            client.kill()
            raise RuntimeError("the stream client did not connect")
        queue = FrameQueue(queue_size)
        source = PacedSource(imgs, queue, fps=fps, order=order)
        t1 = time.perf_counter()
        source.start()
        summary = run_live(queue, tracker, publishers=[server],
                           switch_interval_s=switch_interval_s)
        worker = tracker._worker
        survey_rt = bool(realtime_priority is not None and worker is not None
                         and not worker.realtime_refused)
        source.join()
        wall = time.perf_counter() - t1
        server_stats = server.stats()
        server.close(timeout_s=5.0)
        client.wait(timeout=60)
        with open(out) as fh:
            got = json.load(fh)
    tracker.close()
    rows = got["rows"]
    lat = np.array([r[4] for r in rows])
    frames_rx = np.array([r[0] for r in rows])
    seqs = np.array([r[1] for r in rows])
    first = summary["first_track_frame"]
    after = frames_rx > first if first >= 0 else np.zeros(len(rows), bool)
    lat_t = lat[after] if after.any() else np.array([math.nan])
    dropped_idx = np.array(queue.dropped_indices, dtype=np.int64)
    late = np.array(source.late_ms) if source.late_ms else np.array([math.nan])
    return {
        "fps": float(fps), "frames": int(frames), "received": len(rows),
        "unique_frames": n_unique, "shape": list(s.shape), "queue_size": queue_size,
        "p50_ms": float(np.percentile(lat_t, 50)), "p99_ms": float(np.percentile(lat_t, 99)),
        "max_ms": float(lat_t.max()),
        "all_p50_ms": float(np.percentile(lat, 50)) if len(lat) else math.nan,
        "all_p99_ms": float(np.percentile(lat, 99)) if len(lat) else math.nan,
        "all_max_ms": float(lat.max()) if len(lat) else math.nan,
        "moving_p99_ms": float(np.percentile(lat[frames_rx >= rest], 99))
        if (frames_rx >= rest).any() else math.nan,
        "moving_max_ms": float(lat[frames_rx >= rest].max())
        if (frames_rx >= rest).any() else math.nan,
        "dropped_moving": int((dropped_idx >= rest).sum()),
        "dropped": int(queue.dropped),
        "dropped_once_tracking": int((dropped_idx > first).sum()) if first >= 0 else -1,
        # which ones, against the first tracked frame (at most 20)
        "dropped_once_tracking_after": [int(i - first) for i in dropped_idx[dropped_idx > first]
                                        ][:20] if first >= 0 else [],
        "records_lost": int((np.diff(seqs) - 1).clip(min=0).sum()) if len(seqs) else 0,
        "first_track_frame": first, "counts": summary["counts"],
        "remeasures": summary["remeasures"], "slips_caught": summary["slips_caught"],
        "checks_ahead": summary["checks_ahead"], "rereads_ahead": summary["rereads_ahead"],
        "reread_ahead": tracker.reread_ahead,
        "tracker_ms": summary["tracker_ms"],
        "source_late_ms": {"p99": float(np.percentile(late, 99)), "max": float(late.max())},
        "wall_s": wall, "simulate_s": sim_s, "torch_threads": torch.get_num_threads(),
        "reread_every": reread_every, "period_check": period_check,
        "check_ahead": tracker.check_ahead, "check_ahead_in": tracker.check_ahead_in,
        "realtime_priority": realtime_priority,
        "realtime": {"tracking_thread": summary["realtime"], "survey_child": survey_rt,
                     "stream_sender": bool(realtime_priority is not None and not any(
                         c.get("realtime_refused") for c in server_stats))},
        "switch_interval_ms": (None if switch_interval_s is None
                               else 1e3 * float(switch_interval_s)),
        "max_speed_um_per_frame": float(np.hypot(*np.diff(path[:, :2], axis=0).T).max()),
        "rest_frames": len([j for j in order if j < n_rest]),
    }
