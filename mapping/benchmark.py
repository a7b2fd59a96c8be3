"""``mapping benchmark``: explorations over worlds and seeds, aggregated with their spread.

Every ``(world, seed)`` is one ``mapping explore`` run (:func:`mapping.explore.explore`) into
``OUT/runs/{world}-{seed}/``; a run whose ``metrics.json`` is already there and readable is not run
again, so a killed benchmark resumes where it stopped.  A world in which the robot has no safe
start (``simdata.sim.PlacementError``: every candidate start leaves a geom within the clearance of
a wall), or whose simulation diverges, is skipped with a warning and listed with its reason in
``benchmark.json["skipped"]``; the others are aggregated.  ``OUT/benchmark.json`` holds, per world
and overall, the mean, sd (sample, ddof 1), median and worst (and n) of every headline metric and
of every numeric attribution entry, and the list of runs; ``OUT/report.html`` compares them.

Runs are independent processes (``local``: a process pool; ``ray``: Ray tasks, the suite's
scale-out engine, as for ``simdata generate``).  Each run is seeded by its own world seed, so the
aggregate does not depend on the worker count or backend.
"""

from __future__ import annotations

import dataclasses
import html
import json
import logging
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable

import numpy as np

from .explore import EXPLORE_WORLDS, ExploreConfig, ExploreError

log = logging.getLogger(__name__)

HEADLINE = ("fscore/5", "fscore/10", "fscore/20", "chamfer_l1_mm", "accuracy_mm", "completeness_mm", "p95_mm",
            "ate_mm", "drift_pct", "radius_mae_mm", "tube/chamfer_l1_mm", "tube/fscore/10", "path_length_m",
            "progress_m")
"""Headline metrics of ``metrics.json`` ('/' descends into nested dicts)."""
HIGHER_IS_BETTER = ("fscore", "precision", "recall", "f1", "path_length", "progress")
VALIDATION_SEEDS = range(0, 10)
"""World seeds that have served as a gate: candidates that passed on the development crawls were run
there and kept or dropped by that run, so their figures are validation figures (optimistic by that
selection).  Gate new candidates here or on the development crawls (``bench/dev_crawls.py``), never
on the test seeds."""
USED_TEST_SEEDS = range(10, 20)
"""World seeds reported as test figures and never used for a choice (10-14 at 250 s, fourteenth
session; 15-19 at 500 s, eighteenth session).  A new test set takes fresh seeds (20 and up)."""


def seed_role(seed: int) -> str:
    """``"validation"`` (:data:`VALIDATION_SEEDS`), ``"test"`` (:data:`USED_TEST_SEEDS`) or ``"fresh"``."""
    return "validation" if seed in VALIDATION_SEEDS else "test" if seed in USED_TEST_SEEDS else "fresh"


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7"`` and mixes like ``"0-2,9"`` too."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise ExploreError(f"seeds must look like 0-4 or 0,3,7, got {text!r}") from None
    if not out or min(out) < 0:
        raise ExploreError(f"seeds must be non-negative integers, got {text!r}")
    return sorted(set(out))


def _flatten(d: dict, prefix: str = "") -> dict[str, float]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "/"))
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v)):
            out[key] = float(v)
    return out


MEDIAN_CI_RESAMPLES = 2000
"""Bootstrap resamples of :func:`summarise`'s interval of the median (fixed seed: same runs, same interval)."""


def median_interval(values, level: float = 0.95, resamples: int = MEDIAN_CI_RESAMPLES, seed: int = 0) -> list[float]:
    """Percentile-bootstrap interval of the median of ``values`` (runs resampled with replacement).

    With a handful of runs per benchmark the median moves by points when a few runs near it
    change, so every summary carries this interval; ``seed`` fixes the resampling.
    """
    a = np.asarray(values, dtype=float)
    if len(a) < 2:
        return [float(a[0]), float(a[0])] if len(a) else [math.nan, math.nan]
    rng = np.random.default_rng(seed)
    med = np.median(a[rng.integers(0, len(a), size=(resamples, len(a)))], axis=1)
    lo, hi = np.quantile(med, [(1 - level) / 2, (1 + level) / 2])
    return [float(lo), float(hi)]


