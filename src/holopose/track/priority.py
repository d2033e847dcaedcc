"""Real-time scheduling for the live path, opt in: Linux ``SCHED_FIFO`` for the threads a
pose waits for.

A tracked frame waits for three things: the tracking thread, the period check's survey (a
child process, :class:`holopose.track.survey_worker.SurveyWorker`) and the stream's sender
thread (:class:`holopose.track.PoseServer`). At the normal policy each of them shares its core
with whatever else runs (the source's thread, the code re-read, the controller, other
programs), and a frame that waits for a core waits a frame. At ``SCHED_FIFO`` they preempt
all of it as soon as they have work; between frames they sleep and leave the cores free.

Only a process with the right to it gets it: root, ``CAP_SYS_NICE``, or a real-time limit
(``ulimit -r``, ``rtprio`` in ``/etc/security/limits.conf``, as robotics set-ups grant it).
Without it, :func:`set_fifo` says why and everything runs at the normal policy. Linux keeps
5 % of each second for other tasks (``/proc/sys/kernel/sched_rt_runtime_us``), so a
real-time thread that never sleeps cannot freeze the machine.
"""
from __future__ import annotations

import contextlib
import os
import threading
import warnings
from typing import Iterator

__all__ = ["check_priority", "set_fifo", "realtime", "fifo_refusal"]

#: Highest priority accepted. The policy's priorities run from 1 to 99; the kernel's threaded
#: interrupt handlers run at 50, and a tracker above them would delay the camera's own
#: interrupts.
MAX_PRIORITY = 49


def check_priority(priority: int | None, name: str = "realtime_priority") -> int | None:
    """``priority`` if it is None or a whole number 1..49; else ValueError or TypeError."""
    if priority is None:
        return None
    if isinstance(priority, bool) or not isinstance(priority, int):
        raise TypeError(f"{name} must be None or a whole number 1..{MAX_PRIORITY}, got "
                        f"{priority!r}")
    if not 1 <= priority <= MAX_PRIORITY:
        raise ValueError(f"{name} must be 1..{MAX_PRIORITY} (SCHED_FIFO priorities; the "
                         f"kernel's interrupt threads run at 50), got {priority}")
    return priority


def set_fifo(priority: int, pid: int = 0) -> str:
    """Put a thread (``pid`` 0: the calling thread; else a thread or process id) under
    ``SCHED_FIFO`` at ``priority``.

    Returns:
        "" when done, else why not (the platform has no such policy, or no right to it).
    """
    check_priority(priority)
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return "this platform has no SCHED_FIFO (Linux only)"
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return ("no right to SCHED_FIFO: run as root, grant CAP_SYS_NICE, or raise the "
                "real-time limit (ulimit -r, rtprio in /etc/security/limits.conf)")
    except OSError as exc:
        return f"SCHED_FIFO refused ({exc})"
    return ""


@contextlib.contextmanager
def realtime(priority: int | None) -> Iterator[bool]:
    """The calling thread at ``SCHED_FIFO`` ``priority`` for the block, its policy restored
    after; None does nothing. Yields whether the thread got the policy; a refusal is a
    :class:`RuntimeWarning` that says why, and the block runs at the policy it had."""
    if check_priority(priority) is None:
        yield False
        return
    before = None
    if hasattr(os, "sched_getscheduler"):
        before = (os.sched_getscheduler(0), os.sched_getparam(0))
    why = set_fifo(priority)
    if why:
        warnings.warn(f"real-time priority {priority} not set: {why}; tracking at the normal "
                      f"policy", RuntimeWarning, stacklevel=3)
    try:
        yield not why
    finally:
        if not why and before is not None:
            try:
                os.sched_setscheduler(0, before[0], before[1])
            except OSError:
                pass


def fifo_refusal() -> str:
    """"" where this process may use ``SCHED_FIFO``, else why not; tried on a throwaway
    thread (:func:`set_fifo`, which also says when the platform has no such policy), so that
    no thread of the caller's changes policy."""
    out: list[str] = []
    probe = threading.Thread(target=lambda: out.append(set_fifo(1)), name="holopose-rt-probe")
    probe.start()
    probe.join()
    return out[0] if out else "the probe thread failed"
