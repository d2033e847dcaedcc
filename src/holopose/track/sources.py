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
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from holopose.io.readers import PILLOW_READ, SUPPORTED_READ, read_image, read_stack

__all__ = ["Frame", "FrameSource", "TiffStackSource", "FolderSource", "VideoSource",
           "ArraySource", "SimulatedSource", "CameraSource", "open_source", "natural_key",
           "VIDEO_SUFFIXES"]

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
        if frames is not None and (isinstance(frames, bool)
                                   or not isinstance(frames, (int, np.integer)) or frames < 1):
            raise ValueError(f"frames must be None or an integer >= 1, got {frames!r}")
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
                or not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError(f"timeout_s must be a finite number of seconds > 0, got "
                             f"{timeout_s!r}")
        if isinstance(max_timeouts, bool) or not isinstance(max_timeouts, (int, np.integer)) \
                or max_timeouts < 1:
            raise ValueError(f"max_timeouts must be an integer >= 1, got {max_timeouts!r}")
        self.cti_path = p
        self.device_index = int(device_index)
        self.frames = None if frames is None else int(frames)
        self.timeout_s = float(timeout_s)
        self.max_timeouts = int(max_timeouts)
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


# --------------------------------------------------------------------------- open_source
_ACCEPTED = ("a .tif/.tiff stack, a folder of images, a .npy stack, an image (.png, .jpg, "
             "a .gif, ...), a video "
             f"({'/'.join(VIDEO_SUFFIXES)}), 'sim:lissajous?frames=200&seed=0' or "
             "'camera:PATH.cti'")

_SIM_PARAMS = {"frames": int, "seed": int, "fps": float, "noise": "bool", "realtime": "bool"}
_CAMERA_PARAMS = {"device": int, "frames": int, "timeout_s": float}


def _parse_query(spec: str, query: str, kinds: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)):
        if key not in kinds:
            raise ValueError(f"{spec!r}: unknown parameter {key!r}; expected some of "
                             f"{', '.join(kinds)}")
        kind = kinds[key]
        try:
            if kind == "bool":
                if value.lower() not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError(value)
                out[key] = value.lower() in ("1", "true", "yes")
            else:
                out[key] = kind(value)
        except ValueError:
            expected = {"bool": "a boolean (0/1/true/false)", int: "an integer",
                        float: "a number"}[kind]
            raise ValueError(f"{spec!r}: parameter {key}={value!r} is not {expected}") from None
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
              :class:`CameraSource`.
        setup: the set-up for ``sim:`` (default :meth:`holopose.SetUp.default`); the other
            sources take their frames as they are.
        **kw: more keyword arguments for the source's constructor (e.g. ``fps``, ``pattern``);
            they override the query parameters of a ``sim:`` or ``camera:`` spec.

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
