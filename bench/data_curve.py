"""Validation error against the number of training worlds (the data-size curve of docs/training.md).

    .venv/bin/python bench/data_curve.py --data /work/data/rec2_v1 --config configs/recog_default.yaml \
        --worlds 24,48,96,0 --max-steps 500 --out runs/curve [--seed 0]

Trains one run per entry of ``--worlds`` (``TrainConfig.train_worlds``: the first N training
episodes, each its own world; 0 = all) with otherwise identical settings and the same step budget,
and writes ``OUT/curve.json`` (``train_worlds``, ``train_frames``, best ``val_mean_mm``, step,
training seconds) and prints one line per run.  Each run is resumable (its own run directory).
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from training.config import TrainConfig  # noqa: E402
from training.train import train  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--config", required=True, type=pathlib.Path)
    p.add_argument("--worlds", default="24,48,96,0", help="comma-separated train_worlds values (0: all)")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--eval-interval", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, type=pathlib.Path)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    rows = []
    for n in (int(x) for x in args.worlds.split(",") if x.strip()):
        cfg = TrainConfig.from_file(args.config, data=args.data, train_worlds=n, max_steps=args.max_steps,
                                    eval_interval=args.eval_interval, seed=args.seed)
        run = args.out / f"worlds_{n or 'all'}"
        s = train(cfg, run, resume=(run / "checkpoints").is_dir(), progress=False)
        row = {"train_worlds": s["train_episodes"], "train_frames": s["train_frames"], "val_mean_mm": s["best_val_mean_mm"],
               "best_step": s["best_step"], "steps": s["step"], "train_time_s": s["train_time_s"], "run": str(run)}
        rows.append(row)
        print(json.dumps(row))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "curve.json").write_text(json.dumps({"config": str(args.config), "data": args.data, "seed": args.seed,
                                                     "max_steps": args.max_steps, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
