"""Sweep internals on a tiny grid: columns, cache reuse, invalid grids, Dask on loopback.
(The figures themselves are not asserted here.)"""
import csv
import json

import pytest

from chebyshade.gen.cli import main
from chebyshade.model import preset
from chebyshade.model.sweep import SweepError, expand, run

TINY = ["--set", "normal_frac=10,12", "--set", "form=orthogonal,recurrence", "-n", "20",
        "--workers", "1"]


def test_tiny_sweep_writes_every_column_and_reuses_the_cache(tmp_path, capsys):
    out = tmp_path / "sw"
    assert main(["sweep", "-o", str(out)] + TINY) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    # 2 widths x 2 forms + the baseline at 2 widths x 3 rsqrt degrees x 3 Newton counts
    assert len(rows) == 4 + 18
    need = {"cfg_normal_frac", "cfg_form", "cfg_var", "cfg_arch", "cfg_deg_cos", "cfg_deg_recip",
            "cfg_rounding", "cfg_theta_max_deg", "max_angle_deg", "rms_angle_deg", "max_len_err",
            "max_ulp", "diffuse_max_lsb", "specular_max_lsb", "own_max_angle_deg",
            "bound_max_angle_deg", "unit_multipliers", "proc_multipliers", "proc_mult_bits",
            "unit_mult18_estimate"}
    assert need <= set(rows[0])
    assert all(r["cached"] == "False" for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["configurations"] == 22 and len(summary["targets"]) == 3
    for png in ("pareto.png", "error_vs_width.png"):
        assert (out / png).stat().st_size > 10_000
    assert "# chebyshade sweep" in (out / "report.md").read_text()
    # again, extended by one width: the old rows come from the cache
    assert main(["sweep", "-o", str(out), "--set", "normal_frac=10,12,14",
                 "--set", "form=orthogonal,recurrence", "-n", "20", "--workers", "1"]) == 0
    rows2 = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows2) == 6 + 27
    assert sum(r["cached"] == "True" for r in rows2) == 22
    assert "33 configurations (22 from cache)" in capsys.readouterr().out


def test_invalid_grids_give_clear_errors(tmp_path, capsys):
    base = preset("default")
    with pytest.raises(SweepError, match="unknown configuration field 'bits'"):
        expand({"bits": [1]}, base)
    with pytest.raises(SweepError, match="non-empty list"):
        expand({"w": []}, base)
    with pytest.raises(SweepError, match="no valid configuration.*normal_frac"):
        expand({"normal_frac": [2, 3]}, base)
    assert main(["sweep", "-o", str(tmp_path), "--set", "normal_frac=99"]) == 2
    assert "no valid configuration" in capsys.readouterr().err
    cfgs, skipped = expand({"normal_frac": [12, 99]}, base)
    assert len(cfgs) == 1 and "normal_frac" in skipped[0][1]


def test_baseline_knobs_collapse():
    base = preset("default")
    cfgs, _ = expand({"arch": ["lerp"], "form": ["paper", "orthogonal"], "var": ["c", "s"]}, base)
    assert len(cfgs) == 1                       # form/var do not apply to the baseline


