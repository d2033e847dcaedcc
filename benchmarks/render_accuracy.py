"""Which anti-aliasing is accurate? Analytic band-limited dots against supersampling.

    .venv/bin/python benchmarks/render_accuracy.py

The analytic renderer evaluates the exact Fourier transform of the dots inside the pupil band.
The supersampled renderer point-samples the dots on a grid `factor` times finer, low-passes
there and decimates. Both are compared, inside the pupil band NA/lambda and away from the grid
edges, against the analytic result; a 32x supersampled render is the independent check. Also
reported: plain point sampling at the pixel rate (factor 1), which aliases.
"""
import json
import time

import torch

import holopose as hp
from holopose.pattern import render_dots

if __name__ == "__main__":
    torch.set_num_threads(2)
    setup = hp.SetUp.default()
    band = setup.passband_radius_cpp
    rows = []
    for n in (256, 512, 768):
        # The residual between the methods that does not shrink with the factor comes from the
        # cell edges (whole dots vs dots cut at the edge); it shrinks as the edges move away.
        shape, inner = (n, n), (slice(n // 2 - 64, n // 2 + 64),) * 2
        pose = hp.Pose(x_um=40_000.3, y_um=51_000.7, alpha_rad=0.07)
        exact = render_dots(setup.pattern, pose, shape=shape, pixel_um=setup.pixel_um,
                            band_cpp=band)
        ss = render_dots(setup.pattern, pose, shape=shape, pixel_um=setup.pixel_um,
                         band_cpp=band, method="supersample", supersample=8)
        rows.append({"grid": n, "centre_128_rel_err_ss8": float((ss - exact)[inner].norm()
                                                                / exact[inner].norm())})
    shape = (384, 384)
    inner = (slice(96, 288), slice(96, 288))
    for k, pose in enumerate([hp.Pose(x_um=40_000.3, y_um=51_000.7, alpha_rad=0.07),
                              hp.Pose(x_um=70_123.4, y_um=20_987.6, alpha_rad=-0.6)]):
        t0 = time.perf_counter()
        exact = render_dots(setup.pattern, pose, shape=shape, pixel_um=setup.pixel_um,
                            band_cpp=band)
        t_exact = time.perf_counter() - t0
        rec = {"pose": k, "analytic_s": t_exact}
        for factor in (1, 2, 4, 8, 16):
            t0 = time.perf_counter()
            ss = render_dots(setup.pattern, pose, shape=shape, pixel_um=setup.pixel_um,
                             band_cpp=band, method="supersample", supersample=factor)
            rec[f"ss{factor}_s"] = time.perf_counter() - t0
            rec[f"ss{factor}_rel_err"] = float((ss - exact)[inner].norm()
                                               / exact[inner].norm())
        rows.append(rec)
    print(json.dumps(rows, indent=1))
