"""The ``bench`` commands: simulator, Z models, XY decoding and the whole pipeline."""
from __future__ import annotations

import click

from holopose.cli.common import _emit, _friendly, _json_opt


# ----------------------------------------------------------------------------------- bench
@click.group()
def bench() -> None:
    """Benchmarks (medians; see benchmarks/)."""


@bench.command("simulate")
@click.option("--size", type=int, default=1024, show_default=True)
@click.option("--repeats", type=int, default=7, show_default=True)
@click.option("--device", default="cpu", show_default=True)
@_json_opt
@_friendly
def bench_simulate_cmd(size: int, repeats: int, device: str, as_json: bool) -> None:
    """Simulated (SIZE x SIZE) holograms per second."""
    from holopose.bench import bench_simulate
    rec = bench_simulate(size=size, repeats=repeats, device=device)
    _emit(as_json, rec, f"simulate {size}x{size} on {device} ({rec['threads']} threads): "
                        f"{rec['median_s_per_hologram'] * 1e3:.0f} ms/hologram (median of "
                        f"{repeats}), {rec['holograms_per_s']:.2f} holograms/s, "
                        f"= {rec['ratio_to_fft2']:.0f} x one complex FFT2")


@bench.command("z")
@click.option("--models", default="tinygedanken-1,tinygedanken-2,tinygedanken-4,gedankennet,"
              "mobilenet,tvit", show_default=True)
@click.option("--repeats", type=int, default=50, show_default=True)
@click.option("--device", default="cpu", show_default=True)
@click.option("--no-onnx", is_flag=True)
@click.option("--no-compile", is_flag=True)
@click.option("--default-malloc", is_flag=True,
              help="Keep the C library's allocator settings (default: holopose.runtime."
                   "tune_allocator(), which keeps freed blocks and so avoids page faults).")
@click.option("--warmup", type=int, default=50, show_default=True,
              help="Batch-1 calls before each timing.")
@_json_opt
@_friendly
def bench_z_cmd(models: str, repeats: int, device: str, no_onnx: bool, no_compile: bool,
                default_malloc: bool, warmup: int, as_json: bool) -> None:
    """Z speed: batch-1 latency and throughput per model (eager, compile, ONNX), classical."""
    from holopose.bench import bench_z
    rec = bench_z(models.split(","), repeats=repeats, device=device, onnx=not no_onnx,
                  compile=not no_compile, tune_malloc=not default_malloc, warmup=warmup)
    alloc = rec["allocator"]
    _emit(as_json, rec, rec["table"] + f"\nallocator: {alloc['allocator']}, tuned: "
                        f"{alloc['applied']}; page faults per batch-1 call: " + ", ".join(
                            f"{r['model']} {r['eager_faults_per_call']:.0f}" for r in rec["rows"]))


@bench.command("xy")
@click.option("--size", type=int, default=1024, show_default=True)
@click.option("--repeats", type=int, default=21, show_default=True)
@click.option("--threads", type=int, default=None, help="torch threads (default: torch's).")
@click.option("--learned", default=None, metavar="MODEL",
              help="Also time a learned-XY model (e.g. xynet-2) on a 768 x 768 hologram.")
