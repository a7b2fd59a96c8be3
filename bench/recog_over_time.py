"""Recogniser error over episode time, with the recorded readings and with the true thread lengths.

For every episode of a dataset split, each model recognises the whole episode twice: from the
recorded sensor readings (noise, hysteresis, drift) and from the true thread lengths (no sensor
error).  Mean node error per time bin tells whether late-episode error comes from the sensor (drift)
or from states the model did not learn (the two rows then grow alike).

    .venv/bin/python bench/recog_over_time.py DATA [--split test] [--model DIR ...] [--bins 0 10 50 100 200]

Default model: the shipped MLP (``recog.DEFAULT_MLP_DIR``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main(argv=None) -> dict:
    import recog
    from mapping import explore as X
    from simdata import dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--split", default="test", help="split to score ('all': every episode)")
    ap.add_argument("--model", nargs="*", default=None, help="model directories (default: the shipped MLP)")
    ap.add_argument("--bins", nargs="+", type=float, default=[0, 10, 50, 100, 200], help="time bin edges, s")
    args = ap.parse_args(argv)
    dirs = args.model or [recog.DEFAULT_MLP_DIR]
    models = {str(d): recog.ShapeRecognizer(recog.load_model_dir(d)[0], n_units=5) for d in dirs}
    eps = [e for e in dataset.Dataset(args.data).episodes() if args.split == "all" or e.get("split") == args.split]
    if not eps:
        raise SystemExit(f"{args.data}: no episodes in split {args.split!r}")
    edges = list(zip(args.bins[:-1], args.bins[1:]))
    errs: dict = {}
    for e in eps:
        rec = X.load_episode(args.data, e["index"])
        for name, model in models.items():
            for source, readings in (("readings", rec["readings"]), ("true lengths", rec["lengths"])):
                shapes, _ = X.recognise(model, readings, rec["valves"])
                per_frame = 1000 * np.linalg.norm(shapes - rec["shapes_true"], axis=-1).mean(axis=(1, 2))
                row = errs.setdefault((name, source), [[] for _ in edges])
                for i, (a, b) in enumerate(edges):
                    m = (rec["time"] >= a) & (rec["time"] < b)
                    if m.any():
                        row[i].append(float(per_frame[m].mean()))
    doc = {}
    print(f"{args.data} split {args.split}: {len(eps)} episodes; mean node error (mm) per time bin, "
          "mean over episodes (episodes reaching the bin)")
    for (name, source), row in errs.items():
        cells = [f"{a:g}-{b:g} s {np.mean(x):.2f} ({len(x)})" for (a, b), x in zip(edges, row) if x]
        doc[f"{name}/{source}"] = [float(np.mean(x)) if x else None for x in row]
        print(f"{name}  [{source}]: " + "  ".join(cells))
    return doc


if __name__ == "__main__":
    main()
