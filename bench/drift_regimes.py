"""What the drift's tail is made of: each mapped run's crawl classified by what the robot did.

From the simulator's truth of each episode (never an input of the mapping), per run:

* ``fall``: the body's lowest point, m below its start (a fall down a shaft: > 0.1 m);
* ``wedge``: unit-seconds of continuous bilateral contact longer than :data:`GAIT_GRIP_S` (no
  gait grip lasts that long in the training data: such a unit is held by the walls through its
  own release);
* ``stall``: the share of :data:`WINDOW_S` windows in which the cycle-mean path advanced less than
  :data:`STALL_MM` along the centre-line (the robot works without progressing: a passage wider
  than the pads reach, or a hard press);
* ``ungripped``: the share of windows in which fewer than :data:`GRIP_SHARE` of the unit-frames
  press both walls (a passage wider than the pads reach: the robot inches along on the floor);
* ``roll``: the middle unit's net rotation about its own axis, degrees (reported, not a class:
  every explore crawl measured rolls 170-1120 degrees in 250 s).

A run is ``fall`` / ``wedge`` / ``stall`` / ``ungripped`` where the figure passes its threshold,
``clean`` where none does, and the script prints the drift (``metrics.json``) per run and per class (a run
can be in several).  ``RUN`` is a ``mapping run`` output folder; its episode is ``RUN/episode``
(``mapping benchmark`` layout) or ``--episodes DIR`` / ``RUN``'s name ``/ episode``
(``bench/odometry_ablation.py`` re-maps).

    .venv/bin/python bench/drift_regimes.py B/runs/* [--episodes BENCH/runs] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

GAIT_GRIP_S = 6.5
"""Longest continuous bilateral contact of a gait grip, s: the 99.9th percentile of the grips in
the pad models' training data is 5.8-6.2 s and the longest 6.3-6.4 s in the short-crawl sets
(D, D1; ``docs/mapping.md``, "A wider evaluation")."""
WINDOW_S = 25.0
STALL_MM = 5.0
GRIP_SHARE = 0.4
THRESHOLDS = {"fall": 0.1, "wedge": 10.0, "stall": 0.3, "ungripped": 0.3}
"""A run is in a class where its figure exceeds this (m, unit-s, share of windows, share of windows)."""
FIGURES = {"fall": "fall_m", "wedge": "wedge_unit_s", "stall": "stall_share", "ungripped": "ungripped_share"}
"""The figure of :func:`regimes` that decides each class."""


def regimes(rec: dict) -> dict:
    """The figures of one episode (:data:`FIGURES` and ``roll_deg``) (``mapping.explore.load_episode``'s dict)."""
    from mapping import explore as X

    rate = rec["rate"]
    traj = X.body_path(rec["nodes"], rec["period"], rate)
    fall = float(traj[0, 2] - traj[:, 2].min())
    bil = np.asarray(rec["contact_truth"]["bilateral"]) > 0.5
    wedge = 0.0
    for u in range(bil.shape[1]):
        d = np.diff(np.r_[0, bil[:, u].astype(int), 0])
        runs = (np.flatnonzero(d == -1) - np.flatnonzero(d == 1)) / rate
        wedge += float(runs[runs > GAIT_GRIP_S].sum())
    w = max(1, int(round(WINDOW_S * rate)))
    s = rec["world"].nearest_centerline(traj[::w]).s
    stall = float(np.mean(np.diff(s) < STALL_MM / 1000.0)) if len(s) > 1 else 0.0
    share = [bil[i:i + w].mean() for i in range(0, max(len(bil) - w + 1, 1), w)]
    ungripped = float(np.mean(np.asarray(share) < GRIP_SHARE))
    R = np.asarray(rec["R"])[::int(round(rate)), rec["R"].shape[1] // 2]  # (n, 3, 3), 1 s apart
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_prev^T R_next, in the unit's own frame
    roll = float(np.degrees(np.sum(np.arctan2(rel[:, 1, 0] - rel[:, 0, 1], rel[:, 0, 0] + rel[:, 1, 1]))))
    return {"fall_m": fall, "wedge_unit_s": wedge, "stall_share": stall, "ungripped_share": ungripped,
            "roll_deg": abs(roll)}


def classify(fig: dict) -> list[str]:
    out = [name for name, k in FIGURES.items() if fig[k] > THRESHOLDS[name]]
    return out or ["clean"]


def main(argv=None) -> dict:
    from mapping import explore as X

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="mapping run output folders (metrics.json)")
    ap.add_argument("--episodes", type=Path, default=None, help="folder of <run name>/episode datasets")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = []
    for run in a.runs:
        metrics = run / "metrics.json"
        if not metrics.is_file():
            continue
        ep = run / "episode"
        if not (ep / "info.json").is_file() and a.episodes is not None:
            ep = a.episodes / run.name / "episode"
        if not (ep / "info.json").is_file():
            raise SystemExit(f"drift_regimes: no episode for {run} (looked in {ep})")
        m = json.loads(metrics.read_text())
        fig = regimes(X.load_episode(ep, 0))
        rows.append({"run": run.name, "drift_pct": m["drift_pct"], "progress_m": m["progress_m"], **fig,
                     "classes": classify(fig)})
        r = rows[-1]
        print(f"{r['run']:>12}: drift {r['drift_pct']:5.1f} %  progress {r['progress_m']:.2f} m  fall "
              f"{r['fall_m']:.2f} m  wedge {r['wedge_unit_s']:4.0f} unit-s  stall {r['stall_share']:.2f}  "
              f"ungripped {r['ungripped_share']:.2f}  roll {r['roll_deg']:5.0f} deg  {','.join(r['classes'])}",
              flush=True)
    summary = {}
    for name in ("clean", *THRESHOLDS):
        d = np.array([r["drift_pct"] for r in rows if name in r["classes"]])
        if len(d):
            summary[name] = {"n": int(len(d)), "median": float(np.median(d)), "mean": float(d.mean()),
                             "worst": float(d.max())}
            print(f"{name:>9}: {len(d):2d} runs, drift median {np.median(d):5.1f} %, mean {d.mean():5.1f}, "
                  f"worst {d.max():5.1f}")
    out = {"thresholds": THRESHOLDS, "gait_grip_s": GAIT_GRIP_S, "window_s": WINDOW_S, "stall_mm": STALL_MM,
           "grip_share": GRIP_SHARE, "runs": rows, "classes": summary}
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
