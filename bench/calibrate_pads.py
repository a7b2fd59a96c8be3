"""Calibrate the smoother's pad model on TRAINING episodes: how anchored units move while they grip.

For every keyframe interval (0.1 s) in which the shipped learned contact detector calls a unit
anchored (probability >= ``SmootherConfig.min_contact`` over the whole interval), compare the
"pads stay put" relative pose (rigid fit of the unit's pad nodes, true shapes) with the unit's
true motion, and print the contact-weighted mean and sd of the difference in the unit frame
(Pose3 tangent: rotation deg, translation mm), per bumper configuration.  Only the train split
of each dataset is read (world seeds never used for scoring).

    .venv/bin/python bench/calibrate_pads.py DATASET [DATASET ...]

The mean for six-pad robots is ``mapping.smoother.SmootherConfig.pad_slip``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv=None) -> dict:
    from mapping import motion as MO
    from mapping import smoother as SM
    from mapping.contact_detect import detect_episode, load_default_detector
    from mapping.explore import load_episode
    from simdata import dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+")
    a = ap.parse_args(argv)
    det = load_default_detector()
    cfg = SM.SmootherConfig()
    rows: dict = {}
    for d in a.data:
        ds = dataset.Dataset(d)
        for e in ds.episodes():
            if e.get("split") != "train":
                continue
            rec = load_episode(d, e["index"])
            T, rate = len(rec["time"]), rec["rate"]
            idx = SM.keyframes(T, rate, cfg.keyframe_rate)
            p = detect_episode(det, rec)
            err = MO.pad_residuals(rec["shapes_true"], rec["R"], rec["t"], idx)  # (K-1, U, 6)
            pads = len(rec["bumper_config"].bumper_nodes)
            for j in range(len(idx) - 1):
                pj = p[idx[j]:idx[j + 1] + 1].min(axis=0)
                for u in np.flatnonzero(pj >= cfg.min_contact):
                    rows.setdefault(pads, []).append((pj[u], *err[j, u]))
    out = {}
    for pads, r in sorted(rows.items()):
        r = np.asarray(r)
        n_all = len(r)
        # a few intervals hold a violent event (a unit snapping round, a pad jumping a tile edge): drop them
        r = r[(np.abs(r[:, 1:4]).max(axis=1) < np.radians(5.0)) & (np.abs(r[:, 4:]).max(axis=1) < 5e-3)]
        w = r[:, 0] / r[:, 0].sum()
        mean = (w[:, None] * r[:, 1:]).sum(axis=0)
        sd = np.sqrt((w[:, None] * (r[:, 1:] - mean) ** 2).sum(axis=0))
        scale = np.r_[np.full(3, 180 / np.pi), np.full(3, 1000.0)]
        out[str(pads)] = {"n_intervals": int(len(r)), "n_dropped": int(n_all - len(r)), "mean_si": mean.tolist(), "mean_deg_mm": (mean * scale).tolist(),
                          "sd_deg_mm": (sd * scale).tolist()}
        print(f"{pads} pads: {len(r)} anchored intervals; mean (deg, mm) {np.round(mean * scale, 4).tolist()}; "
              f"sd {np.round(sd * scale, 3).tolist()}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
