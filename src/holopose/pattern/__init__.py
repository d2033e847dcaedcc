"""Target layer: the megarena code, its layout, the pose frame, the renderer and the decoder."""
from holopose.pattern.code import (LFSR_TAPS, code_stream, dot_grid, dot_present, residue_role,
                                   site_index, site_position_um, site_sequence, sites_per_axis)
from holopose.pattern.decode import Lattice, PatternPose, decode_pattern, measure_lattice
from holopose.pattern.frame import (Pose, camera_matrix, camera_to_pattern, pattern_to_camera,
                                    surface_metric_root)
from holopose.pattern.render import dot_reflectance, render_dots, render_reflectance
from holopose.pattern.tilt import lattice_tilt, ramp_tilt

__all__ = ["LFSR_TAPS", "code_stream", "site_sequence", "sites_per_axis", "dot_present",
           "dot_grid", "site_index", "site_position_um", "residue_role", "Pose",
           "camera_to_pattern", "pattern_to_camera", "render_dots", "render_reflectance",
           "dot_reflectance", "decode_pattern", "PatternPose", "Lattice", "measure_lattice",
           "camera_matrix", "surface_metric_root", "lattice_tilt", "ramp_tilt"]
