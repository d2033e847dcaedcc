"""holopose: 3D pose of a micro-encoded pseudo-periodic pattern from off-axis digital holograms.

Public entry points: :class:`SetUp`, :class:`Pose`, :class:`Field`, :func:`demodulate`,
:func:`propagate`, :func:`reconstruct`, :func:`simulate_hologram`, :func:`simulate_batch`, :func:`estimate_z`,
:func:`decode_pattern`, :func:`load_xy_model`, :func:`measure_pose`, :class:`Tracker`,
:func:`calibrate_setup`.
"""
from holopose.optics import (CameraModel, Field, NoCarrierError, PatternSpec, SetUp, demodulate,
                             detect_carrier, propagate, reconstruct)
from holopose.pattern import PatternPose, Pose, decode_pattern

__version__ = "0.1.0"

__all__ = ["SetUp", "CameraModel", "PatternSpec", "Pose", "Field", "NoCarrierError",
           "demodulate", "detect_carrier", "propagate", "reconstruct", "simulate_hologram",
           "simulate_batch", "estimate_z", "load_model", "autofocus", "decode_pattern",
           "load_xy_model", "measure_pose", "Tracker", "PatternPose", "calibrate_setup",
           "__version__"]


def __getattr__(name: str):  # lazy: keep `import holopose` light
    if name in ("simulate_hologram", "simulate_batch"):
        from holopose import simulate
        return getattr(simulate, name)
    if name in ("estimate_z", "autofocus"):
        from holopose import focus
        return getattr(focus, name)
    if name == "load_model":
        from holopose.models import load_model
        return load_model
    if name == "measure_pose":
        from holopose.pose import measure_pose
        return measure_pose
    if name == "calibrate_setup":
        from holopose.pose.calibrate import calibrate_setup
        return calibrate_setup
    if name == "Tracker":
        from holopose.track import Tracker
        return Tracker
    if name == "load_xy_model":
        from holopose.models.xynet import load_xy_model
        return load_xy_model
    raise AttributeError(f"module 'holopose' has no attribute {name!r}")
