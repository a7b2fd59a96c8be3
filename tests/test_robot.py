"""The MuJoCo robot: the static model's laws, equilibria and rest state, joints, no warnings."""

import mujoco
import numpy as np
import pytest

from simdata import frames, robot as R, statics as S, t6
from simdata.materials import load_materials
from simdata.params import GEOMETRY, MPA, friction_variant


def warnings(data):
    return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(data.warning) if w.number}


def test_rest_thread_lengths_and_topology():
    rb = R.make_robot(R.RobotConfig(n_units=1, gravity=False))
    rb.step(300)
    lengths = rb.data.ten_length[rb.idx.thread_tendons[0]]
    assert np.max(np.abs(lengths - GEOMETRY.rest_thread_length)) < 0.5e-3
    np.testing.assert_allclose(t6.strut_lengths(rb.node_positions()[0]), GEOMETRY.strut_length, atol=1e-9)
    # muscle tendon length = 2L + the two threads of its triangle, as in the static model
    X = rb.node_positions()[0]
    np.testing.assert_allclose(rb.muscle_lengths()[0, 0], t6.muscle_route_lengths(X, 1), atol=1e-9)


def _site_force_to_qfrc(model, data, site_a, site_b, tension):
    """Generalised force of a tension pulling sites a and b together."""
    u = data.site_xpos[site_b] - data.site_xpos[site_a]
    u /= np.linalg.norm(u)
    out = np.zeros(model.nv)
    for site, sign in ((site_a, 1.0), (site_b, -1.0)):
        jac = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jac, None, site)
        out += sign * tension * jac.T @ u
    return out


@pytest.mark.parametrize("muscle_friction", ["factor", "coulomb"])
def test_forces_equal_material_laws(muscle_friction):
    """What MuJoCo applies (qfrc_spring, actuator_force) equals the static model's laws."""
    rb = R.make_robot(R.RobotConfig(n_units=1, gravity=False, muscle_friction=muscle_friction))
    rb.set_valves([[0, 1]])
    rb.step(400)
    mats = load_materials()
    rubber = mats.rubber.with_natural_length(GEOMETRY.natural_length)
    mujoco.mj_forward(rb.model, rb.data)
    lt = rb.data.ten_length[rb.idx.thread_tendons[0]]
    assert np.max(np.abs(rb.thread_tensions()[0] - rubber.force(lt))) < 0.01 * rubber.max_load
    expect = np.zeros(rb.model.nv)
    for j, (a, b) in enumerate(t6.THREADS):
        expect += _site_force_to_qfrc(rb.model, rb.data, rb.idx.node_sites[0, a], rb.idx.node_sites[0, b],
                                      rb.thread_tensions()[0, j])
    np.testing.assert_allclose(rb.data.qfrc_spring, expect, atol=1e-9)
    # over the whole measured range, not just where this unit happens to sit
    grid = np.linspace(GEOMETRY.natural_length * 0.5, GEOMETRY.natural_length * rubber.max_stretch, 300)
    dx = np.maximum(grid - rubber.natural_length, 0)
    k1, k2, k3 = rb.thread_coef
    assert np.max(np.abs(dx * (k1 + dx * (k2 + dx * k3)) - rubber.force(grid))) < 0.01 * rubber.max_load
    # muscles: Eq. 10 at the current pressure; the bend friction is Coulomb along the muscle, so
    # the structure feels c T while it shortens and T / c while it is pulled out
    lm = rb.muscle_lengths()[0]
    law = mats.muscle.force(lm, rb.muscle_rest_length, rb.pressure[0][:, None])
    assert rb.pressure[0, 1] > 0.3 * MPA
    np.testing.assert_allclose(rb.muscle_tensions()[0], law, rtol=0.01, atol=1e-3)
    c = friction_variant("calibrated").capstan_factor
    applied = -rb.data.actuator_force[rb.idx.muscle_actuators[0]]
    loss = rb.model.tendon_frictionloss[rb.idx.muscle_tendons[0]]
    if muscle_friction == "coulomb":
        np.testing.assert_allclose(applied - loss, c * law, rtol=0.01, atol=1e-3)  # shortening limit
        np.testing.assert_allclose(applied + loss, law / c, rtol=0.01, atol=1e-3)  # pulled-out limit
    else:
        np.testing.assert_allclose(applied, c * law, rtol=0.01, atol=1e-3)
        assert np.all(loss == 0)


@pytest.mark.parametrize("variant", ["calibrated", "frictionless"])
@pytest.mark.parametrize("pattern", [1, 2])
def test_single_unit_settles_to_static_model(pattern, variant):
    rb = R.make_robot(R.RobotConfig(n_units=1, gravity=False, variant=variant))
    valves = np.zeros((1, 2))
    valves[0, pattern - 1] = 1
    rb.set_valves(valves)
    rb.step(3000)
    assert not warnings(rb.data)
    shape = frames.to_unit_frame(rb.node_positions()[0])
    ax, rad = S.plate_lengths(shape)
    ax0, rad0 = S.plate_lengths(frames.rest_shape())
    eq = S.deformation_at(load_materials(), friction_variant(variant), pattern, 0.4 * MPA)
    if eq.terminated_by_contact:
        # both stop where two struts come within 15 mm (MuJoCo's strut-stop capsules)
        assert t6.min_strut_distance(rb.node_positions()[0]) == pytest.approx(GEOMETRY.contact_distance, abs=1e-3)
    assert ax / ax0 == pytest.approx(eq.axial_ratio, abs=0.03)
    assert rad / rad0 == pytest.approx(eq.radial_ratio, abs=0.03)


