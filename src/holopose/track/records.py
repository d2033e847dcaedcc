"""The pose record: what the tracker emits per frame and every sink writes (DESIGN.md section 5).

One record per frame, a flat dict with the keys of :data:`POSE_COLUMNS`. Lengths in um, angles
in rad, times in s or ms as the name says. CSV files start with ``# `` comment lines (format
name, units), then one header row, then one row per frame; JSON-lines streams start with one
header object ``{"format": ..., "units": {...}, "columns": [...]}``.
"""
from __future__ import annotations

import math
from typing import Any

__all__ = ["POSE_COLUMNS", "POSE_UNITS", "TRUTH_COLUMNS", "FORMAT", "READABLE_FORMATS",
           "TILT_COLUMNS", "Z_FIT_COLUMNS", "STREAM_COLUMNS", "OPTIONAL_COLUMNS",
           "REMEASURE_REASONS", "blank_record", "format_value"]

#: Format name written in every file's header.
FORMAT = "holopose-poses-4"
#: Formats the readers accept: -1 files lack :data:`TILT_COLUMNS`, -1 and -2 files lack
#: :data:`Z_FIT_COLUMNS`, -1 to -3 files lack :data:`STREAM_COLUMNS`; those read back as NaN
#: (``seq``: the row number, ``frames_dropped``: 0, ``remeasure``: "").
READABLE_FORMATS = (FORMAT, "holopose-poses-3", "holopose-poses-2", "holopose-poses-1")

#: Columns of a pose record, in file order.
POSE_COLUMNS = ("frame", "t_s", "x_um", "y_um", "z_um", "alpha_rad", "beta_rad", "gamma_rad",
                "decoded", "mode", "sigma_xy_um", "sigma_z_um", "sigma_tilt_rad", "z_chi2_dof",
                "z_pairs", "z_ambiguous", "time_ms", "note", "seq", "frames_dropped",
                "innovation_xy_um", "innovation_z_um", "remeasure")
#: The out-of-plane tilt (DESIGN.md section 2) and its 1-sigma (the larger of the two
#: angles'), added in holopose-poses-2.
TILT_COLUMNS = ("beta_rad", "gamma_rad", "sigma_tilt_rad")
#: The quality of the Talbot Z fit (holopose-poses-3): chi^2 / dof against the lobes' noise,
#: the lobe pairs used, and 1 when two Talbot branches were not told apart (``sigma_z_um``
#: then spans both; :mod:`holopose.pattern.talbot`).
Z_FIT_COLUMNS = ("z_chi2_dof", "z_pairs", "z_ambiguous")
#: The stream's bookkeeping and the motion model's view (holopose-poses-4): ``seq``, the
#: record's sequence number (0, 1, 2, ... without gaps: a gap seen downstream is a record
#: lost on the way); ``frames_dropped``, the frames dropped before tracking so far (a bounded
#: frame queue that fell behind: a gap in ``frame``); the X/Y (the larger) and Z innovations
#: (measured minus predicted), um; and why the frame was measured absolutely
#: (:data:`REMEASURE_REASONS`, "" when it was tracked).
STREAM_COLUMNS = ("seq", "frames_dropped", "innovation_xy_um", "innovation_z_um",
                  "remeasure")
#: Columns an older format lacks.
OPTIONAL_COLUMNS = TILT_COLUMNS + Z_FIT_COLUMNS + STREAM_COLUMNS

#: Why a frame got a full absolute measurement (the ``remeasure`` column).
REMEASURE_REASONS = {
    "start": "first frame of the stream, or after the pattern was lost",
    "gap": "too many frames since the last pose for the motion model (or a frame number "
           "that went back)",
    "innovation": "X or Y farther from the motion model's prediction than the gate: a change "
                  "of speed, or a jump",
    "z": "Z more than 10 um from its prediction",
    "lattice": "the lattice (rotation, scale) changed more than the model predicted",
    "talbot": "the Talbot fit's residual was too large",
    "turn": "rotating faster than the tracker follows (0.05 rad a frame)",
    "slip": "the code bits at the tracked site said it was on another period: a period slip, "
            "caught and not output",
    "period": "the code bits at the tracked site were not conclusive",
    "reread": "the periodic code re-read disagreed with the tracked position",
}

#: The columns of a truth file (the rendered poses of a simulated stream).
TRUTH_COLUMNS = ("frame", "x_um", "y_um", "z_um", "alpha_rad")

#: Unit of each column ("" for counts, flags and text).
POSE_UNITS = {
    "frame": "", "t_s": "s", "x_um": "um", "y_um": "um", "z_um": "um", "alpha_rad": "rad",
    "beta_rad": "rad", "gamma_rad": "rad", "decoded": "", "mode": "", "sigma_xy_um": "um",
    "sigma_z_um": "um", "sigma_tilt_rad": "rad", "z_chi2_dof": "", "z_pairs": "",
    "z_ambiguous": "", "time_ms": "ms", "note": "", "seq": "", "frames_dropped": "",
    "innovation_xy_um": "um", "innovation_z_um": "um", "remeasure": "",
}

#: What ``mode`` says about a record.
MODES = {
    "acquire": "a full absolute measurement (Z, reconstruction, code reading)",
    "track": "from the previous poses: lattice phases and Z continuity; no code reading",
    "reread": "a tracked frame whose absolute code was re-read and agreed",
    "lost": "no pattern found (decoded = 0; the pose fields are NaN)",
    "error": "the frame could not be read (decoded = 0; note says why)",
}


def blank_record(frame: int, t_s: float, mode: str, note: str = "") -> dict[str, Any]:
    """A record with NaN pose fields (a lost or unreadable frame)."""
    nan = math.nan
    return {"frame": int(frame), "t_s": float(t_s), "x_um": nan, "y_um": nan, "z_um": nan,
            "alpha_rad": nan, "beta_rad": nan, "gamma_rad": nan, "decoded": 0, "mode": mode,
            "sigma_xy_um": nan, "sigma_z_um": nan, "sigma_tilt_rad": nan, "z_chi2_dof": nan,
            "z_pairs": 0, "z_ambiguous": 0, "time_ms": nan, "note": note, "seq": 0,
            "frames_dropped": 0, "innovation_xy_um": nan, "innovation_z_um": nan,
            "remeasure": ""}


def format_value(value: Any) -> str:
    """A CSV cell: floats with enough digits for nm over 10 cm, NaN as ``nan``."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(round(value, 9))
    return str(value)
