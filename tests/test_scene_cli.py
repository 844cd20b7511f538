"""``chebyshade scene``: outputs, the next-cheaper checks in the report, the Verilog step
failing cleanly, bad meshes, and (slow tier) the real generator and the shared meshes."""
import json
import os

import pytest

from chebyshade.gen.cli import main
from chebyshade.model import Config

MESH_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..",
                        "shared", "meshes")
# the plumbing tests size under the scene lights (fast); the worst-light default is the
# slow tier's (tests/test_scene.py::test_scene_choice_meets_the_target_under_unseen_lights)
FAST = ["--size", "96", "--lights", "scene", "--probe-lights", "1"]


def run_scene(tmp_path, *extra, mesh="icosphere-1"):
    out = tmp_path / "out"
    rc = main(["scene", mesh, "-o", str(out), *FAST, *extra])
    return rc, out


def test_scene_writes_everything_and_shows_the_checks(tmp_path, capsys):
    rc, out = run_scene(tmp_path, "--no-verilog")
    assert rc == 0
    for f in ("config.json", "scene_report.md", "scene_report.json", "render_bittrue.png",
              "render_float.png", "render_diff.png"):
        assert (out / f).exists(), f
    rep = json.loads((out / "scene_report.json").read_text())
    cfg = Config.load(out / "config.json")
    assert cfg.to_dict() == rep["chosen"]["config"]
    assert rep["chosen"]["metrics"]["meets_target"]
    assert rep["lights"]["criterion"]["mode"] == "scene" and rep["lights"]["probe_lights"] == 1
    assert rep["render"]["within_target"]
    assert rep["savings"]["operand_bits"]["saved"] > 0
    # every knob has its next-cheaper step shown, each failing or out of range
    knobs = [c["knob"] for c in rep["checks"] + rep["scene_checks"]]
    assert knobs == ["deg_cos", "deg_recip", "deg_dich", "normal_frac", "coef_frac", "guard",
                     "theta_max_deg", "w"]
    for c in rep["checks"]:
        assert c.get("fails") or "outside" in c["result"]
    text = capsys.readouterr().out
    assert "next-cheaper steps" in text and "fails the target" in text
    assert "`--lights scene`" in text
    md = (out / "scene_report.md").read_text()
    assert "Next-cheaper step along each knob" in md and "baseline `default`" in md
    from PIL import Image
    assert Image.open(out / "render_bittrue.png").size == (96, 96)


def test_scene_verilog_import_failure_is_reported(tmp_path, monkeypatch, capsys):
    import argparse
    import sys
    from chebyshade import gen
    import chebyshade.gen.scene  # noqa: F401
    parser = argparse.ArgumentParser()
    gen.scene.add_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "out"
    args = parser.parse_args(["scene", "icosphere-1", "-o", str(out), *FAST])
    monkeypatch.setitem(sys.modules, "chebyshade.gen.verilog", None)      # the import fails
    rc = gen.scene.run(args)
    assert rc == 1
    rep = json.loads((out / "scene_report.json").read_text())
    assert "cannot be imported" in rep["verilog"]["error"]
    assert (out / "render_bittrue.png").exists() and (out / "config.json").exists()
    assert "verilog  ERROR" in capsys.readouterr().out


def test_scene_verilog_emit_failure_is_reported(tmp_path, monkeypatch):
    from chebyshade import gen
    import chebyshade.gen.verilog  # noqa: F401

    def broken(*a, **k):
        raise RuntimeError("generator unfinished")
    monkeypatch.setattr(gen.verilog, "emit", broken)
    rc, out = run_scene(tmp_path)
    rep = json.loads((out / "scene_report.json").read_text())
    assert rc == 1 and "emit failed: RuntimeError: generator unfinished" in rep["verilog"]["error"]


def test_scene_bad_mesh_exits_2(tmp_path, capsys):
    p = tmp_path / "empty.obj"
    p.write_text("v 0 0 0\nv 1 0 0\n")
    rc = main(["scene", str(p), "-o", str(tmp_path / "o"), "--no-verilog"])
    assert rc == 2
    assert "empty: it has no triangles" in capsys.readouterr().err


def test_scene_list(capsys):
    assert main(["scene", "--list"]) == 0
    out = capsys.readouterr().out
    assert "icosphere-2" in out and "torus" in out and "capsule" in out


def test_scene_forced_knobs(tmp_path):
    rc, out = run_scene(tmp_path, "--no-verilog", "--w", "5", "--theta-max", "40")
    rep = json.loads((out / "scene_report.json").read_text())
    assert rc == 0 and rep["chosen"]["config"]["w"] == 5
    assert rep["chosen"]["config"]["theta_max_deg"] == 40.0
    assert [c["result"] for c in rep["scene_checks"]] == [
        "forced on the command line (--theta-max)", "forced on the command line (--w)"]


@pytest.mark.slow
def test_scene_real_verilog(tmp_path):
    rc, out = run_scene(tmp_path, "--w", "5", "--error-triangles", "0")
    assert rc == 0
    rep = json.loads((out / "scene_report.json").read_text())
    side = json.loads((out / "verilog" / "chebyshade_processor.json").read_text())
    assert side["config"] == rep["chosen"]["config"]
    assert (out / "verilog" / "chebyshade_processor.v").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.parametrize("name", ["teapot", "spot", "suzanne"])
def test_scene_shared_meshes(tmp_path, name):
    path = os.path.join(MESH_DIR, f"{name}.obj")
    if not os.path.exists(path):
        pytest.skip(f"{path} is absent (the shared test meshes are not on this machine)")
    extra = ["--allow-nonmanifold"] if name == "suzanne" else []
    rc = main(["scene", path, "-o", str(tmp_path / name), "--no-verilog", "--size", "256",
               "--lights", "scene", *extra])
    rep = json.loads((tmp_path / name / "scene_report.json").read_text())
    assert rc == 0 and rep["render"]["within_target"] and rep["chosen"]["metrics"]["meets_target"]
    assert all(c.get("fails") or "outside" in c["result"] for c in rep["checks"])


@pytest.mark.slow
def test_scene_all_builtins(tmp_path):
    out = tmp_path / "all"
    rc = main(["scene", "builtin", "-o", str(out), "--no-verilog", "--size", "192",
               "--lights", "scene"])
    assert rc == 0
    summ = json.loads((out / "summary.json").read_text())
    assert len(summ) == 6 and all(s["within_target"] for s in summ)
    assert (out / "summary.md").exists()
