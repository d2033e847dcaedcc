"""Streams: frame sources, the tracker, pose sinks and the live stream (DESIGN.md section 4).

- sources: :class:`TiffStackSource`, :class:`FolderSource`, :class:`VideoSource`,
  :class:`ArraySource`, :class:`SimulatedSource`, :class:`CameraSource`,
  :class:`PylonSource` and :func:`open_source`;
- :class:`Tracker` (one pose per frame) and :func:`run_tracking` (a whole stream);
- sinks: :class:`CsvSink`, :class:`JsonLinesSink`, :func:`read_poses`, :func:`write_truth`,
  :func:`read_truth`; live: :class:`PoseServer` (JSON lines over TCP), :class:`ZmqPublisher`,
  :func:`iter_stream`.
"""
from holopose.track.records import FORMAT, POSE_COLUMNS, POSE_UNITS, TRUTH_COLUMNS
from holopose.track.run import run_tracking
from holopose.track.sinks import (CsvSink, JsonLinesSink, read_poses, read_truth,
                                  write_truth)
from holopose.track.sources import (ArraySource, CameraSource, FolderSource, Frame,
                                    FrameSource, PylonSource, SimulatedSource, TiffStackSource,
                                    VideoSource, open_source)
from holopose.track.stream import PoseServer, ZmqPublisher, iter_stream
from holopose.track.tracker import TrackedPose, Tracker

__all__ = ["Tracker", "TrackedPose", "run_tracking", "Frame", "FrameSource",
           "TiffStackSource", "FolderSource", "VideoSource", "ArraySource", "SimulatedSource",
           "CameraSource", "PylonSource", "open_source", "CsvSink", "JsonLinesSink", "read_poses",
           "read_truth", "write_truth", "PoseServer", "ZmqPublisher", "iter_stream",
           "POSE_COLUMNS", "POSE_UNITS", "TRUTH_COLUMNS", "FORMAT"]
