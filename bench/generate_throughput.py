"""Dataset generation throughput: 1 worker vs 2 workers on the same episodes.

Prints simulated robot-seconds per wall second per core, episodes per hour, the 1 -> 2 worker
speed-up, and the dataset size per simulated hour (MB).  Settling (3 s of simulation per episode)
counts as work but not as recorded robot-seconds.

    .venv/bin/python bench/generate_throughput.py [--episodes 4] [--duration 10]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from simdata.generate import GenerateConfig, generate_dataset


def _run(config: GenerateConfig, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        info = generate_dataset(Path(tmp), config, workers=workers)
        wall = time.perf_counter() - t
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    robot_s = sum(e["n_frames"] for e in info["episodes"]) / config.rate
    return {"workers": workers, "wall_s": round(wall, 2), "robot_s": robot_s,
            "robot_s_per_wall_s_per_core": round(robot_s / wall / workers, 2),
            "episodes_per_hour": round(3600 * len(info["episodes"]) / wall, 1),
            "mb_per_sim_hour": round(size / 1e6 * 3600 / robot_s, 1)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--worlds", default="cave,pipe,channel")
    args = ap.parse_args(argv)
    config = GenerateConfig(episodes=args.episodes, duration=args.duration, worlds=args.worlds, seed=123)
    one = _run(config, 1)
    two = _run(config, 2)
    out = {"one_worker": one, "two_workers": two, "speedup_1_to_2": round(one["wall_s"] / two["wall_s"], 2)}
    for k, v in out.items():
        print(f"{k}: {v}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
