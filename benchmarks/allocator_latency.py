"""Batch-1 latency of the shipped Z model: the C library's allocator settings against
``holopose.runtime.tune_allocator()``, and the frozen inference copy against the trainable
module.

    python benchmarks/allocator_latency.py --rounds 4 --calls 1000 --threads 2

The allocator's settings are process-wide and cannot be undone cleanly, so each setting runs
in its own fresh process; the rounds alternate default, tuned, default, tuned, ... so that a
shared, noisy machine slows both alike. Inside a process the frozen copy
(``ZModel.freeze``, what ``holopose.load_model`` returns) and the trainable module
(``model.net``) are called in turn, ``--calls`` times each after ``--warmup`` calls.

Prints, per round, the median and 90th percentile of each and its minor page faults per call
(the fresh pages the kernel had to map in and zero), then the medians over the rounds.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys


def _child(tuned: bool, calls: int, warmup: int, threads: int) -> dict:
    import numpy as np
    import torch

    from holopose.runtime import minor_page_faults, tune_allocator
    torch.set_num_threads(threads)
    alloc = tune_allocator() if tuned else {"applied": False}
    import holopose as hp
    model = hp.load_model("tinygedanken-1")
    x = torch.randn(1, 1, 128, 128, generator=torch.Generator().manual_seed(0))
    variants = {"frozen": lambda: model(x), "module": lambda: model.net(x)}
    times: dict[str, list[float]] = {k: [] for k in variants}
    faults = {k: 0 for k in variants}
    import time
    with torch.inference_mode():
        for k in range(warmup + calls):
            for name, call in variants.items():
                f0 = minor_page_faults()
                t0 = time.perf_counter()
                call()
                dt = time.perf_counter() - t0
                if k >= warmup:
                    times[name].append(dt)
                    faults[name] += minor_page_faults() - f0
    out = {"tuned": tuned, "allocator": alloc}
    for name, ts in times.items():
        a = np.asarray(ts) * 1e3
        out[name] = {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
                     "faults_per_call": faults[name] / calls}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4, help="process pairs (default + tuned)")
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--child", choices=["default", "tuned"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_child(args.child == "tuned", args.calls, args.warmup, args.threads)))
        return
    results: dict[str, list[dict]] = {"default": [], "tuned": []}
    print("| round | allocator | frozen median / p90 (ms) | frozen faults/call | module median "
          "/ p90 (ms) | module faults/call |\n| --- | --- | --- | --- | --- | --- |")
    for r in range(args.rounds):
        for setting in ("default", "tuned"):
            out = subprocess.run([sys.executable, __file__, "--child", setting, "--calls",
                                  str(args.calls), "--warmup", str(args.warmup), "--threads",
                                  str(args.threads)], check=True, capture_output=True,
                                 text=True).stdout
            rec = json.loads(out.strip().splitlines()[-1])
            results[setting].append(rec)
            f, m = rec["frozen"], rec["module"]
            print(f"| {r + 1} | {setting} | {f['median_ms']:.2f} / {f['p90_ms']:.2f} | "
                  f"{f['faults_per_call']:.0f} | {m['median_ms']:.2f} / {m['p90_ms']:.2f} | "
                  f"{m['faults_per_call']:.0f} |", flush=True)
    print("\nmedian over the rounds:")
    for setting, recs in results.items():
        fm = statistics.median(r["frozen"]["median_ms"] for r in recs)
        mm = statistics.median(r["module"]["median_ms"] for r in recs)
        print(f"- {setting}: frozen {fm:.2f} ms, module {mm:.2f} ms "
              f"(frozen / module {fm / mm:.2f})")
    d = statistics.median(r["frozen"]["median_ms"] for r in results["default"])
    t = statistics.median(r["frozen"]["median_ms"] for r in results["tuned"])
    print(f"- frozen, tuned / default: {t / d:.2f}")


if __name__ == "__main__":
    main()