def paired_difference(before, after, level: float = 0.95, resamples: int = MEDIAN_CI_RESAMPLES,
                      seed: int = 0) -> dict:
    """How ``after`` differs from ``before`` run by run (two variants on the same runs).

    Parameters
    ----------
    before, after : (n,) float
        One metric per run, in the same run order.

    Returns
    -------
    dict
        ``n``; ``median_before``/``median_after`` and ``median_change`` (after minus before) with
        ``median_change_ci95`` (both medians from the same bootstrap resample of the runs);
        ``mean_change`` with ``mean_change_ci95``; ``lower``/``higher`` (runs where after is
        below / above before).
    """
    x, y = np.asarray(before, dtype=float), np.asarray(after, dtype=float)
    if x.shape != y.shape or x.ndim != 1 or len(x) == 0:
        raise ValueError(f"before and after must be two equal, non-empty lists, got {x.shape} and {y.shape}")
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(x), size=(resamples, len(x)))
    dmed = np.median(y[pick], axis=1) - np.median(x[pick], axis=1)
    dmean = (y[pick] - x[pick]).mean(axis=1)
    q = [(1 - level) / 2, (1 + level) / 2]
    return {"n": int(len(x)), "median_before": float(np.median(x)), "median_after": float(np.median(y)),
            "median_change": float(np.median(y) - np.median(x)),
            "median_change_ci95": [float(v) for v in np.quantile(dmed, q)],
            "mean_change": float((y - x).mean()), "mean_change_ci95": [float(v) for v in np.quantile(dmean, q)],
            "lower": int((y < x).sum()), "higher": int((y > x).sum())}


def summarise(values: list[float], higher_is_better: bool) -> dict:
    """mean, sd (ddof 1; 0 for one value), median with its 95 % bootstrap interval, worst and n."""
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if len(a) > 1 else 0.0,
            "median": float(np.median(a)), "median_ci95": median_interval(a),
            "worst": float(a.min() if higher_is_better else a.max()), "n": int(len(a))}


def aggregate(runs: list[dict]) -> dict:
    """Per world and overall statistics of the headline metrics and the attribution rows."""
    def block(rows):
        flat = [_flatten(r["metrics"]) for r in rows]
        keys = [k for k in HEADLINE if any(k in f for f in flat)]
        keys += sorted({k for f in flat for k in f if k.startswith("attribution/")})
        return {k: summarise([f[k] for f in flat if k in f], any(h in k for h in HIGHER_IS_BETTER)) for k in keys}

    by_world: dict[str, list] = {}
    for r in runs:
        by_world.setdefault(r["world"], []).append(r)
    return {"worlds": {w: block(rs) for w, rs in sorted(by_world.items())}, "overall": block(runs)}


def _run_one(cfg: dict, out: str) -> dict:
    """Worker entry: one exploration (skipped if its metrics are already on disk).

    Returns its metrics, or ``{"skipped": reason}`` where the world has no safe start or the
    simulation diverged (``simdata.sim.SimulationDiverged``, logged with world, seed and time).
    """
    from simdata.sim import SimulationDiverged

    from .explore import explore

    path = Path(out) / "metrics.json"
    if path.is_file():
        _check_same_settings(Path(out) / "config.json", ExploreConfig(**cfg).to_dict(), "run")
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            log.warning("%s: unreadable, running again", path)
    try:
        return explore(ExploreConfig(**cfg), out)
    except SimulationDiverged as exc:  # includes PlacementError: no safe start in this world
        return {"skipped": str(exc)}


