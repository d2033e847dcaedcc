"""Commands on streams of frames: ``track``, ``report`` (of a run) and ``demo``."""
from __future__ import annotations

from pathlib import Path

import click

from holopose.cli.common import _emit, _friendly, _json_opt, _load_setup, _setup_opt


# ----------------------------------------------------------------------------------- track
@click.command()
@click.argument("source")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="Pose file: .csv, or .jsonl for JSON lines.")
@click.option("--serve", default=None, metavar="tcp://HOST:PORT",
              help="Also stream the poses live: JSON lines over TCP (tcp://127.0.0.1:PORT), or "
                   "ZeroMQ PUB with zmq+tcp://HOST:PORT.")
@click.option("--reread-every", type=int, default=25, show_default=True,
              help="Frames between two code readings while tracking (0: only on doubt).")
@click.option("--max-frames", type=int, default=None)
@click.option("--z-prior-um", type=float, default=None,
              help="Z of the first frame to within +-30 um, if it may lie beyond the Talbot range.")
@click.option("--fps", type=float, default=None,
              help="Frame rate for the timestamps of files without any.")
@click.option("--wait-clients", type=int, default=0, show_default=True,
              help="With --serve: wait (up to 30 s) for this many clients before starting.")
@click.option("--realtime-priority", type=click.IntRange(1, 49), default=None,
              help="Track, survey and stream at Linux SCHED_FIFO with this priority, ahead "
                   "of everything else on the machine (needs root, CAP_SYS_NICE or ulimit "
                   "-r; a warning says when refused).")
@click.option("--overwrite", is_flag=True)
@_setup_opt
@_json_opt
@_friendly
def track(source: str, out: str, serve: str | None, reread_every: int, max_frames: int | None,
          z_prior_um: float | None, fps: float | None, wait_clients: int,
          realtime_priority: int | None, overwrite: bool, setup_path: str | None,
          as_json: bool) -> None:
    """Track the pattern through SOURCE and write one pose per frame.

    SOURCE: a multi-page TIFF, a folder of images, a .npy stack (N, H, W), a video (.mp4,
    .avi, ...), sim:lissajous?frames=N&seed=S (a simulated live stream), camera:CTI_FILE
    (GenICam through harvesters), or pylon:SERIAL?FEATURE=VALUE&... (a Basler camera
    through pypylon; without a serial the first camera, e.g.
    "pylon:?ExposureTime=500&Gain=3&PixelFormat=Mono12"; the features are set before
    grabbing, a frame the camera lost is an error record).
    """
    from holopose.runtime import tune_allocator
    from holopose.track import CsvSink, JsonLinesSink, Tracker, open_source, run_tracking
    from holopose.track.priority import realtime
    tune_allocator()  # frame by frame: keep freed buffers rather than re-fault fresh pages
    out_path = Path(out)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    setup = _load_setup(setup_path)
    live = source.startswith(("sim:", "camera:", "pylon:"))
    kw = {"fps": fps} if fps is not None and not live else {}
    src = open_source(source, setup=setup, **kw)
    first = None
    frames = iter(src)
    try:   # a camera source is released however the run ends
        # The set-up's shape follows the stream's frames (a cropped camera, a 768 x 768 stack).
        for frame in frames:
            first = frame
            break
        if first is None:
            raise ValueError(f"{source} holds no frames")
        if first.image is not None and tuple(first.image.shape) != setup.shape:
            setup = setup.replace(shape=tuple(int(s) for s in first.image.shape))

        def all_frames():
            yield first
            yield from frames

        # A live source must not wait for a code re-read: it runs beside the tracker.
        tracker = Tracker(setup, reread_every=reread_every, z_prior_um=z_prior_um,
                          reread_ahead=live, realtime_priority=realtime_priority)
        publishers = []
        if serve:
            publishers.append(_publisher(serve, wait_clients, as_json, realtime_priority))
        sink = JsonLinesSink(out_path) if out_path.suffix.lower() in (".jsonl", ".ndjson") \
            else CsvSink(out_path)
        try:
            total = len(src) if hasattr(src, "__len__") else None
            with realtime(realtime_priority) as got:
                summary = run_tracking(all_frames(), tracker, sinks=[sink],
                                       publishers=publishers, max_frames=max_frames,
                                       progress=not as_json, total=total)
            summary["realtime"] = bool(got)
            tracker.close()
        finally:
            sink.close()
            for pub in publishers:
                summary_stats = pub.stats()
                pub.close()
    finally:
        getattr(frames, "close", lambda: None)()
    summary["out"] = str(out_path)
    if serve:
        summary["stream"] = summary_stats
    modes = ", ".join(f"{k} {v}" for k, v in summary["counts"].items() if v)
    _emit(as_json, summary, f"{summary['frames']} frames -> {out_path} ({modes}); tracker "
                            f"{summary['tracker_fps']:.0f} frames/s, median "
                            f"{summary['time_ms_median_all']:.1f} ms per frame")


