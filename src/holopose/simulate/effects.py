"""What a real frame of the reference instrument shows, as set-up changes one can switch on.

Each effect is a field of :class:`holopose.SetUp` (or of the pose, for the tilt), off in the
default set-up except the carrier, pixel and curvature, which are the instrument's own. This
module gathers them, each with the measurement it reproduces (``reference/FACTS-dhm.md``, the
docs page "Real frames"), so that a benchmark can switch them on one at a time.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from holopose.optics.setup import Aberrations, Dust, SetUp

__all__ = ["REAL_EFFECTS", "with_effects", "REAL_TILT_RAD"]

#: Target tilt of the real frame: "a phase ramp of several fringes across the field"; 4 fringes
#: of 4 pi h / lambda over 626 um is tan(beta) = 4 x 0.3375 / 626 = 0.0022 rad.
REAL_TILT_RAD = 0.0022


def _dots(setup: SetUp) -> SetUp:
    # The crude measurement at focus: dots at 0.4 of the background's amplitude, 0.4-0.5 rad
    # above it in phase (0.45 rad = 24.2 nm of relief at 675 nm in reflection), dark squares
    # with bright rims near focus: a 0.5 um rim at full reflectance, the relief's edge.
    height = 0.45 / setup.phase_per_height
    return setup.replace(pattern=dataclasses.replace(
        setup.pattern, dot_amplitude=0.4, dot_height_um=height, rim_width_um=0.5,
        rim_amplitude=1.1, rim_height_um=height))


def _envelope(setup: SetUp) -> SetUp:
    # The real envelope varies 5.7 x (max / min of the smoothed amplitude over the central 80 %
    # of the field); the Gaussian about (0.12, -0.08) reaches that with a 1/e^2 radius of 0.97
    # half-diagonals (the default 1.15 gives 3.4 x). The reference level rises to keep the
    # frame's mean near the real 62 DN.
    return setup.replace(envelope_radius=0.97, reference_dn=setup.reference_dn * 1.18)


def _dust(setup: SetUp) -> SetUp:
    # "dust particles and a few defects on the target": 40 per mm^2 (about 16 in a 1024 px
    # field), 1 to 8 um, blocking 50 to 100 % of the amplitude.
    return setup.replace(dust=Dust(density_per_mm2=40.0))


def _aberrations(setup: SetUp) -> SetUp:
    # Not measured on the real frame (its focus is not known): a modest objective, 1 rad of
    # primary spherical aberration and 0.6 rad of astigmatism at 30 deg at the pupil's edge
    # (lambda / 6 and lambda / 10 of wavefront).
    return setup.replace(aberrations=Aberrations(spherical_rad=1.0, astigmatism_rad=0.6,
                                                 astigmatism_angle_rad=0.5236))


def _flat(setup: SetUp) -> SetUp:
    return setup.replace(curvature_per_um=0.0)


#: name -> function(SetUp) -> SetUp that switches one effect on (or, for "flat", off).
REAL_EFFECTS = {"dots": _dots, "envelope": _envelope, "dust": _dust,
                "aberrations": _aberrations}


def with_effects(setup: SetUp, effects: Iterable[str] | str = "all") -> SetUp:
    """``setup`` with the named real-frame effects switched on ("all": every one of
    :data:`REAL_EFFECTS`). The curvature is the set-up's own (the default has the real one);
    the tilt belongs to the pose (:data:`REAL_TILT_RAD`)."""
    names = list(REAL_EFFECTS) if effects == "all" else (
        [effects] if isinstance(effects, str) else list(effects))
    for name in names:
        if name not in REAL_EFFECTS:
            raise ValueError(f"unknown effect {name!r}; expected some of {sorted(REAL_EFFECTS)} "
                             f"or 'all'")
        setup = REAL_EFFECTS[name](setup)
    return setup
