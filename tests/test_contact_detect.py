"""Contact detection and IMU tilt from the robot's own signals, scored against the recorder's truth."""

import numpy as np
import pytest

from mapping import metrics as M
from mapping import odometry as O
from mapping.contact_detect import SettleDetector, score, valve_detector
from simdata import gait, worlds
from simdata.record import record


@pytest.fixture(scope="module")
def crawl():
    """A 30 s real crawl between 200 mm walls with default sensors (readings, valves, IMU, truth)."""
    ep = record(worlds.make_world("walls", seed=11, spacing=0.20), gait.TravellingWave(5, 0.6, 0.2, reverse=True),
                duration=30.0, rate=50.0, rng=np.random.default_rng(0))
    return {k: np.asarray(v, dtype=float) if np.asarray(v).dtype.kind == "f" else np.asarray(v)
            for k, v in ep.arrays.items()}


def test_settle_detector_beats_the_valves_against_the_truth(crawl):
    truth = crawl["contact_truth/bilateral"].astype(bool)
    assert truth.mean() > 0.2  # the robot really grips
    valves = score(valve_detector(crawl["thread/reading"], crawl["valves"], 50.0), truth, 50.0)
    settle = score(SettleDetector()(crawl["thread/reading"], crawl["valves"], 50.0), truth, 50.0)
    assert settle["precision"] > valves["precision"] + 0.1  # the valves claim grips that touch nothing
    assert settle["f1"] > valves["f1"]
    assert 0.0 <= settle["onset_delay_s"] < 0.5
    # causal: the first frames' output does not depend on the future
    p = SettleDetector()(crawl["thread/reading"], crawl["valves"], 50.0)
    q = SettleDetector()(crawl["thread/reading"][:300], crawl["valves"][:300], 50.0)
    np.testing.assert_array_equal(p[:300], q)


@pytest.mark.parametrize("sensors", ["all", "touch"])
def test_shipped_learned_detector_loads_safely_and_beats_the_valves(crawl, tmp_path, sensors):
    from mapping.contact_detect import DEFAULT_DETECTOR_DIR, LearnedDetector, load_default_detector

    det = load_default_detector(sensors)
    truth = crawl["contact_truth/bilateral"].astype(bool)
    imu = (crawl["imu/gyro"], crawl["imu/accel"]) if sensors == "all" else ()  # the touch one never sees it
    p = det(crawl["thread/reading"], crawl["valves"], 50.0, *imu)
    assert p.shape == truth.shape and np.all((p >= 0) & (p <= 1))
    learned = score(p, truth, 50.0)
    valves = score(valve_detector(crawl["thread/reading"], crawl["valves"], 50.0), truth, 50.0)
    assert learned["f1"] > valves["f1"] and learned["precision"] > valves["precision"]
    # a tampered weights file is refused with one line naming it
    bad = tmp_path / "det"
    bad.mkdir()
    (bad / "detector.json").write_bytes((DEFAULT_DETECTOR_DIR / "detector.json").read_bytes())
    blob = bytearray((DEFAULT_DETECTOR_DIR / "detector.safetensors").read_bytes())
    blob[-1] ^= 0xFF
    (bad / "detector.safetensors").write_bytes(bytes(blob))
    with pytest.raises(ValueError, match=r"detector\.safetensors: checksum mismatch"):
        LearnedDetector.load(bad)
    with pytest.raises(ValueError, match="sensors 'imu'"):
        load_default_detector("imu")


