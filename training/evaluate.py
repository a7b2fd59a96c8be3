"""Evaluate a trained shape recogniser against the geometric and MLP baselines on a dataset split.

    recog-eval --model RUN --data DIR --out DIR [--split test] [--max-frames N] [--mlp RUN]
               [--geo-frames 1500] [--levels clean,default,harsh] [--seed 0]

Node error = Euclidean distance between predicted and true node (``nodes/unit``), in mm, pooled
over every frame, unit and node evaluated.  Every learned model runs over whole episodes from a
fresh state (``ShapeRecognizer.predict``, equal to streaming ``step``).

The geometric baseline (:class:`recog.GeometricBaseline`, ~1-2 ms per unit and frame) runs on a
subsample: per episode, evenly spaced segments of ``geo_segment`` (50) scored frames, each
preceded by ``geo_burn_in`` (25) unscored frames that it streams from the rest shape (as after a
``reset()`` on the robot), ``geo_frames`` (1500) scored frames in all.  The side-by-side table
(``model``, ``geometric``, ``mlp`` in ``metrics.json``) is over exactly these frames for all three
methods; ``all_frames`` has the learned models over every frame.  Slack threads are rare, so the
slack comparison adds segments ending at slack frames (up to ``geo_slack_frames``, 300).

A thread is slack in a frame when its true length is at or below the natural length 0.05 m.
The sensor sweep re-applies ``simdata.sensors`` levels (clean / default / harsh) to the TRUE
lengths ``thread/length`` of the split with seeded noise (``default_rng([seed, episode, level])``)
and evaluates every method on each; ``recorded`` is the split's own readings.

The MLP baseline is ``--mlp RUN`` (a run directory or model directory of a trained MLP); without
it a quick one is trained on the same dataset's train split (:data:`QUICK_MLP`, about a minute on
two CPU cores; weaker than a fully trained MLP, so pass ``--mlp`` for the reported comparison).

Writes ``OUT/metrics.json`` and PNGs: ``error_cdf``, ``per_node``, ``per_world``, ``over_time``,
``vs_slack``, ``vs_sensor``.
"""

from __future__ import annotations

import json
import logging
import math
import pathlib
import time

import numpy as np

from simdata.io import save_figure, write_text_atomic
import torch

from recog import (GeometricBaseline, ModelError, ShapeModel, ShapeRecognizer, load_model, load_model_dir,
                   resolve_model_dir)
from simdata import t6
from simdata.dataset import Dataset, DatasetError
from simdata.params import GEOMETRY
from simdata.sensors import SENSOR_LEVELS, SensorModel

from .config import TrainConfig
from .data import SplitData, load_split

log = logging.getLogger(__name__)

LEVELS = tuple(SENSOR_LEVELS)
QUICK_MLP = {"kind": "mlp", "model": {"hidden_size": 256, "num_layers": 2}, "window": 20, "stride": 10,
             "burn_in": 0, "batch_size": 64, "lr": 2e-3, "min_lr": 1e-4, "warmup_steps": 100, "max_steps": 1500,
             "eval_interval": 250, "patience": 0, "random_starts": True}
"""Settings of the MLP trained when ``--mlp`` is not given."""
TARGETS = {"mean_mm": 1.3, "p95_mm": 4.0, "improvement": 0.30, "calibration_points": 0.05}
FULL_HISTORY = -1
"""``geo_burn_in`` value: stream the geometric baseline from each episode's first frame."""


def pick_episodes(worlds: list[str], n: int) -> list[int]:
    """``n`` episode indices spread over the world families (round robin, in order), 0 or >= all: all."""
    if n <= 0 or n >= len(worlds):
        return list(range(len(worlds)))
    fam: dict[str, list[int]] = {}
    for e, w in enumerate(worlds):
        fam.setdefault(w, []).append(e)
    order, k = [], 0
    while len(order) < n:
        for w in sorted(fam):
            if k < len(fam[w]) and len(order) < n:
                order.append(fam[w][k])
        k += 1
    return sorted(order)


