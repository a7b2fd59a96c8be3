"""The ``mapping`` console script: ``explore`` (simulate, recognise, map, score, report) and ``report``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path


def _explore(args) -> int:
    from tqdm import tqdm

    from .explore import ExploreConfig, ExploreError, explore

    try:
        config = ExploreConfig(world=args.world, seed=args.seed, length=args.length, travel=args.travel,
                               max_time=args.max_time, mode=args.mode, model=args.model, video=not args.no_video)
        if config.mode == "estimated" or config.model is not None:
            from .explore import load_recognizer

            load_recognizer(config.model)  # fail on a bad or missing model before simulating
    except (ExploreError, ValueError, FileNotFoundError) as exc:
        print(f"mapping explore: error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=round(config.target_travel, 2), desc="explore", unit="m", disable=args.no_progress,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} m [{elapsed}<{remaining}]")

    def progress(stage, travelled):
        bar.n = round(min(max(travelled, 0.0), config.target_travel), 3)
        bar.refresh()

    metrics = explore(config, args.out, progress=progress)
    bar.close()
    keys = ("accuracy_mm", "completeness_mm", "chamfer_l1_mm", "fscore", "ate_mm", "drift_pct", "path_length_m")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(f"wrote {Path(args.out) / 'report.html'}")
    return 0


def _report(args) -> int:
    from .explore import ExploreError, load_run
    from .report import write_report

    try:
        runs = [load_run(d) for d in args.dirs]
    except (ExploreError, OSError, KeyError) as exc:
        print(f"mapping report: error: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path(args.dirs[0]).parent
    path = write_report(out, runs, title="Mapping by touch: comparison", filename="comparison.html")
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mapping", description="Mapping by touch with the soft tensegrity robot.")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("explore", help="crawl into a world and map it by touch")
    p.add_argument("--world", default="cave", help="cave, pipe, channel, bend or vertical")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--length", type=float, default=3.0, help="centre-line length of the world, m")
    p.add_argument("--travel", type=float, help="stop after this much travel, m (default length - 1)")
    p.add_argument("--max-time", type=float, default=500.0, help="simulated time limit, s")
    p.add_argument("--model", help="recogniser run or model folder (default: the shipped model)")
    p.add_argument("--mode", default="estimated", help="estimated or oracle")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_explore)
    p = sub.add_parser("report", help="compare several explore runs in one page")
    p.add_argument("dirs", nargs="+", help="explore output folders")
    p.add_argument("--out", type=Path, help="where to write comparison.html (default: beside the first run)")
    p.set_defaults(func=_report)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
