"""`simdata statics` end to end: the real console script, real files, the paper's Fig. 12 targets."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest


SIMDATA = shutil.which("simdata") or str(Path(sys.executable).with_name("simdata"))


def run(*args):
    return subprocess.run([SIMDATA, *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("statics")
    res = run("statics", "--out", str(out), "--quick", "--no-progress")
    assert res.returncode == 0, res.stderr
    return out, res


def test_writes_valid_json_and_plots(study):
    out, res = study
    doc = json.loads((out / "statics.json").read_text())
    assert len(doc["rest_thread_lengths_mm"]) == 24
    assert isinstance(doc["rubber_fit_order"], int) and doc["parameters"]
    keys = {"model", "natural_length_mm", "pattern", "axial_ratio", "radial_ratio", "terminated_by_contact"}
    assert doc["natural_length_sweep"] and all(keys <= set(r) for r in doc["natural_length_sweep"])
    assert {r["model"] for r in doc["pressure_sweep"]} == {"frictionless", "calibrated"}
    for name in ("fig8.png", "fig9.png", "fig11.png", "fig12.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert "calibrated pattern 1" in res.stdout


def test_paper_targets(study):
    """Fig. 12 at 0.4 MPa and a 50 mm natural length, +-0.05 (the paper's measured deformations)."""
    out, _ = study
    j = json.loads((out / "statics.json").read_text())
    for pattern, (axial, radial) in {1: (0.60, 1.25), 2: (1.25, 0.80)}.items():
        row = [r for r in j["pressure_sweep"] if r["pattern"] == pattern and r.get("model") == "calibrated"
               and abs(r["pressure_mpa"] - 0.4) < 1e-6][-1]
        assert abs(row["axial_ratio"] - axial) <= 0.05 and abs(row["radial_ratio"] - radial) <= 0.05, row
    rest = j["rest_thread_lengths_mm"]
    assert len(rest) == 24 and max(abs(x - 79.60) for x in rest) <= 0.1  # L sqrt(6) / 4


def test_bad_materials_fail_with_one_line(tmp_path):
    mat = tmp_path / "mat"
    mat.mkdir()
    (mat / "rubber_thread.csv").write_text("stretch,load_N,branch\n1.0,0,loading\n1.2,x,loading\n")
    shutil.copy(Path(__file__).parents[1] / "simdata" / "data" / "muscle.csv", mat)
    res = run("statics", "--out", str(tmp_path / "o"), "--materials", str(mat), "--no-progress")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "rubber_thread.csv:3" in lines[0] and "load_N" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing written before validation


def test_missing_materials_dir(tmp_path):
    res = run("statics", "--out", str(tmp_path / "o"), "--materials", str(tmp_path / "nope"), "--no-progress")
    assert res.returncode == 2 and "not found" in res.stderr
