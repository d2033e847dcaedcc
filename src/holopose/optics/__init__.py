"""Physics layer: the set-up, angular-spectrum propagation, off-axis demodulation, phase tools."""
from __future__ import annotations

from typing import Any

import torch

from holopose.optics.field import Field
from holopose.optics.offaxis import (CarrierPeak, NoCarrierError, demodulate, detect_carrier,
                                     sideband_filter)
from holopose.optics.phase import fit_phase_plane, remove_ramp, remove_tilt, unwrap_phase
from holopose.optics.propagate import angular_spectrum, frequency_grid, transfer_function
from holopose.optics.setup import CameraModel, PatternSpec, SetUp

__all__ = ["SetUp", "CameraModel", "PatternSpec", "Field", "CarrierPeak", "NoCarrierError",
           "demodulate", "detect_carrier", "sideband_filter", "propagate", "reconstruct",
           "angular_spectrum", "transfer_function", "frequency_grid", "unwrap_phase",
           "fit_phase_plane", "remove_tilt", "remove_ramp"]


def propagate(field: Field | Any, z_um: float | torch.Tensor | list[float], setup: SetUp, *,
              band_limit: bool = True) -> Field:
    """Propagate a field by ``z_um`` (angular spectrum, band-limited; DESIGN.md section 2).

    Args:
        field: a :class:`Field` (its own ``pixel_um`` is used) or a complex array/tensor
            (H, W) / (B, H, W) sampled at ``setup.pixel_um``.
        z_um: distance in um (positive = towards the sample, the refocus direction), or a 1-D
            sequence of distances (a stack for a single field, one per frame for a batch).
        setup: gives the wavelength (and the pixel for bare arrays).

    Returns:
        Field with the propagated values.
    """
    if not isinstance(setup, SetUp):
        raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
    if isinstance(field, Field):
        values, pixel_um, carrier = field.values, field.pixel_um, field.carrier_cpp
    else:
        values, pixel_um, carrier = field, setup.pixel_um, None
    out = angular_spectrum(values, z_um, wavelength_um=setup.wavelength_um, pixel_um=pixel_um,
                           band_limit=band_limit)
    return Field(out, pixel_um, carrier)


def reconstruct(hologram: Any, setup: SetUp, z_um: float | torch.Tensor | list[float], *,
                crop: int | tuple[int, int] | None = None,
                carrier_cpp: tuple[float, float] | None = None, remove_tilt: bool = False,
                background: Any = None) -> Field:
    """Demodulate a hologram and refocus it by ``z_um``: the field in the plane at Z.

    Equivalent to ``propagate(demodulate(hologram, setup, ...), z_um, setup)``.
    """
    field = demodulate(hologram, setup, crop=crop, carrier_cpp=carrier_cpp,
                       remove_tilt=remove_tilt, background=background)
    return propagate(field, z_um, setup)
