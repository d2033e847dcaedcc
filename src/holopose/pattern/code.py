"""The megarena code: LFSR code stream, site sequence, dot-presence rule, index <-> position.

Implemented from the description in reference/FACTS-megarena.md (sections 1-2).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["LFSR_TAPS", "code_stream", "site_sequence", "sites_per_axis", "dot_present",
           "dot_grid", "site_index", "site_position_um", "residue_role"]

#: Feedback taps t of depth N: c[j] = XOR_t c[j - 1 - t].
LFSR_TAPS: dict[int, tuple[int, ...]] = {
    4: (0, 3), 5: (1, 4), 6: (0, 5), 7: (2, 6), 8: (0, 1, 6, 7), 9: (3, 8), 10: (6, 9),
    11: (1, 10), 12: (0, 1, 7, 11),
}


def _check_bits(code_bits: int) -> None:
    if code_bits not in LFSR_TAPS:
        raise ValueError(f"code_bits must be an integer in 4..12, got {code_bits!r}")


@lru_cache(maxsize=None)
def _code_stream(code_bits: int) -> bytes:
    n = code_bits
    length = 2 ** n + n - 2
    c = bytearray(length)
    c[:n] = b"\x01" * n
    taps = LFSR_TAPS[n]
    for j in range(n, length):
        bit = 0
        for t in taps:
            bit ^= c[j - 1 - t]
        c[j] = bit
    return bytes(c)


def code_stream(code_bits: int) -> np.ndarray:
    """The unrolled m-sequence c of length 2^N + N - 2 (uint8 0/1), starting with N ones.

    Every non-zero N-bit word occurs exactly once as a window of N consecutive bits.
    """
    _check_bits(code_bits)
    return np.frombuffer(_code_stream(code_bits), dtype=np.uint8).copy()


def sites_per_axis(code_bits: int) -> int:
    """L = 3 (2^N + N - 2)."""
    _check_bits(code_bits)
    return 3 * (2 ** code_bits + code_bits - 2)


@lru_cache(maxsize=None)
def _site_sequence(code_bits: int) -> bytes:
    c = code_stream(code_bits)
    length = 3 * len(c)
    s = np.ones(length, dtype=np.uint8)
    s[1::3] = c
    return s.tobytes()


def site_sequence(code_bits: int) -> np.ndarray:
    """s[0..L-1]: 1 where k % 3 != 1, c[(k - 1) / 3] where k % 3 == 1 (uint8 0/1)."""
    _check_bits(code_bits)
    return np.frombuffer(_site_sequence(code_bits), dtype=np.uint8).copy()


def dot_present(i: np.ndarray | int, j: np.ndarray | int, code_bits: int) -> np.ndarray:
    """Whether site (i, j) (column i, row j) carries a dot: s[i] and s[j] and not (i, j = 0 mod 3).

    Indices outside 0..L-1 carry no dot (outside the pattern).
    """
    s = np.frombuffer(_site_sequence(code_bits), dtype=np.uint8) if code_bits in LFSR_TAPS \
        else site_sequence(code_bits)
    i, j = np.asarray(i), np.asarray(j)
    inside = (i >= 0) & (i < len(s)) & (j >= 0) & (j < len(s))
    ic, jc = np.clip(i, 0, len(s) - 1), np.clip(j, 0, len(s) - 1)
    out = inside & (s[ic] == 1) & (s[jc] == 1) & ~((i % 3 == 0) & (j % 3 == 0))
    return out


def dot_grid(code_bits: int, i0: int = 0, j0: int = 0, cols: int | None = None,
             rows: int | None = None) -> np.ndarray:
    """Dot presence for sites i0..i0+cols-1, j0..j0+rows-1 as a (rows, cols) bool array."""
    length = sites_per_axis(code_bits)
    cols = length - i0 if cols is None else cols
    rows = length - j0 if rows is None else rows
    jj, ii = np.meshgrid(np.arange(j0, j0 + rows), np.arange(i0, i0 + cols), indexing="ij")
    return dot_present(ii, jj, code_bits)


def site_index(position_um: float | np.ndarray, period_um: float) -> np.ndarray:
    """Index of the site whose centre is nearest to a pattern coordinate (site k at k P)."""
    return np.rint(np.asarray(position_um) / period_um).astype(np.int64)


def site_position_um(index: int | np.ndarray, period_um: float) -> np.ndarray:
    """Pattern coordinate of the centre of site ``index``: index * P (um)."""
    return np.asarray(index, dtype=np.float64) * period_um


def residue_role(index: int | np.ndarray) -> np.ndarray:
    """The role of a row/column by its index mod 3: 0 'reference', 1 'coding', 2 'full'."""
    return np.asarray(index) % 3
