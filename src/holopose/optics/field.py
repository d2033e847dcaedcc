"""The complex field container returned by demodulation and propagation."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["Field"]


@dataclass(frozen=True)
class Field:
    """A sampled complex optical field in object space.

    Attributes:
        values: complex tensor (H, W) or (B, H, W); rows are y, columns x.
        pixel_um: sampling pitch of ``values``, um (changes when the spectrum is cropped).
        carrier_cpp: the hologram carrier (fx, fy) it was demodulated with, cycles/pixel of the
            hologram, or None.
    """

    values: torch.Tensor
    pixel_um: float
    carrier_cpp: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.values, torch.Tensor) or not self.values.is_complex():
            raise TypeError("Field.values must be a complex torch tensor")
        if not (float(self.pixel_um) > 0 and np.isfinite(self.pixel_um)):
            raise ValueError(f"Field.pixel_um must be a finite number > 0, got {self.pixel_um!r}")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.values.shape)

    @property
    def amplitude(self) -> torch.Tensor:
        """|u|, same shape as values."""
        return self.values.abs()

    @property
    def intensity(self) -> torch.Tensor:
        """|u|^2."""
        return self.values.real ** 2 + self.values.imag ** 2

    @property
    def phase(self) -> torch.Tensor:
        """Wrapped phase in (-pi, pi], rad."""
        return self.values.angle()

    def with_values(self, values: torch.Tensor, pixel_um: float | None = None) -> "Field":
        return Field(values, self.pixel_um if pixel_um is None else pixel_um, self.carrier_cpp)

    def numpy(self) -> np.ndarray:
        """The values as a numpy complex array."""
        return self.values.detach().cpu().numpy()

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self.numpy()
        return out.astype(dtype) if dtype is not None else out
