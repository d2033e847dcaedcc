"""The pose of the pattern in the camera frame (DESIGN.md section 2)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Pose", "camera_to_pattern", "pattern_to_camera", "surface_metric_root",
           "camera_matrix"]


@dataclass(frozen=True)
class Pose:
    """Pose of the megarena pattern seen by the camera.

    Attributes:
        x_um, y_um: pattern-frame coordinates of the image centre pixel (W/2, H/2), um. The
            pattern origin is the centre of dot site (0, 0); site (i, j) is at (i P, j P).
        z_um: the refocus distance Z, um: propagating the camera-plane field by +Z brings the
            pattern into focus (the simulator defocuses the in-focus field by -Z).
        alpha_rad: in-plane angle from the image +x axis to the pattern +x axis, positive
            towards image +y (clockwise on a y-down display), rad.
        beta_rad: tilt of the target surface: the height grows as tan(beta) along image +x, rad.
        gamma_rad: tilt: the height grows as tan(gamma) along image +y, rad.
        piston_um: height of the target surface at the image centre, um (phase 4 pi h / lambda
            in reflection; shifts the phase only).
    """

    x_um: float = 0.0
    y_um: float = 0.0
    z_um: float = 0.0
    alpha_rad: float = 0.0
    beta_rad: float = 0.0
    gamma_rad: float = 0.0
    piston_um: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                                 np.integer)):
                raise ValueError(f"Pose.{f.name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"Pose.{f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if abs(self.beta_rad) >= 0.5 or abs(self.gamma_rad) >= 0.5:
            raise ValueError("Pose.beta_rad and Pose.gamma_rad are small tilts: |tilt| < 0.5 "
                             f"rad, got beta={self.beta_rad}, gamma={self.gamma_rad}")

    def replace(self, **changes: Any) -> "Pose":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Pose":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown Pose field(s) {unknown}; expected some of {sorted(known)}")
        return cls(**data)

    def to_vernier(self) -> tuple[float, float, float]:
        """(x, y, alpha) in the Vernier library's convention: its x, y are minus ours."""
        return (-self.x_um, -self.y_um, self.alpha_rad)

    @classmethod
    def from_vernier(cls, x: float, y: float, alpha: float, **rest: float) -> "Pose":
        """Inverse of :meth:`to_vernier`."""
        return cls(x_um=-x, y_um=-y, alpha_rad=alpha, **rest)


def surface_metric_root(beta_rad: float, gamma_rad: float) -> np.ndarray:
    """M (2, 2): the camera displacement d (um, from the centre pixel) sees the point M d of the
    tilted target's surface, in-plane, in the camera-aligned frame of that surface.

    The surface z = x tan(beta) + y tan(gamma) seen orthographically: d spans the in-plane
    length |d|^2 + (t . d)^2, t = (tan beta, tan gamma); M is the symmetric root of I + t t^T,
    I + (sqrt(1 + |t|^2) - 1) t t^T / |t|^2 (the in-plane frame turned least from the camera's;
    alpha is measured in it). The identity for an untilted target.
    """
    t = np.array([math.tan(beta_rad), math.tan(gamma_rad)])
    n2 = float(t @ t)
    k = (math.sqrt(1 + n2) - 1) / n2 if n2 > 0 else 0.0
    return np.eye(2) + k * np.outer(t, t)


def camera_matrix(pose: Pose) -> np.ndarray:
    """A (2, 2): camera offset = A (pattern point - (X, Y)), A = M^-1 Rot(alpha) (M:
    :func:`surface_metric_root`). Its transpose maps camera frequencies to pattern ones."""
    ca, sa = math.cos(pose.alpha_rad), math.sin(pose.alpha_rad)
    rot = np.array([[ca, -sa], [sa, ca]])
    if not (pose.beta_rad or pose.gamma_rad):
        return rot
    return np.linalg.solve(surface_metric_root(pose.beta_rad, pose.gamma_rad), rot)


def pattern_to_camera(pose: Pose, xp_um: np.ndarray, yp_um: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Pattern-frame points -> camera-frame offsets from the centre pixel (um).

    camera = M^-1 Rot(alpha) (pattern - (X, Y)) (:func:`camera_matrix`; M = I untilted).
    """
    a = camera_matrix(pose)
    dx, dy = np.asarray(xp_um) - pose.x_um, np.asarray(yp_um) - pose.y_um
    return a[0, 0] * dx + a[0, 1] * dy, a[1, 0] * dx + a[1, 1] * dy


def camera_to_pattern(pose: Pose, xc_um: np.ndarray, yc_um: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame offsets from the centre pixel (um) -> pattern-frame points (um)."""
    b = np.linalg.inv(camera_matrix(pose))
    xc, yc = np.asarray(xc_um), np.asarray(yc_um)
    return b[0, 0] * xc + b[0, 1] * yc + pose.x_um, b[1, 0] * xc + b[1, 1] * yc + pose.y_um