def test_five_unit_robot_steps_and_joints_hold():
    rb = R.make_robot(R.RobotConfig(gravity=False))
    assert rb.model.nbody == 1 + 30 and rb.model.ntendon == 5 * 36 and rb.model.neq == 12
    valves = np.zeros((5, 2))
    valves[::2, 0] = 1
    valves[1::2, 1] = 1
    rb.set_valves(valves)
    rb.step(1000)
    assert not warnings(rb.data)
    X = rb.node_positions()
    gaps = [np.linalg.norm(X[k, top] - X[k + 1, bot]) for k in range(4) for top, bot in zip(R.TOP, R.BOTTOM)]
    assert max(gaps) < 0.5e-3
    assert np.all(np.isfinite(rb.data.qpos))


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="unknown bumper node"):
        R.RobotConfig(bumper_nodes=("Z9^9",))
    with pytest.raises(ValueError, match="unknown model variant"):
        R.RobotConfig(variant="sticky")


def test_imu_reads_gravity_and_a_known_rotation():
    """Each unit's IMU signals (from the IMU strut's joint state, ``Robot.imu``), through the default IMU model."""
    import mujoco

    from simdata.robot import make_robot
    from simdata.sensors import imu_model

    imu = imu_model("default")
    sd_g, sd_a = imu.noise_sd(50.0)
    # at rest with gravity off, then spun rigidly about world z at 1 rad/s
    robot = make_robot(R.RobotConfig(n_units=2, gravity=False))
    m, d = robot.model, robot.data
    robot.step(40)
    robot.imu()
    robot.step(8)
    g, a = robot.imu()
    assert np.abs(g).max() < 1e-3 and np.abs(a).max() < 0.05
    w = np.array([0.0, 0.0, 1.0])
    c = d.xipos[robot.idx.strut_bodies.ravel()].mean(axis=0)
    for b in robot.idx.strut_bodies.ravel():
        dof = m.jnt_dofadr[m.body_jntadr[b]]
        d.qvel[dof:dof + 3] = np.cross(w, d.xpos[b] - c)
        d.qvel[dof + 3:dof + 6] = d.xmat[b].reshape(3, 3).T @ w  # free-joint angular velocity is local
    mujoco.mj_forward(m, d)
    robot.imu()
    robot.step(2)
    g, _ = robot.imu()
    Rs = d.site_xmat[robot.idx.imu_sites].reshape(-1, 3, 3)
    np.testing.assert_allclose(g, np.einsum("kji,j->ki", Rs, w), atol=0.02)
    noisy, _ = imu.apply(g[None], np.zeros((1, 2, 3)), 50.0, np.random.default_rng(0))
    np.testing.assert_allclose(noisy[0], g, atol=3 * imu.gyro_bias + 5 * sd_g)
    # held still between walls under gravity: the accelerometer reads 1 g upward (specific force)
    from simdata import worlds
    from simdata.sim import Simulation

    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.2), lambda t: np.tile([1.0, 0.0], (5, 1)), settle=1.0)
    sim.advance(0.5)
    sim.robot.imu()
    sim.advance(0.5)
    _, a = sim.robot.imu()
    Rs = sim.data.site_xmat[sim.robot.idx.imu_sites].reshape(-1, 3, 3)
    up = np.einsum("kij,kj->ki", Rs, a)
    np.testing.assert_allclose(up, np.broadcast_to([0, 0, 9.81], up.shape), atol=0.2)


def _quat_mat(q):
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def _rotvec_mat(rv):
    q = np.zeros(4)
    th = np.linalg.norm(rv)
    mujoco.mju_axisAngle2Quat(q, rv / th if th > 0 else np.array([1.0, 0, 0]), th)
    return _quat_mat(q)


def test_integrated_imu_reproduces_the_crawl():
    """Strapdown integration of the true IMU signals follows the sites MuJoCo moved.

    MuJoCo's own accelerometer (the forward pass's qacc) failed this: under implicitfast with
    the threads' damping this same integration of it erred 136-527 mm per unit (the tree at 137eb41).
    """
    from simdata import gait, worlds
    from simdata.sim import Simulation

    rc = R.RobotConfig(bumper_nodes=R.VERTICAL_BUMPERS)
    sim = Simulation(worlds.make_world("pipe", seed=3), gait.TravellingWave(5, 0.6, 0.1, reverse=True), rc, settle=0.5)
    sim.advance(1.0)
    rb, d = sim.robot, sim.data
    rb.imu()
    _, q0, v0 = rb._imu_state()
    pos = lambda: d.qpos[rb.idx.imu_qpos[:, None] + np.arange(3)].copy()
    p_start = pos()
    Rw = [_quat_mat(q) for q in q0]
    v, p = v0.copy(), np.zeros((5, 3))
    dt = 0.02
    for _ in range(100):
        sim.advance(dt)
        gyro, accel = rb.imu()
        for u in range(5):
            rv = gyro[u] * dt
            a = _rotvec_mat(0.5 * rv) @ accel[u]  # the reading is in the mid-interval attitude
            aw = Rw[u] @ a + rb.model.opt.gravity
            p[u] += v[u] * dt + 0.5 * aw * dt * dt
            v[u] += aw * dt
            Rw[u] = Rw[u] @ _rotvec_mat(rv)
    moved = np.linalg.norm(pos() - p_start, axis=1)
    err = np.linalg.norm(p - (pos() - p_start), axis=1)
    assert moved.max() > 5e-3  # it crawled
    assert err.max() < 2e-3, (err, moved)
    _, q1, _ = rb._imu_state()
    for u in range(5):
        assert np.degrees(np.arccos(np.clip((np.trace(Rw[u].T @ _quat_mat(q1[u])) - 1) / 2, -1, 1))) < 0.1
