"""The streaming processor's sidecar alone lets an external testbench drive it (DESIGN §6).

``tests/stream_tb.py`` is written as a user would write it (standard library only): from the
sidecar's ``protocol`` it packs the triangles and the expected beats, drives the Verilog core
under Verilator with random input bubbles and random ``ready``, checks every beat, II, the
latency and the beat clock offsets.  The expected values come from the model
(:func:`model.api.run_raw`) as nested lists over axes named here from DESIGN §3 (not taken from
the sidecar), so a sidecar that misstates an offset, a width, II or the latency fails.
"""
import ast
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chebyshade import model
from chebyshade.gen import tools
from chebyshade.model.api import quantise_inputs, run_raw
from chebyshade.model.lattice import lattice_map
from chebyshade.model.triangles import extreme_triangles, random_lights, random_triangles

from conftest import locked_dir, netlist_dir

HERE = Path(__file__).resolve().parent
TB = HERE / "stream_tb.py"
TOP = "chebyshade_stream_processor"


def _verilator():
    root = tools.verilator_root()
    if root is not None:
        return str(root / "bin" / "verilator")
    return shutil.which("verilator")


pytestmark = pytest.mark.skipif(_verilator() is None, reason="verilator not installed")


def _vectors(cfg, n, seed, path):
    """``n`` triangles (the named extremes first, then random ones) and the model's texture,
    as nested lists over named axes."""
    ex = np.concatenate(list(extreme_triangles(cfg.theta_max_deg).values()))
    tris = np.concatenate([ex, random_triangles(max(0, n - len(ex)), cfg.theta_max_deg, seed=seed)])[:n]
    q = quantise_inputs(tris, cfg, random_lights(tris, seed=seed))
    res = run_raw(q, cfg)
    ins = {k: {"axes": ["tri", "xyz"] if np.ndim(v) == 2 else ["tri"], "data": np.asarray(v).tolist()}
           for k, v in q.items()}
    beats = {"normals": {"axes": ["tri", "j", "i", "xyz"], "data": res.normals.tolist()},
             "diffuse": {"axes": ["tri", "j", "i"], "data": res.diffuse.tolist()},
             "specular": {"axes": ["tri", "j", "i"], "data": res.specular.tolist()},
             "valid": {"axes": ["j", "i"], "data": lattice_map(cfg.w)[3].astype(int).tolist()},
             "flag": {"axes": ["tri"], "data": res.flag.astype(int).tolist()}}
    path.write_text(json.dumps({"triangles": n, "inputs": ins, "beats": beats}))
    return path


def _run(vdir, vectors, work, sidecar=None, seed=1, p_valid=0.7, p_ready=0.6, opt="-O0"):
    """The sidecar-only stream testbench; ``opt``: the C++ optimisation of the verilated
    model (``-O0`` for the short runs: it compiles faster; ``None`` for 10,000 triangles)."""
    cmd = [sys.executable, str(TB), "--sidecar", str(sidecar or vdir / f"{TOP}.json"),
           "--verilog", str(vdir / f"{TOP}.v"), "--waivers", str(vdir / f"{TOP}.vlt"),
           "--vectors", str(vectors), "--work", str(work), "--verilator", _verilator(),
           "--seed", str(seed), "--p-valid", str(p_valid), "--p-ready", str(p_ready),
           *([f"--opt={opt}"] if opt else [])]
    return subprocess.run(cmd, capture_output=True, text=True, env=tools.tool_env(), timeout=7200)


def test_testbench_imports_only_the_standard_library():
    tree = ast.parse(TB.read_text())
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mods.add(node.module.split(".")[0])
    assert mods <= set(sys.stdlib_module_names), mods - set(sys.stdlib_module_names)


