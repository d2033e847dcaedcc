"""What ``ZModel.predict_crops`` costs beyond the network it runs.

    .venv/bin/python benchmarks/predict_overhead.py --model tinygedanken-1 --calls 300 --threads 1

Loads a model (shipped name or path), simulates one 128 x 128 hologram crop (float32, in the
model's Z range, its training set-up) and a batch of 16, and times:

- ``forward``: the network that ``predict_crops`` runs (``model.inference_network``: the frozen
  copy of a spectral network) on the standardised crops, under ``torch.inference_mode``;
- ``predict_crops``: ``model.predict_crops(crops)`` on the raw crops (validation,
  standardisation, the network, Z in um, calibration, the range check).

One crop first, then the batch: within each, the two calls alternate (forward, predict_crops,
forward, ...) so that a shared, noisy machine slows both alike, and each follows a call of its
own size (a call after a larger one pays for the memory the larger one gave back). Prints the
median of each (``--calls`` calls after ``--warmup``) and the ratio of ``predict_crops`` to the
forward (the target for one crop: within 1.2x). ``--tune-allocator`` first applies
:func:`holopose.runtime.tune_allocator` (what ``holopose`` commands that run frame by frame do).
"""
from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

import holopose as hp
from _records import interleaved
from holopose.models.registry import standardise_crops


def _crops(model, n: int) -> np.ndarray:
    """n simulated crops (n, S, S) float32, Z evenly inside the model's range."""
    setup = (model.training_setup or hp.SetUp.default()).replace(
        shape=(model.input_size, model.input_size))
    lo, hi = model.z_range_um
    zs = np.linspace(lo, hi, n + 2)[1:-1]
    return np.stack([hp.simulate_hologram(setup, hp.Pose(x_um=40_000 + 37.0 * k, y_um=40_000,
                                                         z_um=float(z)), seed=k)
                     for k, z in enumerate(zs)]).astype(np.float32)


def _interleaved(calls: dict, repeats: int, warmup: int) -> dict[str, float]:
    """Median seconds of each call over ``repeats`` interleaved rounds."""
    return {name: statistics.median(ts)
            for name, ts in interleaved(calls, repeats, warmup).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="tinygedanken-1")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tune-allocator", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.tune_allocator:
        from holopose.runtime import tune_allocator
        tune_allocator()

    model = hp.load_model(args.model)
    net = model.inference_network
    print(f"{args.model}, {type(net).__name__}, torch {torch.__version__}, "
          f"{args.threads} thread(s), allocator {'tuned' if args.tune_allocator else 'default'}, "
          f"median of {args.calls} calls")
    print("| crops | forward (ms) | predict_crops (ms) | ratio |\n| --- | --- | --- | --- |")
    for n in (1, 16):
        crops = _crops(model, n)
        x = standardise_crops(torch.from_numpy(crops))

        def forward() -> None:
            with torch.inference_mode():
                net(x)

        med = _interleaved({"forward": forward, "predict": lambda: model.predict_crops(crops)},
                           args.calls, args.warmup)
        print(f"| {n} | {1e3 * med['forward']:.3f} | {1e3 * med['predict']:.3f} | "
              f"{med['predict'] / med['forward']:.2f}x |")


if __name__ == "__main__":
    main()
