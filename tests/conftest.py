"""Session-wide fixtures that share the expensive artefacts between test files.

Netlists are generated once per test run (and cached on disk by ``gen.verilog.generate``
under ``build/verilog/``, keyed by the configuration and a hash of the model, RTL and
generator sources); Verilator builds are cached under ``build/verilator/`` by a hash of the
netlist and the harness, and the harness depends only on the netlist's ports (latency,
element formats and dims travel in the vector stream), so tests that edit a sidecar reuse
the unedited netlist's build.  Verilator's own runtime objects are compiled once for all
builds (``gen.verilator.build``).
"""
import json
import shutil
from pathlib import Path

import pytest

from chebyshade import model
from chebyshade.gen import verilator as gvl
from chebyshade.gen import verilog as gv

BUILD = Path(__file__).resolve().parent.parent / "build"

HAVE_VERILATOR = gvl.verilator_root() is not None or shutil.which("verilator") is not None

_NETLISTS: dict = {}


def netlist_dir(cfg, block: str) -> Path:
    """The cached netlist directory of ``block`` for ``cfg`` (generated at most once per
    run; its sidecar is ``<top>.json``)."""
    key = (gv.config_hash(cfg), block)
    if key not in _NETLISTS:
        _NETLISTS[key] = gv.generate(cfg, block, BUILD)
    return _NETLISTS[key]


def sidecar_of(d: Path, block: str) -> dict:
    return json.loads((d / f"{gv.top_name(block)}.json").read_text())


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The shared build directory (netlists, Verilator builds, the Verilator runtime)."""
    return BUILD


@pytest.fixture(scope="session")
def netlist():
    """``netlist(cfg, block) -> Path``: the cached netlist directory (see netlist_dir)."""
    return netlist_dir


@pytest.fixture(scope="session")
def processor_dir() -> Path:
    """The default preset's processor netlist."""
    return netlist_dir(model.preset("default"), "processor")


@pytest.fixture(scope="session")
def bb():
    """A pipelined basic block of the default preset: (cfg, netlist dir, sidecar)."""
    cfg = model.preset("default").replace(pipeline=2)
    d = netlist_dir(cfg, "basic_block")
    return cfg, d, sidecar_of(d, "basic_block")
