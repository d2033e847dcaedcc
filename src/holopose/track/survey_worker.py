"""`SurveyWorker`: the period check's survey in a child process, beside the tracking thread.

A tracker surveys each frame's code bits at the predicted pose while it measures the frame's
lobes (:meth:`holopose.track.periodcheck.PeriodCheck.survey`, :class:`holopose.track.Tracker`
``check_ahead``). On a worker *thread* the two share the interpreter's lock: the survey's many
small steps and the lobes' many small steps wait on each other, and on the default set-up the
pair took 8.6-9.9 ms where the lobes alone took 5.5 ms and the survey 4.2 ms (at commit
913e427; `benchmarks/latency_parts.py` times the parts today). In a child process they share
nothing but a memory map:

- the parent copies the check's central patch (384 x 384 px on the default set-up, 0.6 MB)
  into the map and writes one JSON line (the predicted pose) on the child's stdin;
- the child surveys the patch with its own :class:`PeriodCheck` (built from the same set-up
  and shape, so the same patch grid), writes the scores and the contrast image into the map,
  and answers one JSON line;
- the parent reads the line after its lobes, and the survey from the map.

The child is a fresh interpreter running :func:`main` (not :mod:`multiprocessing`, whose
spawned children import the parent's main script again), started when the tracker wants it;
until it says it is ready (its imports take a second or two) the tracker surveys on its own thread. The
map's file is unlinked as soon as both ends hold it, so nothing is left behind, whatever way
either process ends; the child ends when its stdin closes (the parent closed the worker, or
ended).
"""
from __future__ import annotations

import json
import mmap
import os
import select
import subprocess
import sys
import tempfile
import time
import warnings
import weakref
from typing import Any

import numpy as np
import torch

from holopose.optics.setup import SetUp
from holopose.track.periodcheck import PeriodCheck, PeriodSurvey
from holopose.track.priority import check_priority, set_fifo

__all__ = ["RereadWorker", "SurveyWorker"]

#: Longest wait for a survey's answer, s: far beyond the 4 ms one takes, short of a stalled
#: control loop. A worker that misses it is closed and the tracker surveys on its own thread.
ANSWER_TIMEOUT_S = 1.0
#: Longest wait for the child to start (its imports), s, when :meth:`SurveyWorker.wait_ready`
#: is asked to wait.
START_TIMEOUT_S = 60.0


def _layout(check: PeriodCheck) -> tuple[tuple[int, int], int, tuple[int, int], int, int]:
    """Offsets in the map: the patch (float32 n x n), the scores (float64 (2r+1)^2), the
    contrast image (float32, the focused grid); the map's size."""
    n = check.n
    side = 2 * check.reach + 1
    cshape = tuple(int(s) for s in check.focus.out_shape)
    patch_bytes = 4 * n * n
    score_at = patch_bytes
    contrast_at = score_at + 8 * side * side
    size = contrast_at + 4 * cshape[0] * cshape[1]
    return (n, n), score_at, cshape, contrast_at, size


