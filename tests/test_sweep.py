"""Sweep internals on a tiny grid: columns, cache reuse, invalid grids, Dask on loopback.
(The figures themselves are not asserted here.)"""
import csv
import json

import pytest

from gen.cli import main
from model import preset
from model.sweep import SweepError, expand, run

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
