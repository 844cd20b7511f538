"""Session-wide fixtures that share the expensive artefacts between test files.

Netlists are generated once per test run (and cached on disk by ``gen.verilog.generate``
under ``build/verilog/``, keyed by the configuration and a hash of the model, RTL and
generator sources); Verilator builds are cached under ``build/verilator/`` by a hash of the
netlist and the harness, and the harness depends only on the netlist's ports (latency,
element formats and dims travel in the vector stream), so tests that edit a sidecar reuse
the unedited netlist's build.  Verilator's own runtime objects are compiled once for all
builds (``gen.verilator.build``).

Parallel runs (``pytest -n 2``, pytest-xdist): every worker is its own process with its own
session fixtures, so the first worker to need a netlist or a Verilator build makes it while
holding a file lock (``build/.locks/``, ``fcntl.flock``) and the others wait for it and then
find it in the disk cache: nothing is made twice and no two processes write the same
directory (the caches themselves write under a temporary name and rename).  Work directories
that external testbenches write into are per test (``tmp_path``) or locked while in use
(:func:`locked_dir`).
"""
import contextlib
import json
import shutil
from pathlib import Path

import pytest

from chebyshade import model
from chebyshade.gen import verilator as gvl
from chebyshade.gen import verilog as gv

try:                                    # POSIX; elsewhere the suite runs serially unlocked
    import fcntl
except ImportError:                     # pragma: no cover
    fcntl = None

BUILD = Path(__file__).resolve().parent.parent / "build"

HAVE_VERILATOR = gvl.verilator_root() is not None or shutil.which("verilator") is not None

_NETLISTS: dict = {}
_HARNESSES: dict = {}


@contextlib.contextmanager
def build_lock(name: str):
    """Hold the exclusive file lock ``build/.locks/<name>.lock`` (shared by every process of
    a parallel run, released when the block ends or the process dies)."""
    locks = BUILD / ".locks"
    locks.mkdir(parents=True, exist_ok=True)
    with open(locks / f"{name}.lock", "a") as f:
        if fcntl is not None:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def netlist_dir(cfg, block: str) -> Path:
    """The cached netlist directory of ``block`` for ``cfg`` (generated at most once per
    run, by one process of a parallel run; its sidecar is ``<top>.json``)."""
    key = (gv.config_hash(cfg), block)
    if key not in _NETLISTS:
        with build_lock(f"verilog-{block}-{key[0]}"):
            _NETLISTS[key] = gv.generate(cfg, block, BUILD)
    return _NETLISTS[key]


def sidecar_of(d: Path, block: str) -> dict:
    return json.loads((d / f"{gv.top_name(block)}.json").read_text())


def harness(cfg, block: str) -> tuple:
    """``(netlist dir, sidecar, Verilator executable)`` of ``block`` for ``cfg``: the
    netlist of :func:`netlist_dir` built once per run into the shared Verilator cache (so a
    later ``gen.verilator.run_verilator`` or ``build`` of it finds the executable)."""
    key = (gv.config_hash(cfg), block)
    if key not in _HARNESSES:
        d = netlist_dir(cfg, block)
        sc = sidecar_of(d, block)
        with build_lock(f"verilator-{block}-{key[0]}"):
            exe, _ = gvl.build(d, sc, BUILD)
        _HARNESSES[key] = (d, sc, exe)
    return _HARNESSES[key]


@contextlib.contextmanager
def locked_dir(name: str):
    """``build/work/<name>/``, held exclusively while the block runs: a work directory that
    outlives the test (a testbench's build cache) and that two processes must not write at
    once."""
    d = BUILD / "work" / name
    with build_lock(f"work-{name}"):
        d.mkdir(parents=True, exist_ok=True)
        yield d


@pytest.fixture(scope="session")
def build_dir() -> Path:
    """The shared build directory (netlists, Verilator builds, the Verilator runtime)."""
    return BUILD


@pytest.fixture(scope="session")
def netlist():
    """``netlist(cfg, block) -> Path``: the cached netlist directory (see netlist_dir)."""
    return netlist_dir


@pytest.fixture(scope="session")
def built():
    """``built(cfg, block) -> (dir, sidecar, exe)``: the cached netlist and its Verilator
    harness (see harness)."""
    return harness


#: the one-triangle-per-clock processor of the default tier: the default preset at w = 5
#: (S = 9; a quarter of the w = 9 netlist, which takes ~2 min to generate and ~2 min to build
#: in Verilator here and is checked in the slow tier)
PROCESSOR_W5 = model.preset("default").replace(name="default_w5", w=5)

#: the processors the processor tests run on: w = 5 in the default tier, the default preset
#: (w = 9) in the slow tier
PROCESSORS = [pytest.param(PROCESSOR_W5, id="w5"),
              pytest.param(model.preset("default"), id="default", marks=pytest.mark.slow)]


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
