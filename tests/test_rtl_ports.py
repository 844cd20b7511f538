"""The block descriptor: every registered block declares each data port once (format, axes,
role, doc, stimulus source), and everything downstream reads those declarations."""
import numpy as np
from amaranth.hdl import Shape
import pytest

from chebyshade.model import preset
from chebyshade.rtl.blocks import BLOCKS, CONTROL
from chebyshade.rtl.sim import stimulus

CONFIGS = {"default": preset("default"), "paper": preset("paper"),
           "orthogonal": preset("default").replace(form="orthogonal", var="c", w=5),
           "lerp": preset("default").replace(arch="lerp"),
           "fpga": preset("fpga").replace(w=5)}
BIG = ("processor", "normal_block", "lerp_block", "matrix_block")


def _cases():
    for cname, cfg in CONFIGS.items():
        for name, cls in BLOCKS.items():
            if cls.STREAM or not cls.applies(cfg) or (name in BIG and cname != "default"):
                continue
            if name == "cheb" and cfg.form == "recurrence":
                continue                     # the recurrence uses no Chebyshev coefficients
            yield pytest.param(cfg, name, id=f"{cname}-{name}")


@pytest.mark.parametrize("cfg,name", list(_cases()))
def test_every_port_is_declared_and_stimulus_fits_it(cfg, name):
    dut = BLOCKS[name].default(cfg)
    sig = set(dut.signature.members)
    assert sig == set(dut.ports) | set(CONTROL)
    for p in dut.ports.values():
        assert p.role and p.doc, p
        assert p.format == "bit" or cfg.derived.formats[p.format] == p.fmt
        assert p.width == Shape.cast(dut.signature.members[p.name].shape).width
    ins = stimulus(dut, 5, seed=3)
    assert set(ins) == set(dut.inputs)
    for n, v in ins.items():
        p = dut.ports[n]
        assert v.shape == (5,) + p.shape
        assert p.fmt.min_raw <= v.min() and v.max() <= p.fmt.max_raw
        assert np.any(v != 0), f"{name}.{n}: stimulus is all zeros"
    assert dut.ITEM in ("triangle", "row", "edge", "block", "point", "item")


def test_processor_roles_are_the_published_ones():
    dut = BLOCKS["processor"].default(preset("default"))
    roles = [p.role for p in dut.ports.values()]
    assert len(set(roles)) == len(roles)
    assert set(roles) == {"normal_a", "normal_b", "normal_c", "light_l", "light_h", "i_l", "k_a",
                          "k_d", "k_s", "normals", "diffuse", "specular", "flag"}
    S = dut.cfg.S
    assert dut.ports["o_normals"].axes == (("j", S), ("i", S), ("xyz", 3))
    assert dut.ports["o_diffuse"].axes == (("j", S), ("i", S))


def test_stimulus_trace_sources_are_the_models_signals():
    """A unit's stimulus is the signal the model computes for the same edge: the recip
    unit's input is the cos_phi unit's output on the same seed."""
    cfg = preset("default")
    cp, rc = BLOCKS["cos_phi"].default(cfg), BLOCKS["recip"].default(cfg)
    s_out = cp.model(stimulus(cp, 50, seed=9))[f"o_{cfg.var}"]
    assert np.array_equal(stimulus(rc, 50, seed=9)[f"i_{cfg.var}"], s_out)
