"""Small Qt pieces the widgets share (qtpy: whichever binding napari runs on)."""
from __future__ import annotations

from typing import Any

from qtpy.QtWidgets import QComboBox, QLabel

__all__ = ["LayerCombo", "StatusLabel"]


class LayerCombo(QComboBox):
    """A combo box of the viewer's hologram layers (image layers, not the plugin's outputs),
    kept in step with the layer list."""

    def __init__(self, viewer: Any, parent: Any = None):
        super().__init__(parent)
        self.viewer = viewer
        self.refresh()
        events = viewer.layers.events
        for name in ("inserted", "removed", "reordered"):
            getattr(events, name).connect(self.refresh)

    def refresh(self, *_: Any) -> None:
        from holopose.napari_plugin._session import hologram_layers
        current = self.currentText()
        names = [layer.name for layer in hologram_layers(self.viewer)]
        self.blockSignals(True)
        self.clear()
        self.addItems(names)
        if current in names:
            self.setCurrentText(current)
        self.blockSignals(False)
        if current not in names and names:
            self.currentIndexChanged.emit(self.currentIndex())

    def layer(self) -> Any:
        """The chosen layer, or None."""
        name = self.currentText()
        return self.viewer.layers[name] if name and name in self.viewer.layers else None


class StatusLabel(QLabel):
    """A word-wrapped, selectable line of status; errors in red."""

    def __init__(self, text: str = "", parent: Any = None):
        super().__init__(text, parent)
        self.setWordWrap(True)
        from qtpy.QtCore import Qt
        self.setTextInteractionFlags(Qt.TextSelectableByMouse)

    def ok(self, text: str) -> None:
        self.setStyleSheet("")
        self.setText(text)

    def error(self, text: str) -> None:
        self.setStyleSheet("color: #e05050;")
        self.setText(text)


def chosen_frame(viewer: Any, combo: "LayerCombo", status: "StatusLabel", missing: str
                 ) -> tuple[Any, Any, int] | None:
    """(layer, frame (H, W), index) of the layer chosen in ``combo`` at the viewer's current
    step; None, with ``missing`` or the frame's problem shown in ``status``, when there is none."""
    from holopose.napari_plugin._session import current_frame
    layer = combo.layer()
    if layer is None:
        status.error(missing)
        return None
    try:
        frame, index = current_frame(viewer, layer)
    except ValueError as exc:
        status.error(str(exc))
        return None
    return layer, frame, index