class _ChildWorker:
    """A child interpreter that serves one kind of job, fed through a memory map of
    ``size`` bytes and JSON lines (the base of :class:`SurveyWorker` and
    :class:`RereadWorker`)."""

    def __init__(self, spec: dict[str, Any], size: int):
        folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, path = tempfile.mkstemp(prefix="holopose-worker-", dir=folder)
        try:
            os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self._path: str | None = path
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", "import sys; from holopose.track.survey_worker import "
                 "main; sys.exit(main())", path],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True, bufsize=1)
        except OSError:
            self._map.close()
            os.unlink(path)
            raise
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._proc.stdin.write(json.dumps(spec) + "\n")
        self._proc.stdin.flush()
        self.ready = False
        self.failed = ""
        self._pending = False
        self._finalizer = weakref.finalize(self, _shut, self._proc, path)

    @property
    def busy(self) -> bool:
        """A job was submitted and its answer not read yet."""
        return self._pending

    # ------------------------------------------------------------------ protocol
    def _line(self, timeout_s: float) -> str | None:
        """One line from the child within ``timeout_s`` (None: not yet); raises on its end."""
        out = self._proc.stdout
        assert out is not None
        readable, _, _ = select.select([out], [], [], max(0.0, timeout_s))
        if not readable:
            return None
        line = out.readline()
        if not line:
            raise RuntimeError(f"the worker process ended (exit code {self._proc.poll()})")
        return line

    def _fail(self, why: str) -> None:
        self.failed = why
        self.close()

    def poll_ready(self, timeout_s: float = 0.0) -> bool:
        """Whether the child has started, waiting up to ``timeout_s`` for it."""
        if self.ready or self.failed:
            return self.ready
        try:
            line = self._line(timeout_s)
        except (RuntimeError, OSError, ValueError) as exc:
            self._fail(str(exc))
            return False
        if line is None:
            return False
        if line.strip() != "ready":
            self._fail(f"the worker process said {line.strip()!r} instead of 'ready'")
            return False
        self.ready = True
        if self._path is not None:       # both ends hold the map now: nothing to leave behind
            try:
                os.unlink(self._path)
            except OSError:
                pass
            self._path = None
        return True

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> bool:
        """Wait for the child to start; False if it did not (``failed`` says why)."""
        return self.poll_ready(timeout_s)

    def _send(self, job: dict[str, Any]) -> None:
        if not self.ready:
            raise RuntimeError("the worker process has not started (see poll_ready)")
        try:
            assert self._proc.stdin is not None
            self._proc.stdin.write(json.dumps(job) + "\n")
            self._proc.stdin.flush()
        except (OSError, ValueError) as exc:
            self._fail(f"the worker process stopped taking work ({exc})")
            raise RuntimeError(self.failed) from exc
        self._pending = True

    def _answer(self, timeout_s: float) -> dict[str, Any] | None:
        """The pending job's answer within ``timeout_s`` (None: not yet, when ``timeout_s``
        is 0); RuntimeError when the child failed or ended (the worker is then closed)."""
        if not self._pending:
            raise RuntimeError("no job submitted")
        try:
            line = self._line(timeout_s)
        except (RuntimeError, OSError, ValueError) as exc:
            self._fail(str(exc))
            raise RuntimeError(self.failed) from exc
        if line is None:
            if timeout_s <= 0:
                return None
            self._fail(f"the worker process did not answer within {timeout_s:g} s")
            raise RuntimeError(self.failed)
        self._pending = False
        msg = json.loads(line)
        if "error" in msg:
            self._fail(f"the worker process failed: {msg['error']}")
            raise RuntimeError(self.failed)
        return msg

    def close(self) -> None:
        """End the child and free the map (idempotent)."""
        self._pending = False
        self.ready = False
        self._finalizer()

    def __enter__(self) -> "_ChildWorker":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class SurveyWorker(_ChildWorker):
    """A child process that runs :meth:`PeriodCheck.survey` on frames of one shape.

    Args:
        setup: the set-up (the child rebuilds it from :meth:`SetUp.to_dict`).
        shape: (H, W) of the frames.
        realtime_priority: the child at ``SCHED_FIFO`` with this priority (1..49;
            :mod:`holopose.track.priority`), set from here as it starts; None: the normal
            policy. A refusal leaves it at the normal policy, with a :class:`RuntimeWarning`
            and the reason in :attr:`realtime_refused`.

    Use :meth:`submit` with a frame and a pose, then :meth:`result` for its
    :class:`PeriodSurvey`; one survey at a time. :attr:`ready` says whether the child has
    started; :attr:`failed` holds why it stopped, if it did (the worker is then closed).
    """

    def __init__(self, setup: SetUp, shape: tuple[int, int], *,
                 realtime_priority: int | None = None):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        check_priority(realtime_priority)
        self.check = PeriodCheck(setup, tuple(shape))
        self._patch_shape, self._score_at, self._cshape, self._contrast_at, size = \
            _layout(self.check)
        super().__init__({"role": "survey", "setup": setup.to_dict(),
                          "shape": list(self.check.shape)}, size)
        #: why the child did not get its real-time priority ("" when it did, or none asked)
        self.realtime_refused = ""
        if realtime_priority is not None:
            # Its only thread exists now; any it starts later inherits the policy.
            self.realtime_refused = set_fifo(realtime_priority, self._proc.pid)
            if self.realtime_refused:
                warnings.warn(f"the survey child's real-time priority {realtime_priority} "
                              f"was not set: {self.realtime_refused}", RuntimeWarning,
                              stacklevel=2)
        r0, c0 = self.check.r0, self.check.c0
        self._rows = slice(r0, r0 + self._patch_shape[0])
        self._cols = slice(c0, c0 + self._patch_shape[1])
        self._patch = np.frombuffer(self._map, dtype=np.float32,
                                    count=self._patch_shape[0] * self._patch_shape[1]
                                    ).reshape(self._patch_shape)

    def submit(self, img: torch.Tensor, *, x_um: float, y_um: float, z_um: float,
               g: tuple[Any, Any], tilt_cpp: Any) -> None:
        """Start the survey of ``img`` (the frame, float32 (H, W), checked) at a pose; the
        arguments are :meth:`PeriodCheck.survey`'s."""
        if self._pending:
            raise RuntimeError("one survey at a time: read the last one's result first")
        self._patch[...] = img[self._rows, self._cols].numpy()
        self._send({"x": float(x_um), "y": float(y_um), "z": float(z_um),
                    "g": [[float(c) for c in v] for v in g],
                    "tilt": [float(t) for t in tilt_cpp]})

    def result(self, timeout_s: float = ANSWER_TIMEOUT_S) -> PeriodSurvey:
        """The survey started by the last :meth:`submit`.

        Raises:
            RuntimeError: the child did not answer within ``timeout_s`` or ended (the worker
                is closed; ``failed`` says why).
        """
        msg = self._answer(max(timeout_s, 1e-3))
        assert msg is not None
        side = 2 * self.check.reach + 1
        score = None
        if msg["scored"]:
            score = np.frombuffer(self._map, dtype=np.float64, count=side * side,
                                  offset=self._score_at).reshape(side, side).copy()
        contrast = torch.from_numpy(np.frombuffer(
            self._map, dtype=np.float32, count=self._cshape[0] * self._cshape[1],
            offset=self._contrast_at).reshape(self._cshape).copy())
        return PeriodSurvey(tuple(msg["site"]), score, int(msg["count"]),
                            tuple(msg["pose"]), contrast, msg["reason"])