def _check_same_settings(path: Path, wanted: dict, what: str, ignore: tuple = ()) -> None:
    """Refuse to resume into ``path``'s folder when its saved settings differ from ``wanted``.

    A resumed benchmark reuses every finished run, so results of other settings (another
    ``--max-time``, say) would be aggregated under the new ones.  Keys in ``ignore`` may differ.
    """
    if not path.is_file():
        return
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExploreError(f"{path}: unreadable {what} settings ({exc}); use another --out") from None
    if not isinstance(saved, dict):
        raise ExploreError(f"{path}: not a settings object; use another --out")
    norm = lambda v: list(v) if isinstance(v, tuple) else v  # noqa: E731 (JSON has no tuples)
    diff = sorted(k for k in set(saved) | set(wanted)
                  if k not in ignore and norm(saved.get(k)) != norm(wanted.get(k)))
    if diff:
        shown = ", ".join(f"{k} {saved.get(k)!r} -> {norm(wanted.get(k))!r}" for k in diff)
        raise ExploreError(f"{path.parent} holds a {what} with other settings ({shown}); use another --out")


@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """A benchmark: every world x seed, each an ``ExploreConfig`` with these settings."""

    worlds: tuple = ("cave", "pipe")
    seeds: tuple = (0, 1, 2, 3, 4)
    length: float = 3.0
    max_time: float = 500.0
    travel: float | None = None
    mode: str = "estimated"
    model: str | None = None
    video: bool = False
    odometry: str = "smoother"
    grip: str = "learned"
    sensors: str = "all"
    ablation: str = "full"

    def __post_init__(self):
        ws = tuple(w.strip() for w in (self.worlds.split(",") if isinstance(self.worlds, str) else self.worlds))
        bad = [w for w in ws if w not in EXPLORE_WORLDS]
        if not ws or bad:
            raise ExploreError(f"unknown world(s) {bad or ws}; choose from {', '.join(EXPLORE_WORLDS)}")
        object.__setattr__(self, "worlds", ws)
        seeds = parse_seeds(self.seeds) if isinstance(self.seeds, str) else tuple(int(s) for s in self.seeds)
        object.__setattr__(self, "seeds", tuple(seeds))
        for w in ws:  # validate every run's config before any work
            self.explore_config(w, self.seeds[0])

    def explore_config(self, world: str, seed: int) -> ExploreConfig:
        return ExploreConfig(world=world, seed=int(seed), length=self.length, max_time=self.max_time,
                             travel=self.travel, mode=self.mode, model=self.model, video=self.video,
                             odometry=self.odometry, grip=self.grip, sensors=self.sensors, ablation=self.ablation)

    def runs(self) -> list[tuple[str, int]]:
        return [(w, s) for w in self.worlds for s in self.seeds]


