"""Data layer: hologram formation and datasets."""
from holopose.simulate.hologram import (illumination_envelope, infocus_field, make_generator,
                                        object_field, padding_px,
                                        simulate_batch, simulate_hologram)

__all__ = ["simulate_hologram", "simulate_batch", "object_field", "infocus_field",
           "illumination_envelope",
           "padding_px", "make_generator"]
