"""The pattern's lattice lobes read straight from the raw hologram: Z, fine X/Y and alpha.

Why this works. In an off-axis hologram the side band at carrier + f holds the object wave's
spectrum at f. The pattern is r = 1 + kappa D with D a real sum of dots on the lattice sites, so
its spectrum has lobes at f = t + n1 g1 + n2 g2 (t: the surface tilt, g1, g2: the lattice), and
defocus by -Z multiplies each lobe by exp(-i 2 pi Z kz(f)), kz = sqrt(1/lambda^2 - |f|^2).
For a pair of opposite lobes +-o (o = n1 g1 + n2 g2):

- the **sum** of their phases, S(o) = A + 2 pi Z d(o) with d(o) = 2 kz(t) - kz(t + o) - kz(t - o)
  (about lambda |o|^2), holds Z: the dot contrast, the reference phase and the code content
  (D real, so D^(-f) = conj D^(f)) enter only through A, common to every pair. Comparing pairs
  of different |o| removes A: Z from the Talbot phase, with no model of the target and no
  refocusing. The (1/3, 2/3) code-period lobes (the 3-site structure of the reference and
  coding lines) make it unambiguous over +-1 / (2 (d(2/3 g) - d(1/3 g))), +-180 um here; the
  fundamentals and diagonals then give the precision.
- the **difference** of their phases, refocused by Z, is 4 pi (o . position) / P: the fine
  position along each lattice vector, modulo P/2 (the code reading or the previous frame picks
  the branch).

Each lobe is a windowed DFT of the raw frame at one frequency, evaluated as two small matrix
products (cheaper than one FFT of the frame); the frequencies are refined by Newton steps on
the first moments, then fitted jointly by the lattice model. Nothing here refocuses or inverts
a full spectrum.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from holopose.optics._checks import as_real_image
from holopose.optics.setup import SetUp
from holopose.optics.wavefront import curvature_centre, curvature_phase_parts, pupil_phase
from holopose.pattern.decode import log_parabola_offset
from holopose.pattern.render import dot_phase
from holopose.pattern.talbot import fit_talbot_z, wrap_rad

__all__ = ["LobeMeter", "LobeMeasurement", "FINE_ORDERS", "CODE_ORDERS", "z_span_um"]

#: Lattice orders (n1, n2) of the fine lobes: the fundamentals and the diagonals, both signs.
FINE_ORDERS: tuple[tuple[float, float], ...] = (
    (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1))
#: The code-period lobes (one third and two thirds of a fundamental), both axes, both signs.
CODE_ORDERS: tuple[tuple[float, float], ...] = (
    (1 / 3, 0), (-1 / 3, 0), (2 / 3, 0), (-2 / 3, 0),
    (0, 1 / 3), (0, -1 / 3), (0, 2 / 3), (0, -2 / 3))

#: The code-period lobes a tracked frame needs (their phases give the position modulo three
#: periods).
TRACK_CODE_ORDERS: tuple[tuple[float, float], ...] = ((1 / 3, 0), (0, 1 / 3))

#: Lobes weaker than this many times the noise floor are not used.
MIN_SNR = 8.0


@dataclass(frozen=True)
class LobeMeasurement:
    """What the lobes of one frame say (hologram pixel units; phases at the centre pixel).

    Attributes:
        found: the lattice lobes were found with enough signal (``reason`` says why not).
        g: the lattice vectors (g1, g2), each (fx, fy) in cycles/px of the frame, right-handed
            (g1 x g2 > 0 with rows downwards); which one is pattern x is not known here.
        tilt_cpp: the object wave's DC offset from the carrier (the surface tilt), cycles/px.
        sigma_tilt_cpp: its 1-sigma from the lobes' noise, cycles/px (see
            :meth:`LobeMeter.tilt_sigma`).
        z_um: the refocus distance Z from the Talbot phases, um (NaN if not measured).
        sigma_z_um: its 1-sigma, um: the lobes' noise, the fit's misfit, the runner-up branch
            when ambiguous, and the dot model's own uncertainty (see ``sigma_z_noise_um``).
        z_coarse_um: Z from the code-period lobes alone (NaN when they were not used), um.
        theta: (theta1, theta2) = 2 pi (position along g1, g2) / P, rad, in (-pi, pi]: the
            fine position of the centre pixel in focus. The precise value comes from the pair
            differences (modulo pi); the branch, from ``single`` and ``constant_rad``. It
            assumes a dot whose Fourier coefficients at g and g1 + g2 have the same sign (any
            square dot; disc dots narrower than 0.6 P). Bright and dark dots differ by pi on
            both axes at once, which the code reading resolves.
        sigma_theta: their 1-sigma, rad.
        single: refocused phases of the +g1 and +g2 lobes minus the DC lobe's, rad: theta + K.
        constant_rad: K, from the g1, g2 and g1 + g2 lobes (s1 + s2 - s12), rad.
        snr: signal-to-noise ratio of the weakest fundamental lobe.
        residual_rad: RMS residual of the Z fit over the lobe pairs, rad (a consistency check).
        sigma_z_noise_um: the part of ``sigma_z_um`` from the lobes' noise alone, um; the
            reported ``sigma_z_um`` adds the misfit (times sqrt(chi^2 / dof) when above 1)
            and, when ``z_ambiguous``, spans the runner-up (:mod:`holopose.pattern.talbot`),
            and the set-up's dot-model term (``PatternSpec.focus_sigma_um``).
        sigma_z_fit_um: ``sigma_z_um`` without the dot-model term (the frame-to-frame part:
            the uncertainty of Z differences on one target), um.
        z_chi2_dof: chi^2 / dof of the Z fit against the lobes' noise (1 for a fit that
            matches its noise; NaN with two pairs).
        z_pairs: lobe pairs in the Z fit.
        z_runner_up_um: the second best Talbot branch in the searched range, um (NaN when
            there was none, or the fit was a tracked frame's local one).
        z_margin: its chi^2 margin over the best in units of max(1, chi^2 / dof).
        z_ambiguous: the two branches are not told apart (``z_margin`` below
            :data:`holopose.pattern.talbot.AMBIGUITY_MARGIN`): ``sigma_z_um`` spans both.
        code_single: refocused phases of the +g1/3 and +g2/3 code-period lobes minus the DC
            lobe's, rad: theta / 3 + K3, with K3 a constant of the target (the dot contrast
            and the 3-site structure of the reference and coding lines, a little of the code
            content in view); calibrated against an absolute position, they give the
            position modulo three periods (:class:`holopose.track.Tracker`'s period check).
            NaN unless the code lobes were measured.
        code_snr: signal-to-noise ratio of the weaker of those two lobes (0 when not measured).
        seconds: wall time of the measurement, s.
    """

    found: bool
    g: tuple[tuple[float, float], tuple[float, float]] = ((math.nan,) * 2, (math.nan,) * 2)
    tilt_cpp: tuple[float, float] = (math.nan, math.nan)
    sigma_tilt_cpp: tuple[float, float] = (math.nan, math.nan)
    z_um: float = math.nan
    sigma_z_um: float = math.nan
    z_coarse_um: float = math.nan
    theta: tuple[float, float] = (math.nan, math.nan)
    sigma_theta: tuple[float, float] = (math.nan, math.nan)
    single: tuple[float, float] = (math.nan, math.nan)
    constant_rad: float = math.nan
    snr: float = 0.0
    residual_rad: float = math.nan
    sigma_z_noise_um: float = math.nan
    sigma_z_fit_um: float = math.nan
    z_chi2_dof: float = math.nan
    z_pairs: int = 0
    z_runner_up_um: float = math.nan
    z_margin: float = math.inf
    z_ambiguous: bool = False
    code_single: tuple[float, float] = (math.nan, math.nan)
    code_snr: float = 0.0
    reason: str = ""
    seconds: float = 0.0
    details: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def ambiguity(self) -> str:
        """What a Z of two Talbot branches not told apart means for the user, in one line;
        "" when Z is one answer (the warning, note or pose note of every caller)."""
        if not (self.found and self.z_ambiguous):
            return ""
        return (f"Talbot Z ambiguous: the branches {self.z_um:.2f} and "
                f"{self.z_runner_up_um:.2f} um fit the lobes alike (margin {self.z_margin:.1f});"
                f" its sigma ({self.sigma_z_um:.2f} um) spans both: a narrower Z range, or the "
                f"classical Z, tells them apart")

    @property
    def period_px(self) -> float:
        """Mean apparent period of the two lattice vectors, px."""
        return 0.5 * sum(1.0 / math.hypot(*g) for g in self.g)


def z_span_um(setup: SetUp) -> float:
    """Half-width of the Z interval the code-period lobes measure without ambiguity, um."""
    f = 1.0 / setup.pattern.period_um
    lam = setup.wavelength_um

    def d(o: float) -> float:
        return 2 / lam - 2 * math.sqrt(1 / lam ** 2 - (o * f) ** 2)
    return 0.5 / (d(2 / 3) - d(1 / 3))


class LobeMeter:
    """Measures the lattice lobes of frames of one shape (precomputes the window and grids).

    Args:
        setup: the set-up (carrier, wavelength, pixel, pattern period).
        shape: (H, W) of the frames; default the set-up's.
        iterations: Newton steps on each lobe's frequency when no guess is given.
        origin_px: (row, col) of the frames' top-left pixel in the set-up's full frame, which
            places the set-up's curvature (default: frames centred on the full frame).
    """

    def __init__(self, setup: SetUp, shape: tuple[int, int] | None = None, *,
                 iterations: int = 3, origin_px: tuple[int, int] | None = None):
        if not isinstance(setup, SetUp):
            raise TypeError(f"setup must be a holopose.SetUp, got {type(setup).__name__}")
        h, w = tuple(shape) if shape is not None else setup.shape
        period_px = setup.pattern.period_um / setup.pixel_um
        if min(h, w) < 16 * period_px:
            raise ValueError(f"frames of {h} x {w} px hold fewer than 16 periods "
                             f"({period_px:.1f} px each): too few for the lattice lobes")
        self.setup = setup
        self.shape = (int(h), int(w))
        self.iterations = int(iterations)
        self.u = torch.arange(w, dtype=torch.float64) - w // 2
        self.v = torch.arange(h, dtype=torch.float64) - h // 2
        # cos^2 about the centre pixel, zero at the first row/column: symmetric about the
        # centre, so that a lobe's phase there does not depend on a small frequency error.
        wx = torch.cos(math.pi * self.u / w) ** 2
        wy = torch.cos(math.pi * self.v / h) ** 2
        self.window = (wy[:, None] * wx[None, :]).float()
        self._wx, self._wy = wx.float(), wy.double()
        # A curved set-up's side band is a chirp: each lobe's sum over the window then loses
        # most of its magnitude (the weak code-period lobes sink into the noise). The frame
        # times exp(-i psi) has a flat side band again; the zero order and the conjugate band,
        # far away in frequency, are spread further and do not matter.
        # The curvature's phase is separable, psi = psi_y(row) + psi_x(col): the lobe sums
        # take it into their DFT kernels (the frame stays real, no extra cost a frame), and
        # only the spectrum search builds the de-chirped frame (`dechirp`, on first use).
        self._psi_x = self._psi_y = None
        self._dechirp: torch.Tensor | None = None
        if setup.curvature_per_um:
            self._psi_y, self._psi_x = curvature_phase_parts(
                (h, w), setup.pixel_um, setup.wavelength_um, setup.curvature_per_um,
                centre_px=curvature_centre(setup, (h, w), origin_px))
        m0 = float(wx.sum() * wy.sum())
        self.m2 = (float((wx * self.u ** 2).sum() * wy.sum()) / m0,
                   float((wy * self.v ** 2).sum() * wx.sum()) / m0)
        # The same moments of the squared window: the noise of a windowed DFT's moments.
        w2x, w2y = wx ** 2, wy ** 2
        self.m2_noise = (float((w2x * self.u ** 2).sum() / w2x.sum()),
                         float((w2y * self.v ** 2).sum() / w2y.sum()))
        self.u32, self.v32 = self.u.float(), self.v.float()
        # Per set of measured orders: their index by rounded order, each pair's indices and
        # each order rounded (a tracked frame measures the same orders every time).
        self._order_tables: dict[bytes, tuple[dict, dict, dict]] = {}
        self.carrier = np.array(setup.carrier_cpp, dtype=np.float64)
        self.g_nominal = setup.pixel_um / setup.pattern.period_um
        # The DC (the specular wave) moves with the surface tilt, 2 tan(beta) / lambda: it is
        # searched wherever the fundamentals around it stay inside the pupil (about +-0.06 rad
        # on the default set-up), and at least +-0.4 of the lattice frequency from the carrier.
        self.dc_reach_cpp = max(0.4 * self.g_nominal,
                                setup.passband_radius_cpp - 1.1 * self.g_nominal)
        #: the largest tilt whose wave the DC search reaches, rad
        self.max_tilt_rad = math.atan(self.dc_reach_cpp * setup.wavelength_um
                                      / ((2 if setup.reflection else 1) * setup.pixel_um))
        self.noise_probes = self._noise_probes()
        self.dot_pair_phase = self._dot_pair_phases()
        # What a lean product (a tracked frame) reuses: the fine lobes' spatial variances and
        # the noise probes' powers of earlier frames, each refreshed in turn.
        self._lean: dict[str, Any] | None = None

    def _dot_pair_phases(self) -> dict[tuple[float, float], float]:
        """2 arg of the dot's spectrum at each lobe order: what a pair sum holds besides Z.

        Zero for every order when the dot is one uniform contrast (its spectrum is then real
        times one complex number, common to all pairs); a core and a rim of different phase
        make it depend on the order, which read as defocus would bias Z by microns.
        """
        pattern = self.setup.pattern
        orders = np.array(FINE_ORDERS + CODE_ORDERS, dtype=np.float64)
        # Against the DC's: a phase common to every pair goes into the fit's constant A.
        phase = dot_phase(pattern, self.setup.wavelength_um, orders[:, 0] / pattern.period_um,
                          orders[:, 1] / pattern.period_um, self.setup.reflection)
        return {tuple(np.round(o, 6)): float(wrap_rad(2 * r)) for o, r in zip(orders, phase)}

    @property
    def dechirp(self) -> torch.Tensor | None:
        """exp(-i psi) over the frame (complex64 (H, W)), psi the set-up's curvature phase
        (:func:`holopose.optics.wavefront.curvature_phase` at the frames' place); None for a
        flat set-up."""
        if self._psi_x is None:
            return None
        if self._dechirp is None:
            bend = self._psi_y[:, None] + self._psi_x[None, :]
            self._dechirp = torch.polar(torch.ones_like(bend), -bend).to(torch.complex64)
        return self._dechirp

    # ------------------------------------------------------------------ DFT machinery
    def _dft(self, wimg: torch.Tensor, f: np.ndarray, plain: np.ndarray | None = None,
             second: bool | int = True, *, raw: bool = False
             ) -> tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray]:
        """Windowed DFT of the frame, phase referenced to the centre pixel, in one product.

        Args:
            wimg: the windowed frame (H, W), real (a curved set-up's de-chirp is in the kernels).
            f: K frequencies (K, 2) = (fx, fy), cycles/px, with their moments.
            plain: J more frequencies (J, 2) without moments.
            second: also the second moments; an index q: Myy of every frequency (it needs
                no more columns) but Mxx of frequency q only (NaN elsewhere), a product about
                a fifth narrower.
            raw: ``wimg`` is the raw frame: the window (separable) and the mean's removal go
                into the kernels and the product's rows, and the mean comes from one more
                column of the product (ones, in the zero columns that pad it anyway), which
                spares four passes over the frame (a tracked frame).

        Returns:
            A (K,), the moments (Mx, My, Mxx, Myy) (K,) each -- sums of the windowed frame
            times u, v, u^2, v^2 (px from the centre) and the DFT kernel -- and A at ``plain``
            (J,) (complex128).
        """
        plain = np.zeros((0, 2)) if plain is None else plain
        k, j = len(f), len(plain)
        allf = np.concatenate([f, plain])
        fx = torch.from_numpy(np.ascontiguousarray(allf[:, 0]))
        fy = torch.from_numpy(np.ascontiguousarray(allf[:, 1]))
        ax = (-2 * math.pi) * fx[:, None] * self.u[None, :]
        ay = (-2 * math.pi) * fy[:, None] * self.v[None, :]
        if self._psi_x is not None:
            # the frame times exp(-i psi): psi's two parts go into the two kernels
            ax = ax - self._psi_x[None, :]
            ay = ay - self._psi_y[None, :]
        cx, sx = torch.cos(ax).float(), torch.sin(ax).float()
        u, u2 = self.u32, self.u32 * self.u32
        only = None if isinstance(second, bool) else int(second)
        xx = slice(None, k) if only is None else slice(only, only + 1)
        cols = [cx, sx, cx[:k] * u, sx[:k] * u, cx[xx] * u2, sx[xx] * u2]
        n = k + j
        kx = k if only is None else 1
        # Column blocks (cos, sin) of each sum: n, n, k, k, kx, kx wide.
        edges = np.cumsum([0, n, n, k, k, kx, kx])
        width = int(edges[-1])
        if raw:
            cols.append(torch.ones((1, cx.shape[1]), dtype=cx.dtype))   # the row sums
        # Zero columns up to a multiple of 8: MKL's single-thread product is slower on a
        # ragged last tile (44 columns took 1.8 ms, 48 columns 1.4 ms, on 1024 x 1024).
        pad = -(width + int(raw)) % 8
        if pad:
            cols.append(torch.zeros((pad, cx.shape[1]), dtype=cx.dtype))
        kernel = torch.cat(cols, 0)
        if raw:
            kernel[:width] *= self._wx
        kernel = kernel.T.contiguous()
        if not raw:
            rows = (wimg @ kernel)[:, :width].double()                 # (H, 2(K+J) + 4K)
        else:
            product = (wimg @ kernel).double()
            mean = float(product[:, width].sum()) / wimg.numel()
            rows = (product[:, :width] - mean * kernel[:, :width].sum(0).double()) \
                * self._wy[:, None]

        def block(b: int) -> torch.Tensor:
            (c0, c1), (s0, s1) = edges[2 * b:2 * b + 2], edges[2 * b + 1:2 * b + 3]
            return torch.complex(rows[:, c0:c1], rows[:, s0:s1])
        ey = torch.complex(torch.cos(ay), torch.sin(ay)).T             # (H, K+J)
        r = block(0)
        a = (ey * r).sum(0).numpy()
        ru, ruu = block(1), block(2)
        v = self.v[:, None]
        eyk, rk = ey[:, :k], r[:, :k]
        mxx = (ey[:, xx] * ruu).sum(0).numpy()
        if only is not None:
            mxx = np.where(np.arange(k) == only, mxx[0], np.nan + 0j)
        moments = ((eyk * ru).sum(0).numpy(), (eyk * v * rk).sum(0).numpy(), mxx,
                   (eyk * v * v * rk).sum(0).numpy())
        return a[:k], moments, a[k:]

    def _noise_probes(self) -> np.ndarray:
        """A few frequencies that hold no signal: far from DC's autocorrelation disc, from both
        side bands and from the Nyquist edges."""
        r = self.setup.passband_radius_cpp
        c = self.carrier
        pts = []
        for fx in np.linspace(-0.45, 0.45, 19):
            for fy in np.linspace(-0.45, 0.45, 19):
                p = np.array([fx, fy])
                if (np.hypot(*p) > 2 * r + 0.04 and np.hypot(*(p - c)) > r + 0.04
                        and np.hypot(*(p + c)) > r + 0.04):
                    pts.append(p)
        pts = np.array(pts) if pts else np.zeros((0, 2))
        if len(pts) > 6:
            pts = pts[np.linspace(0, len(pts) - 1, 6).astype(int)]
        return pts

    # ------------------------------------------------------------------ lattice search
    def _search_grid(self) -> None:
        """The block of FFT bins around the carrier that can hold the DC and the fundamentals."""
        h, w = self.shape
        g0 = self.g_nominal
        reach = self.dc_reach_cpp + 1.1 * g0 + 2.0 / min(h, w)
        ry, rx = int(math.ceil(reach * h)), int(math.ceil(reach * w))
        ky, kx = round(self.carrier[1] * h), round(self.carrier[0] * w)
        rows = torch.arange(ky - ry, ky + ry + 1)
        cols = torch.arange(kx - rx, kx + rx + 1)
        # rfft2 keeps the half plane fx >= 0; use it when the block lies in it.
        self._half = bool(cols.min() >= 0 and cols.max() <= w // 2)
        self._rows = rows % h
        self._cols = cols if self._half else cols % w
        self._bin_fy = (rows.double() / h).reshape(-1, 1)
        self._bin_fx = (cols.double() / w).reshape(1, -1)

    def _subbin(self, mag: torch.Tensor, r: int, c: int) -> np.ndarray:
        """Sub-bin offset (fx, fy) of a peak, cycles/px: parabolas through log magnitudes."""
        h, w = self.shape
        out = np.zeros(2)
        for axis, (n, size) in enumerate(((c, w), (r, h))):
            lim = mag.shape[1 - axis]
            if not 0 < n < lim - 1:
                continue
            trio = [float(mag[r, n + k]) if axis == 0 else float(mag[n + k, c]) for k in
                    (-1, 0, 1)]
            out[axis] = log_parabola_offset(*trio) / size
        return out

    def _search(self, wimg: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
        """Integer-bin estimates of the DC (carrier + tilt) and the two lattice vectors."""
        if not hasattr(self, "_rows"):
            self._search_grid()
        if self._half and not wimg.is_complex():
            mag = torch.fft.rfft2(wimg)[self._rows][:, self._cols].abs().double()
        else:
            mag = torch.fft.fft2(wimg)[self._rows][:, self._cols % self.shape[1]].abs().double()
        fx, fy = self._bin_fx, self._bin_fy
        g0 = self.g_nominal
        rad = torch.sqrt((fx - self.carrier[0]) ** 2 + (fy - self.carrier[1]) ** 2)
        zero = torch.zeros_like(mag)
        cols = mag.shape[1]
        r, c = divmod(int(torch.argmax(torch.where(rad <= self.dc_reach_cpp, mag, zero))), cols)
        dc = np.array([float(fx[0, c]), float(fy[r, 0])]) + self._subbin(mag, r, c)
        dx, dy = (fx - dc[0]).expand_as(mag), (fy - dc[1]).expand_as(mag)
        rr = torch.sqrt(dx ** 2 + dy ** 2)
        masked = torch.where((rr >= 0.9 * g0) & (rr <= 1.1 * g0), mag, zero)
        r1, c1 = divmod(int(torch.argmax(masked)), cols)
        v1 = np.array([float(dx[r1, c1]), float(dy[r1, c1])]) + self._subbin(mag, r1, c1)
        a1 = math.atan2(v1[1], v1[0])
        dang = torch.remainder(torch.atan2(dy, dx) - a1 + math.pi / 2, math.pi) - math.pi / 2
        masked2 = torch.where(dang.abs() > math.radians(60), masked, zero)
        if float(masked2.max()) <= 0:
            return "no second lattice lobe"
        r2, c2 = divmod(int(torch.argmax(masked2)), cols)
        v2 = np.array([float(dx[r2, c2]), float(dy[r2, c2])]) + self._subbin(mag, r2, c2)
        if v1[0] * v2[1] - v1[1] * v2[0] < 0:
            v2 = -v2
        return dc, v1, v2

    # ------------------------------------------------------------------ measurement
    def measure(self, hologram: Any, *, lattice: tuple[Any, Any, Any] | None = None,
                z_prior_um: float | None = None, iterations: int | None = None,
                code_lobes: bool | None = None,
                z_range_um: tuple[float, float] | None = None,
                code_phases: bool = False) -> LobeMeasurement:
        """Measure the lobes of one frame.

        Args:
            hologram: raw frame (H, W) of the meter's shape, DN (numpy or torch).
            lattice: a guess (g1, g2, tilt_cpp) from the previous frame (cycles/px); it keeps
                the labelling of g1 and g2. None searches the spectrum (one FFT).
            z_prior_um: Z expected (the previous frame's), um; it picks the Talbot branch. None
                measures Z absolutely from the code-period lobes (over +-z_span_um).
            iterations: Newton steps on the frequencies, at least 1 (default: 1 with a guess,
                else the meter's ``iterations``, more until the lattice converges). Each costs
                one matrix product; the phases are then moved to the fitted frequencies to
                first order.
            code_lobes: use the code-period lobes (default: when no ``lattice`` guess is given,
                i.e. for every search from scratch). With them, every Talbot branch within
                +-``z_span_um`` of the prior (of 0 without one) and inside ``z_range_um`` is
                fitted over all pairs and the best kept (:func:`holopose.pattern.talbot.
                fit_talbot_z`: runner-up, margin, ``z_ambiguous``); without them the fit
                refines from the prior only (a tracked frame).
            z_range_um: (lo, hi), where the target may be, um: limits the branch search.
            code_phases: also measure the +g1/3 and +g2/3 code-period lobes' phases
                (``code_single``) without using them for Z; with a ``lattice`` guess they
                come from the same matrix product (a tracker's period check).
        """
        t0 = time.perf_counter()
        img = as_real_image(hologram)
        return self._measure(img, t0, lattice, z_prior_um, iterations, code_lobes,
                             z_range_um=z_range_um, code_phases=code_phases)

    def _measure(self, img: torch.Tensor, t0: float, lattice: tuple[Any, Any, Any] | None,
                 z_prior_um: float | None, iterations: int | None, code_lobes: bool | None,
                 *, z_range_um: tuple[float, float] | None = None,
                 code_phases: bool = False, lean: bool = False) -> LobeMeasurement:
        """:meth:`measure` on a frame already checked and converted (float32 (H, W)).

        ``lean`` (a tracked frame: a lattice guess, one step, ``code_phases``): a product
        about half as wide. Only the two code-period lobes whose phases a tracker uses are
        measured; of the noise probes one a frame, in turn, the noise floor being the mean
        power of the latest value of each; of the fine lobes' x variances (the Newton step's
        scale) one a frame, in turn, the others kept from earlier frames (the y variances
        cost nothing and are all measured). A frame measured without ``lean`` sets all of
        them; until one has, ``lean`` is ignored.
        """
        if tuple(img.shape) != self.shape:
            raise ValueError(f"the frame is {img.shape[0]} x {img.shape[1]} px, this meter "
                             f"measures {self.shape[0]} x {self.shape[1]} px frames")
        if lattice is None:
            wimg = (img - img.mean()) * self.window
            chirp = self.dechirp
            found = self._search(wimg if chirp is None else wimg * chirp)
            if isinstance(found, str):
                return LobeMeasurement(False, reason=found, seconds=time.perf_counter() - t0)
            dc, g1, g2 = found
            tilt = dc - self.carrier
            steps = self.iterations if iterations is None else iterations
        else:
            g1, g2, tilt = (np.asarray(x, dtype=np.float64) for x in lattice)
            steps = 1 if iterations is None else iterations
        use_code = (lattice is None) if code_lobes is None else bool(code_lobes)
        steps = max(1, int(steps))   # one product is needed for the phases anyway
        # code_phases: the code lobes' phases are wanted (a tracker's period check) but not
        # their Z; with a lattice guess they come from the same single product.
        early_code = lattice is not None and code_phases and not use_code

        fine = np.array(((0, 0),) + FINE_ORDERS, dtype=np.float64)
        code = np.array(CODE_ORDERS) if (use_code or code_phases) else np.zeros((0, 2))
        state = self._lean
        lean = (lean and early_code and steps == 1 and state is not None
                and len(state["var"]) == len(fine) and len(self.noise_probes) > 0)
        if lean:
            code = np.array(TRACK_CODE_ORDERS, dtype=np.float64)
            turn_lobe = state["turn"] % len(fine)
            turn_probe = state["turn"] % len(self.noise_probes)
            state["turn"] += 1
        if lattice is not None:
            # A lean product takes the raw frame (the window in its kernels).
            wimg = img if lean else (img - img.mean()) * self.window
        it = 0
        while it < steps:
            it += 1
            f = self.carrier + tilt + fine[:, :1] * g1 + fine[:, 1:] * g2
            # A tracked frame (one step) gets everything from this one product; a search
            # evaluates the code lobes and the noise once, after it has converged.
            plain = self.noise_probes if lattice is not None and not len(code) else None
            if early_code:
                probes = (self.noise_probes[turn_probe:turn_probe + 1] if lean
                          else self.noise_probes)
                plain = np.concatenate([self.carrier + tilt + code[:, :1] * g1
                                        + code[:, 1:] * g2, probes])
            a, (mx, my, mxx, myy), a_plain = self._dft(
                wimg, f, plain, second=turn_lobe if lean else True, raw=lean)
            # Newton on the phase of the lobe: Im(M/A) = 2 pi delta var, var the lobe's own
            # spatial variance (window times illumination times pattern), not the window's.
            cx, cy = mx / a, my / a
            var = np.stack([(mxx / a).real - cx.real ** 2, (myy / a).real - cy.real ** 2], 1)
            if lean:
                var[:, 0] = np.where(np.arange(len(fine)) == turn_lobe, var[:, 0],
                                     state["var"][:, 0])
            var = np.clip(var, 0.05 * np.array(self.m2), 2 * np.array(self.m2))
            step = np.stack([cx.imag, cy.imag], 1) / (2 * np.pi * var)
            step = np.clip(step, -2e-3, 2e-3)
            before = np.concatenate([g1, g2, tilt])
            g1, g2, dc = self._fit_lattice(f + step, fine, np.abs(a) ** 2)
            tilt = dc - self.carrier
            # From a search go on until the lattice stops moving. (Each lobe's own peak sits
            # a little off the lattice -- the code, the envelope -- so the per-lobe steps
            # do not vanish; the fitted lattice does converge.)
            change = float(np.abs(np.concatenate([g1, g2, tilt]) - before).max())
            if lattice is None and it == steps and steps < 2 * self.iterations \
                    and change > 1e-6:
                steps += 1
        # The fine lobes at the fitted lattice, to first order from the moments (the step is
        # a small fraction of a bin): A(f + d) = A(f) - 2 pi i (Mx dx + My dy).
        f_new = self.carrier + tilt + fine[:, :1] * g1 + fine[:, 1:] * g2
        d = f_new - f
        a = a - 2j * np.pi * (mx * d[:, 0] + my * d[:, 1])
        f = f_new
        fc = self.carrier + tilt + code[:, :1] * g1 + code[:, 1:] * g2
        if not len(a_plain):
            _, _, a_plain = self._dft(wimg, np.zeros((0, 2)),
                                      np.concatenate([fc, self.noise_probes]))
        orders = np.concatenate([fine, code])
        a = np.concatenate([a, a_plain[:len(code)]])
        f = np.concatenate([f, fc])
        probes = a_plain[len(code):]
        if lean:
            state["power"][turn_probe] = float(np.abs(probes[0]) ** 2)
            state["var"] = var
            noise = float(np.sqrt(np.mean(state["power"])))
        else:
            noise = float(np.sqrt(np.mean(np.abs(probes) ** 2))) if len(probes) else math.nan
            if len(probes) == len(self.noise_probes) and len(probes):
                self._lean = {"var": var, "power": np.abs(probes) ** 2,
                              "turn": 0 if state is None else state["turn"]}
        mag = np.abs(a)
        snr = mag / noise if math.isfinite(noise) and noise > 0 else np.full_like(mag, np.inf)
        fund_snr = float(snr[1:5].min())
        details = {"orders": orders, "amplitude": a, "noise": noise, "freq_cpp": f}
        base = dict(g=(tuple(g1), tuple(g2)), tilt_cpp=tuple(tilt), snr=fund_snr,
                    sigma_tilt_cpp=self.tilt_sigma(np.abs(a[:len(fine)]), fine, noise),
                    details=details)
        period = 1 / math.hypot(*g1)
        nominal = 1 / self.g_nominal
        if not (fund_snr >= MIN_SNR):
            return LobeMeasurement(False, reason=f"no lattice: its lobes are {fund_snr:.1f} "
                                   f"times the noise (need {MIN_SNR:g}); no pattern in view, "
                                   f"or a target tilted by more than about "
                                   f"{self.max_tilt_rad:.2f} rad, which sends its reflected "
                                   f"wave out of the objective",
                                   seconds=time.perf_counter() - t0, **base)
        if abs(period / nominal - 1) > 0.05:
            return LobeMeasurement(False, reason=f"the lattice period is {period:.2f} px, not "
                                   f"the expected {nominal:.2f} px", seconds=time.perf_counter()
                                   - t0, **base)

        phase = np.angle(a)
        sig = np.where(snr > 0, 1.0 / (np.sqrt(2) * snr), np.inf)   # phase noise per lobe
        obj = (f - self.carrier) / self.setup.pixel_um              # cycles/um
        phase = phase - self.pupil_phase_at(obj)
        lam = self.setup.wavelength_um
        kz = np.sqrt(np.clip(1 / lam ** 2 - (obj ** 2).sum(1), 0, None)) - 1 / lam
        table = self._order_tables.get(orders.tobytes())
        if table is None:
            table = ({tuple(np.round(o, 6)): i for i, o in enumerate(orders)}, {}, {})
            self._order_tables[orders.tobytes()] = table
        index, pairs_of, rounded_of = table

        def rounded(o: tuple[float, float]) -> tuple[float, float]:
            got = rounded_of.get(o)
            if got is None:
                got = rounded_of[o] = tuple(np.round(o, 6))
            return got

        def pair(o: tuple[float, float]) -> tuple[int, int]:
            got = pairs_of.get(o)
            if got is None:
                got = pairs_of[o] = (index[rounded(o)], index[rounded((-o[0], -o[1]))])
            return got

        # Pair sums: S = A + 2 pi Z d, d = 2 kz(t) - kz(t + o) - kz(t - o).
        positive = [o for o in map(tuple, orders) if (o[0] > 0 or (o[0] == 0 and o[1] > 0))]
        rows, lobe_pairs = [], []
        for o in positive:
            if not use_code and (abs(o[0]) % 1 > 1e-6 or abs(o[1]) % 1 > 1e-6):
                continue    # measured for their phases only (code_phases)
            i, j = pair(o)
            if snr[i] < MIN_SNR or snr[j] < MIN_SNR:
                continue
            lobe_pairs.append((i, j))
            rows.append((phase[i] + phase[j] - self.dot_pair_phase.get(rounded(o), 0.0),
                         2 * kz[0] - kz[i] - kz[j],
                         math.hypot(sig[i], sig[j]), o))
        s = np.array([r[0] for r in rows])
        d = np.array([r[1] for r in rows])
        sd = np.array([r[2] for r in rows])
        is_code = np.array([abs(r[3][0]) % 1 > 1e-6 or abs(r[3][1]) % 1 > 1e-6 for r in rows])
        if len(rows) - int(is_code.sum()) < 2:
            return LobeMeasurement(False, reason="Z unknown: fewer than two fine lobe pairs "
                                   "above the noise", seconds=time.perf_counter() - t0, **base)

        z_coarse = self._coarse_z(rows) if is_code.sum() >= 2 else math.nan
        span = z_span_um(self.setup)
        if use_code:
            # Every branch the allowed range holds, scored over all pairs: the answer does
            # not depend on where a fit would have started.
            centre = 0.0 if z_prior_um is None else float(z_prior_um)
            lo, hi = centre - span, centre + span
            if z_range_um is not None:
                lo, hi = max(lo, float(z_range_um[0])), min(hi, float(z_range_um[1]))
                if not lo < hi:
                    return LobeMeasurement(False, reason=f"Z unknown: the range {z_range_um} "
                                           f"um lies more than the Talbot span "
                                           f"{span:.0f} um from the prior {centre:.1f} um",
                                           seconds=time.perf_counter() - t0, **base)
            fit = fit_talbot_z(s, d, sd, window_um=(lo, hi))
        elif z_prior_um is not None:
            fit = fit_talbot_z(s, d, sd, start_um=float(z_prior_um))
        else:
            return LobeMeasurement(False, reason="Z unknown: no prior and the code-period "
                                   "lobes not used", seconds=time.perf_counter() - t0, **base)
        fit_z, fit_a, res, unwrapped = fit.z_um, fit.a_rad, fit.residuals, fit.unwrapped
        # The dot model's own uncertainty: common to every frame, part of every absolute Z.
        sigma_z = math.hypot(fit.sigma_z_um, self.setup.pattern.focus_sigma_um)
        residual = fit.residual_rad

        # Refocused phases, then the fine position from the pair differences.
        psi = phase + 2 * np.pi * fit_z * kz
        half, sigma_theta = self._positions(psi, sig, pair)
        # Single-sided phases against the DC lobe: theta + K, with K (the dot contrast against
        # the background, the fill) the same for g1, g2 and g1 + g2, so that K itself is
        # s1 + s2 - s12 and each theta is known modulo 2 pi, not only modulo pi.
        s1, s2, s12 = (float(wrap_rad(psi[pair(o)[0]] - psi[0])) for o in ((1, 0), (0, 1), (1, 1)))
        constant = float(wrap_rad(s1 + s2 - s12))
        theta = tuple(float(wrap_rad(h + math.pi
                                     * round(float(wrap_rad(s - constant - h)) / math.pi)))
                      for h, s in zip(half, (s1, s2)))
        single = (s1, s2)
        code_single, code_snr = (math.nan, math.nan), 0.0
        if code_phases and len(code):
            i1, i2 = index[(round(1 / 3, 6), 0.0)], index[(0.0, round(1 / 3, 6))]
            code_single = (float(wrap_rad(psi[i1] - psi[0])), float(wrap_rad(psi[i2] - psi[0])))
            code_snr = float(min(snr[i1], snr[i2]))
        ij = np.array(lobe_pairs)
        details.update(z_fit_rows=len(rows), pair_sum_residuals=res, talbot_fit=fit, pairs={
            "order": np.array([r[3] for r in rows]), "sum": unwrapped, "d": d, "sigma": sd,
            "f_plus_cpum": obj[ij[:, 0]], "f_minus_cpum": obj[ij[:, 1]], "a": fit_a,
            "z": fit_z})
        return LobeMeasurement(True, z_um=fit_z, sigma_z_um=sigma_z, z_coarse_um=z_coarse,
                               theta=theta, sigma_theta=sigma_theta, single=single,
                               constant_rad=constant, residual_rad=residual,
                               sigma_z_noise_um=fit.sigma_noise_um,
                               sigma_z_fit_um=fit.sigma_z_um, z_chi2_dof=fit.chi2_dof,
                               z_pairs=fit.pairs, z_runner_up_um=fit.runner_up_um,
                               z_margin=fit.margin, z_ambiguous=fit.ambiguous,
                               code_single=code_single, code_snr=code_snr,
                               seconds=time.perf_counter() - t0, **base)

    def pupil_phase_at(self, obj_cpum: np.ndarray) -> np.ndarray | float:
        """The set-up's pupil phase (rad) at lobes of object frequencies ``obj_cpum`` (K, 2),
        cycles/um; 0 without aberrations. Each lobe passed the pupil at its own frequency:
        taken out, the pair sums hold only the defocus (and the dots)."""
        s = self.setup
        if not s.aberrations.any:
            return 0.0
        return pupil_phase(torch.from_numpy(obj_cpum[:, 0]), torch.from_numpy(obj_cpum[:, 1]),
                           s.aberrations, s.na, s.wavelength_um).numpy()

    def tilt_sigma(self, magnitude: np.ndarray, orders: np.ndarray, noise: float
                   ) -> tuple[float, float]:
        """1-sigma of the fitted DC frequency (carrier + tilt), cycles/px, per axis.

        A windowed DFT's frequency from its first moment (the Newton step of ``_measure``) has
        the noise sigma_n sqrt(sum w^2 u^2 / 2) / (|A| 2 pi m2) per axis, sigma_n the pixel
        noise (the noise probes' RMS over sqrt(sum w^2)); the lattice fit combines the lobes
        by weighted least squares, whose intercept's variance is the [0, 0] entry of
        (D^T W D)^-1 with W the lobes' inverse variances.
        """
        if not (math.isfinite(noise) and noise > 0) or not np.all(magnitude > 0):
            return (math.nan, math.nan)
        design = np.stack([np.ones(len(orders)), orders[:, 0], orders[:, 1]], 1)
        # The axes differ by a common factor of every lobe's sigma: one inverse serves both.
        normal = design.T @ (design * magnitude[:, None] ** 2)
        try:
            unit = float(np.linalg.inv(normal)[0, 0])
        except np.linalg.LinAlgError:
            unit = float(np.linalg.pinv(normal)[0, 0])
        out = [noise * math.sqrt(m2n / 2) / (2 * math.pi * m2) * math.sqrt(max(unit, 0.0))
               for m2, m2n in zip(self.m2, self.m2_noise)]
        return (out[0], out[1])

    @staticmethod
    def _fit_lattice(f: np.ndarray, orders: np.ndarray, weight: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Weighted least squares of f = carrier + t + n1 g1 + n2 g2 (per axis)."""
        design = np.stack([np.ones(len(orders)), orders[:, 0], orders[:, 1]], 1)
        w = (weight / weight.max())[:, None]
        # The normal equations (3 x 3): a tenth of lstsq's cost; lstsq where they are
        # ill-conditioned (lobes too weak to fix the lattice).
        normal = design.T @ (design * w)
        if np.linalg.det(normal) > 1e-10 * float(np.prod(np.diag(normal))):
            sol = np.linalg.solve(normal, design.T @ (f * w))            # (3, 2)
        else:
            sw = np.sqrt(w)
            sol, *_ = np.linalg.lstsq(design * sw, f * sw, rcond=None)
        return sol[1], sol[2], sol[0]   # g1, g2, and carrier + tilt

    def _coarse_z(self, rows: list) -> float:
        """Z from the 2/3 - 1/3 code-period pair sums of each axis (A cancels), um."""
        by = {r[3]: r for r in rows}
        zs, ws = [], []
        for one, two in (((1 / 3, 0), (2 / 3, 0)), ((0, 1 / 3), (0, 2 / 3))):
            k1 = next((k for k in by if np.allclose(k, one)), None)
            k2 = next((k for k in by if np.allclose(k, two)), None)
            if k1 is None or k2 is None:
                continue
            ds = wrap_rad(by[k2][0] - by[k1][0])
            dd = by[k2][1] - by[k1][1]
            zs.append(float(ds) / (2 * np.pi * dd))
            ws.append(1 / (by[k1][2] ** 2 + by[k2][2] ** 2))
        if not zs:
            return math.nan
        if len(zs) == 2 and abs(zs[0] - zs[1]) > 10.0:
            return math.nan
        return float(np.average(zs, weights=ws))

    @staticmethod
    def _positions(psi: np.ndarray, sig: np.ndarray, pair) -> tuple[tuple[float, float],
                                                                     tuple[float, float]]:
        """theta1, theta2 (mod pi) from the refocused pair differences of the fine lobes."""
        # Each pair difference is 2 (n1 theta1 + n2 theta2) modulo 2 pi.
        obs = []
        for o in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i, j = pair(o)
            obs.append((o, float(wrap_rad(psi[i] - psi[j])), math.hypot(sig[i], sig[j])))
        t1 = obs[0][1] / 2
        t2 = obs[1][1] / 2
        design, values, wts = [], [], []
        for (n1, n2), dphi, s in obs:
            pred = 2 * (n1 * t1 + n2 * t2)
            values.append(pred + float(wrap_rad(dphi - pred)))
            design.append((2 * n1, 2 * n2))
            wts.append(1 / s ** 2 if s > 0 else 0.0)
        design_a, values_a, w = np.array(design, float), np.array(values), np.array(wts)
        # Weighted least squares through the normal equations, whose inverse is wanted anyway.
        cov = np.linalg.inv(design_a.T @ (design_a * w[:, None]))
        sol = cov @ (design_a.T @ (w * values_a))
        theta = tuple(float(math.remainder(x, math.pi)) for x in sol)
        return theta, (float(math.sqrt(cov[0, 0])), float(math.sqrt(cov[1, 1])))
