"""model.render: the lattice mapping is the inverse of DESIGN §3's barycentric layout,
bilinear sampling, the rasteriser against a brute-force per-pixel reference, image
metrics and PNGs, and the rendered proof on a small scene."""
import math

import numpy as np
import pytest

from chebyshade.model import preset, Light
from chebyshade.model import reference as ref
from chebyshade.model import render as rd
from chebyshade.model import scene as sc
from chebyshade.model.blocks import lattice_map


@pytest.mark.parametrize("w", [3, 5, 9, 17])
def test_lattice_coords_invert_the_layout(w):
    s, t = ref.barycentric(w)
    valid = lattice_map(w)[3]
    jj, ii = np.nonzero(valid)
    i, j, ilo, jlo = rd.lattice_coords(w, s[valid], t[valid])
    # collapsed rows (MB2's row j = n is all M_BC, MB3's row 2n all C) share one position:
    # there the answer is a lattice point of that position; elsewhere it is the point itself
    st = np.stack([s[valid], t[valid]], axis=1)
    _, inv, cnt = np.unique(st.round(12), axis=0, return_inverse=True, return_counts=True)
    uniq = cnt[inv.reshape(-1)] == 1
    assert uniq.sum() == valid.sum() - 2 * w        # two collapsed rows of w points
    assert np.allclose(i[uniq], ii[uniq], atol=1e-9) and np.allclose(j[uniq], jj[uniq], atol=1e-9)
    ri, rj = np.rint(i).astype(int), np.rint(j).astype(int)
    assert np.allclose(i, ri, atol=1e-9) and np.allclose(j, rj, atol=1e-9)
    assert np.allclose(s[rj, ri], s[valid]) and np.allclose(t[rj, ri], t[valid])
    n = w - 1
    # the block of each point holds it
    assert ((ilo <= i + 1e-9) & (i <= ilo + n + 1e-9) & (jlo <= j + 1e-9) & (j <= jlo + n + 1e-9)).all()


