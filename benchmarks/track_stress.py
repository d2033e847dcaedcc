"""Stress test of the tracker's motion limits (issue 24): constant speeds of 0-2 periods a
frame in every direction, hexapod-like point-to-point moves (accelerations up to 0.2 and 0.3
periods a frame^2), reversals, emergency stops, sudden jumps (exact multiples of a period
among them) and a rotation whose rate ramps past the tracker's limit; 768 x 768 frames of the
default set-up with camera noise. Per motion: the share of frames tracked from the lobes, the
share re-measured (and why), X/Y/Z errors against the truth, wrong poses (an X or Y error
above half a period: a period slip that was output; must be 0) and the slips caught.

    python benchmarks/track_stress.py                       # the full run: 10,560 frames
    python benchmarks/track_stress.py --frames 600          # a quick one
    python benchmarks/track_stress.py --out runs/track-stress.json

The same as ``holopose bench track-stress [--frames N] [--json]``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from holopose.track.stress import run_track_stress, stress_table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=None,
                    help="about this many frames in all (default: the full run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the result as JSON here")
    args = ap.parse_args(argv)
    res = run_track_stress(frames=args.frames, seed=args.seed)
    print(stress_table(res))
    print(f"{res['frames']} frames in {res['seconds']:.0f} s")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1))
    return 0 if all(r["wrong"] == 0 for r in res["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
