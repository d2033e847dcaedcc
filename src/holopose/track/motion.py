"""`MotionModel`: a Kalman filter on (X, Y, Z, alpha) for the tracker, constant velocity (the
default) or constant acceleration.

Each axis has the state (position, velocity) per frame, driven by white acceleration (the
process noise), or with ``order=2`` (position, velocity, acceleration) driven by white jerk,
and is observed directly (position only) with the measurement's own 1-sigma.

Which one: the tracker's measurements are precise (nm), so either filter follows them almost
exactly and predicts by extrapolation, two points (constant velocity) or three (constant
acceleration). Under a steady acceleration a the first lags by a a frame, the second not at
all; but a stop, a reversal's onset or a trapezoid's corner (a jump of the acceleration) puts
the second off by about the speed change on two frames running, 1.5 times it on the second.
The stress benchmark (``benchmarks/track_stress.py``) tracks more frames with the constant
velocity model at hexapod-like accelerations (up to 0.3 periods a frame^2, well inside the
one-period gate), so it is the default. The axes are independent (a hexapod's axes are, to first order). Time is counted in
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
    frame and per frame^2 (acceleration zero for the constant-velocity model); ``ahead`` is the number of frames predicted across.
    """

    frame: int
    mean: np.ndarray
    sigma: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ahead: int


class MotionModel:
    """Kalman filter on (X, Y, Z, alpha), frames as the time unit.

    Args:
        order: 1, constant velocity (the default), or 2, constant acceleration.
        process_sigma: the process noise on each axis: 1-sigma of the white acceleration
            (order 1: um/frame^2 for X, Y, Z, rad/frame^2 for alpha) or jerk (order 2:
            um/frame^3, rad/frame^3). Larger follows changes of speed sooner; smaller
            averages the measurement noise more.
        init_velocity_sigma: 1-sigma of the unknown velocity after a first measurement, per
            axis (um/frame, rad/frame).
        init_acceleration_sigma: 1-sigma of the unknown acceleration after a first
            measurement, per axis (um/frame^2, rad/frame^2; order 2 only).
        max_gap: the longest gap (frames) predicted across (frames dropped while the tracker
            was busy with an absolute measurement: 10-20 at 100 frames/s); beyond it the model
            starts again from the next measurement. The prediction's error grows with the gap;
            the tracker's innovation gate and period check catch one too far off.

    Usage: :meth:`update` with each accepted measurement (the first one starts the filter),
    :meth:`predict` before measuring the next frame, :meth:`reset` when the stream's history
    is lost.
    """

    def __init__(self, *, order: int = 1,
                 process_sigma: tuple[float, float, float, float] = (1.8, 1.8, 2.0, 5e-3),
                 init_velocity_sigma: tuple[float, float, float, float] = (30.0, 30.0, 20.0,
                                                                           0.1),
                 init_acceleration_sigma: tuple[float, float, float, float] = (3.0, 3.0, 5.0,
                                                                               0.01),
                 max_gap: int = 30):
        if order not in (1, 2):
            raise ValueError(f"order must be 1 (constant velocity) or 2 (constant "
                             f"acceleration), got {order!r}")
        self.order = order
        self.dim = order + 1
        self.process_sigma = np.asarray(process_sigma, dtype=np.float64)
        self.init_velocity_sigma = np.asarray(init_velocity_sigma, dtype=np.float64)
        self.init_acceleration_sigma = np.asarray(init_acceleration_sigma, dtype=np.float64)
        for name, v in (("process_sigma", self.process_sigma),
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
        self.x = np.zeros((4, self.dim))        # per axis: position, velocity (acceleration)
        self.P = np.zeros((4, self.dim, self.dim))      # per axis covariance

    @property
    def started(self) -> bool:
        """The filter holds a measurement."""
        return self.frame is not None

    def _transition(self, dt: float) -> np.ndarray:
        if self.order == 1:
            return np.array([[1.0, dt], [0.0, 1.0]])
        return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])

    def _process(self, dt: float) -> np.ndarray:
        """Process noise over dt frames, per axis (4, dim, dim): white acceleration (order 1)
        or white jerk (order 2), continuous-time integrals."""
        if self.order == 1:
            q = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        else:
            q = np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                          [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                          [dt ** 3 / 6, dt ** 2 / 2, dt]])
        return (self.process_sigma ** 2)[:, None, None] * q[None]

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
        acc = x[:, 2].copy() if self.order == 2 else np.zeros(4)
        return Prediction(int(frame), x[:, 0].copy(), np.sqrt(p[:, 0, 0]), x[:, 1].copy(),
                          acc, ahead)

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
            self.x = np.zeros((4, self.dim))
            self.x[:, 0] = z
            self.P = np.zeros((4, self.dim, self.dim))
            self.P[:, 0, 0] = r
            self.P[:, 1, 1] = self.init_velocity_sigma ** 2
            if self.order == 2:
                self.P[:, 2, 2] = self.init_acceleration_sigma ** 2
            return np.zeros(4)
        x, p, _ = self._propagate(frame)
        nu = z - x[:, 0]
        nu[3] = math.remainder(nu[3], 2 * math.pi)
        s = p[:, 0, 0] + r                                   # innovation variance (4,)
        k = p[:, :, 0] / s[:, None]                           # gain (4, dim)
        self.x = x + k * nu[:, None]
        self.P = p - k[:, :, None] * p[:, 0, None, :]
        self.P = 0.5 * (self.P + np.swapaxes(self.P, 1, 2))
        self.frame = int(frame)
        self.updates += 1
        return nu
