"""Validation error against the number of training worlds (the data-size curve of docs/training.md).

    .venv/bin/python bench/data_curve.py --data /work/data/rec2_v1 [/work/data/rec6 ...] \
        --config configs/recog_default.yaml --worlds 24,48,96,0 --max-steps 500 --out runs/curve \
        [--seeds 0,1]

Trains one run per entry of ``--worlds`` and seed (``TrainConfig.train_worlds``: the first N
training episodes, each its own world, taken from each dataset in proportion to its share; 0 =
all) with otherwise identical settings and the same step budget,
and writes ``OUT/curve.json`` (``train_worlds``, ``train_frames``, best ``val_mean_mm``, step,
training seconds) and prints one line per run.  Each run is resumable (its own run directory).
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from training.config import TrainConfig  # noqa: E402
from training.train import train  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, nargs="+", help="one or more dataset directories")
    p.add_argument("--config", required=True, type=pathlib.Path)
    p.add_argument("--worlds", default="24,48,96,0", help="comma-separated train_worlds values (0: all)")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--eval-interval", type=int, default=250)
    p.add_argument("--seeds", default="0", help="comma-separated training seeds (one run each per world count)")
    p.add_argument("--out", required=True, type=pathlib.Path)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    rows = []
    data = args.data if len(args.data) > 1 else args.data[0]
    for n in (int(x) for x in args.worlds.split(",") if x.strip()):
        for seed in (int(x) for x in args.seeds.split(",") if x.strip()):
            cfg = TrainConfig.from_file(args.config, data=data, train_worlds=n, max_steps=args.max_steps,
                                        eval_interval=args.eval_interval, seed=seed)
            run = args.out / (f"worlds_{n or 'all'}" + (f"_seed{seed}" if seed else ""))
            s = train(cfg, run, resume=(run / "checkpoints").is_dir(), progress=False)
            row = {"train_worlds": s["train_episodes"], "seed": seed, "train_frames": s["train_frames"],
                   "val_mean_mm": s["best_val_mean_mm"], "best_step": s["best_step"], "steps": s["step"],
                   "train_time_s": s["train_time_s"], "run": str(run)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    by_n: dict = {}
    for r in rows:
        by_n.setdefault(r["train_worlds"], []).append(r["val_mean_mm"])
    for n, v in sorted(by_n.items()):
        print(f"{n:5d} worlds: val mean {np.mean(v):.3f} mm, sd {np.std(v, ddof=1) if len(v) > 1 else 0.0:.3f} "
              f"over {len(v)} seed(s)")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "curve.json").write_text(json.dumps({"config": str(args.config), "data": args.data, "seeds": args.seeds,
                                                     "max_steps": args.max_steps, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