class RereadWorker(_ChildWorker):
    """A child process that reads a tracked frame's code in full (an absolute measurement,
    :meth:`holopose.pose.spectral.AbsoluteMeter.measure`, tens of ms) while the tracker goes
    on: the periodic re-read of a :class:`holopose.track.Tracker` with ``reread_ahead``. It
    runs only in the cores' idle time (``SCHED_IDLE``), behind the tracker and its survey.

    Args:
        setup: the set-up.
        shape: (H, W) of the frames.
        crop: the :class:`AbsoluteMeter`'s reduced reconstruction (the tracker's ``crop``).

    :meth:`submit` a frame with its tracked lattice and Z; :meth:`poll` gives the answer once
    there (a dict: ``index``, ``decoded``, ``x_um``, ``y_um``, ``reason``, ``seconds``).
    """

    def __init__(self, setup: SetUp, shape: tuple[int, int], crop: Any = "auto"):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        h, w = (int(n) for n in shape)
        self.shape = (h, w)
        super().__init__({"role": "reread", "setup": setup.to_dict(), "shape": [h, w],
                          "crop": list(crop) if isinstance(crop, tuple) else crop}, 4 * h * w)
        self._frame = np.frombuffer(self._map, dtype=np.float32, count=h * w).reshape(h, w)

    def submit(self, img: torch.Tensor, *, lattice: tuple[Any, Any, Any], z_um: float,
               index: int) -> None:
        """Start reading the code of ``img`` (float32 (H, W), checked), tracked with this
        lattice (g1, g2, tilt, cycles/px) and Z (um); ``index`` comes back with the answer."""
        if self._pending:
            raise RuntimeError("one re-read at a time: poll for the last one first")
        self._frame[...] = img.numpy()
        self._send({"lattice": [[float(c) for c in np.ravel(v)] for v in lattice],
                    "z": float(z_um), "index": int(index)})

    def poll(self) -> dict[str, Any] | None:
        """The answer of the last :meth:`submit` if it has come (else None); RuntimeError if
        the child failed (the worker is then closed)."""
        if not self._pending:
            return None
        return self._answer(0.0)


