"""Data layer: hologram formation and datasets."""
from holopose.simulate.effects import REAL_EFFECTS, REAL_TILT_RAD, with_effects
from holopose.simulate.hologram import (dust_transmission, illumination_envelope, infocus_field,
                                        make_generator, object_field, padding_px,
                                        simulate_batch, simulate_hologram)

__all__ = ["simulate_hologram", "simulate_batch", "object_field", "infocus_field",
           "illumination_envelope", "dust_transmission", "padding_px", "make_generator",
           "REAL_EFFECTS", "REAL_TILT_RAD", "with_effects"]
