"""A docked plot of X, Y, Z and alpha against time (matplotlib's Qt canvas)."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from qtpy.QtWidgets import QVBoxLayout, QWidget

__all__ = ["PosePlot", "PLOTTED"]

#: (column, axis label) of the four panels.
PLOTTED = (("x_um", "X - X0 (um)"), ("y_um", "Y - Y0 (um)"), ("z_um", "Z (um)"),
           ("alpha_rad", "alpha (rad)"))


class PosePlot(QWidget):
    """Four panels sharing the time axis; X and Y relative to the first decoded frame."""

    def __init__(self, parent: Any = None):
        super().__init__(parent)
        from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
        from matplotlib.figure import Figure
        self.figure = Figure(figsize=(5, 4), layout="constrained")
        self.canvas = FigureCanvasQTAgg(self.figure)
        self.axes = self.figure.subplots(len(PLOTTED), 1, sharex=True)
        self.lines = []
        for ax, (_, label) in zip(self.axes, PLOTTED):
            (line,) = ax.plot([], [], ".-", ms=2, lw=0.8)
            ax.set_ylabel(label, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            self.lines.append(line)
        self.axes[-1].set_xlabel("t (s)", fontsize=8)
        self.setMinimumHeight(260)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.canvas)

    def update_records(self, records: Sequence[dict[str, Any]]) -> None:
        """Redraw from pose records (the tracker's, ``POSE_COLUMNS``); lost frames are gaps."""
        t = np.array([r["t_s"] for r in records], dtype=np.float64)
        for (col, _), line, ax in zip(PLOTTED, self.lines, self.axes):
            y = np.array([r[col] if r["decoded"] else np.nan for r in records],
                         dtype=np.float64)
            if col in ("x_um", "y_um"):
                finite = y[np.isfinite(y)]
                if finite.size:
                    y = y - finite[0]
            line.set_data(t, y)
            ax.relim()
            ax.autoscale_view()
        self.canvas.draw_idle()
