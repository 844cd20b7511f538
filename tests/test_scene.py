"""Scene sizing, through the names :mod:`model.scene` gathers: mesh loading, validation and
repair (a test per bad-mesh case) and vertex normals (model.mesh), spread and splitting
(model.split), camera and screen size (model.camera), the theta/w choices, the evaluator and
the configuration search (model.sizing)."""
import logging
import math
import os

import numpy as np
import pytest

from chebyshade.model import Config, InputError, Light, preset
from chebyshade.model import scene as sc
from chebyshade.model import reference as ref
from chebyshade.model.errors import compare
from chebyshade.model.api import quantise_inputs, run_raw
from chebyshade.model.sizing import _take_light

#: the shared meshes next to the clone (``CHEBYSHADE_MESHES`` overrides, e.g. for a worktree)
MESH_DIR = os.environ.get("CHEBYSHADE_MESHES") or os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "meshes")


def write_obj(path, verts, faces, normals=None):
    with open(path, "w") as f:
        for v in verts:
            f.write("v " + " ".join(repr(float(c)) for c in v) + "\n")
        if normals is not None:
            for n in normals:
                f.write("vn " + " ".join(repr(float(c)) for c in n) + "\n")
        for t in faces:
            if normals is not None:
                f.write("f " + " ".join(f"{i + 1}//{i + 1}" for i in t) + "\n")
            else:
                f.write("f " + " ".join(str(i + 1) for i in t) + "\n")
    return str(path)


def tetra():
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return v, f


# --- loading and built-ins ----------------------------------------------------------------
@pytest.mark.parametrize("name", sc.builtin_names())
def test_builtins_load_and_are_clean(name):
    p = sc.prepare(sc.load_mesh(name))
    assert p.warnings == []
    assert p.stats["nonmanifold_edges"] == 0 and p.stats["boundary_edges"] == 0
    assert np.allclose(np.linalg.norm(p.tri_nrm, axis=-1), 1)
    # closed and outward: the corner normals agree with the face normals
    fn, _, _ = sc.face_normals_angles(p.vertices, p.faces)
    assert (np.einsum("fx,fkx->fk", fn, p.tri_nrm) > 0).all()


def test_vertex_normals_match_trimesh():
    import trimesh
    m = trimesh.creation.torus(1.0, 0.35, 24, 12)
    vn, ok = sc.vertex_normals(np.asarray(m.vertices), np.asarray(m.faces))
    logging.disable(logging.CRITICAL)           # trimesh logs its scipy fallback
    try:
        tn = np.asarray(m.vertex_normals)
    finally:
        logging.disable(logging.NOTSET)
    assert ok.all()
    assert np.allclose(vn, tn, atol=1e-9)


def test_obj_file_normals_are_used(tmp_path):
    v, f = tetra()
    n = v + [0.2, 0.0, 0.1]                        # not the computed normals
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = sc.prepare(sc.load_mesh(write_obj(tmp_path / "t.obj", v, f, n)))
    assert p.normals_source == "file" and p.warnings == []
    assert np.allclose(p.tri_nrm, n[f], atol=1e-12)
    assert not np.allclose(p.tri_nrm, sc.vertex_normals(p.vertices, p.faces)[0][p.faces])


def test_spread_icosphere1():
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    s = sc.spread_deg(p.tri_nrm)
    assert s.shape == (80,)
    assert abs(s.max() - 36.0) < 0.1 and s.min() > 30


# --- bad meshes: one test per case -----------------------------------------------------------
def test_missing_file():
    with pytest.raises(FileNotFoundError, match="no such file.*built-in"):
        sc.load_mesh("/nonexistent/mesh.obj")


def test_unreadable_file(tmp_path):
    p = tmp_path / "bad.ply"
    p.write_bytes(b"this is not a ply file\x00\x01")
    with pytest.raises(sc.SceneError, match="cannot be read"):
        sc.load_mesh(str(p))


def test_empty_mesh_is_an_error(tmp_path):
    path = write_obj(tmp_path / "e.obj", [[0, 0, 0], [1, 0, 0]], [])
    with pytest.raises(sc.SceneError, match="empty: it has no triangles"):
        sc.prepare(sc.load_mesh(path))


def test_nan_vertex_is_an_error_naming_it():
    v, f = tetra()
    v[2, 1] = np.nan
    # the file's numbers count from 1: v[2] is vertex 3, used first by face 1
    with pytest.raises(sc.SceneError, match=r"vertex 3 has non-finite coordinates.*used by face 1;"):
        sc.prepare(sc.Mesh("nan", v, f))


