"""The factor-graph smoother and the learned pad / motion models (mapping.smoother, mapping.motion)."""

import dataclasses
import json

import numpy as np
import pytest

from mapping import motion as MO
from mapping import odometry as O
from mapping import smoother as SM
from simdata import frames


def _deform(shape: np.ndarray, stretch: float, bend: float) -> np.ndarray:
    """A unit shape stretched along its axis and bent sideways (any smooth deformation will do)."""
    s = shape.copy()
    s[:, 2] *= stretch
    s[:, 0] += bend * s[:, 2] ** 2 / 0.05
    return s


def _still_units(a: int, U: int, n_still: int) -> list[int]:
    """The anchor and its nearest neighbours, ``n_still`` units in all."""
    order = [a] + [u for d in range(1, U) for u in (a + d, a - d) if 0 <= u < U]
    return order[:n_still]


def synthetic_crawl(T: int = 400, U: int = 5, seed: int = 0, n_still: int = 1):
    """An exactly kinematic inchworm: one anchor unit at a time holds its shape and pose, the others deform.

    At a hand-over nothing deforms for one frame, so the old anchor is still at the frame the new
    one takes over.  Returns shapes (T, U, 12, 3), true R (T, U, 3, 3), t (T, U, 3), the anchor
    (T,) int and the anchored units (T, U) float (the anchor, and the old one at a hand-over).
    With ``n_still`` > 1 the anchor's nearest neighbours hold their shapes too, so they are
    anchored as well.
    """
    rng = np.random.default_rng(seed)
    rest = frames.rest_shape()
    seg = 40
    anchors = np.repeat(rng.integers(0, U, size=T // seg + 1), seg)[:T]
    stretch = np.ones(U)
    bend = np.zeros(U)
    shapes = np.zeros((T, U, 12, 3))
    R = np.zeros((T, U, 3, 3))
    t = np.zeros((T, U, 3))
    rate_s = rng.uniform(-0.004, 0.004, size=U)
    rate_b = rng.uniform(-0.002, 0.002, size=U)
    for k in range(T):
        a = anchors[k]
        if k and anchors[k - 1] != a:  # new segment: new deformation rates
            rate_s = rng.uniform(-0.004, 0.004, size=U)
            rate_b = rng.uniform(-0.002, 0.002, size=U)
        handover = k > 0 and anchors[k - 1] != a
        move = ~np.isin(np.arange(U), _still_units(int(a), U, n_still)) & (not handover)
        if k:
            stretch = np.clip(stretch + move * rate_s, 0.8, 1.2)
            bend = np.clip(bend + move * rate_b, -0.1, 0.1)
        shapes[k] = [_deform(rest, stretch[u], bend[u]) for u in range(U)]
        if k == 0:
            anchor_pose = (np.eye(3), np.zeros(3))
        else:  # the anchor keeps the pose it had at k-1 (its shape did not change)
            anchor_pose = (R[k - 1, a], t[k - 1, a])
        R[k], t[k] = O.chain_poses(shapes[k], {int(a): anchor_pose})
    contact = np.zeros((T, U))
    for k in range(T):
        for a in {int(anchors[k]), int(anchors[max(k - 1, 0)])}:
            contact[k, _still_units(a, U, n_still)] = 1.0
    return shapes, R, t, anchors, contact


def _exact_config(**kw):
    # the constant-pose prior is a weak guess; make it negligible so the synthetic truth is exact;
    # relinearise everything that moves, so the robust kernels re-weight fully
    kw.setdefault("map_factors", False)
    return SM.SmootherConfig(free_sigma=10.0, free_rot_sigma=10.0, relinearize_threshold=1e-3, **kw)


@pytest.mark.parametrize("bad", [{"map_sigma": -1.0}, {"segment_s": float("nan")}, {"map_factors": 1},
                                 {"imu_chain": "yes"}, {"kernel": "l2"}, {"imu_free_sigma": 0.0}, {"map_kernel": "tukey"},
                                 {"map_self_regrip": "no"}, {"shape_gain": 0.0}])
def test_smoother_config_refuses_a_bad_value_in_one_line(bad):
    (name,) = bad
    with pytest.raises(ValueError, match=f"SmootherConfig.{name} must be"):
        SM.SmootherConfig(**bad)


def test_smoother_is_exact_on_a_synthetic_kinematic_crawl():
    shapes, R, t, anchors, contact = synthetic_crawl()
    out = SM.smooth(shapes, contact, R[0], t[0], 50.0, config=_exact_config())
    truth = frames.to_world(shapes, R, t)
    travel = np.linalg.norm(truth[-1].mean(axis=(0, 1)) - truth[0].mean(axis=(0, 1)))
    assert travel > 0.005  # the crawl goes somewhere
    assert np.abs(out.nodes - truth).max() < 1e-5
    # with no anchors at all the same graph only has its weak prior: it cannot follow the crawl
    lost = SM.smooth(shapes, np.zeros_like(contact), R[0], t[0], 50.0)
    assert np.abs(lost.nodes - truth).max() > 1e-3


def test_deattenuate_scales_fast_changes_and_keeps_slow_ones():
    rate, gain, tau = 50.0, 1.1, 2.0
    rest = frames.rest_shape()
    still = np.broadcast_to(rest, (100, 5, 12, 3)).copy()
    assert SM.deattenuate(still, rate, 1.0, tau) is still or np.array_equal(SM.deattenuate(still, rate, 1.0, tau), still)
    assert np.abs(SM.deattenuate(still, rate, gain, tau) - still).max() < 1e-12  # a static shape keeps its size
    step = still.copy()
    step[50:, :, :, 2] *= 1.1  # every unit lengthens 10 % at once, then holds
    out = SM.deattenuate(step, rate, gain, tau)
    d_true = step[50] - step[49]
    d_out = out[50] - out[49]
    # the fast change is amplified by the gain (up to the moving average's own step, 1 / (tau rate))
    assert np.allclose(d_out, d_true * (gain + (1 - gain) / (tau * rate)), atol=1e-12)
    # and long after it (10 tau) the held shape is back to its true size
    late = SM.deattenuate(np.concatenate([step, np.repeat(step[-1:], 1000, axis=0)]), rate, gain, tau)
    assert np.abs(late[-1] - step[-1]).max() < 1e-5


def test_smoother_applies_the_shape_gain_once():
    # the second (map-factor) pass starts from the caller's shapes: the gain must not compound
    shapes, R, t, anchors, contact = synthetic_crawl(T=200)
    gained = SM.smooth(shapes, contact, R[0], t[0], 50.0,
                       config=_exact_config(map_factors=True, shape_gain=1.2, shape_gain_tau_s=1.0))
    pre = SM.deattenuate(shapes, 50.0, 1.2, 1.0)
    plain = SM.smooth(pre, contact, R[0], t[0], 50.0, config=_exact_config(map_factors=True))
    assert np.abs(gained.nodes - plain.nodes).max() < 1e-9
    assert np.abs(pre - shapes).max() > 1e-4  # the gain did change the shapes


@pytest.mark.parametrize("segment_s", [2.0, 1.0])
def test_segmented_smoother_stays_exact(segment_s):
    """New iSAM2 segments re-enter the shared poses with their marginals: nothing is lost."""
    shapes, R, t, anchors, contact = synthetic_crawl()
    out = SM.smooth(shapes, contact, R[0], t[0], 50.0, config=_exact_config(segment_s=segment_s))
    assert np.abs(out.nodes - frames.to_world(shapes, R, t)).max() < 1e-5


def test_degenerate_graph_fails_in_one_line_not_a_hang():
    """Pad factors a billion times stiffer than the constant-pose prior: iSAM2's Cholesky fails;
    the smoother restarts once, then says so (the old batch fallback ran for minutes here)."""
    shapes, R, t, anchors, contact = synthetic_crawl()
    T, U = shapes.shape[:2]
    K = len(SM.keyframes(T, 50.0))
    pads = (np.zeros((K - 1, U, 6)), np.full((K - 1, U, 6), 1e-9))
    cfg = SM.SmootherConfig(free_sigma=1e3, free_rot_sigma=1e3, learned_floor=1e-9, learned_rot_floor=1e-9,
                            map_factors=False)
    with pytest.raises(SM.SmootherError, match="factor graph is degenerate"):
        SM.smooth(shapes, contact, R[0], t[0], 50.0, pads=pads, config=cfg)


def test_smoother_down_weights_a_slipping_pad():
    shapes, R, t, anchors, contact = synthetic_crawl(seed=1, n_still=3)
    T, U = shapes.shape[:2]
    truth = frames.to_world(shapes, R, t)
    idx = SM.keyframes(T, 50.0)
    K = len(idx)
    # pad factors as the learned pad model gives them: no slip expected, 0.3 deg / 0.2 mm per interval
    sigma = np.tile(np.r_[np.full(3, np.radians(0.3)), np.full(3, 2e-4)], (K - 1, U, 1))
    clean = SM.smooth(shapes, contact, R[0], t[0], 50.0, pads=(np.zeros((K - 1, U, 6)), sigma), config=_exact_config())
    assert np.abs(clean.nodes - truth).max() < 1e-5
    # one of the three anchored units slips 3 mm along its axis per interval while all signals say it holds
    slip = np.zeros((K - 1, U, 6))
    liar = np.array([_still_units(int(anchors[i]), U, 3)[2] for i in idx[1:]])
    slip[np.arange(K - 1), liar, 5] = 3e-3
    err = {}
    ns = 1e-4  # a precise recogniser: joints stiff, so the slip cannot hide in them
    for name, kernel, k in (("gaussian", "huber", 1e9), ("huber", "huber", 1.345), ("cauchy", "cauchy", 1.0)):
        out = SM.smooth(shapes, contact, R[0], t[0], 50.0, pads=(slip, sigma),
                        config=_exact_config(kernel=kernel, huber_k=k, node_sigma=ns))
        err[name] = np.abs(out.nodes - truth).max()
    assert err["huber"] < 0.5 * err["gaussian"]  # bounded influence
    assert err["cauchy"] < 0.3 * err["gaussian"]  # vanishing influence
    # the contact probability scales a pad factor's weight: a doubtful slipping pad costs less
    doubtful = contact.copy()
    doubtful[idx[1:], liar] = 0.2
    for k in range(1, K):
        doubtful[idx[k - 1]:idx[k] + 1, liar[k - 1]] = np.minimum(doubtful[idx[k - 1]:idx[k] + 1, liar[k - 1]], 0.2)
    out = SM.smooth(shapes, doubtful, R[0], t[0], 50.0, pads=(slip, sigma), config=_exact_config(huber_k=1e9, node_sigma=ns))
    assert np.abs(out.nodes - truth).max() < 0.5 * err["gaussian"]


def test_gyro_yaw_factor_follows_a_known_rotation():
    """Rigid robot turning about world z, no anchors: only the gyro (through its yaw factor) sees the turn."""
    rest = frames.rest_shape()
    U, T, rate = 5, 501, 50.0
    shapes = np.broadcast_to(rest, (T, U, 12, 3)).copy()
    R0, t0 = O.chain_poses(shapes[0], {0: (np.eye(3), np.zeros(3))})
    # lay the robot horizontal: unit axis (z) along world x
    lay = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    R0 = np.einsum("ij,ujk->uik", lay, R0)
    t0 = t0 @ lay.T
    w = np.radians(3.0)  # rad/s about world z: 30 deg in 10 s
    time = np.arange(T) / rate
    Rz = np.stack([np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) for a in w * time])
    R = np.einsum("tij,ujk->tuik", Rz, R0)
    t = np.einsum("tij,uj->tui", Rz, t0)
    from simdata.t6 import IMU_STRUT, STRUT_NAMES, STRUTS

    a, b = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
    mount = np.stack([frames.imu_axes(s[a], s[b], np.zeros(3), np.array([0.0, 0.0, 1.0])) for s in shapes[0]])
    Rs = np.einsum("tuij,ujk->tuik", R, mount)  # sensor -> world
    gyro = np.einsum("tuji,j->tui", Rs, [0.0, 0.0, w])
    accel = np.einsum("tuji,j->tui", Rs, [0.0, 0.0, 9.80665])
    none = np.zeros((T, U))
    cfg = SM.SmootherConfig(use_gyro=True, map_factors=False, imu_chain=False)  # the chain would see it too

    def yaw_error(out):  # deg, of the middle unit at the end
        return np.degrees(SM._rot_log(out.R[-1, 2] @ R[-1, 2].T)[2])

    out = SM.smooth(shapes, none, R[0], t[0], rate, gyro=gyro, accel=accel, config=cfg)
    # 30 deg turn: the spin states and the constant-pose prior take a few degrees, the rest is seen
    assert abs(yaw_error(out)) < 5.0
    tilt_only = SM.smooth(shapes, none, R[0], t[0], rate, gyro=gyro, accel=accel,
                          config=dataclasses.replace(cfg, use_gyro=False))
    assert abs(yaw_error(tilt_only)) > 20.0  # without the gyro the turn is not seen


@pytest.mark.parametrize("segment_s", [30.0, 1.0])
def test_imu_chain_sees_a_slide_that_the_pads_miss(segment_s):
    """A rigid robot lets go and slides 100 mm in 0.5 s (a fall's speed, 0.4 m/s at its peak), then
    grips again: only the constant-pose prior guesses the slide, the IMU saw it.  With 1 s segments
    the chain's velocities and biases are handed on through their marginals, as the poses are (a
    segment starts as the slide does: some of it is lost there).  The chain's constant-pose prior
    (``imu_free_sigma``, 50 mm) holds the slide back less than the 10 mm one without the chain."""
    from simdata.robot import GRAVITY
    from simdata.t6 import IMU_STRUT, STRUT_NAMES, STRUTS

    rest = frames.rest_shape()
    U, T, rate, D, W = 5, 301, 50.0, 0.1, 0.5
    shapes = np.broadcast_to(rest, (T, U, 12, 3)).copy()
    R0, t0 = O.chain_poses(shapes[0], {0: (np.eye(3), np.zeros(3))})
    lay = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # unit axis along world x
    R0 = np.einsum("ij,ujk->uik", lay, R0)
    t0 = t0 @ lay.T
    time = np.arange(T) / rate
    tau = np.clip((time - 2.0) / W, 0.0, 1.0)  # the slide from 2 s, smooth in velocity
    x = D * (tau - np.sin(2 * np.pi * tau) / (2 * np.pi))
    v = D / W * (1 - np.cos(2 * np.pi * tau)) * ((time > 2.0) & (time < 2.0 + W))
    R = np.broadcast_to(R0, (T, U, 3, 3)).copy()
    t = t0[None] + x[:, None, None] * np.array([1.0, 0.0, 0.0])
    a, b = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
    mount = np.stack([frames.imu_axes(s[a], s[b], np.zeros(3), np.array([0.0, 0.0, 1.0])) for s in shapes[0]])
    Rs = np.einsum("uij,ujk->uik", R0, mount)  # sensor -> world (no rotation)
    # what the IMU outputs per frame: the mean acceleration over the interval before it, minus gravity
    acc_w = np.zeros((T, 3))
    acc_w[1:, 0] = np.diff(v) * rate
    accel = np.einsum("uji,tj->tui", Rs, acc_w + np.array([0.0, 0.0, GRAVITY]))
    gyro = np.zeros((T, U, 3))
    held = np.ones((T, U))
    held[(time > 1.9) & (time < 2.0 + W + 0.1)] = 0.0  # the contact detector sees the grip go
    start = frames.to_world(shapes[0], R0, t0).mean(axis=(0, 1))
    moved = {}
    for chain, free in ((True, 0.05), (True, None), (False, None)):
        out = SM.smooth(shapes, held, R[0], t[0], rate, gyro=gyro, accel=accel,
                        config=SM.SmootherConfig(map_factors=False, imu_chain=chain, segment_s=segment_s,
                                                 imu_free_sigma=free))
        moved[chain, free] = float(out.nodes[-1].mean(axis=(0, 1))[0] - start[0])
    # the chain follows the slide: 99.96 mm of 100 (99.8 with a segment boundary at the slide's start);
    # with the 10 mm prior 99.0 (95.0)
    assert abs(moved[True, 0.05] - D) < 0.01 * D
    assert moved[True, None] < moved[True, 0.05] - 0.0005
    assert moved[False, None] < 0.1 * D  # without it the constant-pose prior holds the robot back


def test_chain_preintegration_follows_the_simulated_imu():
    """GTSAM's preintegration of the simulator's true IMU, as the chain feeds it, follows the sites
    MuJoCo moved; fed the mid-period force unrotated it does not."""
    import gtsam
    import mujoco

    from simdata import gait, worlds
    from simdata import robot as RB
    from simdata.sim import Simulation

    sim = Simulation(worlds.make_world("pipe", seed=3), gait.TravellingWave(5, 0.6, 0.1, reverse=True),
                     RB.RobotConfig(bumper_nodes=RB.VERTICAL_BUMPERS), settle=0.5)
    sim.advance(1.0)
    rb, d = sim.robot, sim.data
    rb.imu()
    _, q0, v0 = rb._imu_state()
    p0 = d.qpos[rb.idx.imu_qpos[:, None] + np.arange(3)].copy()
    dt, n = 0.02, 100
    gyro, accel = np.zeros((n, 5, 3)), np.zeros((n, 5, 3))
    for k in range(n):
        sim.advance(dt)
        gyro[k], accel[k] = rb.imu()
    p1 = d.qpos[rb.idx.imu_qpos[:, None] + np.arange(3)]
    params = gtsam.PreintegrationParams.MakeSharedU(RB.GRAVITY)
    for M in ("gyroscope", "accelerometer", "integration"):
        getattr(params, f"set{M.capitalize()}Covariance")(np.eye(3) * 1e-8)

    def end_error(acc):
        err = []
        for u in range(5):
            pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
            for k in range(n):
                pim.integrateMeasurement(acc[k, u], gyro[k, u], dt)
            Rm = np.zeros(9)
            mujoco.mju_quat2Mat(Rm, q0[u])
            start = gtsam.NavState(gtsam.Pose3(gtsam.Rot3(Rm.reshape(3, 3)), p0[u]), v0[u])
            err.append(np.linalg.norm(pim.predict(start, gtsam.imuBias.ConstantBias()).position() - p1[u]))
        return max(err)

    assert np.linalg.norm(p1 - p0, axis=1).max() > 5e-3  # it crawled
    fixed, raw = end_error(SM._to_step_start(accel, gyro, dt)), end_error(accel)
    assert fixed < 3e-3, fixed
    assert raw > 2 * fixed, (raw, fixed)


@pytest.fixture(scope="module")
def crawl():
    """A 16 s real crawl between 200 mm walls with default sensors."""
    from simdata import gait, worlds
    from simdata.record import record

    ep = record(worlds.make_world("walls", seed=11, spacing=0.20), gait.TravellingWave(5, 0.6, 0.2, reverse=True),
                duration=16.0, rate=50.0, rng=np.random.default_rng(0))
    return {k: np.asarray(v) for k, v in ep.arrays.items()}


def test_learned_models_run_in_the_streaming_smoother_on_a_real_crawl(crawl):
    from mapping import metrics as M
    from mapping.contact_detect import load_default_detector

    c = {k: np.asarray(v, dtype=float) for k, v in crawl.items() if np.asarray(v).dtype.kind == "f"}
    shapes, R, t = c["nodes/unit"], c["pose/rotation"], c["pose/translation"]
    T = len(shapes)
    idx = SM.keyframes(T, 50.0)
    imu = (c["imu/gyro"], c["imu/accel"])
    pads = MO.load_motion(sensors="all", target="pad").predict(c["thread/reading"], c["valves"], idx, *imu)
    motion = MO.load_motion(sensors="all", target="motion").predict(c["thread/reading"], c["valves"], idx, *imu)
    p = load_default_detector()(c["thread/reading"], c["valves"], 50.0, c["imu/gyro"], c["imu/accel"])
    seen = []
    out = SM.smooth(shapes, p, R[0], t[0], 50.0, gyro=imu[0], accel=imu[1], pads=pads, motion=motion,
                    progress=seen.append)
    assert np.all(np.isfinite(out.nodes)) and len(seen) >= 10 and seen[-1] == 1.0  # one iSAM2 update per second
    truth = c["nodes/world"].reshape(T, -1, 3).mean(axis=1)
    chain = O.run_odometry(shapes, O.grip_from_valves(c["valves"]), R[0], t[0], anchor="lsq")
    ate = {name: M.score_trajectory(o.nodes.reshape(T, -1, 3).mean(axis=1), truth)["ate"]
           for name, o in (("smoother", out), ("chain", chain))}
    assert ate["smoother"] < ate["chain"]
    with pytest.raises(ValueError, match="motion must be"):
        SM.smooth(shapes, p, R[0], t[0], 50.0, motion=(motion[0][:-1], motion[1][:-1]))
    # causal, as a streaming loop needs: an interval's prediction uses no later frame
    k = len(idx) // 2
    cut = idx[k] + 1
    early = MO.load_motion(sensors="all", target="pad").predict(c["thread/reading"][:cut], c["valves"][:cut], idx[:k + 1],
                                                              imu[0][:cut], imu[1][:cut])
    np.testing.assert_allclose(early[0], pads[0][:k], atol=1e-6)
    np.testing.assert_allclose(early[1], pads[1][:k], atol=1e-6)


def _random_signals(seed, T=120, U=5):
    """Readings, valves, gyro, accel of a random 50 Hz crawl and its keyframes (inputs of the learned models)."""
    rng = np.random.default_rng(seed)
    readings = 0.05 + 0.01 * rng.random((T, U, 24))
    valves = (rng.random((T, U, 2)) > 0.5).astype(float)
    gyro, accel = 0.01 * rng.standard_normal((T, U, 3)), np.tile([0.0, 0.0, 9.81], (T, U, 1))
    return readings, valves, gyro, accel, SM.keyframes(T, 50.0)


def test_learned_models_load_safely(tmp_path):
    U = 5
    readings, valves, gyro, accel, idx = _random_signals(0)
    for target in ("pad", "motion"):
        for sensors in ("all", "touch"):
            m = MO.load_motion(sensors=sensors, target=target)
            mu, sig = m.predict(readings, valves, idx, gyro, accel)
            assert mu.shape == sig.shape == (len(idx) - 1, U, 6)
            assert np.all(np.isfinite(mu)) and np.all(sig > 0)
    with pytest.raises(ValueError, match="IMU"):
        MO.load_motion(sensors="all", target="pad").predict(readings, valves, idx)
    # round trip, then a tampered weights file is refused with one line naming it
    m = MO.load_motion(sensors="touch", target="pad")
    m.save(tmp_path / "m")
    again = MO.load_motion(tmp_path / "m")
    np.testing.assert_array_equal(again.predict(readings, valves, idx)[0], m.predict(readings, valves, idx)[0])
    blob = bytearray((tmp_path / "m" / "model.safetensors").read_bytes())
    blob[-1] ^= 0xFF
    (tmp_path / "m" / "model.safetensors").write_bytes(bytes(blob))
    with pytest.raises(ValueError, match=r"model\.safetensors: checksum mismatch"):
        MO.load_motion(tmp_path / "m")
    with pytest.raises(FileNotFoundError, match="not a motion model folder"):
        MO.load_motion(tmp_path / "nothing")
    # pads for recognised shapes: the true-shape model's mean, the recognised-shape model's sigma
    for sensors in ("all", "touch"):
        imu = (gyro, accel) if sensors == "all" else (None, None)
        rec_model = MO.load_motion(sensors=sensors, target="pad", shapes="recognised")
        assert rec_model.config.shapes == "recognised"
        true_mu, true_sig = MO.predict_pads(readings, valves, idx, *imu, sensors=sensors)
        mu, sig = MO.predict_pads(readings, valves, idx, *imu, sensors=sensors, shapes="recognised")
        np.testing.assert_array_equal(mu, true_mu)
        np.testing.assert_array_equal(sig, rec_model.predict(readings, valves, idx, *imu)[1])
        assert not np.allclose(sig, true_sig)
    with pytest.raises(ValueError, match="shapes must be"):
        MO.predict_pads(readings, valves, idx, shapes="estimated")


def test_pad_model_ensemble_averages_its_members(tmp_path):
    """The shipped ``pad_all`` is an ensemble folder: mean of the members' means, rms of their sigmas."""
    import shutil

    U = 5
    readings, valves, gyro, accel, idx = _random_signals(2)
    ens = MO.load_motion(sensors="all", target="pad")
    assert isinstance(ens, MO.MotionEnsemble) and len(ens.members) == 3
    mus, sigs = ens.predict_members(readings, valves, idx, gyro, accel)
    assert mus.shape == sigs.shape == (3, len(idx) - 1, U, 6)
    assert not np.allclose(mus[0], mus[1])  # members of different training seeds
    mu, sig = ens.predict(readings, valves, idx, gyro, accel)
    np.testing.assert_allclose(mu, mus.mean(axis=0))
    np.testing.assert_allclose(sig, np.sqrt((sigs ** 2).mean(axis=0)))
    np.testing.assert_array_equal(MO.predict_pads(readings, valves, idx, gyro, accel)[0], mu)
    # a tampered member is refused with one line naming its file
    d = tmp_path / "pad_all"
    shutil.copytree(MO.MODEL_ROOT / "pad_all", d)
    w = d / MO.MEMBERS / "seed2" / "model.safetensors"
    blob = bytearray(w.read_bytes())
    blob[-1] ^= 0xFF
    w.write_bytes(bytes(blob))
    with pytest.raises(ValueError, match=r"seed2/model\.safetensors: checksum mismatch"):
        MO.load_motion(d)
    # a member of another architecture or input set is refused
    shutil.rmtree(d / MO.MEMBERS / "seed2")
    MO.load_motion(sensors="touch", target="pad").save(d / MO.MEMBERS / "touch")
    with pytest.raises(ValueError, match="members: ensemble members must share one MotionConfig"):
        MO.load_motion(d)


def test_neighbour_readings_feed_the_motion_model(tmp_path):
    """``neighbours``: each unit also reads the threads of the units before and after it (zero beyond the ends)."""
    rng = np.random.default_rng(1)
    T, U = 60, 5
    readings = 0.05 + 0.01 * rng.random((T, U, 24))
    valves = (rng.random((T, U, 2)) > 0.5).astype(float)
    idx = SM.keyframes(T, 50.0)
    a = MO.frame_features(readings, valves)
    b = MO.frame_features(readings, valves, neighbours=True)
    cfg = MO.MotionConfig(sensors="touch", target="pad", neighbours=True)
    assert b.shape == (T, U, cfg.n_features) and cfg.n_features == a.shape[-1] + 48
    r = (readings - 0.05) / 0.02
    np.testing.assert_allclose(b[:, 2, 30:54], r[:, 1], rtol=1e-6)
    np.testing.assert_allclose(b[:, 2, 54:78], r[:, 3], rtol=1e-6)
    assert not b[:, 0, 30:54].any() and not b[:, -1, 54:78].any()
    np.testing.assert_array_equal(np.delete(b, np.s_[30:78], axis=-1), a)
    # the flag travels with the saved model; a config without it (the older shipped models) reads False
    m = MO.MotionModel(cfg)
    m.save(tmp_path / "n")
    again = MO.load_motion(tmp_path / "n")
    assert again.config.neighbours
    np.testing.assert_array_equal(again.predict(readings, valves, idx)[0], m.predict(readings, valves, idx)[0])
    doc = json.loads((tmp_path / "n" / "config.json").read_text())
    del doc["neighbours"]
    (tmp_path / "n" / "config.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="weights do not match"):  # 78 inputs per step saved, 30 expected
        MO.load_motion(tmp_path / "n")


@pytest.mark.parametrize("slope", [0.0, 0.15])
def test_map_factors_cut_along_track_error_in_a_tube_of_varying_radius(slope):
    """A leader unit crawls through a cone-shaped tube; a trailing unit passes the same wall later,
    its along-track position 5 mm off.  Its pads must lie on the leader's wall: where the radius
    changes along the tube, that fixes the along-track position; in a straight tube it cannot."""
    import gtsam

    cfg = SM.SmootherConfig()
    rate, K, U = 50.0, 200, 2
    idx = np.arange(K) * 5
    lay = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # unit axis (z) along world x
    x = np.zeros((K, U))
    x[:, 1] = np.clip(np.arange(K) * 0.003, 0, 0.3)  # the leader passes first ...
    x[:, 0] = np.clip((np.arange(K) - 60) * 0.003, 0, 0.3)  # ... the trailing unit 6 s later
    rest = frames.rest_shape()
    S = np.broadcast_to(rest, (K, U, 12, 3)).copy()
    ang = np.arange(6) * np.pi / 3
    for j in range(K):
        for u in range(U):
            r = 0.08 + slope * x[j, u] - cfg.pad_reach  # pad node radius: its wall point is on the tube
            S[j, u][SM.WAIST_NODES] = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(6)], axis=1)
    Rk = np.broadcast_to(lay, (K, U, 3, 3)).copy()
    tk = np.zeros((K, U, 3))
    tk[..., 0] = x
    contact = np.ones((K, U))
    est = tk.copy()
    est[:, 0, 0] += 0.005  # the trailing unit's along-track error
    # one unbroken grip: the pad factors chain each unit, so no link to its own points ...
    assert not any(lk[1] == lk[3] for lk in SM.associate(S, contact, Rk, est, idx, rate, cfg))
    contact[170:173, 0] = 0.0  # ... until it lets go and grips again (it stopped at keyframe 160)
    every = SM.associate(S, contact, Rk, est, idx, rate, cfg)
    assert all(lk[0] > 172 and lk[2] < 170 for lk in every if lk[1] == lk[3])
    within = SM.associate(S, contact, Rk, est, idx, rate, dataclasses.replace(cfg, map_self_regrip=False))
    assert sum(lk[1] == lk[3] for lk in within) > sum(lk[1] == lk[3] for lk in every) > 0
    # the same map fed as it would stream (each sample added, then linked): the same links
    wmap, streamed = SM.WallMap(cfg), []
    wall, normal = SM.pad_wall_points(S, cfg.pad_reach)
    for j in SM.map_samples(K, cfg):
        for u in np.nonzero(contact[j] >= 0.5)[0]:
            grip = 1 + (j > 172 and u == 0)  # unit 0 let go at keyframes 170-172
            streamed += wmap.links([wmap.add(j, u, idx[j] / rate, wall[j, u], normal[j, u], Rk[j, u], est[j, u], grip)])
    assert len(streamed) == len(every) and {lk[:4] for lk in streamed} == {lk[:4] for lk in every}
    assert any(lk[1] == lk[3] for lk in every)  # a unit's own earlier pad points within 15 mm ...
    no_self = SM.associate(S, contact, Rk, est, idx, rate, dataclasses.replace(cfg, map_self_radius=0.0))
    assert not any(lk[1] == lk[3] for lk in no_self)  # ... are not linked with map_self_radius 0
    if slope:  # without the slope tilt every wall normal is radial: nothing along the tube
        flat = SM.associate(S, contact, Rk, est, idx, rate, dataclasses.replace(cfg, map_slope=False))
        moving = [lk for lk in every if lk[1] != lk[3] and 60 < lk[0] < 150]  # where both are parked, no slope is seen
        assert max(abs(lk[6][0]) for lk in flat) < 1e-9 < min(abs(lk[6][0]) for lk in moving)
    links = [lk for lk in every if lk[1] == 0 and lk[3] == 1 and 60 < lk[0] < 160]  # the trailing unit on the move
    assert len(links) > 50
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    tight = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    keys = set()
    for (ja, ua, jb, ub, p, q, n) in links:
        for j, u in ((ja, ua), (jb, ub)):
            k = j * U + u
            if k in keys:
                continue
            keys.add(k)
            pose = gtsam.Pose3(gtsam.Rot3(Rk[j, u]), est[j, u])
            values.insert(k, pose)
            # the leader is known; the trailing unit is free only along the tube (its unit z = world x)
            noise = tight if u == 1 else gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 1e-6), 1e-6, 1e-6, 0.02])
            graph.add(gtsam.PriorFactorPose3(k, pose, noise))
        graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, cfg.map_sigma), [ja * U + ua, jb * U + ub],
                                     SM._map_error(p, q, n)))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    err = [result.atPose3(j * U).translation()[0] - tk[j, 0, 0] for j in {lk[0] for lk in links}]
    if slope:
        assert np.abs(err).max() < 1e-3  # 5 mm -> under 1 mm
    else:
        assert np.abs(err).min() > 4e-3  # a straight tube says nothing along it


