"""The decode panel: X, Y, alpha from the refocused field, drawn over the image.

It decodes (:func:`holopose.decode_pattern`) the field of the refocus panel at the slider's Z
(or, without a refocus, the chosen layer's current frame at its Talbot Z) and draws
(:mod:`holopose.napari_plugin.overlay`):

- ``lattice sites``: a Points layer of the site centres the decoder sampled, coloured by their
  role (blue: a code site, on a coding row or column; green: a site that always holds a dot;
  red: a reference hole, never a dot), with their contrast and, once decoded, their absolute
  site indices (i, j) as features;
- ``coding lines``: a Shapes layer with one segment per coding line read, coloured by its bit
  (1 yellow, 0 cyan, unread grey) and labelled with it;
- the result as text on the canvas: X, Y, alpha (and beta, gamma when the decoder gives them),
  or the decoder's reason for refusing.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from qtpy.QtWidgets import QCheckBox, QFormLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from holopose.napari_plugin._qt import LayerCombo, StatusLabel, chosen_frame
from holopose.napari_plugin._session import session_for

__all__ = ["DecodeWidget", "SITES_LAYER", "LINES_LAYER"]

SITES_LAYER = "lattice sites"
LINES_LAYER = "coding lines"

#: Site colours: a code site (on a coding row or column), a reference hole (reference row and
#: column: never a dot), a site that always holds a dot; "?" before the residue cell is fitted.
_SITE_COLOURS = {"code": "#50a0ff", "hole": "#ff5050", "dot": "#60d060", "?": "#ffffff"}


def _site_colour(role: str) -> str:
    if "?" in role:
        return _SITE_COLOURS["?"]
    if "c" in role:
        return _SITE_COLOURS["code"]
    return _SITE_COLOURS["hole" if role == "rr" else "dot"]
_BIT_COLOURS = {1: "#ffd000", 0: "#00d0ff", None: "#808080"}


class DecodeWidget(QWidget):
    """Decode the absolute in-plane pose and show how the decoder read it.

    Args:
        napari_viewer: the viewer (napari passes it).

    Attributes:
        result: the last :class:`holopose.PatternPose` (None before the first decode).
        overlay: the last :class:`holopose.napari_plugin.overlay.DecodeOverlay`.
    """

    def __init__(self, napari_viewer: Any, parent: Any = None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self.session = session_for(napari_viewer)
        self.result: Any = None
        self.overlay: Any = None
        self.z_um: float | None = None
        self._worker: Any = None
        self.layer_combo = LayerCombo(napari_viewer)
        from holopose.pattern.decode import DEFAULT_MAX_TILT_RAD
        self.max_tilt_rad = DEFAULT_MAX_TILT_RAD
        self.tilted = QCheckBox(f"accept tilted targets (up to {DEFAULT_MAX_TILT_RAD:g} rad; "
                                "off: square lattices only)")
        self.tilted.setChecked(True)
        self.button = QPushButton("Decode")
        self.button.setToolTip("decode_pattern on the field refocused at the slider's Z")
        self.button.clicked.connect(self.decode)
        self.text = StatusLabel()
        self.status = StatusLabel()
        form = QFormLayout()
        form.addRow("hologram", self.layer_combo)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(self.tilted)
        layout.addWidget(self.button)
        layout.addWidget(QLabel("<b>Result</b>"))
        layout.addWidget(self.text)
        layout.addWidget(self.status)
        layout.addStretch(1)

    def decode(self) -> Any:
        """Decode in a worker thread; returns the worker (None when there is nothing to decode).
        Its ``returned`` signal carries (PatternPose, DecodeOverlay); the layers and the text
        are updated when it returns."""
        chosen = chosen_frame(self.viewer, self.layer_combo, self.status,
                              "no hologram layer: open one first")
        if chosen is None:
            return None
        layer, frame, index = chosen
        ref = self.session.refocused
        use_refocus = (ref is not None and ref["layer"] == layer.name and ref["frame"] == index
                       and ref["engine"].shape == tuple(frame.shape))
        setup = self.session.setup_for(frame.shape)
        scale = np.asarray(layer.scale[-2:], dtype=np.float64)
        translate = np.asarray(layer.translate[-2:], dtype=np.float64)
        max_tilt = self.max_tilt_rad if self.tilted.isChecked() else 0.0
        from napari.qt.threading import thread_worker

        @thread_worker
        def work() -> Any:
            import holopose as hp
            from holopose.napari_plugin.overlay import decode_overlay
            from holopose.napari_plugin.refocus import RefocusEngine
            if use_refocus:
                engine, z = ref["engine"], float(ref["z_um"])
            else:
                z = float(hp.estimate_z(frame, setup, method="talbot"))
                engine = RefocusEngine(setup)
                engine.set_frame(frame)
            field = engine.field(z)
            p = setup.pattern
            res = hp.decode_pattern(field, period_um=p.period_um, code_bits=p.code_bits,
                                    pixel_um=engine.pixel_um, max_tilt_rad=max_tilt)
            ov = decode_overlay(res, field.shape, code_bits=p.code_bits, z_um=z)
            transform = (scale * np.asarray(engine.scale_px),
                         translate + scale * np.asarray(engine.offset_px))
            return res, ov, z, transform

        worker = work()
        worker.returned.connect(self._show)
        worker.errored.connect(lambda exc: self.status.error(f"decode failed: {exc}"))
        worker.finished.connect(lambda: self.button.setEnabled(True))
        self.button.setEnabled(False)
        where = f"at the slider's Z = {ref['z_um']:.2f} um" if use_refocus else \
            "at its Talbot Z"
        self.status.ok(f"decoding {layer.name!r} frame {index} {where}...")
        self._worker = worker
        worker.start()
        return worker

    def _show(self, out: Any) -> None:
        res, ov, z, (scale, translate) = out
        self.result, self.overlay, self.z_um = res, ov, z
        self.text.ok(ov.text) if res.decoded else self.text.error(ov.text)
        overlay = self.viewer.text_overlay
        overlay.text = "\n".join(ov.text.split("   "))      # one quantity a line
        overlay.position = "top_left"
        overlay.font_size = 8
        overlay.visible = True
        for name in (SITES_LAYER, LINES_LAYER):
            if name in self.viewer.layers:
                self.viewer.layers.remove(name)
        kw = {"scale": tuple(scale), "translate": tuple(translate)}
        if len(ov.sites_rc):
            features: dict[str, Any] = {"contrast": ov.contrast, "role": ov.role,
                                        "m": ov.lattice_mn[:, 0], "n": ov.lattice_mn[:, 1]}
            if ov.site_ij is not None:
                features["i"], features["j"] = ov.site_ij[:, 0], ov.site_ij[:, 1]
            colours = [_site_colour(r) for r in ov.role]
            self.viewer.add_points(ov.sites_rc, name=SITES_LAYER, features=features, size=2.5,
                                   face_color=colours, border_width=0, opacity=0.8,
                                   metadata={"holopose": {"kind": "sites"}}, **kw)
        if ov.lines:
            shapes = [ln["ends_rc"] for ln in ov.lines]
            colours = [_BIT_COLOURS[ln["read"]] for ln in ov.lines]
            bits = ["?" if ln["read"] is None else str(ln["read"]) for ln in ov.lines]
            features = {"axis": [ln["axis"] for ln in ov.lines], "k": [ln["k"] for ln in ov.lines],
                        "bit": bits, "soft_bit": [ln["bit"] for ln in ov.lines],
                        "expected": ["" if ln["expected"] is None else str(ln["expected"])
                                     for ln in ov.lines]}
            self.viewer.add_shapes(shapes, shape_type="line", name=LINES_LAYER, edge_width=1.0,
                                   edge_color=colours, features=features,
                                   text={"string": "{bit}", "size": 9, "color": "white",
                                         "anchor": "upper_left"},
                                   metadata={"holopose": {"kind": "lines"}}, **kw)
        n_read = sum(ln["read"] is not None for ln in ov.lines)
        self.status.ok(f"{len(ov.sites_rc)} sites, {n_read} of {len(ov.lines)} coding lines "
                       f"read, decode {1e3 * res.details.get('seconds', float('nan')):.0f} ms")