def test_bad_face_index_is_an_error():
    v, f = tetra()
    f = np.vstack([f, [0, 1, 7]])
    with pytest.raises(sc.SceneError, match=r"face 5 refers to vertices \[1, 2, 8\] \(counting "
                                            r"from 1\) but the mesh has 4 vertices"):
        sc.prepare(sc.Mesh("idx", v, f))


def test_degenerate_triangles_are_removed_with_a_warning():
    v, f = tetra()
    v = np.vstack([v, [[0, 0, 0], [1, 0, 0], [2, 0, 0]]])       # collinear: zero area
    f2 = np.vstack([f, [[0, 0, 1], [4, 5, 6]]])                   # repeated vertex; zero area
    p = sc.prepare(sc.Mesh("deg", v, f2))
    assert p.stats["removed_degenerate"] == 2 and len(p.faces) == 4
    assert any("removed 2 degenerate triangles" in w and "faces 5, 6" in w for w in p.warnings)


def test_only_degenerate_triangles_is_an_error():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    with pytest.raises(sc.SceneError, match="no triangle is left"):
        sc.prepare(sc.Mesh("line", v, np.array([[0, 1, 2]])))


def test_duplicate_triangles_are_removed_with_a_warning():
    v, f = tetra()
    p = sc.prepare(sc.Mesh("dup", v, np.vstack([f, f[1][::-1]])))
    assert p.stats["removed_duplicate"] == 1 and len(p.faces) == 4
    assert any("duplicate triangle" in w and ": faces 5" in w for w in p.warnings)


def test_nonmanifold_is_an_error_or_allowed_with_a_warning():
    v, f = tetra()
    v = np.vstack([v, [[3, 3, 3]]])
    f = np.vstack([f, [0, 1, 4]])                    # a fin on edge 0-1: three triangles
    with pytest.raises(sc.SceneError, match=r"non-manifold: 1 edge.*vertices \[1, 2\], faces "
                                            r"1, 2, 5\).*--allow-nonmanifold"):
        sc.prepare(sc.Mesh("nm", v, f))
    p = sc.prepare(sc.Mesh("nm", v, f), allow_nonmanifold=True)
    assert p.stats["nonmanifold_edges"] == 1
    assert any("non-manifold" in w and "kept (allowed)" in w for w in p.warnings)


def test_missing_normals_are_computed_with_a_warning(tmp_path):
    v, f = tetra()
    p = sc.prepare(sc.load_mesh(write_obj(tmp_path / "nn.obj", v, f)))
    assert p.normals_source == "computed"
    assert any("no vertex normals in the file: computed" in w for w in p.warnings)
    with pytest.raises(sc.SceneError, match="no vertex normals in the file"):
        sc.prepare(sc.load_mesh(str(tmp_path / "nn.obj")), normals="file")


def test_bad_file_normals_are_replaced_with_a_warning(tmp_path):
    v, f = tetra()
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    n[1] = 0.0                                      # zero
    n[2] = [np.nan, 0, 1]                           # non-finite
    p = sc.prepare(sc.Mesh("bn", v, f, n))
    assert any("2 file vertex normals non-finite or zero" in w and "vertices 2, 3" in w
               for w in p.warnings)
    comp, _ = sc.vertex_normals(p.vertices, p.faces)
    # vertices 1 and 2 (by position) get computed normals, the others keep the file's
    replaced = (np.isclose(p.tri_pos, v[1]).all(-1) | np.isclose(p.tri_pos, v[2]).all(-1))
    filen = p.tri_pos / np.linalg.norm(p.tri_pos, axis=-1, keepdims=True)
    assert replaced.sum() == 6
    assert np.allclose(p.tri_nrm, np.where(replaced[..., None], comp[p.faces], filen))


def test_nonunit_file_normals_are_normalised_with_a_warning():
    v, f = tetra()
    n = 3.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    p = sc.prepare(sc.Mesh("nu", v, f, n))
    assert any("normalised 4 file vertex normals that were not unit" in w for w in p.warnings)
    n[1:] /= 3.0                                    # one left non-unit
    p = sc.prepare(sc.Mesh("nu", v, f, n))
    assert any("normalised 1 file vertex normal that was not unit (length 3)" in w
               for w in p.warnings), p.warnings
    assert np.allclose(np.linalg.norm(p.tri_nrm, axis=-1), 1)


def test_cancelling_normals_fall_back_to_face_normals():
    # vertex 0 is shared by a +z triangle and a -z triangle with equal angles there: the
    # angle-weighted sum vanishes
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 4, 3]])
    fn, _, _ = sc.face_normals_angles(v, f)
    assert np.allclose(fn, [[0, 0, 1], [0, 0, -1]])
    p = sc.prepare(sc.Mesh("cancel", v, f))
    assert any("1 vertex without a defined normal" in w and "vertices 1)" in w for w in p.warnings)
    assert np.allclose(p.tri_nrm[0, 0], fn[0]) and np.allclose(p.tri_nrm[1, 0], fn[1])
    assert np.allclose(p.tri_nrm[:, 1:], fn[:, None, :])


