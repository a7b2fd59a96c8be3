"""Mapping and scoring time per metre of cave (odometry, contact surface, Poisson + tube, scoring).

Simulates one crawl (not timed), then times each mapping stage on true shapes (the recogniser's
cost is measured by bench/recog_speed.py) and prints seconds per metre travelled.

    .venv/bin/python bench/mapping_speed.py [--travel 1.0] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from mapping import contacts as C
from mapping import evaluate as E
from mapping import odometry as O
from mapping import reconstruct as RC
from mapping.explore import ExploreConfig, _world, simulate


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--travel", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    config = ExploreConfig(world="cave", seed=args.seed, length=args.travel + 1.2, travel=args.travel,
                           mode="oracle", video=False)
    world = _world(config)
    rec = simulate(config, world)
    T = len(rec["time"])
    traj_true = rec["nodes"].reshape(T, -1, 3).mean(axis=1)
    metres = float(world.nearest_centerline(traj_true[-1:]).s[0] - world.nearest_centerline(traj_true[:1]).s[0])
    grip = O.grip_from_valves(rec["valves"])
    t = {}
    t0 = time.perf_counter()
    odo = O.run_odometry(rec["shapes_true"], grip, rec["R"][0], rec["t"][0], anchor="lsq")
    t["odometry"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cloud = C.contacts_from_nodes(odo.nodes, grip, reach=C.node_reach(rec["bumper_config"]))
    t["contact_surface"] = time.perf_counter() - t0
    traj = odo.nodes.reshape(T, -1, 3).mean(axis=1)
    t0 = time.perf_counter()
    mesh = RC.poisson_surface(cloud.points, cloud.normals, depth=8, trim_quantile=0.1, max_distance=0.03)
    t["poisson"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    centre, _ = RC.smooth_centerline(traj)
    tube = RC.fit_tube(cloud.points, centre, cross_section="bins")
    t["tube"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    run = E.evaluate_run("bench", world, mesh, points=cloud.points, traj_est=traj, traj_true=traj_true)
    t["scoring"] = time.perf_counter() - t0
    total = sum(t.values())
    out = {"metres": round(metres, 3), "frames": T, "contact_points": len(cloud),
           "seconds": {k: round(v, 3) for k, v in t.items()}, "total_s": round(total, 3),
           "s_per_metre": round(total / max(metres, 1e-6), 3),
           "fscore_10mm": round(run["metrics"]["fscore_10mm"], 3)}
    for k, v in out.items():
        print(f"{k}: {v}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