@_json_opt
@_friendly
def bench_xy_cmd(size: int, repeats: int, threads: int | None, learned: str | None,
                 as_json: bool) -> None:
    """XY/alpha decoding time per (SIZE x SIZE) image and field, against one complex FFT."""
    from holopose.bench import bench_xy
    rec = bench_xy(size=size, repeats=repeats, threads=threads, learned=learned)
    extra = "" if learned is None else (
        f"\n768x768 hologram: learned {rec['learned_768_s'] * 1e3:.1f} ms (map "
        f"{rec['learned_map_768_s'] * 1e3:.1f} ms), classical reconstruct + decode "
        f"{rec['classical_768_s'] * 1e3:.1f} ms")
    _emit(as_json, rec, f"decode {size}x{size} ({rec['threads']} threads): image "
                        f"{rec['image_s'] * 1e3:.1f} ms ({rec['image_ratio_to_fft2']:.1f} x FFT2), "
                        f"field {rec['field_s'] * 1e3:.1f} ms ({rec['field_ratio_to_fft2']:.1f} x"
                        f" FFT2); one complex FFT2 {rec['fft2_s'] * 1e3:.2f} ms (medians of "
                        f"{repeats})\ntilted by {rec['tilt_rad']} rad, tilts allowed: image "
                        f"{rec['image_tilted_tilts_allowed_s'] * 1e3:.1f} ms against "
                        f"{rec['image_square_tilts_allowed_s'] * 1e3:.1f} ms square "
                        f"({rec['image_tilted_over_square']:.2f}x), field "
                        f"{rec['field_tilted_tilts_allowed_s'] * 1e3:.1f} ms against "
                        f"{rec['field_square_tilts_allowed_s'] * 1e3:.1f} ms "
                        f"({rec['field_tilted_over_square']:.2f}x)" + extra)


@bench.command("pipeline")
@click.option("--frames", type=int, default=60, show_default=True)
@click.option("--repeats", type=int, default=3, show_default=True)
@click.option("--threads", type=int, default=None, help="torch threads (default: torch's).")
@click.option("--reread-every", type=int, default=25, show_default=True)
@_json_opt
@_friendly
def bench_pipeline_cmd(frames: int, repeats: int, threads: int | None, reread_every: int,
                       as_json: bool) -> None:
    """Tracking and full absolute measurement: time per 1024 x 1024 frame against one FFT."""
    from holopose.bench import bench_pipeline
    from holopose.runtime import tune_allocator
    tune_allocator()  # as `holopose track` does
    rec = bench_pipeline(frames=frames, repeats=repeats, threads=threads,
                         reread_every=reread_every, progress=not as_json)
    modes = ", ".join(f"{k} {v:.1f} ms (x{rec['mode_counts_per_pass'][k]})"
                      for k, v in rec["mode_median_ms"].items())
    _emit(as_json, rec, f"tracking {rec['shape'][0]}x{rec['shape'][1]} ({rec['threads']} threads):"
                        f" {rec['tracking_s_per_frame'] * 1e3:.2f} ms per frame = "
                        f"{rec['tracking_ratio_to_fft2']:.2f} x one complex FFT2 "
                        f"({rec['fft2_s'] * 1e3:.2f} ms), {rec['tracking_fps']:.0f} frames/s; "
                        f"by mode: {modes}\nfull absolute measurement: "
                        f"{rec['absolute_s_per_frame'] * 1e3:.1f} ms = "
                        f"{rec['absolute_ratio_to_fft2']:.1f} x FFT2, "
                        f"{rec['absolute_fps']:.0f} frames/s\naccuracy over the {rec['frames']} "
                        f"frames: {rec['decoded']} decoded, max |X|,|Y| error "
                        f"{rec['max_xy_error_nm']:.1f} nm, Z MAE {rec['z_mae_um']:.3f} um")


@bench.command("track-stress")
@click.option("--frames", type=int, default=None,
              help="About this many frames in all (default: the full run, 10,560).")
@click.option("--seed", type=int, default=0, show_default=True)
@_json_opt
@_friendly
def bench_track_stress_cmd(frames: int | None, seed: int, as_json: bool) -> None:
    """The tracker's motion limits: speeds, accelerations, stops, jumps, rotation (768 x 768)."""
    from holopose.track.stress import run_track_stress, stress_table
    rec = run_track_stress(frames=frames, seed=seed, progress=not as_json)
    _emit(as_json, rec, stress_table(rec) + f"\n{rec['frames']} frames in "
                        f"{rec['seconds']:.0f} s")


