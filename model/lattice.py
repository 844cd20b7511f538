"""The static layout of the ``S x S`` block (DESIGN §3): which basic blocks it runs, where
each lattice point's normal comes from, which points are inside the triangle, and their
barycentric positions.  Pure functions of ``w``; shared by the datapath
(:mod:`model.blocks`), the float reference and the renderer."""
from __future__ import annotations

import numpy as np

__all__ = ["lattice_map", "barycentric"]


def lattice_map(w: int):
    """Static layout of the ``S x S`` block (DESIGN §3).

    Returns ``(col_pairs, row_pairs, gather, valid)``: the five column BBs as (top, bottom)
    corner names; the row BBs as (column index, column index, row j within the column);
    ``gather[j, i]`` = flat index into the row BB outputs ``(row, t)`` of lattice point
    (i, j); ``valid[j, i]`` is False in the quadrant i, j > w-1 that is not computed.
    """
    n = w - 1
    S = 2 * n + 1
    col_pairs = [("A", "M_AC"), ("M_AB", "M_BC"), ("B", "M_BC"), ("M_AC", "C"), ("M_BC", "C")]
    row_pairs = [(0, 1, j) for j in range(w)] + [(1, 2, j) for j in range(w)] + \
                [(3, 4, j) for j in range(1, w)]
    gather = np.zeros((S, S), dtype=np.int64)
    valid = np.zeros((S, S), dtype=bool)
    for r, (lc, _, j) in enumerate(row_pairs):
        for t in range(w):
            if lc == 0:
                jj, ii = j, t
            elif lc == 1:
                jj, ii = j, n + t
                if t == 0:
                    continue             # shared with MB1's right column (same BB output)
            else:
                jj, ii = n + j, t
            gather[jj, ii] = r * w + t
            valid[jj, ii] = True
    return col_pairs, row_pairs, gather, valid


def barycentric(w: int):
    """Barycentric weights ``(s, t)`` of B and C at every lattice point (S, S) [j][i]
    (DESIGN §3); NaN outside the triangle."""
    n = w - 1
    S = 2 * n + 1
    s = np.full((S, S), np.nan)
    t = np.full((S, S), np.nan)
    _, _, _, valid = lattice_map(w)
    for j in range(S):
        for i in range(S):
            if not valid[j, i]:
                continue
            tt = j / (2 * n)
            if i <= n and j <= n:
                ss = i / (2 * n)
            elif j <= n:
                ss = 0.5 + (i - n) / n * (0.5 - tt)
            else:
                ss = i / n * (1 - tt)
            s[j, i], t[j, i] = ss, tt
    return s, t
