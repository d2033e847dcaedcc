"""What the decode overlay draws, from a :class:`holopose.PatternPose`: no Qt, no napari.

- the lattice site centres the decoder sampled, (row, col) in the decoded image's pixels, with
  their contrast, their role (reference, coding or full line, from the residue cell) and, once
  the position is decoded, their absolute site indices (i, j) in the pattern;
- the coding lines it read, as segments over their sites, with the soft bit of each (0 where the
  line was not read) and the code's bit at the decoded position;
- the text: X, Y, alpha (and the out-of-plane angles when the result has them) or the reason
  for refusing.

It reads the decoder's ``details`` (``lattice``, ``polarity``, ``thumbnail``,
``thumbnail_origin``, ``axes``), which :func:`holopose.decode_pattern` fills in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["DecodeOverlay", "decode_overlay", "pose_text", "ROLE_NAMES"]

#: Role of a pattern row or column by its index mod 3 (:func:`holopose.pattern.code.residue_role`).
ROLE_NAMES = {0: "reference", 1: "coding", 2: "full"}


@dataclass
class DecodeOverlay:
    """The overlay of one decoded image.

    Attributes:
        sites_rc: (K, 2) site centres, (row, col) in the decoded image's pixels.
        contrast: (K,) the decoder's per-site contrast (dot minus its half-period ring).
        lattice_mn: (K, 2) lattice coordinates (m, n) of each site from the centre site (m along
            the first lobe g1, n along g2).
        site_ij: (K, 2) absolute pattern site indices (i along pattern x, j along y), or None
            when the position was not decoded.
        role: (K,) 2-character role of each site, "xy" of {"r", "c", "f"} (reference, coding,
            full) for its pattern column and row, or "??" when the residue cell was not fitted.
        lines: per coding line read: ``axis`` ("x" or "y": which pattern coordinate it codes),
            ``k`` (its order along the axis), ``ends_rc`` ((2, 2) segment over its sites),
            ``bit`` (soft value in [-1, 1]; 0 = not read), ``read`` (1, 0 or None),
            ``expected`` (the code's bit at the decoded position, 1/0, or None).
        text: one line for the canvas (see :func:`pose_text`).
    """

    sites_rc: np.ndarray
    contrast: np.ndarray
    lattice_mn: np.ndarray
    site_ij: np.ndarray | None
    role: np.ndarray
    lines: list[dict[str, Any]] = field(default_factory=list)
    text: str = ""


def _fmt_sigma(value: float, unit: str, scale: float = 1.0, unit_shown: str | None = None
               ) -> str:
    if not math.isfinite(value):
        return ""
    return f" +- {value * scale:.3g} {unit_shown or unit}"


def pose_text(result: Any, *, z_um: float | None = None) -> str:
    """A line for the canvas: the absolute X, Y, alpha (and beta, gamma when ``result`` has
    them: ``beta_rad`` / ``gamma_rad``, as :class:`holopose.PatternPose` or
    :class:`holopose.pose.measure.MeasuredPose` may), Z when given, or why it was refused.

    Args:
        result: a :class:`holopose.PatternPose` (or anything with ``decoded``, ``x_um``,
            ``y_um``, ``alpha_rad``, ``reason``).
        z_um: the refocus distance the image was decoded at, um.
    """
    z = f"Z = {z_um:.3f} um   " if z_um is not None and math.isfinite(z_um) else ""
    if not getattr(result, "decoded", False):
        return f"{z}not decoded: {getattr(result, 'reason', '') or 'no reason given'}"
    sig = getattr(result, "sigma_um", (math.nan, math.nan))
    parts = [f"X = {result.x_um:.4f} um{_fmt_sigma(sig[0], 'um', 1e3, 'nm')}",
             f"Y = {result.y_um:.4f} um{_fmt_sigma(sig[1], 'um', 1e3, 'nm')}",
             f"alpha = {result.alpha_rad:.6f} rad"]
    sig_tilt = getattr(result, "sigma_tilt_rad", (math.nan, math.nan))
    if not isinstance(sig_tilt, (tuple, list)):
        sig_tilt = (sig_tilt, sig_tilt)
    for name, s in zip(("beta_rad", "gamma_rad"), sig_tilt):
        value = getattr(result, name, None)
        if value is not None and math.isfinite(float(value)):
            parts.append(f"{name[:-4]} = {float(value) * 1e3:.2f}{_fmt_sigma(s, 'mrad', 1e3)}"
                         + ("" if math.isfinite(float(s)) else " mrad"))
    if getattr(result, "tilt_mirror", False) and any(p.startswith("beta") for p in parts):
        parts.append("(tilt up to its sign)")
    bits = getattr(result, "bits_read", None)
    margin = getattr(result, "margin", None)
    tail = f"   ({bits} bits, margin {margin:.1f})" if bits is not None and margin is not None \
        else ""
    return z + "   ".join(parts) + tail


def _site_positions(lat: Any, phases: tuple[float, float], m: np.ndarray, n: np.ndarray,
                    shape: tuple[int, int]) -> np.ndarray:
    """(row, col) of lattice sites (m, n), as the decoder's thumbnail samples them."""
    h, w = shape
    inv = np.linalg.inv(np.array(lat.g, dtype=np.float64))   # lattice cycles -> (du, dv) px
    b0 = m - phases[0] / (2 * math.pi)
    b1 = n - phases[1] / (2 * math.pi)
    col = b0 * inv[0, 0] + b1 * inv[0, 1] + w // 2
    row = b0 * inv[1, 0] + b1 * inv[1, 1] + h // 2
    return np.stack([row, col], -1)


def decode_overlay(result: Any, shape: tuple[int, int], *, code_bits: int,
                   z_um: float | None = None) -> DecodeOverlay:
    """The overlay of a decode result on the image it was decoded from.

    Args:
        result: the :class:`holopose.PatternPose` of ``decode_pattern`` on that image.
        shape: (H, W) of the decoded image, px.
        code_bits: the pattern's code depth N (gives the code's bits at the decoded position).
        z_um: the refocus distance, for the text.

    Returns:
        A :class:`DecodeOverlay`; with no lattice found, it has no sites and only the text.
    """
    from holopose.pattern.code import code_stream
    text = pose_text(result, z_um=z_um)
    details = getattr(result, "details", {}) or {}
    lat = details.get("lattice")
    thumb = details.get("thumbnail")
    empty = DecodeOverlay(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2), int), None,
                          np.zeros(0, dtype="<U2"), [], text)
    if lat is None or not getattr(lat, "found", False) or thumb is None:
        return empty
    polarity = details.get("polarity", 1)
    if lat.dot_phase or polarity == 1:
        phases = tuple(lat.phase)
    else:
        phases = tuple(math.remainder(p + math.pi, 2 * math.pi) for p in lat.phase)
    m_min, n_min = details.get("thumbnail_origin", (0, 0))
    thumb = np.asarray(thumb, dtype=np.float64)
    rows, cols = np.nonzero(np.isfinite(thumb))
    n = rows + n_min
    m = cols + m_min
    sites = _site_positions(lat, phases, m.astype(np.float64), n.astype(np.float64), shape)
    contrast = thumb[rows, cols]
    mn = np.stack([m, n], -1)
    axes = details.get("axes")
    if not axes:
        return DecodeOverlay(sites, contrast, mn, None, np.full(len(m), "??"), [], text)
    # Per thumbnail axis a (0: m, 1: n), the pattern index of line c is index + direction * c.
    idx = [np.asarray(axes[a]["index"]) + axes[a]["direction"] * (m if a == 0 else n)
           for a in (0, 1)]
    ax_x = 0 if axes[0]["direction"] == axes[1]["direction"] else 1
    ax_y = 1 - ax_x
    role_letter = np.array(["r", "c", "f"])
    role = np.char.add(role_letter[idx[ax_x] % 3], role_letter[idx[ax_y] % 3])
    site_ij = np.stack([idx[ax_x], idx[ax_y]], -1) if result.decoded else None
    code = code_stream(code_bits).astype(np.int64)
    lines = []
    for a in (0, 1):
        info = axes[a]
        dr, q0, i_c = int(info["direction"]), int(info["q0"]), int(info["index"])
        m0 = dr * (3 * q0 + 1 - i_c)            # thumbnail index of the first coding line
        coord = m if a == 0 else n
        for k, bit in enumerate(info["bits"]):
            on_line = coord == m0 + 3 * k
            if not on_line.any():
                continue
            pts = sites[on_line]
            other = (n if a == 0 else m)[on_line]
            ends = np.stack([pts[np.argmin(other)], pts[np.argmax(other)]])
            read = None if bit == 0 else int(bit > 0)
            q = q0 + dr * k
            expected = int(code[q]) if result.decoded and 0 <= q < len(code) else None
            lines.append({"axis": "x" if a == ax_x else "y", "k": k, "ends_rc": ends,
                          "bit": float(bit), "read": read, "expected": expected})
    return DecodeOverlay(sites, contrast, mn, site_ij, role, lines, text)
