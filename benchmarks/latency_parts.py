"""What a tracked frame costs, part by part, on the default set-up (issue 24's latency).

    python benchmarks/latency_parts.py [--frames 40] [--repeats 3] [--gap-ms 0 6]
        [--fill-gap-mb 0] [--json]

Simulates ``--frames`` 1024 x 1024 frames along the latency benchmark's robot path
(:func:`holopose.track.live.robot_path`, its first frames: up to 3.9 um a frame), then times,
on one torch thread, medians over the frames and ``--repeats`` passes:

- ``lobes``: the lean lobe product of a tracked frame alone
  (:meth:`holopose.pattern.lobes.LobeMeter._measure` with the lattice of the frame before);
- ``survey``: the period check's survey alone (:meth:`holopose.track.periodcheck.
  PeriodCheck.survey` at the tracked pose);
- ``reread``: the code re-read of a tracked frame (what a :class:`holopose.track.
  survey_worker.RereadWorker` child does: the lobes with the lattice given, then the code);
- ``update`` for each ``check_ahead`` (``off``: the survey after the lobes on the calling
  thread; ``thread``; ``process``) and with no period check at all (``none``), no code
  re-read.

Each is timed with each ``--gap-ms`` of sleep before every frame: on this 2-core VM a frame
that follows an idle gap (as every paced frame does) took 1.6 times as long as one that
follows another frame at once, for the same work. The numbers are this machine's; compare
them within one run only.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from holopose.optics._checks import as_real_image
from holopose.optics.setup import SetUp
from holopose.simulate.canvas import CanvasSimulator
from holopose.track.live import robot_path
from holopose.track.tracker import Tracker


def _frames(setup: SetUp, n: int) -> tuple[list[np.ndarray], np.ndarray]:
    path = robot_path(400, amplitude_um=200.0)[:n]
    reach = float(np.abs(path[:, :2] - path[:1, :2]).max()) / 2 + 20
    centre = path[:, :2].min(0) / 2 + path[:, :2].max(0) / 2
    sim = CanvasSimulator(setup, x0_um=float(centre[0]), y0_um=float(centre[1]),
                          alpha_rad=0.35, reach_um=reach,
                          max_z_um=float(np.abs(path[:, 2]).max()) + 5)
    return [sim.frame(float(x), float(y), float(z), seed=k)
            for k, (x, y, z) in enumerate(path)], path


def _back_and_forth(n: int, count: int) -> list[int]:
    """Frame numbers along the path and back (no jump: every frame stays trackable)."""
    return [k % (2 * n) if k % (2 * n) < n else 2 * n - 1 - k % (2 * n) for k in range(count)]


def _median_ms(fn, items, gap_s: float, fill: np.ndarray | None = None) -> float:
    times = []
    for item in items:
        if fill is not None:
            fill[::16] += 1        # every cache line of it, in place of the idle gap
        elif gap_s:
            time.sleep(gap_s)
        t0 = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--gap-ms", type=float, nargs="*", default=[0.0, 6.0])
    ap.add_argument("--fill-gap-mb", type=float, default=0.0,
                    help="also time each part with this many MB streamed through the caches "
                         "before every frame instead of an idle gap")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    setup = SetUp.default()
    imgs, path = _frames(setup, args.frames)
    n = len(imgs)
    order = _back_and_forth(n, n * args.repeats)

    # The tracked state of every frame, from one pass of a plain tracker.
    base = Tracker(setup, reread_every=0, reread_ahead=False, check_ahead=False)
    states = []
    for k, img in enumerate(imgs):
        base.update(img, index=k)
        states.append(base._last)
    meter = base._meter(tuple(imgs[0].shape))
    check = base.period_check
    checked = [as_real_image(img) for img in imgs]

    def lobes(k: int) -> None:
        s = states[k - 1] if k else states[0]
        meter.lobes._measure(checked[k], time.perf_counter(), (s.gx, s.gy, s.tilt), s.z,
                             None, None, code_phases=True, lean=True)

    def survey(k: int) -> None:
        s = states[k]
        check.survey(checked[k], x_um=s.x, y_um=s.y, z_um=s.z, g=(s.gx, s.gy),
                     tilt_cpp=s.tilt)

    def reread(k: int) -> None:
        s = states[k]
        t0 = time.perf_counter()
        lm = meter.lobes._measure(checked[k], t0, (s.gx, s.gy, s.tilt), s.z, None, None,
                                  code_phases=True)
        meter._measure(checked[k], t0, None, lm)

    record: dict = {"frames": n, "repeats": args.repeats, "shape": list(setup.shape),
                    "torch_threads": torch.get_num_threads(), "parts_ms": {}}
    gaps = [(f"gap_{g:g}ms", g / 1e3, None) for g in args.gap_ms]
    if args.fill_gap_mb:
        gaps.append((f"fill_{args.fill_gap_mb:g}MB", 0.0,
                     np.zeros(int(args.fill_gap_mb * 2**20) // 4, np.float32)))
    for label, gap, fill in gaps:
        row = {"lobes": _median_ms(lobes, order, gap, fill),
               "survey": _median_ms(survey, order, gap, fill),
               "reread": _median_ms(reread, order[: max(5, len(order) // 4)], gap, fill)}
        for mode in ("none", "off", "thread", "process"):
            tracker = Tracker(setup, reread_every=0, reread_ahead=False,
                              period_check=mode != "none",
                              check_ahead=False if mode in ("none", "off") else mode)
            with tracker:
                for k in range(4):
                    tracker.update(imgs[k], index=k)
                tracker.start_check_ahead()
                tracker.reset()
                count = iter(range(10**9))
                # Frame numbers keep counting (a tracker wants them to rise).
                row[f"update_{mode}"] = _median_ms(
                    lambda k: tracker.update(imgs[k], index=next(count)), order, gap, fill)
                row[f"update_{mode}_modes"] = dict(tracker.counts)
        record["parts_ms"][label] = row
    if args.json:
        print(json.dumps(record))
        return
    print(f"{n} frames x {args.repeats}, {setup.shape[0]} x {setup.shape[1]}, one torch thread; "
          "medians, ms")
    labels = list(record["parts_ms"])
    print("| part | " + " | ".join(g.replace("gap_", "after a gap of ").replace(
        "fill_", "after streaming ") for g in labels) + " |")
    print("| --- |" + " ---: |" * len(labels))
    for key in ("lobes", "survey", "reread", "update_none", "update_off", "update_thread",
                "update_process"):
        print(f"| {key} | " + " | ".join(f"{record['parts_ms'][g][key]:.2f}" for g in labels)
              + " |")


if __name__ == "__main__":
    main()