def test_inconsistent_winding_is_reported():
    v, f = tetra()
    f = f.copy()
    f[3] = f[3][::-1]
    p = sc.prepare(sc.Mesh("wind", v, f))
    assert p.stats["inconsistent_winding_edges"] == 3
    assert any("3 edges join triangles of opposite winding" in w for w in p.warnings), p.warnings


def test_uv_seams_are_merged():
    v, f = tetra()
    v2 = np.vstack([v, v[0:1]])                     # vertex 4 duplicates vertex 0
    f2 = f.copy()
    f2[0, 0] = 4
    p = sc.prepare(sc.Mesh("seam", v2, f2))
    assert len(p.vertices) == 4 and p.stats["boundary_edges"] == 0
    assert any("merged 1 vertices" in n for n in p.notes)


# --- meshes users have: quads, n-gons, other encodings, the file's own numbers --------------
CUBE_V = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]
CUBE_QUADS = [[1, 4, 3, 2], [5, 6, 7, 8], [1, 2, 6, 5], [2, 3, 7, 6], [3, 4, 8, 7], [4, 1, 5, 8]]


def _cube_obj(path, comment=b"# a cube of quads\n", extra=b""):
    text = comment + b"".join(b"v %d %d %d\n" % tuple(v) for v in CUBE_V) + extra + \
        b"".join(b"f " + b" ".join(b"%d" % i for i in q) + b"\n" for q in CUBE_QUADS)
    path.write_bytes(text)
    return str(path)


def _fan_expected(quads):
    """Each quad (1-based) as the two triangles of a fan from its first corner (0-based)."""
    return [[q[0] - 1, q[k] - 1, q[k + 1] - 1] for q in quads for k in (1, 2)]


def test_quad_only_obj_is_triangulated_with_a_warning(tmp_path):
    m = sc.load_mesh(_cube_obj(tmp_path / "cube.obj"))
    assert m.faces.tolist() == _fan_expected(CUBE_QUADS)
    assert m.face_ids.tolist() == [1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6]
    p = sc.prepare(m)
    assert any("triangulated 6 faces with more than 3 corners (6 with 4 corners) into 12 "
               "triangles" in w for w in p.warnings), p.warnings
    # a closed cube, consistently wound outwards: no boundary, no winding complaint
    assert p.stats["boundary_edges"] == 0 and p.stats["inconsistent_winding_edges"] == 0
    fn, area2, _ = sc.face_normals_angles(p.vertices, p.faces)
    centre = p.tri_pos.mean(axis=1) - 0.5
    assert (np.einsum("fx,fx->f", fn, centre) > 0).all() and np.allclose(area2, 1.0)


def test_ngon_obj_is_a_fan_and_triangles_are_kept(tmp_path):
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    v = np.c_[np.cos(ang), np.sin(ang), np.zeros(6)]
    path = tmp_path / "hex.obj"
    path.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in v) +
                    "v 0 0 1\nf 1 2 3 4 5 6\nf 1 7 2\n")
    m = sc.load_mesh(str(path))
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 6, 1]]
    assert m.face_ids.tolist() == [1, 1, 1, 1, 2]
    assert any("1 face with more than 3 corners (1 with 6 corners) into 4 triangles" in w
               for w in m.warnings)


def test_latin1_obj_loads_without_charset_detection(tmp_path, monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_charset(name, *a, **kw):             # the failure of the issue: not installed
        if name.split(".")[0] in ("charset_normalizer", "chardet"):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_import(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_charset)
    path = _cube_obj(tmp_path / "latin.obj", comment="# cube modélisé à Orléans\n".encode("latin-1"))
    m = sc.load_mesh(path)
    assert m.faces.tolist() == _fan_expected(CUBE_QUADS)
    assert any("not UTF-8 (byte 0xe9" in w and "Latin-1" in w for w in m.warnings)
    utf = sc.load_mesh(_cube_obj(tmp_path / "utf8.obj", comment="# modélisé\n".encode()))
    assert not any("UTF-8" in w for w in utf.warnings)


def test_obj_face_index_out_of_range_names_the_files_numbers(tmp_path):
    bad = _cube_obj(tmp_path / "oob.obj", extra=b"")
    with open(bad, "ab") as f:
        f.write(b"f 1 2 12\n")                  # face 7; the file has 8 vertices
    with pytest.raises(InputError, match=r"oob.obj': face 7 refers to vertex 12, but the "
                                            r"file has 8 vertices"):
        sc.load_mesh(bad)
    neg = tmp_path / "neg.obj"
    neg.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n")
    with pytest.raises(sc.SceneError, match=r"face 1 \(line 4\) refers to vertex -4, but only "
                                            r"3 vertices precede that line"):
        sc.load_mesh(str(neg))
    zero = tmp_path / "zero.obj"
    zero.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
    with pytest.raises(sc.SceneError, match="refers to vertex 0, but OBJ numbers start at 1"):
        sc.load_mesh(str(zero))
    two = tmp_path / "two.obj"
    two.write_text("v 0 0 0\nv 1 0 0\nf 1 2\n")
    with pytest.raises(sc.SceneError, match=r"face 1 \(line 3\) has 2 corners"):
        sc.load_mesh(str(two))
    junk = tmp_path / "junk.obj"
    junk.write_text("v 0 0 zero\n")
    with pytest.raises(sc.SceneError, match=r"line 1 \('v 0 0 zero'\) cannot be read"):
        sc.load_mesh(str(junk))


def test_negative_and_slashed_obj_indices(tmp_path):
    path = tmp_path / "rel.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf -3/1/1 -2/1/1 -1/1/1\n")
    m = sc.load_mesh(str(path))
    assert m.faces.tolist() == [[0, 1, 2]] and m.normals.tolist() == [[0, 0, 1]] * 3


