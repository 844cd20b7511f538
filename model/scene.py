"""Scene-driven sizing: a mesh in, the smallest processor configuration that shades it to a
given accuracy out (issue 6).

Pipeline (each step a plain function, tested on its own):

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
4. Per-triangle normal spread (:func:`spread_deg`, the widest of the three edges: every row
   of the block spans at most that) and screen-space size for a camera
   (:func:`screen_sizes`).
5. :func:`split_triangles` -- 1-to-4 midpoint subdivision of the triangles whose spread
   exceeds ``theta_max``, repeated until none does; the new vertex normals are the
   normalised edge midpoints, i.e. exactly the processor's dichotomy, so the shading of a
   split triangle lies on the same equal-angle rows as the original's (no seam against an
   unsplit neighbour, up to rounding).
6. :func:`search` -- the minimal configuration (see its docstring for the cost metric and
   the order of the knobs) and the proof that every next-cheaper step fails.

Accuracy metric (:class:`Evaluator`): max |model - float reference| of diffuse and specular
in output LSBs over the valid lattice points of every scene triangle, the float reference
being ``model.reference``'s equal-angle block and exact shading, saturated at the top output
code as in ``model.errors.compare`` (the tests check that the two agree).  Lights
(``Evaluator(mode=...)``): ``worst`` (the default of ``chebyshade scene``) -- per lattice
point the worst light direction found for the scene's material
(:func:`model.worst_light.worst_light`), so the target holds for every light position --
searched only where it can matter: points whose proven per-point bound
(:func:`model.worst_light.point_bounds`) is within the target or below the worst found are
skipped, and the figure is the larger of the worst found and the bound of the skipped points
(the pass/fail decision is the full search's; each of the built-in scenes and the shared
meshes is sized in 8-45 s); ``scene`` -- the scene light and ``probe_lights`` extra seeded
lights only.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .api import InputError, Light, edge_angles, quantise_inputs, run_raw
from .camera import Camera, auto_camera, project, screen_sizes
from .config import Config, ConfigError, preset

__all__ = ["SceneError", "Mesh", "Prepared", "BUILTINS", "builtin_names", "load_mesh",
           "prepare", "vertex_normals", "face_normals_angles", "spread_deg", "Camera", "auto_camera", "project",
           "screen_sizes", "split_triangles", "split_count", "scene_light", "probe_lights",
           "Target", "Evaluator", "cost_of", "cheaper", "THETA_LADDER", "KNOBS",
           "SearchResult", "search", "choose_theta", "choose_w"]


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


# --- spread (camera and screen size: model.camera) --------------------------------------------------------------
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


# --- lights -----------------------------------------------------------------------------------
def scene_light(cam: Camera, tri_pos, L=None, I_l=1.0, k_a=0.1, k_d=0.7, k_s=0.3) -> Light:
    """The scene's light per triangle: directional ``L`` (world space; default upper left of
    the viewer) and ``H = (L + V)/|L + V|`` with ``V`` towards the eye from the centroid."""
    eye, r, u, f = cam.basis()
    if L is None:
        L = -0.45 * r + 0.6 * u - 0.65 * f
    L = np.asarray(L, dtype=np.float64)
    if not np.isfinite(L).all() or np.linalg.norm(L) == 0:
        raise InputError(f"light direction must be a non-zero finite vector, not {L.tolist()}")
    L = L / np.linalg.norm(L)
    V = eye - np.asarray(tri_pos).mean(axis=1)
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    H = L + V
    hn = np.linalg.norm(H, axis=-1, keepdims=True)
    H = np.where(hn > 1e-9, H / np.where(hn > 1e-9, hn, 1), V)
    n = len(tri_pos)
    return Light(L=np.broadcast_to(L, (n, 3)).copy(), H=H, I_l=I_l, k_a=k_a, k_d=k_d, k_s=k_s)


def probe_lights(tri_nrm, base: Light, k: int, seed: int = 1) -> list:
    """``k`` extra seeded lights per triangle (the scene's material): ``L`` and the viewer
    within 80 deg of the triangle's mean normal, ``H`` their half vector -- lights that
    move over the surface, so that the size does not hinge on one light position."""
    from .triangles import random_unit, rotate_towards
    rng = np.random.default_rng(seed)
    n = len(tri_nrm)
    mean = tri_nrm.sum(axis=1)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    out = []
    for _ in range(k):
        L = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(80), n))
        V = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(80), n))
        H = L + V
        H /= np.linalg.norm(H, axis=-1, keepdims=True)
        out.append(Light(L=L, H=H, I_l=base.I_l, k_a=base.k_a, k_d=base.k_d, k_s=base.k_s))
    return out


# --- accuracy ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """Accuracy target in output LSBs (max |model - float reference|)."""

    diffuse_lsb: float = 1.0
    specular_lsb: float = 2.0

    def met(self, m: dict) -> bool:
        return m["diffuse_lsb"] <= self.diffuse_lsb and m["specular_lsb"] <= self.specular_lsb


class Evaluator:
    """Max diffuse/specular error of configurations on fixed scene triangles and lights.

    The float reference depends only on ``w`` (and the light, exponent and output width,
    fixed per scene), so it is computed once per ``w`` and reused.  Triangles are taken
    widest spread first in chunks, and an evaluation stops at the first chunk that misses
    the target (``early_exit``): a failing configuration is rejected cheaply, a passing one
    is checked on every triangle.
    """

    def __init__(self, tris, lights: list, spec_exp: int, out_bits: int, target: Target,
                 chunk: int = 1024, mode: str = "scene", material=None, progress=None):
        if mode not in MODES:
            raise ValueError(f"Evaluator mode must be one of {list(MODES)}, not {mode!r}")
        order = np.argsort(-spread_deg(tris), kind="stable")
        self.tris = np.asarray(tris)[order]
        self.lights = [_take_light(l, order, len(tris)) for l in lights]
        self.spec_exp, self.out_bits, self.target, self.chunk = spec_exp, out_bits, target, chunk
        self.mode = mode
        if mode == "worst":
            if material is None:
                l0 = lights[0]
                material = tuple(float(np.asarray(getattr(l0, k)).reshape(-1)[0])
                                 for k in ("I_l", "k_a", "k_d", "k_s"))
            # the worst-light search is ~100x the cost of one light: smaller chunks, so
            # that a failing configuration stops early
            self.chunk = min(chunk, WORST_CHUNK)
        self.material = material
        self.progress = progress
        self._exact = {}
        self._ref = {}
        self.cache = {}
        self.evaluations = 0
        self.seconds = 0.0

    def _chunks(self):
        n = len(self.tris)
        return [(i, min(n, i + self.chunk)) for i in range(0, n, self.chunk)]

    def reference(self, w: int, li: int, c: int):
        key = (w, li, c)
        if key not in self._ref:
            from .render import reference_textures
            a, b = self._chunks()[c]
            lt = _take_light(self.lights[li], np.arange(a, b), len(self.tris))
            d, s = reference_textures(self.tris[a:b], w, lt, self.spec_exp, self.out_bits)
            self._ref[key] = (d, s)
        return self._ref[key]

    def describe(self) -> dict:
        """What the evaluator measures under (for reports)."""
        if self.mode == "worst":
            from .worst_light import WORST_LIGHT_NOTE
            return {"mode": "worst", "material": dict(zip(("I_l", "k_a", "k_d", "k_s"),
                                                          self.material)),
                    "what": "the worst light direction found per lattice point for the scene's "
                            "material (model.worst_light): " + WORST_LIGHT_NOTE + "; without "
                            "the shading options, points "
                            "whose proven bound (model.worst_light.point_bounds) is within the "
                            "target or the worst found are not searched, the figure is then the "
                            "larger of the worst found and their bound"}
        return {"mode": "scene", "lights": len(self.lights),
                "what": "the scene light and the seeded probe lights only"}

    def exact(self, w: int, c: int):
        key = (w, c)
        if key not in self._exact:
            from . import reference as ref
            a, b = self._chunks()[c]
            t = self.tris[a:b]
            self._exact[key] = ref.normal_block(t[:, 0], t[:, 1], t[:, 2], w)
        return self._exact[key]

    def _worst(self, cfg: Config, early_exit: bool) -> dict:
        """The worst-light criterion.  Where :func:`model.worst_light.point_bounds` covers
        the configuration, one pruned search over every triangle (``worst_light(...,
        prune=True)``: points in order of their proven per-point bound, so that only those
        that can hold the maximum are searched; a failing configuration stops at the first
        batch over the target); else chunk by chunk, the widest triangles first."""
        from .worst_light import prunable, worst_light
        dmax = smax = 0.0
        done = 0
        worst = {}
        light0 = self.lights[0]
        chunks = self._chunks()
        stop = (self.target.diffuse_lsb, self.target.specular_lsb) if early_exit else None

        def raw_of(a, b):
            lt = _take_light(light0, np.arange(a, b), len(self.tris))
            return run_raw(quantise_inputs(self.tris[a:b], cfg, lt), cfg).normals

        pruned = prunable(cfg)
        if pruned:
            raw = np.concatenate([raw_of(a, b) for a, b in chunks])
            ex = np.concatenate([self.exact(cfg.w, c) for c in range(len(chunks))])
            tgt = (self.target.diffuse_lsb, self.target.specular_lsb)
            runs = [(0, lambda: worst_light(cfg, self.tris, raw_normals=raw, exact=ex,
                                            material=self.material, seed=0, prune=True,
                                            stop_above=stop, prune_below=tgt))]
        else:
            runs = [(a, lambda a=a, b=b, c=c: worst_light(
                cfg, self.tris[a:b], raw_normals=raw_of(a, b), exact=self.exact(cfg.w, c),
                material=self.material, seed=c)) for c, (a, b) in enumerate(chunks)]
        found = {"diffuse": 0.0, "specular": 0.0}
        for a, run in runs:
            r = run()
            best = {"diffuse": dmax, "specular": smax}
            for key in ("diffuse", "specular"):
                v = r[key]["worst_light_max_lsb"]
                found[key] = max(found[key], v)
                if pruned and key in r["points"]:
                    # the points not searched are bounded (below the target): the figure is
                    # the larger of the worst found and that bound
                    v = max(v, r["points"][key]["largest_bound_not_searched"])
                if key not in worst or v > best[key]:
                    e = {k: r[key][k] for k in ("worst_light_max_lsb", "point", "light")
                         if k in r[key]}
                    if "triangle" in r[key]:          # index among the evaluator's triangles
                        e["triangle"] = dict(r[key]["triangle"],
                                             index=int(a + r[key]["triangle"]["index"]))
                    worst[key] = e
                    best[key] = max(best[key], v)
            dmax, smax = best["diffuse"], best["specular"]
            done = a + r["triangles"]
            if self.progress:
                self.progress(done, len(self.tris))
            if early_exit and not self.target.met({"diffuse_lsb": dmax, "specular_lsb": smax}):
                break
        m = {"diffuse_lsb": dmax, "specular_lsb": smax, "triangles_checked": int(done),
             "triangles": int(len(self.tris)), "lights": "worst", "worst_light": worst}
        if pruned:
            m["points"] = r["points"]
            m["worst_found_lsb"] = found
            m["figure"] = ("per term the larger of the worst light found on the points searched "
                           "and the proven bound (model.worst_light.point_bounds) of the points "
                           "not searched, whose bound is at most the target")
        return m

    def __call__(self, cfg: Config, early_exit: bool = True) -> dict:
        key = (cfg.to_json(sort_keys=True), early_exit)
        if key in self.cache:
            return self.cache[key]
        full = (cfg.to_json(sort_keys=True), False)
        if full in self.cache:
            return self.cache[full]
        t0 = time.perf_counter()
        if self.mode == "worst":
            m = self._worst(cfg, early_exit)
            done = m["triangles_checked"]
            return self._finish(key, m, done, t0)
        from .lattice import lattice_map
        valid = lattice_map(cfg.w)[3]
        scale = 2.0 ** self.out_bits
        dmax = smax = 0.0
        done = 0
        for c, (a, b) in enumerate(self._chunks()):
            for li, light in enumerate(self.lights):
                lt = _take_light(light, np.arange(a, b), len(self.tris))
                raw = run_raw(quantise_inputs(self.tris[a:b], cfg, lt), cfg)
                rd, rs = self.reference(cfg.w, li, c)
                dmax = max(dmax, float(np.abs(raw.diffuse[:, valid] - rd[:, valid] * scale).max()))
                smax = max(smax, float(np.abs(raw.specular[:, valid] - rs[:, valid] * scale).max()))
            done = b
            if early_exit and not self.target.met({"diffuse_lsb": dmax, "specular_lsb": smax}):
                break
        m = {"diffuse_lsb": dmax, "specular_lsb": smax, "triangles_checked": int(done),
             "triangles": int(len(self.tris)), "lights": len(self.lights)}
        return self._finish(key, m, done, t0)

    def _finish(self, key, m: dict, done: int, t0: float) -> dict:
        m["meets_target"] = self.target.met(m) and done == len(self.tris)
        if done < len(self.tris):
            m["early_exit"] = True
        self.cache[key] = m
        self.evaluations += 1
        self.seconds += time.perf_counter() - t0
        return m


#: lighting criteria of :class:`Evaluator`
MODES = ("worst", "scene")
#: triangles per chunk of the worst-light evaluation (the early-exit granularity)
WORST_CHUNK = 128


def _take_light(light: Light, idx, n: int) -> Light:
    def t(v, shape):
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,) + shape)[idx]
    return Light(L=t(light.L, (3,)), H=t(light.H, (3,)), I_l=t(light.I_l, ()),
                 k_a=t(light.k_a, ()), k_d=t(light.k_d, ()), k_s=t(light.k_s, ()))


# --- cost -------------------------------------------------------------------------------------
def cost_of(cfg: Config) -> dict:
    """The cost metric: ``model.cost.cost_summary(cfg, 'processor')`` plus ``operand_bits``
    = sum over multipliers of (width_a + width_b).  Configurations are ordered by the pair
    ``(multipliers, operand_bits)``, lexicographically (:func:`cheaper`)."""
    from .cost import cost_summary
    c = cost_summary(cfg, "processor")
    c = dict(c)
    c["operand_bits"] = int(sum(d["count"] * (d["widths"][0] + d["widths"][1])
                                for d in c["by_width"]))
    c["bit_product"] = int(sum(d["count"] * d["widths"][0] * d["widths"][1]
                               for d in c["by_width"]))
    c["key"] = [c["multipliers"], c["operand_bits"]]
    return c


def cheaper(a: dict, b: dict) -> bool:
    """Is cost ``a`` strictly cheaper than cost ``b`` (lexicographic multipliers, bits)?"""
    return tuple(a["key"]) < tuple(b["key"])


# --- the search -------------------------------------------------------------------------------
#: theta_max candidates (degrees), widest first
THETA_LADDER = (90.0, 60.0, 45.0, 30.0, 20.0, 15.0, 10.0, 7.5, 5.0, 3.0, 2.0, 1.0)
#: integer knobs searched by coordinate descent, in this order, each stepped down by 1
KNOBS = ("deg_cos", "deg_recip", "deg_dich", "normal_frac", "coef_frac", "guard")


def choose_theta(tri_nrm, split_budget: float, ladder=THETA_LADDER, forced=None) -> dict:
    """The smallest ladder value whose splitting adds at most ``split_budget`` x the
    triangles (a narrower theta_max narrows every polynomial's domain, so it can only keep
    or lower the cost at equal accuracy; the budget bounds the extra triangles, i.e. the
    throughput lost).  Returns the choice, the counts for every ladder value and the
    next-smaller value with why it was not taken."""
    n = len(tri_nrm)
    sp = spread_deg(tri_nrm)
    maxsp = float(sp.max())
    limit = int(math.floor(n * (1 + split_budget))) + 1
    if forced is not None:
        cnt = split_count(tri_nrm, forced)
        ch = {"theta_max_deg": float(forced), "triangles": cnt, "extra": (cnt - n) / n,
              "split_input_triangles": int((sp > forced * (1 + 1e-12)).sum())}
        return {"chosen": ch, "ladder": [ch], "next": None, "forced": True,
                "max_spread_deg": maxsp, "budget": split_budget}
    rows = []
    for th in ladder:                    # widest first; the count only grows as theta falls
        cnt = split_count(tri_nrm, th, limit=limit)
        r = {"theta_max_deg": th, "triangles": cnt, "extra": (cnt - n) / n,
             "split_input_triangles": int((sp > th * (1 + 1e-12)).sum()),
             "within_budget": cnt <= n * (1 + split_budget) + 1e-9}
        if r["extra"] > split_budget and cnt >= limit:
            r["triangles_at_least"] = True
        rows.append(r)
        if not r["within_budget"]:
            break
    ok = [r for r in rows if r["within_budget"]]
    if ok:
        ch, nxt = ok[-1], (rows[len(ok)] if len(rows) > len(ok) else None)
    else:                                 # even the widest theta_max exceeds the budget
        ch, nxt = dict(rows[0]), None
        ch["triangles"] = split_count(tri_nrm, ch["theta_max_deg"])
        ch["extra"] = (ch["triangles"] - n) / n
        ch.pop("triangles_at_least", None)
    return {"chosen": ch, "ladder": rows, "next": nxt, "forced": False, "max_spread_deg": maxsp,
            "budget": split_budget, "over_budget": not ok}


def choose_w(cam: Camera, tri_pos, max_texel_px: float, choices=(5, 9), forced=None,
             percentile: float = 95.0) -> dict:
    """The smallest ``w`` whose lattice spacing on screen -- the longest projected edge over
    the ``2(w-1)`` lattice steps along it -- is at most ``max_texel_px`` pixels for
    ``percentile`` % of the triangles in view (coarser, the lighting texture is magnified
    and highlights blur; the model's accuracy is checked at the lattice points either way).
    Falls back to the largest choice, with ``magnified`` set, when none qualifies."""
    sz = screen_sizes(cam, tri_pos)
    e = sz["max_edge_px"][sz["in_view"]]
    pe = float(np.percentile(e, percentile)) if len(e) else 0.0
    rows = [{"w": w, "S": 2 * w - 1, "texel_px": pe / (2 * (w - 1)),
             "ok": pe / (2 * (w - 1)) <= max_texel_px} for w in sorted(choices)]
    if forced is not None:
        r = next((r for r in rows if r["w"] == forced),
                 {"w": forced, "S": 2 * forced - 1, "texel_px": pe / (2 * (forced - 1))})
        return {"chosen": r, "rows": rows, "edge_px_percentile": pe, "forced": True,
                "in_view": int(len(e))}
    ok = [r for r in rows if r["ok"]]
    ch = ok[0] if ok else rows[-1]
    i = rows.index(ch)
    return {"chosen": ch, "rows": rows, "prev": rows[i - 1] if i > 0 else None,
            "edge_px_percentile": pe, "percentile": percentile, "max_texel_px": max_texel_px,
            "magnified": not ok, "forced": False, "in_view": int(len(e))}


@dataclass
class SearchResult:
    cfg: Config
    metrics: dict
    cost: dict
    checks: list
    path: list
    theta: dict
    w: dict
    evaluations: int
    seconds: float


def _try(base: Config, **kw):
    try:
        return base.replace(**kw), None
    except ConfigError as e:
        return None, str(e)


def _meets(m: dict, cfg: Config) -> bool:
    """Measured *and* bounded: the evaluator's verdict and a derived error bound that is not
    vacuous (:func:`model.bounds.is_bounded`; a vacuous bound allows reversed normals)."""
    if not m["meets_target"]:
        return False
    from .bounds import is_bounded
    return is_bounded(cfg)


def search(ev: Evaluator, w: int, theta_max_deg: float, spec_exp: int, out_bits: int,
           start: Config | None = None, knobs=KNOBS, log=None, name: str = "scene") -> SearchResult:
    """Coordinate descent for the cheapest configuration meeting ``ev.target``, at fixed
    ``w`` and ``theta_max`` (chosen from the scene: :func:`choose_w`, :func:`choose_theta`).

    Start: the ``default`` preset's form (recurrence), variable (``s``), fit (minimax),
    rounding and degrees/widths, with the scene's ``w``, ``theta_max``, ``spec_exp`` and
    ``out_bits``.  If that misses the target, the widths (F, C) and then the degrees are
    raised until it meets it.  Then, repeatedly, each knob of :data:`KNOBS` is stepped down
    by one while the target is still met; the loop ends when a full pass changes nothing,
    so every single next-cheaper step (knob - 1) of the result fails the target (or is
    outside the configuration's range), which ``checks`` records with the cost and error of
    each step.  Meeting the target means measured *and* bounded (:func:`_meets`): a
    configuration whose derived bound is vacuous never does.
    """
    log = log or (lambda s: None)
    t0 = time.perf_counter()
    base = preset("default").replace(name=name, w=w, theta_max_deg=float(theta_max_deg),
                                     spec_exp=spec_exp, out_bits=out_bits)
    cur = start or base
    path = []
    m = ev(cur)
    path.append({"step": "start", "config": _knobs(cur), "metrics": m})
    raises = 0
    while not _meets(m, cur):
        raises += 1
        if raises > 12:
            raise SceneError(f"no configuration of the search space meets the target "
                             f"(diffuse <= {ev.target.diffuse_lsb} LSB, specular <= "
                             f"{ev.target.specular_lsb} LSB) at w = {w}, theta_max = "
                             f"{theta_max_deg} deg; last tried {_knobs(cur)}: {m}")
        kw = {"normal_frac": min(28, cur.normal_frac + 2), "coef_frac": min(32, cur.coef_frac + 2)}
        if raises > 3:
            kw.update(deg_cos=min(6, cur.deg_cos + 1), deg_recip=min(6, cur.deg_recip + 1),
                      deg_dich=min(6, cur.deg_dich + 1), guard=min(8, cur.guard + 1))
        nxt, err = _try(cur, **kw)
        if nxt is None:
            raise SceneError(f"cannot widen the configuration to meet the target: {err}")
        cur = nxt
        m = ev(cur)
        path.append({"step": f"raise {kw}", "config": _knobs(cur), "metrics": m})
        log(f"  start misses the target; raised to {_knobs(cur)}: diffuse "
            f"{m['diffuse_lsb']:.3f}, specular {m['specular_lsb']:.3f} LSB")
    changed = True
    while changed:
        changed = False
        for k in knobs:
            while True:
                v = getattr(cur, k)
                cand, err = _try(cur, **{k: v - 1})
                if cand is None:
                    break
                mc = ev(cand)
                ok = _meets(mc, cand)
                path.append({"step": f"{k} {v} -> {v - 1}", "config": _knobs(cand),
                             "metrics": mc, "accepted": ok})
                log(f"  {k:11s} {v:2d} -> {v - 1:2d}: diffuse {mc['diffuse_lsb']:.3f}, "
                    f"specular {mc['specular_lsb']:.3f} LSB"
                    f"{' (early exit)' if mc.get('early_exit') else ''} -> "
                    f"{'accept' if ok else 'fails'}")
                if not ok:
                    break
                cur, m, changed = cand, mc, True
    m = ev(cur, early_exit=False)
    cost = cost_of(cur)
    checks = []
    for k in knobs:
        v = getattr(cur, k)
        cand, err = _try(cur, **{k: v - 1})
        row = {"knob": k, "value": v, "step": v - 1}
        if cand is None:
            row.update(result="outside the configuration's range", error=err)
        else:
            mc = ev(cand)         # an early exit already proves the failure (max >= target)
            cc = cost_of(cand)
            row.update(metrics=mc, cost={"multipliers": cc["multipliers"],
                                         "operand_bits": cc["operand_bits"]},
                       cheaper=cheaper(cc, cost), fails=not _meets(mc, cand))
            row["result"] = "fails the target" if row["fails"] else "MEETS the target"
            if row["fails"] and mc["meets_target"]:
                row["result"] = "measured within the target, but its derived bound is vacuous"
        checks.append(row)
    return SearchResult(cur, m, cost, checks, path, {}, {}, ev.evaluations,
                        time.perf_counter() - t0)


def _knobs(cfg: Config) -> dict:
    return {k: getattr(cfg, k) for k in ("w", "theta_max_deg") + KNOBS}
