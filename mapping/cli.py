"""The ``mapping`` console script.

``explore`` records one crawl (into ``OUT/episode``) and maps it; ``run`` maps recorded episodes of
any dataset without simulating; ``benchmark`` runs explorations over worlds and seeds and
aggregates them; ``report`` compares explore/run output folders in one page.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from .smoother import SmootherError


def _explore(args) -> int:
    from tqdm import tqdm

    from simdata.dataset import DatasetError

    from .explore import ExploreConfig, ExploreError, explore

    from simdata.config import values_from_args

    try:
        config = ExploreConfig(**values_from_args(ExploreConfig, args))
        if config.mode == "estimated" or config.model is not None:
            from .explore import load_recognizer

            load_recognizer(config.model)  # fail on a bad or missing model before simulating
    except (ExploreError, SmootherError, ValueError, FileNotFoundError) as exc:
        print(f"mapping explore: error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=round(config.target_travel, 2), desc="explore: simulate", unit="m", disable=args.no_progress,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} m [{elapsed}]")

    def progress(stage, travelled):
        if stage == "simulate":
            bar.n = round(min(max(travelled, 0.0), config.target_travel), 3)
        bar.set_description(f"explore: {stage}")
        bar.refresh()

    from simdata.sim import SimulationDiverged

    try:
        metrics = explore(config, args.out, progress=progress)
    except (DatasetError, SimulationDiverged, ValueError) as exc:  # e.g. no safe start in this world
        bar.close()
        print(f"mapping explore: error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    keys = ("accuracy_mm", "completeness_mm", "chamfer_l1_mm", "fscore", "ate_mm", "drift_pct", "path_length_m")
    print(json.dumps({k: metrics[k] for k in keys}))
    print(f"wrote {Path(args.out) / 'report.html'}")
    return 0


def _run(args) -> int:
    from simdata.dataset import DatasetError

    from .explore import ExploreError, run

    try:
        episodes = None if args.episodes is None else [int(k) for k in args.episodes.split(",") if k.strip()]
    except ValueError:
        print(f"mapping run: error: --episodes must be comma-separated episode indices, got {args.episodes!r}",
              file=sys.stderr)
        return 2
    try:
        results = run(args.data, args.out, episodes=episodes, mode=args.mode, model=args.model, odometry=args.odometry,
                      grip=args.grip, sensors=args.sensors, ablation=args.ablation,
                      progress=None if args.no_progress else (lambda stage, x: print(f"mapping run: {stage}",
                                                                                     file=sys.stderr)))
    except (DatasetError, ExploreError, SmootherError, ValueError, FileNotFoundError) as exc:
        print(f"mapping run: error: {exc}", file=sys.stderr)
        return 2
    keys = ("chamfer_l1_mm", "fscore", "drift_pct")
    for m in results:
        print(json.dumps({k: m[k] for k in keys}))
    print(f"wrote {args.out}")
    return 0


def _benchmark(args) -> int:
    from tqdm import tqdm

    from .benchmark import BenchmarkConfig, benchmark
    from .explore import ExploreError

    from simdata.config import values_from_args

    try:
        config = BenchmarkConfig(**values_from_args(BenchmarkConfig, args))
    except (ExploreError, SmootherError, ValueError) as exc:
        print(f"mapping benchmark: error: {exc}", file=sys.stderr)
        return 2
    with tqdm(total=len(config.runs()), desc="benchmark", unit="run", disable=args.no_progress) as bar:
        try:
            doc = benchmark(config, args.out, workers=args.workers, backend=args.backend,
                            progress=lambda r: (bar.set_postfix_str(f"{r['world']} seed {r['seed']}"), bar.update()))
        except (ExploreError, SmootherError, ValueError) as exc:
            print(f"mapping benchmark: error: {exc}", file=sys.stderr)
            return 2
    o = doc["overall"]
    print(json.dumps({k: {s: round(o[k][s], 4) for s in ("mean", "sd", "median", "worst")}
                      for k in ("fscore/10", "chamfer_l1_mm", "drift_pct") if k in o}))
    print(f"wrote {Path(args.out) / 'benchmark.json'} and report.html")
    return 0


def _contact_train(args) -> int:
    from simdata.dataset import DatasetError

    from .contact_detect import train_detector

    try:
        scores = train_detector(args.data, args.out, epochs=args.epochs, seed=args.seed,
                                still_speed=None if args.still_speed <= 0 else args.still_speed / 1000.0, imu=args.imu)
    except (DatasetError, ValueError) as exc:
        print(f"mapping contact-train: error: {exc}", file=sys.stderr)
        return 2
    def fmt(v, unit=""):
        return "n/a" if v is None else f"{v:.3f}{unit}"

    for name, s in scores.items():
        print(f"{name:8s} val precision {fmt(s['precision'])} recall {fmt(s['recall'])} f1 {fmt(s['f1'])} "
              f"onset delay {fmt(s['onset_delay_s'], ' s')}")
    print(f"wrote {args.out}")
    return 0


def _motion_train(args) -> int:
    from simdata.dataset import DatasetError

    from .motion import train_motion

    def show(epoch, n, val):
        print(f"epoch {epoch}/{n} val nll {val:.3f}", flush=True)

    try:
        r = train_motion(args.data, args.out, sensors=args.sensors, target=args.target, epochs=args.epochs,
                         seed=args.seed, shapes=args.shapes, progress=show, detector=args.detector,
                         neighbours=args.neighbours, beta=args.beta)
    except (DatasetError, ValueError, FileNotFoundError) as exc:
        print(f"mapping motion-train: error: {exc}", file=sys.stderr)
        return 2
    print(f"val rmse (deg x3, mm x3) {[round(v, 3) for v in r['val_rmse_deg_mm']]}; zero-motion "
          f"{[round(v, 3) for v in r['zero_motion_rmse_deg_mm']]}; within 1 / 2 sigma "
          f"{r['within_1_sigma']:.2f} / {r['within_2_sigma']:.2f}")
    print(f"wrote {args.out}")
    return 0


def _report(args) -> int:
    from .explore import ExploreError, load_run
    from .report import write_report

    try:
        runs = [load_run(d) for d in args.dirs]
    except (ExploreError, OSError, KeyError, ValueError) as exc:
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
    from simdata.config import add_arguments

    from .explore import EXPLORE_HELP, ExploreConfig

    p = sub.add_parser("explore", help="crawl into a world and map it by touch")
    add_arguments(p, ExploreConfig, help=EXPLORE_HELP)  # flags and defaults from the dataclass
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_explore)
    p = sub.add_parser("run", help="map recorded episodes of a dataset (no simulation)")
    p.add_argument("--data", type=Path, required=True, help="dataset folder (e.g. an explore run's OUT/episode)")
    p.add_argument("--episodes", help="comma-separated episode indices (default all)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--mode", default="estimated", help="estimated or oracle")
    p.add_argument("--model", help="recogniser run or model folder (default: the shipped MLP, recog/default_mlp)")
    p.add_argument("--odometry", default="smoother", help=EXPLORE_HELP["odometry"] + " (default smoother)")
    p.add_argument("--grip", default="learned", help=EXPLORE_HELP["grip"] + " (default learned)")
    p.add_argument("--sensors", default="all", help=EXPLORE_HELP["sensors"] + " (default all)")
    p.add_argument("--ablation", default="light", help=EXPLORE_HELP["ablation"] + " (default light)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_run)
    p = sub.add_parser("benchmark", help="explorations over worlds and seeds, aggregated (mean, sd, median, worst)")
    from .benchmark import BenchmarkConfig

    add_arguments(p, BenchmarkConfig, help={"worlds": "comma-separated world names", "seeds": "e.g. 0-4 or 0,3,7",
                                           **EXPLORE_HELP})
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--backend", default="local", help="local or ray")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_benchmark)
    p = sub.add_parser("contact-train", help="train the learned contact detector on datasets' contact truth")
    p.add_argument("--data", type=Path, nargs="+", required=True, help="one or more datasets (train / val splits)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--still-speed", type=float, default=0.0,
                   help="label: bilateral contact with a waist slower than this, mm/s (default 0: contact alone, "
                        "the shipped detector's label)")
    p.add_argument("--imu", action="store_true", help="the detector also reads the units' gyros and accelerometers")
    p.set_defaults(func=_contact_train)
    p = sub.add_parser("motion-train", help="train a learned pad or motion model on datasets' true unit poses")
    p.add_argument("--data", type=Path, nargs="+", required=True, help="one or more datasets (train / val splits)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--target", choices=("pad", "motion"), default="pad",
                   help="pad: an anchored unit's slip beyond its pad fit; motion: every unit's motion (default pad)")
    p.add_argument("--sensors", choices=("all", "touch"), default="all", help="with the IMU or without (default all)")
    p.add_argument("--shapes", choices=("true", "recognised"), default="true",
                   help="pad fit from the true shapes or the shipped recogniser's (the headline's; default true)")
    p.add_argument("--epochs", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector", type=Path, default=None,
                   help="pad target: the contact detector whose anchored intervals it trains on (default the shipped one of --sensors)")
    p.add_argument("--neighbours", action="store_true", help="also read the two neighbouring units' threads")
    p.add_argument("--beta", type=float, default=0.0,
                   help="beta-NLL weight sigma**(2 beta) per sample (0: plain Gaussian NLL, the default; 0.5: Seitzer et al. 2022)")
    p.set_defaults(func=_motion_train)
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
