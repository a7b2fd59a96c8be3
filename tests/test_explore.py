"""``mapping explore`` end to end on a short real simulation; bad arguments and models fail clearly."""

import json

import numpy as np
import pytest

from mapping.cli import main as mapping_main


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """An untrained recogniser in the shipped format (the pipeline, not its accuracy, is under test)."""
    import recog

    d = tmp_path_factory.mktemp("model")
    net = recog.ShapeLSTM(recog.ModelConfig(hidden_size=8), seed=0)
    recog.save_model(d, net, extra={"name": "tiny-untrained"})
    return d


def test_short_exploration_writes_every_artefact(tmp_path, tiny_model):
    out = tmp_path / "run"
    rc = mapping_main(["explore", "--world", "pipe", "--seed", "2", "--length", "1.5", "--travel", "0.06",
                       "--max-time", "12", "--model", str(tiny_model), "--out", str(out), "--no-progress"])
    assert rc == 0
    for name in ("metrics.json", "report.html", "explore.mp4", "reconstruction_poisson.ply", "reconstruction_tube.ply",
                 "truth_crop.ply", "contacts.ply", "trajectory.npz"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    for key in ("accuracy_mm", "completeness_mm", "chamfer_l1_mm", "ate_mm", "drift_pct", "path_length_m", "mode"):
        assert key in m
    assert set(m["fscore"]) == {"5", "10", "20"} and m["mode"] == "estimated"
    assert {"oracle", "true_nodes", "odometry_true_shapes", "recognition", "estimated"} <= set(m["attribution"])
    assert np.isfinite(m["attribution"]["oracle"]["chamfer_l1_mm"])
    # several runs in one comparison page
    assert mapping_main(["report", str(out), str(out), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "comparison.html").stat().st_size > 100_000


def test_bad_arguments_and_missing_model_fail_clearly(tmp_path, capsys):
    assert mapping_main(["explore", "--world", "moon", "--out", str(tmp_path / "a")]) == 2
    assert "unknown world" in capsys.readouterr().err
    assert mapping_main(["explore", "--model", str(tmp_path / "nope"), "--out", str(tmp_path / "b")]) == 2
    assert "not found" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.json").write_text("{not json")
    (bad / "model.safetensors").write_bytes(b"\x00" * 10)
    assert mapping_main(["explore", "--model", str(bad), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "model" in err and len(err.strip().splitlines()) == 1
    assert mapping_main(["report", str(tmp_path / "none")]) == 2
    assert not (tmp_path / "a").exists()
