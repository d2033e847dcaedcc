"""Z layer, classical side: focus criteria and the autofocus search."""
from holopose.focus.criteria import CRITERIA
from holopose.focus.estimate import ZEstimate, estimate_z
from holopose.focus.search import FocusResult, auto_crop, autofocus, refocus_stack, sharpness_curve

__all__ = ["CRITERIA", "ZEstimate", "estimate_z", "FocusResult", "autofocus", "auto_crop", "refocus_stack",
           "sharpness_curve"]