def test_messages_use_the_files_numbers_after_unused_vertices_are_dropped(tmp_path):
    """Vertices 1-3 are unused; with normals (v//vn) the loader keeps only used vertices,
    yet a message names the file's vertex 6, not a shifted index."""
    path = tmp_path / "unused.obj"
    path.write_text("v 9 9 9\nv 8 8 8\nv 7 7 7\n"
                    "v 0 0 0\nv 1 0 0\nv nan 1 0\nv 1 1 0\n"
                    "vn 0 0 1\nf 4//1 5//1 7//1\nf 4//1 7//1 6//1\n")
    m = sc.load_mesh(str(path))
    assert m.vertex_ids.tolist() == [4, 5, 7, 6] and len(m.vertices) == 4
    with pytest.raises(sc.SceneError, match=r"vertex 6 has non-finite coordinates.*used by face 2;"):
        sc.prepare(m)


def test_duplicate_face_named_by_its_file_number_after_triangulation(tmp_path):
    path = _cube_obj(tmp_path / "dup.obj")
    with open(path, "ab") as f:
        f.write(b"f 7 6 2\n")                   # face 7 repeats a triangle of quad 4
    p = sc.prepare(sc.load_mesh(path))
    assert any("removed 1 duplicate triangle" in w and "faces 7" in w for w in p.warnings), \
        p.warnings


def _ply(path, faces, binary=False):
    import struct
    head = ("ply\nformat " + ("binary_little_endian" if binary else "ascii") + " 1.0\n"
            f"element vertex {len(CUBE_V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(faces)}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    if binary:
        body = b"".join(struct.pack("<3f", *v) for v in CUBE_V) + b"".join(
            struct.pack(f"<B{len(f)}i", len(f), *f) for f in faces)
    else:
        body = "".join(f"{v[0]} {v[1]} {v[2]}\n" for v in CUBE_V).encode() + "".join(
            f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces).encode()
    path.write_bytes(head + body)
    return str(path)


@pytest.mark.parametrize("binary", [False, True])
def test_quad_only_ply_is_triangulated(tmp_path, binary):
    quads0 = [[i - 1 for i in q] for q in CUBE_QUADS]
    m = sc.load_mesh(_ply(tmp_path / "cube.ply", quads0, binary))
    assert m.faces.tolist() == _fan_expected(CUBE_QUADS)
    assert m.face_ids.tolist() == [1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6]
    p = sc.prepare(m)
    assert p.stats["boundary_edges"] == 0 and p.stats["inconsistent_winding_edges"] == 0
    assert any("triangulated 6 faces" in w for w in p.warnings)


@pytest.mark.parametrize("binary", [False, True])
def test_latin1_ply_header_loads(tmp_path, binary):
    path = _ply(tmp_path / "l.ply", [[i - 1 for i in q] for q in CUBE_QUADS], binary)
    data = open(path, "rb").read().replace(
        b"element vertex", "comment modélisé\nelement vertex".encode("latin-1"), 1)
    open(path, "wb").write(data)
    m = sc.load_mesh(path)
    assert m.faces.tolist() == _fan_expected(CUBE_QUADS)
    assert any("not UTF-8" in w for w in m.warnings)


def test_mixed_ply_keeps_the_file_order_and_a_bad_index_names_the_face(tmp_path):
    faces = [[0, 3, 2, 1], [4, 5, 6], [4, 6, 7]]
    m = sc.load_mesh(_ply(tmp_path / "mixed.ply", faces))
    assert m.faces.tolist() == [[0, 3, 2], [0, 2, 1], [4, 5, 6], [4, 6, 7]]
    assert m.face_ids.tolist() == [1, 1, 2, 3]
    bad = _ply(tmp_path / "bad.ply", [[0, 1, 2], [0, 2, 9]])
    with pytest.raises(InputError, match=r"bad.ply': face 2 refers to vertex 10 \(counting "
                                            r"from 1\), but the file has 8 vertices"):
        sc.load_mesh(bad)


def test_scene_cli_reads_a_latin1_quad_obj_without_a_traceback(tmp_path, capsys):
    from chebyshade.gen.cli import main
    bad = _cube_obj(tmp_path / "oob.obj", comment="# é\n".encode("latin-1"))
    with open(bad, "ab") as f:
        f.write(b"f 1 2 12\n")
    assert main(["scene", bad, "-o", str(tmp_path / "out"), "--no-verilog"]) == 2
    err = capsys.readouterr().err
    assert "face 7 refers to vertex 12" in err and "Traceback" not in err


# --- camera, screen size ----------------------------------------------------------------------
def test_screen_size_of_a_known_triangle():
    cam = sc.Camera(eye=(0, 0, 10), target=(0, 0, 0), fov_deg=90.0, width=200, height=200)
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=float)
    s = sc.screen_sizes(cam, tri)
    f = 100 / math.tan(math.radians(45))            # focal length in px
    assert np.isclose(s["max_edge_px"][0], math.sqrt(2) * f / 10)
    assert np.isclose(s["area_px"][0], 0.5 * (f / 10) ** 2)
    assert s["in_view"][0]
    xy, z = sc.project(cam, tri[0])
    assert np.allclose(xy[0], [100, 100]) and np.allclose(xy[2], [100, 100 - f / 10])


