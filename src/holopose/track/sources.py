"""Frame sources: iterables of :class:`Frame` from files, simulations and cameras.

Every source yields ``Frame(index, t_s, image, error)`` in order, ``index`` counting from 0.
A source never raises in the middle of a stream: a frame that cannot be read comes out with
``image=None`` and ``error`` saying why, and the stream goes on with the next one (the tracker
reports and skips it). Errors that make the whole stream unusable (missing file, not a TIFF,
empty folder, missing optional package, bad arguments) are raised when the source is built.

Frame conventions, the same for all sources:

- ``image`` is (H, W), a real dtype as stored (uint8, uint16, float32, ...).
- Colour frames (H, W, 3) or (H, W, 4) are turned into grey: when the three colour channels are
  identical (a grey image stored as colour, as video codecs and some cameras deliver it) the
  first channel is returned with its dtype, unchanged; otherwise the mean of R, G and B, as
  float32. An alpha channel is ignored.
- Every frame must have the shape of the stream's first good frame; one that does not comes out
  as an error frame naming both shapes.
- ``t_s`` is the source's own timestamp when it has one (camera), else ``index / fps``.

Each iteration over a file or simulated source starts a fresh pass from frame 0.
"""
from __future__ import annotations

import importlib.util
import math
import os
import re
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from holopose.io.readers import PILLOW_READ, SUPPORTED_READ, read_image, read_stack

__all__ = ["Frame", "FrameSource", "TiffStackSource", "FolderSource", "VideoSource",
           "ArraySource", "SimulatedSource", "CameraSource", "PylonSource", "open_source",
           "natural_key", "VIDEO_SUFFIXES", "PYLON_PIXEL_FORMATS"]

#: File suffixes :func:`open_source` hands to :class:`VideoSource`.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")

_DEFAULT_FPS = 25.0


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a stream.

    Attributes:
        index: position in the stream, from 0.
        t_s: timestamp, s: the source's own (camera clock) when it has one, else index / fps.
        image: the frame (H, W), real dtype as stored; None when the frame could not be read.
        error: why the frame could not be read; "" when it is fine.
    """

    index: int
    t_s: float
    image: np.ndarray | None
    error: str = ""

    @property
    def ok(self) -> bool:
        """True when the frame holds an image."""
        return self.image is not None and not self.error


class FrameSource:
    """Base of the frame sources: an iterable of :class:`Frame`."""

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError


def _check_fps(fps: Any) -> float:
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) \
            or fps <= 0:
        raise ValueError(f"fps must be a finite number of frames per second > 0, got {fps!r}")
    return float(fps)


def _as_grey(arr: Any) -> tuple[np.ndarray | None, str]:
    """(grey image, "") or (None, why): see the module docstring for the colour rule."""
    arr = np.asarray(arr)
    if arr.dtype.kind not in "uif":
        return None, (f"dtype {arr.dtype} is not a real image type (expected unsigned or "
                      f"signed integers or floats)")
    if arr.ndim == 3 and arr.shape[-1] in (3, 4):
        rgb = arr[..., :3]
        r = rgb[..., 0]
        if np.array_equal(r, rgb[..., 1]) and np.array_equal(r, rgb[..., 2]):
            arr = np.ascontiguousarray(r)
        else:
            arr = rgb.mean(axis=-1, dtype=np.float32)
    if arr.ndim != 2:
        return None, (f"shape {arr.shape} is not an image: expected grey (H, W) or colour "
                      f"(H, W, 3)")
    if arr.size == 0:
        return None, f"empty image of shape {arr.shape}"
    return arr, ""


class _ShapeGuard:
    """Remembers the first good frame's shape and refuses frames of another."""

    def __init__(self) -> None:
        self.shape: tuple[int, int] | None = None

    def frame(self, index: int, t_s: float, raw: Any, label: str = "") -> Frame:
        """The frame, or an error frame; ``label`` (e.g. a file name) ends its error text."""
        suffix = f" ({label})" if label else ""
        image, error = _as_grey(raw)
        if image is None:
            return Frame(index, t_s, None, f"frame {index}: {error}{suffix}")
        shape = (int(image.shape[0]), int(image.shape[1]))
        if self.shape is None:
            self.shape = shape
        elif shape != self.shape:
            return Frame(index, t_s, None,
                         f"frame {index} is {shape[0]} x {shape[1]}, the stream's frames are "
                         f"{self.shape[0]} x {self.shape[1]}{suffix}")
        return Frame(index, t_s, image, "")


