"""The RTL-versus-model check bites, and ``chebyshade sim`` reports what it finds.

A deliberately corrupted model (one coefficient LSB flipped, the flag threshold moved by one)
must make the comparison fail in both directions (corrupt model vs good RTL, corrupt RTL vs
good model), and a wrong latency claim must show up as an ``o_valid`` mismatch.
"""
import dataclasses
import json

import pytest

from chebyshade.gen.cli import main
from chebyshade.model import preset
from chebyshade.rtl import sim as rsim
from chebyshade.rtl.blocks import BasicBlock, Processor
from chebyshade.rtl.sim import compare, expected, simulate, stimulus
from test_rtl_blocks import rows_with_dot


def _model_only(dut):
    """A component used only for its software model (never simulated)."""
    dut._MustUse__silence = True
    return dut


def _flip_coef(cfg, func, k=0):
    """A copy of ``cfg`` whose polynomial ``func`` has coefficient ``k``'s LSB flipped."""
    bad = cfg.replace(name=f"{cfg.name}_corrupt")
    p = bad.derived.polys[func]
    raw = list(p.coef_raw)
    raw[k] ^= 1
    bad.derived.polys[func] = dataclasses.replace(p, coef_raw=tuple(raw))
    return bad


@pytest.mark.parametrize("preset_name,func,k", [("default", "recip", 0), ("paper", "cos_phi", 0),
                                                ("default", "cos_phi", 1), ("paper", "recip", 2)])
def test_corrupted_coefficient_is_caught(preset_name, func, k):
    """(var ``s``'s cos_phi has no constant term: its coefficient 0 is not used, so k = 1.)"""
    cfg = preset(preset_name)
    bad = _flip_coef(cfg, func, k)
    good_rtl, bad_rtl = BasicBlock(cfg=cfg), BasicBlock(cfg=bad)   # both simulated below
    ins = stimulus(good_rtl, 300, seed=21)
    run = simulate(good_rtl, ins)
    assert compare(run, expected(good_rtl, ins)) is None
    mm = compare(run, expected(bad_rtl, ins))             # corrupted model
    assert mm is not None and mm.port == "o_normals" and abs(mm.rtl - mm.model) >= 1
    mm2 = compare(simulate(bad_rtl, ins), expected(good_rtl, ins))   # corrupted RTL
    assert mm2 is not None and mm2.port == "o_normals"


def test_corrupted_flag_threshold_is_caught():
    cfg = preset("default")
    bad = cfg.replace(name="bad_threshold")
    bad.derived.x_min_raw += 1                   # x = x_min_raw (in range) now flags
    dut = BasicBlock(cfg=cfg)
    a, b = rows_with_dot(cfg, cfg.derived.x_min_raw)
    ins = {"i_a": a, "i_b": b}
    run = simulate(dut, ins)
    assert compare(run, expected(dut, ins)) is None and run.outputs["o_flag"][0] == 0
    mm = compare(run, _model_only(BasicBlock(cfg=bad)).model(ins))
    assert mm is not None and mm.port == "o_flag" and (mm.rtl, mm.model) == (0, 1)


def test_corrupted_processor_is_caught():
    cfg = preset("default").replace(w=5, pipeline=3)
    dut = Processor(cfg=cfg)
    ins = stimulus(dut, 20, seed=22)
    run = simulate(dut, ins)
    assert compare(run, expected(dut, ins)) is None
    bad = _model_only(Processor(cfg=_flip_coef(cfg, "dich")))
    mm = compare(run, expected(bad, ins))
    assert mm is not None and mm.port == "o_normals"


@pytest.mark.parametrize("pipeline", [0, 3])
def test_wrong_latency_is_caught(pipeline):
    """o_valid is checked in every cycle: claiming one cycle more (or less) fails."""
    cfg = preset("default").replace(w=5, pipeline=pipeline)
    dut = BasicBlock(cfg=cfg)
    ins = stimulus(dut, 30, seed=23)
    want = expected(dut, ins)
    assert compare(simulate(dut, ins), want) is None
    for delta in (1, -1) if pipeline else (1,):
        dut2 = BasicBlock(cfg=cfg)
        dut2._latency += delta
        mm = compare(simulate(dut2, ins), want)
        assert mm is not None and mm.port == "o_valid"


def test_cli_sim_block_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["sim", "--preset", "paper", "--block", "basic_block", "-n", "40", "--seed", "3",
               "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "PASS: 40 rows" in text and "rows/s" in text
    rec = json.loads(out.read_text())
    assert rec["pass"] and rec["items"] == 40 and rec["latency"] == 0
    assert rec["config"]["name"] == "paper" and rec["items_per_second"] > 0


def test_cli_sim_processor_vcd(tmp_path, capsys):
    cfg = preset("default").replace(name="small", w=5, pipeline=3)
    path = tmp_path / "c.json"
    path.write_text(cfg.to_json())
    vcd = tmp_path / "p.vcd"
    rc = main(["sim", "--config", str(path), "-n", "3", "--vcd", str(vcd)])
    assert rc == 0
    text = capsys.readouterr().out
    lat = _model_only(Processor(cfg=cfg)).latency
    assert "PASS: 3 triangles" in text and f"latency {lat} cycles" in text
    dump = vcd.read_text()
    assert "$var" in dump and " o_valid " in dump and "$enddefinitions" in dump


def test_cli_sim_reports_first_mismatch(tmp_path, capsys, monkeypatch):
    real = rsim.expected

    def corrupt(dut, ins):
        want = real(dut, ins)
        want["o_diffuse"][1, 2, 3] += 1               # item 1, lattice j=2, i=3
        return want
    monkeypatch.setattr(rsim, "expected", corrupt)
    cfg = preset("default").replace(name="small", w=5)
    path = tmp_path / "c.json"
    path.write_text(cfg.to_json())
    out = tmp_path / "r.json"
    rc = main(["sim", "--config", str(path), "-n", "3", "--json", str(out)])
    assert rc == 1
    text = capsys.readouterr().out
    assert "FAIL: item 1, o_diffuse at j=2, i=3" in text and "1 element(s) differ" in text
    rec = json.loads(out.read_text())
    m = rec["first_mismatch"]
    assert not rec["pass"] and (m["item"], m["port"], m["j"], m["i"]) == (1, "o_diffuse", 2, 3)
    assert m["model"] == m["rtl"] + 1


def test_cli_sim_errors(capsys):
    assert main(["sim", "--preset", "nope", "-n", "1"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:            # refused by the argument parser
        main(["sim", "-n", "0"])
    assert e.value.code == 2 and "must be a positive integer, not 0" in capsys.readouterr().err
    assert main(["sim", "--block", "bogus", "-n", "1"]) == 2
    assert "unknown block 'bogus'" in capsys.readouterr().err
    assert main(["sim", "--block", "nk", "--k", "9", "-n", "1"]) == 2
    assert "k must be an integer in [3, 8]" in capsys.readouterr().err
