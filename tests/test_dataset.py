"""The on-disk dataset format (simdata.dataset)."""

import json
import os

import h5py
import numpy as np
import pytest

from simdata import frames
from simdata.dataset import (FEATURES, FORMAT_VERSION, Dataset, DatasetError, add_episode, init_dataset,
                             inspect_dataset, load_info, split_of, write_episode, write_info)
from simdata.sensors import sensor_model

T, U, RATE = 20, 5, 50.0


def episode(seed=0, T=T):
    """Small synthetic arrays covering every feature, and the file attributes."""
    rng = np.random.default_rng(seed)
    rest = frames.rest_shape()
    shape = rest + rng.normal(0, 1e-3, size=(T, U, 12, 3))
    R = np.broadcast_to(np.eye(3), (T, U, 3, 3)).copy()
    t = np.zeros((T, U, 3))
    t[..., 0] = 0.1 * np.arange(U) + 1e-3 * np.arange(T)[:, None]
    counts = rng.integers(0, 3, size=T)
    C = int(counts.sum())
    normal = rng.normal(size=(C, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    length = rng.uniform(0.05, 0.1, size=(T, U, 24))
    V = 30
    arrays = {
        "time": np.arange(T) / RATE,
        "thread/reading": sensor_model("default").apply(length, RATE, rng),
        "thread/length": length,
        "valves": rng.integers(0, 2, size=(T, U, 2)).astype(float),
        "pressure": rng.uniform(0, 4e5, size=(T, U, 2)),
        "nodes/world": frames.to_world(shape, R, t),
        "nodes/unit": shape,
        "pose/rotation": R,
        "pose/translation": t,
        "contacts/start": np.concatenate([[0], np.cumsum(counts)]),
        "contacts/pos": rng.normal(size=(C, 3)),
        "contacts/normal": normal,
        "contacts/force": rng.uniform(0, 2, size=C),
        "contacts/unit": rng.integers(0, U, size=C),
        "contacts/node": rng.integers(-1, 12, size=C),
        "world/centerline": np.c_[np.linspace(0, 1, 11), np.zeros((11, 2))],
        "world/arclength": np.linspace(0, 1, 11),
        "world/radius": np.full(11, 0.1),
        "world/mesh_vertices": rng.normal(size=(V, 3)),
        "world/mesh_faces": rng.integers(0, V, size=(40, 3)),
        "imu/gyro": rng.normal(0, 0.1, size=(T, U, 3)),
        "imu/accel": rng.normal(0, 9.8, size=(T, U, 3)),
        "imu/gyro_true": rng.normal(0, 0.1, size=(T, U, 3)),
        "imu/accel_true": rng.normal(0, 9.8, size=(T, U, 3)),
        "contact_truth/unit_force": rng.uniform(0, 3, size=(T, U)),
        "contact_truth/bilateral": rng.integers(0, 2, size=(T, U)).astype(np.uint8),
        "contact_truth/pad_slip": rng.uniform(0, 1e-3, size=(T, U)),
        "contact_truth/penetration": rng.uniform(0, 1e-3, size=(T, U)),
    }
    attrs = {"world": {"name": "cave", "seed": 100 + seed, "radius": 0.1}, "gait": {"period": 2.0},
             "robot": {"n_units": U}, "episode": {"seed": seed}}
    return arrays, attrs


def make(root, n=3):
    info = init_dataset(root, {"package": "tensegrity-suite", "version": "0.1.0"}, RATE, U,
                        {**sensor_model("default").to_dict(), "level": "default"})
    for k in range(n):
        arrays, attrs = episode(k)
        entry = write_episode(root, k, arrays, attrs, split_of(attrs["world"]["seed"]), n_units=U)
        add_episode(info, entry)
        write_info(root, info)
    return info


def test_round_trip(tmp_path):
    info = make(tmp_path)
    ds = Dataset(tmp_path)
    assert len(ds) == 3 and ds.n_frames() == 3 * T
    e = ds.episodes()[1]
    assert e["file"] == "episodes/episode_000001.h5" and e["n_frames"] == T
    assert e["duration_s"] == pytest.approx(T / RATE) and e["world"] == "cave" and e["world_seed"] == 101
    arrays, attrs = episode(1)
    got = ds.load(1)
    for name, f in FEATURES.items():
        assert got[name].dtype == np.dtype(f.dtype), name
        np.testing.assert_array_equal(got[name], np.asarray(arrays[name]).astype(f.dtype), err_msg=name)
    assert got["attrs"]["world"] == attrs["world"] and got["attrs"]["gait"] == attrs["gait"]
    assert got["attrs"]["episode"] == {"seed": 1, "index": 1, "split": e["split"]}
    assert got["attrs"]["format_version"] == FORMAT_VERSION
    sub = ds.load(1, ["valves", "contacts/start"])
    assert set(sub) == {"valves", "contacts/start", "attrs"}
    assert sum(ds.n_frames(s) for s in ("train", "val", "test")) == 3 * T
    assert info["splits"][e["split"]] == sorted({x["world_seed"] for x in info["episodes"] if x["split"] == e["split"]})
    with pytest.raises(DatasetError, match="unknown feature"):
        ds.load(1, ["nope"])
    # plain h5py reads it too
    with h5py.File(tmp_path / e["file"]) as h5:
        assert h5["thread/reading"].shape == (T, U, 24) and json.loads(h5.attrs["world"])["name"] == "cave"


def test_info_schema_matches_features(tmp_path):
    make(tmp_path, n=1)
    info = json.loads((tmp_path / "info.json").read_text())
    assert info["format"] == "tensegrity-crawl" and info["format_version"] == FORMAT_VERSION
    assert info["rate_hz"] == RATE and info["n_units"] == U and info["sensor"]["level"] == "default"
    assert set(info["features"]) == set(FEATURES)
    for name, f in FEATURES.items():
        entry = info["features"][name]
        assert entry["dtype"] == f.dtype and entry["unit"] == f.unit and entry["description"]
        assert len(entry["shape"]) == len(f.dims)
    assert info["features"]["thread/reading"]["shape"] == [-1, U, 24]
    assert info["features"]["nodes/world"]["shape"] == [-1, U, 12, 3]
    assert set(info["splits"]) == {"train", "val", "test"}
    summary = inspect_dataset(tmp_path)
    assert summary["n_episodes"] == 1 and summary["total_frames"] == T and summary["nan_total"] == 0
    assert summary["total_seconds"] == pytest.approx(T / RATE) and summary["worlds"] == {"cave": 1}
    assert summary["checksums"] == "verified"
    assert summary["features"]["valves"]["min"] >= 0 and summary["features"]["valves"]["max"] <= 1


def test_truncated_file_detected(tmp_path):
    make(tmp_path)
    path = tmp_path / "episodes" / "episode_000002.h5"
    os.truncate(path, path.stat().st_size // 2)
    with pytest.raises(DatasetError, match=r"episode_000002\.h5: truncated or corrupt HDF5") as exc:
        inspect_dataset(tmp_path)
    assert "\n" not in str(exc.value)
    with pytest.raises(DatasetError, match="episode_000002.h5"):
        Dataset(tmp_path).load(2)
    path.unlink()
    with pytest.raises(DatasetError, match=r"episode_000002\.h5: file not found"):
        inspect_dataset(tmp_path)


def test_checksum_mismatch_detected(tmp_path):
    info = make(tmp_path)
    info["episodes"][0]["sha256"] = "0" * 64
    write_info(tmp_path, info)
    with pytest.raises(DatasetError, match=r"episode_000000\.h5: checksum mismatch"):
        inspect_dataset(tmp_path)
    assert inspect_dataset(tmp_path, verify_checksums=False)["checksums"] == "skipped"


def test_nan_refused_nothing_written(tmp_path):
    init_dataset(tmp_path, {}, RATE, U, sensor_model("clean").to_dict())
    arrays, attrs = episode(0)
    arrays["thread/reading"][3, 1, 4] = np.nan
    with pytest.raises(DatasetError, match="thread/reading contains 1 NaN"):
        write_episode(tmp_path, 0, arrays, attrs, "train")
    assert list((tmp_path / "episodes").iterdir()) == []


@pytest.mark.parametrize("change,match", [
    (lambda a: a.update({"valves": a["valves"][:, :, :1]}), "valves has shape"),
    (lambda a: a.update({"time": a["time"][:-1]}), "disagrees"),
    (lambda a: a.update({"contacts/unit": a["contacts/unit"].astype(float)}), "contacts/unit has dtype"),
    (lambda a: a.pop("pressure"), "missing feature"),
    (lambda a: a.update({"extra": np.zeros(3)}), "unknown feature"),
    (lambda a: a.update({"contacts/start": a["contacts/start"] + 1}), "contacts/start"),
])
def test_schema_refused(tmp_path, change, match):
    arrays, attrs = episode(0)
    change(arrays)
    with pytest.raises(DatasetError, match=match):
        write_episode(tmp_path, 0, arrays, attrs, "train")
    assert not (tmp_path / "episodes").exists()


def test_info_errors(tmp_path):
    with pytest.raises(DatasetError, match="info.json: not found"):
        Dataset(tmp_path)
    (tmp_path / "info.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_info(tmp_path)
    (tmp_path / "info.json").unlink()
    info = make(tmp_path, n=1)
    with pytest.raises(DatasetError, match="already exists"):
        init_dataset(tmp_path, {}, RATE, U, info["sensor"])
    assert init_dataset(tmp_path, {}, RATE, U, info["sensor"], exist_ok=True) == info  # resume
    write_info(tmp_path, {**info, "format_version": 1})
    with pytest.raises(DatasetError, match="unsupported format_version 1"):
        Dataset(tmp_path)


@pytest.mark.parametrize("field,value,match", [
    ("n_units", "five", "'n_units' must be a positive integer"),
    ("rate_hz", -50.0, "'rate_hz' must be a positive number"),
    ("features", [], "'features' must be an object"),
    ("splits", [1, 2], "'splits' must be an object"),
    ("entry.world_seed", "abc", "episode entry 0: 'world_seed' must be an integer"),
    ("entry.file", 5, "episode entry 0: 'file' must be a file name"),
    ("entry.split", "holdout", "episode entry 0: 'split' must be one of train, val, test"),
])
def test_hand_edited_info_of_the_wrong_type_is_one_line(tmp_path, field, value, match):
    info = make(tmp_path, n=1)
    if field.startswith("entry."):
        info["episodes"][0][field[6:]] = value
    else:
        info[field] = value
    (tmp_path / "info.json").write_text(json.dumps(info))  # as an editor would, bypassing write_info
    for call in (lambda: Dataset(tmp_path), lambda: inspect_dataset(tmp_path)):
        with pytest.raises(DatasetError, match=match) as exc:
            call()
        assert "\n" not in str(exc.value)


def test_group_in_place_of_an_array_and_attributes_of_the_wrong_type(tmp_path):
    import h5py

    make(tmp_path, n=1)
    path = tmp_path / "episodes" / "episode_000000.h5"
    with h5py.File(path, "a") as h5:
        del h5["valves"]
        h5.create_group("valves")
    for call in (lambda: Dataset(tmp_path).load(0), lambda: inspect_dataset(tmp_path, verify_checksums=False)):
        with pytest.raises(DatasetError, match="'valves' is a group, not an array"):
            call()
    make(tmp_path / "b", n=1)
    path = tmp_path / "b" / "episodes" / "episode_000000.h5"
    with h5py.File(path, "a") as h5:
        h5.attrs["world"] = "[1]"
    with pytest.raises(DatasetError, match="file attribute 'world' must be a JSON object, got list"):
        Dataset(tmp_path / "b").load(0)


def test_split_leak_detected(tmp_path):
    info = make(tmp_path, n=2)
    arrays, attrs = episode(0)
    other = next(s for s in ("train", "val", "test") if s != info["episodes"][0]["split"])
    entry = write_episode(tmp_path, 2, arrays, attrs, other)
    with pytest.raises(DatasetError, match="split leak"):
        add_episode(info, entry)
    info["episodes"].append(entry)
    write_info(tmp_path, info)
    with pytest.raises(DatasetError, match="split leak: world seed 100"):
        inspect_dataset(tmp_path)


def test_split_of():
    splits = [split_of(s) for s in range(2000)]
    assert splits == [split_of(s) for s in range(2000)]
    counts = {s: splits.count(s) for s in ("train", "val", "test")}
    assert counts["train"] > 1400 and counts["val"] > 120 and counts["test"] > 120
    assert split_of(np.int64(7)) == split_of(7)
    assert {split_of(s, (0.0, 0.0, 1.0)) for s in range(50)} == {"test"}
    with pytest.raises(ValueError):
        split_of(1, (0.5, 0.5, 0.5))


def test_inspect_reports_geometry_shared_across_splits(tmp_path):
    """Two flat walls of one spacing are the same geometry whatever their seeds: inspect counts it."""
    info = init_dataset(tmp_path, {"package": "tensegrity-suite"}, RATE, U,
                        {**sensor_model("default").to_dict(), "level": "default"})
    seeds = {}
    for seed in range(200):  # one world seed per split
        seeds.setdefault(split_of(seed), seed)
        if len(seeds) == 3:
            break
    for k, (split, seed) in enumerate(sorted(seeds.items())):
        arrays, attrs = episode(k)
        name = "walls" if split in ("train", "test") else "cave"
        attrs["world"] = {"name": name, "seed": seed, "params": {"spacing": 0.2, "length": 1.5, "start_s": 0.1 * k}}
        add_episode(info, write_episode(tmp_path, k, arrays, attrs, split, n_units=U))
    write_info(tmp_path, info)
    shared = inspect_dataset(tmp_path)["shared_geometry"]
    assert shared == {"train&val": 0, "train&test": 1, "val&test": 0}


def test_version_2_reads_without_its_imu(tmp_path):
    """Version 2's IMU came from MuJoCo's accelerometer: still readable, but not its imu/* features."""
    import h5py

    info = make(tmp_path, n=1)
    write_info(tmp_path, {**info, "format_version": 2})
    e = info["episodes"][0]
    with h5py.File(tmp_path / e["file"], "r+") as h5:
        h5.attrs["format_version"] = "2"
    ds = Dataset(tmp_path)
    got = ds.load(e["index"], ["thread/reading", "nodes/world"])
    assert got["attrs"]["format_version"] == 2 and got["thread/reading"].shape[0] == T
    assert not any(k.startswith("imu/") for k in ds.load(e["index"]))
    with pytest.raises(DatasetError, match="imu/accel of format_version 2 came from MuJoCo's accelerometer"):
        ds.load(e["index"], ["time", "imu/accel"])
    with pytest.raises(DatasetError, match="format_version 2, this writer makes 3; cannot resume"):
        init_dataset(tmp_path, {}, RATE, U, info["sensor"], exist_ok=True)
