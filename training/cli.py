"""The command lines of ``training`` (the only module here that prints): ``recog-train`` and ``recog-eval``.

    recog-train --data DIR [DIR ...] --out RUN [--config FILE] [--resume] ...   (training.train)
    recog-eval --model RUN --data DIR --out DIR [--mlp RUN] ...       (training.evaluate)

See docs/training.md.
"""

from __future__ import annotations

import argparse
import logging
import os
import pathlib
import sys

import torch

from recog import ModelError
from simdata.dataset import DatasetError

from .config import ConfigError, TrainConfig
from .evaluate import _LABELS, LEVELS, evaluate
from .train import train


DIRECT_FIELDS = ("kind", "max_steps", "batch_size", "lr", "window", "stride", "burn_in", "warmup_steps",
                 "eval_interval", "patience", "seed", "device", "threads", "num_workers", "train_worlds")
"""TrainConfig fields with a command-line flag of the same name."""


def train_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="recog-train", description="Train a shape recogniser (ShapeLSTM or MLP baseline).")
    p.add_argument("--data", nargs="+", help="dataset directory (simdata format), or several trained on together; "
                   "overrides data: of the config")
    p.add_argument("--out", required=True, type=pathlib.Path, help="run directory")
    p.add_argument("--config", type=pathlib.Path, help="YAML/TOML/JSON TrainConfig (default: built-in defaults)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    from simdata.config import add_arguments

    # TrainConfig's own fields: flags (and the defaults they show) come from the dataclass; None = not given
    add_arguments(p, TrainConfig, include=DIRECT_FIELDS, unset=True,
                  help={"burn_in": "frames of each window left out of the loss", "kind": "lstm, mlp or tcn",
                        "threads": "torch threads (0: torch's default)", "num_workers": "threads reading episode files",
                        "device": "auto, cpu or cuda"})
    p.add_argument("--hidden", type=int, help="model.hidden_size")
    p.add_argument("--layers", type=int, help="model.num_layers")
    p.add_argument("--neighbour-valves", action=argparse.BooleanOptionalAction, default=None,
                   help="model.neighbour_valves")
    p.add_argument("--sigma", action=argparse.BooleanOptionalAction, default=None,
                   help="model.sigma: the per-node uncertainty head (Gaussian NLL, calibrated on val)")
    p.add_argument("--history", type=int, help="model.history: frames stacked as the MLP's input (window-MLP)")
    p.add_argument("--levels", type=int, help="model.levels: the TCN's residual blocks (dilations 1, 2, 4, ...)")
    p.add_argument("--time-limit", type=float, dest="time_limit_s", help="stop after this many seconds of training")
    p.add_argument("--stop-after", type=int, help="stop after this step with a checkpoint (schedule unchanged)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def config_from_args(args) -> TrainConfig:
    """The config of a command line: file (or the saved one on --resume, or defaults) + overrides."""
    model = {"hidden_size": args.hidden, "num_layers": args.layers, "neighbour_valves": args.neighbour_valves,
             "sigma": args.sigma, "history": args.history, "levels": args.levels}
    overrides = {"data": args.data, "time_limit_s": args.time_limit_s,
                 **{k: getattr(args, k) for k in DIRECT_FIELDS},
                 "model": {k: v for k, v in model.items() if v is not None} or None}
    if args.config:
        return TrainConfig.from_file(args.config, **overrides)
    saved = args.out / "config.json"
    if args.resume and saved.is_file():
        return TrainConfig.from_file(saved, **overrides)
    return TrainConfig().replace(**overrides)


def train_main(argv: list[str] | None = None) -> int:
    """``recog-train``: returns the exit status (0 ok, 2 bad config/data/checkpoint, 130 interrupted)."""
    args = train_parser().parse_args(argv)
    rank = int(os.environ.get("RANK", "0"))
    level = logging.DEBUG if args.verbose else (logging.INFO if rank == 0 else logging.WARNING)
    logging.basicConfig(level=level, format=f"%(levelname)s %(name)s{f'[{rank}]' if rank else ''}: %(message)s")
    try:
        config = config_from_args(args)
        summary = train(config, args.out, resume=args.resume, stop_after=args.stop_after,
                        progress=not args.no_progress)
    except (ConfigError, DatasetError, ModelError, FloatingPointError) as exc:
        print(f"recog-train: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("recog-train: interrupted; a checkpoint was written, continue with --resume", file=sys.stderr)
        return 130
    if rank == 0:
        best = summary["best_val_mean_mm"]
        print(f"{summary['kind']}: {summary['step']} steps ({summary['stopped']}), "
              f"{summary['train_time_s']:.0f} s training, best val "
              f"{'n/a' if best is None else f'{best:.3f} mm'} at step {summary['best_step']}; model in {summary['model_dir']}")
    return 0


def eval_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="recog-eval", description="Evaluate a shape recogniser against the baselines.")
    p.add_argument("--model", required=True, type=pathlib.Path, help="run directory or model directory")
    p.add_argument("--data", required=True, type=pathlib.Path, help="dataset directory")
    p.add_argument("--out", required=True, type=pathlib.Path, help="output directory")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--max-frames", type=int, help="evaluate at most this many frames (first frames of each episode)")
    p.add_argument("--mlp", type=pathlib.Path, help="trained MLP baseline (run or model directory); "
                                                    "default: the shipped one, recog/default_mlp")
    p.add_argument("--train-baseline", action="store_true",
                   help="instead train a quick MLP on this dataset's train split into OUT/mlp_quick "
                        "(not allowed with --split train)")
    p.add_argument("--geo-frames", type=int, default=1500, help="scored frames of the geometric subsample (0: skip it)")
    p.add_argument("--geo-segment", type=int, default=50, help="scored frames per geometric segment")
    p.add_argument("--geo-burn-in", default="full",
                   help="unscored frames streamed before each segment, or 'full' (default): stream each episode "
                        "from its first frame, the history the learned models see")
    p.add_argument("--geo-episodes", type=int, default=8,
                   help="episodes (spread over the world families) the geometric baseline runs on (0: all)")
    p.add_argument("--geo-slack-frames", type=int, default=300, help="extra geometric frames with slack threads")
    p.add_argument("--levels", default=",".join(LEVELS), help="sensor levels to sweep ('' for none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the re-applied sensor noise")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def eval_main(argv: list[str] | None = None) -> int:
    """``recog-eval``: 0 ok, 2 for a bad model, dataset or option (one line on stderr)."""
    args = eval_parser().parse_args(argv)
    if str(args.geo_burn_in).strip().lower() == "full":
        args.geo_burn_in = -1
    else:
        try:
            args.geo_burn_in = int(args.geo_burn_in)
        except ValueError:
            print(f"recog-eval: error: --geo-burn-in must be 'full' or an integer >= 0, got {args.geo_burn_in!r}",
                  file=sys.stderr)
            return 2
        if args.geo_burn_in < 0:
            print(f"recog-eval: error: --geo-burn-in must be 'full' or an integer >= 0, got {args.geo_burn_in}",
                  file=sys.stderr)
            return 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for name, v, lo in (("--max-frames", args.max_frames, 1), ("--geo-frames", args.geo_frames, 0),
                        ("--geo-segment", args.geo_segment, 1), ("--geo-episodes", args.geo_episodes, 0),
                        ("--geo-slack-frames", args.geo_slack_frames, 0), ("--threads", args.threads, 0)):
        if v is not None and v < lo:
            print(f"recog-eval: error: {name} must be >= {lo}, got {v}", file=sys.stderr)
            return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    levels = tuple(x.strip() for x in args.levels.split(",") if x.strip())
    try:
        doc = evaluate(args.model, args.data, args.out, split=args.split, max_frames=args.max_frames, mlp_path=args.mlp,
                       train_baseline=args.train_baseline, geo_frames=args.geo_frames, geo_segment=args.geo_segment,
                       geo_burn_in=args.geo_burn_in, geo_episodes=args.geo_episodes,
                       geo_slack_frames=args.geo_slack_frames, levels=levels, seed=args.seed,
                       progress=not args.no_progress)
    except (ModelError, DatasetError, ConfigError, ValueError) as exc:
        print(f"recog-eval: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    methods = [m for m in ("model", "geometric", "mlp") if m in doc]
    name = "LSTM" if doc.get("model_kind") == "lstm" else f"model ({doc.get('model_kind')})"
    labels = {**_LABELS, "model": name if doc.get("model_kind") == "lstm" else "model"}
    print(f"{doc['split']} split, {doc['n_frames']} frames ({doc['n_episodes']} episodes) side by side:")
    for m in methods:
        s = doc[m]
        print(f"  {labels[m]:>9}: mean {s['mean_mm']:.3f} mm, median {s['median_mm']:.3f} mm, p95 {s['p95_mm']:.3f} mm")
    a = doc["all_frames"]["model"]
    print(f"  {name} over all {doc['n_frames_all']} frames: mean {a['mean_mm']:.3f}, median {a['median_mm']:.3f}, "
          f"p95 {a['p95_mm']:.3f} mm")
    imp = doc["improvement"]
    if imp["overall"] is not None:
        print(f"  {name} vs better baseline ({imp['better_baseline']}): {100 * imp['overall']:.0f} % lower mean error"
              + (f"; with slack threads ({imp['better_baseline_with_slack']}): {100 * imp['with_slack']:.0f} %"
                 if imp["with_slack"] is not None else ""))
    if "calibration" in doc:
        c = doc["calibration"]["all"]
        print(f"  uncertainty: {100 * c['coord_1sigma']:.1f} % / {100 * c['coord_2sigma']:.1f} % of true coordinates "
              f"within 1 / 2 sigma (nominal 68.3 / 95.4 %)")
    print(f"wrote {args.out / 'metrics.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(eval_main())
