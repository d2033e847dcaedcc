"""What one move of the napari plugin's Z slider costs: ms a plane at 1024 x 1024.

    python benchmarks/napari_refocus.py                 # 2 threads, the refocus engine
    python benchmarks/napari_refocus.py --threads 1
    python benchmarks/napari_refocus.py --gui           # also the slider itself, in napari

A simulated hologram of the reference set-up (1024 x 1024, Z = 60 um) is given to
``holopose.napari_plugin.refocus.RefocusEngine``; each round refocuses one plane (Z stepping
through -100..100 um: kernel, inverse FFT of the 512 x 512 side band, amplitude and phase as
NumPy arrays) and, interleaved with it so that the machine's load weighs on both alike, one
reference FFT: ``torch.fft.fft2`` of a complex64 1024 x 1024 array. Prints the medians (and the
10th / 90th percentiles) in ms. ``--gui`` also times the slider in a napari window (needs
``holopose[napari]`` and a display, e.g. under xvfb-run): setValue -> both layers updated, and
that plus the window's repaint.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _records import interleaved  # noqa: E402


def _stats(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"median_ms": float(np.median(ms)), "p10_ms": float(np.percentile(ms, 10)),
            "p90_ms": float(np.percentile(ms, 90)), "n": int(ms.size)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--planes", type=int, default=200, help="timed planes (default 200)")
    ap.add_argument("--gui", action="store_true", help="also time the slider in napari")
    args = ap.parse_args()
    import torch

    import holopose as hp
    from holopose.napari_plugin.refocus import RefocusEngine
    torch.set_num_threads(args.threads)
    setup = hp.SetUp.default()
    holo = hp.simulate_hologram(setup, hp.Pose(55_000.0, 61_000.0, 60.0, 0.07), seed=0)
    engine = RefocusEngine(setup)
    t0 = time.perf_counter()
    engine.set_frame(holo)
    first_frame_ms = (time.perf_counter() - t0) * 1e3
    zs = iter(np.tile(np.linspace(-100.0, 100.0, 101), args.planes // 101 + 2))
    ref = torch.randn(1024, 1024, dtype=torch.complex64, generator=torch.Generator().manual_seed(0))
    times = interleaved({"plane": lambda: engine.amplitude_phase(float(next(zs))),
                         "fft2_1024": lambda: torch.fft.fft2(ref),
                         "new_frame": lambda: engine.set_frame(holo)},
                        repeats=args.planes, warmup=5)
    out = {"threads": args.threads, "frame": list(holo.shape), "grid": list(engine.out_shape),
           "plane": _stats(times["plane"]), "reference_fft2_1024": _stats(times["fft2_1024"]),
           "new_frame": _stats(times["new_frame"]), "first_frame_ms": first_frame_ms}
    if args.gui:
        out["slider"] = _gui(holo, args.planes)
    print(json.dumps(out, indent=1))
    print(f"refocus: {out['plane']['median_ms']:.2f} ms a plane (median of "
          f"{out['plane']['n']}), reference fft2 1024 x 1024 complex64 "
          f"{out['reference_fft2_1024']['median_ms']:.2f} ms, new frame "
          f"{out['new_frame']['median_ms']:.1f} ms; {args.threads} thread(s)"
          + (f"; slider in napari {out['slider']['handler']['median_ms']:.2f} ms, with the "
             f"repaint {out['slider']['with_paint']['median_ms']:.2f} ms" if args.gui else ""))


def _gui(holo: np.ndarray, planes: int) -> dict[str, dict[str, float]]:
    """The slider in a napari window: ``handler``, setValue until both layers hold the new
    plane (the refocus and napari's layer update, in the GUI thread); ``with_paint``, that plus
    the window's repaint (processEvents), which under Xvfb is Mesa's software OpenGL."""
    import napari
    from qtpy.QtWidgets import QApplication
    viewer = napari.Viewer(show=True)
    viewer.add_image(holo, name="holo")
    _, widget = viewer.window.add_plugin_dock_widget("holopose", "Refocus and Z")
    app = QApplication.instance()
    handler, painted = [], []
    for k, z in enumerate(np.tile(np.linspace(-100.0, 100.0, 101), planes // 101 + 2)):
        if k >= planes + 5:
            break
        t0 = time.perf_counter()
        widget.slider.setValue(float(z))
        t1 = time.perf_counter()
        viewer.window._qt_viewer.canvas.native.update()
        app.processEvents()
        if k >= 5:
            handler.append(t1 - t0)
            painted.append(time.perf_counter() - t0)
    viewer.close()
    return {"handler": _stats(handler), "with_paint": _stats(painted)}


if __name__ == "__main__":
    main()
