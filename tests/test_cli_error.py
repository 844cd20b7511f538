"""``chebyshade error``: human summary and the JSON keys other tools read."""
import json
import subprocess
import sys

import pytest

from chebyshade.gen.cli import main


def test_error_json_has_the_documented_keys(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["error", "--preset", "paper", "-n", "200", "--json", str(out)]) == 0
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
    text = capsys.readouterr().out
    assert "normal angle" in text and "printed coefficients" in text


def test_error_with_config_file_and_bad_inputs(tmp_path, capsys):
    from chebyshade.model import preset
    cfg = tmp_path / "c.json"
    cfg.write_text(preset("default").replace(name="mine", w=5).to_json())
    assert main(["error", "--config", str(cfg), "-n", "50", "--no-bound"]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"w": 9, "normal_frac": 99}))
    assert main(["error", "--config", str(bad)]) == 2
    assert "normal_frac must be an integer in [6, 28], not 99" in capsys.readouterr().err
    assert main(["error", "--preset", "nope"]) == 2


def test_python_dash_m_gen_entry_point():
    r = subprocess.run([sys.executable, "-m", "chebyshade", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "error" in r.stdout
