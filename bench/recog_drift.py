"""Node error over episode time, recorded vs clean readings: how much of the growth is sensor drift.

    .venv/bin/python bench/recog_drift.py --data /work/data/rec2_v1 [--split test] MODEL [MODEL ...]

For every model (run or model directory), the mean node error (mm) over all frames of the split
in the bins 0-10, 10-30, 30-60, 60-120 and 120-300 s since the episode start (empty bins of
shorter episodes are null) and overall, with the recorded
readings and with readings re-made from the true lengths at the ``clean`` sensor level (no noise,
hysteresis or drift).  Prints one JSON line per model and level.

``--components`` also re-makes the readings from the true lengths with one effect of the default
sensor at a time (white noise, hysteresis, drift, quantisation) and with the default less one
of them, so the error each effect costs is the difference to ``clean`` (or to ``default``):
what a model with memory could at most win back by compensating it.  Each is the mean (and sd)
over ``--draws`` sensor draws: the drift is a random walk, and one draw moves the figures by a
few per cent.

    .venv/bin/python bench/recog_drift.py --data /work/data/rec9_long6 --components recog/default_mlp
    .venv/bin/python bench/recog_drift.py --data RUNS/*/episode --split all --components recog/default_mlp
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recog import load_model_dir  # noqa: E402
from simdata.dataset import Dataset  # noqa: E402
from training.data import join_splits, load_split  # noqa: E402
from simdata.sensors import SensorModel  # noqa: E402
from training.evaluate import node_errors_mm, predict_split, readings_at_level  # noqa: E402

BINS = ((0, 10), (10, 30), (30, 60), (60, 120), (120, 300))


#: One effect of the default sensor at a time, and the default less one (``--components``).
_OFF = {"noise": 0.0, "hysteresis": 0.0, "drift_per_minute": 0.0, "bits": 0}
COMPONENTS = {"default": SensorModel(),
              **{f"{k} only": SensorModel(**{o: v for o, v in _OFF.items() if o != k}) for k in _OFF},
              **{f"no {k}": SensorModel(**{k: v}) for k, v in _OFF.items()}}


def _mean(x: np.ndarray) -> float | None:
    return float(x.mean()) if len(x) else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, nargs="+", help="one or more datasets (their splits are joined), "
                   "e.g. the episode folders of mapping explore runs with --split all")
    p.add_argument("--split", default="test", help="train, val, test or all")
    p.add_argument("--components", action="store_true", help="also one sensor effect at a time (see above)")
    p.add_argument("--draws", type=int, default=3, help="with --components: sensor draws (seeds 0..N-1) averaged")
    p.add_argument("models", nargs="+")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    sets = [Dataset(d) for d in args.data]
    ds = sets[0]
    if any(d.rate_hz != ds.rate_hz for d in sets):
        raise SystemExit("recog_drift: the datasets differ in frame rate")
    names = ("train", "val", "test") if args.split == "all" else (args.split,)
    parts = [load_split(d, n, with_lengths=True) for d in sets for n in names]
    sp = join_splits([q for q in parts if q.n_episodes])
    ep = np.repeat(np.arange(sp.n_episodes), sp.episode_lengths)
    t = (np.arange(len(sp.readings)) - sp.starts[ep]) / ds.rate_hz
    for name in args.models:
        model, _ = load_model_dir(name)
        for level in ("recorded", "clean"):
            r = sp.readings if level == "recorded" else readings_at_level(sp, "clean", ds.rate_hz, 0).astype(np.float32)
            e = node_errors_mm(predict_split(model, r, sp), sp.shapes)
            row = {"model": name, "readings": level, "bins_s": BINS,
                   "mean_mm": [_mean(e[(t >= a) & (t < b)]) for a, b in BINS], "all_mm": float(e.mean())}
            print(json.dumps(row), flush=True)
        if args.components:
            for label, sm in COMPONENTS.items():
                # each sensor draw is one realisation of the drift's random walk: average over draws
                v = [float(node_errors_mm(predict_split(model, readings_at_level(sp, sm, ds.rate_hz, k).astype(np.float32),
                                                         sp), sp.shapes).mean()) for k in range(args.draws)]
                print(json.dumps({"model": name, "readings": label, "draws": args.draws, "all_mm": float(np.mean(v)),
                                  "sd_mm": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
