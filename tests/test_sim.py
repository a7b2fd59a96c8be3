"""The episode runner over every registered world: builds, steps, no warnings, deterministic, clear errors."""

import mujoco
import numpy as np
import pytest

from simdata import gait, worlds
from simdata.robot import RobotConfig
from simdata.sim import Simulation, SimulationDiverged

WAVE = gait.TravellingWave(5, period=0.5, delay=0.2, reverse=True)


@pytest.mark.parametrize("name", sorted(worlds.WORLDS))
def test_every_world_builds_and_steps_one_second_without_warnings(name):
    world = worlds.make_world(name, seed=7)
    sim = Simulation(world, WAVE, settle=0.5)
    sim.advance(1.0)  # raises SimulationDiverged on any MuJoCo warning or non-finite state
    assert sim.time == pytest.approx(1.0, abs=0.01)
    assert not any(w.number for w in sim.data.warning)
    X = sim.nodes()
    assert X.shape == (5, 12, 3) and np.all(np.isfinite(X))
    # the robot starts inside the passage and stays there
    q = world.nearest_centerline(X.reshape(-1, 3))
    assert np.all(q.distance < q.radius + 0.03)


def test_same_seed_same_world_and_trajectory():
    runs = []
    for _ in range(2):
        sim = Simulation(worlds.make_world("cave", seed=11), WAVE, settle=0.5)
        sim.advance(0.5)
        runs.append(sim.data.qpos.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    other = Simulation(worlds.make_world("cave", seed=12), WAVE, settle=0.5)
    other.advance(0.5)
    assert not np.array_equal(other.data.qpos, runs[0])


def test_divergence_names_world_and_seed():
    sim = Simulation(worlds.make_world("pipe", seed=5), WAVE, settle=0.2)
    sim.data.qvel[:] = np.nan
    with pytest.raises(SimulationDiverged, match=r"world 'pipe' seed 5 at t = .*(warning|non-finite)"):
        sim.advance(0.05)


def test_check_names_non_finite_state_and_absurd_speed():
    """The per-frame check (MuJoCo norms, no numpy) catches a NaN in either vector and a blown-up speed."""
    sim = Simulation(worlds.make_world("walls", seed=0), WAVE, settle=0.2)
    sim.check()
    q = sim.data.qpos[3]
    sim.data.qpos[3] = np.inf
    with pytest.raises(SimulationDiverged, match="non-finite state"):
        sim.check()
    sim.data.qpos[3] = q
    sim.data.qvel[7] = 5e3
    with pytest.raises(SimulationDiverged, match="speed above"):
        sim.check()


def test_contact_reads_leave_mujoco_buffers_alone():
    """The per-frame contact state holds views where it can; it must never write into them."""
    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.19), WAVE, settle=0.5)
    for _ in range(10):
        sim.advance(0.05)
        frame, pos = sim.data.contact.frame.copy(), sim.data.contact.pos.copy()
        sim._state_key = None  # rebuild from MuJoCo
        sim.contact_truth(), sim.contacts(), sim.sanity_figures()
        np.testing.assert_array_equal(sim.data.contact.frame, frame)
        np.testing.assert_array_equal(sim.data.contact.pos, pos)


def test_guard_table_completes_to_the_full_one():
    """The guard builds only the sanity part of the contact table; readers complete it to exactly
    what a fresh full build gives."""
    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.19), WAVE, settle=0.5)
    for _ in range(5):
        sim.advance(0.05)  # ends with check(): the sanity figures only
        assert "_todo" in sim._state and "normal" not in sim._state
        lazy = sim.contact_truth(), sim.contacts(), sim.sanity_figures()
        sim._state_key = None
        full = sim.contact_truth(), sim.contacts(), sim.sanity_figures()
        for a, b in zip(lazy[:2], full[:2]):
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
        assert lazy[2][0] == full[2][0]
        np.testing.assert_array_equal(lazy[2][1], full[2][1])


def test_contacts_and_grip_between_walls():
    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.20), WAVE, settle=0.5)
    sim.advance(0.5)
    c = sim.contacts()
    assert len(c["force"]) > 0 and np.all(c["force"] >= 0)
    np.testing.assert_allclose(np.linalg.norm(c["normal"], axis=1), 1.0, atol=1e-9)
    side = np.abs(c["normal"][:, 1]) > 0.9  # wall contacts push along y, into the robot
    assert np.all(np.sign(c["normal"][side, 1]) == -np.sign(c["pos"][side, 1]))
    assert set(np.unique(c["unit"])) <= set(range(5))
    assert sim.gripping_units().sum() >= 2  # gripping units press both walls


