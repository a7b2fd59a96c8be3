"""Training and evaluation (package ``training``): config, windows, loop, exact resume, DDP, eval, CLIs.

Everything runs on tiny MuJoCo datasets (4 episodes of 1 s at 25 Hz) with tiny models (hidden 16),
one torch thread, a few optimiser steps.
"""

import json
import logging
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from recog import MLPBaseline, ModelError, ShapeLSTM, load_model
from simdata.generate import GenerateConfig, generate_dataset
from training import checkpoint as ckpt
from training import data as tdata
from training.config import ConfigError, TrainConfig
from training.evaluate import evaluate
from training.cli import eval_main
from training.train import lr_at, read_metrics, train
from training.cli import train_main

ROOT = pathlib.Path(__file__).resolve().parents[1]
# seed 28: episodes land in train (pipe, channel), val (cave) and test (pipe); from the entrance
# (random_start off) so that 30 steps on 1 s episodes can show learning
TINY = dict(episodes=4, worlds=("cave", "pipe", "channel"), seed=28, duration=1.0, eval_duration=0.0, rate=25.0,
            random_start=False)
# seed 5: all three episodes in train (exercises the validation fallback)
TINY_NOVAL = dict(episodes=3, worlds=("cave", "pipe", "channel"), seed=5, duration=1.0, eval_duration=0.0, rate=25.0,
                  random_start=False)
SMALL = dict(window=10, stride=5, burn_in=2, batch_size=4, lr=1e-2, min_lr=1e-3, warmup_steps=3, eval_interval=5,
             patience=0, threads=1, model={"hidden_size": 16})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    info = generate_dataset(root, GenerateConfig(**TINY), workers=1)
    assert sorted({e["split"] for e in info["episodes"]}) == ["test", "train", "val"]
    return root


