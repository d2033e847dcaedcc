"""Pose layer: one frame -> the full pose (X, Y, Z, alpha) with quality flags and timings."""
from holopose.pose.measure import MeasuredPose, measure_pose
from holopose.pose.spectral import AbsoluteMeter, AbsoluteResult

__all__ = ["MeasuredPose", "measure_pose", "AbsoluteMeter", "AbsoluteResult"]
