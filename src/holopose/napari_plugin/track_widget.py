"""The tracking panel: the tracker over a stack or a live source, in a worker thread.

Sources: the chosen image layer (a stack), a simulated stream (``sim:lissajous``), a file,
folder or video, a GenICam camera (``camera:PATH.cti``), or a Basler camera through pylon
(``pylon:SERIAL?FEATURES``, :func:`pylon_spec`), all through
:func:`holopose.track.open_source`. Each frame's pose is written to the pose file (if one is
given) and served live (``PoseServer``, as ``holopose track --serve``) from the worker, and sent
to the window, which draws:

- ``trajectory``: a Tracks layer of where the pattern point seen at the image centre on the
  first decoded frame lies in each later frame, (frame, row, col) in the image's coordinates,
  coloured by Z (features: X, Y, Z, alpha);
- ``live frame``: the last frame of a source that is not a layer;
- a docked plot of X, Y, Z and alpha against time.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from qtpy.QtWidgets import (QCheckBox, QComboBox, QFileDialog, QFormLayout, QHBoxLayout,
                            QLineEdit, QPushButton, QSpinBox, QVBoxLayout, QWidget)

from holopose.napari_plugin._qt import LayerCombo, StatusLabel
from holopose.napari_plugin._session import session_for

__all__ = ["TrackWidget", "trajectory_points", "parse_serve", "pylon_spec", "SOURCES",
           "TRACKS_LAYER", "LIVE_LAYER"]

TRACKS_LAYER = "trajectory"
LIVE_LAYER = "live frame"
#: The source kinds of the panel.
SOURCES = ("layer", "simulated", "file", "camera", "pylon")
#: Fastest redraw of the layers and the plot while tracking, per second.
REDRAW_HZ = 8.0


def parse_serve(spec: str) -> tuple[str, str, int]:
    """``tcp://HOST:PORT`` (JSON lines, :class:`holopose.track.PoseServer`) or
    ``zmq+tcp://HOST:PORT`` (ZeroMQ PUB) -> (kind "tcp" or "zmq", host, port).

    Raises:
        ValueError: any other form, or a port outside 0..65535.
    """
    spec = spec.strip()
    kind = "zmq" if spec.startswith("zmq+tcp://") else "tcp"
    body = spec[len("zmq+tcp://"):] if kind == "zmq" else spec[len("tcp://"):] \
        if spec.startswith("tcp://") else None
    if body is None:
        raise ValueError(f"serve takes tcp://HOST:PORT or zmq+tcp://HOST:PORT, got {spec!r}")
    host, _, port = body.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"serve takes tcp://HOST:PORT with a port in 0..65535, got {spec!r}")
    return kind, host, int(port)


def pylon_spec(serial: str, features: str) -> str:
    """The ``pylon:`` spec of a serial ("" for the first camera) and features written as in
    the spec (``ExposureTime=500&Gain=3``; a leading "?" is allowed)."""
    features = features.strip().lstrip("?")
    return f"pylon:{serial.strip()}" + (f"?{features}" if features else "")


def trajectory_points(records: list[dict[str, Any]], shape: tuple[int, int], pixel_um: float
                      ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The image position of one pattern point through a run: the point at the image centre on
    the first decoded frame, seen in every decoded frame.

    Args:
        records: pose records in order (``POSE_COLUMNS``).
        shape: (H, W) of the frames, px.
        pixel_um: the object-space pixel, um.

    Returns:
        (data (K, 4) rows (track 0, frame, row px, col px), features: ``x_um``, ``y_um``,
        ``z_um``, ``alpha_rad``, ``t_s`` of the K decoded frames).
    """
    from holopose.pattern.frame import Pose, pattern_to_camera
    good = [r for r in records if r["decoded"] and all(
        math.isfinite(r[k]) for k in ("x_um", "y_um", "z_um", "alpha_rad"))]
    cols = ("x_um", "y_um", "z_um", "alpha_rad", "t_s")
    if not good:
        return np.zeros((0, 4)), {k: np.zeros(0) for k in cols}
    x0, y0 = good[0]["x_um"], good[0]["y_um"]
    h, w = shape
    rows = []
    for r in good:
        dx, dy = pattern_to_camera(Pose(r["x_um"], r["y_um"], r["z_um"], r["alpha_rad"]),
                                   np.array(x0), np.array(y0))
        rows.append((0.0, float(r["frame"]), h / 2 + float(dy) / pixel_um,
                     w / 2 + float(dx) / pixel_um))
    return np.array(rows), {k: np.array([r[k] for r in good], dtype=np.float64) for k in cols}


