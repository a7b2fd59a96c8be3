"""Speed of shape recognition: training throughput, time to the accuracy target, streaming inference.

    .venv/bin/python bench/recog_speed.py [--data /work/data/rec2_v1] [--config configs/recog_default.yaml]
                                          [--run RUN] [--threads 1,2] [--steps 60] [--json OUT.json]

Prints

* training samples/s (windows of ``config.window`` frames x 5 units per sample) of the default
  config's model and batch, for each torch thread count in ``--threads``, measured on real windows
  of the dataset (the first 20 training episodes) after 5 untimed steps;
* from a finished run (``--run``, its ``metrics.csv`` and ``summary.json``): the training wall time
  until the validation mean node error first reached ``--target-mm`` (1.3 mm), and in all;
* streaming inference per robot step (5 units, one torch thread, ``ShapeRecognizer.step``) of the
  shipped default model (``recog.load_default()``), of the MLP of ``--mlp`` if given, and of the
  geometric baseline (a few hundred steps).

The machine is shared: samples/s depends on what else runs (with 2 threads, another busy process
can slow torch down several-fold; 1 thread is steadier).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recog import GeometricBaseline, ShapeRecognizer, load_default, load_model  # noqa: E402
from recog.bench import time_step  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.data import Windows, fit_normalizer, gather, load_split  # noqa: E402
from training.train import build_model, build_optimizer, read_metrics, shape_loss  # noqa: E402


def training_throughput(config: TrainConfig, data, threads: int, steps: int, warmup: int = 5) -> dict:
    """Samples (windows) per second of optimiser steps of ``config`` on real windows."""
    split = load_split(data, "train", max_episodes=20)
    window = min(config.window, int(split.episode_lengths.min()))
    windows = Windows(split.episode_lengths, window, config.stride)
    model = build_model(config, fit_normalizer(split))
    opt = build_optimizer(model, config)
    rng = np.random.default_rng(0)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        times = []
        for k in range(warmup + steps):
            r, v, s = gather(split, windows.base[rng.integers(0, len(windows), config.batch_size)], window)
            t0 = time.perf_counter()
            pred, _ = model(r, v)
            loss = shape_loss(model, pred[:, config.burn_in:], s[:, config.burn_in:], config.loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip or 1e9)
            opt.step()
            if k >= warmup:
                times.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(old)
    t = np.array(times)
    return {"threads": threads, "ms_per_step_median": float(np.median(t) * 1e3),
            "samples_per_s": float(config.batch_size / np.median(t)), "window": window, "batch_size": config.batch_size}


def time_to_target(run: pathlib.Path, target_mm: float) -> dict:
    """Training seconds until ``val_mean_mm <= target_mm`` (from the run's metrics.csv)."""
    rows = read_metrics(run / "metrics.csv")
    hit = next((r for r in rows if math.isfinite(r["val_mean_mm"]) and r["val_mean_mm"] <= target_mm), None)
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    return {"run": str(run), "target_mm": target_mm, "reached_at_step": int(hit["step"]) if hit else None,
            "seconds_to_target": hit["elapsed_s"] if hit else None, "total_train_s": summary.get("train_time_s"),
            "best_val_mean_mm": summary.get("best_val_mean_mm"), "steps": summary.get("step"),
            "median_samples_per_s": summary.get("samples_per_s"), "threads": summary.get("threads")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="/work/data/rec2_v1")
    p.add_argument("--config", default=str(ROOT / "configs" / "recog_default.yaml"))
    p.add_argument("--run", help="finished training run (metrics.csv) for the time to the target")
    p.add_argument("--mlp", help="trained MLP (run or model directory) to time as well")
    p.add_argument("--target-mm", type=float, default=1.3)
    p.add_argument("--threads", default="1,2", help="torch thread counts for the training throughput")
    p.add_argument("--steps", type=int, default=60, help="timed training steps per thread count")
    p.add_argument("--stream-steps", type=int, default=5000)
    p.add_argument("--json", help="also write the figures to this JSON file")
    args = p.parse_args(argv)

    out: dict = {}
    config = TrainConfig.from_file(args.config)
    if pathlib.Path(args.data).is_dir():
        out["training"] = []
        for th in (int(x) for x in args.threads.split(",") if x.strip()):
            r = training_throughput(config, args.data, th, args.steps)
            out["training"].append(r)
            print(f"training ({config.kind} {config.model.hidden_size}x{config.model.num_layers}, batch "
                  f"{r['batch_size']} x {r['window']} frames x 5 units), {th} thread(s): "
                  f"{r['ms_per_step_median']:.1f} ms/step, {r['samples_per_s']:.0f} samples/s "
                  f"({r['samples_per_s'] * r['window']:.0f} frames/s)")
    else:
        print(f"no dataset at {args.data}: training throughput skipped")
    if args.run:
        r = time_to_target(pathlib.Path(args.run), args.target_mm)
        out["time_to_target"] = r
        reached = (f"{r['seconds_to_target']:.0f} s (step {r['reached_at_step']})" if r["seconds_to_target"] is not None
                   else "not reached")
        total = f"{r['total_train_s']:.0f} s" if r["total_train_s"] is not None else "n/a"
        print(f"run {r['run']}: val mean <= {args.target_mm} mm after {reached}; training took {total} in all "
              f"({r['steps']} steps, best val {r['best_val_mean_mm']:.3f} mm, {r['threads']} thread(s))")

    stream = {}
    rec = ShapeRecognizer(load_default(), n_units=5)
    stream["default_lstm"] = time_step(rec, n_steps=args.stream_steps, threads=1)
    if args.mlp:
        from training.evaluate import resolve_model_dir

        stream["mlp"] = time_step(ShapeRecognizer(load_model(resolve_model_dir(args.mlp))[0], 5),
                                  n_steps=args.stream_steps, threads=1)
    stream["geometric"] = time_step(GeometricBaseline(n_units=5), n_steps=200, warmup=20, threads=1)
    out["streaming"] = stream
    for name, r in stream.items():
        print(f"streaming {name}, 5 units, 1 thread: mean {r['mean_s'] * 1e6:.0f} us, median "
              f"{r['median_s'] * 1e6:.0f} us, p99 {r['p99_s'] * 1e6:.0f} us per robot step")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
