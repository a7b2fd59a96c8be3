"""How much the recogniser attenuates shape changes: the calibration of ``mapping.smoother.RECOGNISED_SHAPE_GAIN``.

A regression model trained for the lowest error per frame shrinks its output toward what it has
seen most, so the shapes it recognises change less than the true ones: unbiased per frame, but
biased in what odometry integrates (the units' strides).  This prints, over the training episodes
of the given datasets, the least-squares slope of the recognised 0.1 s node changes on the true
ones (pooled over every unit, node and coordinate, and the same for the unit's axial length) and
its inverse, the gain that ``SmootherConfig.shape_gain`` can apply to the recognised shapes' fast
changes (an option: it lowered the development crawls' drift and failed held out, ``docs/mapping.md``).

``RECOGNISED_SHAPE_GAIN`` was measured on 20 training crawls of ``REC11`` (250 s six-pad caves and pipes,
``docs/mapping.md``; not recogniser training data, never scored), with the shipped MLP:

    .venv/bin/python bench/shape_gain.py REC11 --episodes 20
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    from mapping import explore as X
    from simdata.t6 import BOTTOM, TOP

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="dataset folders")
    ap.add_argument("--split", default="train")
    ap.add_argument("--episodes", type=int, default=20, help="first N episodes of the split per dataset")
    ap.add_argument("--model", type=Path, default=None, help="recogniser folder (default: the shipped MLP)")
    args = ap.parse_args(argv)
    recognizer, _ = X.load_recognizer(args.model)

    def length(S):
        return np.linalg.norm(S[..., TOP, :].mean(-2) - S[..., BOTTOM, :].mean(-2), axis=-1)

    sums = np.zeros(4)
    per_episode = []
    for data in args.data:
        info = json.loads((data / "info.json").read_text())
        episodes = [e["index"] for e in info["episodes"] if e["split"] == args.split][: args.episodes]
        for i in episodes:
            rec = X.load_episode(data, i)
            est, _ = X.recognise(recognizer, rec["readings"], rec["valves"])
            step = max(1, int(round(0.1 * rec["rate"])))
            de, dt = np.diff(est[::step], axis=0), np.diff(rec["shapes_true"][::step], axis=0)
            le, lt = np.diff(length(est[::step]), axis=0), np.diff(length(rec["shapes_true"][::step]), axis=0)
            s = np.array([(de * dt).sum(), (dt * dt).sum(), (le * lt).sum(), (lt * lt).sum()])
            sums += s
            per_episode.append(s[0] / s[1])
            print(f"{data.name} #{i}: slope of node changes {s[0] / s[1]:.4f}, of axial length {s[2] / s[3]:.4f}")
    doc = {"episodes": len(per_episode), "slope_nodes": sums[0] / sums[1], "gain_nodes": sums[1] / sums[0],
           "slope_length": sums[2] / sums[3], "gain_length": sums[3] / sums[2],
           "slope_nodes_per_episode": {"median": float(np.median(per_episode)), "min": float(np.min(per_episode)),
                                       "max": float(np.max(per_episode))}}
    print(f"pooled over {len(per_episode)} episodes: node changes slope {doc['slope_nodes']:.4f} "
          f"(gain {doc['gain_nodes']:.4f}), axial length slope {doc['slope_length']:.4f} (gain {doc['gain_length']:.4f})")
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
