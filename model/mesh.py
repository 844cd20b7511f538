"""Meshes in, scene triangles out: loading, validation and repair, vertex normals (the first
steps of scene sizing, :mod:`model.scene`).

1. :func:`load_mesh` -- an OBJ file (its own reader), a PLY/STL/OFF file (through
   ``trimesh``'s loaders) or a built-in example made from ``trimesh.creation`` primitives
   (:data:`BUILTINS`).  Quads and n-gons are fan-triangulated with a warning; a file that is
   not UTF-8 is read as Latin-1; every message names the file's own 1-based vertex and face
   numbers (a face index out of range too).
2. :func:`prepare` -- validation and repair.  Errors (:class:`SceneError`, an
   ``InputError``): no triangles, non-finite vertex positions, non-manifold edges (unless
   allowed), antiparallel normals on an edge.  Repairs, each reported with a warning that
   says what was done: degenerate triangles (repeated vertex, zero area) and duplicate
   triangles removed; missing, non-finite or zero vertex normals computed from the faces;
   non-unit file normals normalised; a vertex whose computed normal vanishes (its faces
   cancel) gets each incident triangle's own face normal at that corner.  Vertices with
   the same position are merged before the vertex normals are computed, so that UV seams
   do not become shading seams.
3. Vertex normals (:func:`vertex_normals`): trimesh's rule -- the face normals of the
   incident triangles weighted by the triangle's angle at the vertex -- computed with numpy
   from ``trimesh.triangles`` helpers (trimesh's own ``vertex_normals`` needs scipy).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .api import InputError

__all__ = ["SceneError", "Mesh", "Prepared", "BUILTINS", "builtin_names", "load_mesh",
           "prepare", "vertex_normals", "face_normals_angles"]


class SceneError(InputError):
    """A mesh that cannot be used; the message names the vertex, triangle or edge."""


# --- meshes ---------------------------------------------------------------------------------
@dataclass
class Mesh:
    """Vertex positions (V, 3), triangles (F, 3) of vertex indices (A, B, C), vertex normals
    from the file (V, 3) or None, a name and where it came from.

    ``vertex_ids`` (V,) and ``face_ids`` (F,): the file's own 1-based numbers of each vertex
    and of the face each triangle comes from (a triangulated quad gives two triangles of one
    face); None means ``1..V`` and ``1..F``.  Every message names these numbers.
    ``warnings``: what the loader changed (triangulated faces, a non-UTF-8 file)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    source: str = ""
    builtin: bool = False
    vertex_ids: np.ndarray | None = None
    face_ids: np.ndarray | None = None
    warnings: list = field(default_factory=list)


def _icosphere(sub):
    import trimesh
    return lambda: trimesh.creation.icosphere(subdivisions=sub, radius=1.0)


def _torus():
    import trimesh
    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.35,
                                  major_sections=64, minor_sections=32)


def _capsule():
    import trimesh
    m = trimesh.creation.capsule(height=1.2, radius=0.5, count=(32, 32))
    # axis along y (trimesh builds it along z, which the default view would see end-on)
    m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    return m


#: built-in examples: name -> (constructor, description)
BUILTINS = {
    "icosphere-1": (_icosphere(1), "icosphere, 1 subdivision (80 triangles, 36 deg spread)"),
    "icosphere-2": (_icosphere(2), "icosphere, 2 subdivisions (320 triangles)"),
    "icosphere-3": (_icosphere(3), "icosphere, 3 subdivisions (1,280 triangles)"),
    "icosphere-4": (_icosphere(4), "icosphere, 4 subdivisions (5,120 triangles)"),
    "torus": (_torus, "torus R = 1, r = 0.35, 64 x 32 sections (4,096 triangles)"),
    "capsule": (_capsule, "capsule h = 1.2, r = 0.5 along y, 32 x 32 (2,048 triangles, long "
                           "cylinder triangles)"),
}


def builtin_names() -> list:
    return list(BUILTINS)


