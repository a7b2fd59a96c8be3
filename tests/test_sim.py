"""The episode runner over every registered world: builds, steps, no warnings, deterministic, clear errors."""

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
