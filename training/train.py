"""Train a shape recogniser (ShapeLSTM, the MLP baseline or the TCN ablation) on a simdata dataset.

    recog-train --data DIR --out RUN [--config FILE] [--resume] [--kind lstm|mlp] [--max-steps N] ...
    torchrun --nproc_per_node=2 --standalone -m training.train --data DIR --out RUN ...   (DDP)

Read top to bottom: config -> data -> model -> optimiser and schedule -> checkpoint/resume -> loop.

* Loss: MSE of the node coordinates after ``burn_in`` frames of each window, in units of the
  training-set std of each coordinate (``loss: normalised``) or in mm^2 (``loss: mm``).
* Validation: every ``eval_interval`` steps, on whole validation episodes from a fresh state (as on
  the robot); val loss (same loss) and mean node error in mm.  The best val loss is saved with
  :func:`recog.save_model` to ``RUN/model``; early stopping after ``patience`` evaluations without a
  new best.
* Checkpoints (``training.checkpoint``) after every evaluation, on ``--stop-after`` and on Ctrl-C:
  everything needed to continue bit for bit with ``--resume``.
* ``RUN/config.json`` (resolved config), ``RUN/metrics.csv`` (step, epoch, train_loss, val_loss,
  val_mean_mm, lr, samples_per_s, frames_per_s, elapsed_s), ``RUN/curves.png``,
  ``RUN/summary.json``.
* DDP: launched by ``torchrun`` (``WORLD_SIZE`` > 1), gloo on the CPU, nccl on CUDA; every process
  holds the data and takes its share of each global batch (:class:`training.data.WindowSampler`);
  gradients are averaged; only rank 0 writes files.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import pathlib
import random
import time

import numpy as np

from simdata.io import one_line, save_figure, write_text_atomic
import torch
from torch import nn

from recog import ShapeModel, load_model, save_model
from recog.model import model_class
from simdata.dataset import Dataset

from . import checkpoint as ckpt
from .config import ConfigError, TrainConfig
from .data import (INDEX_OFFSET, SensorResampler, SplitData, episodewise, Windows, WindowSampler, augment_noise, effective_window, fit_normalizer, gather,
                   split_fingerprint, train_val_many)

log = logging.getLogger(__name__)

METRICS_FIELDS = ("step", "epoch", "train_loss", "val_loss", "val_mean_mm", "lr", "samples_per_s", "frames_per_s",
                  "elapsed_s")
MODEL_DIR = "model"


# ============================================================================ distributed set-up
@dataclasses.dataclass
class Dist:
    """Where this process runs: rank, number of processes, device."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = dataclasses.field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def pick_device(pref: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA if available, else CPU; ``cuda`` without a GPU is an error."""
    if pref == "cuda" and not torch.cuda.is_available():
        raise ConfigError("TrainConfig.device is 'cuda' but no CUDA device is available")
    if pref == "cuda" or (pref == "auto" and torch.cuda.is_available()):
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def setup_distributed(pref: str) -> Dist:
    """Join the process group if launched by torchrun (``WORLD_SIZE`` > 1), else a single process."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = pick_device(pref, local_rank)
    if world_size <= 1:
        return Dist(device=device)
    import torch.distributed as tdist

    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    tdist.init_process_group(backend=backend)
    d = Dist(rank=tdist.get_rank(), world_size=tdist.get_world_size(), local_rank=local_rank, device=device)
    log.info("DDP: rank %d of %d on %s (%s)", d.rank, d.world_size, device, backend)
    return d


def all_reduce_sum(values: list[float], dist: Dist) -> list[float]:
    """Sum a few floats over all processes (identity for one process)."""
    if not dist.enabled:
        return values
    import torch.distributed as tdist

    t = torch.tensor(values, dtype=torch.float64, device=dist.device)
    tdist.all_reduce(t)
    return t.tolist()


def all_true(flag: bool, dist: Dist) -> bool:
    """True on every process iff ``flag`` is true on any (used to stop all ranks together)."""
    return all_reduce_sum([1.0 if flag else 0.0], dist)[0] > 0


def first_worlds(indices, n: int) -> list[int]:
    """Positions of the ``n`` training episodes ``train_worlds`` keeps: the first ones of each dataset,
    in proportion to its share of the joined split (one dataset: simply the first ``n``; its
    episodes are drawn at random, so they are a random subset of its worlds).

    Parameters
    ----------
    indices : (E,) int
        Episode indices of the joined split (dataset ``d`` offset by ``training.data.INDEX_OFFSET``).
    n : int
        Episodes to keep, ``1 <= n <= E``.
    """
    which = np.asarray(indices, dtype=np.int64) // INDEX_OFFSET
    sets = [np.flatnonzero(which == d) for d in np.unique(which)]
    share = np.array([len(p) for p in sets], dtype=float) * n / len(which)
    take = np.floor(share).astype(int)
    for d in np.argsort(-(share - take), kind="stable")[: n - int(take.sum())]:  # largest remainders
        take[d] += 1
    return sorted(int(e) for p, k in zip(sets, take) for e in p[:k])


# ======================================================================= model, optimiser, schedule
def build_model(config: TrainConfig, normalizer) -> ShapeModel:
    """The model of ``config.kind`` with the training-set normaliser, weights seeded by ``config.seed``."""
    return model_class(config.kind)(config.model, normalizer, seed=config.seed)


def build_optimizer(model: nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW, weight decay on the matrices only (not biases)."""
    decay = [p for p in model.parameters() if p.requires_grad and p.dim() >= 2]
    other = [p for p in model.parameters() if p.requires_grad and p.dim() < 2]
    groups = [{"params": decay, "weight_decay": config.weight_decay}, {"params": other, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=config.lr, betas=config.betas, foreach=False)


def lr_at(step: int, config: TrainConfig) -> float:
    """Learning rate of optimiser step ``step`` (0-based): linear warm-up, then cosine to ``min_lr``."""
    if config.warmup_steps > 0 and step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    span = max(1, config.max_steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    return config.min_lr + 0.5 * (config.lr - config.min_lr) * (1.0 + math.cos(math.pi * progress))


# ==================================================================================== loss, eval
def shape_loss(model: ShapeModel, pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean squared node-coordinate error: normalised by the training std, or in mm^2 (``kind == "mm"``).

    ``pred``, ``target`` : ``(..., 12, 3)`` tensors of node positions in the unit frames, m.
    """
    if kind == "mm":
        return ((pred - target) * 1e3).pow(2).mean()
    return model.normalised_mse(pred, target)


def sigma_nll(model: ShapeModel, pred: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor,
              detach: bool = True) -> torch.Tensor:
    """Gaussian negative log-likelihood of the node coordinates under the per-node std.

    Parameters
    ----------
    model : ShapeModel
        Gives the node scale (the std is measured in units of :meth:`ShapeModel.node_scale`).
    pred : (..., 12, 3) tensor, m
    sigma : (..., 12) tensor, m
        Per-node std of each coordinate.
    target : (..., 12, 3) tensor, m
    detach : bool
        Score the std against the detached error (the shapes keep their MSE loss unchanged and
        only the std learns from this term); False trains the mean by the NLL too.

    Returns
    -------
    () tensor
        ``mean(0.5 (e / sigma)^2 + log sigma)`` over coordinates (constant dropped).
    """
    err = (pred.detach() if detach else pred) - target
    scale = model.node_scale()
    s = sigma / scale
    z2 = (err / scale[:, None]).pow(2).mean(dim=-1) / s.pow(2)  # mean over the 3 coordinates
    return (0.5 * z2 + torch.log(s)).mean()


COVERAGE_LEVELS = (1.0, 2.0)
NOMINAL_COVERAGE = {1.0: 0.6827, 2.0: 0.9545}
"""Share of a Gaussian coordinate within 1 and 2 std."""


def fit_sigma_scale(z: np.ndarray) -> float:
    """The factor on the predicted std that best matches the nominal 1- and 2-sigma coverage.

    Parameters
    ----------
    z : (n,) float
        ``|error| / sigma`` per coordinate (validation set, calibration factor 1).

    Returns
    -------
    float
        ``k`` minimising ``sum_c (share(z < c k) - nominal(c))^2`` over c = 1, 2 (grid search).
    """
    z = np.sort(np.asarray(z, dtype=np.float64).ravel())
    if z.size == 0:
        return 1.0
    ks = np.geomspace(0.05, 50.0, 1201)
    cost = np.zeros_like(ks)
    for c in COVERAGE_LEVELS:
        share = np.searchsorted(z, c * ks) / z.size
        cost += (share - NOMINAL_COVERAGE[c]) ** 2
    return float(ks[int(np.argmin(cost))])


@torch.no_grad()
def calibrate_sigma(model: ShapeModel, split: SplitData, device, max_batch: int = 16) -> dict:
    """Fit and set ``model.sigma_scale`` on whole episodes of ``split`` (val), from a fresh state.

    Returns
    -------
    dict
        ``sigma_scale``, and the coverage at 1 and 2 sigma before and after.
    """
    model.eval()
    model.set_sigma_scale(1.0)
    zs = []
    for e in range(split.n_episodes):
        p = split.episode(e)
        r = torch.from_numpy(p["readings"][None]).to(device)
        v = torch.from_numpy(p["valves"][None]).to(device)
        pred, sig, _ = model(r, v, with_sigma=True)
        err = (pred - torch.from_numpy(p["shapes"][None]).to(device)).abs()
        zs.append((err / sig[..., None]).cpu().numpy().ravel())
    z = np.concatenate(zs) if zs else np.zeros(0)
    k = fit_sigma_scale(z)
    model.set_sigma_scale(k)
    before = {f"{c:g}sigma": float(np.mean(z < c)) for c in COVERAGE_LEVELS} if z.size else {}
    after = {f"{c:g}sigma": float(np.mean(z < c * k)) for c in COVERAGE_LEVELS} if z.size else {}
    return {"sigma_scale": k, "coverage_uncalibrated": before, "coverage": after, "split": split.name}


@torch.no_grad()
def evaluate_split(model: ShapeModel, split: SplitData, config: TrainConfig, dist: Dist,
                   max_batch: int = 16) -> dict[str, float]:
    """Loss and mean node error on whole episodes, each from a fresh state (as on the robot).

    Episodes are shared out across processes and the sums reduced, so every process gets the same
    numbers.

    Returns
    -------
    dict
        ``loss`` (the training loss over all frames), ``mean_mm`` (mean Euclidean node error, mm),
        ``frames``.
    """
    was_training = model.training
    model.eval()
    sq, dist_sum, n_coords, n_nodes, n_frames = 0.0, 0.0, 0.0, 0.0, 0.0
    mine = list(range(dist.rank, split.n_episodes, dist.world_size))
    by_len: dict[int, list[int]] = {}
    for e in mine:
        by_len.setdefault(int(split.episode_lengths[e]), []).append(e)
    for T, eps in by_len.items():
        for i in range(0, len(eps), max_batch):
            chunk = eps[i:i + max_batch]
            parts = [split.episode(e) for e in chunk]
            r = torch.from_numpy(np.stack([p["readings"] for p in parts])).to(dist.device)
            v = torch.from_numpy(np.stack([p["valves"] for p in parts])).to(dist.device)
            s = torch.from_numpy(np.stack([p["shapes"] for p in parts])).to(dist.device)
            if model.config.sigma:
                pred, sig, _ = model(r, v, with_sigma=True)
                loss = shape_loss(model, pred, s, config.loss) + config.sigma_weight * sigma_nll(model, pred, sig, s)
            else:
                pred, _ = model(r, v)
                loss = shape_loss(model, pred, s, config.loss)
            sq += float(loss) * s.numel()
            n_coords += s.numel()
            d = torch.linalg.vector_norm(pred - s, dim=-1)
            dist_sum += float(d.sum()) * 1e3
            n_nodes += d.numel()
            n_frames += s.shape[0] * s.shape[1]
    sq, dist_sum, n_coords, n_nodes, n_frames = all_reduce_sum([sq, dist_sum, n_coords, n_nodes, n_frames], dist)
    model.train(was_training)
    if n_coords == 0:
        return {"loss": float("nan"), "mean_mm": float("nan"), "frames": 0}
    return {"loss": sq / n_coords, "mean_mm": dist_sum / n_nodes, "frames": int(n_frames)}


# ================================================================================ run directory
def read_metrics(path: pathlib.Path) -> list[dict]:
    """Rows of a ``metrics.csv`` (values as floats; empty -> NaN)."""
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        try:
            return [{k: (float(v) if v not in ("", None) else float("nan")) for k, v in row.items()}
                    for row in csv.DictReader(fh)]
        except (ValueError, TypeError, csv.Error) as exc:
            raise ckpt.CheckpointError(f"{path}: corrupt metrics table ({exc}); restore it or start a new run") from None


def write_metrics(path: pathlib.Path, rows: list[dict]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=METRICS_FIELDS)
        w.writeheader()
        for row in rows:
            w.writerow({k: _fmt(row.get(k)) for k in METRICS_FIELDS})
    tmp.replace(path)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def plot_curves(rows: list[dict], path: pathlib.Path, title: str = "") -> None:
    """``curves.png``: train/val loss, val mean node error, learning rate against step."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        return
    step = np.array([r["step"] for r in rows])
    col = lambda k: np.array([r.get(k, float("nan")) for r in rows], dtype=float)  # noqa: E731
    fig = Figure(figsize=(12, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots(1, 3)
    ax[0].semilogy(step, col("train_loss"), label="train")
    ax[0].semilogy(step, col("val_loss"), "o-", ms=3, label="val")
    ax[0].set(xlabel="step", ylabel="loss", title="loss")
    ax[0].legend()
    ax[1].plot(step, col("val_mean_mm"), "o-", ms=3)
    ax[1].set(xlabel="step", ylabel="mm", title="val mean node error")
    ax[1].grid(alpha=0.3)
    ax[2].plot(step, col("lr"))
    ax[2].set(xlabel="step", ylabel="lr", title="learning rate")
    if title:
        fig.suptitle(title)
    save_figure(fig, path, dpi=100)


# ============================================================================== checkpoint state
def _rng_state() -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"cuda.{i}"] = s
    py = random.getstate()
    np_state = np.random.get_state()
    doc = {"python": [py[0], list(py[1]), py[2]],
           "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])]}
    return tensors, doc


def _set_rng_state(tensors: dict[str, torch.Tensor], doc: dict) -> None:
    torch.set_rng_state(tensors["torch"])
    cuda = sorted((int(k.split(".")[1]), v) for k, v in tensors.items() if k.startswith("cuda."))
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([v for _, v in cuda])
    py = doc["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = doc["numpy"]
    np.random.set_state((n[0], np.array(n[1], dtype=np.uint32), n[2], n[3], n[4]))


def _gather_rng(dist: Dist) -> tuple[dict[str, torch.Tensor], dict]:
    """RNG states of every process (collected on all ranks; rank 0 writes them)."""
    tensors, doc = _rng_state()
    if not dist.enabled:
        return {f"rng.{k}.0": v for k, v in tensors.items()}, {"0": doc}
    import torch.distributed as tdist

    everything = [None] * dist.world_size
    tdist.all_gather_object(everything, ({k: v.tolist() for k, v in tensors.items()}, doc))
    out_t, out_d = {}, {}
    for r, (t, d) in enumerate(everything):
        out_t.update({f"rng.{k}.{r}": torch.tensor(v, dtype=torch.uint8) for k, v in t.items()})
        out_d[str(r)] = d
    return out_t, out_d


@dataclasses.dataclass
class LoopState:
    """The scalar state of the loop (saved in the checkpoint JSON)."""

    step: int = 0
    best_val: float = float("inf")
    best_step: int = -1
    best_mean_mm: float = float("nan")
    bad_evals: int = 0
    loss_sum: float = 0.0
    loss_count: int = 0
    samples_since_log: int = 0
    elapsed_s: float = 0.0
    time_since_log: float = 0.0
    last_eval_step: int = -1
    stopped: str = ""

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["best_val"] = None if not math.isfinite(self.best_val) else self.best_val
        d["best_mean_mm"] = None if not math.isfinite(self.best_mean_mm) else self.best_mean_mm
        return d

    @classmethod
    def from_dict(cls, d: dict) -> LoopState:
        d = dict(d)
        d["best_val"] = float("inf") if d.get("best_val") is None else d["best_val"]
        d["best_mean_mm"] = float("nan") if d.get("best_mean_mm") is None else d["best_mean_mm"]
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


def write_checkpoint(run: pathlib.Path, model: ShapeModel, opt, sampler: WindowSampler, st: LoopState,
                     config: TrainConfig, fingerprint: str, dist: Dist) -> None:
    """Collective (RNG states are gathered from all processes); rank 0 writes."""
    rng_t, rng_d = _gather_rng(dist)
    if not dist.is_main:
        return
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    opt_t, opt_rest = ckpt.flatten_optimizer(opt.state_dict())
    tensors.update(opt_t)
    tensors.update(rng_t)
    meta = {"loop": st.to_dict(), "sampler": sampler.state_dict(), "optimizer": opt_rest, "rng": rng_d,
            "config": config.to_dict(), "data_fingerprint": fingerprint, "world_size": dist.world_size,
            "torch_version": torch.__version__}
    ckpt.save_checkpoint(run, st.step, tensors, meta)


def _older_intact(run: pathlib.Path) -> str:
    """Where the newest checkpoint is unreadable: a hint naming an older one that reads, else ''.

    Not a silent fallback: a damaged file is worth a look before training goes on from an older step.
    """
    steps = ckpt.list_checkpoints(run)
    for step in reversed(steps[:-1]):
        try:
            ckpt.load_checkpoint(run, step)
        except ckpt.CheckpointError:
            continue
        names = " and ".join(p.name for p in ckpt.checkpoint_paths(run, steps[-1]))
        return f"; step {step}'s checkpoint is intact: move {names} away to resume from it"
    return ""


def restore_checkpoint(run: pathlib.Path, model: ShapeModel, opt, sampler: WindowSampler, config: TrainConfig,
                       fingerprint: str, dist: Dist) -> LoopState:
    """Load the newest checkpoint of ``run`` into model, optimiser, sampler and RNGs.

    Raises
    ------
    CheckpointError
        Corrupt files, or a checkpoint of another config, dataset or model.
    """
    try:
        tensors, meta = ckpt.load_checkpoint(run)
    except ckpt.CheckpointError as exc:
        raise ckpt.CheckpointError(f"{exc}{_older_intact(run)}") from None
    where = run / ckpt.CKPT_DIR / f"ckpt_{meta['step']:07d}.json"
    try:
        saved = TrainConfig.from_dict(meta["config"], where=str(where))
    except (KeyError, ConfigError) as exc:
        raise ckpt.CheckpointError(f"{where}: bad config record ({exc})") from None
    diff = saved.differences(config)
    if diff:
        raise ckpt.CheckpointError(f"{where}: written with a different config ({', '.join(diff)} differ)")
    if meta.get("data_fingerprint") != fingerprint:
        raise ckpt.CheckpointError(f"{where}: written for other training data (episode list/checksums differ)")
    if meta.get("world_size") != dist.world_size:
        log.warning("checkpoint written by %s process(es), resuming with %d: not bit-exact",
                    meta.get("world_size"), dist.world_size)
    model_t = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
    try:
        model.load_state_dict(model_t, strict=True)
        opt.load_state_dict(ckpt.unflatten_optimizer(tensors, meta["optimizer"]))
        sampler.load_state_dict(meta["sampler"])
    except (KeyError, ValueError, RuntimeError) as exc:
        raise ckpt.CheckpointError(f"{where}: does not match this model/optimiser ({one_line(exc)})") from None
    r = str(dist.rank) if str(dist.rank) in meta.get("rng", {}) else "0"
    rng_t = {k[len("rng."):-len(f".{r}")]: v for k, v in tensors.items()
             if k.startswith("rng.") and k.endswith(f".{r}")}
    try:
        _set_rng_state(rng_t, meta["rng"][r])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ckpt.CheckpointError(f"{where}: bad RNG state ({one_line(exc)})") from None
    st = LoopState.from_dict(meta["loop"])
    log.info("resumed from step %d (epoch %d, best val %.4g at step %d)", st.step, sampler.epoch, st.best_val,
             st.best_step)
    return st


# ====================================================================================== the run
def prepare_run_dir(run: pathlib.Path, config: TrainConfig, resume: bool) -> TrainConfig:
    """Check the run directory against ``resume`` and return the config to use.

    Raises
    ------
    ConfigError
        Resuming without a run there, a new run over an existing one, or a resume with changed
        settings (other than :data:`training.config.RUNTIME_FIELDS`).
    """
    cfg_path = run / "config.json"
    if resume:
        if not cfg_path.is_file():
            raise ConfigError(f"{cfg_path}: no run to resume (config.json missing)")
        try:
            saved = TrainConfig.from_dict(json.loads(cfg_path.read_text()), where=str(cfg_path))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{cfg_path}: not valid JSON ({exc.msg})") from None
        diff = saved.differences(config)
        if diff:
            raise ConfigError(f"{cfg_path}: --resume with changed settings ({', '.join(diff)}); "
                              f"only {', '.join(('data', 'device', 'num_workers', 'threads', 'time_limit_s'))} may change")
        return config
    if cfg_path.exists() or ckpt.list_checkpoints(run):
        raise ConfigError(f"{run}: already holds a training run; use --resume to continue it or a new --out")
    return config


def train(config: TrainConfig, out, *, resume: bool = False, stop_after: int | None = None,
          progress: bool = True) -> dict:
    """Run (or resume) training; returns the summary (also written to ``RUN/summary.json``).

    Parameters
    ----------
    config : TrainConfig
        Validated config; ``config.data`` is the dataset directory.
    out : path
        Run directory (created).
    resume : bool
        Continue the run in ``out`` from its newest checkpoint (bit-exact with one uninterrupted
        run on the same number of processes and threads).
    stop_after : int, optional
        Stop after this optimiser step (checkpoint written, schedule unchanged): for tests and
        planned interruptions.
    progress : bool
        tqdm bar on rank 0.

    Raises
    ------
    ConfigError, DatasetError, CheckpointError
        Bad settings, data or checkpoint (one-line messages).
    """
    run = pathlib.Path(out)
    if not config.data:
        raise ConfigError("TrainConfig.data is empty: pass --data DIR or set data: in the config")
    found = [Dataset(p) for p in config.data_paths]  # info.json readable? (cheap; before the device and data work)
    for other in found[1:]:
        for key in ("rate_hz", "n_units"):
            if other.info[key] != found[0].info[key]:
                raise ConfigError(f"TrainConfig.data: {other.root} has {key} {other.info[key]}, "
                                  f"{found[0].root} {found[0].info[key]}; datasets trained together must agree")
    prepare_run_dir(run, config, resume)

    dist = setup_distributed(config.device)
    try:
        return _train(config, run, dist, resume, stop_after, progress)
    finally:
        if dist.enabled:
            import torch.distributed as tdist

            tdist.destroy_process_group()


def _train(config: TrainConfig, run: pathlib.Path, dist: Dist, resume: bool, stop_after: int | None,
           progress: bool) -> dict:
    # ---- threads and seeds ---------------------------------------------------------------------
    threads = config.threads
    if threads == 0 and dist.enabled and dist.device.type == "cpu":
        threads = max(1, (os.cpu_count() or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", dist.world_size)))
    if threads > 0:
        torch.set_num_threads(threads)
    torch.manual_seed(config.seed * 1000 + dist.rank)  # dropout; saved/restored in checkpoints

    # ---- data --------------------------------------------------------------------------------
    dss = [Dataset(p) for p in config.data_paths]  # one snapshot of each info.json (a dataset may still be growing)
    ds = dss[0]
    train_set, val_set = train_val_many(dss, num_workers=config.num_workers, with_lengths=bool(config.resample_sensor),
                                        progress=progress and dist.is_main)
    if config.train_worlds and config.train_worlds < train_set.n_episodes:
        log.info("using %d of %d training episodes (train_worlds)", config.train_worlds, train_set.n_episodes)
        train_set = train_set.subset(first_worlds(train_set.indices, config.train_worlds), "train")
    # the sensor front end (ModelConfig.unplay) runs on whole episodes, as ShapeRecognizer runs it on a sequence
    # (a fresh inverse per call: the resampler's next draw runs in a background thread)
    front_end = (lambda y: config.model.play_inverse().apply(y)) if config.model.unplay else None
    if front_end is not None:
        train_set = dataclasses.replace(train_set, readings=episodewise(train_set, train_set.readings, front_end))
        val_set = dataclasses.replace(val_set, readings=episodewise(val_set, val_set.readings, front_end))
    resampler = (SensorResampler(train_set, config.resample_sensor, ds.rate_hz, config.seed, config.resample_every,
                                 drift_start_s=config.drift_start_s, front_end=front_end)
                 if config.resample_sensor else None)
    fingerprint = "+".join(split_fingerprint(d, "train") + "/" + split_fingerprint(d, "val") for d in dss)
    window = effective_window(train_set.episode_lengths, config.window)
    if window <= config.burn_in:
        raise ConfigError(f"TrainConfig.burn_in ({config.burn_in}) leaves nothing of the {window}-frame windows")
    windows = Windows(train_set.episode_lengths, window, config.stride)
    try:
        sampler = WindowSampler(len(windows), config.batch_size, config.seed, dist.rank, dist.world_size)
    except ValueError as exc:
        raise ConfigError(f"TrainConfig.batch_size: {exc}") from None
    if dist.is_main:  # only now: a run refused by the data checks above leaves no folder to block its retry
        run.mkdir(parents=True, exist_ok=True)
        config.save(run / "config.json")
    normalizer = fit_normalizer(train_set)
    log.info("train: %d episodes, %d frames, %d windows of %d frames; val: %d episodes (%s), %d frames",
             train_set.n_episodes, train_set.n_frames, len(windows), window, val_set.n_episodes, val_set.name,
             val_set.n_frames)

    # ---- model and optimiser -----------------------------------------------------------------
    model = build_model(config, normalizer).to(dist.device)
    opt = build_optimizer(model, config)
    net: nn.Module = model
    if dist.enabled:
        from torch.nn.parallel import DistributedDataParallel as DDP

        net = DDP(model, device_ids=[dist.device.index] if dist.device.type == "cuda" else None,
                  broadcast_buffers=False)
    n_params = sum(p.numel() for p in model.parameters())
    log.info("%s model %s: %d parameters on %s", config.kind, config.model, n_params, dist.device)

    # ---- resume --------------------------------------------------------------------------------
    metrics_path = run / "metrics.csv"
    st = LoopState()
    if resume:
        st = restore_checkpoint(run, model, opt, sampler, config, fingerprint, dist)
    rows = [r for r in read_metrics(metrics_path) if r["step"] <= st.step] if dist.is_main else []

    def extra_meta(val: dict) -> dict:
        return {"trainer": "training.train", "step": st.step, "epoch": round(sampler.epochs_done, 4),
                "val_loss": val["loss"], "val_mean_mm": val["mean_mm"],
                "data": str(config.data) if isinstance(config.data, str) else list(config.data),
                "data_fingerprint": fingerprint, "train_episodes": train_set.n_episodes,
                "train_frames": train_set.n_frames, "val_split": val_set.name, "config": config.to_dict()}

    def do_eval() -> dict:
        """Validate, log a metrics row, keep the best model, count bad evaluations."""
        val = evaluate_split(model, val_set, config, dist)
        train_loss = st.loss_sum / st.loss_count if st.loss_count else float("nan")
        rate = st.samples_since_log / st.time_since_log if st.time_since_log > 0 else float("nan")
        row = {"step": st.step, "epoch": round(sampler.epochs_done, 4), "train_loss": train_loss,
               "val_loss": val["loss"], "val_mean_mm": val["mean_mm"], "lr": lr_at(max(st.step - 1, 0), config),
               "samples_per_s": rate, "frames_per_s": rate * window, "elapsed_s": st.elapsed_s}
        st.loss_sum, st.loss_count, st.samples_since_log, st.time_since_log = 0.0, 0, 0, 0.0
        st.last_eval_step = st.step
        score = val[config.select]
        improved = score < st.best_val * (1.0 - config.min_delta) if math.isfinite(st.best_val) else True
        if improved and math.isfinite(score):
            st.best_val, st.best_step, st.best_mean_mm, st.bad_evals = score, st.step, val["mean_mm"], 0
            if dist.is_main:
                save_model(run / MODEL_DIR, model, extra=extra_meta(val))
        else:
            st.bad_evals += 1
        if dist.is_main:
            rows.append(row)
            write_metrics(metrics_path, rows)
            plot_curves(rows, run / "curves.png", title=f"{config.kind} {run.name}")
        log.info("step %d: train %.4g, val %.4g, val %.3f mm%s", st.step, train_loss, val["loss"], val["mean_mm"],
                 " (best)" if improved else "")
        return val

    # ---- the loop ------------------------------------------------------------------------------
    from tqdm import tqdm

    bar = tqdm(total=config.max_steps, initial=st.step, desc=f"train {config.kind}", unit="step",
               disable=not (progress and dist.is_main), dynamic_ncols=True)
    model.train()
    starts, starts_epoch = None, -1
    last_val: dict | None = None
    t_mark = time.perf_counter()
    try:
        while st.step < config.max_steps and not st.stopped:
            # one optimiser step on one global batch (this process's share of it)
            epoch, idx = sampler.next()
            if config.max_epochs and epoch >= config.max_epochs:
                st.stopped = f"max_epochs {config.max_epochs}"
                sampler.epoch, sampler.cursor = epoch, 0  # nothing of this epoch consumed
                break
            if epoch != starts_epoch:
                starts, starts_epoch = windows.starts(epoch, config.seed, config.random_starts), epoch
            readings = resampler.readings(epoch) if resampler is not None else None
            r, v, s = gather(train_set, starts[idx], window, readings)
            r = augment_noise(r, config.reading_noise, config.seed, st.step, dist.rank)
            r, v, s = r.to(dist.device), v.to(dist.device), s.to(dist.device)
            lr = lr_at(st.step, config)
            for g in opt.param_groups:
                g["lr"] = lr
            b = config.burn_in
            if model.config.sigma:
                pred, sig, _ = net(r, v, with_sigma=True)
                loss = (shape_loss(model, pred[:, b:], s[:, b:], config.loss) + config.sigma_weight
                        * sigma_nll(model, pred[:, b:], sig[:, b:], s[:, b:], detach=config.sigma_detach))
            else:
                pred, _ = net(r, v)
                loss = shape_loss(model, pred[:, b:], s[:, b:], config.loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            opt.step()
            st.step += 1
            # bookkeeping
            lv = float(loss.detach())
            if not math.isfinite(lv):
                raise FloatingPointError(f"training loss became {lv} at step {st.step} (lower lr or enable grad_clip)")
            st.loss_sum += lv
            st.loss_count += 1
            st.samples_since_log += config.batch_size
            now = time.perf_counter()
            st.elapsed_s += now - t_mark
            st.time_since_log += now - t_mark
            t_mark = now
            bar.update()
            bar.set_postfix_str(f"loss {lv:.3g}" + (f" val {last_val['mean_mm']:.2f} mm" if last_val else ""))
            # evaluation, early stopping, limits, checkpoint
            at_eval = st.step % config.eval_interval == 0 or st.step == config.max_steps
            timed_out = config.time_limit_s > 0 and all_true(st.elapsed_s >= config.time_limit_s, dist)
            if at_eval or timed_out:
                last_val = do_eval()
                if config.patience and st.bad_evals >= config.patience:
                    st.stopped = f"early stopping: {st.bad_evals} evaluations without improvement"
                elif timed_out:
                    st.stopped = f"time limit {config.time_limit_s:g} s"
                write_checkpoint(run, model, opt, sampler, st, config, fingerprint, dist)
                t_mark = time.perf_counter()  # evaluation and checkpoint time is not training time
            elif stop_after is not None and st.step >= stop_after:
                write_checkpoint(run, model, opt, sampler, st, config, fingerprint, dist)
            if stop_after is not None and st.step >= stop_after and not st.stopped:
                bar.close()
                log.info("stopped after step %d as asked (--stop-after); --resume continues", st.step)
                return _summary(run, config, st, sampler, window, n_params, train_set, val_set, dist,
                                interrupted=True)
    except KeyboardInterrupt:
        bar.close()
        log.warning("interrupted at step %d: writing a checkpoint (--resume continues)", st.step)
        write_checkpoint(run, model, opt, sampler, st, config, fingerprint, dist)
        raise
    finally:
        if resampler is not None:
            resampler.close()
    bar.close()
    if not st.stopped:
        st.stopped = f"max_steps {config.max_steps}"
    if st.last_eval_step != st.step:  # e.g. max_epochs between evaluations
        last_val = do_eval()
        write_checkpoint(run, model, opt, sampler, st, config, fingerprint, dist)
    log.info("finished: %s; best val %.4g (%.3f mm) at step %d", st.stopped, st.best_val, st.best_mean_mm, st.best_step)
    if config.model.sigma and dist.is_main and (run / MODEL_DIR / "model.json").is_file():
        best, meta = load_model(run / MODEL_DIR)
        best.to(dist.device)
        cal = calibrate_sigma(best, val_set, dist.device)
        log.info("uncertainty calibrated on %s: sigma x %.3f; 1/2-sigma coverage %.3f / %.3f (nominal 0.683 / 0.954)",
                 val_set.name, cal["sigma_scale"], cal["coverage"].get("1sigma", float("nan")),
                 cal["coverage"].get("2sigma", float("nan")))
        save_model(run / MODEL_DIR, best.cpu(), extra={**meta["extra"], "calibration": cal})
    return _summary(run, config, st, sampler, window, n_params, train_set, val_set, dist)


def _summary(run, config, st: LoopState, sampler, window, n_params, train_set, val_set, dist: Dist,
             interrupted: bool = False) -> dict:
    rows = read_metrics(run / "metrics.csv") if dist.is_main else []
    rates = [r["samples_per_s"] for r in rows if math.isfinite(r["samples_per_s"])]
    doc = {"run": str(run), "kind": config.kind, "step": st.step, "epoch": round(sampler.epochs_done, 4),
           "stopped": "stop_after" if interrupted else st.stopped, "best_step": st.best_step,
           "select": config.select,
           "best_val_score": st.best_val if math.isfinite(st.best_val) else None,
           "best_val_mean_mm": st.best_mean_mm if math.isfinite(st.best_mean_mm) else None,
           "train_time_s": st.elapsed_s, "samples_per_s": float(np.median(rates)) if rates else None,
           "window": window, "n_parameters": n_params, "train_episodes": train_set.n_episodes,
           "train_frames": train_set.n_frames, "val_episodes": val_set.n_episodes, "val_split": val_set.name,
           "world_size": dist.world_size, "device": str(dist.device), "threads": torch.get_num_threads(),
           "model_dir": str(run / MODEL_DIR)}
    if dist.is_main:
        write_text_atomic(run / "summary.json", json.dumps(doc, indent=2) + "\n")
    return doc


if __name__ == "__main__":  # `torchrun -m training.train ...` runs the recog-train command line
    from training.cli import train_main

    raise SystemExit(train_main())