def test_auto_camera_frames_the_mesh():
    p = sc.prepare(sc.load_mesh("torus"))
    cam = sc.auto_camera(p.vertices, width=128, height=96)
    xy, z = sc.project(cam, p.vertices)
    assert (z > 0).all()
    assert xy[:, 0].min() >= 0 and xy[:, 0].max() <= 128
    assert xy[:, 1].min() >= 0 and xy[:, 1].max() <= 96


# --- splitting ---------------------------------------------------------------------------------
def test_split_bounds_spread_and_keeps_area_and_edges():
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    pos, nrm, parent, depth = sc.split_triangles(p.tri_pos, p.tri_nrm, 10.0)
    assert (sc.spread_deg(nrm) <= 10.0 + 1e-9).all()
    assert len(pos) == sc.split_count(p.tri_nrm, 10.0)
    assert depth.max() == 2 and len(pos) == 80 * 16
    area = lambda t: 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=-1)  # noqa
    for k in range(80):
        assert np.isclose(area(pos[parent == k]).sum(), area(p.tri_pos[k:k + 1])[0])
    assert np.allclose(np.linalg.norm(nrm, axis=-1), 1)


def test_split_child_edge_lies_on_parent_row():
    """One level of splitting: the child (A, M_AB, M_AC) edge A->M_AB holds the parent's
    equal-angle row A->B at twice the density (no seam against an unsplit neighbour)."""
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    pos, nrm, parent, depth = sc.split_triangles(p.tri_pos[:1], p.tri_nrm[:1], 30.0)
    child = nrm[(depth == 1)][0]                      # (A, M_AB, M_AC) comes first
    w = 9
    par = ref.normal_block(*p.tri_nrm[0], w)
    kid = ref.normal_block(*child, w)
    assert np.allclose(kid[0, 0:17:2], par[0, 0:9], atol=1e-12)
    assert np.allclose(kid[0:17:2, 0], par[0:9, 0], atol=1e-12)


def test_split_antiparallel_is_an_error():
    tri_n = np.array([[[0, 0, 1], [0, 0, -1], [1, 0, 0]]], dtype=float)
    with pytest.raises(sc.SceneError, match="triangle 0: two vertex normals are antiparallel"):
        sc.split_triangles(np.zeros((1, 3, 3)), tri_n, 45.0)


def test_choose_theta_smallest_within_budget():
    p = sc.prepare(sc.load_mesh("icosphere-2"))      # spreads 17-18.4 deg
    r = sc.choose_theta(p.tri_nrm, 0.10)
    assert r["chosen"]["theta_max_deg"] == 20.0 and r["chosen"]["extra"] == 0
    assert r["next"]["theta_max_deg"] == 15.0 and not r["next"]["within_budget"]
    big = sc.choose_theta(p.tri_nrm, 100.0)          # a huge budget allows splitting
    assert big["chosen"]["theta_max_deg"] < 15.0