@bench.command("latency")
@click.option("--fps", type=float, default=100.0, show_default=True)
@click.option("--frames", type=int, default=1000, show_default=True)
@click.option("--queue-size", type=int, default=2, show_default=True,
              help="Frames held between the source and the tracker (the oldest is dropped).")
@click.option("--unique-frames", type=int, default=400, show_default=True,
              help="Frames simulated beforehand (one period of the motion), delivered "
                   "cyclically.")
@click.option("--reread-every", type=int, default=25, show_default=True,
              help="Frames between the tracker's code re-reads (0: none).")
@click.option("--reread-ahead/--no-reread-ahead", default=True, show_default=True,
              help="The code re-read in a child process, off the tracking thread.")
@click.option("--threads", type=int, default=1, show_default=True,
              help="torch threads (the period check's survey takes a second core).")
@click.option("--check-ahead", "check_ahead",
              type=click.Choice(["auto", "process", "thread", "off"]), default="auto",
              show_default=True,
              help="Where the period check's survey runs during the lobes: a child process, "
                   "a worker thread, or off (after the lobes); auto: a process when a core "
                   "is left beyond --threads.")
@click.option("--no-check-ahead", "check_ahead", flag_value="off",
              help="Same as --check-ahead off.")
@click.option("--switch-interval-ms", type=float, default=None,
              help="The interpreter's thread switch interval while tracking, ms (default "
                   "0.5; 0: leave Python's own, 5 ms).")
@click.option("--realtime-priority", type=click.IntRange(0, 49), default=None,
              help="Run the tracking thread, the survey's child and the stream's sender at "
                   "Linux SCHED_FIFO with this priority (needs root, CAP_SYS_NICE or ulimit "
                   "-r). Default: 10 where this process may, else the normal policy (the "
                   "JSON's realtime says which); 0: the normal policy.")
@_json_opt
@_friendly
def bench_latency_cmd(fps: float, frames: int, queue_size: int, unique_frames: int,
                      reread_every: int, reread_ahead: bool, threads: int, check_ahead: str,
                      switch_interval_ms: float | None, realtime_priority: int | None,
                      as_json: bool) -> None:
    """Frame arrival to pose received by a client of the TCP stream (1024 x 1024, paced)."""
    from holopose.track.live import latency_benchmark
    import torch
    torch.set_num_threads(threads)
    from holopose.track.run import SWITCH_INTERVAL_S
    interval = (SWITCH_INTERVAL_S if switch_interval_ms is None
                else None if switch_interval_ms == 0 else switch_interval_ms / 1e3)
    if realtime_priority is None:
        from holopose.track.priority import fifo_refusal
        realtime_priority = 10 if not fifo_refusal() else 0
    rec = latency_benchmark(fps=fps, frames=frames, queue_size=queue_size,
                            unique_frames=unique_frames, reread_every=reread_every,
                            reread_ahead=reread_ahead,
                            check_ahead={"auto": None, "off": False}.get(check_ahead,
                                                                         check_ahead),
                            switch_interval_s=interval,
                            realtime_priority=realtime_priority or None,
                            progress=not as_json)
    _emit(as_json, rec, f"{rec['frames']} frames at {rec['fps']:g} frames/s "
                        f"({rec['shape'][0]} x {rec['shape'][1]}, {rec['torch_threads']} "
                        f"threads): once tracking p50 {rec['p50_ms']:.1f} ms, p99 "
                        f"{rec['p99_ms']:.1f} ms, max {rec['max_ms']:.1f} ms; all frames p99 "
                        f"{rec['all_p99_ms']:.1f} ms, max {rec['all_max_ms']:.1f} ms; dropped "
                        f"{rec['dropped']} ({rec['dropped_once_tracking']} once tracking), "
                        f"records lost {rec['records_lost']}; tracker p50 "
                        f"{rec['tracker_ms']['p50']:.1f} ms; modes {rec['counts']}")