def test_dask_cluster_on_loopback(tmp_path):
    distributed = pytest.importorskip("distributed")
    cfgs, _ = expand({"normal_frac": [10, 12]}, preset("default"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  protocol="tcp", scheduler_port=0,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        rows = run(cfgs, tmp_path / "c", n_triangles=10, scheduler=cluster.scheduler_address,
                   progress=False)
    local = run(cfgs, tmp_path / "c2", n_triangles=10, workers=1, progress=False)
    keep = lambda r: {k: v for k, v in r.items() if k not in ("eval_seconds", "cached")}  # noqa: E731
    assert [keep(r) for r in rows] == [keep(r) for r in local]


def _fake_synth(calls):
    """A stand-in for ``gen.synth.synth_block`` (yosys takes minutes): row units from
    F = 12 up 'need' more DSPs than the device has; sub-units place with known Fmax."""
    unit_fmax = {"cos_phi": 80.0, "recip": 60.0, "cheb": 90.0, "n2": 70.0, "nk": 65.0,
                 "normalise": 55.0}

    def fake(cfg, block, build_dir="build", target="ecp5", device=None, **kw):
        calls.append((block, cfg.normal_frac, cfg.arch, cfg.pipeline, target, device))
        big = block in ("basic_block", "lerp_row") and cfg.normal_frac >= 12
        r = {"block": block, "latency": 3 * cfg.pipeline, "target": target, "device": device,
             "area": {"lut4_equiv": 100 * cfg.normal_frac, "dsp": 200 if big else 10, "ff": 7,
                      "ebr": 0}}
        if big:
            r.update(fmax_mhz=None, fmax_unavailable="the DSP mapping needs 200 DSPs > 156")
        else:
            r["fmax_mhz"] = unit_fmax.get(block, 50.0)
        return r
    return fake


def test_sub_units_come_from_the_block_descriptors():
    """The row units' sub-units are the registry's (each descriptor's ``SUB_UNITS``): unit
    blocks of the same architecture; a row unit that does not fit is bounded by the slowest
    of them (a stand-in synthesis, no error runs)."""
    from chebyshade.gen.synth import sub_units
    from chebyshade.model.sweep import row_unit, synth_columns
    from chebyshade.rtl.blocks import BLOCKS
    subs = sub_units()
    cfgs = [preset("default").replace(normal_frac=12), preset("default").replace(arch="lerp")]
    assert set(subs) == {row_unit(c) for c in cfgs} == {"basic_block", "lerp_row"}
    for name, units in subs.items():
        assert units and all(BLOCKS[u].UNIT and BLOCKS[u].ARCHS == BLOCKS[name].ARCHS
                             for u in units), (name, units)
    calls = []
    row = synth_columns(cfgs[0], _fake_synth(calls), subs)
    assert [c[0] for c in calls] == ["basic_block", "cos_phi", "recip", "cheb", "n2", "nk"]
    assert (row["synth_slowest_unit"], row["synth_fmax_units_mhz"]) == ("recip", 60.0)


@pytest.mark.slow          # a 22-row sweep (its error runs) with a stand-in synthesis: ~40 s
def test_synth_phase_selects_caches_and_bounds_fmax(tmp_path, monkeypatch, capsys):
    """--synth: only the selected rows are synthesised, at --synth-pipeline; results are
    cached; a row unit that cannot be placed gets its slowest sub-unit's Fmax as a bound."""
    calls = []
    monkeypatch.setattr("chebyshade.gen.synth.synth_block", _fake_synth(calls))
    out = tmp_path / "sw"
    args = ["sweep", "-o", str(out)] + TINY + ["--synth", "--synth-select", "all"]
    assert main(args) == 0
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 22
    units = [c for c in calls if c[0] in ("basic_block", "lerp_row")]
    assert len(units) == 22 and {c[3:] for c in calls} == {(3, "ecp5", "LFE5U-85F")}
    for r in rows:
        F, lerp = int(r["cfg_normal_frac"]), r["cfg_arch"] == "lerp"
        assert r["synth_unit"] == ("lerp_row" if lerp else "basic_block")
        assert int(r["synth_pipeline"]) == 3 and int(r["synth_lut4"]) == 100 * F
        assert int(r["synth_dsp"]) == (200 if F >= 12 else 10) and int(r["synth_ff"]) == 7
        assert (r["synth_target"], r["synth_device"]) == ("ecp5", "LFE5U-85F")
        if F == 10:
            assert float(r["synth_fmax_mhz"]) == 50.0
            assert float(r["synth_normals_per_second"]) == 50e6 * 9
            assert r["synth_fmax_units_mhz"] == ""
        else:
            assert r["synth_fmax_mhz"] == "" and r["synth_normals_per_second"] == ""
            assert "200 DSPs > 156" in r["synth_fmax_note"]
            assert (r["synth_slowest_unit"], float(r["synth_fmax_units_mhz"])) == \
                (("normalise", 55.0) if lerp else ("recip", 60.0))
    report = (out / "report.md").read_text()
    assert "<= 60.0 (does not fit: slowest sub-unit alone)" in report
    assert (out / "synth.png").stat().st_size > 10_000 and "![synth](synth.png)" in report
    # a re-run synthesises nothing: every synthesis row comes from the cache
    n = len(calls)
    assert main(args) == 0
    assert len(calls) == n
    rows2 = list(csv.DictReader(open(out / "sweep.csv")))
    assert all(r["synth_cached"] == "True" for r in rows2)
    assert [r["synth_lut4"] for r in rows2] == [r["synth_lut4"] for r in rows]
    # another pipeline level is another synthesis
    assert main(args + ["--synth-pipeline", "1"]) == 0
    assert len(calls) > n and {c[3] for c in calls[n:]} == {1}
    # another target or device is another synthesis; a device of another family is refused
    # before any work
    n = len(calls)
    assert main(args + ["--target", "nexus", "--device", "LIFCL-17"]) == 0
    assert len(calls) > n and {c[4:] for c in calls[n:]} == {("nexus", "LIFCL-17")}
    rows3 = list(csv.DictReader(open(out / "sweep.csv")))
    assert {(r["synth_target"], r["synth_device"]) for r in rows3} == {("nexus", "LIFCL-17")}
    assert "Lattice Nexus (CrossLink-NX): yosys `synth_nexus`" in (out / "report.md").read_text()
    n = len(calls)
    assert main(args + ["--target", "nexus", "--device", "LFE5U-85F"]) == 2 and len(calls) == n


def test_synth_pipeline_offers_the_valid_levels(capsys):
    """--synth-pipeline accepts exactly the levels a configuration accepts."""
    from chebyshade.gen.sweep import add_parser
    from chebyshade.model import ConfigError, preset
    import argparse
    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers())
    levels = [a for a in p._subparsers._group_actions[0].choices["sweep"]._actions
              if "--synth-pipeline" in a.option_strings][0].choices
    ok = []
    for lv in range(-1, 8):
        try:
            preset("default").replace(pipeline=lv)
            ok.append(lv)
        except ConfigError:
            pass
    assert list(levels) == ok and 3 in ok
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--synth-pipeline", str(max(ok) + 1)])
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err


def test_synth_selection(tmp_path):
    from chebyshade.model.sweep import cheapest, choose_default, select_for_synth
    cfgs, _ = expand([{"normal_frac": [10, 12, 16], "form": ["paper", "recurrence"],
                       "deg_cos": [2, 3]},
                      {"arch": ["lerp"], "normal_frac": [10, 12], "newton": [0, 1]}], preset("default"))
    rows = run(cfgs, tmp_path / "c", n_triangles=10, workers=1, progress=False)
    every = select_for_synth(rows, "all")
    targets = select_for_synth(rows, "targets")
    front = select_for_synth(rows, "pareto")
    assert every == list(range(len(rows)))
    assert set(targets) <= set(front) <= set(every) and targets
    best = cheapest(rows, 0.05, 1.0)
    assert {rows.index(r) for r in best.values()} <= set(targets)
    # the default-preset rule, restated here: the smallest area among the w = 9, 90 deg,
    # F = 16 Chebyshev rows within every bound (and within angle and diffuse alone)
    dc = choose_default(rows)
    pool = [r for r in rows if r["cfg_arch"] == "cheb" and r["cfg_normal_frac"] == 16]
    ok = [r for r in pool if r["max_angle_deg"] <= 0.05 and r["diffuse_max_lsb"] <= 1.0]
    ok_all = [r for r in ok if r["specular_max_lsb"] <= 2.0]
    assert ok_all, "the tiny grid should hold a 16-bit row within every bound"
    assert dc["chosen"]["proc_mult_bits"] == min(r["proc_mult_bits"] for r in ok_all)
    assert dc["without_specular"]["proc_mult_bits"] == min(r["proc_mult_bits"] for r in ok)
    assert rows.index(dc["chosen"]) in targets and rows.index(dc["without_specular"]) in targets
    with pytest.raises(SweepError, match="synth selection 'best'"):
        select_for_synth(rows, "best")


def test_knob_effects_pairs_rows_that_differ_in_one_knob():
    from chebyshade.model.sweep import knob_effects

    def row(F, C, deg, err, area):
        return {"cfg_name": "x", "cfg_arch": "cheb", "cfg_normal_frac": F, "cfg_coef_frac": C,
                "cfg_deg_cos": deg, "own_max_angle_deg": err, "own_diffuse_max_lsb": 1.0,
                "proc_mult_bits": area}
    # C follows F (C = F + 4): the two move together; deg is independent
    rows = [row(10, 14, 2, 0.5, 100), row(10, 14, 3, 0.125, 110),     # binary fractions:
            row(12, 16, 2, 0.25, 150), row(12, 16, 3, 0.03125, 160)]  # exact ratios
    eff = {(e["knob"], e["value"]): e for e in knob_effects(rows)}
    assert set(eff) == {("normal_frac", 12), ("deg_cos", 3)}       # coef_frac rides along
    f = eff[("normal_frac", 12)]
    assert f["tied"] == ["coef_frac"] and f["pairs"] == 2 and f["reference"] == 10
    assert f["own_max_angle_deg"] == {"median": 0.375, "min": 0.25, "max": 0.5}
    d = eff[("deg_cos", 3)]
    assert d["pairs"] == 2 and d["tied"] == []
    assert d["proc_mult_bits"]["min"] == 160 / 150 and d["proc_mult_bits"]["max"] == 110 / 100


def test_targets_are_compared_within_one_w_and_theta_max(tmp_path):
    from chebyshade.gen.sweep import summarise
    cfgs, _ = expand({"normal_frac": [12], "form": ["recurrence"], "theta_max_deg": [45.0, 90.0]},
                     preset("default"))
    rows = run(cfgs, tmp_path / "c", n_triangles=10, workers=1, progress=False)
    s = summarise(rows)
    assert sorted({(t["w"], t["theta_max_deg"]) for t in s["targets"]}) == [(9, 45.0), (9, 90.0)]
    loose = [t for t in s["targets"] if t["max_angle_deg"] == 0.2]
    assert len(loose) == 2 and all(t["cheapest"] for t in loose)   # each scope has its own answer
    for t in s["targets"]:
        for r in t["cheapest"].values():
            assert r["config"]["theta_max_deg"] == t["theta_max_deg"]