def _error_text(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _existing_file(path: str | os.PathLike[str], what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such {what}: {p}")
    if not p.is_file():
        raise ValueError(f"{p} is not a regular file; expected a {what}")
    return p


# --------------------------------------------------------------------------- files
class TiffStackSource(FrameSource):
    """The pages of a multi-page TIFF, read one page at a time (never the whole stack).

    Args:
        path: .tif/.tiff file (8/12/16-bit or float, compressed or not).
        fps: frame rate for the timestamps t_s = index / fps (a TIFF stack carries none), 1/s.

    ``len()`` is the number of pages. A page that cannot be decoded becomes an error frame.
    """

    def __init__(self, path: str | os.PathLike[str], *, fps: float = _DEFAULT_FPS):
        self.path = _existing_file(path, "TIFF stack")
        self.fps = _check_fps(fps)
        import tifffile
        try:
            with tifffile.TiffFile(self.path) as tif:
                self._n = len(tif.pages)
        except Exception as exc:  # tifffile raises several types for damaged files
            raise ValueError(f"cannot open {self.path} as a TIFF stack ({_error_text(exc)}); "
                             f"expected a multi-page .tif/.tiff file") from exc
        if self._n == 0:
            raise ValueError(f"{self.path} holds no image page")

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Frame]:
        import tifffile
        guard = _ShapeGuard()
        try:
            tif = tifffile.TiffFile(self.path)
        except Exception as exc:
            yield Frame(0, 0.0, None, f"cannot open {self.path}: {_error_text(exc)}")
            return
        with tif:
            for k in range(self._n):
                t_s = k / self.fps
                try:
                    raw = tif.pages[k].asarray()
                except Exception as exc:
                    yield Frame(k, t_s, None, f"frame {k}: cannot read page {k} of "
                                f"{self.path.name} ({_error_text(exc)})")
                    continue
                yield guard.frame(k, t_s, raw)


def natural_key(name: str) -> tuple:
    """Sort key putting "frame2" before "frame10" (digit runs compare as numbers)."""
    parts = re.split(r"(\d+)", name)
    key = tuple((1, int(p), "") if p.isdigit() else (0, 0, p.casefold()) for p in parts if p)
    return key + ((2, 0, name),)  # ties (e.g. "a01" vs "a1") broken by the exact name


def _read_frame_file(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".npy":
        # read_image refuses (H, W, 3) .npy; here colour goes through the colour rule.
        return np.load(path, allow_pickle=False)
    return read_image(path)


class FolderSource(FrameSource):
    """The image files of a folder, in natural sort order (frame2 before frame10).

    Args:
        path: the folder.
        pattern: glob pattern of the files to take (default all); only files of a type that
            :func:`holopose.io.read_image` reads are taken (``holopose.io.readers.
            SUPPORTED_READ``: TIFF, the Pillow formats, .npy, .bin), hidden files (".name")
            are skipped.
        fps: frame rate for the timestamps t_s = index / fps, 1/s.

    ``len()`` is the number of files; :attr:`paths` lists them in stream order. A file that
    cannot be read becomes an error frame naming it. A multi-page TIFF gives its first page.
    """

    def __init__(self, path: str | os.PathLike[str], pattern: str = "*", *,
                 fps: float = _DEFAULT_FPS):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"no such folder: {self.path}")
        if not self.path.is_dir():
            raise ValueError(f"{self.path} is not a folder; expected a folder of image files")
        self.fps = _check_fps(fps)
        files = [f for f in self.path.glob(pattern)
                 if f.is_file() and not f.name.startswith(".")
                 and f.suffix.lower() in SUPPORTED_READ]
        if not files:
            raise ValueError(f"no image file matching {pattern!r} in {self.path}; expected files "
                             f"of type {', '.join(SUPPORTED_READ)}")
        self.paths: list[Path] = sorted(files, key=lambda f: natural_key(f.name))

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        guard = _ShapeGuard()
        for k, f in enumerate(self.paths):
            t_s = k / self.fps
            try:
                raw = _read_frame_file(f)
            except Exception as exc:  # any unreadable file is one error frame, never the end
                yield Frame(k, t_s, None, f"frame {k}: cannot read {f.name} "
                            f"({_error_text(exc)})")
                continue
            yield guard.frame(k, t_s, raw, f.name)


class ArraySource(FrameSource):
    """Frames from a NumPy array (N, H, W) (or (N, H, W, 3) colour), or from a .npy file.

    Args:
        array: the array, or a path to a .npy file: memory-mapped (``mmap_mode='r'``) and never
            unpickled, so a large file is read one frame at a time.
        fps: frame rate for the timestamps t_s = index / fps, 1/s.

    Frames are copies, safe to keep after the stream ends.
    """

    def __init__(self, array: np.ndarray | str | os.PathLike[str], *,
                 fps: float = _DEFAULT_FPS):
        self.fps = _check_fps(fps)
        if isinstance(array, (str, os.PathLike)):
            p = _existing_file(array, ".npy file")
            if p.suffix.lower() != ".npy":
                raise ValueError(f"{p}: expected a .npy file, got {p.suffix!r}")
            try:
                array = np.load(p, allow_pickle=False, mmap_mode="r")
            except (ValueError, OSError, EOFError) as exc:
                raise ValueError(f"cannot read {p} as .npy ({exc}); object arrays are refused, "
                                 f"expected a numeric (N, H, W) array") from exc
        arr = np.asarray(array) if not isinstance(array, np.ndarray) else array
        colour = arr.ndim == 4 and arr.shape[-1] in (3, 4)
        if not (arr.ndim == 3 or colour) or arr.shape[0] == 0:
            raise ValueError(f"expected a stack of frames (N, H, W) with N >= 1, got shape "
                             f"{arr.shape}" + ("; use array[None] for a single frame"
                                               if arr.ndim == 2 else ""))
        if arr.dtype.kind not in "uif":
            raise ValueError(f"expected a real image dtype (integers or floats), got "
                             f"{arr.dtype}")
        self.array = arr

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def __iter__(self) -> Iterator[Frame]:
        guard = _ShapeGuard()
        for k in range(len(self)):
            t_s = k / self.fps
            try:
                raw = np.array(self.array[k])
            except Exception as exc:  # a memory-mapped file can fail to page in
                yield Frame(k, t_s, None, f"frame {k}: {_error_text(exc)}")
                continue
            yield guard.frame(k, t_s, raw)


class VideoSource(FrameSource):
    """The frames of a video file (.mp4, .avi, .mkv, .mov, ...) through imageio's v3 API.

    Uses imageio's ``pyav`` plugin when PyAV is installed, else imageio-ffmpeg. Both are
    optional: ``pip install holopose[video]``. Frames are decoded as RGB and turned into grey by
    the colour rule (a grey video comes back as its uint8 grey levels, exactly when the codec is
    lossless). Timestamps are index / fps with the container's nominal frame rate (or ``fps``
    when given); variable-frame-rate videos get nominal times.

    A decoding failure in the middle of a file yields one error frame and ends the stream (the
    decoder cannot be trusted past it).
    """

    def __init__(self, path: str | os.PathLike[str], *, fps: float | None = None):
        self.path = _existing_file(path, "video file")
        self._iio, self._plugin = _video_backend()
        try:
            meta = self._iio.immeta(self.path, plugin=self._plugin)
        except Exception as exc:
            raise ValueError(f"cannot open {self.path} as a video ({_error_text(exc)}); "
                             f"expected a file that FFmpeg decodes (.mp4, .avi, .mkv, .mov)"
                             ) from exc
        if fps is None:
            fps = meta.get("fps")
            if not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
                raise ValueError(f"{self.path} does not say its frame rate; pass fps=")
        self.fps = _check_fps(float(fps))

    def __iter__(self) -> Iterator[Frame]:
        guard = _ShapeGuard()
        k = 0
        try:
            frames = self._iio.imiter(self.path, plugin=self._plugin)
            for raw in frames:
                yield guard.frame(k, k / self.fps, raw)
                k += 1
        except Exception as exc:
            yield Frame(k, k / self.fps, None, f"frame {k}: cannot decode {self.path.name} "
                        f"past frame {k - 1} ({_error_text(exc)})")


def _video_backend() -> tuple[Any, str]:
    hint = "reading videos needs imageio with PyAV or imageio-ffmpeg: pip install holopose[video]"
    try:
        import imageio.v3 as iio
    except ImportError as exc:
        raise ImportError(hint) from exc
    if importlib.util.find_spec("av") is not None:
        return iio, "pyav"
    if importlib.util.find_spec("imageio_ffmpeg") is not None:
        return iio, "FFMPEG"
    raise ImportError(hint)


# --------------------------------------------------------------------------- simulation
class SimulatedSource(FrameSource):
    """Holograms rendered on the fly, one pose at a time, with their truth.

    Args:
        setup: the set-up (holopose.SetUp).
        poses: the poses to render, one frame each (holopose.Pose).
        seed: frame k uses camera-noise seed ``seed + k``, so every frame is the same bit for bit
            whatever was read before it.
        noise: shot and read noise on.
        fps: frame rate, 1/s; t_s = index / fps.
        realtime: sleep so that frame k is not delivered before k / fps s after the stream
            started (a live source); frames are never skipped when rendering falls behind.
        device: torch device for the rendering (default CPU).

    Frames are what the camera gives: uint8 for an 8-bit camera, uint16 for deeper ones.
    """

    def __init__(self, setup: Any, poses: Sequence[Any], *, seed: int = 0, noise: bool = True,
                 fps: float = _DEFAULT_FPS, realtime: bool = False, device: Any = None):
        from holopose.optics.setup import SetUp
        from holopose.pattern.frame import Pose
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        poses = list(poses)
        if not poses:
            raise ValueError("poses is empty: give at least one holopose.Pose")
        bad = [k for k, p in enumerate(poses) if not isinstance(p, Pose)]
        if bad:
            raise TypeError(f"poses must be holopose.Pose objects; item {bad[0]} is "
                            f"{type(poses[bad[0]]).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.setup = setup
        self._poses = poses
        self.seed = int(seed)
        self.noise = bool(noise)
        self.fps = _check_fps(fps)
        self.realtime = bool(realtime)
        self.device = device

    @property
    def truth(self) -> list[Any]:
        """The rendered poses, frame by frame (a copy of the list)."""
        return list(self._poses)

    def __len__(self) -> int:
        return len(self._poses)

    def __iter__(self) -> Iterator[Frame]:
        from holopose.simulate.hologram import simulate_batch
        dtype = np.uint8 if self.setup.camera.bit_depth <= 8 else np.uint16
        start = time.monotonic()
        for k, pose in enumerate(self._poses):
            t_s = k / self.fps
            try:
                holo = simulate_batch(self.setup, [pose], seed=self.seed + k, noise=self.noise,
                                      device=self.device)[0]
                out = Frame(k, t_s, holo.cpu().numpy().astype(dtype), "")
            except (ValueError, RuntimeError) as exc:
                out = Frame(k, t_s, None, f"frame {k}: simulation failed ({_error_text(exc)})")
            if self.realtime:
                # Render first, then wait: frame k is delivered at k / fps, not k / fps plus
                # the rendering time.
                wait = start + t_s - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            yield out


# --------------------------------------------------------------------------- camera
class CameraSource(FrameSource):
    """Frames from a GenICam camera through a GenTL producer, with ``harvesters``.

    ``harvesters`` is optional: ``pip install holopose[camera]``; the GenTL producer (.cti file)
    comes from the camera vendor.

    Args:
        cti_path: the GenTL producer file (.cti).
        device_index: index of the camera in the producer's device list.
        frames: number of frames to deliver (None: until the consumer stops).
        timeout_s: how long to wait for each frame, s; a frame that does not come in time is
            an error frame.
        max_timeouts: this many timeouts in a row end the stream (the camera stopped).

    ``t_s`` is the camera's timestamp relative to the first frame of the stream, s, when the
    producer reports timestamps; else the host's monotonic time since the stream started.
    Frames are copied out of the acquisition buffer, which goes back to the camera before the
    frame is yielded. Colour pixel formats go through the colour rule; Bayer formats come raw.
    The camera is opened at the start of each iteration and released when it ends (also when
    the consumer stops early); a producer that cannot be loaded or a device_index beyond its
    device list raises then, before the first frame.
    """

    def __init__(self, cti_path: str | os.PathLike[str], device_index: int = 0, *,
                 frames: int | None = None, timeout_s: float = 1.0, max_timeouts: int = 3):
        p = Path(cti_path)
        if p.suffix.lower() != ".cti":
            raise ValueError(f"cti_path must be a GenTL producer file (.cti), got {p}")
        if not p.is_file():
            raise FileNotFoundError(f"no such GenTL producer file: {p}")
        if isinstance(device_index, bool) or not isinstance(device_index, (int, np.integer)) \
                or device_index < 0:
            raise ValueError(f"device_index must be an integer >= 0, got {device_index!r}")
        self.cti_path = p
        self.device_index = int(device_index)
        self.frames = _check_frames(frames)
        self.timeout_s = _check_timeout(timeout_s)
        self.max_timeouts = _check_max_timeouts(max_timeouts)
        self._harvester_class = _harvester_class()

    def __iter__(self) -> Iterator[Frame]:
        h = self._harvester_class()
        ia = None
        try:
            h.add_file(str(self.cti_path))
            h.update()
            n_devices = len(h.device_info_list)
            if self.device_index >= n_devices:
                raise ValueError(f"device_index {self.device_index} is out of range: the "
                                 f"producer {self.cti_path.name} lists {n_devices} device(s)")
            # harvesters >= 1.3 has create()/start()/try_fetch(); older ones the long names.
            if hasattr(h, "create"):
                ia = h.create(self.device_index)
            else:
                ia = h.create_image_acquirer(list_index=self.device_index)
            (ia.start if hasattr(ia, "start") else ia.start_acquisition)()
            yield from self._loop(ia)
        finally:
            if ia is not None:
                stop = getattr(ia, "stop", None) or getattr(ia, "stop_acquisition", None)
                if stop is not None:
                    _quietly(stop)
                _quietly(ia.destroy)
            _quietly(h.reset)

    def _loop(self, ia: Any) -> Iterator[Frame]:
        guard = _ShapeGuard()
        host_start = time.monotonic()
        cam_start: float | None = None
        k = 0
        timeouts = 0
        while self.frames is None or k < self.frames:
            host_t = time.monotonic() - host_start
            try:
                buffer = self._fetch(ia)
                failure = "" if buffer is not None else (
                    f"no frame from the camera within {self.timeout_s:g} s")
            except Exception as exc:
                buffer, failure = None, f"fetching from the camera failed ({_error_text(exc)})"
            if failure:
                timeouts += 1
                yield Frame(k, host_t, None, f"frame {k}: {failure}")
                k += 1
                if timeouts >= self.max_timeouts:
                    return
                continue
            timeouts = 0
            try:
                raw = _buffer_image(buffer)
                cam_t = _buffer_time_s(buffer)
                error = ""
            except Exception as exc:
                raw, cam_t, error = None, None, _error_text(exc)
            finally:
                _quietly(buffer.queue)
            if cam_t is not None:
                if cam_start is None:
                    cam_start = cam_t
                t_s = cam_t - cam_start
            else:
                t_s = host_t
            if raw is None:
                yield Frame(k, t_s, None, f"frame {k}: cannot read the camera buffer ({error})")
            else:
                yield guard.frame(k, t_s, raw)
            k += 1

    def _fetch(self, ia: Any) -> Any:
        """A filled buffer, or None on timeout."""
        if hasattr(ia, "try_fetch"):
            return ia.try_fetch(timeout=self.timeout_s)
        try:
            return ia.fetch_buffer(timeout=self.timeout_s)
        except Exception as exc:  # genicam.gentl.TimeoutException, without importing genicam
            if "timeout" in type(exc).__name__.lower():
                return None
            raise


def _check_frames(frames: Any) -> int | None:
    if frames is not None and (isinstance(frames, bool)
                               or not isinstance(frames, (int, np.integer)) or frames < 1):
        raise ValueError(f"frames must be None or an integer >= 1, got {frames!r}")
    return None if frames is None else int(frames)


def _check_timeout(timeout_s: Any) -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
            or not math.isfinite(timeout_s) or timeout_s <= 0:
        raise ValueError(f"timeout_s must be a finite number of seconds > 0, got "
                         f"{timeout_s!r}")
    return float(timeout_s)


def _check_max_timeouts(max_timeouts: Any) -> int:
    if isinstance(max_timeouts, bool) or not isinstance(max_timeouts, (int, np.integer)) \
            or max_timeouts < 1:
        raise ValueError(f"max_timeouts must be an integer >= 1, got {max_timeouts!r}")
    return int(max_timeouts)


def _harvester_class() -> Any:
    try:
        from harvesters.core import Harvester
    except ImportError as exc:
        raise ImportError("CameraSource needs the harvesters package (GenICam/GenTL): "
                          "pip install holopose[camera]") from exc
    return Harvester


def _quietly(fn: Any) -> None:
    # Releasing a camera must not hide the error that ended the stream.
    try:
        fn()
    except Exception:
        pass


def _buffer_image(buffer: Any) -> np.ndarray:
    components = buffer.payload.components
    if not components:
        raise ValueError("the buffer holds no image component")
    comp = components[0]
    data = np.asarray(comp.data)
    height, width = int(comp.height), int(comp.width)
    if data.ndim == 1:
        per_pixel, rest = divmod(data.size, height * width)
        if rest or per_pixel < 1:
            raise ValueError(f"{data.size} values do not fill a {height} x {width} image")
        data = data.reshape((height, width) if per_pixel == 1 else (height, width, per_pixel))
    return np.array(data)  # the buffer's memory goes back to the camera


def _buffer_time_s(buffer: Any) -> float | None:
    """The camera timestamp, s, or None when the producer gives none."""
    try:
        ns = int(buffer.timestamp_ns)
        if ns > 0:
            return ns * 1e-9
    except Exception:
        pass
    try:
        ticks, freq = int(buffer.timestamp), float(buffer.timestamp_frequency)
        if ticks > 0 and freq > 0:
            return ticks / freq
    except Exception:
        pass
    return None


# --------------------------------------------------------------------------- pylon camera
#: The pixel formats :class:`PylonSource` takes: grey, unpacked, one value a pixel (Mono8 as
#: uint8, the others as uint16 with the camera's DN, e.g. 0..4095 for Mono12).
PYLON_PIXEL_FORMATS = ("Mono8", "Mono10", "Mono12", "Mono14", "Mono16")

#: Source parameters a ``pylon:`` query may hold beside the camera's features (lower case: no
#: GenICam feature is named so).
_PYLON_PARAMS = {"frames": int, "timeout_s": float}

#: The rank of the features that others depend on; the rest follow in the order given. The
#: pixel format and binning change the largest ROI, the ROI's size bounds its offsets, an
#: ``...Auto`` or ``...Enable`` switch decides whether the value it governs is writable or used.
_FEATURE_RANK = {"PixelFormat": 0, "BinningHorizontal": 1, "BinningVertical": 1,
                 "DecimationHorizontal": 1, "DecimationVertical": 1, "Width": 2, "Height": 2,
                 "OffsetX": 3, "OffsetY": 3}
_SWITCH_RANK = 4
_OTHER_RANK = 5

#: pylon's block id when the transport reports none.
_NO_BLOCK_ID = 2 ** 64 - 1
#: GigE Vision 1 block ids are 16 bits and wrap from 65535 to 1 (0 is never used).
_GEV1_MAX_BLOCK_ID = 0xFFFF
#: A fall from this close to 65535 to below this is taken for a wrap, not a restart.
_WRAP_WINDOW = 1024


def _feature_rank(name: str) -> int:
    if name in _FEATURE_RANK:
        return _FEATURE_RANK[name]
    return _SWITCH_RANK if name.endswith(("Auto", "Enable")) else _OTHER_RANK


class PylonSource(FrameSource):
    """Frames from a Basler camera through pylon (``pypylon``).

    ``pypylon`` is optional: ``pip install holopose[pylon]`` (its wheel brings the pylon
    runtime). With the environment variable ``PYLON_CAMEMU=N`` pylon lists N emulated cameras
    (serials ``0815-0000``, ...), which stream test patterns or a folder of images.

    Args:
        serial: the camera's serial number; "" takes the first camera pylon lists.
        features: GenICam features to set before grabbing, name -> value, as a mapping or
            (name, value) pairs (pairs keep repeated selectors in order). A value may be a
            string (typed from the feature: integer, float, boolean 0/1/true/false, an
            enumeration's entry, a string; a command is executed for a true value) or of the
            feature's own type. The pixel format, binning and decimation are set first, then
            the ROI's Width and Height, then its offsets (zeroed before the size when given,
            so that an old offset cannot bound the new size), then ``...Auto`` and
            ``...Enable`` switches, then the others in the order given. An
            ``AcquisitionFrameRate`` switches ``AcquisitionFrameRateEnable`` on unless that
            is given too. Units are the camera's: ExposureTime in us, Gain in dB,
            AcquisitionFrameRate in 1/s.
        frames: number of frames to deliver, drops included (None: until the consumer stops).
        timeout_s: how long to wait for each frame, s.
        max_timeouts: this many timeouts (or failed waits) in a row end the stream with an
            error frame.

    Frames:

    - ``index`` is the camera's block id counted from the first frame's; a gap in the block
      ids yields one error frame per missing id (``error`` starts with "dropped"), counted in
      :attr:`dropped`, with a time interpolated between its neighbours. A 16-bit GigE Vision
      block id that wraps (65535 to 1) is followed; an id that goes back otherwise (the
      camera restarted) continues the index without a drop.
    - ``t_s`` is the camera's timestamp relative to the first frame's, s (ticks of
      ``GevTimestampTickFrequency`` where the camera has it, else ns); when the camera gives
      none (0, as the emulation does), the host's monotonic time since the first frame came.
    - ``image`` is uint8 for Mono8, uint16 for Mono10/12/14/16 (:data:`PYLON_PIXEL_FORMATS`),
      copied out of the grab buffer, which goes back to the camera before the frame is
      yielded. A grab the camera reports as failed (an incomplete frame) is an error frame
      with pylon's description; a timeout yields no frame.

    A camera that does not match ``serial``, or no camera at all, raises ``ValueError`` when
    the source is built. The camera is opened at the start of each iteration (``OSError``
    when it cannot be, e.g. another program holds it) and its features set then: an unknown
    feature, one that is not writable, a value out of range or not among an enumeration's
    entries, or a pixel format that is not grey and unpacked raise ``ValueError`` before the
    first frame, naming the feature and what it accepts. Grabbing
    stops and the camera is closed when the iteration ends: at the end of the stream, on an
    error, or when the consumer stops (``break``, an exception, KeyboardInterrupt).
    """

    def __init__(self, serial: str = "", features: Mapping[str, Any] |
                 Sequence[tuple[str, Any]] = (), *, frames: int | None = None,
                 timeout_s: float = 1.0, max_timeouts: int = 3):
        if not isinstance(serial, str):
            raise TypeError(f"serial must be a string, got {type(serial).__name__}")
        pairs = list(features.items()) if isinstance(features, Mapping) else list(features)
        for pair in pairs:
            if not (isinstance(pair, tuple) and len(pair) == 2 and isinstance(pair[0], str)
                    and pair[0]):
                raise ValueError(f"features must map feature names to values, got {pair!r}")
        self.frames = _check_frames(frames)
        self.timeout_s = _check_timeout(timeout_s)
        self.max_timeouts = _check_max_timeouts(max_timeouts)
        self.features: list[tuple[str, Any]] = sorted(pairs, key=lambda p: _feature_rank(p[0]))
        self._pylon, self._genicam = _pylon_module()
        self._device = _find_pylon_device(self._pylon, serial.strip())
        self.serial: str = str(self._device.GetSerialNumber())
        self.model: str = str(self._device.GetModelName())
        #: Frames the camera or the link lost in the last iteration (gaps in the block ids).
        self.dropped = 0
        self._camera: Any = None

    @property
    def is_open(self) -> bool:
        """True while an iteration holds the camera open."""
        return self._camera is not None

    def __iter__(self) -> Iterator[Frame]:
        pylon = self._pylon
        camera = pylon.InstantCamera(pylon.TlFactory.GetInstance().CreateDevice(self._device))
        self.dropped = 0
        try:
            try:
                camera.Open()
            except Exception as exc:   # genicam.RuntimeException: held by another program, ...
                raise OSError(f"cannot open pylon camera {self.serial} ({self.model}): "
                              f"{_pylon_error_text(exc)} (is another program, such as the "
                              f"pylon Viewer, holding it?)") from None
            self._camera = camera
            nodes = camera.GetNodeMap()
            self._configure(nodes)
            tick_hz = _tick_frequency(nodes)
            camera.StartGrabbing(pylon.GrabStrategy_OneByOne)
            yield from self._loop(camera, tick_hz)
        finally:
            self._camera = None
            _quietly(camera.StopGrabbing)
            _quietly(camera.Close)
            _quietly(camera.DestroyDevice)

    # ------------------------------------------------------------------ set-up
    def _configure(self, nodes: Any) -> None:
        where = f"pylon camera {self.serial} ({self.model})"
        names = [name for name, _ in self.features]
        fmt = nodes.GetNode("PixelFormat")
        entries = _enum_values(self._genicam, fmt) if _is_valid(fmt) else []
        offered = [v for v in entries if v in PYLON_PIXEL_FORMATS]
        wanted = [str(v) for name, v in self.features if name == "PixelFormat"]
        current = wanted[-1] if wanted else str(fmt.ToString()) if _is_valid(fmt) else "Mono8"
        if current not in PYLON_PIXEL_FORMATS and (current in entries or not wanted):
            # Refused before any feature is set: the camera keeps its settings.
            raise ValueError(f"{where}: pixel format {current} is not grey and unpacked; "
                             f"holopose takes {', '.join(PYLON_PIXEL_FORMATS)}: give "
                             f"PixelFormat={offered[0] if offered else 'Mono8'} (this camera "
                             f"offers {', '.join(offered) or 'none of them'})")
        for axis, size in (("OffsetX", "Width"), ("OffsetY", "Height")):
            if axis in names and size in names:
                node = nodes.GetNode(axis)
                if _is_valid(node) and self._genicam.IsWritable(node):
                    _quietly(lambda node=node: node.SetValue(node.GetMin()))
        for name, value in self.features:
            _set_feature(self._genicam, nodes, name, value, where)
            if name == "AcquisitionFrameRate" and "AcquisitionFrameRateEnable" not in names:
                enable = nodes.GetNode("AcquisitionFrameRateEnable")
                if _is_valid(enable) and self._genicam.IsWritable(enable):
                    enable.SetValue(True)

    # ------------------------------------------------------------------ grabbing
    def _retrieve(self, camera: Any) -> Any:
        """The next grab result, or None when none came within ``timeout_s``."""
        result = camera.RetrieveResult(max(1, round(self.timeout_s * 1e3)),
                                       self._pylon.TimeoutHandling_Return)
        return result if result is not None and result.IsValid() else None

    def _loop(self, camera: Any, tick_hz: float) -> Iterator[Frame]:
        guard = _ShapeGuard()
        host_start = time.monotonic()    # until the first frame comes, then its arrival
        first_came = False
        cam_start: int | None = None
        cam_zero_s = 0.0
        last_block: int | None = None
        last_index, last_t = -1, 0.0
        delivered = 0
        failures, why = 0, ""
        while self.frames is None or delivered < self.frames:
            try:
                result = self._retrieve(camera)
                why = "" if result is not None else (
                    f"no frame from the camera within {self.timeout_s:g} s")
            except Exception as exc:  # the camera was unplugged, the link went down, ...
                result, why = None, f"waiting for a frame failed ({_error_text(exc)})"
            now = time.monotonic()
            if result is not None and not first_came:
                host_start, first_came = now, True
            host_t = now - host_start
            if result is None:
                failures += 1
                if failures >= self.max_timeouts:
                    yield Frame(last_index + 1, host_t, None,
                                f"frame {last_index + 1}: {why}, {failures} times in a row; "
                                f"the stream ends")
                    return
                continue
            failures = 0
            try:
                block = int(result.GetBlockID())
                ticks = int(result.GetTimeStamp())
                if result.GrabSucceeded():
                    raw, error = _grab_image(self._pylon, result), ""
                else:
                    raw, error = None, (f"the camera reports a failed grab: "
                                        f"{result.GetErrorDescription()} (error code "
                                        f"{int(result.GetErrorCode()):#x})")
            except Exception as exc:
                block, ticks = _NO_BLOCK_ID, 0
                raw, error = None, f"cannot read the grab result ({_error_text(exc)})"
            finally:
                _quietly(result.Release)
            steps = _block_steps(last_block, block)
            index = last_index + steps
            previous_block = last_block
            if block != _NO_BLOCK_ID:
                last_block = block
            if ticks > 0:
                if cam_start is None:   # from the first frame with one, at its host time
                    cam_start, cam_zero_s = ticks, host_t
                t_s = cam_zero_s + (ticks - cam_start) / tick_hz
            else:
                t_s = host_t
            for k in range(last_index + 1, index):
                if self.frames is not None and delivered >= self.frames:
                    return
                self.dropped += 1
                t_k = last_t + (t_s - last_t) * (k - last_index) / steps
                yield Frame(k, t_k, None, f"dropped: frame {k} never came from the camera "
                            f"(block ids {previous_block} to {block})")
                delivered += 1
            if self.frames is not None and delivered >= self.frames:
                return
            last_index, last_t = index, t_s
            if raw is None:
                yield Frame(index, t_s, None, f"frame {index}: {error}")
            else:
                yield guard.frame(index, t_s, raw)
            delivered += 1


def _block_steps(last: int | None, block: int) -> int:
    """How many frames on from the block id ``last`` the block id ``block`` is (1: the next,
    more: some were lost); 1 when either is unknown or the ids went back (not a wrap)."""
    if last is None or block == _NO_BLOCK_ID or last == _NO_BLOCK_ID:
        return 1
    if block > last:
        return block - last
    if _GEV1_MAX_BLOCK_ID - _WRAP_WINDOW < last <= _GEV1_MAX_BLOCK_ID and block < _WRAP_WINDOW:
        return block + _GEV1_MAX_BLOCK_ID - last      # 65535 -> 1 is one step
    return 1


def _grab_image(pylon: Any, result: Any) -> np.ndarray:
    """The grab result's image, (H, W) uint8 or uint16, copied out of the buffer."""
    pixel_type = result.GetPixelType()
    if not pylon.IsMono(pixel_type) or pylon.IsPacked(pixel_type):
        raise ValueError(f"pixel type {pixel_type:#x} is not grey and unpacked (expected "
                         f"{', '.join(PYLON_PIXEL_FORMATS)})")
    return np.asarray(result.GetArray())   # GetArray copies the buffer


def _pylon_module() -> tuple[Any, Any]:
    """pypylon's (pylon, genicam) modules."""
    try:
        from pypylon import genicam, pylon
    except ImportError as exc:
        raise ImportError("PylonSource needs pypylon (Basler pylon): pip install "
                          "holopose[pylon]") from exc
    return pylon, genicam


def _find_pylon_device(pylon: Any, serial: str) -> Any:
    devices = list(pylon.TlFactory.GetInstance().EnumerateDevices())
    if not devices:
        raise ValueError("pylon finds no camera: connect a Basler camera (and check that no "
                         "other program holds it), or set PYLON_CAMEMU=1 for an emulated one")
    if not serial:
        return devices[0]
    for device in devices:
        if str(device.GetSerialNumber()) == serial:
            return device
    found = ", ".join(f"{d.GetSerialNumber()} ({d.GetModelName()})" for d in devices)
    raise ValueError(f"no pylon camera with serial {serial!r}; pylon finds {found}")


def _tick_frequency(nodes: Any) -> float:
    """Camera timestamp ticks per second: GigE cameras say it, USB3 ones count ns."""
    node = nodes.GetNode("GevTimestampTickFrequency")
    try:
        if _is_valid(node):
            hz = float(node.GetValue())
            if hz > 0:
                return hz
    except Exception:
        pass
    return 1e9


def _is_valid(node: Any) -> bool:
    # pypylon returns a placeholder (IsValid() False) for a name the camera lacks.
    return node is not None and bool(getattr(node, "IsValid", lambda: True)())


def _enum_values(genicam: Any, node: Any) -> list[str]:
    try:
        return [str(e.GetSymbolic()) for e in node.GetEntries() if genicam.IsAvailable(e)]
    except Exception:
        return []


_ACCESS = {0: "not implemented", 1: "not available", 2: "write-only", 3: "read-only",
           4: "read-write"}
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _set_feature(genicam: Any, nodes: Any, name: str, value: Any, where: str) -> None:
    """Set one GenICam feature from a string or a typed value; ValueError in words."""
    node = nodes.GetNode(name)
    if not _is_valid(node):
        import difflib
        known = [n.GetNode().GetName() for n in nodes.GetNodes()]
        close = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
        raise ValueError(f"{where} has no feature {name!r}"
                         + (f"; did you mean {' or '.join(close)}?" if close else ""))
    if not genicam.IsWritable(node):
        access = _ACCESS.get(int(node.GetAccessMode()), "not writable")
        hint = ""
        auto = nodes.GetNode(name + "Auto")
        if _is_valid(auto) and genicam.IsReadable(auto) and str(auto.ToString()) != "Off":
            hint = f" ({name}Auto is {auto.ToString()}: add {name}Auto=Off before it)"
        raise ValueError(f"{where}: feature {name} is {access}, it cannot be set{hint}")
    text = str(value).strip() if not isinstance(value, (bool, int, float)) else None
    shown = f"{name}={value!r}"
    try:
        if isinstance(node, genicam.IEnumeration):
            allowed = _enum_values(genicam, node)
            if str(value) not in allowed:
                raise ValueError(f"{where}: {shown} is not one of {name}'s entries: "
                                 f"{', '.join(allowed)}")
            node.FromString(str(value))
        elif isinstance(node, genicam.IBoolean):
            node.SetValue(_as_bool(value, text, f"{where}: {shown} is not a boolean "
                                                "(0/1/true/false)"))
        elif isinstance(node, genicam.IInteger):
            number = _as_number(int, value, text)
            lo, hi, inc = int(node.GetMin()), int(node.GetMax()), int(node.GetInc())
            if number is None or not lo <= number <= hi or (number - lo) % max(inc, 1):
                raise ValueError(f"{where}: {shown} is not an integer in {lo}..{hi}"
                                 + (f" in steps of {inc} from {lo}" if inc > 1 else "")
                                 + _unit(node))
            node.SetValue(number)
        elif isinstance(node, genicam.IFloat):
            number = _as_number(float, value, text)
            lo, hi = float(node.GetMin()), float(node.GetMax())
            if number is None or not lo <= number <= hi:
                raise ValueError(f"{where}: {shown} is not a number in {lo:g}..{hi:g}"
                                 + _unit(node))
            node.SetValue(number)
        elif isinstance(node, genicam.ICommand):
            if _as_bool(value, text, f"{where}: {name} is a command: give {name}=1 to "
                        f"execute it"):
                node.Execute()
        elif isinstance(node, genicam.IString):
            node.SetValue(str(value))
        else:
            raise ValueError(f"{where}: {name} is a {type(node).__name__}, not a value that "
                             f"can be set (expected an integer, float, boolean, enumeration, "
                             f"string or command feature)")
    except ValueError:
        raise
    except Exception as exc:  # genicam's own exceptions (out of range, access, ...)
        raise ValueError(f"{where}: cannot set {shown}: {_pylon_error_text(exc)}") from None


def _pylon_error_text(exc: BaseException) -> str:
    """A genicam exception's message without its " : ... thrown in node ..." tail."""
    return str(exc).split(" : ")[0].strip() or type(exc).__name__


def _unit(node: Any) -> str:
    try:
        unit = str(node.GetUnit()).strip()
    except Exception:
        return ""
    return f" {unit}" if unit else ""


def _as_bool(value: Any, text: str | None, message: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if text is None and isinstance(value, int) and value in (0, 1):
        return bool(value)
    if text is not None and text.lower() in _TRUE + _FALSE:
        return text.lower() in _TRUE
    raise ValueError(message)


def _as_number(kind: type, value: Any, text: str | None) -> Any:
    """``value`` as int or float, or None when it is not one (a bool is not a number)."""
    if isinstance(value, bool):
        return None
    if text is None:
        if kind is int and isinstance(value, float):
            return int(value) if value.is_integer() else None
        return kind(value)
    try:
        return kind(text)
    except ValueError:
        return None


# --------------------------------------------------------------------------- open_source
_ACCEPTED = ("a .tif/.tiff stack, a folder of images, a .npy stack, an image (.png, .jpg, "
             "a .gif, ...), a video "
             f"({'/'.join(VIDEO_SUFFIXES)}), 'sim:lissajous?frames=200&seed=0', "
             "'camera:PATH.cti' or 'pylon:[SERIAL][?FEATURE=VALUE&...]'")

_SIM_PARAMS = {"frames": int, "seed": int, "fps": float, "noise": "bool", "realtime": "bool"}
_CAMERA_PARAMS = {"device": int, "frames": int, "timeout_s": float}


def _typed_param(spec: str, key: str, value: str, kind: Any) -> Any:
    """A query parameter's value as ``kind`` (int, float or "bool"); ValueError in words."""
    try:
        if kind == "bool":
            if value.lower() not in ("1", "0", "true", "false", "yes", "no"):
                raise ValueError(value)
            return value.lower() in ("1", "true", "yes")
        return kind(value)
    except ValueError:
        expected = {"bool": "a boolean (0/1/true/false)", int: "an integer",
                    float: "a number"}[kind]
        raise ValueError(f"{spec!r}: parameter {key}={value!r} is not {expected}") from None


def _query_pairs(query: str) -> list[tuple[str, str]]:
    return parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))


def _parse_query(spec: str, query: str, kinds: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in _query_pairs(query):
        if key not in kinds:
            raise ValueError(f"{spec!r}: unknown parameter {key!r}; expected some of "
                             f"{', '.join(kinds)}")
        out[key] = _typed_param(spec, key, value, kinds[key])
    return out


def open_source(spec: str | os.PathLike[str], setup: Any = None, **kw: Any) -> FrameSource:
    """The frame source a string names.

    Args:
        spec: one of
            - a .tif/.tiff path: :class:`TiffStackSource`;
            - a folder: :class:`FolderSource`;
            - a .npy path: :class:`ArraySource` (memory-mapped);
            - an image Pillow reads (.png, .jpg, an animated .gif, ...): its frames, in an
              :class:`ArraySource`;
            - a .mp4/.avi/.mkv/.mov path: :class:`VideoSource`;
            - ``sim:lissajous?frames=200&seed=0`` (also ``fps``, ``noise``, ``realtime``): a
              :class:`SimulatedSource` of
              :func:`holopose.track.trajectory.lissajous_poses` (frames default 200);
            - ``camera:PATH.cti`` (optionally ``?device=0&frames=100&timeout_s=1``):
              :class:`CameraSource`;
            - ``pylon:[SERIAL][?FEATURE=VALUE&...]``: :class:`PylonSource`, a Basler camera
              (the first one without a serial) with the GenICam features of the query set
              before grabbing, e.g. ``pylon:40123456?ExposureTime=500&Gain=3&Width=768&``
              ``Height=768&PixelFormat=Mono12``; the lower-case ``frames`` and ``timeout_s``
              are the source's own. Values are URL-decoded (``%26`` for "&", ``+`` a space).
        setup: the set-up for ``sim:`` (default :meth:`holopose.SetUp.default`); the other
            sources take their frames as they are.
        **kw: more keyword arguments for the source's constructor (e.g. ``fps``, ``pattern``);
            they override the query parameters of a ``sim:``, ``camera:`` or ``pylon:`` spec.

    Raises:
        ValueError: for a spec that names none of the above.
    """
    if isinstance(spec, os.PathLike):
        spec = os.fspath(spec)
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"expected a source spec string: {_ACCEPTED}; got {spec!r}")
    if spec.startswith("sim:"):
        name, _, query = spec[4:].partition("?")
        if name != "lissajous":
            raise ValueError(f"unknown simulated source {name!r} in {spec!r}; expected "
                             f"'sim:lissajous?frames=200&seed=0'")
        params = _parse_query(spec, query, _SIM_PARAMS)
        params.update(kw)
        frames = params.pop("frames", 200)
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
            raise ValueError(f"{spec!r}: frames must be an integer >= 1, got {frames!r}")
        from holopose.track.trajectory import lissajous_poses
        from holopose.optics.setup import SetUp
        return SimulatedSource(setup if setup is not None else SetUp.default(),
                               lissajous_poses(frames), **params)
    if spec.startswith("camera:"):
        path, _, query = spec[7:].partition("?")
        if not path:
            raise ValueError(f"{spec!r} names no GenTL producer; expected 'camera:PATH.cti'")
        params = _parse_query(spec, query, _CAMERA_PARAMS)
        if "device" in params:
            params["device_index"] = params.pop("device")
        params.update(kw)
        return CameraSource(path, **params)
    if spec.startswith("pylon:"):
        serial, _, query = spec[6:].partition("?")
        params, features = {}, []
        for key, value in _query_pairs(query):
            if key in _PYLON_PARAMS:
                params[key] = _typed_param(spec, key, value, _PYLON_PARAMS[key])
            else:
                features.append((key, value))
        params.update(kw)
        params.setdefault("features", features)
        return PylonSource(serial, **params)
    p = Path(spec)
    if p.is_dir():
        return FolderSource(p, **kw)
    suffix = p.suffix.lower()
    if suffix in (".tif", ".tiff"):
        return TiffStackSource(p, **kw)
    if suffix == ".npy":
        return ArraySource(p, **kw)
    if suffix in VIDEO_SUFFIXES:
        return VideoSource(p, **kw)
    if suffix in PILLOW_READ and p.is_file():
        return ArraySource(read_stack(p), **kw)   # one image, or every frame of a GIF, ...
    if not p.exists() and not suffix:
        raise ValueError(f"{spec!r} is neither an existing folder nor a known source; expected "
                         f"{_ACCEPTED}")
    raise ValueError(f"cannot make a frame source of {spec!r}; expected {_ACCEPTED}")
