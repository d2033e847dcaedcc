"""Classical autofocus: a batched refocus sweep, then a bounded 1-D refinement and a fit."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from holopose.focus.criteria import CRITERIA
from holopose.focus.dots import flatten_dot_phase
from holopose.optics import Field, demodulate
from holopose.optics.offaxis import sideband_crop_shape
from holopose.optics.propagate import transfer_function
from holopose.optics.setup import SetUp

__all__ = ["FocusResult", "refocus_stack", "sharpness_curve", "autofocus", "auto_crop"]

_GOLDEN = (math.sqrt(5) - 1) / 2


@dataclass(frozen=True)
class FocusResult:
    """Outcome of :func:`autofocus`.

    Attributes:
        z_um: the refocus distance of best focus, um.
        score: the refinement's criterion value there (for the default, the clipped binary
            coherence; ``sweep_scores`` are the sweep criterion's).
        criterion: the criterion's name (the sweep's).
        sweep_z_um, sweep_scores: the coarse sweep (for plots).
        evaluations: number of refocused planes computed.
        time_ms: wall time, ms.
        sigma_z_um: 1-sigma of ``z_um`` (``sigma=True``): the standard error of the four
            quadrants' own foci about it, at least :data:`CLASSICAL_SIGMA_FLOOR_UM`, with the
            set-up's dot-model term (``PatternSpec.focus_sigma_um``); NaN when not measured.
        quadrant_z_um: the four quadrants' foci (top-left, top-right, bottom-left,
            bottom-right), um; empty when not measured.
    """

    z_um: float
    score: float
    criterion: str
    sweep_z_um: np.ndarray = field(repr=False)
    sweep_scores: np.ndarray = field(repr=False)
    evaluations: int
    time_ms: float
    sigma_z_um: float = math.nan
    quadrant_z_um: tuple[float, ...] = ()


#: Smallest classical sigma, um: the quadrants of a frame share its noise-free systematic
#: errors, which their scatter does not show. On frames with every real-frame effect (relief
#: dots with rims, aberrations, dust, the dot model known) the criterion's peak sits 0.11 um
#: from Z's definition on average, 0.12 um RMS (benchmarks/z_coverage.py --classical --seed 1,
#: effects); 0.1 before, which covered 87 % of the seed-2 frames within 2 sigma. That offset was
#: the dust's pull on relief dots: with the clipped refinement it is 0.017 um RMS on the same
#: frames (0.033 um on seed 3's). The floor is kept, conservative: set to that 0.017 um, it
#: covered 83 % of a fresh seed's frames within 2 sigma (seed 4, 30 frames; the quadrants'
#: spread does not carry the criterion's offset).
CLASSICAL_SIGMA_FLOOR_UM = 0.12

#: Criteria whose refinement uses a robust variant (see :func:`autofocus`).
_REFINE_WITH = {"binary-coherence": "binary-coherence-clipped"}


def auto_crop(setup: SetUp, edge: float = 0.1) -> int | None:
    """Smallest fast, even spectrum crop that holds the side band (None if no gain)."""
    h, w = setup.shape
    if h != w:
        return None
    need = math.ceil(2 * setup.passband_radius_cpp * (1 + edge) * h)
    m = need + (need % 2)
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1 and m % 2 == 0:
            break
        m += 2
    return m if m < h else None


def refocus_stack(field: Field, z_um: Any, setup: SetUp, *,
                  roi: tuple[int, int, int, int] | None = None,
                  chunk: int = 16, spectrum: torch.Tensor | None = None) -> torch.Tensor:
    """Refocus one field to many distances: one FFT of the field, one kernel per plane.

    Args:
        field: the demodulated field (its ``pixel_um`` is used).
        z_um: 1-D sequence of distances, um.
        roi: (row0, col0, rows, cols) kept of each plane; default the whole plane.
        spectrum: ``torch.fft.fft2(field.values)`` when the caller has it already (a search
            that refocuses one field plane by plane); computed here otherwise.

    Returns:
        complex64 (N, rows, cols).
    """
    zs = torch.as_tensor(np.asarray(z_um, dtype=np.float64))
    if zs.ndim != 1 or len(zs) == 0:
        raise ValueError("z_um must be a non-empty 1-D sequence")
    if field.values.ndim != 2:
        raise ValueError(f"refocus_stack takes one (H, W) field, got {field.shape}")
    h, w = field.values.shape
    r0, c0, rh, rw = roi if roi is not None else (0, 0, h, w)
    if r0 < 0 or c0 < 0 or rh < 8 or rw < 8 or r0 + rh > h or c0 + rw > w:
        raise ValueError(f"roi {roi} must lie inside the {h} x {w} field and be >= 8 x 8")
    spec = torch.fft.fft2(field.values) if spectrum is None else spectrum
    out = []
    for start in range(0, len(zs), chunk):
        kern = transfer_function((h, w), field.pixel_um, setup.wavelength_um,
                                 zs[start:start + chunk], device=spec.device)
        planes = torch.fft.ifft2(spec * kern)
        out.append(planes[:, r0:r0 + rh, c0:c0 + rw])
    return torch.cat(out)


def sharpness_curve(field: Field, z_um: Any, setup: SetUp, *, criterion: str =
                    "binary-coherence", roi: tuple[int, int, int, int] | None = None,
                    chunk: int = 16, spectrum: torch.Tensor | None = None) -> np.ndarray:
    """Criterion values (N,) over a list of refocus distances (``spectrum``: as for
    :func:`refocus_stack`)."""
    fn = _criterion(criterion)
    zs = np.asarray(z_um, dtype=np.float64)
    if spectrum is None:
        spectrum = torch.fft.fft2(field.values)
    scores = [fn(refocus_stack(field, zs[i:i + chunk], setup, roi=roi,
                               spectrum=spectrum)).cpu()
              for i in range(0, len(zs), chunk)]
    return torch.cat(scores).numpy()


def _criterion(name: str):
    if name not in CRITERIA:
        raise ValueError(f"unknown criterion {name!r}; choose one of {', '.join(CRITERIA)}")
    return CRITERIA[name]


def _default_roi(field: Field, setup: SetUp, z_max: float) -> tuple[int, int, int, int]:
    h, w = field.values.shape
    spread = z_max * setup.na / math.sqrt(1 - setup.na ** 2) / field.pixel_um
    m = int(min(max(4, math.ceil(spread)), min(h, w) // 4))
    return (m, m, h - 2 * m, w - 2 * m)


def autofocus(hologram: Any, setup: SetUp, *, z_range_um: tuple[float, float] = (-250.0, 250.0),
              step_um: float | None = None, criterion: str = "binary-coherence",
              roi: tuple[int, int, int, int] | None = None, crop: int | None | str = "auto",
              tol_um: float = 0.01, dot_model: bool = True, checked: bool = False,
              sigma: bool = False, refine_criterion: str | None = None) -> FocusResult:
    """Find the refocus distance of best focus of a hologram (or of a demodulated Field).

    1. Sweep ``z_range_um`` with ``step_um`` (default a quarter of the depth of field) and
       take the plane with the highest ``criterion``.
    2. Golden-section refinement of the criterion within one step either side.
    3. A parabola through five planes around the refined optimum gives the sub-step focus.

    Steps 2 and 3 use ``refine_criterion``; by default the criterion's robust variant where
    it has one: the clipped binary coherence (:func:`holopose.focus.criteria.
    binary_coherence_clipped`) for the default. Dust on relief dots pulled the unclipped focus
    0.18 um below the Talbot Z on average and up to 0.77 um on a frame with one large particle;
    clipped, 0.05 um and 0.25 um (``benchmarks/z_gap_scatter.py``).

    With the default criterion (binary coherence, see :mod:`holopose.focus.criteria`) the
    global maximum of the sweep is the true focus, not a Talbot self-image: a self-image
    re-phases only the periodic part of the pattern, never its code.

    With ``dot_model`` (the default) and a set-up whose dots have a core and a rim of different
    phase, the dots' own spectral phase is divided out first (:func:`holopose.focus.dots.
    flatten_dot_phase`, two FFTs): the focus is then the plane where the target looks like the
    set-up's dot model, not the plane a criterion for two-level targets prefers.

    ``checked``: the hologram has passed the input checks already (a float32 tensor from
    :func:`holopose.optics._checks.as_real_image`): they are not run again.

    ``sigma``: also measure the uncertainty (``sigma_z_um``): each quadrant of the field is
    refocused on its own within a depth of field of the focus, and the standard error of the
    four foci is the frame's (noise, the code in view, a tilt or a bowl of the target);
    four more golden-section searches, about a tenth of the sweep's cost.

    A window of the set-up's frame needs no origin here: the carrier is detected in the frame
    itself, which takes in the curvature's local slope (and the target's tilt), so the
    curvature removed about the window's centre leaves the field the full frame would give
    there (a shifted paraboloid is the paraboloid plus a ramp).
    """
    t0 = time.perf_counter()
    _criterion(criterion)  # both names checked before any work
    # The sweep only has to find the peak's step; the refinement, which sets the focus to a
    # fraction of it, uses the criterion's robust variant where it has one.
    criterion_refine = refine_criterion or _REFINE_WITH.get(criterion, criterion)
    fn = _criterion(criterion_refine)
    lo, hi = (float(z) for z in z_range_um)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"z_range_um must be (min, max) with min < max, got {z_range_um}")
    if isinstance(hologram, Field):
        field = hologram
    else:
        crop_size = crop
        if crop == "auto":
            h, w = np.shape(hologram)[-2:]
            # A non-square frame keeps its aspect ratio (one pixel pitch for both axes): the
            # smallest such grid that holds the side band.
            crop_size = (auto_crop(setup) if h == w else
                         sideband_crop_shape(setup, (h, w), reduction=8.0))
        field = demodulate(hologram, setup, crop=crop_size, checked=checked)
    if field.values.ndim != 2:
        raise ValueError("autofocus works on one frame at a time")
    if dot_model:
        field = flatten_dot_phase(field, setup)
    step = step_um if step_um is not None else setup.depth_of_field_um / 4
    if not step > 0:
        raise ValueError(f"step_um must be > 0, got {step_um}")
    roi = roi or _default_roi(field, setup, max(abs(lo), abs(hi)))
    sweep = np.arange(lo, hi + 0.5 * step, step)
    # One FFT of the field serves the sweep and every plane of the refinements.
    spec = torch.fft.fft2(field.values)
    scores = sharpness_curve(field, sweep, setup, criterion=criterion, roi=roi, spectrum=spec)
    evaluations = len(sweep)
    k = int(np.argmax(scores))

    z_best, best_score, n = _refine(field, spec, setup, fn, criterion_refine, roi,
                                    sweep[k] - step, sweep[k] + step, lo, hi, tol_um)
    evaluations += n
    sigma_z, quads = math.nan, ()
    if sigma:
        r0, c0, rh, rw = roi
        half = setup.depth_of_field_um / 2
        zq = []
        for qr in (r0, r0 + rh // 2):
            for qc in (c0, c0 + rw // 2):
                z_q, _, n = _refine(field, spec, setup, fn, criterion_refine,
                                    (qr, qc, rh // 2, rw // 2), z_best - half, z_best + half,
                                    lo, hi, max(tol_um, 0.02))
                zq.append(z_q)
                evaluations += n
        quads = tuple(zq)
        spread = float(np.std(zq, ddof=1) / math.sqrt(len(zq)))
        sigma_z = math.hypot(max(spread, CLASSICAL_SIGMA_FLOOR_UM),
                             setup.pattern.focus_sigma_um)
    return FocusResult(z_um=z_best, score=best_score, criterion=criterion,
                       sweep_z_um=sweep, sweep_scores=scores, evaluations=evaluations,
                       time_ms=(time.perf_counter() - t0) * 1e3, sigma_z_um=sigma_z,
                       quadrant_z_um=quads)


def _refine(field: Field, spec: torch.Tensor, setup: SetUp, fn: Any, criterion: str,
            roi: tuple[int, int, int, int], a: float, b: float, lo: float, hi: float,
            tol_um: float) -> tuple[float, float, int]:
    """Golden-section search of the criterion's maximum in [a, b] (clipped to [lo, hi]), then a
    parabola through five planes: (z, the criterion there, planes computed). ``spec``: the
    field's FFT."""
    def score(z: float) -> float:
        return float(fn(refocus_stack(field, [z], setup, roi=roi, spectrum=spec))[0])

    a, b = max(lo, a), min(hi, b)
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = score(c), score(d)
    evaluations = 2
    while b - a > tol_um:
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = score(c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = score(d)
        evaluations += 1
    z_best = 0.5 * (a + b)
    h = max(4 * tol_um, 0.05)
    zs = z_best + h * np.arange(-2, 3)
    local = sharpness_curve(field, zs, setup, criterion=criterion, roi=roi, spectrum=spec)
    evaluations += 5
    coef = np.polyfit(zs - z_best, local, 2)
    if coef[0] < 0:
        vertex = -coef[1] / (2 * coef[0])
        if abs(vertex) <= 2 * h:
            z_best += vertex
    return float(min(max(z_best, lo), hi)), float(np.max(local)), evaluations
