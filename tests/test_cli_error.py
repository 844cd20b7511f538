"""``chebyshade error``: human summary and the JSON keys other tools read."""
import json
import subprocess
import sys

import pytest

from chebyshade.gen.cli import main


def test_error_json_has_the_documented_keys(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["error", "--preset", "paper", "-n", "200", "--worst-light-triangles", "12",
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["config"]["name"] == "paper" and r["triangles"] > 200
    for k in ("max_angle_deg", "rms_angle_deg", "max_len_err", "max_ulp"):
        assert r["normals"][k] >= 0
    assert r["diffuse"]["max_lsb"] >= 0 and r["specular"]["max_lsb"] >= 0
    for f in ("cos_phi", "recip", "dich"):
        assert r["poly"][f]["max_abs_err"] > 0 and r["poly"][f]["max_rel_err"] > 0
    assert r["poly"]["recip"]["printed_max_rel_err"] == pytest.approx(0.04, rel=1e-3)
    assert r["poly"]["cos_phi"]["printed_max_rel_err"] == pytest.approx(2.19e-4, rel=1e-2)
    assert r["normals"]["max_angle_deg"] <= r["bound"]["normals"]["max_angle_deg"]
    # the worst light (issue 12): the documented keys, a triangle of the set, a valid point
    assert r["worst_light"]["triangles"] >= 9 and r["worst_light"]["ms_per_triangle"] > 0
    for key in ("diffuse", "specular"):
        wl = r[key]["worst_light"]
        assert r[key]["worst_light_max_lsb"] > 0
        assert set(wl["triangle"]) == {"index", "A", "B", "C"} and len(wl["point"]) == 2
        assert set(wl["light"]) == {"L", "H", "V", "I_l", "k_a", "k_d", "k_s"}
        assert 0 <= wl["triangle"]["index"] < r["triangles"]
    text = capsys.readouterr().out
    assert "normal angle" in text and "printed coefficients" in text
    assert "worst light      diffuse" in text and "worst specular triangle" in text


def test_error_with_config_file_and_bad_inputs(tmp_path, capsys):
    from chebyshade.model import preset
    cfg = tmp_path / "c.json"
    cfg.write_text(preset("default").replace(name="mine", w=5).to_json())
    assert main(["error", "--config", str(cfg), "-n", "50", "--no-bound", "--worst-light-triangles", "0"]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"w": 9, "normal_frac": 99}))
    assert main(["error", "--config", str(bad)]) == 2
    assert "normal_frac must be an integer in [6, 28], not 99" in capsys.readouterr().err
    assert main(["error", "--preset", "nope"]) == 2


