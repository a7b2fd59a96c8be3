"""Poisson trimming against F@10 on development crawls: how ``mapping.explore.POISSON`` was set.

Maps each recorded episode (``mapping run``, light ablation) once per trimming quantile and prints
F@10 of the oracle contacts, the true nodes and the estimated map.  Development worlds only (the
seed-100 cave and pipe: ``mapping explore --world cave|pipe --seed 100 --max-time 150 --out DIR``),
never a benchmark one:

    .venv/bin/python bench/calibrate_surface.py DEV_CAVE/episode DEV_PIPE/episode [--trim 0.1 0.02 0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main(argv=None) -> None:
    from mapping import explore as X

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="recorded episode datasets (an explore run's OUT/episode)")
    ap.add_argument("--trim", nargs="+", type=float, default=[0.1, 0.02, 0.0])
    args = ap.parse_args(argv)
    default = dict(X.POISSON)
    try:
        for data in args.data:
            for trim in args.trim:
                X.POISSON = {**default, "trim_quantile": trim}
                with tempfile.TemporaryDirectory() as out:
                    m = X.run(data, Path(out), ablation="light")[0]
                a = m["attribution"]
                print(f"{data}  trim {trim:4.2f}: F@10 oracle {a['oracle']['fscore_10mm']:.3f}  true nodes "
                      f"{a['true_nodes']['fscore_10mm']:.3f}  estimated {a['estimated']['fscore_10mm']:.3f}", flush=True)
    finally:
        X.POISSON = default


if __name__ == "__main__":
    main()
