"""Force budget of the vertical-pipe climb (issue 10 item 5): why the robot slides down.

Vertical 210 mm pipe, six bumpers per unit (``VERTICAL_BUMPERS``), ``noslip_iterations=5``.

``hold``: every unit on Pattern 1 for 2 s, with and without gravity: wall normal force per unit
(sum over its pad contacts), the Eq. 10 pull of the Pattern 1 muscles and their contraction.
Without gravity the wall force is what the muscles alone squeeze into the wall.

``gait``: the paper's gait (ΔT, Δt) for ``--time`` s with RobotConfig overrides (JSON, a name per
variant); prints centroid progress, the worst back-slide, the mean and minimum summed wall force.
Add ``"total_mass"`` to find the weight the gait can carry.

    PYTHONPATH=. .venv/bin/python bench/vertical_budget.py hold
    PYTHONPATH=. .venv/bin/python bench/vertical_budget.py gait --time 15 \
        --variants '{"paper": {}, "mu2.5+coulomb": {"bumper_friction": 2.5, "muscle_friction": "coulomb"}}'
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from simdata import worlds
from simdata.gait import TravellingWave
from simdata.robot import VERTICAL_BUMPERS, RobotConfig
from simdata.sim import Simulation


def _config(overrides: dict) -> RobotConfig:
    kw = dict(bumper_nodes=VERTICAL_BUMPERS, noslip_iterations=5)
    kw.update({k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()})
    return RobotConfig(**kw)


def _pipe(diameter: float):
    return worlds.make_world("vertical", diameter=diameter, length=1.2)


def _wall_force(sim: Simulation) -> np.ndarray:
    c = sim.contacts()
    floor = np.array([sim.model.geom(g).name == worlds.FLOOR_NAME for g in c["geom"]], dtype=bool)
    return np.bincount(c["unit"][~floor], c["force"][~floor], minlength=sim.config.n_units)


def hold(diameter: float, overrides: dict) -> None:
    for gravity in (False, True):
        cfg = _config({**overrides, "gravity": gravity})
        grip = np.tile([1.0, 0.0], (cfg.n_units, 1))
        sim = Simulation(_pipe(diameter), lambda t: grip, cfg, start_s=0.0)
        p0 = sim.progress()
        sim.advance(2.0)
        pull = sim.robot.muscle_tensions()[:, 0, :].mean(axis=1)
        length = sim.robot.muscle_lengths()[:, 0, :]
        eps = 1.0 - length.mean(axis=1) / sim.robot.muscle_rest_length
        n = _wall_force(sim)
        print(f"gravity {gravity!s:5}: wall N per unit {np.round(n, 2)} (sum {n.sum():.2f} N, "
              f"mu*N {cfg.bumper_friction * n.sum():.2f} N vs weight {9.81 * cfg.total_mass:.2f} N); "
              f"P1 pull per muscle {np.round(pull, 2)} N, on the structure x c = {np.round(pull * sim.robot.capstan, 2)} N; "
              f"contraction {np.round(eps, 3)}; moved {1000 * (sim.progress() - p0):.1f} mm")


def gait(diameter: float, period: float, delay: float, duration: float, variants: dict) -> None:
    for name, overrides in variants.items():
        cfg = _config(overrides)
        sim = Simulation(_pipe(diameter), TravellingWave(cfg.n_units, period, delay, reverse=True), cfg, start_s=0.0,
                         sanity=False)  # report the forces rather than stop at the guard's bound
        p, n, peak = [0.0], [], 0.0
        grip_cmd, touch = [], []  # per 0.1 s: Pattern 1 commanded, unit pressed (> 0.5 N)
        while sim.time < duration - 1e-9:
            sim.advance(0.1)
            p.append(1000 * (sim.progress() - sim.start_progress))
            f = _wall_force(sim)
            n.append(f.sum())
            peak = max(peak, float(f.max()))
            grip_cmd.append(sim.robot.valves[:, 0] > 0.5)
            touch.append(f > 0.5)
        p = np.array(p)
        back = float(np.max(np.maximum.accumulate(p) - p))
        g, c = np.array(grip_cmd), np.array(touch)
        # where the robot loses height: in the 0.5 s after a unit's grip is released, or elsewhere
        release = np.zeros(len(g), bool)
        for k in np.flatnonzero((g[:-1] & ~g[1:]).any(axis=1)) + 1:
            release[k:k + 5] = True
        step = np.diff(p)
        lost_release = float(-np.minimum(step[release], 0).sum())
        lost_other = float(-np.minimum(step[~release], 0).sum())
        # commanded grips that never pressed the wall (a unit hanging on its neighbours)
        edges = np.diff(np.pad(g, ((1, 1), (0, 0))).astype(int), axis=0)  # +1 where a grip starts, -1 after it ends
        grips = [(u, a, b) for u in range(g.shape[1])
                 for a, b in zip(np.flatnonzero(edges[:, u] == 1), np.flatnonzero(edges[:, u] == -1))
                 if b - a >= 8]  # whole grips (>= 0.8 s) only
        total, missed = len(grips), sum(not c[a:b, u].any() for u, a, b in grips)
        print(f"{name:24s} progress {p[-1]:7.1f} mm (max {p.max():6.1f}, worst back-slide {back:6.1f}); "
              f"summed wall N mean {np.mean(n):5.2f} min {np.min(n):5.2f} N; most on one unit {peak:5.1f} N; "
              f"height lost within 0.5 s of a release {lost_release:6.1f} mm, elsewhere {lost_other:6.1f} mm; "
              f"grips that never pressed the wall {missed} of {total}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("hold", "gait"))
    ap.add_argument("--diameter", type=float, default=0.21)
    ap.add_argument("--period", type=float, default=1.0)
    ap.add_argument("--delay", type=float, default=0.2)
    ap.add_argument("--time", type=float, default=15.0)
    ap.add_argument("--variants", default='{"paper": {}}', help="JSON {name: RobotConfig overrides}")
    a = ap.parse_args()
    variants = json.loads(a.variants)
    if a.what == "hold":
        hold(a.diameter, next(iter(variants.values())))
    else:
        gait(a.diameter, a.period, a.delay, a.time, variants)


if __name__ == "__main__":
    main()
