"""bench/drift_over_path.py: drift at a run's end and at earlier cuts, on trajectories with a known error."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("drift_over_path", ROOT / "bench" / "drift_over_path.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(root: Path, name: str, overshoot: float) -> None:
    """A 1 m straight crawl in 100 s whose estimate runs ``overshoot`` ahead per metre after the first 0.1 m."""
    t = np.linspace(0.0, 100.0, 1001)
    true = np.zeros((len(t), 3))
    true[:, 0] = 0.01 * t
    est = true.copy()
    est[:, 0] += overshoot * np.maximum(true[:, 0] - 0.1, 0.0)  # exact inside the start-alignment window
    (root / "runs" / name).mkdir(parents=True)
    np.savez(root / "runs" / name / "trajectory.npz", time=t, estimated=est, true=true)


def test_drift_at_the_end_and_at_a_cut(tmp_path):
    _run(tmp_path, "cave-0", 0.10)
    _run(tmp_path, "pipe-0", 0.20)
    doc = _script().main([str(tmp_path), "--at", "50,1000"])
    by = {r["run"]: r for r in doc["runs"]}
    # end: 0.1 x 0.9 m of error over 1 m; cut at 50 s: 0.1 x 0.4 m over 0.5 m
    assert by["cave-0"]["drift_pct"] == pytest.approx(9.0, abs=1e-6)
    assert by["cave-0"]["cuts"][50.0]["drift_pct"] == pytest.approx(8.0, abs=1e-6)
    assert by["cave-0"]["cuts"][50.0]["path_m"] == pytest.approx(0.5, abs=1e-9)
    assert by["pipe-0"]["drift_pct"] == pytest.approx(18.0, abs=1e-6)
    assert 1000.0 not in by["cave-0"]["cuts"]  # past the episode's end: no cut
    assert doc["end"]["median"] == pytest.approx(13.5, abs=1e-6)
    assert doc["cuts"]["50.0"]["drift_pct"]["median"] == pytest.approx(12.0, abs=1e-6)


def test_a_folder_without_runs_is_one_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no runs/\\*/trajectory.npz"):
        _script().main([str(tmp_path)])
    (tmp_path / "runs" / "x").mkdir(parents=True)
    (tmp_path / "runs" / "x" / "trajectory.npz").write_bytes(b"not a zip")
    with pytest.raises(SystemExit, match="not a trajectory file"):
        _script().main([str(tmp_path)])