def test_bad_schedule_shape_is_rejected():
    sim = Simulation(worlds.make_world("walls", seed=0), lambda t: np.zeros((4, 2)), RobotConfig(), settle=0.1)
    with pytest.raises(ValueError, match="valves must have shape"):
        sim.advance(0.1)


# --- issue 10: creep-free grip, safe placement, sanity guard, contact truth -----------------------

GRIP = staticmethod(lambda t: np.tile([1.0, 0.0], (5, 1)))


def test_gripping_robot_does_not_creep_under_sub_coulomb_load():
    """All units grip 200 mm walls; 0.5 N axial (wall + floor mu*N is 5-6 N): it must hold."""
    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.20), GRIP, settle=1.0)
    sim.advance(0.5)
    assert sim.gripping_units().sum() >= 4
    bodies = sim.robot.idx.strut_bodies.ravel()
    sim.data.xfrc_applied[bodies, 0] = 0.5 / len(bodies)
    sim.advance(1.0)  # load transient
    x0 = sim.centroid()[0]
    sim.advance(2.0)
    creep = abs(sim.centroid()[0] - x0) / 2.0
    assert creep < 0.05e-3, f"creep {1000 * creep:.3f} mm/s"


def test_struts_do_not_spin_about_their_axes():
    """The strut spin is a null mode of the model; the torsional hold keeps it physical."""
    import mujoco

    sim = Simulation(worlds.make_world("cave", seed=0), WAVE, settle=0.5)
    m, d = sim.model, sim.data
    worst = 0.0
    for _ in range(20):
        sim.advance(0.05)
        for b in sim.robot.idx.strut_bodies.ravel():
            v = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, int(b), v, 0)
            worst = max(worst, abs(v[:3] @ d.xmat[b].reshape(3, 3)[:, 2]))
    assert worst < 5.0  # rad/s; without the hold the struts spun at 27-120 rad/s


@pytest.mark.parametrize("name", sorted(worlds.WORLDS))
def test_placement_is_clear_of_the_walls_over_seeds_and_starts(name, monkeypatch):
    """Each start the generator can draw, tried alone: the settled robot is placed clear, or refused."""
    from simdata import sim as sim_mod

    seen = []
    real = sim_mod.Simulation._choose_start

    def spy(self, candidates):
        squeeze = real(self, candidates)
        seen.append((self.clearance(), squeeze, self.world.kind))
        return squeeze

    monkeypatch.setattr(sim_mod.Simulation, "_choose_start", spy)
    rng = np.random.default_rng(3)
    placed = refused = 0
    for seed in (1, 2, 3):
        world = worlds.make_world(name, seed=seed)
        hi = max(worlds.DEFAULT_START_S, world.length - 0.9)
        for s in rng.uniform(worlds.DEFAULT_START_S, hi, size=3):
            try:  # one candidate per Simulation, so every drawn start is judged, not only the first that fits
                sim = Simulation(world, lambda t: np.zeros((5, 2)), settle=0.5, start_s=float(s))
            except sim_mod.PlacementError as exc:
                assert "no safe start" in str(exc) and f"seed {seed}" in str(exc)
                refused += 1
                continue
            placed += 1
            pen, force = sim.sanity_figures()
            assert pen < 1.5e-3 and force.max() < sim_mod.MAX_UNIT_FORCE, (seed, s)
    assert placed >= 1, f"none of 9 starts fitted ({refused} refused)"  # caves: 2 of these 9 fit
    assert len(seen) == placed
    for gap, squeeze, kind in seen:
        if squeeze:  # only box walls narrower than the settled robot, never tiles
            assert kind == "open" and gap > -sim_mod.MAX_SQUEEZE
        else:
            assert gap >= sim_mod.PLACEMENT_CLEARANCE


@pytest.mark.parametrize("name,seed", [("cave", 0), ("pipe", 5)])
def test_crawl_contacts_lie_on_the_truth_mesh(name, seed):
    """The worlds contract with the project's own physics (3.33 ms, noslip, sleep, refsafe off, six pads)."""
    import trimesh

    from simdata.robot import VERTICAL_BUMPERS

    world = worlds.make_world(name, seed=seed)
    sim = Simulation(world, WAVE, RobotConfig(bumper_nodes=VERTICAL_BUMPERS), settle=0.5)
    truth = world.truth_mesh(include_floor=True)
    pos = []
    for _ in range(10):
        sim.advance(0.1)
        pos.append(sim.contacts()["pos"])
    pos = np.concatenate(pos)
    assert len(pos) > 20  # the pads press the walls
    _, dist, _ = trimesh.proximity.closest_point(truth, pos)
    assert dist.max() < 0.5e-3  # measured 0.18 mm in the cave: half the penetration