def test_pad_models_record_the_detector_they_were_trained_on():
    """The pad models learn the motion of the intervals one detector calls anchored.

    The touch-only pad models were trained on the shipped touch detector.  The ``all`` set was
    trained on the older two-pad detector and runs beside the IMU detector as measured (retrained on
    its grips it failed the check on the validation worlds; ``mapping.contact_detect``): its members
    say so, and that is pinned here so the pairing cannot change unnoticed.
    """
    import json

    from mapping.contact_detect import DEFAULT_DETECTOR_DIRS, load_default_detector
    from mapping.motion import MODEL_ROOT

    root = DEFAULT_DETECTOR_DIRS["all"].parent.parent
    for name in ("pad_touch", "pad_touch_recognised"):
        extra = json.loads((MODEL_ROOT / name / "config.json").read_text())["extra"]
        assert (root / extra["detector"]).resolve() == DEFAULT_DETECTOR_DIRS["touch"]
    members = sorted((MODEL_ROOT / "pad_all" / "members").glob("*/config.json"))
    assert members
    for path in members:
        assert "two-pad detector" in json.loads(path.read_text())["extra"]["detector"], path
    assert DEFAULT_DETECTOR_DIRS["touch"] != DEFAULT_DETECTOR_DIRS["all"]
    # the touch-only stack never reads the IMU; the all one does
    assert not load_default_detector("touch").imu and load_default_detector("all").imu


def test_accelerometer_tilt_reduces_odometry_drift(crawl):
    shapes, R, t = crawl["nodes/unit"], crawl["pose/rotation"], crawl["pose/translation"]
    T = len(shapes)
    up = O.imu_up(shapes, crawl["imu/accel"])
    world_up = np.einsum("tuij,tuj->tui", R, up)
    assert np.median(np.degrees(np.arccos(np.clip(world_up[..., 2], -1, 1)))) < 10.0
    truth = crawl["nodes/world"].reshape(T, -1, 3).mean(axis=1)
    grip = SettleDetector()(crawl["thread/reading"], crawl["valves"], 50.0) > 0.5
    drift = {}
    for imu in (False, True):
        odo = O.run_odometry(shapes, grip, R[0], t[0], anchor="lsq", up=up if imu else None)
        drift[imu] = M.score_trajectory(odo.nodes.reshape(T, -1, 3).mean(axis=1), truth)["ate"]
    assert drift[True] < 0.8 * drift[False]  # the accelerometer removes the pitch that builds up per grip
    with pytest.raises(ValueError, match="lsq"):
        O.run_odometry(shapes, grip, R[0], t[0], anchor="longest", up=up)


def test_anchored_truth_is_contact_and_a_still_waist():
    """The detector's label: a unit in bilateral contact whose waist moves faster than STILL_SPEED is not anchored."""
    from mapping.contact_detect import STILL_SPEED, anchored_truth
    from mapping.smoother import WAIST_NODES

    T, U, rate = 40, 2, 50.0
    nodes = np.zeros((T, U, 12, 3))
    speed = np.where(np.arange(T) < 20, 0.5 * STILL_SPEED, 3.0 * STILL_SPEED)  # unit 0 speeds up halfway
    x = np.r_[0.0, np.cumsum(speed[1:] / rate)]
    nodes[:, 0, WAIST_NODES, 0] = x[:, None]
    bilateral = np.ones((T, U), dtype=bool)
    bilateral[:5, 1] = False
    a = anchored_truth(bilateral, nodes, rate, STILL_SPEED)
    assert a[:19, 0].all() and not a[20:, 0].any()  # the frame into the fast stretch already counts as moving
    np.testing.assert_array_equal(a[:, 1], bilateral[:, 1])  # a still unit: contact alone
    np.testing.assert_array_equal(anchored_truth(bilateral, nodes, rate), bilateral)  # default: contact alone


