"""How far a pad model's mean shrinks the slip of anchored units, on recorded episodes.

For every keyframe interval in which a unit is anchored (the shipped contact detector's
probability stays >= ``mapping.motion.PAD_MIN_CONTACT`` over the interval, or with ``--anchor
truth`` MuJoCo's bilateral contact), compares the pad model's mean (the slip beyond the pad fit of
the TRUE shapes, Pose3 tangent in the unit frame) with the true slip, and prints per component:
the mean of each, the ratio of the summed truth to the summed prediction (what the smoother
integrates: above 1 the model under-predicts the slip and the estimate runs ahead) and the
least-squares slope of the truth on the prediction.

    .venv/bin/python bench/pad_bias.py REC11 --every 3                  # dataset: every 3rd episode
    .venv/bin/python bench/pad_bias.py REC11 --every 3 --models DIR     # another pad model folder (an ensemble folder too)
    .venv/bin/python bench/pad_bias.py EP1/episode EP2/episode --anchor truth
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

NAMES = ("rot x", "rot y", "rot z", "x", "y", "z")


def main(argv=None) -> dict:
    from mapping import motion as MO
    from mapping import smoother as SM
    from mapping.contact_detect import detect_episode, load_default_detector
    from mapping.explore import load_episode
    from simdata import dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, nargs="+", help="datasets (every --every-th episode) or single-episode folders")
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--models", type=Path, default=None, help="pad model folder (default the shipped pad_all)")
    ap.add_argument("--anchor", choices=("detector", "truth"), default="detector")
    a = ap.parse_args(argv)
    model = MO.load_motion(a.models, sensors="all", target="pad")
    det = load_default_detector("all") if a.anchor == "detector" else None
    pred, true = [], []
    for d in a.data:
        n = len(dataset.Dataset(d).episodes())
        for i in range(0, n, a.every):
            rec = load_episode(d, i)
            idx = SM.keyframes(len(rec["time"]), rec["rate"])
            mu = model.predict(rec["readings"], rec["valves"], idx, rec["imu_gyro"], rec["imu_accel"])[0]
            res = MO.pad_residuals(rec["shapes_true"], rec["R"], rec["t"], idx)
            if det is not None:
                p, lo = detect_episode(det, rec, imu=True), MO.PAD_MIN_CONTACT
            else:
                p, lo = rec["contact_truth"]["bilateral"].astype(float), 0.5
            anchored = SM.interval_contact(p, idx) >= lo
            pred.append(mu[anchored])
            true.append(res[anchored])
    P, Y = np.concatenate(pred), np.concatenate(true)
    scale = np.r_[np.full(3, np.degrees(1.0)), np.full(3, 1e3)]  # deg, mm per interval
    out = {"intervals": int(len(P)), "components": {}}
    print(f"{len(P)} anchored unit-intervals ({a.anchor}); per 0.1 s interval, deg / mm")
    for c, name in enumerate(NAMES):
        slope = float(P[:, c] @ Y[:, c] / (P[:, c] @ P[:, c]))
        ratio = float(Y[:, c].sum() / P[:, c].sum())
        out["components"][name] = {"mean_true": float(scale[c] * Y[:, c].mean()), "mean_pred": float(scale[c] * P[:, c].mean()),
                                   "sum_ratio": ratio, "slope": slope}
        print(f"{name:>6}: mean true {scale[c] * Y[:, c].mean():+.4f} pred {scale[c] * P[:, c].mean():+.4f}  "
              f"sum true / sum pred {ratio:.2f}  slope of true on pred {slope:.2f}")
    return out


if __name__ == "__main__":
    main()
