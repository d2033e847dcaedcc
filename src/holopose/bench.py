"""Benchmarks (interface layer; never run by the tests' assertions on time)."""
from __future__ import annotations

import platform
import statistics
import time
from typing import Any

import torch

from holopose.optics.setup import SetUp
from holopose.pattern.frame import Pose
from holopose.simulate.hologram import simulate_batch

__all__ = ["bench_simulate", "bench_z", "bench_xy", "bench_pipeline"]


def _median_time(fn, repeats: int, budget_s: float | None = None
                 ) -> tuple[float, list[float]]:
    """Median wall time of ``fn`` over ``repeats`` calls, or fewer (at least 3) when they would
    take more than ``budget_s`` seconds in all (large models on a small CPU)."""
    times: list[float] = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if budget_s is not None and len(times) >= 3 and time.perf_counter() - start > budget_s:
            break
    return statistics.median(times), times


def bench_simulate(*, size: int = 1024, repeats: int = 7, z_um: float = 90.0,
                   device: str = "cpu", threads: int | None = None) -> dict[str, Any]:
    """Throughput of :func:`simulate_batch` on (size x size) frames with the default set-up.

    Returns a dict with the median seconds per hologram, holograms per second, the median time
    of one complex (size x size) FFT in the same process and the ratio of the two.
    """
    if threads:
        torch.set_num_threads(threads)
    setup = SetUp.default().replace(shape=(size, size))
    pose = Pose(x_um=50_000.0, y_um=60_000.0, z_um=z_um, alpha_rad=0.05, beta_rad=0.002,
                gamma_rad=-0.001)

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    def one() -> None:
        simulate_batch(setup, [pose], seed=0, device=device)
        sync()

    x = torch.randn(size, size, dtype=torch.complex64, device=device)

    def fft() -> None:
        torch.fft.fft2(x)
        sync()

    one()
    fft()
    t_sim, times = _median_time(one, repeats)
    t_fft, _ = _median_time(fft, max(repeats, 20))
    return {"benchmark": "simulate", "size": size, "z_um": z_um, "device": device,
            "threads": torch.get_num_threads(), "repeats": repeats,
            "median_s_per_hologram": t_sim, "holograms_per_s": 1.0 / t_sim,
            "all_s": times, "median_fft2_s": t_fft, "ratio_to_fft2": t_sim / t_fft,
            "cpu": platform.processor() or platform.machine(), "torch": torch.__version__}


def _latency(fn, repeats: int, warmup: int = 5, budget_s: float = 20.0) -> float:
    start = time.perf_counter()
    for k in range(warmup):
        fn()
        if k >= 1 and time.perf_counter() - start > budget_s / 4:
            break
    t, _ = _median_time(fn, repeats, budget_s)
    return t


