"""Multiplier counts from the counting engine against the hand count of DESIGN §2/§3."""
import pytest

from chebyshade.model import preset
from chebyshade.model.cost import cost_summary


def hand_count_bb(cfg):
    w = cfg.w
    n = 3 + cfg.deg_cos + cfg.deg_recip          # A.B, Horner steps
    n += 3 + 3 + 3                               # K = B - A x, D = K r, A c (or A s)
    if cfg.form == "orthogonal":
        n += max(0, w - 4) + max(0, w - 3)       # U_2..U_{w-3}, T_2..T_{w-2}
        n += 6 * (w - 3)                         # T A + U D per N_k
    elif cfg.form == "paper":
        n += max(0, w - 4)                       # U_2..U_{w-3}
        n += 3 * (w - 3) + 3 * max(0, w - 4)     # U N_2 (all k), U N_1 (k >= 4)
    else:
        n += 3 * (w - 3)                         # 2c N_{k-1}
    return n


@pytest.mark.parametrize("w", [3, 5, 9, 17])
@pytest.mark.parametrize("form", ["paper", "orthogonal", "recurrence"])
def test_basic_block_multipliers(w, form):
    cfg = preset("default").replace(w=w, form=form)
    assert cost_summary(cfg, "basic_block")["multipliers"] == hand_count_bb(cfg)


def test_processor_multipliers():
    cfg = preset("default")
    w = cfg.w
    n_bb = 5 + (w + w + (w - 1))                 # columns + rows of the three MBs
    dich = 3 * (3 + cfg.deg_dich + 3)
    valid = 81 + 72 + 72
    n = cfg.spec_exp
    pw = (n.bit_length() - 1) + bin(n).count("1") - 1
    shade = valid * (3 + 3 + pw + 1 + 1) + 3      # N.L, N.H, powers, (I_l k_d) d, (I_l k_s) p; I_l k_a/k_d/k_s
    got = cost_summary(cfg, "processor")
    assert got["multipliers"] == n_bb * hand_count_bb(cfg) + dich + shade
    assert got["max_width"] <= 62
