"""Node error over episode time, recorded vs clean readings: how much of the growth is sensor drift.

    .venv/bin/python bench/recog_drift.py --data /work/data/rec2_v1 [--split test] MODEL [MODEL ...]

For every model (run or model directory), the mean node error (mm) over all frames of the split
in the bins 0-10, 10-30 and 30-60 s since the episode start and overall, with the recorded
readings and with readings re-made from the true lengths at the ``clean`` sensor level (no noise,
hysteresis or drift).  Prints one JSON line per model and level.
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
from training.data import load_split  # noqa: E402
from training.evaluate import node_errors_mm, predict_split, readings_at_level  # noqa: E402

BINS = ((0, 10), (10, 30), (30, 60))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("models", nargs="+")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ds = Dataset(args.data)
    sp = load_split(ds, args.split, with_lengths=True)
    ep = np.repeat(np.arange(sp.n_episodes), sp.episode_lengths)
    t = (np.arange(len(sp.readings)) - sp.starts[ep]) / ds.rate_hz
    for name in args.models:
        model, _ = load_model_dir(name)
        for level in ("recorded", "clean"):
            r = sp.readings if level == "recorded" else readings_at_level(sp, "clean", ds.rate_hz, 0).astype(np.float32)
            e = node_errors_mm(predict_split(model, r, sp), sp.shapes)
            row = {"model": name, "readings": level, "bins_s": BINS,
                   "mean_mm": [float(e[(t >= a) & (t < b)].mean()) for a, b in BINS], "all_mm": float(e.mean())}
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
