"""Locomotion from muscles and friction alone: a short crawl between 200 mm walls moves forward."""

import mujoco
import numpy as np
import pytest

from simdata import gait, robot as R, worlds


def test_gait_schedule_fig15():
    g = gait.TravellingWave(5, period=1.0, delay=0.2)
    v = g(0.5)
    assert v[0].tolist() == [0, 1] and all(v[k].tolist() == [1, 0] for k in range(1, 5))
    assert g(1.1)[0].tolist() == [0, 1] and g(1.1)[1].tolist() == [0, 1]  # re-grip delayed by Δt
    assert g(1.3)[0].tolist() == [1, 0]
    fast = gait.TravellingWave(5, period=0.2, delay=0.4)  # the paper's ΔT 0.2 s, Δt 0.4 s: 3 units extended
    assert fast(0.45)[:, 1].tolist() == [1, 1, 1, 0, 0]
    assert gait.TravellingWave(5, 1.0, 0.2, reverse=True)(0.5)[4].tolist() == [0, 1]
    with pytest.raises(ValueError, match="at least two units must grip"):
        gait.TravellingWave(5, period=0.2, delay=0.8)


def test_short_crawl_between_200mm_walls_moves_forward():
    world = worlds.make_world("walls", seed=0, spacing=0.20)
    cfg = R.RobotConfig()
    spec = R.build_spec(cfg, world=world, origin=np.array([0.15, 0.0, 0.085]))
    model = spec.compile()
    data = mujoco.MjData(model)
    rb = R.Robot(model, data, cfg)
    mujoco.mj_forward(model, data)
    x0 = rb.node_positions()[..., 0].mean()
    wave = gait.TravellingWave(5, period=1.0, delay=0.2, reverse=True)  # wave toward -x: robot goes +x
    for i in range(int(6.0 / model.opt.timestep)):
        if i % 10 == 0:
            rb.set_valves(wave(data.time))
        rb.step()
    assert not any(w.number for w in data.warning)
    assert np.all(np.isfinite(data.qpos))
    assert rb.node_positions()[..., 0].mean() - x0 > 0.015  # > 15 mm in 6 s, on muscles and friction only