# ============================================================================ models and errors
def predict_split(model: ShapeModel, readings: np.ndarray, split: SplitData, threads: int | None = None) -> np.ndarray:
    """Shapes of every frame, each episode from a fresh state.

    Parameters
    ----------
    model : ShapeModel
    readings : (N, U, 24) float
        Readings of the split's frames (its own, or re-noised), m.
    split : SplitData

    Returns
    -------
    (N, U, 12, 3) float32
    """
    U = split.readings.shape[1]
    rec = ShapeRecognizer(model, n_units=U)
    out = np.empty(split.shapes.shape, np.float32)
    for e in range(split.n_episodes):
        s = slice(int(split.starts[e]), int(split.starts[e + 1]))
        out[s] = rec.predict(readings[s], split.valves[s])
    return out


def predict_sigma(model: ShapeModel, readings: np.ndarray, split: SplitData) -> np.ndarray:
    """Per-node std of every frame (models with an uncertainty head), each episode from a fresh state.

    Returns
    -------
    (N, U, 12) float32, m
    """
    U = split.readings.shape[1]
    rec = ShapeRecognizer(model, n_units=U)
    out = np.empty(split.shapes.shape[:-1], np.float32)
    for e in range(split.n_episodes):
        s = slice(int(split.starts[e]), int(split.starts[e + 1]))
        out[s] = rec.predict(readings[s], split.valves[s], return_sigma=True)[1]
    return out


CHI3_RADIUS = {0.6827: 1.8786, 0.9545: 2.7955}
"""Radius (in sigma) of the 3-D isotropic Gaussian ball holding 68.27 % / 95.45 % of the mass."""


def calibration(pred: np.ndarray, sigma: np.ndarray, true: np.ndarray) -> dict:
    """Coverage of the predicted per-node std.

    Parameters
    ----------
    pred, true : (..., 12, 3) float, m
    sigma : (..., 12) float, m

    Returns
    -------
    dict
        ``coord_1sigma`` / ``coord_2sigma``: share of true coordinates within 1 / 2 predicted std
        (nominal 0.683 / 0.954); ``node_68`` / ``node_95``: share of true nodes inside the ball of
        the 68 / 95 % radius of a 3-D Gaussian (1.88 / 2.80 sigma); ``mean_sigma_mm``,
        ``rms_error_over_sigma`` (1 if calibrated), ``corr_sigma_error`` (per node), ``n``.
    """
    e = np.abs(np.asarray(pred, np.float64) - np.asarray(true, np.float64))
    s = np.asarray(sigma, np.float64)
    ok = np.isfinite(e).all(axis=-1) & np.isfinite(s)
    e, s = e[ok], s[ok]
    if s.size == 0:
        return {"n": 0}
    z = e / s[:, None]
    d = np.linalg.norm(e, axis=-1) / s
    err = np.linalg.norm(e, axis=-1)
    corr = float(np.corrcoef(s, err)[0, 1]) if s.size > 2 and np.std(s) > 0 else None
    return {"coord_1sigma": float(np.mean(z < 1.0)), "coord_2sigma": float(np.mean(z < 2.0)),
            "node_68": float(np.mean(d < CHI3_RADIUS[0.6827])), "node_95": float(np.mean(d < CHI3_RADIUS[0.9545])),
            "mean_sigma_mm": float(s.mean() * 1e3), "rms_error_over_sigma": float(np.sqrt(np.mean(z ** 2))),
            "corr_sigma_error": corr, "n": int(s.size)}


