"""Contact detectors against the simulator's contact truth, per crawl and per world type.

Scores the two shipped learned detectors (``learned``: with the IMU; ``learned_touch``: touch only;
``mapping.contact_detect.DEFAULT_DETECTOR_DIRS``; and any saved by ``mapping contact-train``, given with
``--detector NAME=DIR``), the settle rule and the valves against ``contact_truth/bilateral`` of
each episode: precision, recall, F1 and onset delay (``mapping.contact_detect.score``), then the
mean per world type and over all.  Use it on development crawls to choose a detector and on the
held-out benchmark's episodes to report it.

    .venv/bin/python bench/contact_detection.py B/runs/*/episode [--detector old=DIR ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


KEYS = ("precision", "recall", "f1", "onset_delay_s")


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def main(argv=None) -> dict:
    from mapping import explore as X
    from mapping.contact_detect import (LearnedDetector, SettleDetector, _finite_mean, detect_episode,
                                        load_default_detector, score, valve_detector)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episodes", nargs="+", help="dataset folders, DIR or DIR#INDEX (default index 0)")
    ap.add_argument("--detector", action="append", default=[], metavar="NAME=DIR", help="another saved detector")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    detectors = {"learned": load_default_detector("all"), "learned_touch": load_default_detector("touch")}
    for item in args.detector:
        name, _, path = item.partition("=")
        if not path:
            ap.error(f"--detector {item!r}: expected NAME=DIR")
        detectors[name] = LearnedDetector.load(path)
    detectors.update(settle=SettleDetector(), valves=valve_detector)
    rows = []
    for spec in args.episodes:
        path, _, index = spec.partition("#")
        rec = X.load_episode(path, int(index or 0))
        truth = rec["contact_truth"]["bilateral"]
        row = {"episode": spec, "world": rec["world"].name, "truth_share": round(float(truth.mean()), 3)}
        for name, det in detectors.items():
            s = score(detect_episode(det, rec, imu=name != "learned_touch"), truth, rec["rate"])
            row[name] = {k: s[k] for k in KEYS}
        rows.append(row)
        print(f"{spec} ({row['world']}, in contact {row['truth_share']:.2f}): "
              + ", ".join(f"{n} F1 {_fmt(row[n]['f1'])}" for n in detectors), flush=True)
    summary = {}
    for kind in sorted({r["world"] for r in rows}) + ["all"]:
        sel = [r for r in rows if kind in ("all", r["world"])]
        summary[kind] = {n: {k: _finite_mean([r[n][k] for r in sel]) for k in KEYS}
                            | {"f1_worst": min((r[n]["f1"] for r in sel if r[n]["f1"] is not None), default=None),
                               "n": len(sel)}
                         for n in detectors}
        for n, m in summary[kind].items():
            print(f"{kind:5s} {n:8s} n={m['n']:2d}  precision {_fmt(m['precision'])}  recall {_fmt(m['recall'])}  "
                  f"F1 {_fmt(m['f1'])} (worst {_fmt(m['f1_worst'])})  onset delay {_fmt(m['onset_delay_s'])} s")
    doc = {"crawls": rows, "summary": summary}
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))
    return doc


if __name__ == "__main__":
    main()
