"""The decoder's absolute part: per-site thumbnails at the lattice positions, the 3 x 3 residue
cell that orients them, and the soft code bits of each axis with their best code position and
its doubt.

Part of :func:`holopose.pattern.decode.decode_pattern` (see its module for the method).
"""
from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch

from holopose.pattern.code import code_stream
from holopose.pattern.lattice import Lattice

__all__ = ["min_view_periods", "VISIBLE_RUN", "BIT_OUTLIER_FLOOR", "BIT_OUTLIER_PER_WEAK_BIT",
           "WEAK_BIT"]


#: Expected dot presence by (row residue, column residue) mod 3, with 1/2 for a coding residue
#: (a code bit of unknown value).
_CELL_TEMPLATE = np.array([[0.0, 0.5, 1.0],
                           [0.5, 0.25, 0.5],
                           [1.0, 0.5, 1.0]])


def min_view_periods(code_bits: int) -> int:
    """Pattern periods the shorter side of a view must span for the code to be read: 3(N+1)
    (N + 1 bits of 3 sites each on each axis)."""
    return 3 * (code_bits + 1)


# --------------------------------------------------------------------------- thumbnail
_DOT_OFFSETS = [(0.0, 0.0), (-0.125, 0.0), (0.125, 0.0), (0.0, -0.125), (0.0, 0.125)]
_RING_OFFSETS = [(a, b) for a in (-0.5, 0.0, 0.5) for b in (-0.5, 0.0, 0.5) if (a, b) != (0, 0)]


