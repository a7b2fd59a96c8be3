"""Two variants on the same benchmark runs, run by run: how much the second differs from the first.

Pairs ``A/runs/<name>/metrics.json`` with ``B/runs/<name>/metrics.json`` (the output folders of two
``bench/odometry_ablation.py`` or ``mapping benchmark`` runs over the same episodes) and prints, per
metric, the medians, the change of the median and of the mean with their 95 % bootstrap intervals
(``mapping.benchmark.paired_difference``: the runs resampled together, seed 0) and on how many runs
B is lower / higher.  A change whose interval spans zero is not resolved by these runs.

    .venv/bin/python bench/compare_runs.py A B [--metrics drift_pct,fscore/10,chamfer_l1_mm] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> dict:
    from mapping.benchmark import _flatten, paired_difference

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="the first variant's output folder (with runs/)")
    ap.add_argument("b", type=Path, help="the second variant's output folder")
    ap.add_argument("--metrics", default="drift_pct,fscore/10,chamfer_l1_mm",
                    help="comma-separated metric keys (nested keys with /, e.g. attribution/oracle/fscore/10)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    def runs(root):
        out = {}
        for p in sorted((root / "runs").glob("*/metrics.json")):
            try:
                out[p.parent.name] = _flatten(json.loads(p.read_text()))
            except ValueError:
                raise SystemExit(f"compare_runs: {p}: not valid JSON") from None
        if not out:
            raise SystemExit(f"compare_runs: no runs/*/metrics.json under {root}")
        return out

    a, b = runs(args.a), runs(args.b)
    names = sorted(set(a) & set(b))
    if not names:
        raise SystemExit(f"compare_runs: {args.a} and {args.b} share no run")
    doc = {"a": str(args.a), "b": str(args.b), "runs": names, "metrics": {}}
    for key in args.metrics.split(","):
        both = [n for n in names if key in a[n] and key in b[n]]
        if not both:
            print(f"{key}: in no shared run")
            continue
        d = paired_difference([a[n][key] for n in both], [b[n][key] for n in both])
        doc["metrics"][key] = d
        lo, hi = d["median_change_ci95"]
        mlo, mhi = d["mean_change_ci95"]
        print(f"{key}: {d['n']} runs, median {d['median_before']:.4g} -> {d['median_after']:.4g} "
              f"(change {d['median_change']:+.3g}, 95 % {lo:+.3g} to {hi:+.3g}); mean change {d['mean_change']:+.3g} "
              f"({mlo:+.3g} to {mhi:+.3g}); B lower on {d['lower']}, higher on {d['higher']}")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))
    return doc


if __name__ == "__main__":
    main()