def node_errors_mm(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(..., 12, 3) predictions and truth, m -> (..., 12) Euclidean node errors, mm."""
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(true, np.float64), axis=-1) * 1e3


def summarise(err) -> dict:
    """``mean_mm``, ``median_mm``, ``p95_mm``, ``max_mm`` and ``n`` of a set of node errors (NaN ignored)."""
    e = np.asarray(err, np.float64).ravel()
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"mean_mm": None, "median_mm": None, "p95_mm": None, "max_mm": None, "n": 0}
    return {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)), "p95_mm": float(np.percentile(e, 95)),
            "max_mm": float(e.max()), "n": int(e.size)}


def slack_counts(lengths: np.ndarray, l0: float = GEOMETRY.natural_length) -> np.ndarray:
    """(N, U, 24) TRUE thread lengths, m -> (N, U) number of slack threads (length at or below l0).

    From the true lengths, not the readings: sensor noise puts a taut thread 0.3 mm above l0
    within any reading tolerance of l0 most of the time.
    """
    return np.count_nonzero(np.asarray(lengths, np.float64) <= l0, axis=-1)


# ============================================================================ geometric subsample
def uniform_segments(lengths, total_frames: int, seg: int, burn_in: int) -> list[tuple[int, int, int]]:
    """Evenly spaced scored segments ``(episode, start, stop)`` summing to about ``total_frames``."""
    E = len(lengths)
    if E == 0 or total_frames <= 0:
        return []
    per_ep = max(1, int(round(total_frames / (seg * E))))
    out = []
    for e, T in enumerate(lengths):
        T = int(T)
        s_len = min(seg, T)
        lo, hi = min(burn_in, T - s_len), T - s_len
        # segment i starts at the middle of the i-th of per_ep equal parts of [lo, hi]
        starts = np.unique((lo + (hi - lo) * (np.arange(per_ep) + 0.5) / per_ep).round().astype(int))
        last = 0
        for s in starts:
            s = max(int(s), last)
            if s + s_len <= T:
                out.append((e, s, s + s_len))
                last = s + s_len
    return out


def slack_segments(slack_any: np.ndarray, split: SplitData, exclude: np.ndarray, budget: int) -> list[tuple[int, int, int]]:
    """Scored segments covering runs of frames where some unit has a slack thread (not in ``exclude``).

    Parameters
    ----------
    slack_any : (N,) bool
        Frame has at least one slack thread (any unit).
    exclude : (N,) bool
        Frames already scored.
    budget : int
        Maximal scored frames (runs are taken evenly over the split when there are more).
    """
    want = slack_any & ~exclude
    runs = []
    for e in range(split.n_episodes):
        a, b = int(split.starts[e]), int(split.starts[e + 1])
        w = want[a:b]
        k = 0
        while k < len(w):
            if w[k]:
                j = k
                while j < len(w) and w[j]:
                    j += 1
                runs.append((e, k, j))
                k = j
            else:
                k += 1
    total = sum(j - k for _, k, j in runs)
    if total > budget and runs:
        keep = np.linspace(0, len(runs) - 1, max(1, int(len(runs) * budget / total))).round().astype(int)
        runs = [runs[i] for i in np.unique(keep)]
    return runs


def run_geometric(readings: np.ndarray, split: SplitData, segments, burn_in: int, progress: bool = False,
                  desc: str = "geometric") -> tuple[np.ndarray, float]:
    """The geometric baseline on scored segments, each streamed from the rest shape after a burn-in.

    ``burn_in < 0`` (``FULL_HISTORY``) warms it up on the same history the learned models see:
    one stream per episode from its first frame (the settled robot) through its last scored
    frame, scoring the segments on the way.

    Returns
    -------
    pred : (N, U, 12, 3) float64
        NaN outside the scored frames.
    seconds_per_unit_frame : float
        Solve time per unit and streamed frame.
    """
    U = split.readings.shape[1]
    geo = GeometricBaseline(n_units=U)
    pred = np.full(split.shapes.shape, np.nan)
    if burn_in < 0:  # one stream per episode from frame 0 to its last scored frame
        by_ep: dict[int, list] = {}
        for e, s, b in segments:
            by_ep.setdefault(e, []).append((s, b))
        streams = [(e, 0, max(b for _, b in v)) for e, v in sorted(by_ep.items())]
        keep = np.zeros(len(split.shapes), bool)
        for e, s, b in segments:
            keep[int(split.starts[e]) + s:int(split.starts[e]) + b] = True
        full, per = run_geometric(readings, split, streams, 0, progress, desc)
        pred[keep] = full[keep]
        return pred, per
    n_steps = sum(min(burn_in, s) + (b - s) for _, s, b in segments)
    from tqdm import tqdm

    bar = tqdm(total=n_steps, desc=desc, unit="frame", disable=not progress, leave=False)
    t0, steps = time.perf_counter(), 0
    for e, s, b in segments:
        off = int(split.starts[e])
        geo.reset()
        for k in range(max(0, s - burn_in), b):
            p = geo.step(np.asarray(readings[off + k], np.float64), split.valves[off + k])
            if k >= s:
                pred[off + k] = p
            steps += 1
            bar.update()
    bar.close()
    dt = time.perf_counter() - t0
    return pred, (dt / (steps * U) if steps else float("nan"))


# ================================================================================ the evaluation
def readings_at_level(split: SplitData, level: "str | SensorModel", rate: float, seed: int) -> np.ndarray:
    """Readings of the split re-made from its true lengths with a sensor level (seeded per episode).

    ``level`` is a name of :data:`simdata.sensors.SENSOR_LEVELS` or a :class:`SensorModel` of
    one's own (e.g. one effect at a time); the draws depend on ``seed``, the episode and the name.
    Returns ``(N, U, 24) float``, the split's frames in order, m.
    """
    if split.lengths is None:
        raise ValueError("the split was loaded without thread/length")
    named = isinstance(level, str)
    model = SENSOR_LEVELS[level] if named else level
    tag = LEVELS.index(level) if named else len(LEVELS)
    out = np.empty_like(split.lengths)
    for e in range(split.n_episodes):
        s = slice(int(split.starts[e]), int(split.starts[e + 1]))
        rng = np.random.default_rng([int(seed), int(split.indices[e]), tag])
        out[s] = model.apply(split.lengths[s], rate, rng)
    return out


def truncate(split: SplitData, max_frames: int | None) -> SplitData:
    """The first ``ceil(max_frames / E)`` frames of every episode (all worlds stay represented)."""
    if not max_frames or split.n_frames <= max_frames:
        return split
    per = max(1, math.ceil(max_frames / split.n_episodes))
    parts = []
    for e in range(split.n_episodes):
        p = split.episode(e)
        parts.append({k: v[:per] for k, v in p.items()})
    from .data import _concat

    return _concat(parts, split.indices, split.worlds, split.name)


def quick_mlp(data, out: pathlib.Path, progress: bool) -> pathlib.Path:
    """Train (or reuse) the quick MLP baseline in ``out/mlp_quick``; returns its model directory."""
    from .train import train

    run = out / "mlp_quick"
    try:
        load_model(run / "model")
        if (run / "summary.json").is_file():
            log.info("reusing the quick MLP baseline in %s", run)
            return run / "model"
    except ModelError as exc:  # no cached baseline yet, or an unreadable one: retrain it
        if run.exists():
            log.warning("retraining the quick MLP baseline in %s: %s", run, exc)
    if run.exists():
        import shutil

        shutil.rmtree(run)
    settings = {**QUICK_MLP, "data": str(data)}
    ds = Dataset(data)
    lengths = [int(e["n_frames"]) for e in ds.episodes("train")]
    if not ds.episodes("val") and len(lengths) >= 2:  # training.data.train_val holds some out
        lengths = lengths[:len(lengths) - max(1, math.ceil(0.1 * len(lengths)))]
    elif not ds.episodes("val") and lengths:
        lengths = [int(round(0.8 * lengths[0]))]
    if lengths:  # small datasets: shorter windows and batches so that there is something to train on
        settings["window"] = max(2, min(settings["window"], min(lengths)))
        settings["stride"] = max(1, min(settings["stride"], settings["window"] // 2))
        n_windows = sum((T - settings["window"]) // settings["stride"] + 1 for T in lengths if T >= settings["window"])
        settings["batch_size"] = max(1, min(settings["batch_size"], n_windows))
    log.info("no --mlp given: training a quick MLP baseline (%d steps) in %s", settings["max_steps"], run)
    train(TrainConfig.from_dict(settings, where="QUICK_MLP"), run, progress=progress)
    return run / "model"


def evaluate(model_path, data, out, *, split: str = "test", max_frames: int | None = None, mlp_path=None,
             train_baseline: bool = False, geo_frames: int = 1500, geo_segment: int = 50,
             geo_burn_in: int = FULL_HISTORY, geo_episodes: int = 8, geo_slack_frames: int = 300,
             levels=LEVELS, seed: int = 0, progress: bool = True) -> dict:
    """Evaluate and write ``out/metrics.json`` and the plots; returns the metrics.

    Parameters
    ----------
    model_path : path
        The model (run directory or checkpoint directory).
    data : path
        Dataset directory.
    out : path
        Output directory (created).
    split : str
        Dataset split (default ``test``).
    max_frames : int, optional
        Cap on the frames evaluated (the first frames of each episode).
    mlp_path : path, optional
        A trained MLP baseline; None uses the shipped one (:data:`recog.DEFAULT_MLP_DIR`, trained
        on the same data as the shipped LSTM).
    train_baseline : bool
        Instead, train :data:`QUICK_MLP` on this dataset's train split (into ``out/mlp_quick``);
        refused for ``split="train"``, so it is never scored on the episodes it saw.
    geo_frames, geo_segment, geo_burn_in, geo_episodes, geo_slack_frames : int
        Geometric-baseline subsample (module docstring); ``geo_frames=0`` skips the baseline,
        ``geo_burn_in=FULL_HISTORY`` (-1, default) streams it from each episode's start,
        ``geo_episodes`` (0: all) limits it to that many episodes spread over the families.
    levels : sequence of str
        Sensor levels of the sweep (empty: no sweep).
    seed : int
        Seed of the re-applied sensor noise.

    Raises
    ------
    ModelError, DatasetError, ValueError
    """
    t_start = time.perf_counter()
    out = pathlib.Path(out)
    bad = [lv for lv in levels if lv not in LEVELS]
    if bad:
        raise ValueError(f"unknown sensor level(s) {bad}; expected {', '.join(LEVELS)}")
    model, meta = load_model_dir(model_path)
    mlp_meta = None
    if mlp_path is not None and train_baseline:
        raise ValueError("give either --mlp or --train-baseline, not both")
    if train_baseline and split == "train":
        raise ValueError("--train-baseline trains on the train split: it cannot be scored on it (use val or test)")
    if mlp_path is not None:
        mlp, mlp_meta = load_model_dir(mlp_path)
    ds = Dataset(data)
    if not ds.episodes(split):
        raise DatasetError(f"{ds.root}: no episodes in the {split!r} split")
    out.mkdir(parents=True, exist_ok=True)
    mlp_source = "given"
    if train_baseline:
        mlp_path = quick_mlp(data, out, progress)
        mlp, mlp_meta = load_model(mlp_path)
        mlp_source = f"quick, trained on this dataset's train split (training.evaluate.QUICK_MLP, {QUICK_MLP['max_steps']} steps)"
    elif mlp_path is None:
        from recog import DEFAULT_MLP_DIR

        mlp_path = DEFAULT_MLP_DIR
        mlp, mlp_meta = load_model(mlp_path)
        mlp_source = "shipped (recog/default_mlp)"
    if mlp.kind != "mlp":
        log.warning("--mlp %s holds a %r model, not an MLP", mlp_path, mlp.kind)
    data_split = truncate(load_split(ds, split, with_lengths=True, progress=progress), max_frames)
    N, U = data_split.readings.shape[:2]
    rate = ds.rate_hz
    true = data_split.shapes
    episode_of = np.repeat(np.arange(data_split.n_episodes), data_split.episode_lengths)
    t_in_ep = (np.arange(N) - data_split.starts[episode_of]) / rate  # (N,) s since episode start

    # readings of every sensor condition: the recorded ones plus the re-applied levels
    conditions = {"recorded": data_split.readings}
    for lv in levels:
        conditions[lv] = readings_at_level(data_split, lv, rate, seed).astype(np.float32)

    # geometric subsample (the same frames for every method in the side-by-side table)
    geo_eps = pick_episodes(list(data_split.worlds), geo_episodes)
    lens = np.asarray(data_split.episode_lengths)
    segs = [(geo_eps[e], s, b) for e, s, b in uniform_segments(lens[geo_eps], geo_frames, geo_segment,
                                                               max(geo_burn_in, 0))]
    scored = np.zeros(N, bool)
    for e, s, b in segs:
        scored[data_split.starts[e] + s:data_split.starts[e] + b] = True
    slack_n = slack_counts(data_split.lengths)  # (N, U), from the true lengths
    slack_segs = slack_segments(slack_n.any(axis=1), data_split, scored, geo_slack_frames) if geo_frames else []
    if geo_burn_in < 0:  # full history: the slack segments only where the stream passes anyway
        last = {e: max(b for ee, _, b in segs if ee == e) for e in {e for e, _, _ in segs}}
        slack_segs = [(e, s, b) for e, s, b in slack_segs if e in last and b <= last[e]]

    results: dict[str, dict] = {}
    torch_threads = torch.get_num_threads()
    timing = {}
    for name, readings in conditions.items():
        t0 = time.perf_counter()
        res = {"model": node_errors_mm(predict_split(model, readings, data_split), true),
               "mlp": node_errors_mm(predict_split(mlp, readings, data_split), true)}
        timing[f"learned_{name}_s"] = time.perf_counter() - t0
        if geo_frames:
            segments = segs + (slack_segs if name == "recorded" else [])
            geo, per = run_geometric(readings, data_split, segments, geo_burn_in, progress, desc=f"geometric {name}")
            res["geometric"] = node_errors_mm(geo, true)  # NaN outside its frames
            timing[f"geometric_{name}_ms_per_unit_frame"] = per * 1e3
        results[name] = res
        log.info("%s: model %.3f mm, mlp %.3f mm (all frames)%s", name, np.mean(res["model"]), np.mean(res["mlp"]),
                 f", geometric {np.nanmean(res['geometric'][scored]):.3f} mm (subsample)" if geo_frames else "")

    methods = ["model", "geometric", "mlp"] if geo_frames else ["model", "mlp"]
    rec = results["recorded"]
    sub = scored if geo_frames else np.ones(N, bool)

    def table(mask_frames: np.ndarray, res: dict, unit_mask: np.ndarray | None = None) -> dict:
        out_ = {}
        for m in methods:
            e = res[m][mask_frames]
            if unit_mask is not None:
                e = e[unit_mask[mask_frames]]
            out_[m] = summarise(e)
        return out_

    doc: dict = {
        "split": split, "data": str(ds.root), "model_dir": str(resolve_model_dir(model_path)),
        "model_kind": model.kind, "model_config": model.config.to_dict(),
        "mlp_dir": str(resolve_model_dir(mlp_path)), "mlp_source": mlp_source,
        "mlp_config": mlp.config.to_dict(),
        "n_frames": int(sub.sum()), "n_unit_frames": int(sub.sum() * U), "n_node_errors": int(sub.sum() * U * 12),
        "n_frames_all": int(N), "n_episodes": data_split.n_episodes, "rate_hz": rate,
        "subsample": {"geo_frames": geo_frames, "segments": len(segs), "segment_frames": geo_segment,
                      "burn_in_frames": geo_burn_in, "episodes": [int(data_split.indices[e]) for e in geo_eps],
                      "description": "side-by-side table: in the chosen episodes (spread over the world families) "
                                     "evenly spaced segments of scored frames; the geometric baseline streams "
                                     + ("each episode from its first frame (the history the learned models see)"
                                        if geo_burn_in < 0 else "each segment from the rest shape after unscored "
                                        "burn-in frames") + "; learned models run over whole episodes"},
    }
    doc.update(table(sub, rec))
    doc["all_frames"] = {"model": summarise(rec["model"]), "mlp": summarise(rec["mlp"])}

    # slack threads (per unit-frame)
    slack_unit = slack_n > 0
    geo_frames_mask = np.isfinite(rec["geometric"][:, 0, 0]) if geo_frames else np.ones(N, bool)
    doc["slack"] = {
        "rule": "true length <= natural length",
        "fraction_unit_frames_with_slack": float(slack_unit.mean()),
        "fraction_threads_slack": float(slack_n.sum() / (N * U * 24)),
        "with_slack": {**table(geo_frames_mask, rec, slack_unit),
                       "n_unit_frames": int(slack_unit[geo_frames_mask].sum())},
        "without_slack": table(sub, rec, ~slack_unit),
        "with_slack_all_frames": {"model": summarise(rec["model"][slack_unit]), "mlp": summarise(rec["mlp"][slack_unit]),
                                  "n_unit_frames": int(slack_unit.sum())},
    }
    bins = [(0, 0), (1, 1), (2, 2), (3, 4), (5, 24)]
    by_count = {}
    for lo, hi in bins:
        m_unit = (slack_n >= lo) & (slack_n <= hi)
        key = f"{lo}" if lo == hi else f"{lo}-{hi}"
        by_count[key] = {"n_unit_frames": int(m_unit.sum()),
                         **{m: summarise(rec[m][geo_frames_mask][m_unit[geo_frames_mask]]) if m == "geometric"
                            else summarise(rec[m][m_unit]) for m in methods}}
    doc["slack"]["by_count"] = by_count

    # per node, per world, over time
    doc["per_node"] = {name: {m: float(np.nanmean(rec[m][sub][..., k])) for m in methods}
                       for k, name in enumerate(t6.NODE_NAMES)}
    doc["per_world"] = {}
    for w in sorted(set(data_split.worlds)):
        eps = [e for e, ww in enumerate(data_split.worlds) if ww == w]
        fm = np.isin(episode_of, eps)
        doc["per_world"][w] = {"episodes": len(eps), **table(fm & sub, rec),
                               "all_frames": {m: summarise(rec[m][fm]) for m in ("model", "mlp")}}
    edges = np.arange(0.0, float(t_in_ep.max()) + 1.0, 1.0)
    tb = np.clip(np.digitize(t_in_ep, edges) - 1, 0, len(edges) - 1)
    ot = {"t_start_s": edges.tolist(), "frames": [int((tb == i).sum()) for i in range(len(edges))]}
    for m in ("model", "mlp"):
        ot[m] = [float(rec[m][tb == i].mean()) if (tb == i).any() else None for i in range(len(edges))]
    if geo_frames:
        ot["geometric"] = [float(np.nanmean(rec["geometric"][(tb == i) & sub])) if ((tb == i) & sub).any() else None
                           for i in range(len(edges))]
    doc["over_time"] = ot

    # per unit position (index 0 is the rear end of the robot at its start pose), drift summary
    doc["per_unit"] = {f"unit{k}": {**table(sub, rec, np.eye(U, dtype=bool)[k][None].repeat(N, 0)),
                                    "all_frames": {m: summarise(rec[m][:, k]) for m in ("model", "mlp")}}
                       for k in range(U)}
    t_max = float(t_in_ep.max()) if N else 0.0
    doc["drift"] = {"bins_s": [[0, 10], [10, 30], [30, 60], [60, max(60.0, t_max + 1)]]}
    for m in ("model", "mlp"):
        doc["drift"][m] = [summarise(rec[m][(t_in_ep >= a) & (t_in_ep < b)])["mean_mm"] for a, b in doc["drift"]["bins_s"]]
    if geo_frames:
        doc["drift"]["geometric"] = [summarise(rec["geometric"][(t_in_ep >= a) & (t_in_ep < b) & sub])["mean_mm"]
                                     for a, b in doc["drift"]["bins_s"]]

    # uncertainty calibration (models with a sigma head): recorded readings, all frames
    if model.config.sigma:
        pred_m = predict_split(model, data_split.readings, data_split)
        sig = predict_sigma(model, data_split.readings, data_split)
        cal = {"all": calibration(pred_m, sig, true), "nominal": {"coord_1sigma": 0.6827, "coord_2sigma": 0.9545,
                                                                   "node_68": 0.6827, "node_95": 0.9545},
               "sigma_scale": float(model.sigma_scale), "per_world": {}, "per_unit": {}}
        for w in sorted(set(data_split.worlds)):
            fm = np.isin(episode_of, [e for e, ww in enumerate(data_split.worlds) if ww == w])
            cal["per_world"][w] = calibration(pred_m[fm], sig[fm], true[fm])
        for k in range(U):
            cal["per_unit"][f"unit{k}"] = calibration(pred_m[:, k], sig[:, k], true[:, k])
        err_all = node_errors_mm(pred_m, true).ravel()
        q = np.quantile(sig.ravel(), [0.0, 0.25, 0.5, 0.75, 1.0])
        cal["error_by_sigma_quartile_mm"] = [float(err_all[(sig.ravel() >= a) & (sig.ravel() <= b)].mean())
                                             for a, b in zip(q[:-1], q[1:])]
        doc["calibration"] = cal

    # sensor levels
    doc["vs_sensor"] = {name: {**table(sub, res), "all_frames": {m: summarise(res[m]) for m in ("model", "mlp")}}
                        for name, res in results.items()}

    # headline comparison and targets
    def improvement(block):
        base = [block[m]["mean_mm"] for m in ("geometric", "mlp") if m in block and block[m]["mean_mm"] is not None]
        if not base or block["model"]["mean_mm"] is None:
            return None, None
        b = min(base)
        name = [m for m in ("geometric", "mlp") if m in block and block[m]["mean_mm"] == b][0]
        return 1.0 - block["model"]["mean_mm"] / b, name

    imp, better = improvement(doc)
    imp_s, better_s = improvement(doc["slack"]["with_slack"])
    doc["improvement"] = {"overall": imp, "better_baseline": better, "with_slack": imp_s,
                          "better_baseline_with_slack": better_s}
    doc["targets"] = {
        "mean_mm_le_1.3": doc["model"]["mean_mm"] is not None and doc["model"]["mean_mm"] <= TARGETS["mean_mm"],
        "p95_mm_le_4": doc["model"]["p95_mm"] is not None and doc["model"]["p95_mm"] <= TARGETS["p95_mm"],
        "30pct_better_overall": imp is not None and imp >= TARGETS["improvement"],
        "30pct_better_with_slack": imp_s is not None and imp_s >= TARGETS["improvement"],
    }
    if "calibration" in doc:
        c = doc["calibration"]["all"]
        doc["targets"]["calibration_within_5_points"] = bool(
            abs(c["coord_1sigma"] - 0.6827) <= TARGETS["calibration_points"]
            and abs(c["coord_2sigma"] - 0.9545) <= TARGETS["calibration_points"])
    timing["total_s"] = time.perf_counter() - t_start
    timing["torch_threads"] = torch_threads
    doc["timing"] = timing
    doc["model_extra"] = {k: meta.get("extra", {}).get(k) for k in ("step", "val_mean_mm", "data", "train_episodes")}
    if mlp_meta is not None:
        doc["mlp_extra"] = {k: mlp_meta.get("extra", {}).get(k) for k in ("step", "val_mean_mm", "data")}

    write_text_atomic(out / "metrics.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    write_plots(doc, rec, sub, out)
    log.info("wrote %s (%.0f s)", out / "metrics.json", timing["total_s"])
    return doc


# ====================================================================================== plots
def _figure(w=7.0, h=4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


_COLORS = {"model": "tab:blue", "geometric": "tab:orange", "mlp": "tab:green"}
_LABELS = {"model": "LSTM", "geometric": "geometric", "mlp": "MLP"}


def _bars(ax, groups: list[str], values: dict[str, list], ylabel: str):
    methods = list(values)
    w = 0.8 / len(methods)
    x = np.arange(len(groups))
    for i, m in enumerate(methods):
        vals = [np.nan if v is None else v for v in values[m]]
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, vals, w, label=_LABELS.get(m, m), color=_COLORS.get(m))
    ax.set_xticks(x, groups, rotation=30 if len(groups) > 6 else 0)
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)


def write_plots(doc: dict, rec: dict, sub: np.ndarray, out: pathlib.Path) -> None:
    """The PNGs of an evaluation (see the module docstring)."""
    methods = [m for m in ("model", "geometric", "mlp") if m in rec]
    fig, ax = _figure()
    for m in methods:
        e = np.sort(rec[m][sub].ravel())
        e = e[np.isfinite(e)]
        ax.plot(e, np.linspace(0, 1, len(e)), label=f"{_LABELS[m]} (mean {e.mean():.2f} mm)", color=_COLORS[m])
    ax.set(xlabel="node error, mm", ylabel="fraction of nodes", title=f"node error CDF ({doc['split']}, {doc['n_frames']} frames)",
           xlim=(0, max(8.0, doc["model"]["p95_mm"] * 2)))
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "error_cdf.png", dpi=100)

    fig, ax = _figure(10, 4)
    names = list(doc["per_node"])
    _bars(ax, names, {m: [doc["per_node"][n][m] for n in names] for m in methods}, "mean node error, mm")
    ax.set_title("per node")
    save_figure(fig, out / "per_node.png", dpi=100)

    fig, ax = _figure()
    worlds = list(doc["per_world"])
    _bars(ax, worlds, {m: [doc["per_world"][w][m]["mean_mm"] for w in worlds] for m in methods}, "mean node error, mm")
    ax.set_title("per world type (subsample)")
    save_figure(fig, out / "per_world.png", dpi=100)

    fig, ax = _figure()
    ot = doc["over_time"]
    t = np.array(ot["t_start_s"]) + 0.5
    for m in methods:
        y = np.array([np.nan if v is None else v for v in ot[m]], float)
        ax.plot(t, y, "o-" if m == "geometric" else "-", ms=3, label=_LABELS[m], color=_COLORS[m])
    ax.set(xlabel="time in episode, s", ylabel="mean node error, mm", title="over time in an episode")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, out / "over_time.png", dpi=100)

    fig, ax = _figure()
    bc = doc["slack"]["by_count"]
    keys = list(bc)
    _bars(ax, [f"{k}\n(n={bc[k]['n_unit_frames']})" for k in keys],
          {m: [bc[k][m]["mean_mm"] for k in keys] for m in methods}, "mean node error, mm")
    ax.set(xlabel="slack threads in the unit", title="vs slack threads")
    save_figure(fig, out / "vs_slack.png", dpi=100)

    fig, ax = _figure()
    conds = list(doc["vs_sensor"])
    _bars(ax, conds, {m: [doc["vs_sensor"][c][m]["mean_mm"] for c in conds] for m in methods}, "mean node error, mm")
    ax.set(title="vs sensor level (subsample)")
    save_figure(fig, out / "vs_sensor.png", dpi=100)
