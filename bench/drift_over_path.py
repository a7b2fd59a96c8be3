"""Drift of benchmark runs at their ends and with their trajectories cut at earlier times.

Reads ``BENCH/runs/<name>/trajectory.npz`` (``time``, ``estimated``, ``true``: the cycle-mean body
paths that ``mapping run`` scores) of a ``mapping benchmark`` or ``bench/odometry_ablation.py``
output folder and prints, per run and over the runs (median [95 % bootstrap interval], mean +- sd,
worst), the true path length and the drift (``mapping.metrics.drift_percent``: final error after
start alignment over the true path) at the end and at each ``--at`` time.  A cut is close to, not
the same as, an episode of that length: the smoother had seen the later data.  It shows whether a
drift figure depends on how long the crawls were.

    .venv/bin/python bench/drift_over_path.py BENCH [--at 125,250] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    from mapping.benchmark import summarise
    from mapping.metrics import drift_percent, path_length

    def summary(values) -> dict:  # larger drift (and path) counts as "worst"
        return summarise(values, higher_is_better=False)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bench", type=Path, help="a benchmark output folder (with runs/*/trajectory.npz)")
    ap.add_argument("--at", default="250", help="comma-separated cut times, s of the episode")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        cuts = [float(x) for x in args.at.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"drift_over_path: --at must be comma-separated seconds, got {args.at!r}") from None
    files = sorted((args.bench / "runs").glob("*/trajectory.npz"))
    if not files:
        raise SystemExit(f"drift_over_path: no runs/*/trajectory.npz under {args.bench}")
    runs = []
    for f in files:
        try:
            z = np.load(f)
            t, est, true = z["time"], z["estimated"], z["true"]
        except (OSError, KeyError, ValueError) as exc:
            raise SystemExit(f"drift_over_path: {f}: not a trajectory file ({exc})") from None
        row = {"run": f.parent.name, "seconds": float(t[-1]), "path_m": float(path_length(true)[-1]),
               "drift_pct": drift_percent(est, true), "cuts": {}}
        for c in cuts:
            n = int(np.searchsorted(t, c, side="right"))
            if 3 <= n < len(t):  # a cut inside the episode
                row["cuts"][c] = {"path_m": float(path_length(true[:n])[-1]), "drift_pct": drift_percent(est[:n], true[:n])}
        runs.append(row)
        cut_text = "".join(f"  at {c:g} s: {v['drift_pct']:6.2f} % of {v['path_m']:.2f} m" for c, v in row["cuts"].items())
        print(f"{row['run']:12s} {row['seconds']:6.0f} s  end: {row['drift_pct']:6.2f} % of {row['path_m']:.2f} m{cut_text}")

    def line(name, s):
        lo, hi = s["median_ci95"]
        print(f"{name:34s} median {s['median']:7.2f} [{lo:.2f}-{hi:.2f}]  mean {s['mean']:7.2f} +- {s['sd']:.2f}  "
              f"max {s['worst']:.2f}  (n {s['n']})")

    doc = {"bench": str(args.bench), "runs": runs, "end": summary([r["drift_pct"] for r in runs]),
           "path_m": summary([r["path_m"] for r in runs]), "cuts": {}}
    line("drift at the end, %", doc["end"])
    line("true path, m", doc["path_m"])
    for c in cuts:
        both = [r for r in runs if c in r["cuts"]]
        if not both:
            continue
        doc["cuts"][str(c)] = {"drift_pct": summary([r["cuts"][c]["drift_pct"] for r in both]),
                               "path_m": summary([r["cuts"][c]["path_m"] for r in both]),
                               "end_same_runs": summary([r["drift_pct"] for r in both])}
        line(f"drift cut at {c:g} s, %", doc["cuts"][str(c)]["drift_pct"])
        line(f"  the same runs at their ends, %", doc["cuts"][str(c)]["end_same_runs"])
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1, default=str))
    return doc


if __name__ == "__main__":
    main()
