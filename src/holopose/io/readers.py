"""Image readers: TIFF and BigTIFF (8/12/16-bit, LZW, multi-page), every raster format Pillow
reads (PNG, 16-bit PNG, JPEG, BMP, GIF, WebP, PGM/PPM, JPEG 2000, ...), NumPy .npy, Koala .bin.
Colour images become luminance (ITU-R BT.601 weights, what Pillow's "L" mode uses)."""
from __future__ import annotations

import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["read_image", "read_stack", "read_koala_bin", "KoalaImage", "SUPPORTED_READ",
           "PILLOW_READ"]

#: Raster formats read through Pillow (those this Pillow build can open are kept).
_PILLOW_SUFFIXES = (".png", ".apng", ".bmp", ".dib", ".jpg", ".jpeg", ".jpe", ".jfif", ".gif",
                    ".webp", ".pgm", ".ppm", ".pbm", ".pnm", ".jp2", ".j2k", ".jpx", ".tga",
                    ".qoi", ".pcx")


def _pillow_suffixes() -> tuple[str, ...]:
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow is a dependency
        return ()
    known = Image.registered_extensions()
    opens = set(Image.OPEN)
    return tuple(x for x in _PILLOW_SUFFIXES if x in known and known[x] in opens)


PILLOW_READ = _pillow_suffixes()
SUPPORTED_READ = (".tif", ".tiff", *PILLOW_READ, ".npy", ".bin")
#: ITU-R BT.601 luma weights of R, G, B (what Pillow's "L" conversion uses).
_LUMA = np.array([0.299, 0.587, 0.114])
_KOALA_HEADER = struct.Struct("<BBiiiffB")  # 23 bytes; endianness fixed after byte 1 is read


@dataclass(frozen=True)
class KoalaImage:
    """A Lyncee-Tec Koala .bin float image.

    Attributes:
        data: float32 (H, W).
        pixel_um: pixel size from the header, um (stored in metres in the file).
        height_conversion: the header's height-conversion factor (e.g. m per rad of phase).
        unit_code: the header's unit code.
        version: file-format version byte.
    """

    data: np.ndarray
    pixel_um: float
    height_conversion: float
    unit_code: int
    version: int


