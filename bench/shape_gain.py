"""How much the recogniser attenuates shape changes: the calibration of ``mapping.smoother.RECOGNISED_SHAPE_GAIN``.

The shapes a recogniser gives change less than the true ones: a small error per frame, but a bias
in what odometry integrates (the units' strides).  This prints, over the episodes of a split of
the given datasets, the least-squares slope of the recognised 0.1 s node changes on the true ones
(pooled over every unit, node and coordinate, and the same for the unit's axial length), the mean
node error, the rms error of the 0.1 s node changes, and the slope's inverse: the gain that
``SmootherConfig.shape_gain`` can apply to the recognised shapes' fast changes (an option: it
lowered the development crawls' drift and failed held out, ``docs/mapping.md``).

``RECOGNISED_SHAPE_GAIN`` was measured on 20 training crawls of ``REC11`` (250 s six-pad caves and pipes,
``docs/mapping.md``; not recogniser training data, never scored), with the shipped MLP:

    .venv/bin/python bench/shape_gain.py REC11 --episodes 20

``--effects`` also re-draws each crawl's readings from its true thread lengths with one sensor
effect at a time removed or alone (``simdata.sensors.SensorModel``, seeded by the episode index)
and prints the slope and node error for each: which effect makes the attenuation (the sensor's
hysteresis: ``docs/sensors.md``).  ``--unplay DELTA_MM`` feeds the recogniser the readings
through ``simdata.sensors.PlayInverse`` (the dataset's hysteresis, threshold DELTA_MM) instead.

    .venv/bin/python bench/shape_gain.py REC11 --split val --episodes 4 --effects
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
    ap.add_argument("--effects", action="store_true", help="also re-draw the readings with each sensor effect removed / alone")
    ap.add_argument("--unplay", type=float, default=None, metavar="DELTA_MM",
                    help="feed the readings through simdata.sensors.PlayInverse with this threshold, mm")
    args = ap.parse_args(argv)
    recognizer, _ = X.load_recognizer(args.model)
    variants = {"recorded": None}
    if args.effects:
        import dataclasses

        from simdata.sensors import SensorModel

        base = SensorModel()
        variants.update({
            "clean": SensorModel(noise=0.0, hysteresis=0.0, drift_per_minute=0.0, bits=0),
            "default (re-drawn)": base,
            "no hysteresis": dataclasses.replace(base, hysteresis=0.0),
            "no drift": dataclasses.replace(base, drift_per_minute=0.0),
            "no noise or quantisation": dataclasses.replace(base, noise=0.0, bits=0),
            "hysteresis only": SensorModel(noise=0.0, hysteresis=base.hysteresis, drift_per_minute=0.0, bits=0),
        })

    def length(S):
        return np.linalg.norm(S[..., TOP, :].mean(-2) - S[..., BOTTOM, :].mean(-2), axis=-1)

    sums = {name: np.zeros(8) for name in variants}
    per_episode = []
    for data in args.data:
        info = json.loads((data / "info.json").read_text())
        hysteresis = float(info.get("sensor", {}).get("hysteresis", 0.0))
        episodes = [e["index"] for e in info["episodes"] if e["split"] == args.split][: args.episodes]
        for i in episodes:
            rec = X.load_episode(data, i)
            if args.effects:
                import h5py

                with h5py.File(data / info["episodes"][i]["file"], "r") as f:
                    lengths = f["thread/length"][...]
            step = max(1, int(round(0.1 * rec["rate"])))
            dt = np.diff(rec["shapes_true"][::step], axis=0)
            lt = np.diff(length(rec["shapes_true"][::step]), axis=0)
            for name, sensor in variants.items():
                readings = rec["readings"] if sensor is None else sensor.apply(
                    lengths, rec["rate"], np.random.default_rng(i)).astype(np.float32)
                if args.unplay is not None:
                    from simdata.sensors import PlayInverse

                    h = hysteresis if sensor is None else sensor.hysteresis
                    readings = PlayInverse(h, args.unplay * 1e-3).apply(readings).astype(np.float32)
                est, _ = X.recognise(recognizer, readings, rec["valves"])
                de, le = np.diff(est[::step], axis=0), np.diff(length(est[::step]), axis=0)
                err = np.linalg.norm(est - rec["shapes_true"], axis=-1)
                s = np.array([(de * dt).sum(), (dt * dt).sum(), (le * lt).sum(), (lt * lt).sum(), err.sum(), err.size,
                              ((de - dt) ** 2).sum(), dt.size])
                sums[name] += s
                if sensor is None:
                    per_episode.append(s[0] / s[1])
                    print(f"{data.name} #{i}: slope of node changes {s[0] / s[1]:.4f}, of axial length {s[2] / s[3]:.4f}")
    s = sums["recorded"]
    doc = {"episodes": len(per_episode), "slope_nodes": s[0] / s[1], "gain_nodes": s[1] / s[0],
           "slope_length": s[2] / s[3], "gain_length": s[3] / s[2], "node_error_mm": 1000 * s[4] / s[5],
           "change_rms_mm": 1000 * np.sqrt(s[6] / s[7]),
           "slope_nodes_per_episode": {"median": float(np.median(per_episode)), "min": float(np.min(per_episode)),
                                       "max": float(np.max(per_episode))},
           "unplay_mm": args.unplay}
    print(f"pooled over {len(per_episode)} episodes: node changes slope {doc['slope_nodes']:.4f} "
          f"(gain {doc['gain_nodes']:.4f}), axial length slope {doc['slope_length']:.4f} (gain {doc['gain_length']:.4f}), "
          f"mean node error {doc['node_error_mm']:.3f} mm, rms error of the 0.1 s node changes {doc['change_rms_mm']:.3f} mm")
    if args.effects:
        doc["effects"] = {}
        for name, s in sums.items():
            doc["effects"][name] = {"slope_nodes": s[0] / s[1], "slope_length": s[2] / s[3], "node_error_mm": 1000 * s[4] / s[5],
                                    "change_rms_mm": 1000 * np.sqrt(s[6] / s[7])}
            print(f"{name:>26}: node-change slope {s[0] / s[1]:.4f}, axial length {s[2] / s[3]:.4f}, "
                  f"mean node error {1000 * s[4] / s[5]:.3f} mm, change rms {1000 * np.sqrt(s[6] / s[7]):.3f} mm")
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
