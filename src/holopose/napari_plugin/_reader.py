"""napari readers: holograms and holopose pose files as layers.

- Holograms: TIFF (8/12/16-bit, stacks), NumPy ``.npy``, PNG, JPEG and the other images Pillow
  reads, through :func:`holopose.io.read_stack`; Koala ``.bin`` float images through
  :func:`holopose.io.read_koala_bin`, scaled by their header's pixel size (um). One image layer:
  (H, W), or (N, H, W) for a stack.
- Pose files (``holopose-poses-1`` CSV or JSON lines, :func:`holopose.track.read_poses`): a
  Tracks layer of the decoded frames in the pattern frame, (frame, Y, X) in um, with Z, alpha,
  mode and the uncertainties as features. Any other CSV or JSON-lines file is left to other
  readers (the reader returns None).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

__all__ = ["napari_get_reader", "read_hologram", "read_pose_file", "is_pose_file",
           "HOLOGRAM_SUFFIXES", "POSE_SUFFIXES"]

#: Every version of the pose-file format starts so (``holopose-poses-1``, ``-2``, ...);
#: :func:`holopose.track.read_poses` reads them.
_FORMAT_PREFIX = "holopose-poses-"
#: Pose-file suffixes (CSV and JSON lines).
POSE_SUFFIXES = (".csv", ".jsonl", ".ndjson")


def _hologram_suffixes() -> tuple[str, ...]:
    from holopose.io.readers import SUPPORTED_READ
    return tuple(SUPPORTED_READ)


#: The hologram suffixes the manifest names (the reader takes every one of
#: :data:`holopose.io.SUPPORTED_READ` when napari offers it).
HOLOGRAM_SUFFIXES = (".tif", ".tiff", ".npy", ".bin", ".png", ".jpg", ".jpeg", ".bmp", ".gif")

LayerData = list[tuple[Any, dict[str, Any], str]]


def is_pose_file(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` starts like a holopose pose file (its format line or header object)."""
    p = Path(path)
    if p.suffix.lower() not in POSE_SUFFIXES or not p.is_file():
        return False
    try:
        with open(p, encoding="utf-8") as fh:
            first = fh.readline(4096).strip()
    except (OSError, UnicodeDecodeError):
        return False
    if p.suffix.lower() == ".csv":
        return first.startswith(f"# {_FORMAT_PREFIX}")
    try:
        head = json.loads(first)
    except ValueError:
        return False
    return isinstance(head, dict) and str(head.get("format", "")).startswith(_FORMAT_PREFIX)


def napari_get_reader(path: str | list[str]) -> Callable[[Any], LayerData] | None:
    """The reader for ``path`` (or a list of paths, all of one kind), or None when it is not a
    hologram holopose reads or a holopose pose file."""
    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    if not paths:
        return None
    if all(is_pose_file(p) for p in paths):
        return _read_many(read_pose_file)
    suffixes = {Path(p).suffix.lower() for p in paths}
    if suffixes <= set(_hologram_suffixes()) and all(Path(p).is_file() for p in paths):
        return _read_many(read_hologram)
    return None


def _read_many(one: Callable[[str], LayerData]) -> Callable[[Any], LayerData]:
    def reader(path: str | list[str]) -> LayerData:
        paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
        out: LayerData = []
        for p in paths:
            out.extend(one(os.fspath(p)))
        return out
    return reader


def read_hologram(path: str | os.PathLike[str]) -> LayerData:
    """One image layer: a frame (H, W) or a stack (N, H, W) as stored (uint8, uint16, float32).

    A Koala ``.bin`` is scaled by its header's pixel size, um a pixel; other files are in
    pixels. The layer's metadata holds ``{"holopose": {"kind": "hologram", "path": ...}}``.

    Raises:
        ValueError: an unreadable or truncated file (the message says which and why).
    """
    from holopose.io.readers import read_koala_bin, read_stack
    p = Path(path)
    meta: dict[str, Any] = {"kind": "hologram", "path": str(p)}
    kwargs: dict[str, Any] = {"name": p.stem, "colormap": "gray"}
    if p.suffix.lower() == ".bin":
        koala = read_koala_bin(p)
        data = koala.data
        meta.update(pixel_um=koala.pixel_um, height_conversion=koala.height_conversion,
                    unit_code=koala.unit_code, koala_version=koala.version)
        if koala.pixel_um > 0:
            kwargs["scale"] = (koala.pixel_um, koala.pixel_um)
            kwargs["units"] = ("um", "um")
    else:
        data = read_stack(p)
        if data.shape[0] == 1:
            data = data[0]
    meta["frames"] = 1 if data.ndim == 2 else int(data.shape[0])
    kwargs["metadata"] = {"holopose": meta}
    return [(data, kwargs, "image")]


def read_pose_file(path: str | os.PathLike[str]) -> LayerData:
    """A Tracks layer of a pose file's decoded frames in the pattern frame: (track 0, frame,
    Y um, X um), features ``z_um``, ``alpha_rad``, ``t_s``, ``sigma_xy_um``, ``sigma_z_um``,
    ``mode`` (and ``beta_rad``, ``gamma_rad`` in files that have them); coloured by Z. The whole table is in the layer's metadata (``poses``: column ->
    list).

    Raises:
        ValueError: a file that is not a readable pose file, or one with no decoded frame.
    """
    import numpy as np

    from holopose.track.sinks import read_poses
    p = Path(path)
    poses = read_poses(p)
    ok = (np.asarray(poses["decoded"]).astype(bool) & np.isfinite(poses["x_um"])
          & np.isfinite(poses["y_um"]))
    if not ok.any():
        raise ValueError(f"{p}: no decoded frame among {len(poses['frame'])}; nothing to draw")
    data = np.stack([np.zeros(int(ok.sum())), poses["frame"][ok].astype(np.float64),
                     poses["y_um"][ok], poses["x_um"][ok]], -1)
    names = ("z_um", "alpha_rad", "beta_rad", "gamma_rad", "t_s", "sigma_xy_um", "sigma_z_um",
             "mode")
    features = {k: np.asarray(poses[k])[ok] for k in names if k in poses}
    table = {k: np.asarray(v).tolist() for k, v in poses.items()}
    kwargs = {"name": f"{p.stem} poses (pattern frame, um)", "features": features,
              "color_by": "z_um", "tail_length": 1000,
              "metadata": {"holopose": {"kind": "poses", "path": str(p), "poses": table}}}
    return [(data, kwargs, "tracks")]
