"""Timing of the streaming recognizers: ``python -m recog.bench [--threads 1] [--steps 5000]``.

The thread count is set only inside :func:`time_step` (and restored afterwards), never at import.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
import torch

from simdata.params import GEOMETRY

from .model import N_READINGS, N_VALVES, ModelConfig, ShapeLSTM, ShapeRecognizer

log = logging.getLogger("recog.bench")


def time_step(recognizer, n_steps: int = 2000, warmup: int = 200, threads: int | None = 1,
              seed: int = 0) -> dict[str, float]:
    """Seconds per ``recognizer.step`` call on synthetic readings.

    Parameters
    ----------
    recognizer
        Anything with ``n_units``, ``reset()`` and ``step(readings (U, 24), valves (U, 2))``.
    n_steps, warmup : int
        Timed and untimed calls.
    threads : int or None
        ``torch.set_num_threads`` for the measurement (restored afterwards); None leaves it.
    seed : int
        Seed of the synthetic inputs.

    Returns
    -------
    dict
        ``mean_s``, ``median_s``, ``p99_s`` per call, and ``threads``.
    """
    rng = np.random.default_rng(seed)
    U = recognizer.n_units
    n_inputs = 64
    readings = GEOMETRY.rest_thread_length + 0.005 * rng.standard_normal((n_inputs, U, N_READINGS))
    valves = rng.uniform(0.0, 1.0, (n_inputs, U, N_VALVES))
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        recognizer.reset()
        for k in range(warmup):
            recognizer.step(readings[k % n_inputs], valves[k % n_inputs])
        times = np.empty(n_steps)
        clock = time.perf_counter
        for k in range(n_steps):
            t0 = clock()
            recognizer.step(readings[k % n_inputs], valves[k % n_inputs])
            times[k] = clock() - t0
    finally:
        torch.set_num_threads(old)
    return {"mean_s": float(times.mean()), "median_s": float(np.median(times)),
            "p99_s": float(np.percentile(times, 99)), "threads": float(threads or old)}


def main(argv: list[str] | None = None) -> int:
    """CLI: time the default-size ShapeLSTM recognizer for 5 units (untrained weights)."""
    p = argparse.ArgumentParser(prog="python -m recog.bench", description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--hidden", type=int, default=ModelConfig.hidden_size)
    p.add_argument("--layers", type=int, default=ModelConfig.num_layers)
    p.add_argument("--neighbour-valves", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = ModelConfig(hidden_size=args.hidden, num_layers=args.layers, neighbour_valves=args.neighbour_valves)
    r = time_step(ShapeRecognizer(ShapeLSTM(cfg, seed=0), n_units=5), n_steps=args.steps, threads=args.threads)
    log.info("ShapeLSTM %s, 5 units, %d thread(s): step mean %.1f us, median %.1f us, p99 %.1f us",
             cfg, args.threads, r["mean_s"] * 1e6, r["median_s"] * 1e6, r["p99_s"] * 1e6)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
