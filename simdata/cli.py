"""The ``simdata`` console script: one subcommand per job, each a thin wrapper over a function."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger("simdata")


def _statics(args) -> int:
    from tqdm import tqdm

    from .materials import MaterialError, load_materials
    from .params import GEOMETRY
    from .statics import calibrate
    from .statics_study import StudyConfig, n_items, write_study

    materials = str(args.materials) if args.materials else None
    try:
        mats = load_materials(materials, GEOMETRY.natural_length)  # validate the tables before any work
        config = StudyConfig.quick(materials_dir=materials) if args.quick else StudyConfig(materials_dir=materials)
    except (MaterialError, ValueError) as exc:
        print(f"simdata statics: error: {exc}", file=sys.stderr)
        return 2
    if args.calibrate:
        mu, worst = calibrate(mats)
        print(json.dumps({"bend_mu": round(mu, 4), "worst_deviation": round(worst, 4)}))
        return 0
    with tqdm(total=n_items(config), desc="statics", unit="solve", disable=args.no_progress) as bar:
        doc = write_study(args.out, config, progress=bar.update)
    for r in doc["pressure_sweep"]:
        if r["model"] == "calibrated" and abs(r["pressure_mpa"] - config.pressure_mpa) < 1e-9:
            print(f"calibrated pattern {r['pattern']} at {r['pressure_mpa']:.2f} MPa: "
                  f"axial {r['axial_ratio']:.3f}, radial {r['radial_ratio']:.3f}")
    print(f"rubber fit order {doc['rubber_fit_order']}; wrote {Path(args.out) / 'statics.json'}")
    return 0


def _locomotion(args) -> int:
    from tqdm import tqdm

    from .locomotion import SCENARIOS, plan, run_locomotion

    scenarios = tuple(args.scenarios.split(",")) if args.scenarios else SCENARIOS
    try:
        runs = plan(args.quick, scenarios)
    except ValueError as exc:
        print(f"simdata locomotion: error: {exc}", file=sys.stderr)
        return 2
    with tqdm(total=len(runs), desc="locomotion", unit="run", disable=args.no_progress) as bar:
        doc = run_locomotion(args.out, quick=args.quick, scenarios=scenarios, video=not args.no_video,
                             progress=lambda name: (bar.set_postfix_str(name), bar.update()))
    for r in doc["runs"]:
        if r.get("error"):
            print(f"{r['name']}: DIVERGED: {r['error']}")
        else:
            flags = [k for k in ("stalled", "slipped", "fell", "lost_contact", "passed") if r.get(k)]
            print(f"{r['name']}: {r['speed_mm_s']:.2f} mm/s, {r['distance_mm']:.0f} mm in {r['simulated_s']:.0f} s"
                  + (f" [{', '.join(flags)}]" if flags else ""))
    print("findings: " + json.dumps(doc["findings"]))
    print(f"wrote {Path(args.out) / 'locomotion.json'}")
    return 0


def _generate(args) -> int:
    from tqdm import tqdm

    from .dataset import DatasetError
    from .generate import ConfigError, GenerateConfig, generate_dataset

    cli = {"episodes": args.episodes, "worlds": args.worlds, "seed": args.seed, "duration": args.duration,
           "eval_duration": args.eval_duration, "rate": args.rate, "sensor": args.sensor}
    try:
        if args.config:
            config = GenerateConfig.from_file(args.config, **cli)
        else:
            config = GenerateConfig(**{k: v for k, v in cli.items() if v is not None})
    except (ConfigError, TypeError) as exc:
        print(f"simdata generate: error: {exc}", file=sys.stderr)
        return 2
    bar = tqdm(total=config.episodes, desc="generate", unit="episode", disable=args.no_progress)
    frames = [0]

    def progress(entry):
        frames[0] += entry["n_frames"]
        bar.set_postfix_str(f"{frames[0] / config.rate:.0f} sim-s")
        bar.update()

    from .sim import SimulationDiverged
    from .worlds import WorldError

    try:
        info = generate_dataset(args.out, config, workers=args.workers, backend=args.backend, progress=progress)
    except (ConfigError, DatasetError, SimulationDiverged, WorldError) as exc:  # finished episodes stay on disk
        bar.close()
        print(f"simdata generate: error: {exc}", file=sys.stderr)
        return 2
    bar.close()
    n = len(info["episodes"])
    print(f"wrote {n} episodes ({sum(e['n_frames'] for e in info['episodes'])} frames, "
          f"{len(info.get('replaced', []))} diverged and replaced) to {args.out}")
    return 0


def _inspect(args) -> int:
    from .dataset import DatasetError, inspect_dataset

    try:
        report = inspect_dataset(args.dir, verify_checksums=not args.no_checksums)
    except DatasetError as exc:
        print(f"simdata inspect: error: {exc}", file=sys.stderr)
        return 1
    if "sanity" in report:
        from .sim import MAX_PENETRATION, MAX_UNIT_FORCE

        report["sanity"]["bounds"] = {"penetration_mm": 1000 * MAX_PENETRATION, "unit_force_N": MAX_UNIT_FORCE}
    print(json.dumps(report, indent=1, default=str) if args.json else _summary(report))
    return 0


def _summary(report: dict) -> str:
    lines = [f"{k}: {v}" for k, v in report.items() if not isinstance(v, dict)]
    for k, v in report.items():
        if isinstance(v, dict):
            lines.append(f"{k}:")
            for kk, vv in v.items():
                lines.append(f"  {kk}: {vv}")
    return "\n".join(lines)


def _render(args) -> int:
    from .dataset import DatasetError
    from .render import render_episode

    try:
        path = render_episode(args.dir, args.episode, args.out)
    except (DatasetError, KeyError, ValueError) as exc:
        print(f"simdata render: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="simdata", description="Soft tensegrity robot simulation and data.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("statics", help="the paper's static study (Figs. 8-12)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--materials", type=Path, help="folder with rubber_thread.csv and muscle.csv")
    p.add_argument("--quick", action="store_true", help="coarse grids (smoke test)")
    p.add_argument("--calibrate", action="store_true", help="refit the bend friction to the paper and print it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_statics)
    p = sub.add_parser("locomotion", help="the paper's locomotion experiments (Figs. 16-19) in MuJoCo")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="a few short runs of each scenario (< 3 min)")
    p.add_argument("--scenarios", help="comma-separated subset of spacing,bend,vertical,frequency")
    p.add_argument("--no-video", action="store_true", help="skip the MP4s")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_locomotion)
    p = sub.add_parser("generate", help="generate a dataset of crawling episodes in random worlds")
    p.add_argument("--out", type=Path, required=True, help="dataset folder (resumed if it exists)")
    from .config import add_arguments
    from .generate import GenerateConfig
    from .sensors import SENSOR_LEVELS

    add_arguments(p, GenerateConfig, include=("episodes", "worlds", "seed", "duration", "eval_duration", "rate", "sensor"),
                  unset=True,
                  help={"episodes": "number of episodes", "worlds": "comma-separated world types", "seed": "master seed",
                        "duration": "recorded seconds per training episode",
                        "eval_duration": "recorded seconds per val/test episode (at least --duration; 0: --duration)",
                        "rate": "sensor rate, Hz",
                        "sensor": f"sensor model level: {', '.join(SENSOR_LEVELS)}"})
    p.add_argument("--workers", type=int, default=1, help="parallel workers")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--config", type=Path, help="YAML/JSON/TOML file with GenerateConfig options")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_generate)
    p = sub.add_parser("inspect", help="summarise and validate a dataset")
    p.add_argument("dir", type=Path)
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.add_argument("--no-checksums", action="store_true", help="skip sha256 verification")
    p.set_defaults(func=_inspect)
    p = sub.add_parser("render", help="render a recorded episode to MP4")
    p.add_argument("dir", type=Path)
    p.add_argument("--episode", type=int, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=_render)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL (MuJoCo's EGL binding) is chatty
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