@pytest.fixture(scope="module")
def tiny_noval(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_noval")
    info = generate_dataset(root, GenerateConfig(**TINY_NOVAL), workers=1)
    assert {e["split"] for e in info["episodes"]} == {"train"}
    return root


def cfg(data, **kw) -> TrainConfig:
    return TrainConfig.from_dict({**SMALL, "data": str(data), **kw})


@pytest.fixture(scope="module")
def lstm_run(tiny, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "lstm"
    summary = train(cfg(tiny, max_steps=30), run, progress=False)
    return run, summary


@pytest.fixture(scope="module")
def mlp_run(tiny, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "mlp"
    train(cfg(tiny, kind="mlp", max_steps=15, burn_in=0, model={"hidden_size": 16, "num_layers": 1}), run,
          progress=False)
    return run


# ------------------------------------------------------------------------------------------ config
def test_config_files_round_trip(tmp_path):
    c = TrainConfig(data="x", lr=1e-3, model={"hidden_size": 32, "neighbour_valves": True})
    assert c.model.hidden_size == 32 and c.model.neighbour_valves
    (tmp_path / "c.json").write_text(json.dumps(c.to_dict()))
    assert TrainConfig.from_file(tmp_path / "c.json") == c
    (tmp_path / "c.yaml").write_text("lr: 0.001\ndata: x\nmodel:\n  hidden_size: 32\n  neighbour_valves: true\n")
    assert TrainConfig.from_file(tmp_path / "c.yaml") == c
    (tmp_path / "c.toml").write_text('lr = 0.001\ndata = "x"\n[model]\nhidden_size = 32\nneighbour_valves = true\n')
    assert TrainConfig.from_file(tmp_path / "c.toml") == c
    # overrides merge into the nested model block
    d = TrainConfig.from_file(tmp_path / "c.yaml", lr=None, model={"hidden_size": 8})
    assert d.model.hidden_size == 8 and d.model.neighbour_valves and d.lr == 1e-3
    c.save(tmp_path / "saved.json")
    assert TrainConfig.from_file(tmp_path / "saved.json") == c
    assert c.differences(c.replace(lr=2e-3, device="cpu")) == ["lr"]


def test_shipped_configs_load():
    for name in ("recog_default.yaml", "mlp_default.yaml", "wmlp.yaml", "tcn.yaml"):
        c = TrainConfig.from_file(ROOT / "configs" / name)
        assert c.kind in ("lstm", "mlp", "tcn")


@pytest.mark.parametrize("text, field", [
    ("lr: -1", "lr"), ("batch_size: 0", "batch_size"), ("kind: gru", "kind"), ("window: 10\nburn_in: 10", "burn_in"),
    ("betas: [0.9]", "betas"), ("device: tpu", "device"), ("model:\n  hidden_size: 0", "hidden_size"),
    ("model:\n  hiden_size: 8", "hiden_size"), ("learning_rate: 0.1", "learning_rate"), ("stride: 2.5", "stride"),
    ("random_starts: 3", "random_starts"), ("reading_noise: 0.3", "reading_noise"), ("lr: [", "cannot parse"),
    ("select: val_loss", "select"), ("kind: tcn", "levels"), ("model:\n  levels: 3", "levels"),
])
def test_bad_config_is_one_line_naming_the_field(tmp_path, text, field):
    p = tmp_path / "bad.yaml"
    p.write_text(text + "\n")
    with pytest.raises(ConfigError) as exc:
        TrainConfig.from_file(p)
    msg = str(exc.value)
    assert field in msg and "\n" not in msg and str(p) in msg


def test_bad_config_fails_before_heavy_work(tiny, tmp_path, monkeypatch, capsys):
    import training.train as tt

    def boom(*a, **k):
        raise AssertionError("data was loaded before the config was checked")

    monkeypatch.setattr(tt, "train_val_many", boom)
    (tmp_path / "bad.yaml").write_text("lr: -1\n")
    run = tmp_path / "run"
    assert train_main(["--data", str(tiny), "--out", str(run), "--config", str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("recog-train: error:") and "TrainConfig.lr" in err and len(err.splitlines()) == 1
    assert not run.exists()
    # a missing dataset is caught before any work as well
    assert train_main(["--data", str(tmp_path / "nope"), "--out", str(run)]) == 2
    assert "info.json" in capsys.readouterr().err and not run.exists()
    # resuming a run that does not exist
    assert train_main(["--data", str(tiny), "--out", str(run), "--resume"]) == 2
    assert "no run to resume" in capsys.readouterr().err
    # a batch the data cannot fill is refused without leaving a run that blocks the corrected retry
    monkeypatch.undo()
    assert train_main(["--data", str(tiny), "--out", str(run), "--batch-size", "100000", "--window", "10", "--burn-in", "2",
                       "--max-steps", "2", "--no-progress"]) == 2
    assert "TrainConfig.batch_size" in capsys.readouterr().err
    assert not (run / "config.json").exists()


# ---------------------------------------------------------------------------------- data, windows
def test_windows_and_random_starts():
    w = tdata.Windows([25, 9, 40], window=10, stride=5)
    assert len(w) == 4 + 0 + 7
    assert np.array_equal(w.base[:4], [0, 5, 10, 15]) and w.base[4] == 34
    for epoch in range(3):
        s = w.starts(epoch, seed=1, random_starts=True)
        assert np.all(s >= w.base) and np.all(s <= w.last) and np.all(s - w.base < 5)
        ep = w.episode
        ends = np.array([25, 34, 74])
        assert np.all(s + 10 <= ends[ep])
    assert np.array_equal(w.starts(2, 1, True), w.starts(2, 1, True))
    assert not np.array_equal(w.starts(1, 1, True), w.starts(2, 1, True))
    assert np.array_equal(w.starts(1, 1, False), w.base)


def test_sampler_shards_are_the_single_process_batch_and_resume():
    one = tdata.WindowSampler(23, 6, seed=3)
    two = [tdata.WindowSampler(23, 6, seed=3, rank=r, world_size=2) for r in range(2)]
    seen = []
    for _ in range(9):  # crosses epochs (3 batches per epoch)
        e, b = one.next()
        parts = [s.next() for s in two]
        assert all(p[0] == e for p in parts)
        assert sorted(np.concatenate([p[1] for p in parts])) == sorted(b)
        seen.append(b)
    assert len(set(np.concatenate(seen[:3]))) == 18  # an epoch draws distinct windows
    state = one.state_dict()
    again = tdata.WindowSampler(23, 6, seed=3)
    again.load_state_dict(json.loads(json.dumps(state)))
    assert np.array_equal(again.next()[1], one.next()[1])
    with pytest.raises(ValueError, match="batch_size"):
        tdata.WindowSampler(5, 6, seed=0)
    with pytest.raises(ValueError, match="multiple"):
        tdata.WindowSampler(23, 5, seed=0, world_size=2)


def test_load_split_and_normaliser_from_train_only(tiny):
    train_set, val_set = tdata.train_val(tiny)
    assert train_set.n_episodes == 2 and val_set.n_episodes == 1 and train_set.readings.dtype == np.float32
    assert train_set.readings.shape == (50, 5, 24) and train_set.shapes.shape == (50, 5, 12, 3)
    norm = tdata.fit_normalizer(train_set)
    np.testing.assert_allclose(norm.shape_mean, train_set.shapes.reshape(-1, 12, 3).mean(0), rtol=1e-5, atol=1e-7)
    r, v, s = tdata.gather(train_set, np.array([0, 3]), 10)
    assert r.shape == (2, 10, 5, 24) and v.shape == (2, 10, 5, 2) and s.shape == (2, 10, 5, 12, 3)
    np.testing.assert_array_equal(r[1].numpy(), train_set.readings[3:13])


def test_sensor_resampler_is_a_seeded_function_of_the_epoch(tiny):
    from simdata.sensors import SENSOR_LEVELS

    train_set, _ = tdata.train_val(tiny, with_lengths=True)
    rs = tdata.SensorResampler(train_set, "default", 25.0, seed=3, every=2)
    try:
        a0, a1, a2 = rs.readings(0).copy(), rs.readings(1).copy(), rs.readings(2).copy()
        assert np.array_equal(a0, a1) and not np.array_equal(a0, a2)  # one draw per 2 epochs
        assert a0.shape == train_set.readings.shape and a0.dtype == np.float32
        # the same draw again from a fresh resampler (as after --resume)
        rs2 = tdata.SensorResampler(train_set, "default", 25.0, seed=3, every=2)
        assert np.array_equal(rs2.readings(2), a2)
        rs2.close()
        # statistically like the recorded readings: within the sensing range, close to the true lengths
        assert a0.min() >= 0.05 - 1e-7 and np.abs(a0 - np.maximum(train_set.lengths, 0.05)).mean() < 2e-3
    finally:
        rs.close()
    clean = tdata.SensorResampler(train_set, "clean", 25.0, seed=0)
    want = SENSOR_LEVELS["clean"].apply(train_set.lengths, 25.0, None)
    np.testing.assert_allclose(clean.readings(0), want, atol=1e-7)
    clean.close()


def test_drift_start_offsets_the_resampled_drift(tiny):
    """drift_start_s: each episode starts with a seeded drift offset (per thread, constant over the
    episode); 0 leaves the draw unchanged; the option needs resample_sensor."""
    train_set, _ = tdata.train_val(tiny, with_lengths=True)
    plain = tdata.SensorResampler(train_set, "default", 25.0, seed=3)
    late = tdata.SensorResampler(train_set, "default", 25.0, seed=3, drift_start_s=600.0)
    try:
        d = late.readings(0) - plain.readings(0)
        taut = (train_set.lengths > 0.052) & (train_set.lengths < 0.125)
        assert 1e-4 < np.abs(d[taut]).mean() < 3e-3  # ~0.5 mm/min x sqrt(t0 / 60 s)
        e0 = slice(int(train_set.starts[0]), int(train_set.starts[1]))
        ok = taut[e0].all(axis=0)
        np.testing.assert_allclose(d[e0][:, ok], np.broadcast_to(d[e0][:1, ok], d[e0][:, ok].shape), atol=1e-6)
    finally:
        plain.close()
        late.close()
    with pytest.raises(ConfigError, match="drift_start_s"):
        TrainConfig(drift_start_s=30.0)


def test_empty_val_split_falls_back_to_held_out_episodes(tiny_noval, caplog, tmp_path):
    with caplog.at_level(logging.WARNING, logger="training.data"):
        train_set, val_set = tdata.train_val(tiny_noval)
    assert "no validation episodes" in caplog.text
    assert train_set.n_episodes == 2 and val_set.n_episodes == 1
    assert not set(train_set.indices) & set(val_set.indices)
    summary = train(cfg(tiny_noval, max_steps=5), tmp_path / "run", progress=False)
    assert summary["val_episodes"] == 1 and "held-out" in summary["val_split"]


def test_several_datasets_train_together_and_must_agree(tiny, tiny_noval, tmp_path):
    """``data`` may list several datasets: their train and val splits are joined, each keeping its own split."""
    from simdata.dataset import init_dataset

    a_train, a_val = tdata.train_val(tiny)
    b_train, b_val = tdata.train_val(tiny_noval)
    train_set, val_set = tdata.train_val_many([tiny, tiny_noval])
    assert train_set.n_episodes == a_train.n_episodes + b_train.n_episodes
    assert val_set.n_episodes == a_val.n_episodes + b_val.n_episodes
    assert len(set(train_set.indices)) == train_set.n_episodes and not set(train_set.indices) & set(val_set.indices)
    np.testing.assert_array_equal(train_set.readings[:a_train.n_frames], a_train.readings)
    config = cfg(tiny, max_steps=3, kind="mlp", model={"hidden_size": 8}).replace(data=[str(tiny), str(tiny_noval)])
    assert config.data_paths == (str(tiny), str(tiny_noval))
    assert TrainConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config  # round trip
    summary = train(config, tmp_path / "two", progress=False)
    assert summary["train_episodes"] == train_set.n_episodes and summary["val_episodes"] == val_set.n_episodes
    other = tmp_path / "fast"
    init_dataset(other, {"what": "test"}, 50.0, 5, {"level": "default"})
    with pytest.raises(ConfigError, match="rate_hz"):
        train(cfg(tiny, max_steps=3).replace(data=[str(tiny), str(other)]), tmp_path / "bad", progress=False)
    with pytest.raises(ConfigError, match="TrainConfig.data"):
        TrainConfig(data=[])


def test_joined_datasets_may_not_share_a_world_across_splits(tiny, tmp_path):
    """A test world of one dataset that is a training world of another is a leak: one line names both."""
    import shutil

    from simdata.dataset import DatasetError

    twin = tmp_path / "twin"
    shutil.copytree(tiny, twin)
    info = json.loads((twin / "info.json").read_text())
    test_seed = next(e["world_seed"] for e in info["episodes"] if e["split"] == "test")
    for e in info["episodes"]:  # the twin trains on the world that `tiny` tests on
        e["split"] = "train" if e["world_seed"] == test_seed else e["split"]
    info["splits"] = {s: sorted({e["world_seed"] for e in info["episodes"] if e["split"] == s})
                      for s in ("train", "val", "test")}
    (twin / "info.json").write_text(json.dumps(info))
    tdata.check_disjoint([tiny, tiny])  # the same dataset twice shares worlds only within a split
    with pytest.raises(DatasetError, match=rf"split leak across datasets: .* seed {test_seed} .*'test'.*'train'"):
        tdata.train_val_many([tiny, twin])


# ------------------------------------------------------------------------------------------ training
def test_tiny_training_lowers_val_loss(lstm_run):
    run, summary = lstm_run
    rows = read_metrics(run / "metrics.csv")
    assert [r["step"] for r in rows] == [5, 10, 15, 20, 25, 30]
    assert rows[-1]["val_loss"] < 0.7 * rows[0]["val_loss"]
    assert rows[-1]["val_mean_mm"] < rows[0]["val_mean_mm"]
    assert all(r["samples_per_s"] > 0 for r in rows)
    model, meta = load_model(run / "model")
    assert isinstance(model, ShapeLSTM) and model.config.hidden_size == 16
    assert meta["extra"]["step"] == summary["best_step"]
    assert (run / "curves.png").stat().st_size > 1000
    assert json.loads((run / "config.json").read_text())["model"]["hidden_size"] == 16
    assert summary["step"] == 30 and summary["stopped"] == "max_steps 30"
    assert len(ckpt.list_checkpoints(run)) == 2  # the newest two are kept
    # the normaliser is the training split's
    train_set, _ = tdata.train_val(json.loads((run / "config.json").read_text())["data"])
    assert model.normalizer.allclose(tdata.fit_normalizer(train_set), rtol=1e-5)


def test_schedule_warmup_then_cosine():
    c = TrainConfig(lr=1.0, min_lr=0.1, warmup_steps=10, max_steps=110)
    assert lr_at(0, c) == pytest.approx(0.1) and lr_at(9, c) == pytest.approx(1.0)
    assert lr_at(60, c) == pytest.approx(0.55) and lr_at(110, c) == pytest.approx(0.1)


def test_resume_is_bit_exact(tiny, tmp_path):
    # dropout, reading noise and re-drawn sensor readings are random: all must come back exactly
    c = cfg(tiny, max_steps=16, reading_noise=2e-4, resample_sensor="default",
            model={"hidden_size": 16, "num_layers": 2, "dropout": 0.2})
    train(c, tmp_path / "straight", progress=False)
    half = train(c, tmp_path / "resumed", stop_after=7, progress=False)
    assert half["step"] == 7 and half["stopped"] == "stop_after"
    assert ckpt.list_checkpoints(tmp_path / "resumed")[-1] == 7
    train(c, tmp_path / "resumed", resume=True, progress=False)
    a, ma = ckpt.load_checkpoint(tmp_path / "straight")
    b, mb = ckpt.load_checkpoint(tmp_path / "resumed")
    assert ma["step"] == mb["step"] == 16 and sorted(a) == sorted(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ra, rb = read_metrics(tmp_path / "straight" / "metrics.csv"), read_metrics(tmp_path / "resumed" / "metrics.csv")
    for x, y in zip(ra, rb, strict=True):
        for key in ("step", "train_loss", "val_loss", "val_mean_mm", "lr"):
            assert x[key] == y[key], key
    wa, _ = load_model(tmp_path / "straight" / "model")
    wb, _ = load_model(tmp_path / "resumed" / "model")
    for (k, x), (_, y) in zip(wa.state_dict().items(), wb.state_dict().items()):
        assert torch.equal(x, y), k


def test_corrupt_or_mismatched_checkpoint_fails_clearly(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["--data", str(tiny), "--out", str(run), "--window", "10", "--stride", "5", "--burn-in", "2",
            "--batch-size", "4", "--hidden", "16", "--threads", "1", "--eval-interval", "5", "--no-progress"]
    assert train_main(args + ["--max-steps", "10", "--stop-after", "5"]) == 0
    capsys.readouterr()
    # a new run over an existing one
    assert train_main(args + ["--max-steps", "10"]) == 2
    assert "--resume" in capsys.readouterr().err
    # changed settings on --resume
    assert train_main(args + ["--max-steps", "10", "--resume", "--lr", "0.5"]) == 2
    assert "changed settings (lr)" in capsys.readouterr().err
    # a corrupt metrics table
    m_path = run / "metrics.csv"
    table = m_path.read_text()
    m_path.write_text(table.replace(table.splitlines()[1].split(",")[0], "x", 1))
    assert train_main(args + ["--max-steps", "10", "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "metrics.csv" in err and "corrupt" in err and len(err.splitlines()) == 1
    m_path.write_text(table)
    # a flipped byte in the tensors
    t_path, j_path = ckpt.checkpoint_paths(run, 5)
    good = t_path.read_bytes()
    bad = bytearray(good)
    bad[len(bad) // 2] ^= 0xFF
    t_path.write_bytes(bytes(bad))
    assert train_main(args + ["--max-steps", "10", "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "checksum mismatch" in err and str(t_path) in err and len(err.splitlines()) == 1
    with pytest.raises(ModelError):
        ckpt.load_checkpoint(run)
    t_path.write_bytes(good)
    # truncated JSON record
    text = j_path.read_text()
    j_path.write_text(text[: len(text) // 2])
    assert train_main(args + ["--max-steps", "10", "--resume"]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    j_path.write_text(text)
    # a checkpoint of another model (hidden 8) dropped into this run
    other = tmp_path / "other"
    train(cfg(tiny, max_steps=10, model={"hidden_size": 8}), other, stop_after=5, progress=False)
    for src, dst in zip(ckpt.checkpoint_paths(other, 5), ckpt.checkpoint_paths(run, 5)):
        shutil.copy(src, dst)
    assert train_main(args + ["--max-steps", "10", "--resume"]) == 2
    assert "model.hidden_size" in capsys.readouterr().err
    # a corrupt shipped model fails evaluation cleanly
    model_dir = tmp_path / "model"
    shutil.copytree(run / "model", model_dir)
    w = model_dir / "model.safetensors"
    w.write_bytes(w.read_bytes()[:-10])
    assert eval_main(["--model", str(model_dir), "--data", str(tiny), "--out", str(tmp_path / "ev"),
                      "--geo-frames", "0", "--levels", "", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("recog-eval: error:") and "model.safetensors" in err and len(err.splitlines()) == 1


def test_a_damaged_newest_checkpoint_names_the_intact_one(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["--data", str(tiny), "--out", str(run), "--window", "10", "--stride", "5", "--burn-in", "2",
            "--batch-size", "4", "--hidden", "16", "--threads", "1", "--eval-interval", "5", "--no-progress"]
    assert train_main(args + ["--max-steps", "15", "--stop-after", "10"]) == 0
    assert ckpt.list_checkpoints(run) == [5, 10]
    capsys.readouterr()
    t10, j10 = ckpt.checkpoint_paths(run, 10)
    t10.write_bytes(t10.read_bytes()[:-7])  # a damaged file: refused, not silently replaced by step 5
    assert train_main(args + ["--max-steps", "15", "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "step 5's checkpoint is intact" in err and t10.name in err and len(err.splitlines()) == 1, err
    for path in (t10, j10):
        path.rename(tmp_path / path.name)
    assert train_main(args + ["--max-steps", "15", "--resume"]) == 0  # as the message says


# ---------------------------------------------------------------------------------------- evaluation
REQUIRED = ("mean_mm", "median_mm", "p95_mm")


def test_evaluation_writes_metrics_and_plots(tiny, lstm_run, mlp_run, tmp_path):
    run, _ = lstm_run
    out = tmp_path / "eval"
    doc = evaluate(run, tiny, out, mlp_path=mlp_run, geo_frames=10, geo_segment=5, geo_burn_in=3,
                   geo_slack_frames=5, progress=False)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["n_frames"] == doc["n_frames"] == 10 and on_disk["n_frames_all"] == 25
    for m in ("model", "geometric", "mlp"):
        assert all(isinstance(on_disk[m][k], float) and on_disk[m][k] >= 0 for k in REQUIRED), m
    assert set(on_disk["vs_sensor"]) == {"recorded", "clean", "default", "harsh"}
    assert set(on_disk["per_world"]) == {"pipe"} and len(on_disk["per_node"]) == 12
    assert {"with_slack", "without_slack", "by_count", "fraction_unit_frames_with_slack"} <= set(on_disk["slack"])
    # slack is counted from the dataset's TRUE lengths (the readings would count another share)
    from training.data import load_split
    from training.evaluate import slack_counts

    true_len = load_split(tiny, "test", with_lengths=True).lengths
    assert on_disk["slack"]["fraction_threads_slack"] == pytest.approx(float(slack_counts(true_len).sum()) / true_len.size)
    assert on_disk["over_time"]["frames"][0] == 25 and on_disk["mlp_source"] == "given"
    assert set(on_disk["targets"]) and set(on_disk["improvement"]) >= {"overall", "with_slack"}
    for name in ("error_cdf", "per_node", "per_world", "over_time", "vs_slack", "vs_sensor"):
        assert (out / f"{name}.png").stat().st_size > 1000, name
    # clean readings: the geometric baseline is (nearly) exact
    assert on_disk["vs_sensor"]["clean"]["geometric"]["mean_mm"] < on_disk["vs_sensor"]["harsh"]["geometric"]["mean_mm"]


def test_evaluation_trains_a_baseline_only_on_request_and_never_scores_it_on_its_data(tiny, lstm_run, tmp_path,
                                                                                       monkeypatch):
    import training.evaluate as te

    monkeypatch.setitem(te.QUICK_MLP, "max_steps", 3)
    monkeypatch.setitem(te.QUICK_MLP, "eval_interval", 3)
    doc = evaluate(lstm_run[0], tiny, tmp_path / "eval", train_baseline=True, geo_frames=0, levels=(), max_frames=10,
                   progress=False)
    assert doc["mlp_source"].startswith("quick") and doc["n_frames_all"] == 10 and "geometric" not in doc
    model, _ = load_model(tmp_path / "eval" / "mlp_quick" / "model")
    assert isinstance(model, MLPBaseline)
    with pytest.raises(ValueError, match="cannot be scored"):
        evaluate(lstm_run[0], tiny, tmp_path / "eval2", split="train", train_baseline=True, geo_frames=0, levels=())
    # by default the shipped MLP baseline (trained on the shipped LSTM's data) is the comparison
    doc = evaluate(lstm_run[0], tiny, tmp_path / "eval3", geo_frames=0, levels=(), max_frames=10, progress=False)
    assert doc["mlp_source"].startswith("shipped") and not (tmp_path / "eval3" / "mlp_quick").exists()


def test_evaluation_of_an_uncertainty_model_reports_calibration_units_and_drift(tiny, tmp_path):
    run = tmp_path / "sig"
    train(cfg(tiny, max_steps=10, model={"hidden_size": 16, "sigma": True}), run, progress=False)
    model, meta = load_model(run / "model")
    assert model.config.sigma and meta["extra"]["calibration"]["sigma_scale"] > 0
    doc = evaluate(run, tiny, tmp_path / "ev", mlp_path=run, geo_frames=10, geo_segment=5, levels=(), progress=False)
    assert doc["subsample"]["burn_in_frames"] == -1 and doc["geometric"]["n"] == 10 * 5 * 12
    c = doc["calibration"]["all"]
    assert 0 <= c["coord_1sigma"] <= c["coord_2sigma"] <= 1 and c["n"] == 25 * 5 * 12
    assert set(doc["per_unit"]) == {f"unit{k}" for k in range(5)} and len(doc["drift"]["model"]) == 4
    assert "calibration_within_5_points" in doc["targets"]


# ------------------------------------------------------------------------------------- CLI and DDP
def _script(name: str) -> str:
    path = pathlib.Path(sys.executable).parent / name
    if not path.exists():
        pytest.skip(f"{name} not installed (pip install -e . --no-deps)")
    return str(path)


def test_cli_entry_points(tiny, lstm_run, mlp_run, tmp_path):
    r = subprocess.run([_script("recog-eval"), "--model", str(lstm_run[0]), "--data", str(tiny), "--out",
                        str(tmp_path / "ev"), "--mlp", str(mlp_run), "--geo-frames", "5", "--geo-segment", "5",
                        "--levels", "clean", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "LSTM" in r.stdout and (tmp_path / "ev" / "metrics.json").is_file()
    r = subprocess.run([_script("recog-train"), "--data", str(tiny), "--out", str(tmp_path / "r"), "--lr", "-1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "TrainConfig.lr" in r.stderr


def test_ddp_two_cpu_processes(tiny, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--standalone", "-m", "training.train",
           "--data", str(tiny), "--out", str(run), "--window", "10", "--stride", "5", "--burn-in", "2",
           "--batch-size", "4", "--hidden", "16", "--max-steps", "6", "--eval-interval", "3", "--device", "cpu",
           "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["step"] == 6
    assert [row["step"] for row in read_metrics(run / "metrics.csv")] == [3, 6]
    # the two shards of each batch make up the single-process batch: same training, up to rounding
    single = tmp_path / "single"
    train(cfg(tiny, max_steps=6, eval_interval=3, lr=TrainConfig.lr, min_lr=TrainConfig.min_lr,
              warmup_steps=TrainConfig.warmup_steps, device="cpu"), single, progress=False)
    a, _ = ckpt.load_checkpoint(run)
    b, _ = ckpt.load_checkpoint(single)
    for k in a:
        if k.startswith("model."):
            torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-6)
    model, _ = load_model(run / "model")
    assert isinstance(model, ShapeLSTM)


def test_uncertainty_covers_known_noise_at_the_nominal_rate():
    """A model with the uncertainty head, trained with the NLL on shapes that carry a known white
    noise (1 mm on x, y, z of every node), puts 68 % / 95 % of fresh true coordinates inside 1 / 2
    predicted sigma; the calibration fit recovers a known scale."""
    from recog import MLPBaseline, ModelConfig, Normalizer
    from simdata import frames
    from training.train import fit_sigma_scale, sigma_nll

    rng = np.random.default_rng(0)
    rest = frames.rest_shape()
    A = rng.normal(0.0, 0.2, (24, 36))

    def draw(n):
        r = 0.06 + 0.005 * rng.standard_normal((1, n, 1, 24))
        v = rng.random((1, n, 1, 2))
        noise_mm = 0.5 + 1.5 * v[..., :1, None]  # heteroscedastic: 0.5-2 mm, driven by valve 1
        s = rest + ((r - 0.06) @ A).reshape(1, n, 1, 12, 3) + 1e-3 * noise_mm * rng.standard_normal((1, n, 1, 12, 3))
        return [torch.tensor(x, dtype=torch.float32) for x in (r, v, s)] + [noise_mm[..., 0]]

    r, v, s, _ = draw(4000)
    norm = Normalizer.fit(r[0].numpy(), v[0].numpy(), s[0].numpy())
    torch.manual_seed(0)
    model = MLPBaseline(ModelConfig(hidden_size=64, num_layers=1, sigma=True), norm, seed=0)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(400):
        pred, sig, _ = model(r, v, with_sigma=True)
        loss = model.normalised_mse(pred, s) + sigma_nll(model, pred, sig, s)
        opt.zero_grad()
        loss.backward()
        opt.step()
    r2, v2, s2, true_mm = draw(3000)
    with torch.no_grad():
        pred, sig, _ = model.forward_sigma(r2, v2)
    z = ((pred - s2).abs() / sig[..., None]).numpy().ravel()
    assert abs(np.mean(z < 1) - 0.683) < 0.05 and abs(np.mean(z < 2) - 0.954) < 0.03, (np.mean(z < 1), np.mean(z < 2))
    assert np.corrcoef(sig.numpy().ravel(), np.broadcast_to(true_mm, sig.shape).ravel())[0, 1] > 0.8
    assert fit_sigma_scale(np.abs(np.random.default_rng(1).standard_normal(20000)) * 3.0) == pytest.approx(3.0, rel=0.03)


def test_tcn_trains_saves_and_loads(tiny, tmp_path):
    """The temporal-convolution ablation goes through the same loop, checkpoint and loader."""
    from recog import ShapeTCN, ShapeRecognizer, load_model

    run = tmp_path / "tcn"
    summary = train(cfg(tiny, kind="tcn", max_steps=6, burn_in=0, model={"hidden_size": 8, "levels": 2, "sigma": True}),
                    run, progress=False)
    assert summary["kind"] == "tcn" and summary["step"] == 6
    model, meta = load_model(run / "model")
    assert isinstance(model, ShapeTCN) and meta["config"]["levels"] == 2
    shapes = ShapeRecognizer(model, n_units=5).predict(np.full((4, 5, 24), 0.08, np.float32), np.zeros((4, 5, 2), np.float32))
    assert shapes.shape == (4, 5, 12, 3) and np.isfinite(shapes).all()


def test_the_sensor_front_end_trains_on_whole_episodes(tiny, tmp_path, monkeypatch):
    """``model.unplay``: training feeds the network ``PlayInverse`` of each whole episode (the
    recorded val readings and every resampled training draw), as the recogniser will."""
    from recog import load_model
    from simdata.sensors import PlayInverse
    from training import data as D

    seen = []
    real = D.episodewise
    monkeypatch.setattr("training.train.episodewise", lambda split, r, fn: seen.append((split.name, r.shape)) or real(split, r, fn))
    run = tmp_path / "unplay"
    train(cfg(tiny, kind="mlp", max_steps=4, burn_in=0, resample_sensor="default",
              model={"hidden_size": 8, "unplay": 0.015}), run, progress=False)
    assert [name for name, _ in seen] == ["train", "val"]
    model, meta = load_model(run / "model")
    assert model.config.unplay == 0.015 and meta["config"]["unplay"] == 0.015
    split = D.load_split(tiny, "val")  # episode by episode, each from its first frame
    both = real(split, split.readings, PlayInverse(0.015).apply)
    for e in range(split.n_episodes):
        r = split.episode(e)["readings"]
        np.testing.assert_allclose(both[split.starts[e]:split.starts[e + 1]], PlayInverse(0.015).apply(r), atol=1e-7)


def test_train_worlds_take_each_dataset_in_proportion():
    from training.data import INDEX_OFFSET
    from training.train import first_worlds

    one = list(range(10))
    assert first_worlds(one, 4) == [0, 1, 2, 3]
    joined = list(range(6)) + [INDEX_OFFSET + i for i in range(3)]  # 6 + 3 episodes
    keep = first_worlds(joined, 3)
    assert keep == [0, 1, 6]  # 2 of the first dataset, 1 of the second, the first of each
    assert first_worlds(joined, 9) == list(range(9))
    assert len(first_worlds(joined, 5)) == 5


def test_readings_at_level_takes_a_named_level_or_a_sensor_model(tiny):
    """One routine re-makes readings for the named levels and for one-effect-at-a-time models."""
    from simdata.dataset import Dataset
    from simdata.sensors import SENSOR_LEVELS, SensorModel
    from training.data import load_split
    from training.evaluate import readings_at_level

    sp = load_split(Dataset(tiny), "train", with_lengths=True)
    clean = readings_at_level(sp, SensorModel(noise=0.0, hysteresis=0.0, drift_per_minute=0.0, bits=0), 25.0, 0)
    np.testing.assert_allclose(clean, readings_at_level(sp, "clean", 25.0, 0))
    drift_only = readings_at_level(sp, SensorModel(noise=0.0, hysteresis=0.0, bits=0), 25.0, 0)
    assert not np.allclose(drift_only, clean)  # the walk moved the readings
    assert np.array_equal(drift_only, readings_at_level(sp, SensorModel(noise=0.0, hysteresis=0.0, bits=0), 25.0, 0))
    assert not np.array_equal(readings_at_level(sp, "default", 25.0, 0), readings_at_level(sp, "default", 25.0, 1))
    assert "default" in SENSOR_LEVELS


def test_slack_is_classified_from_true_lengths_not_readings():
    """A taut thread 0.3 mm above l0 reads within 0.5 mm of l0 under noise; it is not slack."""
    from simdata.params import GEOMETRY
    from training.evaluate import slack_counts

    l0 = GEOMETRY.natural_length
    lengths = np.full((4, 2, 24), l0 + 0.0003)  # every thread just taut
    lengths[1, 0, :3] = l0 - 0.002  # three slack threads in one unit-frame
    lengths[2, 1, 5] = l0  # exactly at the natural length: slack (no tension)
    counts = slack_counts(lengths)
    assert counts.shape == (4, 2)
    assert counts.tolist() == [[0, 0], [3, 0], [0, 1], [0, 0]]
    noisy = lengths + np.random.default_rng(0).normal(0.0, 0.0003, lengths.shape)
    assert (np.abs(noisy - l0) < 0.0005).mean() > 0.5  # what a reading rule would have called slack