def test_python_dash_m_gen_entry_point():
    r = subprocess.run([sys.executable, "-m", "chebyshade", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "error" in r.stdout


# --- no tracebacks, no lost results (issue 13, item 5) ----------------------------------------
def _no_compute(monkeypatch):
    """Make the computation an error: a bad option must be reported before it starts."""
    def boom(*a, **k):
        raise AssertionError("computed before the options were checked")
    monkeypatch.setattr("chebyshade.model.errors.measure", boom)
    monkeypatch.setattr("chebyshade.model.sweep.run", boom)
    monkeypatch.setattr("chebyshade.gen.verilog.emit", boom)
    monkeypatch.setattr("chebyshade.gen.synth.synth_block", boom)
    monkeypatch.setattr("chebyshade.gen.sim.simulate_block", boom)
    monkeypatch.setattr("chebyshade.gen.scene.load_mesh", boom)


@pytest.fixture
def blocked(tmp_path):
    """A regular file (so nothing can be created under it, even by root) and a directory."""
    f = tmp_path / "a_file"
    f.write_text("x")
    d = tmp_path / "a_dir"
    d.mkdir()
    return f, d


@pytest.mark.parametrize("cmd,opt,kind", [
    (["error"], "--json", "under-file"), (["error"], "--json", "dir"),
    (["sim", "--block", "cos_phi"], "--json", "under-file"),
    (["sim", "--block", "cos_phi"], "--vcd", "dir"),
    (["sweep"], "-o", "file"), (["sweep", "-o", "{ok}"], "--synth --build-dir", "under-file"),
    (["verilog"], "-o", "file"), (["verilog"], "-o", "under-file"),
    (["synth"], "--json", "dir"), (["synth"], "--build-dir", "file"),
    (["scene", "icosphere-1"], "-o", "under-file")])
def test_an_unwritable_output_fails_at_once_naming_it(tmp_path, blocked, monkeypatch, capsys,
                                                      cmd, opt, kind):
    _no_compute(monkeypatch)
    f, d = blocked
    path = {"under-file": f / "sub" / "out.json", "dir": d, "file": f}[kind]
    cmd = [c.replace("{ok}", str(tmp_path / "ok")) for c in cmd]
    assert main(cmd + opt.split() + [str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and opt.split()[-1].lstrip("-") in err and "Traceback" not in err
    assert ("is not a directory" in err) if kind in ("under-file", "file") else "is a directory" in err
    assert not (tmp_path / "ok").exists()


def test_json_dash_writes_json_alone_to_stdout(capsys):
    assert main(["error", "--preset", "paper", "-n", "20", "--no-bound", "--json", "-", "--worst-light-triangles", "0"]) == 0
    cap = capsys.readouterr()
    r = json.loads(cap.out)                               # nothing else on stdout
    assert r["config"]["name"] == "paper" and r["triangles"] > 20
    assert "normal angle" in cap.err and "max" in cap.err
    assert not __import__("os").path.exists("-")


def test_json_dash_of_sim_and_no_file_named_dash(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "--block", "cos_phi", "-n", "3", "--json", "-"]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out)
    assert rec["pass"] is True and rec["items"] == 3 and "PASS" in cap.err
    assert list(tmp_path.iterdir()) == []


def test_a_bad_config_file_is_named(tmp_path, capsys):
    d = tmp_path / "cfgdir"
    d.mkdir()
    latin = tmp_path / "latin.json"
    latin.write_bytes('{"name": "caf\xe9"}'.encode("latin-1"))
    floatw = tmp_path / "floatw.json"
    floatw.write_text('{"w": 9.0}')
    cases = [(d, "is a directory"), (latin, "not UTF-8 text (byte 0xe9 at offset 13)"),
             (floatw, "configuration field 'w' must be an integer, not 9.0"),
             (tmp_path / "missing.json", "cannot be read (No such file or directory)")]
    for path, needle in cases:
        assert main(["error", "--config", str(path), "-n", "1"]) == 2
        err = capsys.readouterr().err
        assert f"--config {path}: " in err and needle in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv,needle", [
    (["error", "--seed", "-1"], "argument --seed: must be a non-negative integer, not -1"),
    (["error", "-n", "-5"], "argument -n/--triangles: must be a non-negative integer, not -5"),
    (["sim", "-n", "0"], "argument -n/--triangles: must be a positive integer, not 0"),
    (["sweep", "--workers", "0"], "argument --workers: must be a positive integer, not 0"),
    (["sweep", "-n", "ten"], "argument -n/--triangles: must be a non-negative integer, not 'ten'"),
    (["synth", "--threads", "-2"], "argument --threads: must be a positive integer"),
    (["synth", "--timeout", "0"], "argument --timeout: must be a positive number"),
    (["verilog", "-o", "x", "--error-triangles", "-1"], "must be a non-negative integer"),
    (["scene", "--size", "0"], "argument --size: must be a positive integer")])
def test_bad_counts_are_usage_errors(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_sweep_set_with_a_bad_number_exits_2(tmp_path, capsys):
    assert main(["sweep", "-o", str(tmp_path / "s"), "--set", "normal_frac=abc"]) == 2
    assert "--set normal_frac: 'abc' is not a number" in capsys.readouterr().err


def test_outputs_replaced_together_or_not_at_all(tmp_path):
    from chebyshade.gen.args import replace_files
    a, b = tmp_path / "top.v", tmp_path / "top.json"
    replace_files({a: "old v", b: "old json"})
    with pytest.raises(TypeError):
        replace_files({a: "new v", b: None})             # the second write fails
    assert (a.read_text(), b.read_text()) == ("old v", "old json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["top.json", "top.v"]
    replace_files({a: "new v", b: "new json"})
    assert (a.read_text(), b.read_text()) == ("new v", "new json")


def test_interrupt_exits_130_in_one_line(monkeypatch, capsys):
    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr("chebyshade.model.errors.measure", interrupted)
    assert main(["error", "-n", "1"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "chebyshade error: interrupted" and "Traceback" not in "".join(err)


def test_vacuous_configuration_is_warned_about_on_the_command_line(tmp_path, capsys):
    """A configuration whose derived bound is vacuous runs, with one warning line naming it;
    a bounded one gets no warning."""
    from chebyshade.model import preset
    vac = tmp_path / "vacuous.json"
    vac.write_text(preset("default").replace(name="tiny", normal_frac=6, coef_frac=8,
                                             guard=0).to_json())
    assert main(["error", "--config", str(vac), "-n", "20", "--no-bound", "--worst-light-triangles", "0"]) == 0
    err = capsys.readouterr().err
    assert err.count("warning: configuration 'tiny': the derived error bound is vacuous") == 1
    assert main(["error", "--preset", "default", "-n", "20", "--no-bound", "--worst-light-triangles", "0"]) == 0
    assert "vacuous" not in capsys.readouterr().err


def test_error_worst_light_is_reproducible_and_reports_progress(tmp_path, capsys):
    """The worst light of ``chebyshade error --json`` (issue 12), re-run through the API on
    its triangle, gives the reported error at its point; progress goes to stderr."""
    import numpy as np
    from chebyshade import model
    from chebyshade.model import reference as ref
    out = tmp_path / "e.json"
    assert main(["error", "--preset", "default", "-n", "16", "--no-bound",
                 "--worst-light-triangles", "10", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "worst light 10/10 triangles" in err or "worst light" in err
    r = json.loads(out.read_text())
    cfg = model.preset("default")
    for key in ("diffuse", "specular"):
        wl = r[key]["worst_light"]
        t = np.asarray([[wl["triangle"]["A"], wl["triangle"]["B"], wl["triangle"]["C"]]])
        lt = model.Light(**{k: (tuple(v) if isinstance(v, list) else v)
                            for k, v in wl["light"].items() if k != "V"})
        res = model.shade_triangles(t, cfg, lt)
        d, s = ref.shade_light(ref.normal_block(t[:, 0], t[:, 1], t[:, 2], cfg.w), lt,
                               cfg.spec_exp, cfg.out_bits)
        i, j = wl["point"]
        raw = (res.diffuse_raw if key == "diffuse" else res.specular_raw)[0, j, i]
        exact = (d if key == "diffuse" else s)[0, j, i] * 2 ** cfg.out_bits
        assert abs(raw - exact) == pytest.approx(r[key]["worst_light_max_lsb"], abs=1e-9)
