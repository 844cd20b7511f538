"""Rung 1 of the ladder: the closed forms are the recurrence (exact, symbolic) and the float
reference is slerp."""
import math

import numpy as np
import pytest
import sympy as sp

from chebyshade.model import reference as ref
from chebyshade.model.triangles import random_triangles, random_unit, rotate_towards

c, n1, n2, a, d = sp.symbols("c N1 N2 A D")


def U(j):
    return sp.chebyshevu(j, c) if j >= 0 else sp.Integer(0)


# the paper's printed coefficients of (4)-(9): N_k = P_k(c) N_2 - Q_k(c) N_1
PRINTED = {
    3: (2 * c, 1),
    4: (4 * c**2 - 1, 2 * c),
    5: (8 * c**3 - 4 * c, 4 * c**2 - 1),
    6: (16 * c**4 - 12 * c**2 + 1, 8 * c**3 - 4 * c),
    7: (32 * c**5 - 32 * c**3 + 6 * c, 16 * c**4 - 12 * c**2 + 1),
    8: (64 * c**6 - 80 * c**4 + 24 * c**2 - 1, 32 * c**5 - 32 * c**3 + 6 * c),
}


@pytest.mark.parametrize("w", [3, 5, 9, 17])
def test_closed_forms_equal_recurrence(w):
    # recurrence (3), symbolically from N_1, N_2
    rows = {1: n1, 2: n2}
    for k in range(3, w + 1):
        rows[k] = sp.expand(2 * c * rows[k - 1] - rows[k - 2])
    for k in range(3, w + 1):
        closed = sp.expand(U(k - 2) * n2 - U(k - 3) * n1)
        assert sp.expand(closed - rows[k]) == 0, k


def test_printed_coefficients_are_chebyshev_u():
    for k, (p, q) in PRINTED.items():
        assert sp.expand(p - U(k - 2)) == 0
        assert sp.expand(q - U(k - 3)) == 0
    # (10): U_7(c) = 8 (16c^7 - 24c^5 + 10c^3 - c)
    assert sp.expand(U(7) - 8 * (16 * c**7 - 24 * c**5 + 10 * c**3 - c)) == 0


@pytest.mark.parametrize("w", [3, 5, 9, 17])
def test_orthogonal_form_equals_paper_form(w):
    # with N_1 = A, N_2 = A c + D: U_{k-2} N_2 - U_{k-3} A == T_{k-1} A + U_{k-2} D
    for k in range(3, w):
        paper = U(k - 2) * (a * c + d) - U(k - 3) * a
        orth = sp.chebyshevt(k - 1, c) * a + U(k - 2) * d
        assert sp.expand(paper - orth) == 0


def test_closed_forms_exact_rationals_against_slerp_identity():
    # With c = cos(phi) rational-free check: U_{k-2}(c) sin(phi) = sin((k-1) phi) at
    # exact rational points of the unit circle (Pythagorean c = 4/5, s = 3/5).
    cc, ss = sp.Rational(4, 5), sp.Rational(3, 5)
    z = cc + sp.I * ss
    for k in range(2, 17):
        sin_k = sp.im(sp.expand(z ** (k - 1)))
        assert sp.simplify(sp.chebyshevu(k - 2, cc) * ss - sin_k) == 0


@pytest.mark.parametrize("w", [3, 5, 9, 17])
@pytest.mark.parametrize("form", ["paper", "orthogonal"])
def test_float_closed_forms_match_slerp(w, form):
    rng = np.random.default_rng(w)
    A = random_unit(rng, 500)
    th = rng.uniform(math.radians(0.01), math.radians(90), 500)
    B = rotate_towards(A, random_unit(rng, 500), th)
    slerp = ref.slerp_row(A, B, w)
    assert np.max(np.abs(ref.closed_form_row(A, B, w, form) - slerp)) <= 1e-12
    assert np.max(np.abs(ref.recurrence_row(A, B, w) - slerp)) <= 1e-12


def test_slerp_row_is_equal_angle_and_unit():
    rng = np.random.default_rng(0)
    A = random_unit(rng, 200)
    B = rotate_towards(A, random_unit(rng, 200), rng.uniform(0, math.pi / 2, 200))
    row = ref.slerp_row(A, B, 9)
    assert np.allclose(np.linalg.norm(row, axis=-1), 1, atol=1e-14)
    steps = ref.angle(row[:, 1:], row[:, :-1])
    total = ref.angle(A, B)
    assert np.max(np.abs(steps - total[:, None] / 8)) < 1e-12
    # formula (1) with K = (B - A cos)/sin directly
    th = total[:, None, None]
    K = (B - A * np.cos(th[:, 0])) / np.sin(th[:, 0])
    t = np.arange(9)[None, :, None] * th / 8
    n1 = A[:, None] * np.cos(t) + K[:, None] * np.sin(t)
    assert np.max(np.abs(n1 - row)) <= 1e-12


@pytest.mark.parametrize("w", [5, 9])
def test_block_edges_are_full_equal_angle_rows(w):
    tris = random_triangles(300, 90.0, seed=5)
    A, B, C = tris[:, 0], tris[:, 1], tris[:, 2]
    lat = ref.normal_block(A, B, C, w)
    n = w - 1
    S = 2 * n + 1
    ab, ac, bc = ref.slerp_row(A, B, S), ref.slerp_row(A, C, S), ref.slerp_row(B, C, S)
    assert np.max(np.abs(lat[:, 0, :] - ab)) <= 1e-12                 # row 0: A -> B
    assert np.max(np.abs(lat[:, :, 0] - ac)) <= 1e-12                 # column 0: A -> C
    edge = np.concatenate([lat[:, :n + 1, S - 1], lat[:, n + 1:, n]], axis=1)
    assert np.max(np.abs(edge - bc)) <= 1e-12                         # B -> M_BC -> C


def test_lerp_normalise_is_unit_and_hits_vertices():
    tris = random_triangles(50, 60.0, seed=2)
    lat = ref.lerp_normalise_block(tris[:, 0], tris[:, 1], tris[:, 2], 9)
    assert np.allclose(lat[:, 0, 0], tris[:, 0]) and np.allclose(lat[:, 0, 16], tris[:, 1])
    assert np.allclose(lat[:, 16, 0], tris[:, 2])
    valid = ~np.isnan(ref.barycentric(9)[0])
    assert np.allclose(np.linalg.norm(lat[:, valid], axis=-1), 1)
