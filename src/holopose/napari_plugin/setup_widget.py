"""The set-up panel: the reference set-up, a TOML file, or one calibrated from the current frame.

Every holopose widget of the viewer uses the set-up chosen here (:mod:`._session`). A frame of
another size than the set-up's uses the set-up with its shape changed, as the command line does.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from qtpy.QtWidgets import (QDoubleSpinBox, QFileDialog, QFormLayout, QHBoxLayout, QLabel,
                            QPushButton, QSpinBox, QVBoxLayout, QWidget)

from holopose.napari_plugin._qt import LayerCombo, StatusLabel, chosen_frame
from holopose.napari_plugin._session import session_for

__all__ = ["SetupWidget", "describe_setup"]


def describe_setup(setup: Any) -> str:
    """A few lines on a set-up: what the refocus and the decoder use."""
    p = setup.pattern
    ab = setup.aberrations
    fx, fy = setup.carrier_cpp
    lines = [f"wavelength {setup.wavelength_um:.4f} um, NA {setup.na:.3f}, "
             f"{'reflection' if setup.reflection else 'transmission'}",
             f"pixel {setup.pixel_um:.5f} um (object space), frame {setup.shape[0]} x "
             f"{setup.shape[1]} px",
             f"carrier (fx, fy) = ({fx:+.5f}, {fy:+.5f}) cycles/px",
             f"curvature {setup.curvature_per_um:.3e} 1/um"
             + (", aberrations set" if ab.any else ""),
             f"pattern: {p.code_bits}-bit code, period {p.period_um:g} um, dots "
             f"{p.dot_size_um:g} um",
             f"depth of field {setup.depth_of_field_um:.1f} um, Talbot length "
             f"{setup.talbot_length_um:.1f} um"]
    return "\n".join(lines)


class SetupWidget(QWidget):
    """Choose the set-up: the reference one, a TOML file, or calibrate one from a frame.

    Args:
        napari_viewer: the viewer (napari passes it).
    """

    def __init__(self, napari_viewer: Any, parent: Any = None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self.session = session_for(napari_viewer)
        self._worker: Any = None
        self.summary = QLabel()
        self.summary.setWordWrap(True)
        self.source = StatusLabel()
        self.status = StatusLabel()

        self.default_button = QPushButton("Reference set-up")
        self.default_button.setToolTip("SetUp.default(): the 10x DHM and the 12-bit 9 um target")
        self.load_button = QPushButton("Load TOML...")
        self.save_button = QPushButton("Save TOML...")
        self.default_button.clicked.connect(self.use_default)
        self.load_button.clicked.connect(self._ask_load)
        self.save_button.clicked.connect(self._ask_save)

        self.layer_combo = LayerCombo(napari_viewer)
        self.period = QDoubleSpinBox()
        self.period.setRange(0.5, 1000.0)
        self.period.setDecimals(3)
        self.period.setSuffix(" um")
        self.code_bits = QSpinBox()
        self.code_bits.setRange(4, 12)
        self.calibrate_button = QPushButton("Calibrate from the current frame")
        self.calibrate_button.setToolTip("hp.calibrate_setup on the frame shown: carrier, pixel, "
                                         "curvature, aberrations (a few seconds)")
        self.calibrate_button.clicked.connect(self.calibrate)
        self._show_pattern(self.session.setup)

        row = QHBoxLayout()
        for b in (self.default_button, self.load_button, self.save_button):
            row.addWidget(b)
        form = QFormLayout()
        form.addRow("frame of", self.layer_combo)
        form.addRow("period", self.period)
        form.addRow("code bits", self.code_bits)
        layout = QVBoxLayout(self)
        layout.addWidget(QLabel("<b>Set-up</b> used by every holopose panel"))
        layout.addLayout(row)
        layout.addWidget(self.source)
        layout.addWidget(self.summary)
        layout.addWidget(QLabel("<b>Calibrate</b> (a real frame of a known target)"))
        layout.addLayout(form)
        layout.addWidget(self.calibrate_button)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self.session.setup_changed.connect(self._refresh)
        self._refresh()

    # ------------------------------------------------------------------ actions
    def use_default(self) -> None:
        """Use :meth:`holopose.SetUp.default`."""
        from holopose.optics.setup import SetUp
        self.session.set_setup(SetUp.default(), "reference set-up (SetUp.default())")
        self.status.ok("")

    def load_toml(self, path: str | Path) -> None:
        """Use the set-up of a TOML file (``SetUp.from_toml``); an error is shown, not raised."""
        from holopose.optics.setup import SetUp
        try:
            setup = SetUp.from_toml(path)
        except (OSError, ValueError, TypeError) as exc:
            self.status.error(f"cannot load {path}: {exc}")
            return
        self.session.set_setup(setup, f"TOML: {path}")
        self.status.ok(f"loaded {path}")

    def save_toml(self, path: str | Path) -> Path:
        """Write the set-up in use to ``path`` (TOML) and return the path written."""
        out = self.session.setup.to_toml(path)
        self.status.ok(f"saved {out}")
        return out

    def calibrate(self) -> Any:
        """Calibrate a set-up on the chosen layer's current frame in a worker thread; returns
        the worker (its ``returned`` signal carries (setup, report))."""
        chosen = chosen_frame(self.viewer, self.layer_combo, self.status,
                              "no hologram layer to calibrate on: open a frame of the target")
        if chosen is None:
            return None
        layer, frame, index = chosen
        from napari.qt.threading import thread_worker

        period, bits = float(self.period.value()), int(self.code_bits.value())
        base = self.session.setup_for(frame.shape)

        @thread_worker
        def work() -> Any:
            from holopose.pose.calibrate import calibrate_setup
            return calibrate_setup(frame, period_um=period, code_bits=bits, base=base)

        worker = work()
        label = f"frame {index} of {layer.name!r}"
        worker.returned.connect(lambda out: self._calibrated(out, label))
        worker.errored.connect(lambda exc: self.status.error(f"calibration failed: {exc}"))
        worker.finished.connect(lambda: self.calibrate_button.setEnabled(True))
        self.calibrate_button.setEnabled(False)
        self.status.ok(f"calibrating on {label}...")
        self._worker = worker
        worker.start()
        return worker

    # ------------------------------------------------------------------ internals
    def _calibrated(self, out: Any, label: str) -> None:
        setup, report = out
        self.session.set_setup(setup, f"calibrated on {label}")
        zs = ", ".join(f"{f.z_um:.2f}" for f in report.frames)
        text = f"calibrated: Z = {zs} um, decoded: {'yes' if report.decoded else 'no'}"
        if report.warnings:
            text += "\n" + "\n".join(f"warning: {w}" for w in report.warnings)
        self.status.ok(text)

    def _show_pattern(self, setup: Any) -> None:
        self.period.setValue(setup.pattern.period_um)
        self.code_bits.setValue(setup.pattern.code_bits)

    def _refresh(self, *_: Any) -> None:
        self.source.ok(f"in use: {self.session.source}")
        self.summary.setText(describe_setup(self.session.setup))
        self._show_pattern(self.session.setup)

    def _ask_load(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Load a set-up", "", "TOML (*.toml)")
        if path:
            self.load_toml(path)

    def _ask_save(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Save the set-up", "setup.toml",
                                              "TOML (*.toml)")
        if path:
            self.save_toml(path)