def test_contact_detector_trains_on_anchored_and_still_and_on_several_datasets(tmp_path):
    from mapping.cli import main as mapping_main
    from mapping.contact_detect import LearnedDetector, train_detector
    from simdata.generate import GenerateConfig, generate_dataset

    data = tmp_path / "ds"
    generate_dataset(data, GenerateConfig(episodes=4, worlds=("cave", "pipe", "channel"), seed=28, duration=3.0,
                                          eval_duration=0.0, rate=50.0, random_start=False), workers=1)
    out = tmp_path / "det"
    assert mapping_main(["contact-train", "--data", str(data), "--out", str(out), "--epochs", "2",
                         "--still-speed", "5"]) == 0
    det = LearnedDetector.load(out)
    p = det(np.full((20, 5, 24), 0.06), np.zeros((20, 5, 2)), 50.0)
    assert p.shape == (20, 5) and np.all((p >= 0) & (p <= 1))
    import json

    extra = json.loads((out / "detector.json").read_text())["extra"]
    assert extra["still_speed"] == 0.005 and "waist speed" in extra["label"]
    # several datasets train one detector (the two-pad and six-pad robots' data), at one frame rate only
    other = tmp_path / "ds25"
    generate_dataset(other, GenerateConfig(episodes=2, worlds=("walls",), seed=29, duration=2.0, eval_duration=0.0,
                                           rate=25.0, random_start=False), workers=1)
    assert mapping_main(["contact-train", "--data", str(data), str(data), "--out", str(tmp_path / "det2"),
                         "--epochs", "1"]) == 0
    assert json.loads((tmp_path / "det2" / "detector.json").read_text())["extra"]["data"] == f"{data}, {data}"
    with pytest.raises(ValueError, match="frame rate 25.0 Hz"):
        train_detector([data, other], tmp_path / "det3", epochs=1)
    assert not (tmp_path / "det3").exists()  # nothing written


def test_imu_detector_trains_loads_and_demands_the_imu(crawl, tmp_path):
    """``contact-train --imu``: the detector also reads the gyro and accelerometer (a documented
    experiment: on the development crawls it detects no better than the touch one)."""
    from mapping.cli import main as mapping_main
    from mapping.contact_detect import IMU_FEATURES, N_FEATURES, LearnedDetector, features
    from simdata.generate import GenerateConfig, generate_dataset

    r, v, g, a = crawl["thread/reading"], crawl["valves"], crawl["imu/gyro"], crawl["imu/accel"]
    f = features(r, v, 50.0, gyro=g, accel=a)
    assert f.shape == r.shape[:2] + (N_FEATURES + IMU_FEATURES,) and np.isfinite(f).all()
    np.testing.assert_array_equal(f[..., :N_FEATURES], features(r, v, 50.0))
    np.testing.assert_array_equal(f[:300], features(r[:300], v[:300], 50.0, gyro=g[:300], accel=a[:300]))  # causal
    # a unit that turns reads a larger gyro feature than one that does not
    still = features(r[:100], v[:100], 50.0, gyro=np.zeros((100, 5, 3)), accel=np.tile([0, 0, 9.81], (100, 5, 1)))
    turning = features(r[:100], v[:100], 50.0, gyro=np.full((100, 5, 3), 0.3), accel=np.tile([0, 0, 9.81], (100, 5, 1)))
    assert np.all(turning[20:, :, N_FEATURES + 3] > still[20:, :, N_FEATURES + 3] + 1.0)
    with pytest.raises(ValueError, match="both gyro and accel"):
        features(r, v, 50.0, gyro=g)

    data = tmp_path / "ds"
    generate_dataset(data, GenerateConfig(episodes=4, worlds=("cave", "pipe", "channel"), seed=28, duration=2.0,
                                          eval_duration=0.0, rate=50.0, random_start=False), workers=1)
    out = tmp_path / "det"
    assert mapping_main(["contact-train", "--data", str(data), "--out", str(out), "--epochs", "1", "--imu"]) == 0
    det = LearnedDetector.load(out)
    assert det.imu and det.n_features == N_FEATURES + IMU_FEATURES
    p = det(r, v, 50.0, g, a)
    assert p.shape == r.shape[:2] and np.all((p >= 0) & (p <= 1))
    with pytest.raises(ValueError, match="reads the IMU"):
        det(r, v, 50.0)