def test_choose_w_from_screen_size():
    p = sc.prepare(sc.load_mesh("icosphere-3"))
    small = sc.choose_w(sc.auto_camera(p.vertices, width=96, height=96), p.tri_pos, 2.0)
    large = sc.choose_w(sc.auto_camera(p.vertices, width=1024, height=1024), p.tri_pos, 2.0)
    assert small["chosen"]["w"] == 5 and not small["magnified"]
    assert large["chosen"]["w"] == 9 and large["prev"]["w"] == 5 and not large["prev"]["ok"]
    assert large["magnified"]


# --- evaluator, cost, search -------------------------------------------------------------------
def small_scene(name="icosphere-1", probes=1):
    p = sc.prepare(sc.load_mesh(name))
    cam = sc.auto_camera(p.vertices, width=64, height=64)
    light = sc.scene_light(cam, p.tri_pos)
    return p, cam, [light] + sc.probe_lights(p.tri_nrm, light, probes)


def test_evaluator_agrees_with_errors_compare():
    p, cam, lights = small_scene()
    cfg = preset("default").replace(name="t", theta_max_deg=40.0, normal_frac=10, coef_frac=12)
    ev = sc.Evaluator(p.tri_nrm, lights[:1], cfg.spec_exp, cfg.out_bits, sc.Target(), chunk=32)
    m = ev(cfg, early_exit=False)
    raw = run_raw(quantise_inputs(p.tri_nrm, cfg, lights[0]), cfg)
    c = compare(cfg, p.tri_nrm, lights[0], raw)
    assert m["diffuse_lsb"] == pytest.approx(c["diffuse"]["max_lsb"], abs=1e-9)
    assert m["specular_lsb"] == pytest.approx(c["specular"]["max_lsb"], abs=1e-9)
    assert m["triangles_checked"] == 80


def test_evaluator_early_exit_is_a_lower_bound():
    p, cam, lights = small_scene()
    cfg = preset("default").replace(name="t", theta_max_deg=40.0, normal_frac=7, coef_frac=9)
    ev = sc.Evaluator(p.tri_nrm, lights, cfg.spec_exp, cfg.out_bits, sc.Target(), chunk=16)
    quick, full = ev(cfg), ev(cfg, early_exit=False)
    assert not quick["meets_target"] and not full["meets_target"]
    assert quick["triangles_checked"] < full["triangles_checked"] == 80
    assert quick["specular_lsb"] <= full["specular_lsb"]
    assert quick["diffuse_lsb"] <= full["diffuse_lsb"]


def test_cost_order():
    a = sc.cost_of(preset("default"))
    b = sc.cost_of(preset("default").replace(normal_frac=12))
    c = sc.cost_of(preset("default").replace(deg_cos=2))
    assert sc.cheaper(b, a) and sc.cheaper(c, a) and not sc.cheaper(a, a)
    assert b["multipliers"] == a["multipliers"] and b["operand_bits"] < a["operand_bits"]
    assert c["multipliers"] < a["multipliers"]


def test_search_is_locally_minimal():
    p, cam, lights = small_scene()
    th = sc.choose_theta(p.tri_nrm, 0.1)["chosen"]["theta_max_deg"]
    ev = sc.Evaluator(p.tri_nrm, lights, 16, 8, sc.Target())
    r = sc.search(ev, 9, th, 16, 8)
    assert r.metrics["meets_target"] and r.metrics["triangles_checked"] == 80
    assert sc.cheaper(r.cost, sc.cost_of(preset("default").replace(theta_max_deg=th)))
    assert {c["knob"] for c in r.checks} == set(sc.KNOBS)
    for c in r.checks:
        if "metrics" in c:           # every in-range next-cheaper step is cheaper and fails
            assert c["cheaper"] and c["fails"] and not c["metrics"]["meets_target"]
        else:
            assert "outside" in c["result"] and c["step"] < Config.FIELDS[c["knob"]][0]
    # the chosen one really is within the target on every triangle and light, fresh
    ev2 = sc.Evaluator(p.tri_nrm, lights, 16, 8, sc.Target())
    assert ev2(r.cfg, early_exit=False)["meets_target"]


def test_search_raises_widths_when_the_start_misses():
    p, cam, lights = small_scene(probes=0)
    ev = sc.Evaluator(p.tri_nrm, lights, 16, 8, sc.Target(0.55, 0.6))
    start = preset("default").replace(name="s", theta_max_deg=40.0, normal_frac=9, coef_frac=10)
    r = sc.search(ev, 9, 40.0, 16, 8, start=start, knobs=("normal_frac",))
    assert r.path[0]["step"] == "start" and not r.path[0]["metrics"]["meets_target"]
    assert any(s["step"].startswith("raise") for s in r.path)
    assert r.metrics["meets_target"]
    assert r.checks[0]["fails"]


