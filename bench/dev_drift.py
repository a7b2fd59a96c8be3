"""Drift of the headline smoother on the development crawls, for choosing models and defaults.

Maps each given episode as ``mapping run``'s headline does (shipped MLP recogniser with its sigma,
learned contact detector, learned pad models for recognised shapes, IMU tilt, follow-the-leader
map factors) and prints the drift of the cycle-mean path per crawl, then the mean and median.
These crawls are never scored in the benchmark: record them with ``bench/dev_crawls.py OUT`` (D3's
val crawls are episodes 7 and 12 of D3, ``docs/mapping.md``).

``--pad-models DIR`` takes the pad models from a folder laid out like ``mapping/motion_models``
(``pad_all``, ``pad_all_recognised``, ...) and ``--detector DIR`` a contact detector saved by
``mapping contact-train``, so candidates can be compared before they are shipped;
``--true-shapes`` feeds the true shapes instead of the recognised ones; ``--sensors touch`` maps
without the IMU (the touch-only headline: ``pad_touch`` models, no tilt).

    .venv/bin/python bench/dev_drift.py OUT/dev-*/episode D3#7 D3#12 [--pad-models DIR] [--true-shapes]
        [--sensors all|touch] [--motion] [--detector DIR] [--smoother FIELD=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    from mapping import evaluate as E
    from mapping import explore as X
    from mapping import motion as MO
    from mapping import smoother as SM
    from mapping.contact_detect import LearnedDetector, detect_episode, load_default_detector
    from simdata.sensors import ImuModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", nargs="+", help="dataset folders, DIR or DIR#INDEX (default index 0)")
    ap.add_argument("--pad-models", type=Path, default=None, help="folder of pad models (default: the shipped ones)")
    ap.add_argument("--detector", type=Path, default=None, help="contact detector folder (default: the shipped one of --sensors)")
    ap.add_argument("--true-shapes", action="store_true")
    ap.add_argument("--sensors", choices=("all", "touch"), default="all")
    ap.add_argument("--motion", action="store_true", help="add the learned motion factors (the ablation's _motion)")
    ap.add_argument("--smoother", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a SmootherConfig field (repeatable), e.g. gravity_sigma=0.01")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.smoother:
        name, _, value = item.partition("=")
        default = getattr(SM.SmootherConfig(), name)
        if isinstance(default, bool):
            overrides[name] = value.lower() in ("1", "true", "yes")
        elif value.lower() == "none":  # an optional figure left to its fallback (e.g. imu_free_sigma)
            overrides[name] = None
        else:  # numeric fields; a None default (the gyro bias figures) takes a float
            overrides[name] = float(value) if default is None else type(default)(value)
    shapes_kind = "true" if args.true_shapes else "recognised"
    models: dict = {}
    if args.pad_models is not None:  # predict_pads looks models up in this cache first
        for name in (MO.model_name("pad", args.sensors), MO.model_name("pad", args.sensors, "recognised")):
            models[name] = MO.load_motion(args.pad_models / name)
    recognizer, _ = X.load_recognizer(None)
    detector = load_default_detector(args.sensors) if args.detector is None else LearnedDetector.load(args.detector)
    rows = []
    for spec in args.episodes:
        path, _, index = spec.partition("#")
        rec = X.load_episode(path, int(index or 0))
        T, rate = len(rec["time"]), rec["rate"]
        contact = detect_episode(detector, rec, imu=args.sensors == "all")
        idx = SM.keyframes(T, rate)
        imu = {"gyro": rec["imu_gyro"], "accel": rec["imu_accel"]} if args.sensors == "all" else {}
        pads = MO.predict_pads(rec["readings"], rec["valves"], idx, **imu, sensors=args.sensors, shapes=shapes_kind,
                               models=models)
        if args.true_shapes:
            shapes, sigma = rec["shapes_true"], None
        else:
            shapes, sigma = X.recognise(recognizer, rec["readings"], rec["valves"])
        err = 1000 * float(np.linalg.norm(shapes - rec["shapes_true"], axis=-1).mean())
        if imu and rec["imu_model"]:
            imu["imu_model"] = ImuModel(**rec["imu_model"])
        motion = None
        if args.motion:
            motion = MO.load_motion(sensors=args.sensors, target="motion").predict(
                rec["readings"], rec["valves"], idx, rec["imu_gyro"] if imu else None, rec["imu_accel"] if imu else None)
        odo = SM.smooth(shapes, contact, rec["R"][0], rec["t"][0], rate, pads=pads, node_sigma=sigma, motion=motion,
                        **imu, config=SM.SmootherConfig(pad_reach=X.EFFECTIVE_PAD_REACH, **overrides))
        score = E.M.score_trajectory(X.body_path(odo.nodes, rec["period"], rate), X.body_path(rec["nodes"], rec["period"], rate))
        rows.append({"episode": spec, "recognition_mm": round(err, 3), "drift_pct": round(float(score["drift_pct"]), 2)})
        print(f"{spec}: recognition {err:.2f} mm, drift {score['drift_pct']:.1f} %", flush=True)
    drift = [r["drift_pct"] for r in rows]
    doc = {"shapes": shapes_kind, "sensors": args.sensors, "motion": args.motion, "smoother": overrides, "pad_models": str(args.pad_models or MO.MODEL_ROOT),
           "detector": str(args.detector or "shipped"), "crawls": rows,
           "mean_drift_pct": round(float(np.mean(drift)), 2), "median_drift_pct": round(float(np.median(drift)), 2)}
    print(f"mean drift {doc['mean_drift_pct']:.2f} %, median {doc['median_drift_pct']:.2f} % over {len(rows)} crawls")
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
