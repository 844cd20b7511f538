"""The generated FuseSoC core: FuseSoC parses and validates it (``core-info``), and its
``lint`` target runs Verilator -Wall through Edalize, clean with the waivers and failing
without them (so the target really lints)."""
import json
import shutil
from pathlib import Path

import pytest

from chebyshade import model
from chebyshade.gen import fusesoc
from chebyshade.gen import verilog as gv

BUILD = Path(__file__).resolve().parent.parent / "build"

pytestmark = pytest.mark.skipif(fusesoc.fusesoc_exe() is None,
                                reason="fusesoc is not installed (pip install fusesoc)")


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    cfg = model.preset("default").replace(pipeline=1)
    d = tmp_path_factory.mktemp("core")
    sc = gv.emit(cfg, "basic_block", d, error_triangles=0)
    return d, sc


def test_core_info_parses_the_core(core):
    d, sc = core
    p = fusesoc.core_info(d, sc)
    assert p.returncode == 0, p.stdout + p.stderr
    assert fusesoc.vlnv(sc) in p.stdout
    for target in ("default", "lint", "synth"):
        assert target in p.stdout


def test_core_info_rejects_a_broken_core(core, tmp_path):
    d, sc = core
    bad = tmp_path / "bad"
    shutil.copytree(d, bad)
    c = bad / f"{sc['top']}.core"
    c.write_text(c.read_text().replace("file_type: verilogSource", "file_typo: verilogSource"))
    p = fusesoc.core_info(bad, sc)
    assert p.returncode != 0
    assert "file_typo" in p.stdout + p.stderr


def test_fusesoc_lint_target(core, tmp_path):
    d, sc = core
    p = fusesoc.run_lint(d, sc, tmp_path / "ok")
    assert p.returncode == 0, p.stdout + p.stderr
    vc = next((tmp_path / "ok").rglob("*.vc")).read_text()
    assert f"{sc['top']}.vlt" in vc and f"{sc['top']}.v" in vc
    # without the waiver file the same target fails on the generated code's warnings
    bare = tmp_path / "bare"
    shutil.copytree(d, bare)
    c = bare / f"{sc['top']}.core"
    c.write_text(c.read_text().replace("filesets: [rtl, waivers]", "filesets: [rtl]"))
    p = fusesoc.run_lint(bare, sc, tmp_path / "bare_work")
    assert p.returncode != 0
    assert "%Warning-" in p.stdout + p.stderr


def test_core_text_names_every_file(core):
    d, sc = core
    text = (d / f"{sc['top']}.core").read_text()
    assert text.startswith("CAPI=2:")
    for ext in ("v", "vlt", "json"):
        assert f"{sc['top']}.{ext}" in text
    assert json.loads((d / f"{sc['top']}.json").read_text())["top"] == sc["top"]