class TrackWidget(QWidget):
    """Track a stream in a worker thread, draw it, save it, serve it.

    Args:
        napari_viewer: the viewer (napari passes it).

    Attributes:
        records: the pose records of the current (or last) run, in order.
        summary: the last run's summary (frames, counts per mode, rate), or None.
        server: the live stream of the run in progress (None when not serving).
    """

    def __init__(self, napari_viewer: Any, parent: Any = None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self.session = session_for(napari_viewer)
        self.records: list[dict[str, Any]] = []
        self.summary: dict[str, Any] | None = None
        self.server: Any = None
        self.worker: Any = None
        self.plot: Any = None
        self._sink: Any = None
        self._shape: tuple[int, int] | None = None
        self._layer_transform: tuple[Any, Any] = ((1.0, 1.0), (0.0, 0.0))
        self._last_draw = 0.0
        self._last_frame: Any = None

        self.kind = QComboBox()
        self.kind.addItems(["layer (stack)", "simulated (sim:lissajous)",
                            "file, folder or video", "camera (GenTL .cti)",
                            "Basler camera (pylon)"])
        self.layer_combo = LayerCombo(napari_viewer)
        self.spec = QLineEdit()
        self.spec.setPlaceholderText("path, or camera:PATH.cti")
        self.browse = QPushButton("...")
        self.browse.clicked.connect(self._ask_source)
        self.serial = QLineEdit()
        self.serial.setPlaceholderText("empty: the first camera")
        self.features = QLineEdit()
        self.features.setPlaceholderText("ExposureTime=500&Gain=3&PixelFormat=Mono12")
        self.features.setToolTip("GenICam features set before grabbing, NAME=VALUE joined by "
                                 "&: ExposureTime (us), Gain (dB), AcquisitionFrameRate (1/s), "
                                 "Width, Height, OffsetX, OffsetY, PixelFormat (Mono8..Mono16)")
        self.kind.currentIndexChanged.connect(self._enable_fields)
        self.frames = QSpinBox()
        self.frames.setRange(0, 10_000_000)
        self.frames.setValue(60)
        self.frames.setToolTip("frames to track (0: all the source has; simulated: its length)")
        self.reread = QSpinBox()
        self.reread.setRange(0, 100_000)
        self.reread.setValue(25)
        self.out = QLineEdit()
        self.out.setPlaceholderText("poses.csv or poses.jsonl (optional)")
        self.out_browse = QPushButton("...")
        self.out_browse.clicked.connect(self._ask_out)
        self.serve = QCheckBox("serve live")
        self.serve_at = QLineEdit("tcp://127.0.0.1:5555")
        self.serve_at.setToolTip("tcp://HOST:PORT (JSON lines) or zmq+tcp://HOST:PORT; "
                                 "127.0.0.1 serves this machine only")
        self.show_frames = QCheckBox("show the frames")
        self.show_frames.setChecked(True)
        self.start_button = QPushButton("Start")
        self.stop_button = QPushButton("Stop")
        self.stop_button.setEnabled(False)
        self.save_button = QPushButton("Save poses...")
        self.start_button.clicked.connect(self.start)
        self.stop_button.clicked.connect(self.stop)
        self.save_button.clicked.connect(self._ask_save)
        self.status = StatusLabel()

        spec_row = QHBoxLayout()
        spec_row.addWidget(self.spec)
        spec_row.addWidget(self.browse)
        out_row = QHBoxLayout()
        out_row.addWidget(self.out)
        out_row.addWidget(self.out_browse)
        serve_row = QHBoxLayout()
        serve_row.addWidget(self.serve)
        serve_row.addWidget(self.serve_at)
        buttons = QHBoxLayout()
        for b in (self.start_button, self.stop_button, self.save_button):
            buttons.addWidget(b)
        form = QFormLayout()
        form.addRow("source", self.kind)
        form.addRow("layer", self.layer_combo)
        form.addRow("file / camera", spec_row)
        form.addRow("pylon serial", self.serial)
        form.addRow("pylon features", self.features)
        form.addRow("frames", self.frames)
        form.addRow("re-read code every", self.reread)
        form.addRow("pose file", out_row)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(serve_row)
        layout.addWidget(self.show_frames)
        layout.addLayout(buttons)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._enable_fields()

    # ------------------------------------------------------------------ public
    def set_source(self, kind: str, spec: str = "", *, serial: str = "",
                   features: str = "") -> None:
        """Choose the source: one of :data:`SOURCES`, with a path or ``camera:`` spec, or
        for "pylon" a camera's serial and its features (``ExposureTime=500&Gain=3``)."""
        if kind not in SOURCES:
            raise ValueError(f"kind must be one of {SOURCES}, got {kind!r}")
        self.kind.setCurrentIndex(SOURCES.index(kind))
        self.spec.setText(spec)
        self.serial.setText(serial)
        self.features.setText(features)

    @property
    def running(self) -> bool:
        """A run is in progress."""
        return self.worker is not None and self.worker.is_running

    def start(self) -> Any:
        """Start tracking in a worker thread; returns the worker (None, with the reason shown,
        when the source, the pose file or the address is refused)."""
        if self.running:
            self.status.error("already tracking: stop first")
            return None
        try:
            source, total, transform = self._open_source()
            publishers = self._open_server()
            self._sink = self._open_sink()
        except (ValueError, OSError, ImportError, TypeError, FileExistsError) as exc:
            self._close_outputs()
            self.status.error(str(exc))
            return None
        self.records, self.summary, self._shape = [], None, None
        self._layer_transform = transform
        self._last_frame = None
        if TRACKS_LAYER in self.viewer.layers:
            self.viewer.layers.remove(TRACKS_LAYER)
        from napari.qt.threading import thread_worker
        base = self.session.setup
        reread = int(self.reread.value())
        sinks = [self._sink] if self._sink is not None else []
        limit = total

        @thread_worker
        def work() -> Any:
            return (yield from _track(source, base, reread, sinks, publishers, limit))

        worker = work()
        worker.yielded.connect(self._on_frame)
        worker.returned.connect(self._on_done)
        worker.errored.connect(lambda exc: self.status.error(f"tracking stopped: {exc}"))
        worker.finished.connect(self._on_finished)
        self.worker = worker
        self.start_button.setEnabled(False)
        self.stop_button.setEnabled(True)
        self._ensure_plot()
        where = f"; serving on {self._served_at()}" if self.server is not None else ""
        self.status.ok(f"tracking...{where}")
        worker.start()
        return worker

    def stop(self) -> None:
        """Ask the worker to stop after its current frame (the outputs are then closed)."""
        if self.worker is not None:
            self.worker.quit()

    def save(self, path: str | Path) -> Path:
        """Write the records of the last run to ``path`` (.csv, or .jsonl for JSON lines)."""
        from holopose.track.sinks import CsvSink, JsonLinesSink
        p = Path(path)
        sink = JsonLinesSink(p) if p.suffix.lower() in (".jsonl", ".ndjson") else CsvSink(p)
        with sink:
            for r in self.records:
                sink.write(r)
        self.status.ok(f"saved {len(self.records)} poses to {p}")
        return p

    # ------------------------------------------------------------------ outputs
    def _open_source(self) -> tuple[Any, int | None, tuple[Any, Any]]:
        from holopose.track.sources import ArraySource, open_source
        kind = SOURCES[self.kind.currentIndex()]
        n = int(self.frames.value()) or None
        transform: tuple[Any, Any] = ((1.0, 1.0), (0.0, 0.0))
        if kind == "layer":
            layer = self.layer_combo.layer()
            if layer is None:
                raise ValueError("no image layer to track: open a stack, or choose another "
                                 "source")
            data = np.asarray(layer.data)
            source = ArraySource(data[None] if data.ndim == 2 else data)
            transform = (tuple(float(s) for s in layer.scale[-2:]),
                         tuple(float(t) for t in layer.translate[-2:]))
            return source, n, transform
        if kind == "simulated":
            frames = n or 200
            return open_source(f"sim:lissajous?frames={frames}", setup=self.session.setup), \
                frames, transform
        if kind == "pylon":
            return open_source(pylon_spec(self.serial.text(), self.features.text())), n, \
                transform
        spec = self.spec.text().strip()
        if not spec:
            raise ValueError(f"give a {'camera:PATH.cti spec' if kind == 'camera' else 'path'}"
                             f" for the {kind} source")
        if kind == "camera" and not spec.startswith("camera:"):
            spec = f"camera:{spec}"
        return open_source(spec), n, transform

    def _open_server(self) -> list[Any]:
        self.server = None
        if not self.serve.isChecked():
            return []
        kind, host, port = parse_serve(self.serve_at.text())
        from holopose.track.stream import PoseServer, ZmqPublisher
        if kind == "zmq":
            self.server = ZmqPublisher(f"tcp://{host}:{port}")
        else:
            self.server = PoseServer(host=host, port=port).start()
        return [self.server]

    def _served_at(self) -> str:
        from holopose.track.stream import PoseServer
        if isinstance(self.server, PoseServer):
            host, port = self.server.address
            return f"tcp://{host}:{port}"
        return self.serve_at.text()

    def _open_sink(self) -> Any:
        text = self.out.text().strip()
        if not text:
            return None
        from holopose.track.sinks import CsvSink, JsonLinesSink
        p = Path(text)
        if p.exists():
            raise FileExistsError(f"{p} exists: choose another pose file, or remove it")
        return JsonLinesSink(p) if p.suffix.lower() in (".jsonl", ".ndjson") else CsvSink(p)

    def _close_outputs(self) -> None:
        if self._sink is not None:
            self._sink.close()
            self._sink = None
        if self.server is not None:
            self.server.close()
            self.server = None

    # ------------------------------------------------------------------ the window's side
    def _ensure_plot(self) -> None:
        if self.plot is None:
            from holopose.napari_plugin.plot import PosePlot
            self.plot = PosePlot()
            self.viewer.window.add_dock_widget(self.plot, name="holopose: pose against time",
                                               area="bottom")

    def _on_frame(self, item: tuple[dict[str, Any], Any, tuple[int, int], float]) -> None:
        record, image, shape, pixel_um = item
        self.records.append(record)
        self._shape, self._pixel_um = shape, pixel_um
        self._last_frame = image
        now = time.perf_counter()
        if now - self._last_draw >= 1.0 / REDRAW_HZ:
            self._redraw()
            self._last_draw = now

    def _redraw(self) -> None:
        if not self.records or self._shape is None:
            return
        data, features = trajectory_points(self.records, self._shape, self._pixel_um)
        (sy, sx), (ty, tx) = self._layer_transform
        kind = SOURCES[self.kind.currentIndex()]
        if len(data):
            kw = {"scale": (1.0, sy, sx), "translate": (0.0, ty, tx)}
            if TRACKS_LAYER in self.viewer.layers:
                layer = self.viewer.layers[TRACKS_LAYER]
                layer.color_by = "track_id"          # new data resets the features first
                layer.data = data
                layer.features = features
                layer.color_by = "z_um"
            else:
                self.viewer.add_tracks(data, features=features, name=TRACKS_LAYER,
                                       color_by="z_um", tail_length=10_000, tail_width=3,
                                       metadata={"holopose": {"kind": "trajectory"}}, **kw)
        if self.show_frames.isChecked() and kind != "layer" and self._last_frame is not None:
            if LIVE_LAYER in self.viewer.layers:
                self.viewer.layers[LIVE_LAYER].data = self._last_frame
            else:
                lo, hi = np.percentile(self._last_frame, [0.5, 99.5])
                live = self.viewer.add_image(self._last_frame, name=LIVE_LAYER, colormap="gray",
                                             contrast_limits=(float(lo), float(max(hi, lo + 1))),
                                             metadata={"holopose": {"kind": "live"}})
                self.viewer.layers.move(self.viewer.layers.index(live), 0)   # under the track
                self.viewer.reset_view()
        if len(data):
            # The time slider follows the last frame, so the whole trajectory is drawn.
            axis = self.viewer.dims.ndim - 3
            if axis >= 0:
                self.viewer.dims.set_current_step(axis, int(data[-1, 1]))
        if self.plot is not None:
            self.plot.update_records(self.records)
        last = self.records[-1]
        rate = 1e3 / last["time_ms"] if last["time_ms"] and math.isfinite(last["time_ms"]) \
            else math.nan
        self.status.ok(f"frame {last['frame']}: {last['mode']}, {rate:.0f} frames/s "
                       f"(tracker)" + (f"; {last['note']}" if last["note"] else ""))

    def _on_done(self, summary: dict[str, Any]) -> None:
        self.summary = summary

    def _on_finished(self) -> None:
        self._redraw()
        stats = self.server.stats() if self.server is not None else None
        self._close_outputs()
        self.start_button.setEnabled(True)
        self.stop_button.setEnabled(False)
        s = self.summary
        if s is not None:
            modes = ", ".join(f"{k} {v}" for k, v in s["counts"].items() if v)
            text = f"done: {s['frames']} frames ({modes})"
        else:
            text = f"stopped after {len(self.records)} frames"
        if stats:
            text += f"; {len(stats)} stream client(s)"
        if self.out.text().strip():
            text += f"; poses in {self.out.text().strip()}"
        self.status.ok(text)

    def _enable_fields(self) -> None:
        pylon = SOURCES[self.kind.currentIndex()] == "pylon"
        for field in (self.serial, self.features):
            field.setEnabled(pylon)

    def _ask_source(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Source: a stack, video or .cti file")
        if path:
            self.spec.setText(path)

    def _ask_out(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Pose file", "poses.csv",
                                              "Pose files (*.csv *.jsonl)")
        if path:
            self.out.setText(path)

    def _ask_save(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Save poses", "poses.csv",
                                              "Pose files (*.csv *.jsonl)")
        if path:
            self.save(path)


def _track(source: Any, base: Any, reread_every: int, sinks: list[Any], publishers: list[Any],
           limit: int | None) -> Any:
    """The worker's loop (as :func:`holopose.track.run_tracking`, one frame at a time): yields
    (record, image, shape, pixel_um) a frame and returns the run's summary."""
    from holopose.track.records import blank_record
    from holopose.track.tracker import Tracker
    tracker = None
    shape: tuple[int, int] = (0, 0)
    count, t0 = 0, time.perf_counter()
    times: list[float] = []
    for frame in source:
        if limit is not None and count >= limit:
            break
        if tracker is None and frame.image is not None:
            shape = tuple(int(s) for s in frame.image.shape)
            setup = base if tuple(base.shape) == shape else base.replace(shape=shape)
            tracker = Tracker(setup, reread_every=reread_every)
        if frame.image is None or tracker is None:
            record = blank_record(frame.index, frame.t_s, "error", frame.error)
            if tracker is not None:
                tracker.note_error()
        else:
            try:
                pose = tracker.update(frame.image, index=frame.index, t_s=frame.t_s)
                record = pose.to_record()
                times.append(pose.time_ms)
            except (ValueError, TypeError) as exc:
                record = blank_record(frame.index, frame.t_s, "error", str(exc))
                tracker.note_error()
        for sink in sinks:
            sink.write(record)
        for pub in publishers:
            pub.publish(record)
        count += 1
        yield (record, frame.image, shape,
               tracker.setup.pixel_um if tracker is not None else math.nan)
    wall = time.perf_counter() - t0
    return {"frames": count, "counts": dict(tracker.counts) if tracker is not None else {},
            "time_ms_median": float(np.median(times)) if times else math.nan,
            "wall_fps": count / wall if wall > 0 else math.nan}
