"""Multiplier counts from the counting engine against the hand count of DESIGN §2/§3, and
the DSP estimate with the target's rule (:mod:`chebyshade.model.target`)."""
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


@pytest.mark.parametrize("target", ["ecp5", "nexus"])
def test_dsp_estimate_of_narrow_products_is_one_per_multiplier(target):
    """With every product at most 18 x 19 bits and at least 10 x 10 (the default preset's
    basic block), each multiplier takes exactly one 18x18 DSP on either family (the 19th
    bit is a 1-bit slice, below both families' minimum, left to LUTs): the estimate is the
    hand count of multipliers."""
    cfg = preset("default")
    got = cost_summary(cfg, "basic_block", target)
    widths = [d["widths"] for d in got["by_width"]]
    assert all(10 <= a <= 18 and b <= 19 for a, b in widths)
    assert got["target"] == target
    assert got["dsp_estimate"] == got["multipliers"] == hand_count_bb(cfg)


def test_dsp_estimate_uses_the_targets_rule():
    """The cost model counts with the target's own rule: a pretend family whose one DSP is
    64 x 64 bits (minimum 1) takes one DSP per multiplier of any processor, and ECP5 takes
    ceil(a/18) ceil(b/18) on widths that split into slices of at least 2 bits."""
    import math
    from chebyshade.model.target import TARGETS, DSPRule
    cfg = preset("default").replace(normal_frac=24, coef_frac=28)
    big = TARGETS["ecp5"].replace(name="big", dsp_rules=(DSPRule(64, 64, 1, 1, "M64"),),
                                  dsp_cells={"M64": 1})
    got = cost_summary(cfg, "basic_block", big)
    assert got["dsp_estimate"] == got["multipliers"] and got["max_width"] > 18
    e = cost_summary(cfg, "basic_block", "ecp5")
    assert all(2 <= w % 18 for d in e["by_width"] for w in d["widths"])    # 19..35-bit operands
    want = sum(d["count"] * math.ceil(d["widths"][0] / 18) * math.ceil(d["widths"][1] / 18)
               for d in e["by_width"])
    assert e["dsp_estimate"] == e["mult18_estimate"] == want
