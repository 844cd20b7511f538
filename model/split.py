"""Normal spread per triangle and the splitting that narrows it to ``theta_max`` (a step of
scene sizing, :mod:`model.scene`; the screen-space size of each triangle is
:func:`model.camera.screen_sizes`).

- Per-triangle normal spread (:func:`spread_deg`, the widest of the three edges: every row
  of the block spans at most that).
- :func:`split_triangles` -- 1-to-4 midpoint subdivision of the triangles whose spread
  exceeds ``theta_max``, repeated until none does; the new vertex normals are the
  normalised edge midpoints, i.e. exactly the processor's dichotomy, so the shading of a
  split triangle lies on the same equal-angle rows as the original's (no seam against an
  unsplit neighbour, up to rounding); :func:`split_count` counts the result without
  building it.
"""
from __future__ import annotations

import numpy as np

from .api import edge_angles
from .mesh import SceneError

__all__ = ["spread_deg", "split_triangles", "split_count"]


def spread_deg(tri_nrm) -> np.ndarray:
    """Normal spread per triangle (degrees): the widest of the three vertex-normal angles."""
    return np.degrees(edge_angles(tri_nrm).max(axis=-1)) if len(tri_nrm) else np.zeros(0)


# --- splitting --------------------------------------------------------------------------------
def _midnormal(a, b, where):
    m = a + b
    ln = np.linalg.norm(m, axis=-1, keepdims=True)
    if (ln < 1e-9).any():
        t = int(where[np.flatnonzero(ln[..., 0] < 1e-9)[0]])
        raise SceneError(f"triangle {t}: two vertex normals are antiparallel; the triangle "
                         f"cannot be split (fix the mesh's normals)")
    return m / ln


def split_triangles(tri_pos, tri_nrm, theta_max_deg: float, max_levels: int = 10):
    """Subdivide (1 -> 4 at the edge midpoints, normals by the normalised midpoint) every
    triangle whose spread exceeds ``theta_max_deg``, until none does.  Returns
    ``(pos, nrm, parent, levels)``: the new triangles, the index of the input triangle each
    comes from and the subdivision depth of each."""
    pos, nrm = np.asarray(tri_pos, float), np.asarray(tri_nrm, float)
    parent = np.arange(len(pos))
    depth = np.zeros(len(pos), dtype=np.int64)
    out = [], [], [], []
    lim = theta_max_deg * (1 + 1e-12)
    for level in range(max_levels + 1):
        bad = spread_deg(nrm) > lim
        for o, v in zip(out, (pos[~bad], nrm[~bad], parent[~bad], depth[~bad])):
            o.append(v)
        if not bad.any():
            break
        if level == max_levels:
            t = int(parent[bad][0])
            raise SceneError(f"triangle {t}: spread still above theta_max = {theta_max_deg} deg "
                             f"after {max_levels} levels of subdivision")
        p, n, par = pos[bad], nrm[bad], parent[bad]
        pa, pb, pc = p[:, 0], p[:, 1], p[:, 2]
        na, nb, nc = n[:, 0], n[:, 1], n[:, 2]
        pab, pac, pbc = (pa + pb) / 2, (pa + pc) / 2, (pb + pc) / 2
        nab, nac, nbc = _midnormal(na, nb, par), _midnormal(na, nc, par), _midnormal(nb, nc, par)
        kids_p = [(pa, pab, pac), (pab, pb, pbc), (pac, pbc, pc), (pab, pbc, pac)]
        kids_n = [(na, nab, nac), (nab, nb, nbc), (nac, nbc, nc), (nab, nbc, nac)]
        pos = np.concatenate([np.stack(k, axis=1) for k in kids_p])
        nrm = np.concatenate([np.stack(k, axis=1) for k in kids_n])
        parent = np.tile(par, 4)
        depth = np.full(len(pos), level + 1)
    return tuple(np.concatenate(o) for o in out)


def split_count(tri_nrm, theta_max_deg: float, max_levels: int = 10, limit: int | None = None) -> int:
    """Number of triangles after :func:`split_triangles` (normals only); stops early and
    returns a number above ``limit`` once the count exceeds it."""
    nrm = np.asarray(tri_nrm, float)
    total = 0
    lim = theta_max_deg * (1 + 1e-12)
    for level in range(max_levels + 1):
        bad = spread_deg(nrm) > lim
        total += int((~bad).sum())
        if not bad.any():
            return total
        if limit is not None and total + 4 * int(bad.sum()) > limit:
            return total + 4 * int(bad.sum())
        if level == max_levels:
            raise SceneError(f"spread still above theta_max = {theta_max_deg} deg after "
                             f"{max_levels} levels of subdivision")
        n = nrm[bad]
        na, nb, nc = n[:, 0], n[:, 1], n[:, 2]
        idx = np.flatnonzero(bad)
        nab, nac, nbc = _midnormal(na, nb, idx), _midnormal(na, nc, idx), _midnormal(nb, nc, idx)
        nrm = np.concatenate([np.stack(k, axis=1) for k in
                              [(na, nab, nac), (nab, nb, nbc), (nac, nbc, nc), (nab, nbc, nac)]])
    return total