def _shut(proc: subprocess.Popen, path: str | None) -> None:
    for stream in (proc.stdin, proc.stdout):
        try:
            if stream is not None:
                stream.close()
        except OSError:
            pass
    try:
        proc.wait(timeout=0.5)     # it ends at its stdin's end, once its imports are done
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if path is not None:
        try:
            os.unlink(path)
        except OSError:
            pass


def main(argv: list[str] | None = None) -> int:
    """The child (``python -c "...main()" MAP``): a JSON line with its role, set-up and shape
    on stdin first, then one JSON line per job; an answer line for each on stdout."""
    args = sys.argv[1:] if argv is None else argv
    torch.set_num_threads(1)
    first = sys.stdin.readline()
    if not first:
        return 0
    spec = json.loads(first)
    setup, shape = SetUp.from_dict(spec["setup"]), tuple(spec["shape"])
    if spec.get("role", "survey") == "reread":
        return _serve_rereads(args[0], setup, shape, spec.get("crop", "auto"))
    return _serve_surveys(args[0], setup, shape)


def _serve_surveys(path: str, setup: SetUp, shape: tuple[int, int]) -> int:
    check = PeriodCheck(setup, shape)
    patch_shape, score_at, cshape, contrast_at, size = _layout(check)
    with open(path, "r+b") as fh:
        buf = mmap.mmap(fh.fileno(), size)
    patch = torch.from_numpy(np.frombuffer(buf, dtype=np.float32,
                                           count=patch_shape[0] * patch_shape[1]
                                           ).reshape(patch_shape))
    side = 2 * check.reach + 1
    score_out = np.frombuffer(buf, dtype=np.float64, count=side * side,
                              offset=score_at).reshape(side, side)
    contrast_out = np.frombuffer(buf, dtype=np.float32, count=cshape[0] * cshape[1],
                                 offset=contrast_at).reshape(cshape)
    print("ready", flush=True)
    for line in sys.stdin:
        try:
            job = json.loads(line)
            survey = check.survey(patch, x_um=job["x"], y_um=job["y"], z_um=job["z"],
                                  g=tuple(np.asarray(v) for v in job["g"]),
                                  tilt_cpp=job["tilt"], patch=True)
            if survey.score is not None:
                score_out[...] = survey.score
            contrast_out[...] = survey.contrast.numpy()
            answer = {"site": list(survey.site), "count": survey.count,
                      "pose": list(survey.pose_um), "reason": survey.reason,
                      "scored": survey.score is not None}
        except Exception as exc:      # the parent needs an answer, whatever happened here
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(answer, allow_nan=True), flush=True)
    return 0


def _serve_rereads(path: str, setup: SetUp, shape: tuple[int, int], crop: Any) -> int:
    from holopose.pose.spectral import AbsoluteMeter
    # Behind the tracker and its survey, which every frame waits for: only the cores' idle
    # time (SCHED_IDLE; nice 10 where that policy is missing). At nice 10 its time slices
    # still came between a frame and its pose on 2 cores.
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(10)
        except OSError:
            pass
    meter = AbsoluteMeter(setup, shape, crop=tuple(crop) if isinstance(crop, list) else crop)
    h, w = shape
    with open(path, "r+b") as fh:
        buf = mmap.mmap(fh.fileno(), 4 * h * w)
    frame = torch.from_numpy(np.frombuffer(buf, dtype=np.float32, count=h * w).reshape(h, w))
    print("ready", flush=True)
    for line in sys.stdin:
        try:
            job = json.loads(line)
            t0 = time.perf_counter()
            g1, g2, tilt = (np.asarray(v, dtype=np.float64) for v in job["lattice"])
            lm = meter.lobes._measure(frame, t0, (g1, g2, tilt), job["z"], None, None,
                                      code_phases=True)
            res = meter._measure(frame, t0, None, lm)   # as the tracker's own re-read
            answer = {"index": job["index"], "decoded": bool(res.decoded),
                      "x_um": float(res.x_um), "y_um": float(res.y_um),
                      "reason": str(res.reason), "seconds": time.perf_counter() - t0}
        except Exception as exc:
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(answer, allow_nan=True), flush=True)
    return 0