def test_pad_model_trains_on_recognised_shapes_and_refuses_a_bad_choice(tmp_path):
    """``mapping motion-train --shapes recognised``: the shipped recogniser's pad fits are the targets."""
    from mapping.cli import main as mapping_main
    from simdata.generate import GenerateConfig, generate_dataset

    data = tmp_path / "ds"
    generate_dataset(data, GenerateConfig(episodes=4, worlds=("cave", "pipe", "channel"), seed=28, duration=4.0,
                                          eval_duration=0.0, rate=50.0, random_start=False), workers=1)
    out = tmp_path / "pad_rec"
    assert mapping_main(["motion-train", "--data", str(data), "--out", str(out), "--target", "pad", "--sensors",
                         "touch", "--shapes", "recognised", "--epochs", "2"]) == 0
    m = MO.load_motion(out)
    assert m.config.shapes == "recognised" and m.config.target == "pad"
    report = json.loads((out / "train.json").read_text())
    assert report["shapes"] == "recognised" and report["n_train"] > 0 and np.isfinite(report["val_nll"])
    with pytest.raises(ValueError, match="shapes must be one of"):
        MO.MotionConfig(shapes="estimated")
    # the anchored intervals come from the detector given (default the shipped one): one that never fires trains nothing
    import torch
    from mapping.contact_detect import LearnedDetector

    never = LearnedDetector()
    with torch.no_grad():
        for p in never.net.parameters():
            p.zero_()
        never.net[-1].bias.fill_(-50.0)
    never.save(tmp_path / "never")
    assert mapping_main(["motion-train", "--data", str(data), "--out", str(tmp_path / "pad_never"), "--target", "pad",
                         "--sensors", "touch", "--epochs", "1", "--detector", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "pad_never").exists()
    assert json.loads((out / "config.json").read_text())["extra"]["detector"] == "shipped (touch)"  # the touch set's detector


def test_beta_nll_weights_the_mean_gradient_by_sigma():
    """beta-NLL (the pad models' training loss option): the mean's gradient is (mu - y) sigma**(2 beta - 2) / n."""
    import torch

    from mapping.motion import gaussian_nll

    sigma = np.array([0.1, 10.0])
    log_sigma, y = torch.log(torch.tensor(sigma)), torch.zeros(2, dtype=torch.float64)
    for beta in (0.0, 0.5, 1.0):
        mu = torch.ones(2, dtype=torch.float64, requires_grad=True)
        gaussian_nll(mu, log_sigma, y, beta).backward()
        np.testing.assert_allclose(mu.grad.numpy(), 0.5 * sigma ** (2 * beta - 2), rtol=1e-12)
    with pytest.raises(ValueError, match="beta"):
        MO.train_motion([], "/nonexistent", target="pad", beta=2.0)


def test_interval_contact_is_the_least_anchored_frame_of_each_interval():
    contact = np.array([[1.0, 0.0], [0.3, 1.0], [0.9, 1.0], [0.8, 0.4], [1.0, 1.0]])
    np.testing.assert_array_equal(SM.interval_contact(contact, np.array([0, 2, 4])), [[0.3, 0.0], [0.8, 0.4]])
    assert SM.interval_contact(contact, np.array([3])).shape == (0, 2)