_SMALL = model.preset("default").replace(name="d3", w=3, row_units=2, pipeline=1)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The w = 3 core (the session's netlist), 300 triangles' vectors, and the name of the
    testbench's work directory: one Verilator build for the module, kept under build/work/
    (the testbench caches its build there by a hash of its sources) and locked while a test
    runs in it (parallel runs)."""
    d = netlist_dir(_SMALL, "stream_processor")
    vec = _vectors(_SMALL, 300, 11, tmp_path_factory.mktemp("vec") / "v.json")
    return d, vec, f"stream_tb-{d.name}"


def test_external_stream_testbench(small):
    d, vec, work = small
    with locked_dir(work) as w:
        p = _run(d, vec, w)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("PASS 300 triangles"), p.stdout


def _edited(d, tmp_path, edit):
    sc = json.loads((d / f"{TOP}.json").read_text())
    edit(sc["protocol"])
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(sc))
    return path


@pytest.mark.parametrize("what", ["ii", "latency", "beat_offset",
                                  pytest.param("offset", marks=pytest.mark.slow)])
def test_external_stream_testbench_catches_a_wrong_sidecar(small, tmp_path, what):
    """II, latency and beat offsets are run-time arguments of the same build; a wrong field
    offset changes the testbench (a second build: slow tier)."""
    d, vec, work = small

    def edit(proto):
        if what == "offset":          # swap the diffuse and specular fields
            f = {x["name"]: x for x in proto["output"]["fields"]}
            f["diffuse"]["offset"], f["specular"]["offset"] = \
                f["specular"]["offset"], f["diffuse"]["offset"]
        elif what == "ii":
            proto["initiation_interval"] -= 1
        elif what == "beat_offset":
            proto["beat_offsets"][-1] += 1
        else:
            proto["latency"] += 1
    if what == "offset":
        p = _run(d, vec, tmp_path / "w", _edited(d, tmp_path, edit))
    else:
        with locked_dir(work) as w:
            p = _run(d, vec, w, _edited(d, tmp_path, edit))
    assert p.returncode == 1, p.stdout
    needle = {"offset": "field=diffuse", "ii": "FAIL II", "latency": "FAIL latency",
              "beat_offset": "FAIL beat"}[what]
    assert needle in p.stdout, p.stdout


#: w = 9 cores: R in {1, 2, 4, 31} at the default preset and R = 2 at the paper preset (each
#: ~11 min on the shared machine: Verilog, a Verilator build and 10,000 triangles); default
#: R = 2 in the slow tier (CI), the others in the soak tier (`make test-soak`)
W9 = [("default", R) for R in (1, 2, 4, 31)] + [("paper", 2)]


@pytest.mark.slow
@pytest.mark.parametrize("name,R", [(n, r) if (n, r) == ("default", 2) else
                                    pytest.param(n, r, marks=pytest.mark.soak) for n, r in W9],
                         ids=[f"{n}-R{r}" for n, r in W9])
def test_external_stream_testbench_w9(tmp_path, R, name):
    cfg = model.preset(name).replace(row_units=R, pipeline=1)
    d = netlist_dir(cfg, "stream_processor")
    vec = _vectors(cfg, 10_000, 21 + R, tmp_path / "v.json")
    p = _run(d, vec, tmp_path / "w", seed=R, opt=None)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("PASS 10000 triangles"), p.stdout


@pytest.mark.slow
def test_external_stream_testbench_fpga_preset(tmp_path):
    """The main job's processor (preset ``fpga``: R = 1, instantiated MULT18X18D with the
    free-running pipeline, cheap shading), exactly as ``make`` emits it, driven by the sidecar-only
    testbench with the sidecar's cell model: 10,000 triangles with random input bubbles and
    output backpressure, every beat bit-exact with the fast model."""
    cfg = model.preset("fpga")
    d = netlist_dir(cfg, "stream_processor")
    from chebyshade.model.cost import cost_summary, shade_cost
    sc = json.loads((d / f"{TOP}.json").read_text())
    u = sc["protocol"]["units"]
    # the model's DSP count: units x their multipliers, + the 3 per-triangle I_l k products
    want = (u["basic_block_units"] * cost_summary(cfg, "basic_block")["dsp_estimate"] +
            u["dichotomy_units"] * cost_summary(cfg, "dichotomy")["dsp_estimate"] +
            u["shade_units"] * shade_cost(cfg)["mult18_estimate"] + 3)
    assert sc["cells"]["count"] == want == 121
    assert sc["cells"]["smallest_device_by_dsp"] == "LFE5U-85F"
    vec = _vectors(cfg, 10_000, 47, tmp_path / "v.json")
    p = _run(d, vec, tmp_path / "w", seed=7, p_valid=0.8, p_ready=0.7, opt=None)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("PASS 10000 triangles"), p.stdout
