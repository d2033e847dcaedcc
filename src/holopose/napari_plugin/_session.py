"""The set-up every holopose widget of one viewer shares (one :class:`Session` a viewer)."""
from __future__ import annotations

import weakref
from typing import Any

from psygnal import Signal

__all__ = ["Session", "session_for", "current_frame", "hologram_layers"]


class Session:
    """What the widgets of one viewer share.

    Attributes:
        setup: the set-up in use (:class:`holopose.SetUp`; the reference one until the set-up
            panel loads or calibrates another).
        source: where it came from, one line ("reference set-up", "TOML: path", "calibrated
            on ...").
        refocused: the last refocus of the refocus panel: a dict with ``layer`` (name),
            ``frame`` (index), ``z_um``, ``engine`` (:class:`.refocus.RefocusEngine`), or None.
    """

    setup_changed = Signal(object)
    refocus_changed = Signal(object)

    def __init__(self) -> None:
        from holopose.optics.setup import SetUp
        self.setup = SetUp.default()
        self.source = "reference set-up (SetUp.default())"
        self.refocused: dict[str, Any] | None = None

    def set_setup(self, setup: Any, source: str) -> None:
        """Use ``setup`` from now on (every widget is told)."""
        from holopose.optics.setup import SetUp
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        self.setup = setup
        self.source = source
        self.refocused = None
        self.setup_changed.emit(setup)

    def setup_for(self, shape: tuple[int, int]) -> Any:
        """The set-up with its frame shape set to ``shape`` (H, W), px: frames of any size."""
        shape = (int(shape[0]), int(shape[1]))
        return self.setup if tuple(self.setup.shape) == shape else self.setup.replace(shape=shape)


_SESSIONS: dict[int, Session] = {}


def session_for(viewer: Any) -> Session:
    """The :class:`Session` of ``viewer`` (made on first use, dropped with the viewer).

    napari hands each plugin widget its own proxy of the viewer: the session is keyed by the
    viewer behind it, so that every widget of one window shares one session.
    """
    real = getattr(viewer, "__wrapped__", viewer)
    key = id(real)
    if key not in _SESSIONS:
        _SESSIONS[key] = Session()
        weakref.finalize(real, _SESSIONS.pop, key, None)
    return _SESSIONS[key]


def hologram_layers(viewer: Any) -> list[Any]:
    """The viewer's image layers that can hold holograms: real, 2-D frames or 3-D stacks, not
    the plugin's own outputs."""
    from napari.layers import Image
    out = []
    for layer in viewer.layers:
        if not isinstance(layer, Image) or layer.rgb or layer.ndim not in (2, 3):
            continue
        if layer.metadata.get("holopose", {}).get("kind") in ("amplitude", "phase", "live"):
            continue
        out.append(layer)
    return out


def current_frame(viewer: Any, layer: Any) -> tuple[Any, int]:
    """(frame (H, W) as a NumPy array, its index) of an image layer at the viewer's current
    step (index 0 for a single frame).

    Raises:
        ValueError: a layer that is not a 2-D frame or a 3-D stack of frames.
    """
    import numpy as np
    data = layer.data
    if layer.ndim == 2:
        return np.asarray(data), 0
    if layer.ndim != 3:
        raise ValueError(f"layer {layer.name!r} has {layer.ndim} dimensions; a hologram is a "
                         f"frame (H, W) or a stack (N, H, W)")
    # The layer's first axis is the viewer's axis ndim - 3 (napari aligns trailing axes).
    axis = viewer.dims.ndim - 3
    step = int(viewer.dims.current_step[axis]) if axis >= 0 else 0
    index = int(np.clip(step, 0, data.shape[0] - 1))
    return np.asarray(data[index]), index