def benchmark(config: BenchmarkConfig, out, workers: int = 1, backend: str = "local",
              progress: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) the benchmark into ``out``; writes ``benchmark.json`` and ``report.html``."""
    from simdata.io import write_json_atomic

    if backend not in ("local", "ray"):
        raise ExploreError(f"backend must be 'local' or 'ray', got {backend!r}")
    if not (isinstance(workers, int) and 1 <= workers <= 256):
        raise ExploreError(f"workers must be 1-256, got {workers!r}")
    out = Path(out)
    # before writing anything; more or fewer worlds and seeds may join (each run is checked on its own)
    _check_same_settings(out / "config.json", dataclasses.asdict(config), "benchmark", ignore=("worlds", "seeds"))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", dataclasses.asdict(config))
    jobs = {(w, s): (dataclasses.asdict(config.explore_config(w, s)), str(out / "runs" / f"{w}-{s}"))
            for w, s in config.runs()}
    results: dict[tuple, dict] = {}

    def done(key, metrics):
        results[key] = metrics
        if progress:
            progress({"world": key[0], "seed": key[1]})

    if backend == "ray":
        from simdata.parallel import ray_imap

        keys = list(jobs)
        try:
            for i, metrics in ray_imap(_run_one, [jobs[k] for k in keys], workers):
                done(keys[i], metrics)
        except ImportError as exc:
            raise ExploreError(str(exc)) from None
    elif workers == 1:
        for key, job in jobs.items():
            done(key, _run_one(*job))
    else:
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_run_one, *job): key for key, job in jobs.items()}
            for f in as_completed(futures):
                done(futures[f], f.result())
    skipped = [{"world": w, "seed": s, "reason": results[(w, s)]["skipped"]} for w, s in config.runs()
               if "skipped" in results[(w, s)]]
    for r in skipped:
        log.warning("benchmark: %s seed %d skipped: %s", r["world"], r["seed"], r["reason"])
    runs = [{"world": w, "seed": s, "dir": str(Path("runs") / f"{w}-{s}"),
             "metrics": {k: v for k, v in results[(w, s)].items() if k != "timings_s"}} for w, s in config.runs()
            if "skipped" not in results[(w, s)]]
    if not runs:
        raise ExploreError(f"benchmark: no run could start ({skipped[0]['reason']})")
    validation = [str(s) for s in config.seeds if seed_role(s) == "validation"]
    if validation:
        log.warning("benchmark: seeds %s are validation worlds (mapping.benchmark.VALIDATION_SEEDS): report "
                    "test figures from other seeds", ",".join(validation))
    doc = {"config": dataclasses.asdict(config), "seed_roles": {str(s): seed_role(s) for s in config.seeds},
           **aggregate(runs), "skipped": skipped,
           "runs": [{k: r[k] for k in ("world", "seed", "dir")} | {"headline": {k: v for k, v in _flatten(r["metrics"]).items()
                                                                              if k in HEADLINE}} for r in runs]}
    write_json_atomic(out / "benchmark.json", doc)
    write_benchmark_report(out / "report.html", doc)
    return doc


def write_benchmark_report(path, doc: dict) -> Path:
    """A self-contained HTML page: per world and overall, mean +- sd, median and worst per metric."""
    from simdata.io import write_text_atomic

    esc = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>Mapping benchmark</title><style>",
             "body{font-family:system-ui,sans-serif;margin:24px}table{border-collapse:collapse;font-size:13px}",
             "th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f3f3f3}td:first-child{text-align:left}",
             "</style></head><body><h1>Mapping benchmark</h1>",
             f"<p>worlds {esc(', '.join(doc['config']['worlds']))}; seeds {esc(', '.join(map(str, doc['config']['seeds'])))}; "
             f"mode {esc(str(doc['config']['mode']))}. Cells: mean &plusmn; sd (median [95 % bootstrap interval]; worst).</p>"]
    roles = doc.get("seed_roles") or {}
    if roles:
        by = {r: [s for s, v in roles.items() if v == r] for r in ("validation", "test", "fresh")}
        parts.append("<p>Seed roles (mapping.benchmark.seed_role): " + "; ".join(
            f"{r} {esc(', '.join(v))}" for r, v in by.items() if v) + ".</p>")
    blocks = {**{f"world {w}": b for w, b in doc["worlds"].items()}, "overall": doc["overall"]}
    keys = list(dict.fromkeys(k for b in blocks.values() for k in b))
    parts.append("<table><tr><th>metric</th>" + "".join(f"<th>{esc(n)}</th>" for n in blocks) + "</tr>")
    for k in keys:
        cells = []
        for b in blocks.values():
            s = b.get(k)
            ci = "" if s is None or "median_ci95" not in s else " [%.4g, %.4g]" % tuple(s["median_ci95"])
            cells.append("<td></td>" if s is None else
                         f"<td>{s['mean']:.4g} &plusmn; {s['sd']:.2g} ({s['median']:.4g}{ci}; {s['worst']:.4g})</td>")
        parts.append(f"<tr><td>{esc(k)}</td>{''.join(cells)}</tr>")
    parts.append("</table><h2>Runs</h2><ul>")
    for r in doc["runs"]:
        parts.append(f"<li><a href='{esc(r['dir'])}/report.html'>{esc(r['world'])} seed {r['seed']}</a></li>")
    parts.append("</ul>")
    if doc.get("skipped"):
        parts.append("<h2>Skipped</h2><ul>" + "".join(
            f"<li>{esc(r['world'])} seed {r['seed']}: {esc(r['reason'])}</li>" for r in doc["skipped"]) + "</ul>")
    parts.append("</body></html>")
    write_text_atomic(path, "\n".join(parts))
    return Path(path)


__all__ = ["BenchmarkConfig", "benchmark", "aggregate", "summarise", "parse_seeds", "write_benchmark_report",
           "seed_role", "VALIDATION_SEEDS", "USED_TEST_SEEDS"]
