"""Dataset generation: real MuJoCo episodes on disk, read back, deterministic, resumable, validated."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from simdata import dataset, generate
from simdata.cli import main as cli_main
from simdata.dataset import inspect_dataset
from simdata.generate import ConfigError, GenerateConfig, draw_episode, generate_dataset

TINY = dict(episodes=3, worlds=("cave", "pipe", "channel"), seed=5, duration=1.0, eval_duration=0.0, rate=25.0)


def _arrays(root):
    ds = dataset.Dataset(root)
    return {e["index"]: ds.load(e["index"]) for e in ds.episodes()}


def _assert_same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        for name, arr in a[k].items():
            if name == "attrs":
                assert arr == b[k][name]
            else:
                np.testing.assert_array_equal(arr, b[k][name], err_msg=f"episode {k} {name}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    generate_dataset(root, GenerateConfig(**TINY), workers=1)
    return root


def test_tiny_dataset_reads_back_and_matches_info(tiny):
    ds = dataset.Dataset(tiny)
    assert len(ds) == 3
    info = json.loads((tiny / "info.json").read_text())
    assert info["format_version"] == dataset.FORMAT_VERSION and info["rate_hz"] == 25.0
    for e in ds.episodes():
        ep = ds.load(e["index"])
        T = e["n_frames"]
        assert T == 25
        for name, feat in info["features"].items():
            shape = feat["shape"]
            got = ep[name].shape
            assert len(got) == len(shape), name
            assert all(s < 0 or s == g for s, g in zip(shape, got)), (name, shape, got)
            assert str(ep[name].dtype) == feat["dtype"], name
        # the recorded shape is the world nodes in the unit frame, and threads obey the topology
        from simdata import frames, t6

        np.testing.assert_allclose(ep["nodes/unit"], frames.to_unit_frame(ep["nodes/world"]), atol=1e-5)
        np.testing.assert_allclose(ep["thread/length"][3, 2], t6.thread_lengths(ep["nodes/world"][3, 2].astype(float)),
                                   atol=1e-5)
        assert np.all(ep["thread/reading"] >= 0.05 - 1e-6)  # slack threads read their natural length
        assert ep["attrs"]["world"]["name"] in TINY["worlds"]
        assert e["split"] == dataset.split_of(ep["attrs"]["world"]["seed"])
    report = dataset.inspect_dataset(tiny)
    assert report["n_episodes"] == 3 and report["nan_total"] == 0


def test_same_seed_same_arrays_whatever_the_worker_count(tiny, tmp_path):
    generate_dataset(tmp_path, GenerateConfig(**TINY), workers=2)
    _assert_same(_arrays(tiny), _arrays(tmp_path))


def test_kill_and_resume_gives_the_same_dataset(tiny, tmp_path):
    cmd = [sys.executable, "-m", "simdata", "generate", "--out", str(tmp_path), "--episodes", "3",
           "--worlds", "cave,pipe,channel", "--seed", "5", "--duration", "1", "--eval-duration", "0", "--rate", "25",
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        info = tmp_path / "info.json"
        if info.exists() and json.loads(info.read_text())["episodes"]:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    written = len(json.loads((tmp_path / "info.json").read_text())["episodes"])
    assert 1 <= written <= 3
    assert cli_main(cmd[3:]) == 0  # resume
    _assert_same(_arrays(tiny), _arrays(tmp_path))
    assert not list((tmp_path / "episodes").glob("*.tmp*"))


def test_resume_with_another_config_is_refused(tiny):
    with pytest.raises(ConfigError, match="different config"):
        generate_dataset(tiny, GenerateConfig(**{**TINY, "duration": 2.0}))


def test_truncated_file_is_caught_by_inspect(tiny, tmp_path, capsys):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(tiny, root)
    victim = root / dataset.Dataset(root).episodes()[1]["file"]
    os.truncate(victim, victim.stat().st_size // 2)
    assert cli_main(["inspect", str(root)]) == 1
    err = capsys.readouterr().err
    assert victim.name in err and len(err.strip().splitlines()) == 1


def test_bad_config_fails_before_any_work(tmp_path, capsys):
    out = tmp_path / "never"
    assert cli_main(["generate", "--out", str(out), "--worlds", "moon"]) == 2
    assert "unknown world type" in capsys.readouterr().err
    assert not out.exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("episodes: 2\nperiod: [2.0, 1.0]\n")
    assert cli_main(["generate", "--out", str(out), "--config", str(bad)]) == 2
    assert "period" in capsys.readouterr().err
    bad.write_text("episodes: [unclosed\n")
    assert cli_main(["generate", "--out", str(out), "--config", str(bad)]) == 2
    assert "cannot parse" in capsys.readouterr().err
    for text, said in (("duration: x\n", "duration must be a number, got 'x'"), ("worlds: 5\n", "worlds must be a list"),
                       ("random_start: 1\n", "random_start must be true or false")):
        bad.write_text(text)  # a value of the wrong type is named, not a Python error
        assert cli_main(["generate", "--out", str(out), "--config", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert said in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_diverging_episode_is_logged_and_replaced(tmp_path, monkeypatch, caplog):
    real = generate.simulate_episode

    def flaky(config, spec):
        if spec.index == 0 and spec.attempt == 0:
            raise generate.SimulationDiverged("simulation diverged in world 'cave' seed 1 at t = 0.1 s: test")
        return real(config, spec)

    monkeypatch.setattr(generate, "simulate_episode", flaky)
    info = generate_dataset(tmp_path, GenerateConfig(**{**TINY, "episodes": 1}))
    assert info["replaced"][0]["index"] == 0 and "diverged" in info["replaced"][0]["reason"]
    assert info["episodes"][0]["attempt"] == 1
    assert "replacing it" in caplog.text


def test_a_failing_worker_does_not_lose_the_others_episodes(tmp_path, monkeypatch):
    """An unexpected error in one worker is raised, but every episode finished beside it is indexed."""
    real = generate.simulate_episode

    def broken(config, spec):
        if spec.index == 0:
            raise RuntimeError("worker bug")
        return real(config, spec)

    monkeypatch.setattr(generate, "simulate_episode", broken)  # inherited by the forked workers
    with pytest.raises(RuntimeError, match="worker bug"):
        generate_dataset(tmp_path, GenerateConfig(**{**TINY, "episodes": 3}), workers=2)
    assert sorted(e["index"] for e in dataset.load_info(tmp_path)["episodes"]) == [1, 2]


def test_render_writes_an_mp4(tiny, tmp_path):
    out = tmp_path / "ep.mp4"
    assert cli_main(["render", str(tiny), "--episode", "0", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_ray_backend_equals_local(tiny, tmp_path):
    pytest.importorskip("ray")
    generate_dataset(tmp_path, GenerateConfig(**TINY), workers=2, backend="ray")
    _assert_same(_arrays(tiny), _arrays(tmp_path))


def test_splits_share_no_geometry_and_eval_episodes_are_long(tmp_path):
    """Every family's geometry follows its world seed, so no test or val world occurs in training
    (checked on 400 drawn episodes, and by ``inspect`` on a generated one); val and test episodes
    run ``eval_duration``."""
    from simdata.dataset import _geometry_key

    config = GenerateConfig(episodes=400, worlds=("cave", "pipe", "channel", "walls"), seed=1)
    keys: dict[str, set] = {}
    for i in range(400):
        spec = draw_episode(config, i)
        world = {"name": spec.world, "params": spec.world_params, "seed": spec.world_seed}
        keys.setdefault(spec.split, set()).add(_geometry_key(world))
        assert spec.start_u, "every family but the vertical pipe gets random starts"
    assert set(keys) == {"train", "val", "test"}
    assert not keys["train"] & keys["test"] and not keys["train"] & keys["val"] and not keys["val"] & keys["test"]
    assert config.duration_of("test") == 60.0 and config.duration_of("train") == 20.0
    tiny = GenerateConfig(episodes=4, worlds=("walls", "channel"), seed=28, duration=0.5, eval_duration=1.0, rate=25.0,
                          random_start=False)
    info = generate_dataset(tmp_path, tiny, workers=1)
    for e in info["episodes"]:
        assert e["n_frames"] == (12 if e["split"] == "train" else 25), e
    summary = inspect_dataset(tmp_path)
    assert summary["shared_geometry"] == {"train&val": 0, "train&test": 0, "val&test": 0}
    assert len({e["split"] for e in info["episodes"]}) >= 2