def _check_path(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    if not p.is_file():
        raise ValueError(f"not a regular file: {p}")
    if p.stat().st_size == 0:
        raise ValueError(f"{p} is empty (0 bytes)")
    return p


def read_koala_bin(path: str | os.PathLike[str]) -> KoalaImage:
    """Read a Koala .bin image (23-byte header: version u1, endianness u1, header size i4,
    width i4, height i4, pixel size f4 [m], height conversion f4, unit code u1; then float32
    pixels row by row)."""
    p = _check_path(path)
    raw = p.read_bytes()
    if len(raw) < _KOALA_HEADER.size:
        raise ValueError(f"{p} is truncated: {len(raw)} bytes, a Koala .bin header alone is "
                         f"{_KOALA_HEADER.size}")
    version, endian = raw[0], raw[1]
    if endian not in (0, 1):
        raise ValueError(f"{p}: endianness byte must be 0 (little) or 1 (big), got {endian}; "
                         f"not a Koala .bin file?")
    order = "<" if endian == 0 else ">"
    _, _, header_size, width, height, pixel_m, hconv, unit = struct.unpack(
        order + "BBiiiffB", raw[:_KOALA_HEADER.size])
    if header_size < _KOALA_HEADER.size or width <= 0 or height <= 0:
        raise ValueError(f"{p}: implausible Koala header (header size {header_size}, "
                         f"{width} x {height})")
    need = header_size + 4 * width * height
    if len(raw) < need:
        raise ValueError(f"{p} is truncated: {len(raw)} bytes, the header announces "
                         f"{width} x {height} float32 pixels = {need} bytes")
    data = np.frombuffer(raw, dtype=order + "f4", count=width * height, offset=header_size)
    return KoalaImage(data.reshape(height, width).astype(np.float32), float(pixel_m) * 1e6,
                      float(hconv), int(unit), int(version))


def _read_tiff(p: Path, page: int | None) -> np.ndarray:
    import tifffile
    try:
        with tifffile.TiffFile(p) as tif:
            n_pages = len(tif.pages)
            if page is not None and not 0 <= page < n_pages:
                raise IndexError(n_pages)
            return tif.asarray() if page is None else tif.pages[page].asarray()
    except IndexError as exc:
        raise ValueError(f"{p} has {exc.args[0]} page(s); page {page} does not exist") from None
    except Exception as exc:  # tifffile raises several types for corrupt files
        raise ValueError(f"cannot read {p} as TIFF ({type(exc).__name__}: {exc}); truncated or "
                         f"not a TIFF file?") from exc


def _pillow_frame(im) -> np.ndarray:
    """One Pillow frame as a grey array: 8/16-bit and float kept, colour to luminance."""
    mode = im.mode
    if mode in ("I;16", "I;16L", "I;16B", "I;16N"):
        return np.asarray(im).astype(np.uint16)
    if mode == "I":
        arr = np.asarray(im)
        return arr.astype(np.uint16) if arr.min() >= 0 and arr.max() <= 65535 else \
            arr.astype(np.float32)
    if mode == "F":
        return np.asarray(im, dtype=np.float32)
    if mode == "L":
        return np.asarray(im)
    return np.asarray(im.convert("L"))          # 1, P, PA, LA, RGB, RGBA, CMYK, YCbCr, ...


def _png_bit_depth(p: Path) -> tuple[int, int] | None:
    """(bit depth, colour type) from a PNG's IHDR chunk, or None."""
    with open(p, "rb") as fh:
        head = fh.read(26)
    if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return head[24], head[25]
    return None


def _read_pillow(p: Path, page: int | None = 0) -> np.ndarray:
    """One frame (``page``) or, with ``page=None``, every frame (N, H, W) of a Pillow image."""
    from PIL import Image, ImageSequence, UnidentifiedImageError
    try:
        with Image.open(p) as im:
            n_frames = getattr(im, "n_frames", 1)
            if page is None:
                frames = [_pillow_frame(f.copy()) for f in ImageSequence.Iterator(im)]
                arr = np.stack(frames) if len(frames) > 1 else frames[0]
            else:
                if not 0 <= page < n_frames:
                    raise ValueError(f"{p} has {n_frames} frame(s); page {page} does not exist")
                im.seek(page)
                im.load()
                arr = _pillow_frame(im)
    except (UnidentifiedImageError, OSError, SyntaxError, EOFError) as exc:
        raise ValueError(f"cannot read {p} ({exc}); truncated or not a {p.suffix} file?") from exc
    depth = _png_bit_depth(p) if p.suffix.lower() in (".png", ".apng") else None
    if depth is not None and depth[0] == 16 and depth[1] in (2, 6):
        warnings.warn(f"{p} is a 16-bit colour PNG: Pillow reads it at 8 bits a channel; save "
                      f"grey frames as 16-bit grey PNG or TIFF to keep the depth", stacklevel=3)
    return arr


def _to_grey(arr: np.ndarray, p: Path) -> np.ndarray:
    """A TIFF's RGB(A) samples (..., 3 or 4) to luminance (float32); grey arrays as they are."""
    if arr.ndim >= 3 and arr.shape[-1] in (3, 4) and arr.shape[-2] > 4:
        return (arr[..., :3].astype(np.float64) @ _LUMA).astype(np.float32)
    return arr


def read_stack(path: str | os.PathLike[str]) -> np.ndarray:
    """Read every frame of a file as an array (N, H, W) (N = 1 for single images)."""
    p = _check_path(path)
    suffix = p.suffix.lower()
    if suffix in (".tif", ".tiff"):
        arr = _to_grey(_read_tiff(p, None), p)
    elif suffix == ".npy":
        arr = _read_npy(p)
    elif suffix in PILLOW_READ:
        arr = _read_pillow(p, None)
    else:
        arr = read_image(p)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise ValueError(f"{p}: expected a grey image or a stack of them, got shape {arr.shape}")
    return arr


def _read_npy(p: Path) -> np.ndarray:
    try:
        return np.load(p, allow_pickle=False)
    except ValueError as exc:
        raise ValueError(f"cannot read {p} as .npy ({exc}); object arrays are refused") from exc
    except (OSError, EOFError) as exc:
        raise ValueError(f"cannot read {p} as .npy ({exc}); truncated?") from exc


def read_image(path: str | os.PathLike[str], *, page: int | None = 0) -> np.ndarray:
    """Read one grey-level frame (H, W) as stored (uint8, uint16, float32, ...).

    Args:
        path: .tif/.tiff (TIFF or BigTIFF, 8/12/16-bit, LZW or not; ``page`` picks a page
            of a stack), any raster format of :data:`PILLOW_READ` (PNG and 16-bit PNG, JPEG,
            BMP, GIF, WebP, PGM, ...; colour becomes luminance), .npy (never unpickled) or
            Koala .bin (float32 data; see :func:`read_koala_bin` for its pixel size).
        page: page of a multi-page TIFF or frame of a multi-frame image (default the first).
    """
    p = _check_path(path)
    suffix = p.suffix.lower()
    if suffix in (".tif", ".tiff"):
        arr = _to_grey(_read_tiff(p, page), p)
    elif suffix in PILLOW_READ:
        arr = _read_pillow(p, 0 if page is None else page)
    elif suffix == ".npy":
        arr = _read_npy(p)
    elif suffix == ".bin":
        arr = read_koala_bin(p).data
    else:
        raise ValueError(f"unsupported file type {suffix!r} for {p}; expected one of "
                         f"{', '.join(SUPPORTED_READ)}")
    if arr.ndim != 2:
        raise ValueError(f"{p}: expected one grey image (H, W), got shape {arr.shape}"
                         + ("; use read_stack for stacks" if arr.ndim == 3 else ""))
    return arr