def _loader_parts(result) -> list:
    """Mesh keyword dicts from a trimesh loader's result (one per geometry)."""
    if isinstance(result, dict) and "geometry" in result:
        parts = []
        for g in result["geometry"].values():
            if isinstance(g, dict):
                parts.append(g)
            elif hasattr(g, "faces"):
                parts.append({"vertices": np.asarray(g.vertices), "faces": np.asarray(g.faces)})
        return parts
    if isinstance(result, dict):
        return [result]
    return [{"vertices": np.asarray(result.vertices), "faces": np.asarray(result.faces)}]


def _decode(data: bytes, spec: str, warn: list) -> str:
    """File text: UTF-8, else Latin-1 (every byte is a character; comments and names are
    all that non-ASCII bytes can be in a mesh file), with a warning."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        warn.append(f"mesh {spec!r} is not UTF-8 (byte 0x{data[e.start]:02x} at offset "
                    f"{e.start}): read as Latin-1")
        return data.decode("latin-1")


def _fan(polys, spec: str, warn: list):
    """Triangles (T, 3) and their face numbers (T,) from polygons ``[(face_no, [v, ...])]``
    (0-based vertex indices), each n-gon split into a fan from its first corner."""
    tris, fids, big = [], [], {}
    for fno, ids in polys:
        n = len(ids)
        if n < 3:
            raise SceneError(f"mesh {spec!r}: face {fno} has {_plural(n, 'corner')}; a face "
                             f"needs at least 3")
        if n > 3:
            big[n] = big.get(n, 0) + 1
        for k in range(1, n - 1):
            tris.append((ids[0], ids[k], ids[k + 1]))
            fids.append(fno)
    if big:
        sizes = ", ".join(f"{c} with {n} corners" for n, c in sorted(big.items()))
        warn.append(f"triangulated {_plural(sum(big.values()), 'face')} with more than 3 corners "
                    f"({sizes}) into {_plural(sum(c * (n - 2) for n, c in big.items()), 'triangle')}"
                    f" (a fan from each face's first corner: right for convex faces)")
    return (np.asarray(tris, dtype=np.int64).reshape(-1, 3),
            np.asarray(fids, dtype=np.int64).reshape(-1))


def _read_obj(spec: str, data: bytes) -> Mesh:
    """A Wavefront OBJ file: ``v`` positions, ``vn`` normals and ``f`` faces (``v``, ``v/vt``,
    ``v//vn``, ``v/vt/vn``; negative indices count back from the latest entry; any number of
    corners, fan-triangulated); everything else (``vt``, groups, materials, lines) ignored.
    Vertex numbers are the file's ``v`` numbers; face numbers count the ``f`` lines from 1.
    A corner that refers to a vertex or normal the file does not have is an error naming
    the face, its line and the number."""
    warn = []
    text = _decode(data, spec, warn).replace("\\\r\n", " ").replace("\\\n", " ")
    pos, nrm, polys, corner_n = [], [], [], []
    fno = 0
    for ln, line in enumerate(text.splitlines(), 1):
        tok = line.split("#", 1)[0].split()
        if not tok:
            continue
        kind = tok[0]
        try:
            if kind == "v":
                pos.append([float(x) for x in tok[1:4]])
                if len(pos[-1]) != 3:
                    raise ValueError("a vertex needs x y z")
            elif kind == "vn":
                nrm.append([float(x) for x in tok[1:4]])
                if len(nrm[-1]) != 3:
                    raise ValueError("a normal needs x y z")
            elif kind == "f":
                fno += 1
                vs, ns = [], []
                for c in tok[1:]:
                    parts = c.split("/")
                    vs.append(int(parts[0]))
                    ns.append(int(parts[2]) if len(parts) > 2 and parts[2] else None)
                if len(vs) < 3:
                    raise SceneError(f"mesh {spec!r}: face {fno} (line {ln}) has "
                                     f"{_plural(len(vs), 'corner')}; a face needs at least 3")
                for what, ids, have in (("vertex", vs, len(pos)), ("normal", ns, len(nrm))):
                    for k, i in enumerate(ids):
                        if i is None or i > 0:       # positive: checked once the file is read
                            ids[k] = None if i is None else i - 1
                            continue
                        if i == 0 or have + i < 0:
                            raise SceneError(
                                f"mesh {spec!r}: face {fno} (line {ln}) refers to {what} {i}, "
                                + ("but OBJ numbers start at 1" if i == 0 else
                                   f"but only {_plural(have, what)} precede that line"))
                        ids[k] = have + i            # negative: counted back from the latest
                polys.append((fno, vs))
                corner_n.append(ns)
        except SceneError:
            raise
        except ValueError as e:
            raise SceneError(f"mesh {spec!r}: line {ln} ({line.strip()[:60]!r}) cannot be read: "
                             f"{e}") from None
    nv, nn = len(pos), len(nrm)
    for (fno, vs), ns in zip(polys, corner_n):     # positive indices may point forward
        for what, ids, have in (("vertex", vs, nv), ("normal", ns, nn)):
            bad = [i for i in ids if i is not None and i >= have]
            if bad:
                raise SceneError(f"mesh {spec!r}: face {fno} refers to {what} {bad[0] + 1}, but "
                                 f"the file has {_plural(have, what)}")
    V = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    have_n = bool(polys) and all(i is not None for ns in corner_n for i in ns)
    if not have_n:
        if nn and polys:
            warn.append(f"mesh {spec!r}: some face corners have no normal (v//vn): the file's "
                        f"normals are not used")
        tris, fids = _fan(polys, spec, warn)
        return Mesh(os.path.splitext(os.path.basename(spec))[0], V, tris, None, spec, False,
                    np.arange(1, nv + 1), fids, warn)
    # one mesh vertex per distinct (vertex, normal) pair of the file, in order of first use
    pair_index, vid, nid = {}, [], []
    new_polys = []
    for (fno, vs), ns in zip(polys, corner_n):
        ids = []
        for v, n in zip(vs, ns):
            k = pair_index.setdefault((v, n), len(vid))
            if k == len(vid):
                vid.append(v)
                nid.append(n)
            ids.append(k)
        new_polys.append((fno, ids))
    tris, fids = _fan(new_polys, spec, warn)
    vid = np.asarray(vid, dtype=np.int64)
    return Mesh(os.path.splitext(os.path.basename(spec))[0], V[vid], tris,
                np.asarray(nrm, dtype=np.float64).reshape(-1, 3)[np.asarray(nid, dtype=np.int64)],
                spec, False, vid + 1, fids, warn)


def _ply_faces(result, spec: str, warn: list):
    """Triangles and face numbers of a PLY file from the loader's raw face lists (n-gons,
    in file order), or None to keep the loader's faces."""
    raw = ((result.get("metadata") or {}).get("_ply_raw") or {}).get("face", {}).get("data")
    lists = None
    if isinstance(raw, dict):
        for key in ("vertex_indices", "vertex_index"):
            if key in raw:
                lists = raw[key]
    if lists is None or len(lists) == 0:
        return None
    return _fan([(k + 1, [int(i) for i in f]) for k, f in enumerate(lists)], spec, warn)