def _publisher(spec: str, wait_clients: int, quiet: bool,
               realtime_priority: int | None = None):
    from holopose.track import PoseServer, ZmqPublisher
    if spec.startswith("zmq+tcp://"):
        return ZmqPublisher(spec[len("zmq+"):])
    if not spec.startswith("tcp://"):
        raise ValueError(f"--serve takes tcp://HOST:PORT or zmq+tcp://HOST:PORT, got {spec!r}")
    host, _, port = spec[len("tcp://"):].rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--serve takes tcp://HOST:PORT, got {spec!r}")
    server = PoseServer(host=host, port=int(port), realtime_priority=realtime_priority).start()
    if not quiet:
        click.echo(f"streaming poses on tcp://{server.address[0]}:{server.address[1]}", err=True)
    if wait_clients:
        server.wait_for_clients(wait_clients, timeout_s=30.0)
    return server


# ----------------------------------------------------------------------------------- report
@click.command()
@click.argument("poses", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), required=True)
@click.option("--truth", type=click.Path(dir_okay=False), default=None,
              help="truth.csv of a simulated run (same frames).")
@click.option("--hologram", type=click.Path(dir_okay=False), default=None,
              help="One hologram of the run, shown beside its reconstruction and decoding.")
@click.option("--frame", "frame_row", type=int, default=None,
              help="Row of POSES whose Z reconstructs --hologram (default: the first decoded).")
@click.option("--title", default="holopose run", show_default=True)
@_setup_opt
@_json_opt
@_friendly
def report(poses: str, out: str, truth: str | None, hologram: str | None, frame_row: int | None,
           title: str, setup_path: str | None, as_json: bool) -> None:
    """Figures and a self-contained report.html from POSES (a pose CSV)."""
    from holopose.report import make_report
    img, setup = None, None
    if hologram is not None:
        from holopose.io import read_image
        img = read_image(hologram)
        setup = _load_setup(setup_path, img.shape[-2:])
    rec = make_report(poses, out, truth_csv=truth, title=title, hologram=img, setup=setup,
                      pose_index=frame_row)
    rec = {"summary": rec["summary"], "paths": {k: str(v) for k, v in rec["paths"].items()}}
    _emit(as_json, rec, rec["summary"] + f"\nwrote {Path(out) / 'report.html'}")


# ------------------------------------------------------------------------------------ demo
@click.command()
@click.option("--out", type=click.Path(file_okay=False), default="demo-out", show_default=True)
@click.option("--frames", type=int, default=200, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--reread-every", type=int, default=25, show_default=True)
@_setup_opt
@_json_opt
@_friendly
def demo(out: str, frames: int, seed: int, reread_every: int, setup_path: str | None,
         as_json: bool) -> None:
    """Render a 3D Lissajous trajectory as a hologram stream, track it, report against truth."""
    from holopose.demo import run_demo
    rec = run_demo(out, frames=frames, seed=seed, setup=_load_setup(setup_path),
                   reread_every=reread_every, progress=not as_json)
    _emit(as_json, {k: v for k, v in rec.items() if k != "run"} | {"run": rec["run"]},
          rec["summary"])