def bench_z(models: list[str], *, repeats: int = 50, device: str = "cpu", onnx: bool = True,
            compile: bool = True, batch: int = 64, tune_malloc: bool = True,
            warmup: int = 50) -> dict[str, Any]:
    """Paper Table 2 side by side: batch-1 latency and batched throughput per architecture
    (eager, torch.compile, ONNX Runtime), plus the classical autofocus and the Talbot-phase Z
    on one hologram.

    Untrained networks are timed (speed does not depend on the weights), frozen for inference
    as :func:`holopose.load_model` returns them (``eager_ms``; ``module_ms`` is the trainable
    module's own forward). ``tune_malloc`` first applies
    :func:`holopose.runtime.tune_allocator` (False: the C library's defaults, whose page
    faults the record counts per call as ``eager_faults_per_call``). ``warmup`` batch-1 calls
    precede each timing. Times in ms.
    """
    import tempfile

    from holopose.focus.search import autofocus
    from holopose.models.registry import ARCHITECTURES, ZModel
    from holopose.runtime import allocator_state, minor_page_faults, tune_allocator
    from holopose.simulate import simulate_hologram

    if tune_malloc:
        allocator = tune_allocator()
    else:  # this process may have tuned it before; say so rather than claim the defaults
        allocator = allocator_state() or {"applied": False, "allocator": "default"}
    rows = []
    for arch in models:
        if arch not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {arch!r}")
        model = ZModel(arch, (-92.5, 92.5)).to(device).freeze()
        size = model.input_size
        x1 = torch.randn(1, 1, size, size, device=device)
        xb = torch.randn(batch if size <= 128 else 4, 1, size, size, device=device)
        sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
        row: dict[str, Any] = {"model": arch, "input": size, "frozen": model.is_frozen,
                               "parameters": sum(p.numel() for p in model.parameters())}
        with torch.inference_mode():
            row["eager_ms"] = 1e3 * _latency(lambda: (model(x1), sync()), repeats,
                                             warmup=warmup)
            calls = 10 if row["eager_ms"] < 100 else 2
            faults = minor_page_faults()
            for _ in range(calls):
                model(x1)
            row["eager_faults_per_call"] = (minor_page_faults() - faults) / calls
            if model.is_frozen:
                row["module_ms"] = 1e3 * _latency(lambda: (model.net(x1), sync()), repeats,
                                                  warmup=warmup)
            tb = _latency(lambda: (model(xb), sync()), max(3, repeats // 10), warmup=2)
            row["eager_batch"] = len(xb)
            row["eager_throughput_per_s"] = len(xb) / tb
            if compile:
                try:
                    compiled = torch.compile(model.inference_network, dynamic=False)
                    compiled(x1)
                    row["compile_ms"] = 1e3 * _latency(lambda: (compiled(x1), sync()), repeats,
                                                       warmup=warmup)
                except Exception as exc:  # a missing compiler must not end the benchmark
                    row["compile_error"] = f"{type(exc).__name__}: {str(exc)[:120]}"
        if onnx and device == "cpu":
            try:
                import onnxruntime as ort
                with tempfile.TemporaryDirectory() as tmp:
                    path = f"{tmp}/{arch}.onnx"
                    import contextlib
                    import io
                    # The exporter prints its progress on stdout: keep --json output clean.
                    with contextlib.redirect_stdout(io.StringIO()):
                        torch.onnx.export(model.net, (x1,), path, input_names=["crops"],
                                          output_names=["z"], dynamo=True, optimize=True)
                    opts = ort.SessionOptions()
                    opts.intra_op_num_threads = torch.get_num_threads()
                    sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
                    feed = {"crops": x1.cpu().numpy()}
                    row["onnx_ms"] = 1e3 * _latency(lambda: sess.run(None, feed), repeats,
                                                    warmup=warmup)
            except Exception as exc:
                row["onnx_error"] = f"{type(exc).__name__}: {str(exc)[:120]}"
        rows.append(row)
    setup = SetUp.default()
    holo = simulate_hologram(setup, Pose(x_um=50_000.0, y_um=60_000.0, z_um=33.3,
                                         alpha_rad=0.05), seed=0)
    t0 = time.perf_counter()
    res = autofocus(holo, setup, z_range_um=(-250.0, 250.0))
    classical_ms = (time.perf_counter() - t0) * 1e3
    # The Talbot-phase Z of the same frame (no network; the grids are built once, as a tracker
    # or a repeated measurement would).
    from holopose.pattern.lobes import LobeMeter
    meter = LobeMeter(setup)
    talbot_ms = 1e3 * _latency(lambda: meter.measure(holo), max(5, repeats // 2), warmup=2)
    lines = ["| model | input | parameters | eager batch-1 (ms) | trainable module batch-1 "
             "(ms) | compile batch-1 (ms) | ONNX Runtime batch-1 (ms) | eager throughput "
             "(crops/s) | x faster than classical |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    nan = float("nan")
    for r in rows:
        best = min(v for k, v in r.items() if k in ("eager_ms", "compile_ms", "onnx_ms"))
        lines.append(f"| {r['model']} | {r['input']} | {r['parameters']:,} | "
                     f"{r['eager_ms']:.2f} | {r.get('module_ms', r['eager_ms']):.2f} | "
                     f"{r.get('compile_ms', nan):.2f} | {r.get('onnx_ms', nan):.2f} | "
                     f"{r['eager_throughput_per_s']:.0f} | {classical_ms / best:.0f} |")
    lines.append(f"| talbot (lattice lobes, +-180 um, not learned) | 1024 | - | "
                 f"{talbot_ms:.2f} | - | - | - | - | {classical_ms / talbot_ms:.0f} |")
    lines.append(f"| classical autofocus (+-250 um, {res.evaluations} planes) | 1024 | - | "
                 f"{classical_ms:.0f} | - | - | - | - | 1 |")
    return {"benchmark": "z", "device": device, "threads": torch.get_num_threads(),
            "allocator": allocator,
            "rows": rows, "classical_ms": classical_ms, "talbot_ms": talbot_ms,
            "classical_evaluations":
            res.evaluations, "table": "\n".join(lines), "torch": torch.__version__}


def bench_xy(*, size: int = 1024, repeats: int = 21, threads: int | None = None,
             seed: int = 0, learned: str | None = None) -> dict[str, Any]:
    """Time of :func:`holopose.pattern.decode_pattern` on a (size x size) view of the default
    pattern: an intensity image (uint16, shot noise) and a complex in-focus field.

    With ``learned`` (a learned-XY model name or path), also times, on the centre 768 x 768
    window of a simulated hologram: the model's dot map + its decode, and the classical path
    (demodulation, refocusing at the known Z, decode) on the same window.

    Returns median seconds per decode for each input, and the median time of one complex
    (size x size) FFT measured in the same process, with the ratios.
    """
    import numpy as np

    from holopose.pattern.decode import decode_pattern
    from holopose.simulate.views import render_view
    if threads:
        torch.set_num_threads(threads)
    setup = SetUp.default()
    rng = np.random.default_rng(seed)
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    pose = Pose(x_um=50_000.0, y_um=60_000.0, alpha_rad=0.3)
    view = render_view(setup, pose, size, rng=rng, kind="clean")
    image = np.clip(view.data, 0, 65535).astype(np.uint16)
    field = render_view(setup, pose, size, rng=rng, kind="field").data
    x = torch.randn(size, size, dtype=torch.complex64)
    results: dict[str, Any] = {"size": size, "repeats": repeats,
                               "threads": torch.get_num_threads(),
                               "cpu": platform.processor() or platform.machine()}
    for _ in range(3):
        torch.fft.fft2(x)
    fft_s, _ = _median_time(lambda: torch.fft.fft2(x), repeats)
    results["fft2_s"] = fft_s
    for name, data in (("image", image), ("field", field)):
        res = decode_pattern(data, period_um=p, code_bits=bits)
        if not res.decoded:
            raise RuntimeError(f"bench view not decoded: {res.reason}")
        for _ in range(2):
            decode_pattern(data, period_um=p, code_bits=bits)
        med, _ = _median_time(lambda: decode_pattern(data, period_um=p, code_bits=bits),
                              repeats)
        results[f"{name}_s"] = med
        results[f"{name}_ratio_to_fft2"] = med / fft_s
        results[f"{name}_error_nm"] = [(res.x_um - view.truth.x_um) * 1e3,
                                       (res.y_um - view.truth.y_um) * 1e3]
    results.update(_bench_tilted_xy(setup, pose, size, rng, repeats, fft_s))
    if learned is not None:
        results.update(_bench_learned_xy(setup, learned, repeats))
    return results


#: The tilt of bench_xy's tilted views, rad (beta, gamma).
BENCH_TILT_RAD = (0.15, -0.1)


def _bench_tilted_xy(setup: SetUp, pose: Pose, size: int, rng: Any, repeats: int,
                     fft_s: float) -> dict[str, Any]:
    """Decode time of square and tilted (``BENCH_TILT_RAD``) views of one size, both decoded
    with tilts allowed (max_tilt_rad 0.25), interleaved; and the ratio tilted / square."""
    import numpy as np

    from holopose.pattern.decode import decode_pattern
    from holopose.simulate.hologram import infocus_field
    from holopose.simulate.views import degrade, foreshorten, truth_for_window
    full = int(size * 1.3) // 2 * 2
    frame = setup.replace(shape=(full, full))
    u = infocus_field(frame, pose).numpy().astype(np.complex64)
    c = full // 2
    truth = truth_for_window(frame, pose, (c - size // 2, c - size // 2, size, size))
    square = u[c - size // 2:c + size - size // 2, c - size // 2:c + size - size // 2]
    tilted = foreshorten(u, (c, c), size, *BENCH_TILT_RAD)
    p, bits = setup.pattern.period_um, setup.pattern.code_bits
    out: dict[str, Any] = {}
    for kind in ("clean", "field"):
        views = {name: degrade(setup, data.copy(), truth, kind, rng=rng).data
                 for name, data in (("square", square), ("tilted", tilted))}
        for name, data in views.items():
            res = decode_pattern(data, period_um=p, code_bits=bits, max_tilt_rad=0.25)
            if not res.decoded:
                raise RuntimeError(f"bench {name} {kind} view not decoded: {res.reason}")
        times: dict[str, list[float]] = {name: [] for name in views}
        for _ in range(repeats + 2):
            for name, data in views.items():
                t0 = time.perf_counter()
                decode_pattern(data, period_um=p, code_bits=bits, max_tilt_rad=0.25)
                times[name].append(time.perf_counter() - t0)
        label = "image" if kind == "clean" else "field"
        for name, ts in times.items():
            out[f"{label}_{name}_tilts_allowed_s"] = float(np.median(ts[2:]))
        out[f"{label}_tilted_over_square"] = (out[f"{label}_tilted_tilts_allowed_s"]
                                              / out[f"{label}_square_tilts_allowed_s"])
    out["tilt_rad"] = list(BENCH_TILT_RAD)
    return out


def _bench_learned_xy(setup: SetUp, learned: str, repeats: int) -> dict[str, Any]:
    from holopose.models.xynet import load_xy_model
    from holopose.optics import reconstruct
    from holopose.pattern.decode import decode_pattern
    from holopose.simulate.hologram import simulate_hologram
    model = load_xy_model(learned)
    pose = Pose(x_um=50_000.0, y_um=60_000.0, z_um=10.0, alpha_rad=0.3)
    window = simulate_hologram(setup, pose, seed=1)[128:896, 128:896]
    p, bits = setup.pattern.period_um, setup.pattern.code_bits

    def classical():
        field = reconstruct(window, setup, pose.z_um, carrier_cpp=setup.carrier_cpp)
        return decode_pattern(field, period_um=p, code_bits=bits, pixel_um=setup.pixel_um)
    out: dict[str, Any] = {"learned_model": learned}
    for name, fn in (("learned_768", lambda: model.decode(window)),
                     ("learned_map_768", lambda: model.predict_map(window)),
                     ("classical_768", classical)):
        for _ in range(2):
            fn()
        out[f"{name}_s"], _ = _median_time(fn, repeats, budget_s=60.0)
    out["learned_decoded"] = bool(model.decode(window).decoded)
    return out


def bench_pipeline(*, frames: int = 60, path_frames: int = 200, repeats: int = 3,
                   threads: int | None = None, seed: int = 0, reread_every: int = 25,
                   setup: SetUp | None = None, progress: bool = True) -> dict[str, Any]:
    """Per-frame cost of tracking and of a full absolute measurement, against one FFT.

    ``frames`` frames of the demo's Lissajous path (sampled as a ``path_frames``-frame run, so
    the motion per frame is the demo's) are rendered first (not timed). Then:

    - the tracker runs over them ``repeats`` times (a fresh tracker each pass); the cost per
      frame is the total tracker time over the frames (code re-readings and acquisitions
      included), and the median per mode;
    - :class:`holopose.pose.spectral.AbsoluteMeter` measures every frame from scratch (the
      Talbot Z, the reduced reconstruction, the code): median time per frame;
    - one complex (H x W) FFT is timed in the same process, for the ratios.

    Errors against the rendered poses are returned with the times (max |X|, |Y| error in nm,
    Z MAE in um), since a speed that loses the accuracy is not the same pipeline.
    """
    import numpy as np
    from tqdm.auto import tqdm

    from holopose.pose.spectral import AbsoluteMeter
    from holopose.track.tracker import Tracker
    from holopose.track.trajectory import lissajous_poses
    if threads:
        torch.set_num_threads(threads)
    setup = setup or SetUp.default()
    poses = lissajous_poses(path_frames)[:frames]
    holos = [simulate_batch(setup, [p], seed=seed + k)[0].numpy().astype(np.uint8)
             for k, p in enumerate(tqdm(poses, desc="render", disable=not progress))]
    h, w = setup.shape
    x = torch.randn(h, w, dtype=torch.complex64)
    for _ in range(3):
        torch.fft.fft2(x)
    fft_s, _ = _median_time(lambda: torch.fft.fft2(x), 51)

    per_frame, modes, errors = [], {}, []
    for rep in range(repeats):
        tracker = Tracker(setup, reread_every=reread_every)
        tracker.update(holos[0], index=0)          # grids built outside the timing
        tracker.reset()
        t0 = time.perf_counter()
        results = [tracker.update(holo, index=k) for k, holo in enumerate(holos)]
        per_frame.append((time.perf_counter() - t0) / len(holos))
        for r in results:
            modes.setdefault(r.mode, []).append(r.time_ms)
        if rep == 0:
            errors = [((r.x_um - p.x_um) * 1e3, (r.y_um - p.y_um) * 1e3, r.z_um - p.z_um)
                      for r, p in zip(results, poses)]
    meter = AbsoluteMeter(setup)
    meter.measure(holos[0])
    absolute = []
    for holo in holos:
        t0 = time.perf_counter()
        meter.measure(holo)
        absolute.append(time.perf_counter() - t0)
    err = np.array(errors, dtype=np.float64)
    frame_s = statistics.median(per_frame)
    abs_s = statistics.median(absolute)
    return {
        "frames": frames, "path_frames": path_frames, "repeats": repeats,
        "threads": torch.get_num_threads(), "cpu": platform.processor() or platform.machine(),
        "shape": [h, w], "fft2_s": fft_s,
        "tracking_s_per_frame": frame_s, "tracking_ratio_to_fft2": frame_s / fft_s,
        "tracking_fps": 1.0 / frame_s,
        "mode_median_ms": {k: statistics.median(v) for k, v in modes.items()},
        "mode_counts_per_pass": {k: len(v) // repeats for k, v in modes.items()},
        "absolute_s_per_frame": abs_s, "absolute_ratio_to_fft2": abs_s / fft_s,
        "absolute_fps": 1.0 / abs_s,
        "max_xy_error_nm": float(np.nanmax(np.abs(err[:, :2]))),
        "z_mae_um": float(np.nanmean(np.abs(err[:, 2]))),
        "decoded": int(np.isfinite(err[:, 0]).sum()),
    }