def test_search_impossible_target_is_an_error():
    p, cam, lights = small_scene(probes=0)
    few = _take_light(lights[0], np.arange(4), len(p.tri_nrm))
    ev = sc.Evaluator(p.tri_nrm[:4], [few], 16, 8, sc.Target(0.0, 0.0))
    with pytest.raises(sc.SceneError, match="no configuration of the search space meets"):
        sc.search(ev, 5, 40.0, 16, 8, knobs=())


# --- the shared test meshes ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["teapot", "spot", "suzanne"])
def test_shared_meshes_load(name):
    path = os.path.join(MESH_DIR, f"{name}.obj")
    if not os.path.exists(path):
        pytest.skip(f"{path} is absent (the shared test meshes are not on this machine)")
    m = sc.load_mesh(path)
    if name == "suzanne":                     # one edge carries a fin of three triangles
        with pytest.raises(sc.SceneError, match="non-manifold"):
            sc.prepare(m)
    p = sc.prepare(m, allow_nonmanifold=True)
    assert len(p.faces) > 400
    assert np.isfinite(p.tri_nrm).all() and np.allclose(np.linalg.norm(p.tri_nrm, axis=-1), 1)
    th = sc.choose_theta(p.tri_nrm, 0.10)
    assert th["chosen"]["theta_max_deg"] <= 90


def test_scene_and_probe_lights():
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    cam = sc.auto_camera(p.vertices, width=64, height=64)
    light = sc.scene_light(cam, p.tri_pos, L=(0, 0, 2.0), k_s=0.5)
    L = np.asarray(light.L)
    assert np.allclose(L, [0, 0, 1]) and light.k_s == 0.5
    V = np.asarray(cam.eye) - p.tri_pos.mean(axis=1)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    H = (L + V) / np.linalg.norm(L + V, axis=1, keepdims=True)
    assert np.allclose(light.H, H)
    probes = sc.probe_lights(p.tri_nrm, light, 2, seed=3)
    mean = p.tri_nrm.sum(axis=1)
    mean /= np.linalg.norm(mean, axis=1, keepdims=True)
    for pl in probes:
        assert np.allclose(np.linalg.norm(pl.L, axis=1), 1) and np.allclose(np.linalg.norm(pl.H, axis=1), 1)
        assert (np.einsum("nx,nx->n", pl.L, mean) >= math.cos(math.radians(80)) - 1e-12).all()
        assert pl.k_s == 0.5
    assert not np.allclose(probes[0].L, probes[1].L)
    with pytest.raises(InputError, match="light direction"):
        sc.scene_light(cam, p.tri_pos, L=(0, 0, 0))


# --- the worst-light criterion (issue 12) ------------------------------------------------------
SCENE_MAT = (1.0, 0.1, 0.7, 0.3)


def independent_lights(tri_nrm, k, seed):
    """``k`` seeded random lights the search never saw: L and V each within 85 deg of the
    triangle's mean normal (any light above the surface), H their half-way vector, the
    scene's material."""
    rng = np.random.default_rng(seed)
    mean = tri_nrm.sum(axis=1)
    mean /= np.linalg.norm(mean, axis=1, keepdims=True)
    out = []
    from chebyshade.model.triangles import random_unit, rotate_towards
    for _ in range(k):
        n = len(tri_nrm)
        L = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(85), n))
        V = rotate_towards(mean, random_unit(rng, n), rng.uniform(0, math.radians(85), n))
        H = (L + V) / np.linalg.norm(L + V, axis=1, keepdims=True)
        out.append(Light(L=L, H=H, I_l=SCENE_MAT[0], k_a=SCENE_MAT[1], k_d=SCENE_MAT[2],
                         k_s=SCENE_MAT[3]))
    return out


def independent_max(cfg, tri_nrm, lights):
    """Max diffuse/specular error over ``lights`` by model.errors.compare (not the Evaluator)."""
    d = s = 0.0
    for lt in lights:
        c = compare(cfg, tri_nrm, lt, run_raw(quantise_inputs(tri_nrm, cfg, lt), cfg))
        d, s = max(d, c["diffuse"]["max_lsb"]), max(s, c["specular"]["max_lsb"])
    return d, s