def _curved_positions(mat: np.ndarray, curvature: Any, b0: np.ndarray, b1: np.ndarray,
                      du: np.ndarray, dv: np.ndarray, steps: int = 3
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets (du, dv) where the lattice coordinates, g_k . (du, dv) + q_k(du, dv) / 2 pi
    (q_k the quadratic phase terms of lobe k, :attr:`Lattice.curvature`), reach (b0, b1) (the
    centre-relative cycles): Newton's method from the affine answer (du, dv)."""
    (a1, e1, f1), (a2, e2, f2) = (tuple(v / (2 * math.pi) for v in q) for q in curvature)
    for _ in range(steps):
        r0 = mat[0, 0] * du + mat[0, 1] * dv + a1 * du * du + e1 * du * dv + f1 * dv * dv - b0
        r1 = mat[1, 0] * du + mat[1, 1] * dv + a2 * du * du + e2 * du * dv + f2 * dv * dv - b1
        j00 = mat[0, 0] + 2 * a1 * du + e1 * dv
        j01 = mat[0, 1] + e1 * du + 2 * f1 * dv
        j10 = mat[1, 0] + 2 * a2 * du + e2 * dv
        j11 = mat[1, 1] + e2 * du + 2 * f2 * dv
        det = j00 * j11 - j01 * j10
        du = du - (j11 * r0 - j01 * r1) / det
        dv = dv - (-j10 * r0 + j00 * r1) / det
    return du, dv


def _thumbnails(image: torch.Tensor, lat: Lattice, phase_sets: list[tuple[float, float]],
                signs: list[int]) -> list[tuple[np.ndarray, int, int]]:
    """Per-site contrast thumbnails, one per (phases, sign) hypothesis, sampled in one pass.

    T[n, m] = sign * (mean of the dot-centre samples - mean of the eight half-period
    neighbours) for the site (m, n) relative to the centre site (lattice coordinates from the
    fitted phase planes); NaN where a site's samples leave the image. Returns, per hypothesis,
    (T, m_min, n_min) with site (m, n) at T[n - n_min, m - m_min].
    """
    h, w = image.shape
    mat = np.array(lat.g, dtype=np.float64)          # rows: g1, g2 (cycles per px)
    inv = np.linalg.inv(mat)                           # lattice cycles -> (du, dv) px
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [-w / 2, h / 2], [w / 2, h / 2]])
    offsets = np.array(_DOT_OFFSETS + _RING_OFFSETS)   # (13, 2) in lattice cycles
    n_dot = len(_DOT_OFFSETS)
    grids, pts_all = [], []
    for phases in phase_sets:
        p = corners @ mat.T + np.array(phases) / (2 * math.pi)
        m_min, m_max = int(math.floor(p[:, 0].min())), int(math.ceil(p[:, 0].max()))
        n_min, n_max = int(math.floor(p[:, 1].min())), int(math.ceil(p[:, 1].max()))
        mm, nn = np.meshgrid(np.arange(m_min, m_max + 1), np.arange(n_min, n_max + 1))
        # Lattice cycles -> pixels, written out per component: a stack of 2 x 2 products
        # through matmul is several times slower for ~10^5 points.
        b0 = (mm - phases[0] / (2 * math.pi))[None] + offsets[:, 0, None, None]
        b1 = (nn - phases[1] / (2 * math.pi))[None] + offsets[:, 1, None, None]
        du = b0 * inv[0, 0] + b1 * inv[0, 1]
        dv = b0 * inv[1, 0] + b1 * inv[1, 1]
        if lat.curvature is not None:
            du, dv = _curved_positions(mat, lat.curvature, b0, b1, du, dv)
        pts = np.stack([du + w // 2, dv + h // 2], -1)
        grids.append((pts.shape, m_min, n_min))
        pts_all.append(pts.reshape(-1, 2))
    flat = np.concatenate(pts_all)
    inside = ((flat[:, 0] >= 0) & (flat[:, 0] <= w - 1) & (flat[:, 1] >= 0)
              & (flat[:, 1] <= h - 1))
    norm = torch.from_numpy(np.stack([2 * flat[:, 0] / (w - 1) - 1,
                                      2 * flat[:, 1] / (h - 1) - 1], -1)).float()
    vals = torch.nn.functional.grid_sample(image[None, None], norm[None, None], mode="bilinear",
                                           align_corners=True)[0, 0, 0].double().numpy()
    out, start = [], 0
    for (shape, m_min, n_min), sign in zip(grids, signs):
        count = int(np.prod(shape[:-1]))
        v = vals[start:start + count].reshape(shape[:-1])
        ok = inside[start:start + count].reshape(shape[:-1]).all(0)
        start += count
        t = sign * (v[:n_dot].mean(0) - v[n_dot:].mean(0))
        t[~ok] = np.nan
        out.append((t, m_min, n_min))
    return out


def _orient(t: np.ndarray, m_min: int, n_min: int) -> dict[str, Any]:
    """Fit the 3 x 3 residue cell: which residue of each thumbnail axis is which pattern
    residue, and the reading direction (the 36 (shift, direction)^2 hypotheses)."""
    cell = np.full((3, 3), np.nan)
    rows = (np.arange(t.shape[0]) + n_min) % 3
    cols = (np.arange(t.shape[1]) + m_min) % 3
    for a in range(3):
        for b in range(3):
            block = t[np.ix_(rows == a, cols == b)]
            vals = block[np.isfinite(block)]
            if vals.size:
                cell[a, b] = vals.mean()
    if not np.isfinite(cell).all():
        return {"ok": False, "score": 0.0, "margin": 0.0, "cell": cell}
    scores = []
    c0 = cell - cell.mean()
    for sm in range(3):
        for dm in (1, -1):
            for sn in range(3):
                for dn in (1, -1):
                    res_m = (sm + dm * np.arange(3)) % 3  # thumbnail residue -> pattern residue
                    res_n = (sn + dn * np.arange(3)) % 3
                    pred = _CELL_TEMPLATE[np.ix_(res_n, res_m)]
                    p0 = pred - pred.mean()
                    denom = math.sqrt(float((c0 ** 2).sum() * (p0 ** 2).sum())) or 1.0
                    scores.append((float((c0 * p0).sum()) / denom, sm, dm, sn, dn))
    scores.sort(reverse=True)
    best, second = scores[0], scores[1]
    return {"ok": True, "score": best[0], "margin": best[0] - second[0], "cell": cell,
            "sm": best[1], "dm": best[2], "sn": best[3], "dn": best[4]}


#: A coding line is read only on runs of at least this many consecutive visible rows (of the
#: rows that carry the full line's dots): a visible part of the pattern is a connected region,
#: while noise under an occluder passes the visibility test on scattered rows only.
VISIBLE_RUN = 4


def _in_runs(flags: np.ndarray, candidates: np.ndarray, run: int) -> np.ndarray:
    """``flags`` (rows, or rows x lines) kept only where they belong to ``run`` or more
    consecutive True values down the ``candidates`` rows (the others are skipped, not breaks)."""
    idx = np.flatnonzero(candidates)
    f = flags[idx].astype(np.int8)
    flat = f.ndim == 1
    f = f[:, None] if flat else f
    edges = np.diff(np.pad(f, ((1, 1), (0, 0))), axis=0)      # (n + 1, lines)
    # Column by column, in row order: starts and ends pair up.
    s_col, s_row = np.nonzero(edges.T == 1)
    e_col, e_row = np.nonzero(edges.T == -1)
    long = (e_row - s_row) >= run
    marks = np.zeros(edges.shape, dtype=np.int64)
    np.add.at(marks, (s_row[long], s_col[long]), 1)
    np.add.at(marks, (e_row[long], e_col[long]), -1)
    keep = np.cumsum(marks, axis=0)[:-1] > 0
    out = np.zeros((flags.shape[0], f.shape[1]), dtype=bool)
    out[idx] = keep
    return out[:, 0] if flat else out


def _axis_bits(t: np.ndarray, offset_line: int, offset_cross: int, shift: int, direction: int,
               shift_cross: int, direction_cross: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Soft bits of the coding lines along one thumbnail axis (axis 1 of ``t``).

    Pattern residue of thumbnail line m: (shift + direction * m) mod 3 (1 = coding, 2 = full,
    0 = reference). A coding line is read only on the rows where its neighbouring full line
    visibly carries its dots (so occluded, blank or out-of-view parts say nothing), against a
    local threshold halfway between those neighbouring dots and the nearby reference holes.
    Returns (first coding line's thumbnail index m0, soft bits b[t] in [-1, 1] for lines
    m0 + 3t (0 = unknown), number of confidently read bits (|b| >= 0.5)).
    """
    n_lines = t.shape[1]
    res = (shift + direction * (np.arange(n_lines) + offset_line)) % 3
    cross = (shift_cross + direction_cross * (np.arange(t.shape[0]) + offset_cross)) % 3
    coding = np.flatnonzero(res == 1)
    bits = np.zeros(len(coding))
    m0 = int(coding[0]) + offset_line if len(coding) else offset_line
    always = t[np.ix_(cross == 2, res == 2)]
    always = always[np.isfinite(always)]
    holes_all = t[np.ix_(cross == 0, res == 0)]
    holes_all = holes_all[np.isfinite(holes_all)]
    if always.size < 4 or holes_all.size < 1:
        return np.array([m0]), bits, 0
    level, hole_level = float(np.median(always)), float(np.median(holes_all))
    if level - hole_level <= 0:
        return np.array([m0]), bits, 0
    visible_cut = hole_level + 0.5 * (level - hole_level)
    # Each coding line with its neighbouring full line (fc) and reference line (rc); all
    # lines are read at once, column by column.
    lines, fcs, rcs = [], [], []
    for k, col in enumerate(coding):
        full = [c for c in (col - 1, col + 1) if 0 <= c < n_lines and res[c] == 2]
        ref = [c for c in (col - 1, col + 1) if 0 <= c < n_lines and res[c] == 0]
        if full and ref:
            lines.append(k)
            fcs.append(full[0])
            rcs.append(ref[0])
    if not lines:
        return np.array([m0]), bits, 0
    cols, fcs_a, rcs_a = coding[lines], np.array(fcs), np.array(rcs)
    n_rows = t.shape[0]
    # A row counts only where the dots on *both* sides of the line are seen: the full line's
    # at that row and the reference line's at the adjacent always-present row, so that an
    # occlusion edge running along the line cannot read as a 0 bit.
    rows2 = np.flatnonzero(cross == 2)
    with np.errstate(invalid="ignore"):
        seen2 = t[np.ix_(rows2, rcs_a)] > visible_cut
        ref_vis = np.zeros((n_rows, len(lines)), dtype=bool)
        for shift_r in (-1, 0, 1):
            idx = rows2 + shift_r
            ok = (idx >= 0) & (idx < n_rows)
            ref_vis[idx[ok]] |= seen2[ok]
        line_vals, full_vals, ref_vals = t[:, cols], t[:, fcs_a], t[:, rcs_a]
        vis = ((cross != 1)[:, None] & np.isfinite(line_vals) & (full_vals > visible_cut)
               & ref_vis)
    vis = _in_runs(vis, cross != 1, VISIBLE_RUN)
    usable = vis.sum(0) >= VISIBLE_RUN
    nan = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns: unusable lines
        hi = np.nanmedian(np.where(vis, full_vals, nan), axis=0)
        holes = np.where(vis & (cross == 0)[:, None], ref_vals, nan)
        lo = np.where(np.isfinite(holes).any(0), np.nanmedian(holes, axis=0), hole_level)
        mid = np.nanmedian(np.where(vis, line_vals, nan), axis=0)
    scale = 0.5 * (hi - lo)
    good = usable & (scale > 0.25 * (level - hole_level))
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.clip((mid - 0.5 * (hi + lo)) / scale, -1, 1)
    bits[np.array(lines)[good]] = b[good]
    confident = int((np.abs(b[good]) >= 0.5).sum())
    return np.array([m0]), bits, confident


def _search(bits: np.ndarray, direction: int, code_bits: int) -> tuple[int, float, float]:
    """Best code index q0 of the first coding line (line t reads code bit q0 + direction t),
    its score and the margin (best - second best) / 2, in confident-bit units."""
    code = code_stream(code_bits).astype(np.float64) * 2 - 1
    n = len(bits)
    if n == 0 or n > len(code):
        return -1, 0.0, 0.0
    b = bits if direction == 1 else bits[::-1]
    scores = np.correlate(code, b, mode="valid")  # scores[s] = sum_t code[s + t] b[t]
    order = np.argsort(scores)[::-1]
    best = int(order[0])
    second = float(scores[order[1]]) if len(scores) > 1 else -float(np.abs(b).sum())
    q0 = best if direction == 1 else best + n - 1
    return q0, float(scores[best]), 0.5 * (float(scores[best]) - second)


#: Outlier rate of the bit model of :func:`_p_wrong`: a floor, plus a share of the fraction of
#: read bits whose soft value is below ``WEAK_BIT`` (the view's own measure of how noisy its
#: bits are). Measured on seed-2 stress views (benchmarks/xy_stress.py): none of 19,648
#: confident bits of clean, field, defocus and occluded views was wrong (95 % upper bound
#: 1.5e-4); 18 of 5,278 of noisy views were (0.34 %), where 26 % of the read bits were weak.
#: The floor is twice that bound, the share 3.8 times the noisy views' ratio.
BIT_OUTLIER_FLOOR = 3e-4
BIT_OUTLIER_PER_WEAK_BIT = 0.05
WEAK_BIT = 0.8


def _p_wrong(bits: np.ndarray, direction: int, code_bits: int, q0: int) -> float:
    """Probability that the code position ``q0`` is wrong, given the soft bits.

    Bit model, fitted to the view's own bits: a read bit b of code value c = +-1 is
    N(c mu, sigma^2) with probability 1 - eps, and uniform on [-1, 1] otherwise (an outlier).
    mu and sigma are the median and the scaled median absolute deviation of b c at ``q0``;
    eps = ``BIT_OUTLIER_FLOOR`` + ``BIT_OUTLIER_PER_WEAK_BIT`` x (fraction of read bits with
    |b| < ``WEAK_BIT``). With a uniform prior over the positions, the posterior of
    ``q0`` against all the others gives the probability returned. A single outlier can then
    move the likelihood by at most log((1 - eps) N(mu; mu, sigma) / (eps / 2)), so a position
    that only one bit tells from another is doubted as much as the bits deserve: little in a
    clean view, much in a noisy one.
    """
    code = code_stream(code_bits).astype(np.float64)
    n = len(bits)
    if n == 0 or n > len(code) or q0 < 0:
        return 1.0
    b = bits if direction == 1 else bits[::-1]
    start = q0 if direction == 1 else q0 - n + 1
    read = b != 0
    if not read.any() or start < 0 or start + n > len(code):
        return 1.0
    c = code[start:start + n] * 2 - 1
    r = (b * c)[read]
    mu = max(float(np.median(r)), 0.05)
    sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 0.05)
    weak = float(np.mean(np.abs(b[read]) < WEAK_BIT))
    eps = BIT_OUTLIER_FLOOR + BIT_OUTLIER_PER_WEAK_BIT * weak

    def loglik(value: float) -> np.ndarray:
        gauss = np.exp(-0.5 * ((b - value) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
        return np.log((1 - eps) * gauss + eps / 2)

    d = np.where(read, loglik(mu) - loglik(-mu), 0.0)   # log-likelihood of c = 1 against -1
    ll = np.correlate(code, d, mode="valid")            # + a constant, for each start
    best = ll[start]
    others = np.exp(np.delete(ll, start) - best).sum()
    return float(others / (1.0 + others))
