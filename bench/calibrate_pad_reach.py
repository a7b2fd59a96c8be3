"""Calibrate the pad's effective reach (``mapping.explore.EFFECTIVE_PAD_REACH``) on TRAINING worlds.

Node-based wall points are ``node + reach * radial`` (``mapping.contacts.contacts_from_nodes``).
The pad is a 10 mm sphere 15 mm out from its node (25 mm), but struts tilt and the pad is round,
so the point that touches the wall is nearer.  This finds the reach at which the median signed
wall distance of those points is 0, over every waist node that MuJoCo reports touching the wall
(> 0.05 N) in the tube worlds (pipes, caves) of a dataset's TRAIN split, with six pads.

    .venv/bin/python bench/calibrate_pad_reach.py DATASET
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv=None) -> dict:
    from simdata import dataset, frames, worlds
    from simdata.t6 import WAIST, WAIST_NAMES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--split", default="train")
    a = ap.parse_args(argv)
    ds = dataset.Dataset(a.data)
    base, dirs, wlist, used = [], [], [], []
    for e in ds.episodes(a.split):
        ep = ds.load(e["index"], ["nodes/world", "contacts/start", "contacts/node", "contacts/unit", "contacts/force"])
        at = ep["attrs"]
        if at["world"]["kind"] != "tube" or sorted(at["robot"]["bumper_nodes"]) != sorted(WAIST_NAMES):
            continue
        world = worlds.world_from_dict(at["world"])
        X = ep["nodes/world"].astype(float)
        R, c = frames.unit_pose(X)
        axis = R[..., :, 2]
        st, node, unit, f = ep["contacts/start"], ep["contacts/node"], ep["contacts/unit"], ep["contacts/force"]
        pts, us = [], []
        for k in range(len(X)):
            s, t = st[k], st[k + 1]
            m = (f[s:t] > 0.05) & np.isin(node[s:t], WAIST)
            for u_, n_ in set(zip(unit[s:t][m].tolist(), node[s:t][m].tolist())):
                rel = X[k, u_, n_] - c[k, u_]
                rad = rel - (rel @ axis[k, u_]) * axis[k, u_]
                pts.append(X[k, u_, n_])
                us.append(rad / np.linalg.norm(rad))
        if pts:
            base.append(np.array(pts)), dirs.append(np.array(us)), wlist.append(world)
            used.append({"index": e["index"], "world": e["world"], "world_seed": e["world_seed"], "points": len(pts)})

    def median_distance(r):
        return float(np.median(np.concatenate([w.wall_distance(p + r * d) for w, p, d in zip(wlist, base, dirs)])))

    if not base:
        raise SystemExit(f"{a.data}: no six-pad tube episodes in the {a.split} split")
    lo, hi = 0.0, 0.035
    for _ in range(40):  # median distance falls as the reach grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if median_distance(mid) > 0 else (lo, mid)
    out = {"effective_pad_reach_m": round(0.5 * (lo + hi), 5), "episodes": used,
           "points": int(sum(len(p) for p in base)), "split": a.split, "data": str(a.data)}
    print(json.dumps({k: v for k, v in out.items() if k != "episodes"}))
    print(f"{len(used)} episodes: " + ", ".join(f"{u['world']} {u['world_seed']}" for u in used))
    return out


if __name__ == "__main__":
    main()
