"""The locomotion experiments' machinery: one short real run per kind, findings, JSON, plots, MP4."""

import json

import pytest

from simdata import locomotion as L


def test_plan_covers_every_scenario_and_rejects_unknown():
    full = L.plan(quick=False)
    assert {r.scenario for r in full} == set(L.SCENARIOS)
    assert len([r for r in full if r.scenario == "spacing"]) == 10  # 150-240 mm in 10 mm steps
    assert len([r for r in full if r.scenario == "frequency"]) == 21  # 7 ΔT x 3 Δt
    assert all(r.duration == 100.0 for r in full if r.scenario == "spacing")  # ten cycles at ΔT 2.0 s
    with pytest.raises(ValueError, match="unknown scenario"):
        L.plan(scenarios=("moonwalk",))


def test_short_runs_write_json_plots_and_video(tmp_path):
    runs = [L.Run("spacing", "spacing_200mm", "walls", {"spacing": 0.2, "length": 1.0}, 0.5, 0.2, 4.0, video=True),
            L.Run("frequency", "frequency_dT0.5_dt0.2", "walls", {"spacing": 0.21, "length": 1.0}, 0.5, 0.2, 4.0)]
    records = [L.run_one(runs[0], tmp_path / "spacing.mp4"), L.run_one(runs[1])]
    for r in records:
        assert r.get("error") is None
        for key in ("scenario", "parameters", "speed_mm_s", "distance_mm", "stalled", "slipped", "fell"):
            assert key in r
    assert records[0]["distance_mm"] > 5  # it crawls forward on its own muscles
    assert (tmp_path / "spacing.mp4").stat().st_size > 10_000
    doc = {"runs": records, "findings": L.findings(records)}
    json.dumps(doc, allow_nan=False)
    from simdata.plots import locomotion_figures

    written = locomotion_figures(doc, tmp_path)
    assert all(p.stat().st_size > 5_000 for p in written) and len(written) == 3


def test_vertical_pipe_grip_holds_still_and_the_gait_climbs_without_gravity():
    """The measured budget of the vertical climb (``docs/robot.md``, "Vertical climb").

    The paper's climb (210 mm pipe, six pads, ΔT 1.0 s, Δt 0.2 s) is not reproduced: the robot
    loses its height at the hand-overs.  What the note rests on is pinned here: all five units on
    Pattern 1 squeeze the wall with far more friction than the robot weighs and hold it still
    against gravity, and the same gait climbs the pipe once gravity is off.
    """
    import numpy as np

    from simdata import worlds
    from simdata.gait import TravellingWave
    from simdata.robot import GRAVITY, VERTICAL_BUMPERS, RobotConfig
    from simdata.sim import Simulation

    pipe = worlds.make_world("vertical", diameter=0.21, length=1.2)
    cfg = RobotConfig(bumper_nodes=VERTICAL_BUMPERS)
    grip = np.tile([1.0, 0.0], (cfg.n_units, 1))
    hold = Simulation(pipe, lambda t: grip, cfg, start_s=0.0)
    z0 = hold.centroid()[2]
    hold.advance(2.0)
    squeeze = hold.contact_truth()["unit_force"]
    assert cfg.bumper_friction * squeeze.sum() > 2.0 * GRAVITY * cfg.total_mass  # measured 17.6 N vs 3.9 N
    assert abs(hold.centroid()[2] - z0) < 3e-3  # measured -0.5 mm in 2 s
    free = Simulation(pipe, TravellingWave(cfg.n_units, 1.0, 0.2, reverse=True),
                      RobotConfig(bumper_nodes=VERTICAL_BUMPERS, gravity=False), start_s=0.0)
    free.advance(5.0)
    assert free.progress() - free.start_progress > 0.03  # measured +164 mm in 15 s
