"""Simulation speed: the five-unit robot crawling in a random cave, on one core.

Prints the real-time factor (simulated s per wall s), microseconds per step, the share of wall time
spent outside ``mj_step`` (valve schedule, pressure lag and muscle gains, recording at 50 Hz), and
the same model's bare ``mj_step`` cost from the same states as the limit.

    .venv/bin/python bench/sim_speed.py [--seconds 20] [--world cave] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from simdata import gait, worlds
from simdata.sim import Simulation


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--world", default="cave")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=50.0, help="recording rate, Hz")
    args = ap.parse_args(argv)

    sim = Simulation(worlds.make_world(args.world, seed=args.seed), gait.TravellingWave(5, 0.6, 0.2, reverse=True))
    m, d = sim.model, sim.data
    inside = [0.0]
    raw_step = mujoco.mj_step

    def timed_step(model, data, nstep=1):
        t = time.perf_counter()
        raw_step(model, data, nstep=nstep)
        inside[0] += time.perf_counter() - t

    mujoco.mj_step = timed_step  # the robot calls mujoco.mj_step through the module: count its time
    snapshots, frames = [], []
    n_samples = int(round(args.seconds * args.rate))
    t0 = time.perf_counter()
    try:
        for i in range(n_samples):
            sim.advance(1.0 / args.rate)
            # what the dataset recorder reads per frame
            frames.append((sim.nodes(), sim.thread_lengths(), sim.unit_shapes(), sim.contacts()))
            if i % max(1, n_samples // 10) == 0:
                snap = mujoco.MjData(m)
                mujoco.mj_copyData(snap, m, d)
                snapshots.append(snap)
    finally:
        mujoco.mj_step = raw_step
    wall = time.perf_counter() - t0
    steps = int(round(sim.time / m.opt.timestep))

    # bare stepping from the same states, controls and gains frozen
    bare_steps, bare_wall = 0, 0.0
    for snap in snapshots:
        t = time.perf_counter()
        mujoco.mj_step(m, snap, nstep=200)
        bare_wall += time.perf_counter() - t
        bare_steps += 200
    us_step = 1e6 * wall / steps
    bare_us = 1e6 * bare_wall / bare_steps
    out = {
        "world": args.world, "seed": args.seed, "simulated_s": round(sim.time, 3), "wall_s": round(wall, 3),
        "real_time_factor": round(sim.time / wall, 2),
        "us_per_step": round(us_step, 1),
        "share_outside_mj_step": round(1.0 - inside[0] / wall, 3),
        "bare_mj_step_us": round(bare_us, 1),
        "overhead_over_bare": round(us_step / bare_us - 1.0, 3),
        "timestep_ms": 1000 * m.opt.timestep,
        "mean_contacts": round(float(np.mean([len(f[3]["force"]) for f in frames])), 1),
        "progress_mm": round(1000 * (sim.progress() - sim.start_progress), 1),
    }
    for k, v in out.items():
        print(f"{k:>24}: {v}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
