"""Reports of a pose run: accuracy against the truth, figures, and one self-contained HTML page.

Interface layer (DESIGN.md section 4): it reads the pose CSV that the tracker's sinks write
(:mod:`holopose.track.records`), optionally the truth CSV of a simulated stream, and writes
PNG figures and an HTML page that embeds them, so that one file can be mailed or archived.

Errors are reported in the units a person compares with the targets: X and Y in nm, Z in um,
alpha in urad. Positions are absolute pattern coordinates (tens of mm, DESIGN.md section 2),
so every difference is taken in float64 before any scaling.

Outliers:

- **with truth** (:func:`compare_to_truth`): a decoded frame is an outlier on an axis when its
  |measured - truth| exceeds that axis's threshold (defaults :data:`DEFAULT_THRESHOLDS`: 50 nm
  in X and Y, 0.3 um in Z, 100 urad in alpha, the project's demo targets). Undecoded frames are
  never outliers; they are counted on their own.
- **without truth** (:func:`pose_stats`): a decoded frame is a *jump* when its value departs
  from the straight line through its two neighbouring decoded frames (by frame number) by more
  than :data:`JUMP_FACTOR` x the threshold, and by more than either neighbour departs from its
  own line. One wrong frame between good ones is flagged; the two frames beside it (whose lines
  pass through the wrong one) and a genuine step are not. The first and last decoded frames are
  not judged.

The steps have their modules: :mod:`~holopose.report.tables` (reading the CSVs),
:mod:`~holopose.report.stats`, :mod:`~holopose.report.text`, :mod:`~holopose.report.figures`,
:mod:`~holopose.report.page` (the HTML) and :mod:`~holopose.report.make` (:func:`make_report`,
all of them in one folder).
"""
from holopose.report.make import make_report
from holopose.report.stats import (DEFAULT_THRESHOLDS, ERROR_UNITS, JUMP_FACTOR,
                                   compare_to_truth, pose_stats)
from holopose.report.tables import Table
from holopose.report.text import summary_text

__all__ = ["DEFAULT_THRESHOLDS", "ERROR_UNITS", "JUMP_FACTOR", "compare_to_truth", "pose_stats",
           "summary_text", "make_report"]
