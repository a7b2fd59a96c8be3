"""How much of the threads' motion the sensor's hysteresis hides, in gripping units and in moving ones.

Over 0.1 s intervals (the smoother's keyframes) of a dataset's crawls, for every taut thread: the
size of its true length change, and what the sensor's play operator alone (``simdata.sensors``,
the dataset's band, no noise) passes of it, split by whether the unit pressed the wall on opposite
sides over the whole interval (``contact_truth/bilateral``: an anchored unit) or not.  A gripping
unit's threads move by a fraction of a millimetre, well inside the band (about 1.2 mm at 80 mm
and 1.5 %), so after any reversal its readings stand still: the slip the pad model has to predict
is largely invisible in the readings (``docs/mapping.md``).

    .venv/bin/python bench/sensor_band.py REC11 --split val --episodes 4
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    import h5py

    from simdata.params import GEOMETRY
    from simdata.sensors import SensorModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="dataset folder")
    ap.add_argument("--split", default="val")
    ap.add_argument("--episodes", type=int, default=4, help="first N episodes of the split")
    args = ap.parse_args(argv)
    info = json.loads((args.data / "info.json").read_text())
    band = float(info["sensor"]["hysteresis"])
    play = SensorModel(noise=0.0, hysteresis=band, drift_per_minute=0.0, bits=0)
    l0 = GEOMETRY.natural_length  # a thread shorter than this is slack and reads l0
    step = max(1, int(round(0.1 * float(info["rate_hz"]))))
    acc = {"anchored": [[], []], "moving": [[], []]}
    for e in [e for e in info["episodes"] if e["split"] == args.split][: args.episodes]:
        with h5py.File(args.data / e["file"], "r") as f:
            x = f["thread/length"][...]
            bilateral = f["contact_truth/bilateral"][...].astype(bool)
        y = play.apply(x, float(info["rate_hz"]), None)
        k = np.arange(0, len(x) - step, step)
        dx, dy = x[k + step] - x[k], y[k + step] - y[k]
        held = np.stack([bilateral[k + i] for i in range(step + 1)]).all(axis=0)[..., None]  # (n, U, 1)
        taut = (x[k] > l0 + 2e-4) & (x[k + step] > l0 + 2e-4)
        for name, m in (("anchored", held & taut), ("moving", ~held & taut)):
            acc[name][0].append(np.abs(dx[m]))
            acc[name][1].append(np.abs(dy[m]))
    doc = {"hysteresis": band, "interval_s": step / float(info["rate_hz"])}
    for name, (ax, ay) in acc.items():
        ax, ay = np.concatenate(ax), np.concatenate(ay)
        doc[name] = {"thread_intervals": int(len(ax)), "true_change_median_mm": 1000 * float(np.median(ax)),
                     "true_change_rms_mm": 1000 * float(np.sqrt(np.mean(ax ** 2))),
                     "still_share": float(np.mean(ay < 1e-9)), "passed_share": float(ay.sum() / ax.sum())}
        d = doc[name]
        print(f"{name:>9}: {d['thread_intervals']} taut thread-intervals of {1000 * doc['interval_s']:.0f} ms; true change "
              f"median {d['true_change_median_mm']:.3f} mm (rms {d['true_change_rms_mm']:.3f}); the play operator "
              f"stands still on {100 * d['still_share']:.1f} % and passes {100 * d['passed_share']:.1f} % of the motion")
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
