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
    assert {"oracle", "true_nodes", "odometry_true_shapes", "odometry_true_shapes_smoother_imu",
            "odometry_estimated_shapes_smoother_imu", "recognition", "estimated"} <= set(m["attribution"])
    assert "odometry_true_shapes_smoother_imu_gyro" not in m["attribution"]  # --ablation light (default)
    assert m["odometry"] == "smoother"
    assert np.isfinite(m["attribution"]["oracle"]["chamfer_l1_mm"])
    page = (out / "report.html").read_text()  # the run's ablation, detectors and anchoring plot
    assert "Error attribution" in page and "odometry_estimated_shapes_smoother_imu_map" in page
    assert "Contact detection against the true contact" in page and 'id="run0-anchoring"' in page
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
    capsys.readouterr()
    # settings that would fail only later are refused before an earlier run's folder is touched
    prev = tmp_path / "prev"
    prev.mkdir()
    (prev / "config.json").write_text('{"world": "cave"}')
    for flag, value, what in (("--sensor", "foo", "sensor"), ("--rate", "7", "rate"), ("--period", "0", "period"),
                              ("--delay", "9", "delay")):
        assert mapping_main(["explore", flag, value, "--out", str(prev)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and what in err, err
    assert (prev / "config.json").read_text() == '{"world": "cave"}'


def _deterministic(m):
    return {k: v for k, v in m.items() if k != "timings_s"}


def test_explore_equals_run_on_its_saved_episode(tmp_path, tiny_model):
    out = tmp_path / "explore"
    args = ["--model", str(tiny_model), "--no-progress"]
    assert mapping_main(["explore", "--world", "cave", "--seed", "3", "--length", "1.5", "--travel", "0.05",
                         "--max-time", "5", "--out", str(out), "--no-video", *args]) == 0
    assert (out / "episode" / "info.json").is_file()
    again = tmp_path / "again"
    assert mapping_main(["run", "--data", str(out / "episode"), "--out", str(again), *args]) == 0
    a = json.loads((out / "metrics.json").read_text())
    b = json.loads((again / "metrics.json").read_text())
    assert _deterministic(a) == _deterministic(b)
    assert "mapping_s_per_m" in a["timings_s"] and "mapping_s_per_m" not in a  # wall clock kept apart
    for name in ("trajectory.npz", "contacts.ply", "reconstruction_poisson.ply"):
        assert (out / name).read_bytes() == (again / name).read_bytes(), name
    # each sensor set runs its own shipped detector: both are scored, and rows with the IMU do not depend on --sensors
    touch = tmp_path / "touch"
    assert mapping_main(["run", "--data", str(out / "episode"), "--out", str(touch), "--sensors", "touch", *args]) == 0
    c = json.loads((touch / "metrics.json").read_text())
    assert {"learned", "learned_touch"} <= set(c["attribution"]["contact_detection"]) and c["sensors"] == "touch"
    for k in ("odometry_estimated_shapes_smoother_imu", "odometry_true_shapes_smoother_imu_map"):
        assert c["attribution"][k] == a["attribution"][k], k
    # touch only reads no IMU: scrambling the recorded IMU leaves its headline exactly as it was
    import shutil

    import h5py

    from simdata.dataset import load_info, write_info
    from simdata.io import sha256

    scrambled = tmp_path / "scrambled"
    shutil.copytree(out / "episode", scrambled)
    info = load_info(scrambled)
    rng = np.random.default_rng(0)
    for e in info["episodes"]:
        with h5py.File(scrambled / e["file"], "a") as h5:
            for name in ("imu/gyro", "imu/accel"):
                h5[name][...] = rng.normal(0.0, 5.0, h5[name].shape).astype(h5[name].dtype)
        e["sha256"] = sha256(scrambled / e["file"])
    write_info(scrambled, info)
    blind = tmp_path / "blind"
    assert mapping_main(["run", "--data", str(scrambled), "--out", str(blind), "--sensors", "touch", *args]) == 0
    d = json.loads((blind / "metrics.json").read_text())
    for k in ("drift_pct", "chamfer_l1_mm", "fscore"):
        assert d[k] == c[k], k
    assert d["attribution"]["odometry_estimated_shapes_smoother_imu"] != c["attribution"]["odometry_estimated_shapes_smoother_imu"]


def test_run_and_report_fail_in_one_line_on_corrupt_files(tmp_path, tiny_model, capsys):
    out = tmp_path / "explore"
    assert mapping_main(["explore", "--world", "pipe", "--seed", "1", "--length", "1.5", "--travel", "0.05",
                         "--max-time", "3", "--out", str(out), "--no-video", "--model", str(tiny_model),
                         "--no-progress"]) == 0
    capsys.readouterr()
    ep = next((out / "episode" / "episodes").glob("*.h5"))
    data = ep.read_bytes()
    # a format-2 episode (its IMU was MuJoCo's accelerometer, not read): one line, not a KeyError
    import shutil

    import h5py

    from simdata.dataset import write_info
    from simdata.io import sha256

    old = tmp_path / "v2"
    shutil.copytree(out / "episode", old)
    with h5py.File(old / "episodes" / ep.name, "r+") as h5:
        h5.attrs["format_version"] = "2"
    info = json.loads((old / "info.json").read_text())
    info["episodes"][0]["sha256"] = sha256(old / "episodes" / ep.name)
    write_info(old, {**info, "format_version": 2})
    assert mapping_main(["run", "--data", str(old), "--out", str(tmp_path / "r2"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no imu/accel" in err and "format-2" in err
    ep.write_bytes(data[: len(data) // 2])  # truncated
    assert mapping_main(["run", "--data", str(out / "episode"), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and ep.name in err
    (out / "metrics.json").write_text("{not json")
    assert mapping_main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "metrics.json" in err


def test_tiny_benchmark_aggregates_and_resumes(tmp_path, tiny_model, capsys):
    args = ["benchmark", "--worlds", "pipe", "--seeds", "0-1", "--length", "1.5", "--travel", "0.05",
            "--max-time", "3", "--model", str(tiny_model), "--out", str(tmp_path / "b"), "--no-progress"]
    assert mapping_main(args) == 0
    doc = json.loads((tmp_path / "b" / "benchmark.json").read_text())
    f = doc["overall"]["fscore/10"]
    assert f["n"] == 2 and set(f) == {"mean", "sd", "median", "median_ci95", "worst", "n"}
    assert f["median_ci95"][0] <= f["median"] <= f["median_ci95"][1]
    assert doc["worlds"]["pipe"]["drift_pct"]["worst"] >= doc["worlds"]["pipe"]["drift_pct"]["median"]
    assert any(k.startswith("attribution/") for k in doc["overall"])
    assert doc["seed_roles"] == {"0": "validation", "1": "validation"}  # seeds 0-9 have served as a gate
    for row in ("smoother", "smoother_imu", "smoother_imu_gyro", "smoother_imu_motion", "smoother_motion",
                "smoother_imu_map", "smoother_imu_map_tilt"):
        for shapes in ("true", "estimated"):  # the benchmark scores the full ablation
            assert f"attribution/odometry_{shapes}_shapes_{row}/drift_pct" in doc["overall"]
    first = (tmp_path / "b" / "benchmark.json").read_bytes()
    # "killed" after one run: its metrics and the aggregate are gone; the other run is skipped
    (tmp_path / "b" / "runs" / "pipe-1" / "metrics.json").unlink()
    (tmp_path / "b" / "benchmark.json").unlink()
    kept = (tmp_path / "b" / "runs" / "pipe-0" / "metrics.json").stat().st_mtime_ns
    assert mapping_main(args) == 0
    assert (tmp_path / "b" / "runs" / "pipe-0" / "metrics.json").stat().st_mtime_ns == kept
    assert (tmp_path / "b" / "benchmark.json").read_bytes() == first
    assert (tmp_path / "b" / "report.html").stat().st_size > 1000
    # resuming with other settings would aggregate the old runs under them: refused, nothing rewritten
    config = (tmp_path / "b" / "config.json").read_bytes()
    other = [a if a != "3" else "4" for a in args]  # --max-time 4
    assert mapping_main(other) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "other settings" in err and "max_time" in err
    assert (tmp_path / "b" / "config.json").read_bytes() == config
    assert (tmp_path / "b" / "benchmark.json").read_bytes() == first
    # a finished run whose own settings differ is refused too
    run_cfg = tmp_path / "b" / "runs" / "pipe-0" / "config.json"
    run_cfg.write_text(run_cfg.read_text().replace('"max_time": 3.0', '"max_time": 9.0'))
    assert mapping_main(args) == 2
    assert "pipe-0 holds a run with other settings" in capsys.readouterr().err


def test_median_interval_is_seeded_and_covers_the_median():
    from mapping.benchmark import median_interval, summarise

    rng = np.random.default_rng(3)
    drift = rng.lognormal(2.0, 0.6, size=19)  # nineteen runs, as the held-out benchmark has
    lo, hi = median_interval(drift)
    assert lo < np.median(drift) < hi and median_interval(drift) == [lo, hi]  # same runs, same interval
    assert hi - lo > 0.1 * np.median(drift)  # nineteen runs do not pin a median down
    wide = median_interval(drift[:5])
    assert wide[1] - wide[0] > hi - lo  # fewer runs, wider interval
    assert median_interval([4.0]) == [4.0, 4.0] and summarise([4.0], False)["median_ci95"] == [4.0, 4.0]


def test_paired_difference_resolves_a_shift_and_not_noise():
    from mapping.benchmark import paired_difference

    rng = np.random.default_rng(4)
    before = rng.lognormal(2.0, 0.6, size=19)
    d = paired_difference(before, before - 0.5)  # every run 0.5 lower
    assert d["lower"] == 19 and d["higher"] == 0
    assert np.allclose([d["mean_change"], *d["mean_change_ci95"]], -0.5)
    assert abs(d["median_change"] + 0.5) < 1e-12
    noisy = paired_difference(before, before + rng.normal(0.0, 2.0, size=19))  # no shift, only noise
    assert noisy["mean_change_ci95"][0] < 0 < noisy["mean_change_ci95"][1]
    assert paired_difference(before, before + rng.normal(0, 2, 19)) != noisy  # other data, other result
    after = before + 1.0
    assert paired_difference(before, after) == paired_difference(before, after)  # seeded: same runs, same result
    with pytest.raises(ValueError, match="equal, non-empty"):
        paired_difference(before, before[:5])


def test_benchmark_skips_a_world_without_a_safe_start(tmp_path, tiny_model, monkeypatch, capsys):
    """A world that admits no safe start is listed as skipped; the other runs are still aggregated."""
    from mapping import explore as X
    from simdata.sim import PlacementError

    real = X.explore

    def explore(config, out, **kw):
        if config.seed == 1:  # as simdata.sim raises it when every candidate start touches a wall
            raise PlacementError(f"no safe start in world {config.world!r} seed 1: 21 candidate(s) tried")
        return real(config, out, **kw)

    monkeypatch.setattr(X, "explore", explore)
    args = ["benchmark", "--worlds", "pipe", "--seeds", "0-1", "--length", "1.5", "--travel", "0.05",
            "--max-time", "2", "--ablation", "light", "--model", str(tiny_model), "--out", str(tmp_path / "b"),
            "--no-progress"]
    assert mapping_main(args) == 0
    doc = json.loads((tmp_path / "b" / "benchmark.json").read_text())
    assert doc["overall"]["drift_pct"]["n"] == 1 and [r["seed"] for r in doc["runs"]] == [0]
    assert doc["skipped"] == [{"world": "pipe", "seed": 1,
                               "reason": "no safe start in world 'pipe' seed 1: 21 candidate(s) tried"}]
    assert "no safe start" in (tmp_path / "b" / "report.html").read_text()
    # no run can start: one line, exit 2
    capsys.readouterr()
    assert mapping_main([*args[:4], "1", *args[5:-3], "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no run could start" in err and "seed 1" in err


def test_explore_without_a_safe_start_fails_in_one_line(tmp_path, tiny_model, monkeypatch, capsys):
    from mapping import explore as X
    from simdata.sim import PlacementError

    def explore(config, out, **kw):
        raise PlacementError(f"no safe start in world {config.world!r} seed {config.seed}: 21 candidate(s) tried")

    monkeypatch.setattr(X, "explore", explore)
    assert mapping_main(["explore", "--world", "cave", "--seed", "8", "--model", str(tiny_model), "--out",
                         str(tmp_path / "e"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "mapping explore: error: no safe start in world 'cave' seed 8: 21 candidate(s) tried"


def test_seed_roles_keep_the_test_worlds_apart():
    from mapping.benchmark import seed_role

    assert [seed_role(s) for s in (0, 9, 10, 19, 20, 137)] == ["validation", "validation", "test", "test", "fresh",
                                                               "fresh"]


def test_ablation_rows_can_be_chosen_by_name():
    from mapping.explore import ODOMETRY_VARIANTS, ExploreError, ablation_variants

    assert list(ablation_variants("light")) == ["", "_smoother_imu", "_smoother_imu_map"]
    assert ablation_variants("full") == ODOMETRY_VARIANTS
    assert list(ablation_variants("valves, smoother_motion,_smoother")) == ["", "_smoother_motion", "_smoother"]
    with pytest.raises(ExploreError, match="ablation must be light, full or a comma-separated list"):
        ablation_variants("_smoother,moonwalk")
