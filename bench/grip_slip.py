"""How far "gripping" units really move in MuJoCo: the limit of no-slip odometry.

Simulates one cave crawl with the explore gait (ΔT 0.6 s, Δt 0.2 s, six bumpers), then, for every
grip streak of every unit (valve command on Pattern 1), measures how far the centre of that
unit's six waist nodes (the bumper nodes) moves along the path during the streak, against how far
the robot's centroid moves. No-slip odometry (``mapping.odometry``) assumes the first is zero.
Also prints the lsq odometry's drift with TRUE unit shapes, so slip is separated from recognition.

    .venv/bin/python bench/grip_slip.py [--time 150] [--seed 0]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mapping import metrics as M
from mapping import odometry as O
from mapping.explore import ExploreConfig, _cycle_mean, _world, simulate
from simdata.robot import WAIST


def grip_streaks(grip: np.ndarray):
    """Yield ``(unit, first, stop)`` for every run of True in ``grip`` (T, U) bool."""
    for u in range(grip.shape[1]):
        g = np.concatenate([[False], grip[:, u], [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(g))
        for a, b in zip(edges[::2], edges[1::2]):
            yield u, int(a), int(b)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time", type=float, default=150.0, help="simulated seconds")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    config = ExploreConfig(world="cave", seed=args.seed, max_time=args.time, video=False)
    rec = simulate(config, _world(config))
    T = len(rec["time"])
    X = rec["nodes"]  # (T, U, 12, 3)
    cycle = int(round(5 * config.period * config.rate))
    centroid = _cycle_mean(X.reshape(T, -1, 3).mean(axis=1), cycle)
    tangent = np.gradient(centroid, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    grip = O.grip_from_valves(rec["valves"])
    waist = X[:, :, list(WAIST)].mean(axis=2)  # (T, U, 3)
    whole, first, second, robot, dur = [], [], [], [], []
    for u, a, b in grip_streaks(grip):
        if b - a < 4:
            continue
        m = (a + b) // 2
        d = tangent[a]
        whole.append((waist[b - 1, u] - waist[a, u]) @ d)
        first.append((waist[m, u] - waist[a, u]) @ d)
        second.append((waist[b - 1, u] - waist[m, u]) @ d)
        robot.append((centroid[b - 1] - centroid[a]) @ d)
        dur.append((b - a) / config.rate)
    odo = O.run_odometry(rec["shapes_true"], grip, rec["R"][0], rec["t"][0], anchor="lsq")
    traj = M.score_trajectory(_cycle_mean(odo.nodes.reshape(T, -1, 3).mean(axis=1), cycle), centroid)
    out = {
        "simulated_s": float(rec["time"][-1] - rec["time"][0]),
        "grip_streaks": len(whole), "mean_streak_s": float(np.mean(dur)),
        "gripper_moves_mm": 1e3 * float(np.mean(whole)),
        "gripper_moves_first_half_mm": 1e3 * float(np.mean(first)),
        "gripper_moves_second_half_mm": 1e3 * float(np.mean(second)),
        "gripper_abs_moves_mm": 1e3 * float(np.mean(np.abs(whole))),
        "robot_moves_mm": 1e3 * float(np.mean(robot)),
        "path_m": traj["path_length"],
        "odometry_true_shapes_drift_pct": traj["drift_pct"],
        "odometry_true_shapes_ate_mm": 1e3 * traj["ate"],
    }
    print(f"{out['grip_streaks']} grip streaks of {out['mean_streak_s']:.2f} s in {out['simulated_s']:.0f} s "
          f"({out['path_m']:.2f} m of path)")
    print(f"gripping unit's waist moves {out['gripper_moves_mm']:+.1f} mm along the path per streak "
          f"(first half {out['gripper_moves_first_half_mm']:+.1f}, second half "
          f"{out['gripper_moves_second_half_mm']:+.1f}; |.| {out['gripper_abs_moves_mm']:.1f}); "
          f"the robot's centroid {out['robot_moves_mm']:+.1f} mm")
    print(f"no-slip odometry with true shapes: drift {out['odometry_true_shapes_drift_pct']:.1f} % of path, "
          f"ATE {out['odometry_true_shapes_ate_mm']:.0f} mm")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