def random_bary(rng, m):
    u = rng.uniform(size=(m, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    return u[:, 0], u[:, 1]


@pytest.mark.parametrize("w", [5, 9])
def test_sampling_reproduces_barycentric_functions(w):
    """A texture holding s (or t, or any affine function of them) at the lattice points is
    reproduced exactly everywhere: the layout is bilinear in (i, j) within each block and
    the sampler interpolates bilinearly in the same block."""
    s_l, t_l = ref.barycentric(w)
    valid = lattice_map(w)[3]
    tex = np.stack([np.where(valid, np.nan_to_num(s_l), 0), np.where(valid, np.nan_to_num(t_l), 0),
                    np.where(valid, 0.2 + 0.5 * np.nan_to_num(s_l) - 0.3 * np.nan_to_num(t_l), 0)])
    rng = np.random.default_rng(3)
    s, t = random_bary(rng, 4000)
    s = np.concatenate([s, [0, 1, 0, 0.5, 0.5, 0, 0.25]])
    t = np.concatenate([t, [0, 0, 1, 0, 0.5, 0.5, 0.75]])
    i, j, ilo, jlo = rd.lattice_coords(w, s, t)
    for k, want in enumerate([s, t, 0.2 + 0.5 * s - 0.3 * t]):
        got = rd.sample(tex, np.full(len(s), k), i, j, ilo, jlo, w - 1)
        assert np.allclose(got, want, atol=1e-9)


def test_sampling_is_convex():
    w = 9
    rng = np.random.default_rng(4)
    valid = lattice_map(w)[3]
    tex = np.where(valid, rng.uniform(size=(2, 17, 17)), 0)
    s, t = random_bary(rng, 2000)
    i, j, ilo, jlo = rd.lattice_coords(w, s, t)
    v = rd.sample(tex, np.zeros(len(s), dtype=int), i, j, ilo, jlo, w - 1)
    assert v.min() >= tex[0][valid].min() - 1e-12 and v.max() <= tex[0][valid].max() + 1e-12


def brute_raster(cam, tri_pos):
    """Per pixel, per triangle: the nearest triangle whose projection covers the centre."""
    xy, z = sc.project(cam, tri_pos)
    best = np.full((cam.height, cam.width), -1)
    bd = np.full((cam.height, cam.width), np.inf)
    for y in range(cam.height):
        for x in range(cam.width):
            p = np.array([x + 0.5, y + 0.5])
            for k, (t, zz) in enumerate(zip(xy, z)):
                cr = lambda u, v: u[0] * v[1] - u[1] * v[0]  # noqa: E731
                a = cr(t[1] - t[0], t[2] - t[0])
                l0 = cr(t[1] - p, t[2] - p) / a
                l1 = cr(t[2] - p, t[0] - p) / a
                l2 = 1 - l0 - l1
                if min(l0, l1, l2) < -1e-12:
                    continue
                d = 1 / (l0 / zz[0] + l1 / zz[1] + l2 / zz[2])
                if d < bd[y, x]:
                    bd[y, x], best[y, x] = d, k
    return best, bd


def test_rasteriser_matches_brute_force():
    rng = np.random.default_rng(5)
    tris = rng.uniform(-1, 1, size=(12, 3, 3)) * [1, 1, 0.8]
    cam = sc.Camera(eye=(0.2, 0.1, 4.0), target=(0, 0, 0), fov_deg=40, width=40, height=32)
    fr = rd.rasterise(cam, tris)
    best, bd = brute_raster(cam, tris)
    img = np.full(cam.height * cam.width, -1)
    img[fr.pix] = fr.tri
    img = img.reshape(cam.height, cam.width)
    cover = best >= 0
    assert ((img >= 0) == cover).sum() >= cover.size - 2        # edge ties at most
    agree = (img == best) | ~cover
    assert agree.mean() > 0.99
    dep = np.full(cam.height * cam.width, np.inf)
    dep[fr.pix] = fr.depth
    both = (img == best) & cover
    assert np.allclose(dep.reshape(bd.shape)[both], bd[both], rtol=1e-9)


def test_rasteriser_barycentrics_are_perspective_correct():
    """The 3D point rebuilt from the barycentrics lies on the ray through the pixel
    centre, at the fragment's depth."""
    rng = np.random.default_rng(6)
    tris = rng.uniform(-1, 1, size=(6, 3, 3))
    cam = sc.Camera(eye=(0.5, 0.3, 3.0), target=(0, 0, 0), fov_deg=50, width=48, height=48)
    fr = rd.rasterise(cam, tris)
    assert len(fr.pix) > 200
    assert np.allclose(fr.bary.sum(axis=1), 1) and (fr.bary >= 0).all()
    pts = np.einsum("mk,mkx->mx", fr.bary, tris[fr.tri])
    xy, z = sc.project(cam, pts)
    px = np.stack([fr.pix % cam.width + 0.5, fr.pix // cam.width + 0.5], axis=1)
    assert np.allclose(xy, px, atol=1e-6)
    assert np.allclose(z, fr.depth, rtol=1e-9)


def test_rasteriser_has_no_holes_on_shared_edges():
    quad = np.array([[[-1, -1, 0], [1, -1, 0], [1, 1, 0]], [[-1, -1, 0], [1, 1, 0], [-1, 1, 0]]],
                    dtype=float)
    cam = sc.Camera(eye=(0, 0, 3), target=(0, 0, 0), fov_deg=60, width=64, height=64)
    fr = rd.rasterise(cam, quad, max_pairs=100)                 # many batches too
    xy, _ = sc.project(cam, quad[0])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    xs, ys = np.meshgrid(np.arange(64) + 0.5, np.arange(64) + 0.5)
    inside = (xs > lo[0]) & (xs < hi[0]) & (ys > lo[1]) & (ys < hi[1])
    got = np.zeros(64 * 64, dtype=bool)
    got[fr.pix] = True
    assert (got.reshape(64, 64) == inside).all()
    assert len(np.unique(fr.pix)) == len(fr.pix)


def test_behind_camera_is_culled():
    tris = np.array([[[0, 0, 5], [1, 0, 5], [0, 1, 5]], [[0, 0, -1], [1, 0, -1], [0, 1, -1]]],
                    dtype=float)
    cam = sc.Camera(eye=(0, 0, 3), target=(0, 0, -1), fov_deg=60, width=16, height=16)
    fr = rd.rasterise(cam, tris)
    assert fr.culled == 1 and (fr.tri == 1).all()


def test_image_metrics_and_png(tmp_path):
    a = np.full((4, 5, 3), 0.5)
    b = a.copy()
    b[1, 2, 0] += 3 / 256
    mask = np.ones((4, 5), dtype=bool)
    m = rd.image_metrics(a, b, mask)
    assert m["max_lsb"] == pytest.approx(3) and m["max_png_codes"] == 3
    assert m["psnr_db"] == pytest.approx(10 * math.log10(255 ** 2 / (9 / 60)))
    assert rd.image_metrics(a, a, mask)["psnr_db"] == float("inf")
    rd.write_png(tmp_path / "x.png", b)
    from PIL import Image
    back = np.asarray(Image.open(tmp_path / "x.png"))
    assert back.shape == (4, 5, 3) and back[1, 2, 0] == 131 and back[0, 0, 0] == 128
    d = rd.diff_image(a, b, mask, gain=32)
    assert d[1, 2, 0] == pytest.approx(96 / 255) and d[0, 0, 0] == 0


def test_render_scene_within_target(tmp_path):
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    cam = sc.auto_camera(p.vertices, width=96, height=96)
    cfg = preset("default").replace(name="t", theta_max_deg=40.0, normal_frac=11, coef_frac=14)
    light = sc.scene_light(cam, p.tri_pos)
    out = rd.render_scene(cam, p.tri_pos, p.tri_nrm, cfg, light, np.zeros(3), 1.0)
    m = out["metrics"]
    ev = sc.Evaluator(p.tri_nrm, [light], cfg.spec_exp, cfg.out_bits, sc.Target())
    lat = ev(cfg, early_exit=False)
    # bilinear interpolation cannot exceed the lattice errors; the two images do differ
    assert 0 < m["diffuse"]["max_lsb"] <= lat["diffuse_lsb"] + 1e-9
    assert 0 < m["specular"]["max_lsb"] <= lat["specular_lsb"] + 1e-9
    assert m["colour"]["max_lsb"] <= lat["diffuse_lsb"] + lat["specular_lsb"] + 1e-9
    assert m["colour"]["psnr_db"] > 40 and m["colour"]["pixels"] > 0.3 * 96 * 96
    assert m["flags"] == 0
    # the background is identical, the object is lit
    assert np.array_equal(out["bit"][~out["mask"]], out["ref"][~out["mask"]])
    assert out["bit"][out["mask"]].max() > 0.5


def test_bit_true_textures_are_the_api_outputs():
    p = sc.prepare(sc.load_mesh("icosphere-1"))
    cfg = preset("default").replace(name="t", w=5, theta_max_deg=40.0)
    light = Light(L=(0, 0, 1), H=(0, 0.6, 0.8))
    d, s, res = rd.bit_true_textures(p.tri_nrm[:5], cfg, light)
    assert np.array_equal(d, res.diffuse_raw / 256.0) and np.array_equal(s, res.specular_raw / 256.0)
    dr, sr = rd.reference_textures(p.tri_nrm[:5], 5, light, cfg.spec_exp, cfg.out_bits)
    assert np.abs(d - dr).max() * 256 < 1.0 and dr.max() <= 255 / 256
