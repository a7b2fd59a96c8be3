"""Mapping and scoring time per metre, stage by stage, for the headline pipeline of ``mapping run``.

Times, on one recorded episode (``--data DIR``, a dataset such as ``OUT/episode`` of ``mapping
explore``; without it a cave crawl is recorded first, not timed): the streaming recogniser, the
contact detector, the learned pad model, the smoother (learned grip, preintegrated IMU chain, map factors: the headline's
odometry), the contact surface, Poisson and tube reconstruction and scoring, and prints seconds
per metre of progress along the centre-line.  The ablation rows of ``metrics.json`` are not
included (each is one more smoother run and one more score).

    .venv/bin/python bench/mapping_speed.py [--data DIR] [--travel 1.0] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    from mapping import contacts as C
    from mapping import evaluate as E
    from mapping import explore as X
    from mapping import reconstruct as RC
    from mapping import smoother as SM
    from mapping.contact_detect import detect_episode, load_default_detector
    from mapping.motion import predict_pads
    from simdata.sensors import ImuModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="a recorded episode dataset (default: record a cave crawl)")
    ap.add_argument("--travel", type=float, default=1.0, help="travel of the recorded crawl, m")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    data = args.data
    if data is None:
        config = X.ExploreConfig(world="cave", seed=args.seed, length=args.travel + 1.2, travel=args.travel,
                                 video=False, max_time=600.0)
        arrays, attrs = X.record_crawl(config, X._world(config))
        data = Path(tempfile.mkdtemp()) / "episode"
        X.save_episode(data, arrays, attrs, config.rate, config.sensor)
    rec = X.load_episode(data, 0)
    T, rate = len(rec["time"]), rec["rate"]
    traj_true = X.body_path(rec["nodes"], rec["period"], rate)
    metres = max(X.metrics_progress(rec["world"], traj_true), 1e-6)
    t: dict = {}

    def timed(name, fn):
        t0 = time.perf_counter()
        out = fn()
        t[name] = time.perf_counter() - t0
        return out

    recognizer, _ = X.load_recognizer(None)

    shapes, node_sigma = timed("recognise", lambda: X.recognise(recognizer, rec["readings"], rec["valves"]))
    p = timed("contact_detector", lambda: detect_episode(load_default_detector(), rec))
    idx = SM.keyframes(T, rate)
    imu = (rec["imu_gyro"], rec["imu_accel"])
    pads = timed("pad_model", lambda: predict_pads(rec["readings"], rec["valves"], idx, *imu, shapes="recognised"))
    imu_model = ImuModel(**rec["imu_model"]) if rec["imu_model"] else None
    cfg = SM.SmootherConfig(pad_reach=X.EFFECTIVE_PAD_REACH)  # the headline's: IMU chain and map factors, no gyro
    odo = timed("smoother", lambda: SM.smooth(shapes, p, rec["R"][0], rec["t"][0], rate, gyro=imu[0], accel=imu[1],
                                              imu_model=imu_model, pads=pads, node_sigma=node_sigma, config=cfg))
    reach = np.minimum(C.node_reach(rec["bumper_config"]), X.EFFECTIVE_PAD_REACH)
    cloud = timed("surface", lambda: C.contacts_from_nodes(odo.nodes, p > 0.5, reach=reach, per_episode=False))
    cloud = cloud.subset(np.arange(0, len(cloud), 5))
    traj_est = X.body_path(odo.nodes, rec["period"], rate)
    centre, _ = RC.smooth_centerline(traj_est, spacing=0.02, sigma=0.04)
    mesh = timed("poisson", lambda: RC.poisson_surface(cloud.points, cloud.normals, **X.POISSON))
    timed("tube", lambda: RC.fit_tube(cloud.points, centre, cross_section="bins"))
    timed("score", lambda: E.evaluate_run("estimated", rec["world"], mesh, points=cloud.points, traj_est=traj_est,
                                          traj_true=traj_true, s_range=E.passed_range(rec["world"], rec["contact_points"],
                                                                                      traj_true)))
    mapping = sum(v for k, v in t.items() if k != "recognise")
    doc = {"episode": str(data), "simulated_s": float(rec["time"][-1]), "progress_m": metres,
           "seconds": {k: round(v, 3) for k, v in t.items()},
           "mapping_s_per_m": mapping / metres, "recognise_s_per_m": t["recognise"] / metres}
    for k, v in t.items():
        print(f"{k:18s} {v:7.2f} s  {v / metres:7.2f} s/m")
    print(f"mapping and scoring (all but recognition): {mapping / metres:.2f} s per metre "
          f"({metres:.2f} m in {rec['time'][-1]:.0f} s simulated)")
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
