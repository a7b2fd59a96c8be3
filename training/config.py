"""Training configuration: one typed, validated dataclass, loaded from YAML, TOML or JSON.

:class:`TrainConfig` holds every knob of a training run (data, model, windows, optimiser,
schedule, stopping, evaluation, seed, device).  It is validated on construction, before any data is
read, and every problem is one line naming the field (:class:`ConfigError`).  A run writes the
resolved config to ``RUN/config.json``; ``--resume`` reads it back from there.

The model's sizes are the nested :class:`recog.ModelConfig` (``model:`` block of the file).
Lengths are SI (m); window lengths and intervals are counted in frames and optimiser steps.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import pathlib
from typing import Any

from recog import ModelConfig
from simdata.sensors import SENSOR_LEVELS

KINDS = ("lstm", "mlp", "tcn")
DEVICES = ("auto", "cpu", "cuda")
LOSSES = ("normalised", "mm")
SELECTS = ("mean_mm", "loss")
SENSOR_CHOICES = ("",) + tuple(SENSOR_LEVELS)

RUNTIME_FIELDS = ("data", "device", "num_workers", "threads", "time_limit_s")
"""Fields that may differ between a run and its ``--resume`` (they do not change the arithmetic;
``time_limit_s`` changes only when the run stops)."""


from simdata.config import ConfigError, read_config_file  # noqa: E402,F401  (one config error type)



def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs (validated on construction, see :meth:`validate`).

    Attributes
    ----------
    data : str or tuple of str
        Dataset directory (``simdata.dataset`` format), or several: their train splits are
        trained on together and their val splits validate together (same frame rate and unit
        count; each keeps its own split by world seed).  The CLI's ``--data`` overrides it.
    kind : str
        ``"lstm"`` (:class:`recog.ShapeLSTM`), ``"mlp"`` (:class:`recog.MLPBaseline`) or ``"tcn"``
        (:class:`recog.ShapeTCN`, the temporal-convolution ablation).
    model : ModelConfig
        Sizes and switches of the model (hidden size, layers, ``neighbour_valves`` input option,
        dropout, residual decoding).  In a file: a mapping under ``model:``.
    window : int
        Frames per training window (100 frames = 2 s at 50 Hz).  Episodes shorter than this are
        trained on with the window cut to the shortest episode (logged).
    stride : int
        Frames between the starts of consecutive windows of one episode.
    random_starts : bool
        Shift every window start by a random offset in ``[0, stride)`` each epoch (seeded by
        ``seed`` and the epoch; windows stay inside the episode).  Off: fixed starts ``k * stride``.
    burn_in : int
        First frames of every window left out of the loss: the LSTM starts each window from a zero
        state, unlike on the robot, where it has run since the episode start.
    batch_size : int
        Windows per optimiser step, summed over all DDP processes (must divide by their number).
    lr, min_lr : float
        Peak and final learning rate (AdamW).
    weight_decay : float
        AdamW decoupled weight decay (applied to matrices only, not to biases).
    betas : (2,) float
        AdamW betas.
    warmup_steps : int
        Linear warm-up from 0 to ``lr``; then cosine decay to ``min_lr`` at ``max_steps`` (a warm-up
        longer than ``max_steps`` simply never reaches ``lr``).
    grad_clip : float
        Maximal global gradient norm (0: no clipping).
    max_steps : int
        Optimiser steps (the schedule's horizon).
    max_epochs : int
        Stop after this many passes over the training windows (0: no limit).
    eval_interval : int
        Steps between validation passes; a checkpoint is written after each.
    patience : int
        Early stopping: stop after this many validation passes without a new best (0: never stop early).
    min_delta : float
        Relative improvement of the ``select`` metric that counts as a new best.
    select : str
        Validation metric that picks the best model and drives early stopping: ``"mean_mm"`` (mean
        node error, the headline metric) or ``"loss"`` (the training loss on val, which weighs
        the rare large errors more).
    loss : str
        ``"normalised"``: MSE of the node coordinates in units of the training-set std per
        coordinate (``model.normalised_mse``); ``"mm"``: MSE in mm^2.
    sigma_weight : float
        Weight of the Gaussian negative log-likelihood of the uncertainty head (``model.sigma``),
        added to the shape loss (``training.train.sigma_nll``).  After training, the std is
        calibrated on val by one factor (``sigma_scale``, stored in the model).
    sigma_detach : bool
        The NLL scores the std against the detached error (default: the shapes train on ``loss``
        alone, so the head costs no accuracy); false lets the NLL move the shapes too.
    reading_noise : float
        Std of extra white noise added to the training readings, m (augmentation; 0: off).
    resample_sensor : str
        Augmentation: ``""`` (off) trains on the recorded readings; a sensor level (``clean``,
        ``default``, ``harsh``) instead re-draws the training readings from the TRUE thread
        lengths with that ``simdata.sensors`` model (new noise and drift; seeded by ``seed`` and
        the epoch).  Validation always uses the recorded readings.
    resample_every : int
        Epochs between two draws of ``resample_sensor``.
    drift_start_s : float
        With ``resample_sensor``: start each training episode's sensor drift where it would be
        after a uniform 0-``drift_start_s`` s (``training.data.SensorResampler``): the short
        training episodes then see the drift of a long exploration (0: off).
    train_worlds : int
        Train on the first N training episodes only (each has its own world; 0: all): the
        data-size curve of ``docs/training.md``.  Validation is unchanged.
    seed : int
        Seeds the weights, the window order and offsets, dropout and the augmentation noise.
    num_workers : int
        Threads reading episode files while loading (0: the main thread).
    threads : int
        ``torch.set_num_threads`` for the run (0: leave torch's default).
    device : str
        ``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"``.
    time_limit_s : float
        Stop (with a checkpoint and the best model) after this much wall time (0: no limit).  A run
        stopped by it is not reproducible step for step; the shipped config does not use it.
    """

    data: str = ""
    kind: str = "lstm"
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    window: int = 100
    stride: int = 50
    random_starts: bool = True
    burn_in: int = 10
    batch_size: int = 32
    lr: float = 3e-3
    min_lr: float = 1e-4
    weight_decay: float = 1e-4
    betas: tuple = (0.9, 0.99)
    warmup_steps: int = 100
    grad_clip: float = 1.0
    max_steps: int = 2000
    max_epochs: int = 0
    eval_interval: int = 100
    patience: int = 10
    min_delta: float = 1e-3
    select: str = "mean_mm"
    loss: str = "normalised"
    sigma_weight: float = 1.0
    sigma_detach: bool = True
    reading_noise: float = 0.0
    resample_sensor: str = ""
    resample_every: int = 1
    drift_start_s: float = 0.0
    train_worlds: int = 0
    seed: int = 0
    num_workers: int = 0
    threads: int = 0
    device: str = "auto"
    time_limit_s: float = 0.0

    def __post_init__(self) -> None:
        self.validate()

    # ----------------------------------------------------------------------------------- checks
    def validate(self) -> None:
        """Check every field (called by the constructor); raises :class:`ConfigError`."""
        def bad(name, want, got):
            raise ConfigError(f"TrainConfig.{name} must be {want}, got {got!r}")

        data = self.data
        if isinstance(data, (list, tuple)):
            if not data or not all(isinstance(x, (str, pathlib.Path)) and str(x) for x in data):
                bad("data", "a path string or a non-empty list of path strings", data)
            data = str(data[0]) if len(data) == 1 else tuple(str(x) for x in data)
        elif isinstance(data, (str, pathlib.Path)):
            data = str(data)
        else:
            bad("data", "a path string or a list of path strings", data)
        object.__setattr__(self, "data", data)
        if self.kind not in KINDS:
            bad("kind", f"one of {', '.join(KINDS)}", self.kind)
        if isinstance(self.model, dict):
            try:
                object.__setattr__(self, "model", ModelConfig.from_dict(self.model))
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"TrainConfig.model: {exc}") from None
        if not isinstance(self.model, ModelConfig):
            bad("model", "a mapping of ModelConfig fields", self.model)
        ints = {"window": 2, "stride": 1, "burn_in": 0, "batch_size": 1, "warmup_steps": 0, "max_steps": 1,
                "max_epochs": 0, "eval_interval": 1, "patience": 0, "resample_every": 1, "train_worlds": 0, "seed": 0, "num_workers": 0, "threads": 0}
        for name, lo in ints.items():
            v = getattr(self, name)
            if not _is_int(v) or int(v) < lo:
                bad(name, f"an integer >= {lo}", v)
            object.__setattr__(self, name, int(v))
        if self.burn_in >= self.window:
            raise ConfigError(f"TrainConfig.burn_in ({self.burn_in}) must be smaller than window ({self.window})")
        nums = {"lr": (0.0, False), "min_lr": (0.0, True), "weight_decay": (0.0, True), "grad_clip": (0.0, True),
                "min_delta": (0.0, True), "reading_noise": (0.0, True), "time_limit_s": (0.0, True),
                "sigma_weight": (0.0, True), "drift_start_s": (0.0, True)}
        for name, (lo, inclusive) in nums.items():
            v = getattr(self, name)
            if not _is_num(v) or (float(v) < lo if inclusive else float(v) <= lo):
                bad(name, f"a finite number {'>=' if inclusive else '>'} {lo}", v)
            object.__setattr__(self, name, float(v))
        if self.min_lr > self.lr:
            raise ConfigError(f"TrainConfig.min_lr ({self.min_lr}) must not exceed lr ({self.lr})")
        b = self.betas
        if (not isinstance(b, (list, tuple)) or len(b) != 2 or not all(_is_num(x) and 0.0 <= float(x) < 1.0 for x in b)):
            bad("betas", "two numbers in [0, 1)", b)
        object.__setattr__(self, "betas", (float(b[0]), float(b[1])))
        if not isinstance(self.random_starts, bool):
            bad("random_starts", "true or false", self.random_starts)
        if not isinstance(self.sigma_detach, bool):
            bad("sigma_detach", "true or false", self.sigma_detach)
        if self.kind == "mlp" and self.model.encoder:
            bad("model.encoder", "0 for the MLP (it is the LSTM's per-frame encoder)", self.model.encoder)
        if self.kind != "mlp" and self.model.history != 1:
            bad("model.history", f"1 for the {self.kind} (a stack of past frames is the MLP's option)", self.model.history)
        if self.kind == "tcn" and self.model.encoder:
            bad("model.encoder", "0 for the TCN (it is the LSTM's per-frame encoder)", self.model.encoder)
        if (self.kind == "tcn") != (self.model.levels > 0):
            bad("model.levels", ">= 1 for the TCN" if self.kind == "tcn" else f"0 for the {self.kind} (it is the TCN's depth)",
                self.model.levels)
        if self.resample_sensor not in SENSOR_CHOICES:
            bad("resample_sensor", "'' (off) or one of clean, default, harsh", self.resample_sensor)
        if self.drift_start_s > 0 and not self.resample_sensor:
            bad("drift_start_s", "0 unless resample_sensor is set (it shapes the re-sampled drift)", self.drift_start_s)
        if self.select not in SELECTS:
            bad("select", f"one of {', '.join(SELECTS)}", self.select)
        if self.loss not in LOSSES:
            bad("loss", f"one of {', '.join(LOSSES)}", self.loss)
        if self.device not in DEVICES:
            bad("device", f"one of {', '.join(DEVICES)}", self.device)
        if self.reading_noise > 0.01:
            bad("reading_noise", "at most 0.01 m (it is a length in metres, not mm)", self.reading_noise)

    @property
    def data_paths(self) -> tuple[str, ...]:
        """The dataset directories, one or several (empty if ``data`` is unset)."""
        if isinstance(self.data, tuple):
            return self.data
        return (self.data,) if self.data else ()

    # ------------------------------------------------------------------------------- round trip
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (``model`` nested, ``betas`` a list, several datasets a list)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["model"] = self.model.to_dict()
        d["betas"] = list(self.betas)
        if isinstance(d["data"], tuple):
            d["data"] = list(d["data"])
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "config") -> TrainConfig:
        """Build from a mapping; unknown keys (top level or under ``model``) raise ConfigError."""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: must be a mapping of option names to values, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        doc = dict(d)
        if "model" in doc:
            m = doc["model"]
            if isinstance(m, ModelConfig):
                pass
            elif not isinstance(m, dict):
                raise ConfigError(f"{where}: TrainConfig.model must be a mapping, got {type(m).__name__}")
            else:
                mknown = {f.name for f in dataclasses.fields(ModelConfig)}
                munknown = sorted(set(m) - mknown)
                if munknown:
                    raise ConfigError(f"{where}: unknown model option(s) {', '.join(munknown)}; "
                                      f"known: {', '.join(sorted(mknown))}")
        try:
            return cls(**doc)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {' '.join(str(exc).split())}") from None

    @classmethod
    def from_file(cls, path, **overrides) -> TrainConfig:
        """Load YAML (``.yaml``/``.yml``), TOML (``.toml``) or JSON (anything else).

        Parameters
        ----------
        path : str or path
        **overrides
            Field values that win over the file (None values are ignored); ``model`` may be a
            partial mapping merged into the file's.

        Raises
        ------
        ConfigError
            Missing file, parse error, unknown option or invalid value (one line).
        """
        doc = read_config_file(path)
        return cls.from_dict(merge(doc, overrides), where=str(path))

    def replace(self, **changes) -> TrainConfig:
        """A copy with some fields changed (validated; ``model`` may be a partial mapping)."""
        return TrainConfig.from_dict(merge(self.to_dict(), changes), where="config")

    def save(self, path) -> None:
        """Write the resolved config as JSON (atomically)."""
        from simdata.io import write_text_atomic

        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def differences(self, other: TrainConfig, ignore=RUNTIME_FIELDS) -> list[str]:
        """Names of the fields (``model.x`` for model fields) that differ, except ``ignore``."""
        a, b = self.to_dict(), other.to_dict()
        out = [k for k in a if k not in ignore and k != "model" and a[k] != b[k]]
        out += [f"model.{k}" for k in a["model"] if a["model"][k] != b["model"][k]]
        return out


def merge(doc: dict, overrides: dict) -> dict:
    """``doc`` updated with the non-None ``overrides``; a ``model`` mapping is merged key by key."""
    out = dict(doc)
    for k, v in overrides.items():
        if v is None:
            continue
        if k == "model" and isinstance(v, dict) and isinstance(out.get("model"), (dict, ModelConfig)):
            base = out["model"].to_dict() if isinstance(out["model"], ModelConfig) else dict(out["model"])
            base.update({mk: mv for mk, mv in v.items() if mv is not None})
            out["model"] = base
        else:
            out[k] = v
    return out


__all__ = ["ConfigError", "TrainConfig", "KINDS", "DEVICES", "LOSSES", "RUNTIME_FIELDS", "merge"]