def load_mesh(spec: str) -> Mesh:
    """A built-in example by name (:data:`BUILTINS`) or a mesh file (OBJ by
    :func:`_read_obj`; PLY, STL, OFF, ... through trimesh's loaders), with the file's vertex
    normals where it has them.  Faces with more than three corners are fan-triangulated
    (a warning in :attr:`Mesh.warnings`); a file that is not UTF-8 is read as Latin-1."""
    if spec in BUILTINS:
        m = BUILTINS[spec][0]()
        return Mesh(spec, np.asarray(m.vertices, dtype=np.float64),
                    np.asarray(m.faces, dtype=np.int64), None, f"trimesh.creation ({spec})", True)
    if not os.path.exists(spec):
        raise FileNotFoundError(f"mesh {spec!r}: no such file, and not a built-in example "
                                f"(built-ins: {', '.join(BUILTINS)})")
    if os.path.isdir(spec):
        raise SceneError(f"mesh {spec!r} is a directory, not a mesh file")
    ext = os.path.splitext(spec)[1].lower().lstrip(".")
    try:
        with open(spec, "rb") as f:
            data = f.read()
    except OSError as e:
        raise SceneError(f"mesh {spec!r}: cannot be read ({e.strerror or e})") from None
    if ext == "obj":
        return _read_obj(spec, data)
    import io

    import trimesh
    from trimesh.exchange.load import mesh_loaders
    warn = []
    if ext == "ply":       # a non-UTF-8 header (a Latin-1 comment): trimesh wants UTF-8
        head, sep, body = data.partition(b"end_header")
        if sep and any(b > 127 for b in head):
            _decode(head, spec, warn)
            # non-ASCII bytes (comments, names) become '?': the header keeps its length
            data = bytes(b if b < 128 else 63 for b in head) + sep + body
    try:
        if ext in mesh_loaders:
            result = mesh_loaders[ext](io.BytesIO(data), file_type=ext)
            parts = _loader_parts(result)
        else:
            result = None
            parts = _loader_parts(trimesh.load(spec, force="mesh", process=False))
    except Exception as e:                                   # noqa: BLE001 (loader errors vary)
        raise SceneError(f"mesh {spec!r}: cannot be read ({type(e).__name__}: {e})") from None
    part_fids = [None] * len(parts)
    if ext == "ply" and isinstance(result, dict) and len(parts) == 1:
        got = _ply_faces(result, spec, warn)
        if got is not None:
            parts = [dict(parts[0], faces=got[0])]
            part_fids = [got[1]]
    verts, faces, norms, fids, off, have_n = [], [], [], [], 0, True
    for p, fid in zip(parts, part_fids):
        v = np.asarray(p.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        fc = p.get("faces", np.zeros((0, 3)))
        if isinstance(fc, np.ndarray) and fc.dtype == object or \
                (np.ndim(fc) == 2 and np.shape(fc)[1] > 3):
            fc, fid = _fan([(k + 1, [int(i) for i in f]) for k, f in enumerate(fc)], spec, warn)
        fc = np.asarray(fc, dtype=np.int64)
        if fc.size and (fc.ndim != 2 or fc.shape[1] != 3):
            raise SceneError(f"mesh {spec!r}: faces of shape {fc.shape} from the loader; "
                             f"expected lists of at least 3 vertex indices")
        fc = fc.reshape(-1, 3)
        nf = sum(len(f) for f in faces)
        fids.append(np.arange(1, len(fc) + 1) + nf if fid is None else np.asarray(fid) + nf)
        vn = p.get("vertex_normals")
        if vn is None or np.asarray(vn).shape != v.shape:
            have_n = False
        else:
            norms.append(np.asarray(vn, dtype=np.float64))
        verts.append(v)
        faces.append(fc + off)
        off += len(v)
    V = np.concatenate(verts) if verts else np.zeros((0, 3))
    Fc = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    N = np.concatenate(norms) if (have_n and norms) else None
    fids = np.concatenate(fids) if fids else np.zeros(0, dtype=np.int64)
    if len(Fc) and (Fc.min() < 0 or Fc.max() >= len(V)):
        t = int(np.argmax((Fc < 0).any(1) | (Fc >= len(V)).any(1)))
        fno = int(fids[t])
        bad = [int(i) + 1 for i in Fc[t] if not 0 <= i < len(V)]
        raise SceneError(f"mesh {spec!r}: face {fno} refers to vertex {bad[0]} (counting from 1), "
                         f"but the file has {_plural(len(V), 'vertex')}")
    return Mesh(os.path.splitext(os.path.basename(spec))[0], V, Fc, N, spec, False,
                None, fids, warn)


# --- validation and repair -------------------------------------------------------------------
@dataclass
class Prepared:
    """A usable mesh: positions ``tri_pos`` (F, 3, 3) and corner normals ``tri_nrm``
    (F, 3, 3, unit) per triangle [triangle][A, B, C][xyz], with what was repaired."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    tri_pos: np.ndarray
    tri_nrm: np.ndarray
    normals_source: str
    warnings: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def face_normals_angles(vertices, faces):
    """Unit face normals (F, 3) (zero for degenerate faces), doubled areas (F,) and the
    corner angles (F, 3), by trimesh's own helpers."""
    from trimesh.triangles import angles, cross
    tri = vertices[faces]
    cr = cross(tri) if len(tri) else np.zeros((0, 3))
    area2 = np.linalg.norm(cr, axis=-1)
    fn = np.where(area2[:, None] > 0, cr / np.where(area2 > 0, area2, 1)[:, None], 0.0)
    ang = np.nan_to_num(angles(tri)) if len(tri) else np.zeros((0, 3))
    return fn, area2, ang


def vertex_normals(vertices, faces):
    """Angle-weighted vertex normals (trimesh's ``weighted_vertex_normals`` rule): the sum
    over incident triangles of the unit face normal times the triangle's angle at the
    vertex, normalised.  Returns ``(normals (V, 3), ok (V,))``; ``ok`` is False where the
    sum vanishes (no incident face, or faces that cancel)."""
    fn, _, ang = face_normals_angles(vertices, faces)
    acc = np.zeros((len(vertices), 3))
    for k in range(3):
        np.add.at(acc, faces[:, k], fn * ang[:, k:k + 1])
    ln = np.linalg.norm(acc, axis=-1)
    ok = ln > 1e-12
    return np.where(ok[:, None], acc / np.where(ok, ln, 1)[:, None], 0.0), ok


def _plural(n, word):
    if n == 1:
        return f"{n} {word}"
    return f"{n} {word[:-2] + 'ices' if word.endswith('vertex') else word + 's'}"


def prepare(mesh: Mesh, normals: str = "auto", allow_nonmanifold: bool = False) -> Prepared:
    """Validate and repair ``mesh`` (see the module docstring); ``normals``: ``auto`` (the
    file's where present and usable, else computed), ``file`` (the file's, an error if
    absent) or ``compute``.  Messages name vertices and faces by the file's own 1-based
    numbers (:attr:`Mesh.vertex_ids`, :attr:`Mesh.face_ids`), whatever was merged or dropped;
    the loader's warnings come first in :attr:`Prepared.warnings`."""
    if normals not in ("auto", "file", "compute"):
        raise ValueError(f"normals must be auto, file or compute, not {normals!r}")
    name = mesh.name
    warn, notes, stats = list(mesh.warnings), [], {"input_vertices": int(len(mesh.vertices)),
                                                   "input_triangles": int(len(mesh.faces))}
    V = np.asarray(mesh.vertices, dtype=np.float64)
    Fc = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    # the file's 1-based numbers of each vertex and of each triangle's face
    vid = np.arange(1, len(V) + 1) if mesh.vertex_ids is None else np.asarray(mesh.vertex_ids)
    fid = np.arange(1, len(Fc) + 1) if mesh.face_ids is None else np.asarray(mesh.face_ids)
    faces_of = lambda t: _list(sorted(set(fid[np.asarray(t, dtype=np.int64)].tolist())))  # noqa: E731
    if len(Fc) == 0:
        raise SceneError(f"mesh {name!r} is empty: it has no triangles "
                         f"({_plural(len(V), 'vertex')})")
    if Fc.min() < 0 or Fc.max() >= len(V):
        t = int(np.argmax((Fc < 0).any(1) | (Fc >= len(V)).any(1)))
        raise SceneError(f"mesh {name!r}: face {fid[t]} refers to vertices "
                         f"{(Fc[t] + 1).tolist()} (counting from 1) but the mesh has "
                         f"{_plural(len(V), 'vertex')}")
    bad = ~np.isfinite(V).all(axis=1)
    used = np.zeros(len(V), dtype=bool)
    used[Fc.ravel()] = True
    if (bad & used).any():
        v = int(np.flatnonzero(bad & used)[0])
        t = int(np.flatnonzero((Fc == v).any(axis=1))[0])
        raise SceneError(f"mesh {name!r}: vertex {vid[v]} has non-finite coordinates "
                         f"{V[v].tolist()} (used by face {fid[t]}; "
                         f"{_plural(int((bad & used).sum()), 'such vertex')} in all)")
    file_n = None
    if normals == "file" and mesh.normals is None:
        raise SceneError(f"mesh {name!r} has no vertex normals in the file (use --normals "
                         f"auto or compute)")
    if normals != "compute" and mesh.normals is not None:
        file_n = np.asarray(mesh.normals, dtype=np.float64)
    # merge vertices with identical positions (and identical file normals, if used): UV
    # seams of OBJ files would otherwise become shading seams and open edges
    keyv = V if file_n is None else np.concatenate([V, np.nan_to_num(file_n, nan=9.0)], axis=1)
    first, inv = _unique_rows(keyv)
    if len(first) < len(V):
        notes.append(f"merged {len(V) - len(first)} vertices with identical positions"
                     + (" and normals" if file_n is not None else "")
                     + " (texture/normal seams), so that they share one normal")
    V2 = V[first]
    F2 = inv[Fc]
    N2 = file_n[first] if file_n is not None else None
    # position-only topology for the manifold and winding checks; messages name the
    # file's vertex numbers (``first``: merged vertex -> first input vertex)
    pfirst, pos_inv = _unique_rows(V2)
    vname = lambda i: vid[first[pfirst[np.asarray(i)]]]  # noqa: E731
    # degenerate triangles: a repeated vertex or (numerically) zero area
    Fp = pos_inv[F2]
    rep = (Fp[:, 0] == Fp[:, 1]) | (Fp[:, 1] == Fp[:, 2]) | (Fp[:, 0] == Fp[:, 2])
    _, area2, _ = face_normals_angles(V2, F2)
    scale = float(np.ptp(V2[F2.ravel()], axis=0).max()) if len(F2) else 1.0
    tiny = area2 <= (1e-12 * scale * scale)
    degen = rep | tiny
    if degen.any():
        idx = np.flatnonzero(degen)
        warn.append(f"removed {_plural(len(idx), 'degenerate triangle')} (repeated vertex or "
                    f"zero area): faces {faces_of(idx)}")
    # duplicate triangles (same three vertices, any order)
    keep = ~degen
    srt = np.sort(Fp, axis=1)
    _, firstf = np.unique(np.where(keep[:, None], srt, -1 - np.arange(len(srt))[:, None]),
                          axis=0, return_index=True)
    dup = np.ones(len(Fp), dtype=bool)
    dup[firstf] = False
    dup &= keep
    if dup.any():
        idx = np.flatnonzero(dup)
        warn.append(f"removed {_plural(len(idx), 'duplicate triangle')} (same three vertices "
                    f"as an earlier one): faces {faces_of(idx)}")
    keep &= ~dup
    kept_index = np.flatnonzero(keep)
    F2, Fp = F2[keep], Fp[keep]
    stats["removed_degenerate"] = int(degen.sum())
    stats["removed_duplicate"] = int(dup.sum())
    if len(F2) == 0:
        raise SceneError(f"mesh {name!r}: no triangle is left after removing "
                         f"{_plural(int(degen.sum()), 'degenerate triangle')}")
    # edges: non-manifold (> 2 triangles) and winding (a shared edge must be traversed in
    # opposite directions by its two triangles)
    e = np.concatenate([Fp[:, [0, 1]], Fp[:, [1, 2]], Fp[:, [2, 0]]])
    ef = np.tile(np.arange(len(Fp)), 3)
    es = np.sort(e, axis=1)
    uniq, einv, cnt = np.unique(es, axis=0, return_inverse=True, return_counts=True)
    einv = einv.reshape(-1)
    nm = np.flatnonzero(cnt > 2)
    stats["nonmanifold_edges"] = int(len(nm))
    stats["boundary_edges"] = int((cnt == 1).sum())
    if len(nm):
        k = nm[0]
        tris = kept_index[ef[einv == k]]
        msg = (f"mesh {name!r} is non-manifold: {_plural(len(nm), 'edge')} shared by more "
               f"than two triangles (first: between vertices {vname(uniq[k]).tolist()}, faces "
               f"{faces_of(tris)})")
        if not allow_nonmanifold:
            raise SceneError(msg + "; pass --allow-nonmanifold to shade it anyway (the "
                             "vertex normals there average every incident triangle)")
        warn.append(msg + "; kept (allowed): the vertex normals there average every "
                    "incident triangle")
    two = np.flatnonzero(cnt == 2)
    if len(two):
        order = np.argsort(einv, kind="stable")
        starts = np.searchsorted(einv[order], two)
        a, b = order[starts], order[starts + 1]
        same_dir = (e[a] == e[b]).all(axis=1)
        stats["inconsistent_winding_edges"] = int(same_dir.sum())
        if same_dir.any():
            n_sd = int(same_dir.sum())
            warn.append(f"{_plural(n_sd, 'edge')} {'joins' if n_sd == 1 else 'join'} triangles "
                        f"of opposite winding (first: between vertices "
                        f"{vname(e[a[same_dir][0]]).tolist()}): the face normals there point "
                        f"opposite ways (not repaired; check the mesh's orientation)")
    # vertex normals
    comp, ok = vertex_normals(V2, F2)
    src = "computed"
    if N2 is not None:
        ln = np.linalg.norm(N2, axis=-1)
        usable = np.isfinite(N2).all(axis=1) & (ln > 1e-6)
        used_v = np.zeros(len(V2), dtype=bool)
        used_v[F2.ravel()] = True
        badn = used_v & ~usable
        if badn.any():
            idx = np.flatnonzero(badn)
            warn.append(f"{_plural(len(idx), 'file vertex normal')} non-finite or zero "
                        f"(vertices {_list(dict.fromkeys(vid[first[idx]].tolist()))}): replaced "
                        f"by normals computed from the faces")
        nonunit = used_v & usable & (np.abs(ln - 1) > 1e-3)
        if nonunit.any():
            n_nu = int(nonunit.sum())
            warn.append(f"normalised {_plural(n_nu, 'file vertex normal')} "
                        f"that {'was' if n_nu == 1 else 'were'} not unit (length"
                        + (f" {ln[nonunit][0]:.4g})" if n_nu == 1 else
                           f"s {ln[nonunit].min():.4g} .. {ln[nonunit].max():.4g})"))
        vn = np.where(usable[:, None], N2 / np.where(usable, ln, 1)[:, None], comp)
        okv = usable | ok
        src = "file"
    else:
        if normals != "compute":
            if mesh.builtin:
                notes.append("vertex normals computed from the faces (angle-weighted)")
            else:
                warn.append(f"mesh {name!r} has no vertex normals in the file: computed "
                            f"angle-weighted normals from the faces")
        vn, okv = comp, ok
    tri_nrm = vn[F2]
    cancel = ~okv[F2]
    if cancel.any():
        fn, _, _ = face_normals_angles(V2, F2)
        tri_nrm = np.where(cancel[..., None], fn[:, None, :], tri_nrm)
        verts = np.unique(F2[cancel])
        warn.append(f"{_plural(len(verts), 'vertex')} without a defined normal (incident face "
                    f"normals cancel: vertices {_list(dict.fromkeys(vid[first[verts]].tolist()))}): "
                    f"used each incident triangle's "
                    f"face normal at that corner ({_plural(int(cancel.sum()), 'corner')})")
    stats["vertices"] = int(len(V2))
    stats["triangles"] = int(len(F2))
    return Prepared(name, V2, F2, V2[F2], tri_nrm, src, warn, notes, stats)


def _unique_rows(a):
    """``(first, inverse)`` of the distinct rows of ``a``, numbered in order of first
    occurrence (so a mesh without duplicates keeps its vertex numbers)."""
    _, first, inv = np.unique(a, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[inv]


def _list(idx, n=8):
    idx = [int(i) for i in idx]
    return ", ".join(map(str, idx[:n])) + (f", ... ({len(idx)} in all)" if len(idx) > n else "")
