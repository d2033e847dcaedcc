"""Throughput of the hologram simulator: simulated 1024 x 1024 holograms per second.

    .venv/bin/python benchmarks/bench_simulate.py [--size 1024] [--device cuda]

Same as `holopose bench simulate`. Prints one JSON record.
"""
import argparse
import json

from holopose.bench import bench_simulate

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    print(json.dumps(bench_simulate(size=args.size, repeats=args.repeats, device=args.device),
                     indent=2))
