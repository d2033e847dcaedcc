"""Off-axis demodulation: carrier detection, side-band filtering, re-centring, compensation."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch

from holopose.optics._checks import as_real_image
from holopose.optics.field import Field
from holopose.optics.phase import remove_tilt as _remove_tilt
from holopose.optics.setup import SetUp
from holopose.optics.wavefront import (curvature_centre, curvature_phase, pupil_phase,
                                      remove_aberrations, remove_curvature)

__all__ = ["CarrierPeak", "NoCarrierError", "detect_carrier", "sideband_filter", "pixel_transfer",
           "demodulate", "FocusedSideband", "sideband_crop_shape", "REDUCTION"]


class NoCarrierError(ValueError):
    """No off-axis carrier stands out of the hologram spectrum."""


@dataclass(frozen=True)
class CarrierPeak:
    """A detected carrier.

    Attributes:
        fx, fy: sub-pixel carrier frequency, cycles/pixel.
        ratio: peak amplitude over the median amplitude of the searched spectrum.
        source: where it was found: "set-up" (near the set-up's carrier), "search" (anywhere
            in the half plane, lattice lobes of the zero order rejected) or "background" (on a
            background frame).
        margin: the peak over the strongest other peak in the search region that is not a
            lattice lobe, >= 1 (inf when there is none): how sure the choice is.
        width_bins: the peak's width at half maximum, spectrum bins (about 1 for a flat
            reference wave; a curved one spreads it).
        offset_cpp: distance from the set-up's carrier, cycles/px (NaN without a set-up).
        rejected: stronger peaks passed over as lattice lobes of the zero order, (fx, fy) each.
    """

    fx: float
    fy: float
    ratio: float
    source: str = "search"
    margin: float = math.inf
    width_bins: float = math.nan
    offset_cpp: float = math.nan
    rejected: tuple[tuple[float, float], ...] = ()

    @property
    def cpp(self) -> tuple[float, float]:
        return (self.fx, self.fy)

    @property
    def fringe_period_px(self) -> float:
        return 1.0 / math.hypot(self.fx, self.fy)


def _hann2d(h: int, w: int, device: torch.device) -> torch.Tensor:
    return (torch.hann_window(h, periodic=False, device=device).unsqueeze(1)
            * torch.hann_window(w, periodic=False, device=device).unsqueeze(0))


def _dtft_grid(img: torch.Tensor, fxs: torch.Tensor, fys: torch.Tensor) -> torch.Tensor:
    """|sum img(v, u) exp(-i 2 pi (fx u + fy v))| for all fx in fxs, fy in fys -> (len fy, len fx)."""
    h, w = img.shape
    u = torch.arange(w, dtype=torch.float64, device=img.device)
    v = torch.arange(h, dtype=torch.float64, device=img.device)
    ex = torch.polar(torch.ones(w, len(fxs), dtype=torch.float64, device=img.device),
                     -2 * math.pi * u[:, None] * fxs[None, :])
    ey = torch.polar(torch.ones(len(fys), h, dtype=torch.float64, device=img.device),
                     -2 * math.pi * fys[:, None] * v[None, :])
    return (ey @ img.to(torch.complex128) @ ex).abs()   # a complex img is taken as it is


#: A peak whose second harmonic holds at least this share of its amplitude is a lattice lobe of
#: the zero order (|O|^2 holds the pattern's harmonics; the side band R* O has none at 2 f).
_HARMONIC_SHARE = 0.05
#: Peaks closer than this to the chosen one (cycles/px) belong to it (a spread carrier).
_RIVAL_DISTANCE_CPP = 0.02
#: Peaks compared when the strongest ones may be lattice lobes.
_CANDIDATES = 12


def _local_maxima(spec: torch.Tensor, region: torch.Tensor, k: int) -> list[tuple[int, int]]:
    """(row, col) of the k strongest 3 x 3 local maxima of ``spec`` inside ``region``."""
    padded = torch.nn.functional.max_pool2d(spec[None, None], 3, stride=1, padding=1,
                                            ceil_mode=False)[0, 0]
    peaks = region & (spec >= padded) & (spec > 0)
    idx = torch.nonzero(peaks)
    if len(idx) == 0:
        return []
    order = spec[idx[:, 0], idx[:, 1]].argsort(descending=True)[:k]
    return [(int(idx[i, 0]), int(idx[i, 1])) for i in order]


def _near_max(spec: torch.Tensor, iy: int, ix: int, r: int = 1) -> float:
    h, w = spec.shape
    rows = [(iy + d) % h for d in range(-r, r + 1)]
    cols = [(ix + d) % w for d in range(-r, r + 1)]
    return float(spec[rows][:, cols].max())


def _is_lattice_lobe(spec: torch.Tensor, iy: int, ix: int) -> bool:
    """True when the peak at bin (iy, ix) belongs to a lattice through DC (a lobe of |O|^2):
    a comparable peak at twice its frequency or at its frequency turned by a quarter turn (the
    square lattice's other axis; a pattern of half-period dots has no even harmonics). A side
    band's carrier has neither."""
    h, w = spec.shape
    ky = iy if iy <= h // 2 else iy - h
    kx = ix if ix <= w // 2 else ix - w
    level = _HARMONIC_SHARE * float(spec[iy, ix])
    if abs(2 * ky) < h // 2 and abs(2 * kx) < w // 2 \
            and _near_max(spec, (2 * ky) % h, (2 * kx) % w) >= level:
        return True
    # A quarter turn in frequency (square pixels): (fx, fy) -> (-fy, fx), in bins of each axis.
    qx, qy = round(-ky * w / h), round(kx * h / w)
    return _near_max(spec, qy % h, qx % w, r=2) >= level


def _half_width(spec: torch.Tensor, iy: int, ix: int) -> float:
    """Width at half maximum of a peak, bins (the mean of the row and the column cuts)."""
    h, w = spec.shape
    top = float(spec[iy, ix])
    widths = []
    for dy, dx in ((0, 1), (1, 0)):
        n = 1
        for sign in (1, -1):
            k = 1
            while k < 32 and float(spec[(iy + sign * k * dy) % h, (ix + sign * k * dx) % w]) \
                    >= 0.5 * top:
                k += 1
            n += k - 1
        widths.append(n)
    return 0.5 * sum(widths)


def detect_carrier(hologram: Any, setup: SetUp | None = None, *, min_ratio: float = 20.0,
                   exclude_cpp: float = 0.06, search_cpp: float | None = None,
                   background: Any = None, checked: bool = False) -> CarrierPeak:
    """Find the off-axis carrier, sub-pixel, and say how sure the choice is.

    The pattern's own lattice lobes (in the zero order, |O|^2) can be stronger than the carrier
    peak, most of all when a curved reference spreads the carrier over many bins. So:

    1. With a ``background`` frame (no specimen), the carrier is its strongest peak: the
       preferred source, as the established DHM tools advise.
    2. With a set-up, the peak is first sought within ``search_cpp`` of the set-up's carrier
       (default: half the side band's radius NA / lambda); a peak that stands out there is it.
    3. Otherwise (or when nothing stands out there), the whole half plane of the set-up's
       carrier (fx > 0 without a set-up) outside a disc of ``exclude_cpp`` around DC is
       searched, and peaks that carry a second harmonic (lattice lobes of the zero order; a
       side band has nothing at twice its frequency) are passed over.

    The chosen bin is refined by maximising the windowed discrete-time Fourier transform on
    finer and finer grids (to about 1e-3 bin).

    Args:
        hologram: real image (H, W).
        setup: gives the expected carrier; optional.
        min_ratio: the peak must be this many times the median spectral amplitude.
        exclude_cpp: radius of the excluded zero-order disc in the open search, cycles/pixel.
        search_cpp: radius of the search around the set-up's carrier, cycles/pixel.
        background: a frame of the same instrument without the specimen (flat mirror).
        checked: ``hologram`` has passed the input checks already (a float32 tensor from
            :func:`holopose.optics._checks.as_real_image`): they are not run again.

    Raises:
        NoCarrierError: no peak stands out; the message gives the strongest one seen.
    """
    if background is not None:
        peak = detect_carrier(background, setup, min_ratio=min_ratio, exclude_cpp=exclude_cpp,
                              search_cpp=search_cpp)
        return dataclasses.replace(peak, source="background")
    img = hologram if checked else as_real_image(hologram)
    h, w = img.shape
    img = (img - img.mean()) * _hann2d(h, w, img.device)
    spec = torch.fft.fft2(img).abs()
    fy = torch.fft.fftfreq(h, device=img.device).reshape(h, 1)
    fx = torch.fft.fftfreq(w, device=img.device).reshape(1, w)
    ref = setup.carrier_cpp if setup is not None else (1.0, 0.0)
    half = (fx * ref[0] + fy * ref[1]) > 0
    region = half & ((fx ** 2 + fy ** 2) > exclude_cpp ** 2)
    median = max(float(spec[region].median()), 1e-30)

    choice, source, rejected, others = None, "search", [], []
    if setup is not None:
        radius = search_cpp if search_cpp is not None else 0.5 * setup.passband_radius_cpp
        near = region & (((fx - ref[0]) ** 2 + (fy - ref[1]) ** 2) <= radius ** 2)
        cands = [c for c in _local_maxima(spec, near, _CANDIDATES)
                 if not _is_lattice_lobe(spec, *c)]
        if cands and float(spec[cands[0]]) / median >= min_ratio:
            choice, source = cands[0], "set-up"
            others = cands[1:]
    if choice is None:
        cands = _local_maxima(spec, region, _CANDIDATES)
        kept = []
        for c in cands:
            if _is_lattice_lobe(spec, *c):
                rejected.append(c)
            else:
                kept.append(c)
        if not kept:
            kept = cands[:1]
        if not kept or float(spec[kept[0]]) / median < min_ratio:
            best = kept[0] if kept else (0, 0)
            fx0, fy0 = float(fx[0, best[1]]), float(fy[best[0], 0])
            ratio = float(spec[best]) / median if kept else 0.0
            raise NoCarrierError(
                f"no off-axis carrier found: the strongest peak outside the zero order is at "
                f"(fx, fy) = ({fx0:+.4f}, {fy0:+.4f}) cycles/px, only {ratio:.1f} x the median "
                f"spectral amplitude (a carrier needs >= {min_ratio:g} x). Is this an off-axis "
                f"hologram?")
        choice = kept[0]
        others = kept[1:]
        rejected = [c for c in rejected if float(spec[c]) > float(spec[choice])]
    iy, ix = choice
    peak = float(spec[iy, ix])
    # Peaks within a spread carrier's own disc are not rivals.
    rivals = [float(spec[c]) for c in others
              if math.hypot(((c[0] - iy + h // 2) % h - h // 2) / h,
                            ((c[1] - ix + w // 2) % w - w // 2) / w) > _RIVAL_DISTANCE_CPP]
    margin = peak / max(rivals) if rivals else math.inf
    fx0, fy0 = float(fx[0, ix]), float(fy[iy, 0])
    cx, cy = torch.tensor(fx0, dtype=torch.float64), torch.tensor(fy0, dtype=torch.float64)
    spans: tuple[tuple[float, int], ...] = ((0.6, 13), (0.1, 11), (0.01, 11))
    if setup is not None and setup.curvature_per_um:
        # A curved reference spreads the carrier over a disc whose highest bin is not its
        # centre: refine on the frame times exp(-i psi), where the side band is flat again.
        img = remove_curvature(img.to(torch.complex128), setup.pixel_um, setup)
        spans = ((6.0, 25),) + spans
    for half_span, n in spans:
        offs_x = torch.linspace(-half_span, half_span, n, dtype=torch.float64) / w
        offs_y = torch.linspace(-half_span, half_span, n, dtype=torch.float64) / h
        vals = _dtft_grid(img, cx + offs_x, cy + offs_y)
        jy, jx = divmod(int(vals.argmax()), n)
        cx, cy = cx + offs_x[jx], cy + offs_y[jy]
    offset = (math.hypot(float(cx) - ref[0], float(cy) - ref[1]) if setup is not None
              else math.nan)
    return CarrierPeak(float(cx), float(cy), peak / median, source=source, margin=margin,
                       width_bins=_half_width(spec, iy, ix), offset_cpp=offset,
                       rejected=tuple((float(fx[0, c[1]]), float(fy[c[0], 0]))
                                      for c in rejected))


def sideband_filter(shape: tuple[int, int], radius_cpp: float, *, edge: float = 0.1,
                    device: torch.device | str | None = None) -> torch.Tensor:
    """Circular low-pass (H, W), centred on DC in FFT order: 1 inside ``radius_cpp``, a
    raised-cosine roll-off to 0 at ``radius_cpp * (1 + edge)``."""
    h, w = shape
    fy = torch.fft.fftfreq(h, device=device).reshape(h, 1)
    fx = torch.fft.fftfreq(w, device=device).reshape(1, w)
    rho = torch.sqrt(fx ** 2 + fy ** 2)
    if edge <= 0:
        return (rho <= radius_cpp).float()
    t = ((rho - radius_cpp) / (radius_cpp * edge)).clamp(0, 1)
    return 0.5 * (1 + torch.cos(math.pi * t))


def _crop_shape(crop: int | tuple[int, int] | None, shape: tuple[int, int]
                ) -> tuple[int, int] | None:
    if crop is None:
        return None
    h, w = shape
    if isinstance(crop, int):
        if h != w:
            raise ValueError(f"crop={crop} on a non-square {h} x {w} hologram: give (rows, cols) "
                             f"in the hologram's aspect ratio")
        crop = (crop, crop)
    ch, cw = (int(c) for c in crop)
    if ch <= 0 or cw <= 0 or ch > h or cw > w:
        raise ValueError(f"crop must be between 1 and the hologram shape {shape}, got {crop}")
    if ch * w != cw * h:
        raise ValueError(f"crop {crop} must keep the hologram's aspect ratio {h}:{w} (square "
                         f"pixels)")
    return ch, cw


#: Default reduction of :class:`FocusedSideband`'s grid: the smallest crop in the frame's aspect
#: ratio with at least 1 / REDUCTION of its rows and columns (half the frame: the side band of
#: the default set-up needs 0.4 of it), so that the code is read on about twice the pixel at
#: every frame size.
REDUCTION = 2


def _smooth(n: int) -> bool:
    """True when n has no prime factor above 7 (a fast FFT length)."""
    for p in (2, 3, 5, 7):
        while n % p == 0:
            n //= p
    return n == 1


def sideband_crop_shape(setup: SetUp, shape: tuple[int, int] | None = None, *,
                        reduction: float = REDUCTION, filter_edge: float = 0.1
                        ) -> tuple[int, int]:
    """The default reduced grid (rows, cols) for the side band of frames of ``shape``.

    The smallest (rows, cols) that keeps the frame's aspect ratio exactly (square pixels:
    rows * W == cols * H), has at least H / ``reduction`` rows (and W / ``reduction`` columns),
    holds the side band's passband disc (2 (1 + ``filter_edge``) NA / lambda of the frame on
    each axis) and has FFT-friendly sides (no prime factor above 7) where one exists up to the
    full frame. It is (H / 2, W / 2) for even sides on the default set-up (512 x 512 for
    1024 x 1024, 1024 x 1024 for 2048 x 2048, 384 x 512 for 768 x 1024), and the full frame
    when no smaller grid keeps the aspect ratio (e.g. 1023 x 1024).

    Args:
        setup: the set-up (its NA, wavelength and pixel give the passband).
        shape: (H, W) of the frames; default the set-up's.
        reduction: the largest reduction of the grid's sides, >= 1.
        filter_edge: relative width of the side-band filter's edge (see :func:`demodulate`).

    Raises:
        ValueError: even the full frame cannot hold the side band with its filter edge.
    """
    h, w = (int(n) for n in (tuple(shape) if shape is not None else setup.shape))
    if h <= 0 or w <= 0:
        raise ValueError(f"shape must be positive (rows, cols), got {(h, w)}")
    if not reduction >= 1:
        raise ValueError(f"reduction must be >= 1, got {reduction!r}")
    need = 2 * setup.passband_radius_cpp * (1 + filter_edge)
    if need > 1:
        raise ValueError(f"the side band (2 (1 + {filter_edge:g}) NA / lambda = {need:.3f} of "
                         f"the frame) does not fit in a {h} x {w} frame at all")
    g = math.gcd(h, w)
    hg, wg = h // g, w // g            # every aspect-keeping grid is (k hg, k wg), 1 <= k <= g
    k = max(1, math.ceil(g / reduction - 1e-9))
    while k < g and (k * hg < need * h or k * wg < need * w):
        k += 1
    for j in range(k, g + 1):
        if _smooth(j * hg) and _smooth(j * wg):
            k = j
            break
    return k * hg, k * wg


def demodulate(hologram: Any, setup: SetUp, *, carrier_cpp: tuple[float, float] | None = None,
               crop: int | tuple[int, int] | None = None, background: Any = None,
               reference_phase: Any = None, remove_tilt: bool = False,
               filter_edge: float = 0.1, compensate_pixels: bool = True,
               compensate_optics: bool = True,
               origin_px: tuple[int, int] | None = None, checked: bool = False) -> Field:
    """Demodulate an off-axis hologram into the complex object field at the camera plane.

    Steps: (optional) detection of the carrier, FFT, circular side-band filter of radius
    NA / lambda (smooth edge), re-centring (integer shift of the spectrum, then the sub-bin
    remainder as a phase ramp), optional crop of the spectrum to a smaller grid, inverse FFT,
    optional reference-phase compensation and tilt removal.

    Args:
        hologram: real frame (H, W) or batch (B, H, W) (numpy or torch, any real dtype).
        setup: the set-up (wavelength, pixel, NA, carrier).
        carrier_cpp: the carrier (fx, fy), cycles/px; None detects it on the (first) frame.
        crop: keep only a (rows, cols) window of the spectrum around the carrier: the field is
            returned on that smaller grid and its ``pixel_um`` grows by H / rows. It must hold
            the side band (2 x radius).
        background: a hologram of the same shape recorded without the specimen (e.g. on a flat
            mirror); its demodulated phase is subtracted (reference-phase compensation).
        reference_phase: a phase map (rad) of the output shape to subtract, e.g. from a
            calibration; applied after ``background``.
        remove_tilt: remove the best-fit phase ramp (single frames only).
        filter_edge: relative width of the filter's raised-cosine edge.
        compensate_pixels: divide the side band by the pixel-integration transfer function
            sinc(ff fx) sinc(ff fy) of the set-up's camera (fill factor ff), which otherwise
            tilts the spectrum of the 2.66 px fringes.
        compensate_optics: remove the set-up's curvature (:attr:`SetUp.curvature_per_um`; not
            when a ``background`` is given, whose phase holds it already) and divide out its
            aberrations (:class:`Aberrations`), so that refocusing by Z gives the in-focus
            field of an ideal instrument.
        origin_px: (row, col) of this frame's top-left pixel in the set-up's full frame, when
            the frame is a window of it: it places the curvature's centre (default: a frame
            centred on the full frame).
        checked: ``hologram`` has passed the input checks already (a float32 tensor from
            :func:`holopose.optics._checks.as_real_image`): they are not run again.

    Returns:
        Field: complex64 values (H, W) (or the crop), in the units of the side band (DN), and
        ``pixel_um``.
    """
    if not isinstance(setup, SetUp):
        raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
    holo = hologram if checked else as_real_image(hologram, batch=True)
    h, w = holo.shape[-2:]
    if carrier_cpp is None:
        carrier_cpp = detect_carrier(holo if holo.ndim == 2 else holo[0], setup,
                                     background=background, checked=True).cpp
    fxc, fyc = (float(c) for c in carrier_cpp)
    radius = setup.passband_radius_cpp
    out_shape = _crop_shape(crop, (h, w)) or (h, w)
    need = 2 * radius * (1 + filter_edge)
    if crop is not None and (out_shape[0] < need * h or out_shape[1] < need * w):
        raise ValueError(f"crop {out_shape} is too small for the side band: it needs at least "
                         f"{math.ceil(need * h)} x {math.ceil(need * w)} pixels")
    fill = setup.camera.fill_factor if compensate_pixels else 0.0
    values = _sideband(holo, (fxc, fyc), radius, out_shape, filter_edge, fill)
    pixel_um = setup.pixel_um * h / out_shape[0]
    if background is not None:
        bg = as_real_image(background, name="background")
        if tuple(bg.shape) != (h, w):
            raise ValueError(f"background must have the hologram's shape {(h, w)}, got "
                             f"{tuple(bg.shape)}")
        bg_values = _sideband(bg, (fxc, fyc), radius, out_shape, filter_edge, fill)
        values = values * torch.exp(-1j * bg_values.angle())
    elif compensate_optics and setup.curvature_per_um:
        centre = curvature_centre(setup, (h, w), origin_px, tuple(values.shape[-2:]))
        values = remove_curvature(values, pixel_um, setup, centre_px=centre)
    if reference_phase is not None:
        ref = torch.as_tensor(reference_phase, dtype=torch.float32)
        if tuple(ref.shape) != tuple(values.shape[-2:]):
            raise ValueError(f"reference_phase must have the output shape "
                             f"{tuple(values.shape[-2:])}, got {tuple(ref.shape)}")
        values = values * torch.polar(torch.ones_like(ref), -ref)
    if compensate_optics:
        values = remove_aberrations(values, pixel_um, setup)
    field = Field(values, pixel_um, (fxc, fyc))
    if remove_tilt:
        if values.ndim != 2:
            raise ValueError("remove_tilt works on single frames, got a batch")
        field, _ = _remove_tilt(field)
    return field


def pixel_transfer(fy: torch.Tensor, fx: torch.Tensor, fill_factor: float) -> torch.Tensor:
    """The pixels' transfer function sinc(ff fy) sinc(ff fx) at hologram frequencies
    (cycles/px, broadcasting), floored at 0.05 so that dividing by it stays bounded."""
    return (torch.sinc(fill_factor * fy) * torch.sinc(fill_factor * fx)).clamp_min(0.05)


def _sideband(holo: torch.Tensor, carrier: tuple[float, float], radius: float,
              out_shape: tuple[int, int], edge: float, fill_factor: float = 0.0
              ) -> torch.Tensor:
    h, w = holo.shape[-2:]
    oh, ow = out_shape
    spec = torch.fft.fft2(holo - holo.mean(dim=(-2, -1), keepdim=True))
    if fill_factor > 0:
        fy = torch.fft.fftfreq(h, device=holo.device).reshape(-1, 1)
        fx = torch.fft.fftfreq(w, device=holo.device).reshape(1, -1)
        spec = spec / pixel_transfer(fy, fx, fill_factor)
    kx, ky = round(carrier[0] * w), round(carrier[1] * h)
    # Bring the carrier bin to DC, then keep the (oh, ow) block of frequencies around it.
    spec = torch.roll(spec, shifts=(-ky, -kx), dims=(-2, -1))
    if (oh, ow) != (h, w):
        iy = torch.fft.fftfreq(oh, d=1.0 / oh).long() % h
        ix = torch.fft.fftfreq(ow, d=1.0 / ow).long() % w
        spec = spec[..., iy, :][..., :, ix]
    filt = sideband_filter((oh, ow), radius * h / oh, edge=edge, device=holo.device)
    # Filter radius is expressed in cycles/px of the output grid: scale by h/oh.
    values = torch.fft.ifft2(spec * filt) * (oh * ow) / (h * w)
    # Sub-bin remainder of the carrier, as a ramp in hologram pixels about the centre pixel.
    dx, dy = carrier[0] - kx / w, carrier[1] - ky / h
    if dx or dy:
        scale_y, scale_x = h / oh, w / ow
        v = (torch.arange(oh, dtype=torch.float64) - oh // 2) * scale_y
        u = (torch.arange(ow, dtype=torch.float64) - ow // 2) * scale_x
        ramp = -2 * math.pi * (dx * u[None, :] + dy * v[:, None])
        values = values * torch.polar(torch.ones_like(ramp), ramp).to(values.dtype)
    return values.to(torch.complex64)


class FocusedSideband:
    """Demodulation and refocusing in one pass, for frames of one shape at video rate.

    The same physics as ``propagate(demodulate(...), z)`` (side-band filter, pixel-integration
    compensation, angular-spectrum kernel at the object's exact frequencies), with what does not
    depend on the frame precomputed: one real FFT of the frame, a gather of the side band's
    block, one product and one small inverse FFT. The field comes out on the cropped grid (pixel
    ``setup.pixel_um * H / crop``), with the target's tilt optionally flattened.

    Args:
        setup: the set-up (its carrier is used as given: no detection).
        shape: (H, W) of the frames; default the set-up's.
        crop: the output grid: "auto" (default: :func:`sideband_crop_shape`, half the frame's
            sides on the default set-up), a side (square frames) or (rows, cols) in the frame's
            aspect ratio, or None for the full frame. It must hold the side band (about
            2.2 NA / lambda of the frame).
        filter_edge: relative width of the filter's raised-cosine edge.
        origin_px: (row, col) of the frames' top-left pixel in the set-up's full frame (see
            :func:`demodulate`).
    """

    def __init__(self, setup: SetUp, shape: tuple[int, int] | None = None, *,
                 crop: int | tuple[int, int] | str | None = "auto",
                 filter_edge: float = 0.1, origin_px: tuple[int, int] | None = None):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        h, w = (int(n) for n in (tuple(shape) if shape is not None else setup.shape))
        if isinstance(crop, str):
            if crop != "auto":
                raise ValueError(f"crop must be 'auto', an integer, (rows, cols) or None, got "
                                 f"{crop!r}")
            crop = sideband_crop_shape(setup, (h, w), filter_edge=filter_edge)
        oh, ow = _crop_shape(crop, (h, w)) or (h, w)
        radius = setup.passband_radius_cpp
        need = 2 * radius * (1 + filter_edge)
        if oh < need * h or ow < need * w:
            raise ValueError(f"crop {(oh, ow)} is too small for the side band of a {h} x {w} "
                             f"frame: it needs at least {math.ceil(need * h)} x "
                             f"{math.ceil(need * w)} pixels (crop='auto' chooses one)")
        self.setup, self.shape, self.out_shape = setup, (h, w), (oh, ow)
        fxc, fyc = setup.carrier_cpp
        self.kx, self.ky = round(fxc * w), round(fyc * h)
        self.dx, self.dy = fxc - self.kx / w, fyc - self.ky / h
        jy = torch.fft.fftfreq(oh, d=1.0 / oh).long()
        jx = torch.fft.fftfreq(ow, d=1.0 / ow).long()
        self.rows = (self.ky + jy) % h
        cols = self.kx + jx
        filt = sideband_filter((oh, ow), radius * h / oh, edge=filter_edge).to(torch.float64)
        support = filt.abs().sum(0) > 0
        # A real frame's spectrum is Hermitian: the half that rfft2 keeps holds the side band
        # when its support has non-negative column frequencies below Nyquist.
        self.half = bool(((cols[support] >= 0) & (cols[support] <= w // 2)).all())
        self.cols = cols.clamp(0, w // 2) if self.half else cols % w
        fy_h = (self.ky + jy).double().reshape(-1, 1) / h      # hologram frequency, cycles/px
        fx_h = cols.double().reshape(1, -1) / w
        fill = setup.camera.fill_factor
        if fill > 0:
            filt = filt / pixel_transfer(fy_h, fx_h, fill)
        self.gain = (filt * (oh * ow) / (h * w)).to(torch.complex64)
        # Object-space frequencies of the block's bins, cycles/um (exact sub-bin carrier).
        fo_y = (jy.double().reshape(-1, 1) / h - self.dy) / setup.pixel_um
        fo_x = (jx.double().reshape(1, -1) / w - self.dx) / setup.pixel_um
        lam = setup.wavelength_um
        arg = 1 / lam ** 2 - fo_x ** 2 - fo_y ** 2
        self.kz = (torch.sqrt(arg.clamp_min(0)) - 1 / lam).float()   # piston removed
        self.pixel_um = setup.pixel_um * h / oh
        # The instrument's optics (DESIGN: the set-up's curvature and aberrations), taken out
        # as demodulate does: the curvature on the cropped grid, the pupil phase on the block.
        self.unbend = self.pupil = None
        if setup.curvature_per_um:
            centre = curvature_centre(setup, (h, w), origin_px, (oh, ow))
            bend = curvature_phase((oh, ow), self.pixel_um, lam, setup.curvature_per_um,
                                   centre_px=centre)
            self.unbend = torch.polar(torch.ones_like(bend), -bend).to(torch.complex64)
        if setup.aberrations.any:
            wpup = pupil_phase(fo_x, fo_y, setup.aberrations, setup.na, lam)
            self.pupil = torch.polar(torch.ones_like(wpup), -wpup).to(torch.complex64)
        self.u = (torch.arange(ow, dtype=torch.float64) - ow // 2) * (w / ow)
        self.v = (torch.arange(oh, dtype=torch.float64) - oh // 2) * (h / oh)

    def spectrum(self, hologram: Any) -> torch.Tensor:
        """The frame's side-band block (oh, ow), complex64, filtered and scaled."""
        return self._spectrum(as_real_image(hologram))

    def _spectrum(self, holo: torch.Tensor) -> torch.Tensor:
        """:meth:`spectrum` of a frame already checked and converted (float32 (H, W))."""
        if tuple(holo.shape) != self.shape:
            raise ValueError(f"the frame is {holo.shape[0]} x {holo.shape[1]} px, expected "
                             f"{self.shape[0]} x {self.shape[1]} px")
        spec = torch.fft.rfft2(holo) if self.half else torch.fft.fft2(holo)
        return spec[self.rows][:, self.cols] * self.gain

    def field(self, hologram: Any, z_um: float, *, tilt_cpp: tuple[float, float] = (0.0, 0.0),
              block: torch.Tensor | None = None) -> Field:
        """The in-focus field at ``z_um`` on the cropped grid.

        Args:
            hologram: the frame (H, W), DN (ignored when ``block`` is given).
            z_um: refocus distance, um.
            tilt_cpp: the object wave's offset from the carrier (the target's tilt), cycles/px
                of the frame: its phase ramp is removed, so the field's background is flat.
            block: a side-band block from :meth:`spectrum`, to refocus one frame at several Z.
        """
        spec = self.spectrum(hologram) if block is None else block
        if self.unbend is not None:
            spec = torch.fft.fft2(torch.fft.ifft2(spec) * self.unbend)
        if self.pupil is not None:
            spec = spec * self.pupil
        phase = (2 * math.pi * float(z_um)) * self.kz
        values = torch.fft.ifft2(spec * torch.polar(torch.ones_like(phase), phase))
        ramp_x = -2 * math.pi * (self.dx + float(tilt_cpp[0])) * self.u
        ramp_y = -2 * math.pi * (self.dy + float(tilt_cpp[1])) * self.v
        ex = torch.polar(torch.ones_like(ramp_x), ramp_x).to(torch.complex64)
        ey = torch.polar(torch.ones_like(ramp_y), ramp_y).to(torch.complex64)
        values = values * ey[:, None] * ex[None, :]
        return Field(values, self.pixel_um, tuple(self.setup.carrier_cpp))