def test_worst_evaluator_dominates_the_scene_lights_and_describes_itself():
    p, cam, lights = small_scene(probes=2)
    cfg = preset("default").replace(name="t", theta_max_deg=40.0, normal_frac=11, coef_frac=13)
    worst = sc.Evaluator(p.tri_nrm, lights[:1], 16, 8, sc.Target(), mode="worst",
                         material=SCENE_MAT)
    scene = sc.Evaluator(p.tri_nrm, lights, 16, 8, sc.Target(), mode="scene")
    mw, ms = worst(cfg, early_exit=False), scene(cfg, early_exit=False)
    assert mw["triangles_checked"] == 80 and mw["lights"] == "worst"
    assert mw["diffuse_lsb"] >= ms["diffuse_lsb"] and mw["specular_lsb"] >= ms["specular_lsb"]
    d, s = independent_max(cfg, p.tri_nrm, independent_lights(p.tri_nrm, 3, seed=99))
    assert mw["diffuse_lsb"] >= d and mw["specular_lsb"] >= s
    assert worst.describe()["mode"] == "worst" and scene.describe()["mode"] == "scene"
    assert worst.describe()["material"]["k_s"] == 0.3
    # the worst light it reports reproduces through the API on that triangle
    e = mw["worst_light"]["specular"]
    t = worst.tris[e["triangle"]["index"]][None]
    lt = Light(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in e["light"].items()
                  if k != "V"})
    c = compare(cfg, t, lt, run_raw(quantise_inputs(t, cfg, lt), cfg))
    assert c["specular"]["max_lsb"] >= e["worst_light_max_lsb"] - 1e-9
    with pytest.raises(ValueError, match="mode"):
        sc.Evaluator(p.tri_nrm, lights, 16, 8, sc.Target(), mode="probe")


def test_search_under_the_worst_light_meets_the_target_under_unseen_lights():
    """The configuration chosen under the worst light meets its target under seeded lights
    the search never used, and every next-cheaper step fails under the same criterion
    (w = 5, the 24 widest triangles of icosphere-1 and three knobs, to keep this fast; the
    slow tier runs whole scenes)."""
    p, cam, lights = small_scene(probes=0)
    idx = np.argsort(-sc.spread_deg(p.tri_nrm), kind="stable")[:24]
    tri = p.tri_nrm[idx]
    lt = _take_light(lights[0], idx, len(p.tri_nrm))
    ev = sc.Evaluator(tri, [lt], 16, 8, sc.Target(), mode="worst", material=SCENE_MAT)
    r = sc.search(ev, 5, 45.0, 16, 8, knobs=("deg_cos", "normal_frac", "coef_frac"))
    assert r.metrics["meets_target"] and r.metrics["lights"] == "worst"
    d, s = independent_max(r.cfg, tri, independent_lights(tri, 4, seed=2024))
    assert d <= 1.0 and s <= 2.0
    assert d <= r.metrics["diffuse_lsb"] and s <= r.metrics["specular_lsb"]
    for c in r.checks:
        if "metrics" in c:
            assert c["metrics"]["lights"] == "worst" and c["fails"]


#: every built-in scene and the shared meshes, sized under the worst light (the pruned search
#: of model.worst_light: about 0.5-3 min of wall time each on 2 shared cores)
WORST_SCENES = ["icosphere-1", "icosphere-2", "icosphere-3", "icosphere-4", "torus", "capsule",
                "suzanne", "teapot", "spot"]


@pytest.mark.slow
@pytest.mark.parametrize("name", WORST_SCENES)
def test_scene_choice_meets_the_target_under_unseen_lights(name, tmp_path):
    """``chebyshade scene`` on a built-in or shared mesh (default --lights worst): the chosen
    configuration meets the target on the split scene triangles under seeded lights the
    search did not use."""
    import json

    from chebyshade.gen.cli import main
    spec = name
    extra = []
    if name in ("teapot", "spot", "suzanne"):
        spec = os.path.join(MESH_DIR, f"{name}.obj")
        if not os.path.exists(spec):
            pytest.skip(f"{spec} is absent")
        extra = ["--allow-nonmanifold"] if name == "suzanne" else []
    out = tmp_path / "o"
    rc = main(["scene", spec, "-o", str(out), "--no-verilog", "--size", "128", *extra])
    rep = json.loads((out / "scene_report.json").read_text())
    assert rc == 0 and rep["lights"]["criterion"]["mode"] == "worst"
    cfg = Config.load(out / "config.json")
    prep = sc.prepare(sc.load_mesh(spec), allow_nonmanifold=bool(extra))
    _, nrm, _, _ = sc.split_triangles(prep.tri_pos, prep.tri_nrm, cfg.theta_max_deg)
    d, s = independent_max(cfg, nrm, independent_lights(nrm, 8, seed=77))
    assert d <= 1.0 and s <= 2.0
    # the figures the search reports are the worst-light maxima of the chosen configuration
    ch = rep["chosen"]["metrics"]
    assert ch["lights"] == "worst" and ch["triangles_checked"] == ch["triangles"] == len(nrm)
    assert d <= ch["diffuse_lsb"] + 1e-9 and s <= ch["specular_lsb"] + 1e-9
