"""Do refocused copies look like recorded frames to a learned Z? (issue 25, item 2)

    python benchmarks/adapt_copy_gap.py --model runs/adapt-8f/real-look/model [--z 60 90 130 160]

On the "real-look" instrument of ``benchmarks/adapt_instruments.py`` (seed 1), the first
adaptation frame's pose at Z0 = 110 um (the same frame as that benchmark's, camera-noise seed
1000) is refocused to each ``--z`` (:class:`holopose.optics.refocus.HologramRefocus`) and also
simulated there directly with the same noise seed. For each: the model's Z on the copy and on
the simulated frame, the Talbot Z of both, and the model's Z on the simulated frame with one
part of its spectrum taken from the copy (the object's own intensity |O|^2 near DC, outside the
side bands; the side bands; the rest) -- the part that moves the answer is what the model
reads. Last, per Z, the copy's change of the |O|^2 term against the simulated frame's (the
least-squares factor and the rest, relative), with and without camera noise.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

import holopose as hp
from holopose.optics.refocus import HologramRefocus

sys.path.insert(0, str(Path(__file__).parent))
from dot_calibration import _pose, instruments  # noqa: E402

Z0 = 110.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="a learned Z model (name or folder)")
    ap.add_argument("--z", type=float, nargs="*", default=[60.0, 90.0, 130.0, 160.0])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(1)
    name = "real-look"
    setup = instruments(hp.SetUp.default(), 3, np.random.default_rng(args.seed))[name]
    rng = np.random.default_rng([args.seed, sum(map(ord, name))])
    length = setup.pattern.sites_per_axis * setup.pattern.period_um
    pose = _pose(rng, length, Z0)

    def z_of(holo: np.ndarray, method: str) -> float:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return float(hp.estimate_z(np.asarray(holo, dtype=np.float32), setup,
                                       method=method))

    h, w = setup.shape
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :]
    rho = np.hypot(fx, fy)
    (cx, cy), r = setup.carrier_cpp, setup.passband_radius_cpp
    band = np.minimum(np.hypot(fx - cx, fy - cy), np.hypot(fx + cx, fy + cy))
    parts = {"|O|^2 term": (rho < 2 * r) & (band > 1.1 * r), "side bands": band <= 1.1 * r}
    parts["rest"] = ~(parts["|O|^2 term"] | parts["side bands"])
    low = parts["|O|^2 term"] & (rho > 0.004)

    def frame(z: float, noise: bool = True) -> np.ndarray:
        return hp.simulate_batch(setup, [dataclasses.replace(pose, z_um=z)], seed=1000,
                                 noise=noise)[0].numpy().astype(np.float64)

    print("| Z (um) | model on the copy | on the simulated frame | Talbot, copy / simulated | "
          "simulated with the copy's " + " | ".join(parts) + " |")
    print("| ---: | ---: | ---: | --- |" + " ---: |" * len(parts))
    orig = frame(Z0)
    ref = HologramRefocus(orig.astype(np.float32), setup)
    for z in args.z:
        cp = ref(z - Z0).numpy().astype(np.float64)
        d = frame(z)
        fc, fd = np.fft.fft2(cp), np.fft.fft2(d)
        swaps = [z_of(np.fft.ifft2(np.where(m, fc, fd)).real, args.model)
                 for m in parts.values()]
        print(f"| {z:.0f} | {z_of(cp, args.model):.1f} | {z_of(d, args.model):.1f} | "
              f"{z_of(cp, 'talbot'):.2f} / {z_of(d, 'talbot'):.2f} | "
              + " | ".join(f"{v:.1f}" for v in swaps) + " |")
    print()
    print("| Z (um) | camera noise | copy's |O|^2 change / recorded | rest (relative) |")
    print("| ---: | --- | ---: | ---: |")
    for noise in (False, True):
        orig = frame(Z0, noise)
        ref = HologramRefocus(orig.astype(np.float32), setup)
        fo = np.fft.fft2(orig)
        for z in args.z:
            a = (np.fft.fft2(ref(z - Z0).numpy().astype(np.float64)) - fo)[low]
            b = (np.fft.fft2(frame(z, noise)) - fo)[low]
            k = np.vdot(b, a) / np.vdot(b, b)
            rest = np.linalg.norm(a - k * b) / np.linalg.norm(b)
            print(f"| {z:.0f} | {'on' if noise else 'off'} | {k.real:.3f} | {rest:.2f} |")


if __name__ == "__main__":
    main()
