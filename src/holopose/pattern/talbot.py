"""The Talbot-phase Z fit: every branch in the allowed range, one answer, an honest sigma.

Each pair of opposite lattice lobes gives a phase sum s_i = A + 2 pi Z d_i (modulo 2 pi, with
the dot model's own phase taken out; :mod:`holopose.pattern.lobes`). Which multiple of 2 pi
each s_i carries depends on Z itself, so a fit started from one Z can end on another branch
than a fit started elsewhere: on the reference instrument's real frame, 112.44 and 108.11 um,
4.3 um apart, each with a 20-30 nm sigma. Here the answer does not depend on where the fit
starts:

1. **every branch**: chi^2(Z) = min_A sum_i w_i wrap(s_i - A - 2 pi Z d_i)^2 on a grid of Z
   over the allowed window (1 um steps: the steepest pair turns by 0.1 rad an um), with the
   fine and the code-period pairs alike;
2. each local minimum is refined (unwrap every pair against it, weighted least squares of
   (A, Z), twice) and the refined branches are ranked by chi^2;
3. the best is kept, the runner-up and its margin are reported: the margin is the chi^2 step
   to the runner-up in units of the best fit's chi^2 / dof (when that exceeds 1), so a poor
   model widens what counts as "told apart". Below :data:`AMBIGUITY_MARGIN` the two are not
   told apart: ``ambiguous`` is set and the sigma spans both.

The sigma: the noise sigma of the least-squares Z, times sqrt(chi^2 / dof) when above 1 (the
pairs scatter more than their noise says: the model lacks something). On simulated frames with
every real-frame effect and the dot model known, 100 % of the errors fall within 2 sigma
(``benchmarks/z_coverage.py``, 80 frames): the code-period pairs scatter a few times their
noise without moving Z much, so the scaled sigma errs on the safe side.

What the residuals cannot show: a dot model that is wrong in the way a relief dot is, a phase
that grows with |o|^2 like defocus itself, moves Z by microns and leaves residuals of
hundredths of a radian (0.006-0.02 rad for the simulated real dots, 5.5 um off). That part of
the uncertainty belongs to the dot model, not to the frame: ``PatternSpec.focus_sigma_um``,
which :class:`holopose.pattern.lobes.LobeMeter` adds to this fit's sigma.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TalbotFit", "fit_talbot_z", "AMBIGUITY_MARGIN", "GRID_STEP_UM"]

#: Grid step of the branch search, um (the steepest pair, the (1, 1) diagonal at 9 um and
#: 675 nm, turns by 0.105 rad an um: every branch's basin is many steps wide).
GRID_STEP_UM = 1.0
#: Margin (chi^2 step to the runner-up over max(1, chi^2 / dof)) below which two branches are
#: not told apart: 9 is a 3-sigma step for a fit that matches its noise.
AMBIGUITY_MARGIN = 9.0
#: Branches closer than this are one branch, um.
_SAME_BRANCH_UM = 0.5


def wrap_rad(x: np.ndarray | float) -> np.ndarray | float:
    """Phases wrapped into [-pi, pi) (also the lobe meter's)."""
    return np.remainder(np.asarray(x) + np.pi, 2 * np.pi) - np.pi


@dataclass(frozen=True)
class TalbotFit:
    """One Talbot-phase Z fit over the lobe pairs.

    Attributes:
        z_um: the best branch's Z, um.
        a_rad: its constant A (the pairs' common phase), rad.
        sigma_z_um: the reported 1-sigma, um: the noise sigma times sqrt(max(1, chi2_dof))
            and, when ``ambiguous``, at least the distance to the runner-up.
        sigma_noise_um: the 1-sigma from the lobes' noise alone, um.
        chi2: sum of the squared residuals over their noise variances.
        dof: pairs less the two fitted parameters.
        chi2_dof: chi2 / dof (NaN when dof is 0).
        residual_rad: RMS residual phase over the pairs, rad.
        residuals: per-pair residual, rad (the order of the input).
        unwrapped: per-pair phase sums unwrapped onto the best branch, rad.
        runner_up_um: the second best branch's Z, um (NaN when the window held one).
        runner_up_chi2: its chi2.
        margin: (runner-up chi2 - best chi2) / max(1, chi2_dof); inf when there is none.
        ambiguous: the margin is below :data:`AMBIGUITY_MARGIN`.
        branches: every refined branch, (z_um, chi2), best first.
    """

    z_um: float
    a_rad: float
    sigma_z_um: float
    sigma_noise_um: float
    chi2: float
    dof: int
    chi2_dof: float
    residual_rad: float
    residuals: np.ndarray = field(repr=False)
    unwrapped: np.ndarray = field(repr=False)
    runner_up_um: float = math.nan
    runner_up_chi2: float = math.nan
    margin: float = math.inf
    ambiguous: bool = False
    branches: tuple[tuple[float, float], ...] = ()

    @property
    def pairs(self) -> int:
        """Lobe pairs in the fit."""
        return len(self.residuals)


def _refine(s: np.ndarray, d: np.ndarray, w: np.ndarray, z: float, steps: int = 3
            ) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
    """Unwrap every pair against Z, fit (A, Z) by weighted least squares; ``steps`` times.

    Returns (Z, A, unwrapped sums, residuals, the 2 x 2 inverse normal matrix)."""
    x = 2 * np.pi * d
    # The weighted normal equations of s = A + x Z, solved in closed form (a 2 x 2 system:
    # what np.linalg.lstsq does, at a tenth of its cost on a tracked frame).
    sw_, sx, sxx = float(w.sum()), float(w @ x), float(w @ (x * x))
    det = sw_ * sxx - sx * sx
    if not det > 1e-9 * sw_ * sxx:     # Z coefficients all alike: the old least squares
        return _refine_lstsq(s, d, w, z, steps)
    cov = np.array([[sxx, -sx], [-sx, sw_]]) / det
    for _ in range(steps):
        a = float(np.angle(np.sum(w * np.exp(1j * (s - z * x)))))
        pred = a + z * x
        unwrapped = pred + wrap_rad(s - pred)
        wy, wxy = float(w @ unwrapped), float(w @ (x * unwrapped))
        a, z = (sxx * wy - sx * wxy) / det, (sw_ * wxy - sx * wy) / det
    res = unwrapped - (a + z * x)
    return z, a, unwrapped, res, cov


def _refine_lstsq(s: np.ndarray, d: np.ndarray, w: np.ndarray, z: float, steps: int
                  ) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_refine` by a least-squares solver (its minimum-norm answer when the pairs'
    Z coefficients are alike and the normal equations are singular)."""
    design = np.stack([np.ones(len(s)), 2 * np.pi * d], 1)
    sw = np.sqrt(w)
    for _ in range(steps):
        a = float(np.angle(np.sum(w * np.exp(1j * (s - 2 * np.pi * z * d)))))
        pred = a + 2 * np.pi * z * d
        unwrapped = pred + wrap_rad(s - pred)
        sol, *_ = np.linalg.lstsq(design * sw[:, None], unwrapped * sw, rcond=None)
        a, z = float(sol[0]), float(sol[1])
    res = unwrapped - design @ sol
    cov = np.linalg.pinv(design.T @ (design * w[:, None]))
    return z, a, unwrapped, res, cov


def _chi2_grid(s: np.ndarray, d: np.ndarray, w: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """chi^2 at each Z of ``zs`` with A at its weighted circular optimum."""
    ph = s[None, :] - 2 * np.pi * zs[:, None] * d[None, :]
    a = np.angle(np.sum(w[None, :] * np.exp(1j * ph), axis=1))
    return np.sum(w[None, :] * wrap_rad(ph - a[:, None]) ** 2, axis=1)


def fit_talbot_z(sums_rad: np.ndarray, d_per_um: np.ndarray, sigma_rad: np.ndarray, *,
                 window_um: tuple[float, float] | None = None, start_um: float | None = None,
                 ) -> TalbotFit:
    """Fit Z (um) to lobe-pair phase sums, on every branch the window holds.

    Args:
        sums_rad: (n,) pair phase sums, rad (any multiple of 2 pi).
        d_per_um: (n,) their Z coefficients d_i (s_i = A + 2 pi Z d_i), cycles per um of Z.
        sigma_rad: (n,) their 1-sigma from the lobes' noise, rad.
        window_um: (lo, hi), the Z range to search every branch of; branches refined to up to
            one grid step beyond it are kept.
        start_um: with no window, the fit is local: it starts from this Z (a tracked frame,
            whose previous Z lies well within a branch's basin) and only refines.

    Returns:
        :class:`TalbotFit`.

    Raises:
        ValueError: fewer than two pairs, shapes that differ, or neither a window nor a start.
    """
    s = np.asarray(sums_rad, dtype=np.float64).ravel()
    d = np.asarray(d_per_um, dtype=np.float64).ravel()
    sd = np.asarray(sigma_rad, dtype=np.float64).ravel()
    if not (len(s) == len(d) == len(sd)):
        raise ValueError(f"sums_rad, d_per_um and sigma_rad must have one length, got "
                         f"{len(s)}, {len(d)}, {len(sd)}")
    if len(s) < 2:
        raise ValueError(f"a Talbot fit needs at least two lobe pairs, got {len(s)}")
    if not np.all(sd > 0):
        raise ValueError("sigma_rad must be > 0 for every pair")
    w = 1.0 / sd ** 2
    if window_um is None:
        if start_um is None:
            raise ValueError("give window_um (search every branch) or start_um (local fit)")
        starts = [float(start_um)]
        lo, hi = -math.inf, math.inf
    else:
        lo, hi = (float(v) for v in window_um)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"window_um must be (lo, hi) with lo < hi, got {window_um}")
        n = max(3, int(math.ceil((hi - lo) / GRID_STEP_UM)) + 1)
        zs = np.linspace(lo, hi, n)
        chi = _chi2_grid(s, d, w, zs)
        # Local minima of the grid, the window's ends included (a branch whose minimum lies
        # just outside the window still has its lowest point there).
        left = np.concatenate([[np.inf], chi[:-1]])
        right = np.concatenate([chi[1:], [np.inf]])
        idx = np.flatnonzero((chi <= left) & (chi <= right))
        idx = idx[np.argsort(chi[idx])][:12]
        starts = [float(zs[i]) for i in idx]
    step = GRID_STEP_UM
    found: list[tuple[float, float, float, np.ndarray, np.ndarray, np.ndarray]] = []
    for z0 in starts:
        z, a, unwrapped, res, cov = _refine(s, d, w, z0)
        if not (lo - step <= z <= hi + step):
            continue
        chi2 = float(np.sum(w * res ** 2))
        if any(abs(z - f[0]) < _SAME_BRANCH_UM for f in found):
            continue
        found.append((z, a, chi2, unwrapped, res, cov))
    if not found:
        # Every refinement left the window: keep the grid's best point, refined in place.
        z, a, unwrapped, res, cov = _refine(s, d, w, starts[0], steps=1)
        found.append((z, a, float(np.sum(w * res ** 2)), unwrapped, res, cov))
    found.sort(key=lambda f: f[2])
    z, a, chi2, unwrapped, res, cov = found[0]
    dof = len(s) - 2
    chi2_dof = chi2 / dof if dof > 0 else math.nan
    scale = max(1.0, chi2_dof) if dof > 0 else 1.0
    sigma_noise = float(math.sqrt(cov[1, 1]))
    residual = float(np.sqrt(np.mean(res ** 2)))
    sigma = sigma_noise * math.sqrt(scale)
    runner_z = runner_chi2 = math.nan
    margin = math.inf
    if len(found) > 1:
        runner_z, runner_chi2 = found[1][0], found[1][2]
        margin = (runner_chi2 - chi2) / scale
    ambiguous = margin < AMBIGUITY_MARGIN
    if ambiguous:
        sigma = max(sigma, abs(runner_z - z))
    return TalbotFit(z_um=float(z), a_rad=float(a), sigma_z_um=float(sigma),
                     sigma_noise_um=sigma_noise, chi2=chi2, dof=dof, chi2_dof=float(chi2_dof),
                     residual_rad=residual, residuals=res, unwrapped=unwrapped,
                     runner_up_um=float(runner_z), runner_up_chi2=float(runner_chi2),
                     margin=float(margin), ambiguous=bool(ambiguous),
                     branches=tuple((float(f[0]), float(f[2])) for f in found))
