"""Record the development crawls: the explore worlds that defaults are chosen on, never scored.

The set of ``docs/mapping.md`` ("The development crawls"), recorded as ``mapping explore`` records
them (six pads, explore gait and sensors) but not mapped: the cave and pipe of seed 100 at 150 s
and 250 s, and of seeds 101 and 102 at 250 s (D3's two val crawls come with D3 itself).  Each goes
to ``OUT/dev-<world><seed>-<seconds>/episode`` (a one-episode dataset for ``mapping run`` or the
smoother directly); existing ones are kept, so a run resumes.  ``--falls`` records instead the
fall crawls (explore pipes of seeds 212, 220 and 224, 150 s: each holds a shaft going down, and
the robot falls 0.2-1 m in it), on which fall handling is developed; like the others, never scored.
``--seeds A-B`` records instead the cave and pipe of each seed from A to B at 250 s (``more-...``):
eleven crawls do not resolve drift differences under about a point (``docs/mapping.md``), so
seeds 103-107 and 108-115 extend the set (the benchmark's seeds 0-9 stay held out; seeds below 100 are refused).

    .venv/bin/python bench/dev_crawls.py OUT [--workers 2] [--falls | --seeds 103-107]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

CRAWLS = [("cave", 100, 150.0), ("pipe", 100, 150.0), ("cave", 100, 250.0), ("pipe", 100, 250.0),
          ("cave", 101, 250.0), ("pipe", 101, 250.0), ("cave", 102, 250.0), ("pipe", 102, 250.0)]
FALL_CRAWLS = [("pipe", 212, 150.0), ("pipe", 220, 150.0), ("pipe", 224, 150.0)]


def record_one(out: Path, world: str, seed: int, seconds: float) -> Path | str:
    """Record one crawl into ``out / "episode"`` (skipped if it exists); a world without a safe
    start (``simdata.sim.PlacementError``) returns the reason instead."""
    from mapping import explore as X
    from simdata.sim import PlacementError

    target = out / "episode"
    if (target / "info.json").is_file():
        return target
    config = X.ExploreConfig(world=world, seed=seed, max_time=seconds, video=False)
    try:
        arrays, attrs = X.record_crawl(config, X._world(config))
    except PlacementError as exc:
        return f"skipped {out.name}: {exc}"
    X.save_episode(target, arrays, attrs, config.rate, config.sensor)
    return target


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--falls", action="store_true", help="record the fall crawls instead")
    ap.add_argument("--seeds", default=None, metavar="A-B", help="record the caves and pipes of seeds A..B at 250 s instead")
    a = ap.parse_args(argv)
    prefix, crawls = ("fall", FALL_CRAWLS) if a.falls else ("dev", CRAWLS)
    if a.seeds:
        lo, _, hi = a.seeds.partition("-")
        try:
            seeds = range(int(lo), int(hi or lo) + 1)
        except ValueError:
            ap.error(f"--seeds {a.seeds!r}: expected A-B")
        if any(s < 100 for s in seeds):
            ap.error("--seeds: seeds below 100 include the benchmark's held-out worlds")
        prefix, crawls = "more", [(w, s, 250.0) for s in seeds for w in ("cave", "pipe")]
    jobs = [(a.out / f"{prefix}-{w}{s}-{int(t)}", w, s, t) for w, s, t in crawls]
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as pool:
        done = list(pool.map(record_one, *zip(*jobs)))
    for d in done:
        print(d, flush=True)
    return done


if __name__ == "__main__":
    main()
