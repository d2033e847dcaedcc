"""`run_tracking`: a source's frames through a tracker into sinks and a live stream."""
from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from holopose.track.records import blank_record
from holopose.track.sources import Frame
from holopose.track.tracker import Tracker

__all__ = ["run_tracking", "switch_interval", "SWITCH_INTERVAL_S"]

#: The interpreter's thread switch interval while frames are tracked, s (Python's default is
#: 5 ms). A tracking loop has several threads that each need the interpreter briefly and
#: promptly -- the camera's or a paced source's, the period check's worker
#: (:class:`holopose.track.Tracker` ``check_ahead``), the stream's senders -- while the
#: tracking thread runs Python between its numerical kernels. With 5 ms a waiting thread
#: stalls for up to half a frame: at 100 frames/s on the 2-core reference machine the
#: latency's p99 was 27.7 ms with 5 ms and 16-24 ms in five runs with 0.5 ms
#: (docs/guide/closing-a-loop.md, commit a0f5c81).
SWITCH_INTERVAL_S = 0.0005


@contextlib.contextmanager
def switch_interval(seconds: float | None = SWITCH_INTERVAL_S) -> Iterator[None]:
    """Run a block with the interpreter's thread switch interval (``sys.setswitchinterval``)
    set to ``seconds``, the previous value restored afterwards; None leaves it alone.

    The setting is the whole process's: two loops that overlap in time in one process share
    it (the first to end restores the value it found)."""
    if seconds is None:
        yield
        return
    if not (isinstance(seconds, (int, float)) and 0 < seconds <= 1):
        raise ValueError(f"the switch interval must be in (0, 1] s, got {seconds!r}")
    before = sys.getswitchinterval()
    sys.setswitchinterval(float(seconds))
    try:
        yield
    finally:
        sys.setswitchinterval(before)


def run_tracking(source: Iterable[Frame], tracker: Tracker, *, sinks: Sequence[Any] = (),
                 publishers: Sequence[Any] = (), max_frames: int | None = None,
                 progress: bool = True, total: int | None = None,
                 switch_interval_s: float | None = SWITCH_INTERVAL_S) -> dict[str, Any]:
    """Track every frame of ``source``; write each pose to every sink and publisher.

    Args:
        source: frames (:class:`holopose.track.sources.Frame`), e.g. from ``open_source``.
        tracker: the tracker (its set-up must match the frames).
        sinks: objects with ``write(record)`` (CSV, JSON lines), written and flushed per frame.
        publishers: objects with ``publish(record)`` (the live stream), which never block.
        max_frames: stop after this many frames.
        progress: show a progress bar with the tracking rate (frames/s).
        total: number of frames for the progress bar (default ``len(source)`` if known).
        switch_interval_s: the interpreter's thread switch interval during the run
            (:data:`SWITCH_INTERVAL_S`; None: the process's own).

    A frame the source could not read (or one a camera lost), or one the tracker refuses
    (another size, NaN), gives a record with mode "error" and a note, and the stream goes on.
    The source's iterator is closed when the run ends, however it ends (a camera source
    then stops grabbing and releases the camera).

    Returns:
        a summary: frames, counts per mode, tracking time per frame (median, ms, the tracker's
        own work) and the wall-clock rate of the whole loop (frames/s, reading included).
    """
    from tqdm.auto import tqdm
    if total is None:
        try:
            total = len(source)  # type: ignore[arg-type]
        except TypeError:
            total = None
    if max_frames is not None:
        total = min(total, max_frames) if total is not None else max_frames
    bar = tqdm(total=total, unit="frame", desc="track", disable=not progress)
    t_start = time.perf_counter()
    frames = iter(source)
    with switch_interval(switch_interval_s):
        return _run(frames, tracker, sinks, publishers, max_frames, bar, t_start)


def _run(frames: Iterator[Frame], tracker: Tracker, sinks: Sequence[Any],
         publishers: Sequence[Any], max_frames: int | None, bar: Any, t_start: float
         ) -> dict[str, Any]:
    times: dict[str, list[float]] = {}
    errors: list[str] = []
    count = 0
    track_s = 0.0
    try:
        for frame in frames:
            if max_frames is not None and count >= max_frames:
                break
            if frame.image is None:
                record = blank_record(frame.index, frame.t_s, "error", frame.error)
                tracker.note_error()
                errors.append(frame.error)
            else:
                t0 = time.perf_counter()
                try:
                    pose = tracker.update(frame.image, index=frame.index, t_s=frame.t_s)
                    record = pose.to_record()
                    times.setdefault(pose.mode, []).append(pose.time_ms)
                except (ValueError, TypeError) as exc:
                    record = blank_record(frame.index, frame.t_s, "error", str(exc))
                    tracker.note_error()
                    errors.append(str(exc))
                track_s += time.perf_counter() - t0
            record["seq"] = count          # every record of this run, without gaps
            for sink in sinks:
                sink.write(record)
            for pub in publishers:
                pub.publish(record)
            count += 1
            bar.update(1)
            if count % 10 == 0:
                bar.set_postfix(tracked_fps=f"{count / max(track_s, 1e-9):.0f}",
                                mode=record["mode"])
    finally:
        bar.close()
        getattr(frames, "close", lambda: None)()
    wall = time.perf_counter() - t_start
    all_ms = [t for v in times.values() for t in v]
    return {
        "frames": count,
        "counts": dict(tracker.counts),
        "rereads_corrected": tracker.rereads_corrected,
        "remeasures": {k: v for k, v in tracker.remeasures.items() if v},
        "slips_caught": tracker.slips_caught,
        "time_ms_median": {k: float(np.median(v)) for k, v in times.items()},
        "time_ms_median_all": float(np.median(all_ms)) if all_ms else math.nan,
        "tracker_fps": count / track_s if track_s > 0 else math.nan,
        "wall_fps": count / wall if wall > 0 else math.nan,
        "errors": errors[:20],
    }
