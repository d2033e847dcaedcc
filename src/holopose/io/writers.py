"""Writers (atomic: a temporary file in the target folder, then a rename)."""
from __future__ import annotations

import os
import struct
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["write_image", "write_koala_bin", "SUPPORTED_WRITE", "atomic_path"]

SUPPORTED_WRITE = (".tif", ".tiff", ".png", ".npy")


class atomic_path:
    """Context manager yielding a temporary path beside ``path``; renamed onto it on success,
    removed on failure, so a reader never sees a partial file."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=self.path.suffix,
                                   dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_image(path: str | os.PathLike[str], image: np.ndarray, *, compress: bool = True
                ) -> Path:
    """Write an image (H, W) or a stack (N, H, W, TIFF/NPY only), atomically.

    TIFF keeps the dtype (LZW-compressed unless ``compress=False``); PNG takes uint8/uint16;
    .npy takes anything numeric.
    """
    p = Path(path)
    arr = np.asarray(image)
    suffix = p.suffix.lower()
    if suffix not in SUPPORTED_WRITE:
        raise ValueError(f"unsupported output type {suffix!r}; expected one of "
                         f"{', '.join(SUPPORTED_WRITE)}")
    if arr.dtype.kind not in "biufc" or arr.size == 0:
        raise ValueError(f"cannot write an array of dtype {arr.dtype} and shape {arr.shape}")
    if suffix == ".png" and (arr.ndim != 2 or arr.dtype not in (np.uint8, np.uint16)):
        raise ValueError(f"PNG takes one uint8 or uint16 image (H, W), got {arr.dtype} "
                         f"{arr.shape}")
    if suffix in (".tif", ".tiff") and (arr.ndim not in (2, 3) or arr.dtype.kind == "c"):
        raise ValueError(f"TIFF takes real images (H, W) or stacks (N, H, W), got {arr.dtype} "
                         f"{arr.shape}")
    with atomic_path(p) as tmp:
        if suffix in (".tif", ".tiff"):
            import tifffile
            tifffile.imwrite(tmp, arr, compression="lzw" if compress else None,
                             photometric="minisblack")
        elif suffix == ".png":
            from PIL import Image
            Image.fromarray(arr).save(tmp, format="PNG")
        else:
            with open(tmp, "wb") as fh:
                np.save(fh, arr, allow_pickle=False)
    return p


def write_koala_bin(path: str | os.PathLike[str], data: np.ndarray, *, pixel_um: float,
                    height_conversion: float = 1.0, unit_code: int = 1, version: int = 0) -> Path:
    """Write a float32 image in Koala's .bin layout (little-endian), atomically."""
    arr = np.asarray(data, dtype="<f4")
    if arr.ndim != 2:
        raise ValueError(f"a Koala .bin image is 2-D, got shape {arr.shape}")
    header = struct.pack("<BBiiiffB", version, 0, 23, arr.shape[1], arr.shape[0],
                         pixel_um * 1e-6, height_conversion, unit_code)
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + arr.tobytes())
    return Path(path)