def test_start_inside_a_bend_is_redrawn_not_jammed(caplog):
    """A start in the cave's tight bend (where the old runner jammed at 260-742 N) is rejected, the next is used."""
    import logging

    world = worlds.make_world("cave", seed=0)
    with caplog.at_level(logging.INFO, logger="simdata.sim"):
        sim = Simulation(world, lambda t: np.zeros((5, 2)), settle=1.0, start_s=[1.2, 1.95, 0.05])
    assert "rejected" in caplog.text
    assert sim.start_s == pytest.approx(0.05)
    assert sim.sanity_figures()[1].max() < 20.0


def test_sanity_guard_rejects_a_deliberately_jammed_start(monkeypatch):
    from simdata import sim as sim_mod

    monkeypatch.setattr(sim_mod, "PLACEMENT_CLEARANCE", -1.0)  # switch the placement check off
    with pytest.raises(SimulationDiverged, match=r"world 'cave' seed 0 at t = .*physically implausible contact"):
        Simulation(worlds.make_world("cave", seed=0), lambda t: np.zeros((5, 2)), settle=0.3, start_s=1.2)


def test_contact_truth_agrees_with_mujoco_on_a_frame():
    import mujoco

    sim = Simulation(worlds.make_world("walls", seed=0, spacing=0.19), WAVE, settle=0.5)
    sim.advance(0.7)
    ct = sim.contact_truth()
    m, d = sim.model, sim.data
    force = np.zeros(5)
    slip_num = np.zeros(5)
    sides = {k: [] for k in range(5)}
    for i in range(d.ncon):
        c = d.contact[i]
        u = sim.unit_of_geom[c.geom]
        if (u >= 0).sum() != 1 or sim.is_floor[c.geom].any():
            continue
        r = int(np.flatnonzero(u >= 0)[0])
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        k = int(u[r])
        force[k] += f6[0]
        n = c.frame[:3] * (-1.0 if r == 0 else 1.0)
        if f6[0] > 0.05:
            sides[k].append(n)
        g = int(c.geom[r])  # independent route: geom-centred velocity, shifted to the contact point
        v = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_GEOM, g, v, 0)
        lin = v[3:] + np.cross(v[:3], c.pos - d.geom_xpos[g])
        slip_num[k] += f6[0] * np.linalg.norm(lin - (lin @ n) * n)
    assert force.sum() > 0.5
    np.testing.assert_allclose(ct["unit_force"], force, rtol=1e-6, atol=1e-9)
    expect_slip = np.divide(slip_num, force, out=np.zeros(5), where=force > 0)
    np.testing.assert_allclose(ct["pad_slip"], expect_slip, rtol=1e-6, atol=1e-9)
    for k in range(5):
        nk = np.array(sides[k])
        assert ct["bilateral"][k] == (len(nk) >= 2 and np.min(nk @ nk.T) < -0.5)
    assert np.all(ct["penetration"] >= 0) and ct["penetration"].max() < 3e-3


def test_lookahead_and_batch_schedule_change_nothing():
    """The batched schedule, the planned pressures and gains and a sleeping static world are pure speed:
    the same state, bit for bit, as a plain per-period schedule, over advances of mixed lengths."""
    states = []
    for schedule in (WAVE, lambda t: WAVE(t)):  # the lambda has no batch: no lookahead, no plan reuse
        sim = Simulation(worlds.make_world("walls", seed=3), schedule, settle=0.5)
        for duration in (0.02, 0.1, 0.04, 0.5, 0.0066, 0.02):
            sim.advance(duration)
        states.append((sim.data.qpos.copy(), sim.robot.pressure.copy(), sim.model.actuator_gainprm.copy()))
    for a, b in zip(*states):
        np.testing.assert_array_equal(a, b)
    assert sim.model.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
    assert sim.data.ntree_awake == sim.model.ntree  # the robot never sleeps


def test_batch_schedule_equals_calls():
    times = np.linspace(-0.5, 7.0, 997)
    for wave in (WAVE, gait.TravellingWave(5, 1.0, 0.0), gait.TravellingWave(3, 0.3, 0.2, reverse=True)):
        np.testing.assert_array_equal(wave.batch(times), np.array([wave(t) for t in times]))
