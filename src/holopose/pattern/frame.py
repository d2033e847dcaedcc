"""The pose of the pattern in the camera frame (DESIGN.md section 2)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Pose", "camera_to_pattern", "pattern_to_camera"]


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


def pattern_to_camera(pose: Pose, xp_um: np.ndarray, yp_um: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Pattern-frame points -> camera-frame offsets from the centre pixel (um).

    camera = Rot(alpha) (pattern - (X, Y)).
    """
    ca, sa = math.cos(pose.alpha_rad), math.sin(pose.alpha_rad)
    dx, dy = np.asarray(xp_um) - pose.x_um, np.asarray(yp_um) - pose.y_um
    return ca * dx - sa * dy, sa * dx + ca * dy


def camera_to_pattern(pose: Pose, xc_um: np.ndarray, yc_um: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame offsets from the centre pixel (um) -> pattern-frame points (um)."""
    ca, sa = math.cos(pose.alpha_rad), math.sin(pose.alpha_rad)
    xc, yc = np.asarray(xc_um), np.asarray(yc_um)
    return ca * xc + sa * yc + pose.x_um, -sa * xc + ca * yc + pose.y_um
