"""Re-map the episodes a ``mapping benchmark`` recorded, without simulating, and aggregate.

Every ``BENCH/runs/*/episode`` dataset is mapped again with ``mapping run`` (current code and
options) into ``OUT/runs/<name>``; ``OUT/ablation.json`` holds per world and overall the mean, sd,
median and worst of the headline metrics and of every attribution row (the odometry variants:
valves / settle / settle + IMU, on true and recognised shapes, and the contact-detection scores).

    .venv/bin/python bench/odometry_ablation.py BENCH OUT [--grip settle] [--sensors all] [--ablation full|light|ROW,ROW]
        [--shape-gain K]   # K: SmootherConfig.shape_gain for the recognised shapes (a study option; default 1, off)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> dict:
    from mapping.benchmark import aggregate
    from mapping.explore import run
    from simdata.io import write_json_atomic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bench", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--grip", default="learned")
    ap.add_argument("--sensors", default="all")
    ap.add_argument("--ablation", default="full",
                    help="attribution rows: full (every odometry variant), light (mapping explore's) or a "
                         "comma-separated list of rows (mapping.explore.ODOMETRY_VARIANTS)")
    ap.add_argument("--shape-gain", type=float, default=1.0,
                    help="gain on the recognised shapes' fast changes (mapping.smoother.deattenuate; default 1: off)")
    a = ap.parse_args(argv)
    rows = []
    for d in sorted((a.bench / "runs").iterdir()):
        if not (d / "episode" / "info.json").is_file():
            continue
        target = a.out / "runs" / d.name
        if (target / "metrics.json").is_file():
            m = json.loads((target / "metrics.json").read_text())
        else:
            m = run(d / "episode", target, grip=a.grip, sensors=a.sensors, ablation=a.ablation,
                    shape_gain=a.shape_gain)[0]
        rows.append({"world": m["world"], "seed": m["seed"], "metrics": {k: v for k, v in m.items() if k != "timings_s"}})
        print(f"{d.name}: F@10 {m['fscore']['10']:.3f}  drift {m['drift_pct']:.1f} %", flush=True)
    doc = {"bench": str(a.bench), "grip": a.grip, "sensors": a.sensors, "ablation": a.ablation, **aggregate(rows)}
    write_json_atomic(a.out / "ablation.json", doc)
    keys = [k for k in doc["overall"] if k.startswith("attribution/odometry") and k.endswith("drift_pct")]
    keys += ["fscore/10", "chamfer_l1_mm", "drift_pct"]
    for w, block in {**doc["worlds"], "overall": doc["overall"]}.items():
        for k in keys:
            if k in block:
                s = block[k]
                lo, hi = s["median_ci95"]
                print(f"{w:8s} {k:64s} median {s['median']:8.3f} [{lo:.3f}, {hi:.3f}]  mean {s['mean']:8.3f} +- {s['sd']:.3f}  worst {s['worst']:.3f}")
    return doc


if __name__ == "__main__":
    main()
