"""`MotionModel`: a constant-acceleration Kalman filter on (X, Y, Z, alpha) for the tracker.

Each axis has the state (position, velocity, acceleration) per frame, driven by white jerk
(the process noise), and is observed directly (position only) with the measurement's own
1-sigma. The axes are independent (a hexapod's axes are, to first order). Time is counted in
frames (the frame index), so velocities are per frame and accelerations per frame^2; a gap of
several frames (a dropped or lost frame) is predicted across with its real length.

The tracker predicts each frame's pose with :meth:`MotionModel.predict`, measures the fine
phases around that prediction, and gates on the innovation (measured minus predicted): a fast
but steady motion predicts well and is tracked; a change of speed gives a large innovation and
a fresh absolute measurement (:class:`holopose.track.Tracker`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MotionModel", "Prediction", "AXES"]

#: The axes of the model, in order, with the unit of their positions.
AXES = ("x_um", "y_um", "z_um", "alpha_rad")


@dataclass(frozen=True)
class Prediction:
    """A predicted pose and its 1-sigma (units of :data:`AXES`: um, um, um, rad).

    ``velocity`` and ``acceleration`` are the filter's estimates at the predicted frame, per
    frame and per frame^2; ``ahead`` is the number of frames predicted across.
    """

    frame: int
    mean: np.ndarray
    sigma: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ahead: int


class MotionModel:
    """Constant-acceleration Kalman filter on (X, Y, Z, alpha), frames as the time unit.

    Args:
        jerk_sigma: the process noise, 1-sigma of the jerk (change of acceleration per frame)
            on each axis: um/frame^3 for X, Y, Z, rad/frame^3 for alpha. Larger follows changes
            of speed sooner; smaller averages the measurement noise more.
        init_velocity_sigma: 1-sigma of the unknown velocity after a first measurement, per
            axis (um/frame, rad/frame).
        init_acceleration_sigma: 1-sigma of the unknown acceleration after a first
            measurement, per axis (um/frame^2, rad/frame^2).
        max_gap: the longest gap (frames) predicted across; beyond it the model starts again
            from the next measurement (:meth:`reset`).

    Usage: :meth:`update` with each accepted measurement (the first one starts the filter),
    :meth:`predict` before measuring the next frame, :meth:`reset` when the stream's history
    is lost.
    """

    def __init__(self, *, jerk_sigma: tuple[float, float, float, float] = (0.9, 0.9, 2.0, 2e-3),
                 init_velocity_sigma: tuple[float, float, float, float] = (30.0, 30.0, 20.0,
                                                                           0.1),
                 init_acceleration_sigma: tuple[float, float, float, float] = (3.0, 3.0, 5.0,
                                                                               0.01),
                 max_gap: int = 5):
        self.jerk_sigma = np.asarray(jerk_sigma, dtype=np.float64)
        self.init_velocity_sigma = np.asarray(init_velocity_sigma, dtype=np.float64)
        self.init_acceleration_sigma = np.asarray(init_acceleration_sigma, dtype=np.float64)
        for name, v in (("jerk_sigma", self.jerk_sigma),
                        ("init_velocity_sigma", self.init_velocity_sigma),
                        ("init_acceleration_sigma", self.init_acceleration_sigma)):
            if v.shape != (4,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{name} must be 4 finite numbers > 0 (X, Y, Z, alpha), got "
                                 f"{v.tolist()}")
        if isinstance(max_gap, bool) or not isinstance(max_gap, int) or max_gap < 1:
            raise ValueError(f"max_gap must be an integer >= 1, got {max_gap!r}")
        self.max_gap = max_gap
        self.reset()

    def reset(self) -> None:
        """Forget the motion: the next :meth:`update` starts the filter again."""
        self.frame: int | None = None
        self.updates = 0
        self.x = np.zeros((4, 3))               # per axis: position, velocity, acceleration
        self.P = np.zeros((4, 3, 3))            # per axis covariance

    @property
    def started(self) -> bool:
        """The filter holds a measurement."""
        return self.frame is not None

    @staticmethod
    def _transition(dt: float) -> np.ndarray:
        return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])

    def _process(self, dt: float) -> np.ndarray:
        """Process noise of white jerk over dt frames, per axis (4, 3, 3)."""
        q = np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                      [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                      [dt ** 3 / 6, dt ** 2 / 2, dt]])
        return (self.jerk_sigma ** 2)[:, None, None] * q[None]

    def _propagate(self, frame: int) -> tuple[np.ndarray, np.ndarray, int]:
        ahead = int(frame) - int(self.frame)
        if ahead < 0:
            raise ValueError(f"frame {frame} comes before the model's frame {self.frame}")
        f = self._transition(float(ahead))
        x = self.x @ f.T
        p = f[None] @ self.P @ f.T[None] + (self._process(float(ahead)) if ahead else 0.0)
        return x, p, ahead

    def can_predict(self, frame: int) -> bool:
        """A prediction for ``frame`` is meaningful: the filter has a velocity (two
        measurements) and the gap is at most ``max_gap`` frames."""
        return (self.started and self.updates >= 2
                and 0 < int(frame) - int(self.frame) <= self.max_gap)

    def predict(self, frame: int) -> Prediction:
        """The pose expected at ``frame`` and its 1-sigma (the filter is not changed).

        Raises:
            RuntimeError: before the first :meth:`update`.
            ValueError: a frame before the last update.
        """
        if not self.started:
            raise RuntimeError("the motion model has no measurement yet; call update() first")
        x, p, ahead = self._propagate(frame)
        return Prediction(int(frame), x[:, 0].copy(), np.sqrt(p[:, 0, 0]), x[:, 1].copy(),
                          x[:, 2].copy(), ahead)

    def update(self, frame: int, measurement: np.ndarray | tuple[float, ...],
               sigma: np.ndarray | tuple[float, ...]) -> np.ndarray:
        """Add a measured pose (units of :data:`AXES`) with its 1-sigma; returns the innovation
        (measured minus predicted, 4 values; zeros when the filter starts here).

        A gap longer than ``max_gap`` frames restarts the filter at this measurement. alpha is
        unwrapped against the prediction (innovations within +-pi).
        """
        z = np.asarray(measurement, dtype=np.float64).reshape(4)
        r = np.asarray(sigma, dtype=np.float64).reshape(4)
        r = np.where(np.isfinite(r) & (r > 0), r, 1e-3) ** 2
        if not np.all(np.isfinite(z)):
            raise ValueError(f"measurement must be 4 finite numbers, got {z.tolist()}")
        if not self.started or int(frame) - int(self.frame) > self.max_gap \
                or int(frame) < int(self.frame):
            self.frame = int(frame)
            self.updates = 1
            self.x = np.zeros((4, 3))
            self.x[:, 0] = z
            self.P = np.zeros((4, 3, 3))
            self.P[:, 0, 0] = r
            self.P[:, 1, 1] = self.init_velocity_sigma ** 2
            self.P[:, 2, 2] = self.init_acceleration_sigma ** 2
            return np.zeros(4)
        x, p, _ = self._propagate(frame)
        nu = z - x[:, 0]
        nu[3] = math.remainder(nu[3], 2 * math.pi)
        s = p[:, 0, 0] + r                                   # innovation variance (4,)
        k = p[:, :, 0] / s[:, None]                           # gain (4, 3)
        self.x = x + k * nu[:, None]
        self.P = p - k[:, :, None] * p[:, 0, None, :]
        self.P = 0.5 * (self.P + np.swapaxes(self.P, 1, 2))
        self.frame = int(frame)
        self.updates += 1
        return nu
