"""Shape-recognition models: configuration, normaliser, the shared-weight LSTM, streaming, checkpoints.

One unit's shape is its 12 node positions in its own unit frame (:func:`simdata.frames.to_unit_frame`),
``(12, 3)`` m: the rest shape plus the deformation.  Per time step a unit gives its 24 thread
readings (m; a slack thread reads its natural length, 0.05 m) and its 2 valve commands (Pattern 1
grip, Pattern 2 extend, in [0, 1]).  The models here map the time series of one unit's inputs to its
shape with ONE set of weights shared by all units (the units are folded into the batch dimension),
optionally seeing the valves of the neighbouring units k-1 and k+1.

* :class:`ModelConfig` -- sizes and switches, validated.
* :class:`Normalizer` -- per-feature mean/std of inputs and targets, stored with the model.
* :class:`ShapeModel` -- the common base (normalisation in, de-normalisation out, checkpoints).
* :class:`ShapeLSTM` -- the recurrent model.
* :class:`ShapeRecognizer` -- the inference wrapper a running robot uses (``step`` / ``predict``).
* :func:`save_model`, :func:`load_model`, :class:`ModelError` -- the safe checkpoint format
  (``model.safetensors`` + ``model.json``; nothing pickled, see ``docs/recognition.md``).

All tensors cross the public interfaces in SI metres; normalisation is internal.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import numbers
import pathlib
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from simdata import frames, t6
from simdata.io import one_line, write_bytes_atomic
from simdata.params import GEOMETRY
from simdata.sensors import UNPLAY_THRESHOLD, PlayInverse

log = logging.getLogger(__name__)

N_READINGS = t6.N_THREADS
"""Thread readings per unit (24)."""
N_VALVES = 2
"""Valve commands per unit: Pattern 1 (grip), Pattern 2 (extend)."""
N_NODES = t6.N_NODES
N_OUTPUTS = 3 * N_NODES
"""Head outputs per unit: 12 nodes x 3 coordinates."""

FORMAT_NAME = "tensegrity-shape-lstm"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
META_FILE = "model.json"

_NORM_KEYS = ("reading_mean", "reading_std", "valve_mean", "valve_std", "shape_mean", "shape_std")
_NORM_SHAPES = {
    "reading_mean": (N_READINGS,), "reading_std": (N_READINGS,),
    "valve_mean": (N_VALVES,), "valve_std": (N_VALVES,),
    "shape_mean": (N_NODES, 3), "shape_std": (N_NODES, 3),
}


class ModelError(ValueError):
    """A checkpoint cannot be read: missing or corrupt file, wrong format or version, or weights that
    do not match the configuration.  The message is one line naming the file and the problem."""


# --------------------------------------------------------------------------------------------- config
@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of a shape model (shared by :class:`ShapeLSTM` and the MLP baseline).

    Attributes
    ----------
    hidden_size : int
        LSTM hidden state size (MLP: hidden layer width), >= 1.  Default 64.
    num_layers : int
        Stacked LSTM layers (MLP: hidden layers), 1 or 2.
    neighbour_valves : bool
        Append the valve commands of units k-1 and k+1 to unit k's inputs (4 more features).  A
        missing neighbour (the end units) is padded with raw zeros, i.e. "valves closed".
    dropout : float
        Dropout probability in [0, 1): between LSTM layers (2 layers only) and before the head.
    residual : bool
        Predict the offset from the rest shape (head output 0 gives the rest shape); otherwise
        predict around the training-set mean shape.
    strut_length : float
        L, m: fixes the rest shape used by ``residual`` (default from ``simdata.params.GEOMETRY``).
    sigma : bool
        Add the uncertainty head: a per-node standard deviation (isotropic, per coordinate, m) from
        a second linear head on the same hidden features (``ShapeModel.forward_sigma``), trained
        with a Gaussian negative log-likelihood.  Off by default (older checkpoints have none).
    history : int
        MLP only: frames stacked as its input (the current one and ``history - 1`` before it), a
        window-MLP, i.e. a temporal convolution of kernel ``history``; 1 (default) is the
        memoryless MLP.  Must be 1 for the LSTM.
    encoder : int
        LSTM only: width of a per-frame encoder (two GELU layers, applied to every frame before
        the LSTM: the MLP's per-frame capacity with memory on top); 0 (default): none.
    levels : int
        TCN only (:class:`recog.tcn.ShapeTCN`): residual blocks of causal convolutions of kernel 3
        and dilation 1, 2, 4, ...: a receptive field of ``1 + 2 (2**levels - 1)`` frames.  0
        (default) for the other kinds.
    unplay : float
        Invert the thread sensor's hysteresis before the network (``simdata.sensors.PlayInverse``):
        the band width, as a fraction, of the sensor the model is trained for (the dataset's
        ``sensor.hysteresis``); 0 (default): the readings go in as they are.  The direction state
        is history, carried by :class:`ShapeRecognizer` from the start of a sequence and applied to
        whole episodes in training, so every kind (the MLP too) gets it.
    unplay_threshold : float
        Reversal threshold of that inverse, m (``simdata.sensors.UNPLAY_THRESHOLD``).
    """

    hidden_size: int = 64
    num_layers: int = 1
    neighbour_valves: bool = False
    dropout: float = 0.0
    residual: bool = True
    strut_length: float = GEOMETRY.strut_length
    sigma: bool = False
    history: int = 1
    encoder: int = 0
    levels: int = 0
    unplay: float = 0.0
    unplay_threshold: float = UNPLAY_THRESHOLD

    def __post_init__(self) -> None:
        h = self.hidden_size
        if isinstance(h, bool) or not isinstance(h, numbers.Integral) or int(h) < 1:
            raise ValueError(f"ModelConfig.hidden_size must be an integer >= 1, got {h!r}")
        object.__setattr__(self, "hidden_size", int(h))
        n = self.num_layers
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or int(n) not in (1, 2):
            raise ValueError(f"ModelConfig.num_layers must be 1 or 2, got {n!r}")
        object.__setattr__(self, "num_layers", int(n))
        k = self.history
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or not 1 <= int(k) <= 200:
            raise ValueError(f"ModelConfig.history must be an integer in [1, 200], got {k!r}")
        object.__setattr__(self, "history", int(k))
        w = self.encoder
        if isinstance(w, bool) or not isinstance(w, numbers.Integral) or not 0 <= int(w) <= 4096:
            raise ValueError(f"ModelConfig.encoder must be an integer in [0, 4096], got {w!r}")
        object.__setattr__(self, "encoder", int(w))
        lv = self.levels
        if isinstance(lv, bool) or not isinstance(lv, numbers.Integral) or not 0 <= int(lv) <= 10:
            raise ValueError(f"ModelConfig.levels must be an integer in [0, 10], got {lv!r}")
        object.__setattr__(self, "levels", int(lv))
        for name in ("neighbour_valves", "residual", "sigma"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("dropout", "strut_length", "unplay", "unplay_threshold"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)):
                raise ValueError(f"ModelConfig.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ModelConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if self.strut_length <= 0.0:
            raise ValueError(f"ModelConfig.strut_length must be > 0 m, got {self.strut_length!r}")
        if not 0.0 <= self.unplay < 1.0:
            raise ValueError(f"ModelConfig.unplay must be a hysteresis fraction in [0, 1), got {self.unplay!r}")
        if self.unplay_threshold <= 0.0:
            raise ValueError(f"ModelConfig.unplay_threshold must be > 0 m, got {self.unplay_threshold!r}")

    @property
    def n_inputs(self) -> int:
        """Input features per unit: 24 readings + 2 valves (+ 4 neighbour valves)."""
        return N_READINGS + N_VALVES * (3 if self.neighbour_valves else 1)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict of the fields (``sigma`` and ``history`` only where not default,
        so that checkpoints without them read as before)."""
        d = dataclasses.asdict(self)
        for k, default in (("sigma", False), ("history", 1), ("encoder", 0), ("levels", 0), ("unplay", 0.0)):
            if d[k] == default:
                del d[k]
        if "unplay" not in d:
            del d["unplay_threshold"]
        return d

    def play_inverse(self) -> PlayInverse | None:
        """The sensor front end this config asks for (a fresh state), or None."""
        return PlayInverse(self.unplay, self.unplay_threshold) if self.unplay else None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError (missing ones take defaults)."""
        if not isinstance(d, dict):
            raise ValueError(f"config must be a JSON object, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}")
        return cls(**d)


# ----------------------------------------------------------------------------------------- normaliser
def _arr(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ValueError(f"Normalizer.{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"Normalizer.{name} must be finite")
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-feature mean and standard deviation of the inputs and the targets (SI units).

    Attributes
    ----------
    reading_mean, reading_std : (24,) float
        Thread readings, m.
    valve_mean, valve_std : (2,) float
        Valve commands (also used for the neighbour valves).
    shape_mean, shape_std : (12, 3) float
        Unit shape (nodes in the unit frame), m.  ``shape_std`` scales the head output.
    """

    reading_mean: np.ndarray
    reading_std: np.ndarray
    valve_mean: np.ndarray
    valve_std: np.ndarray
    shape_mean: np.ndarray
    shape_std: np.ndarray

    def __post_init__(self) -> None:
        for name in _NORM_KEYS:
            a = _arr(getattr(self, name), _NORM_SHAPES[name], name)
            if name.endswith("_std") and np.any(a <= 0.0):
                raise ValueError(f"Normalizer.{name} must be > 0")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def fit(cls, readings, valves, shapes, *, min_reading_std: float = 1e-3, min_valve_std: float = 0.05,
            min_shape_std: float = 1e-4) -> Normalizer:
        """Statistics over every sample (all leading axes pooled: episodes, time, units).

        Parameters
        ----------
        readings : (..., 24) float
            Thread readings, m.
        valves : (..., 2) float
            Valve commands in [0, 1].
        shapes : (..., 12, 3) float
            Unit shapes, m.
        min_reading_std, min_valve_std, min_shape_std : float
            Floors on the standard deviations (a feature that never varies in the data, e.g. a
            thread that is always slack, would otherwise be divided by ~0).

        Returns
        -------
        Normalizer
        """
        r = np.asarray(readings, dtype=float).reshape(-1, N_READINGS)
        v = np.asarray(valves, dtype=float).reshape(-1, N_VALVES)
        s = np.asarray(shapes, dtype=float).reshape(-1, N_NODES, 3)
        if min(len(r), len(v), len(s)) == 0:
            raise ValueError("Normalizer.fit needs at least one sample")
        return cls(
            reading_mean=r.mean(0), reading_std=np.maximum(r.std(0), min_reading_std),
            valve_mean=v.mean(0), valve_std=np.maximum(v.std(0), min_valve_std),
            shape_mean=s.mean(0), shape_std=np.maximum(s.std(0), min_shape_std),
        )

    @classmethod
    def default(cls, strut_length: float = GEOMETRY.strut_length) -> Normalizer:
        """Data-free defaults: readings around the rest thread length (std 10 mm), valves 0.5 +- 0.5,
        shapes around the rest shape (std 5 mm)."""
        rest = frames.rest_shape(strut_length)
        return cls(
            reading_mean=np.full(N_READINGS, dataclasses.replace(GEOMETRY, strut_length=strut_length).rest_thread_length),
            reading_std=np.full(N_READINGS, 0.01),
            valve_mean=np.full(N_VALVES, 0.5), valve_std=np.full(N_VALVES, 0.5),
            shape_mean=rest, shape_std=np.full((N_NODES, 3), 0.005),
        )

    def allclose(self, other: Normalizer, rtol: float = 1e-6, atol: float = 0.0) -> bool:
        """True if every statistic matches ``other`` within tolerance."""
        return all(np.allclose(getattr(self, k), getattr(other, k), rtol=rtol, atol=atol) for k in _NORM_KEYS)


# ------------------------------------------------------------------------------------------ the models
_KINDS: dict[str, type[ShapeModel]] = {}


@contextlib.contextmanager
def _seeded(seed: int | None):
    """Run the block with torch's CPU RNG seeded by ``seed``, restoring the global state after."""
    if seed is None:
        yield
        return
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        yield


def _as_tensor(x, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)


class ShapeModel(nn.Module):
    """Base of the shape models: normalisation buffers, feature assembly, decoding, checkpoint kind.

    Subclasses set ``kind`` (the ``kind`` field of ``model.json``) and implement
    ``forward(readings (B, T, U, 24), valves (B, T, U, 2), state=None) -> (shapes (B, T, U, 12, 3), state)``.
    The normaliser lives in buffers ``norm_*`` (saved with the weights); the rest shape in a
    non-persistent buffer (it follows from ``config.strut_length``).
    """

    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.kind:
            _KINDS[cls.kind] = cls

    def __init__(self, config: ModelConfig | None = None, normalizer: Normalizer | None = None):
        super().__init__()
        self.config = config if config is not None else ModelConfig()
        if not isinstance(self.config, ModelConfig):
            raise TypeError(f"config must be a ModelConfig, got {type(self.config).__name__}")
        norm = normalizer if normalizer is not None else Normalizer.default(self.config.strut_length)
        for k in _NORM_KEYS:
            self.register_buffer(f"norm_{k}", torch.tensor(getattr(norm, k), dtype=torch.float32))
        rest = torch.tensor(frames.rest_shape(self.config.strut_length), dtype=torch.float32)
        self.register_buffer("rest_shape", rest, persistent=False)
        if self.config.sigma:  # calibration factor on the predicted std (fitted on val after training)
            self.register_buffer("sigma_scale", torch.ones((), dtype=torch.float32))

    # normaliser -------------------------------------------------------------------------------
    @property
    def normalizer(self) -> Normalizer:
        """The stored :class:`Normalizer` (a copy, float64)."""
        return Normalizer(**{k: getattr(self, f"norm_{k}").detach().cpu().double().numpy() for k in _NORM_KEYS})

    def set_normalizer(self, normalizer: Normalizer) -> None:
        """Replace the stored normaliser (e.g. after :meth:`Normalizer.fit` on the training set)."""
        with torch.no_grad():
            for k in _NORM_KEYS:
                buf = getattr(self, f"norm_{k}")
                buf.copy_(torch.tensor(np.array(getattr(normalizer, k)), dtype=buf.dtype))

    # input / output ---------------------------------------------------------------------------
    def _check_inputs(self, readings, valves) -> tuple[torch.Tensor, torch.Tensor]:
        ref = self.norm_reading_mean
        r, v = _as_tensor(readings, ref), _as_tensor(valves, ref)
        if r.ndim != 4 or r.shape[-1] != N_READINGS:
            raise ValueError(f"readings must have shape (B, T, U, {N_READINGS}), got {tuple(r.shape)}")
        if v.shape != r.shape[:-1] + (N_VALVES,):
            raise ValueError(f"valves must have shape {tuple(r.shape[:-1]) + (N_VALVES,)}, got {tuple(v.shape)}")
        return r, v

    def features(self, readings, valves) -> torch.Tensor:
        """Normalised per-unit input features.

        Parameters
        ----------
        readings : (B, T, U, 24) tensor or array, m
        valves : (B, T, U, 2) tensor or array

        Returns
        -------
        (B, T, U, F) tensor
            ``F = config.n_inputs``: readings, own valves, then (optionally) valves of unit k-1 and
            of unit k+1 (raw zeros where there is no neighbour), all normalised.
        """
        r, v = self._check_inputs(readings, valves)
        parts = [(r - self.norm_reading_mean) / self.norm_reading_std]
        vm, vs = self.norm_valve_mean, self.norm_valve_std
        parts.append((v - vm) / vs)
        if self.config.neighbour_valves:
            zero = torch.zeros_like(v[:, :, :1])
            prev = torch.cat([zero, v[:, :, :-1]], dim=2)
            nxt = torch.cat([v[:, :, 1:], zero], dim=2)
            parts += [(prev - vm) / vs, (nxt - vm) / vs]
        return torch.cat(parts, dim=-1)

    def shape_base(self) -> torch.Tensor:
        """(12, 3) tensor: the shape a zero head output decodes to (rest shape if residual, else mean)."""
        return self.rest_shape if self.config.residual else self.norm_shape_mean

    def decode(self, out: torch.Tensor) -> torch.Tensor:
        """Head output ``(..., 36)`` (normalised) -> shapes ``(..., 12, 3)`` m."""
        return out.unflatten(-1, (N_NODES, 3)) * self.norm_shape_std + self.shape_base()

    def normalised_mse(self, pred: torch.Tensor, target) -> torch.Tensor:
        """Mean squared error in normalised target units (each coordinate divided by ``shape_std``).

        Parameters
        ----------
        pred : (..., 12, 3) tensor, m
        target : (..., 12, 3) tensor or array, m

        Returns
        -------
        () tensor
        """
        target = _as_tensor(target, pred)
        return (((pred - target) / self.norm_shape_std) ** 2).mean()

    def _make_sigma_head(self, width: int) -> None:
        """Create ``sigma_head`` (width -> 12 log-std) when ``config.sigma``; call inside ``_seeded``."""
        if self.config.sigma:
            self.sigma_head = nn.Linear(width, N_NODES)
            with torch.no_grad():
                self.sigma_head.weight.mul_(0.1)
                self.sigma_head.bias.zero_()

    def node_scale(self) -> torch.Tensor:
        """(12,) tensor, m: the std a zero sigma-head output means (mean ``shape_std`` per node)."""
        return self.norm_shape_std.mean(dim=-1)

    def decode_sigma(self, raw: torch.Tensor) -> torch.Tensor:
        """Sigma-head output ``(..., 12)`` -> per-node std ``(..., 12)`` m (``exp`` of the clamped
        log-std times :meth:`node_scale` and the calibration factor ``sigma_scale``)."""
        return torch.exp(raw.clamp(-7.0, 5.0)) * self.node_scale() * self.sigma_scale

    def set_sigma_scale(self, value: float) -> None:
        """Set the calibration factor on the predicted std (``config.sigma`` models only)."""
        if not self.config.sigma:
            raise ValueError("this model has no uncertainty head (config.sigma is false)")
        if not (math.isfinite(float(value)) and float(value) > 0):
            raise ValueError(f"sigma_scale must be a finite number > 0, got {value!r}")
        with torch.no_grad():
            self.sigma_scale.fill_(float(value))

    def trunk(self, readings, valves, state=None):
        """Hidden features of every unit and step: ``(B, T, U, H)`` tensor and the carried state."""
        raise NotImplementedError  # pragma: no cover - abstract

    def forward(self, readings, valves, state=None, *, with_sigma: bool = False):
        """Shapes of every unit at every step (and, on request, their per-node std).

        Parameters
        ----------
        readings : (B, T, U, 24) tensor, m
        valves : (B, T, U, 2) tensor
        state : optional
            Carried from a previous call (model-specific; None starts afresh).
        with_sigma : bool
            Also return the per-node std (``config.sigma`` models only; keyword only, so the
            two-value ``(shapes, state)`` call used by ``mapping`` is unchanged).

        Returns
        -------
        shapes : (B, T, U, 12, 3) tensor, m
            Nodes in each unit's frame.
        sigma : (B, T, U, 12) tensor, m
            Only with ``with_sigma``: per-node std of each coordinate (isotropic Gaussian): the
            true node lies within ``sigma`` of the prediction in each coordinate with
            probability ~68 %, within ``2 sigma`` ~95 %.
        state
            To pass to the next call (None for the memoryless MLP).
        """
        if with_sigma and not self.config.sigma:
            raise ValueError("this model has no uncertainty head (config.sigma is false)")
        y, state = self.trunk(readings, valves, state)
        y = self.drop(y)
        shapes = self.decode(self.head(y))
        if with_sigma:
            return shapes, self.decode_sigma(self.sigma_head(y)), state
        return shapes, state

    def forward_sigma(self, readings, valves, state=None):
        """``forward(readings, valves, state, with_sigma=True)``: ``(shapes, sigma, state)``."""
        return self.forward(readings, valves, state, with_sigma=True)

class ShapeLSTM(ShapeModel):
    """One LSTM for every unit (shared weights), a linear head to the unit's 12 nodes.

    Parameters
    ----------
    config : ModelConfig, optional
    normalizer : Normalizer, optional
        Defaults to :meth:`Normalizer.default`; fit it on the training set and pass it here (or
        :meth:`ShapeModel.set_normalizer`).
    seed : int, optional
        Seed of the weight initialisation (drawn from a private generator state; the global torch
        RNG is left as it was); 0 by default, so two models built alike are alike.  None draws from
        torch's global RNG (explicitly asked for).
    """

    kind = "lstm"

    def __init__(self, config: ModelConfig | None = None, normalizer: Normalizer | None = None,
                 seed: int | None = 0):
        super().__init__(config, normalizer)
        c = self.config
        with _seeded(seed):
            if c.encoder:
                self.encoder = nn.Sequential(nn.Linear(c.n_inputs, c.encoder), nn.GELU(),
                                             nn.Linear(c.encoder, c.encoder), nn.GELU())
            self.lstm = nn.LSTM(c.encoder or c.n_inputs, c.hidden_size, num_layers=c.num_layers, batch_first=True,
                                dropout=c.dropout if c.num_layers > 1 else 0.0)
            self.drop = nn.Dropout(c.dropout)
            self.head = nn.Linear(c.hidden_size, N_OUTPUTS)
            self._make_sigma_head(c.hidden_size)
        if c.history != 1:
            raise ValueError("ModelConfig.history is for the MLP; the LSTM takes one frame at a time")
        if c.levels:
            raise ValueError("ModelConfig.levels is for the TCN; the LSTM has none")

    def zero_state(self, batch: int, n_units: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial ``(h, c)``, each ``(num_layers, batch * n_units, hidden_size)`` zeros."""
        z = self.norm_reading_mean.new_zeros(self.config.num_layers, batch * n_units, self.config.hidden_size)
        return z, z.clone()

    def trunk(self, readings, valves, state=None):
        """LSTM features of every unit at every step.

        Parameters
        ----------
        readings : (B, T, U, 24) tensor, m
        valves : (B, T, U, 2) tensor
        state : tuple of two (num_layers, B * U, hidden_size) tensors, optional
            ``(h, c)`` carried from a previous call (row ``b * U + u`` is unit u of sequence b);
            None starts from zeros.

        Returns
        -------
        y : (B, T, U, hidden_size) tensor
        state : tuple of two (num_layers, B * U, hidden_size) tensors
        """
        x = self.features(readings, valves)
        if self.config.encoder:
            x = self.encoder(x)
        B, T, U, F = x.shape
        x = x.permute(0, 2, 1, 3).reshape(B * U, T, F)
        y, state = self.lstm(x, state)
        return y.reshape(B, U, T, -1).permute(0, 2, 1, 3), state


# ----------------------------------------------------------------------------------- inference wrapper
class _LSTMKernel:
    """The single-step LSTM of a snapshot of a :class:`ShapeLSTM`, with preallocated buffers.

    Normalisation is folded in: the input scale into the first layer's weights, the output scale and
    the base shape into the head.  Gate rows are reordered (i, f, o, g) so one in-place sigmoid
    covers three gates.
    """

    def __init__(self, model: ShapeLSTM, n_units: int):
        c = model.config
        H, U = c.hidden_size, n_units
        self.n_layers = c.num_layers
        with torch.no_grad():  # normal tensors (not inference tensors): reset() updates them in place
            dt = torch.float32
            norm = model.normalizer
            mean = [norm.reading_mean, norm.valve_mean] + ([norm.valve_mean] * 2 if c.neighbour_valves else [])
            std = [norm.reading_std, norm.valve_std] + ([norm.valve_std] * 2 if c.neighbour_valves else [])
            self.in_mean = np.concatenate(mean).astype(np.float32)
            in_std = torch.tensor(np.concatenate(std), dtype=dt)
            order = torch.cat([torch.arange(0, 2 * H), torch.arange(3 * H, 4 * H), torch.arange(2 * H, 3 * H)])
            self.enc = None
            if c.encoder:  # input scale folded into the encoder's first layer
                l1, l2 = model.encoder[0], model.encoder[2]
                self.enc = ((l1.weight.detach().to(dt) / in_std).t().contiguous(), l1.bias.detach().to(dt).clone(),
                            l2.weight.detach().to(dt).t().contiguous(), l2.bias.detach().to(dt).clone())
                self.enc_buf = (torch.empty(n_units, c.encoder, dtype=dt), torch.empty(n_units, c.encoder, dtype=dt))
            self.w_ih, self.w_hh, self.bias = [], [], []
            for layer in range(c.num_layers):
                w_ih = getattr(model.lstm, f"weight_ih_l{layer}").detach().to(dt)[order]
                if layer == 0 and not c.encoder:
                    w_ih = w_ih / in_std
                self.w_ih.append(w_ih.t().contiguous())
                self.w_hh.append(getattr(model.lstm, f"weight_hh_l{layer}").detach().to(dt)[order].t().contiguous())
                b = getattr(model.lstm, f"bias_ih_l{layer}").detach() + getattr(model.lstm, f"bias_hh_l{layer}").detach()
                self.bias.append(b.to(dt)[order].contiguous())
            std_out = model.norm_shape_std.detach().to(dt).reshape(-1)
            self.w_head = (model.head.weight.detach().to(dt) * std_out[:, None]).t().contiguous()
            self.b_head = (model.head.bias.detach().to(dt) * std_out + model.shape_base().detach().to(dt).reshape(-1))
            self.has_sigma = c.sigma
            if c.sigma:
                self.w_sig = model.sigma_head.weight.detach().to(dt).t().contiguous()
                self.b_sig = model.sigma_head.bias.detach().to(dt).clone()
                self.sig_mult = (model.node_scale() * model.sigma_scale).detach().to(dt).clone()
                self.sig = torch.empty(U, N_NODES, dtype=dt)
            self.h = torch.zeros(c.num_layers, U, H, dtype=dt)
            self.c = torch.zeros(c.num_layers, U, H, dtype=dt)
            self.gates = torch.empty(U, 4 * H, dtype=dt)
            self.tmp = torch.empty(U, H, dtype=dt)
            self.out = torch.empty(U, N_OUTPUTS, dtype=dt)
        self.H = H
        # Centred input features, numpy-side; the torch tensor shares its memory.
        self.x_np = np.zeros((U, c.n_inputs), dtype=np.float32)
        self.x = torch.from_numpy(self.x_np)
        self.out_np = self.out.numpy()
        self.neighbours = c.neighbour_valves
        self.reset()

    def reset(self) -> None:
        self.h.zero_()
        self.c.zero_()
        if self.neighbours:  # padded neighbours: raw 0, centred -mean; rewritten slots are overwritten
            vm = self.in_mean[N_READINGS:N_READINGS + N_VALVES]
            self.x_np[0, N_READINGS + 2:N_READINGS + 4] = -vm
            self.x_np[-1, N_READINGS + 4:N_READINGS + 6] = -vm

    def step(self, readings: np.ndarray, valves: np.ndarray) -> np.ndarray:
        x, m, R, V = self.x_np, self.in_mean, N_READINGS, N_VALVES
        np.subtract(readings, m[:R], out=x[:, :R], casting="unsafe")
        np.subtract(valves, m[R:R + V], out=x[:, R:R + V], casting="unsafe")
        if self.neighbours:
            np.subtract(valves[:-1], m[R:R + V], out=x[1:, R + V:R + 2 * V], casting="unsafe")
            np.subtract(valves[1:], m[R:R + V], out=x[:-1, R + 2 * V:R + 3 * V], casting="unsafe")
        H, g, tmp = self.H, self.gates, self.tmp
        with torch.inference_mode():
            inp = self.x
            if self.enc is not None:
                w1, b1, w2, b2 = self.enc
                e1, e2 = self.enc_buf
                torch.addmm(b1, inp, w1, out=e1)
                inp = torch.nn.functional.gelu(e1)
                torch.addmm(b2, inp, w2, out=e2)
                inp = torch.nn.functional.gelu(e2)
            for layer in range(self.n_layers):
                h, c = self.h[layer], self.c[layer]
                torch.addmm(self.bias[layer], inp, self.w_ih[layer], out=g)
                g.addmm_(h, self.w_hh[layer])
                g[:, :3 * H].sigmoid_()
                gg = g[:, 3 * H:].tanh_()
                c.mul_(g[:, H:2 * H]).addcmul_(g[:, :H], gg)
                torch.tanh(c, out=tmp)
                torch.mul(g[:, 2 * H:3 * H], tmp, out=h)
                inp = h
            torch.addmm(self.b_head, inp, self.w_head, out=self.out)
            if self.has_sigma:
                torch.addmm(self.b_sig, inp, self.w_sig, out=self.sig)
                self.sig.clamp_(-7.0, 5.0).exp_().mul_(self.sig_mult)
        return self.out_np.reshape(-1, N_NODES, 3).astype(np.float64)

    def sigma(self) -> np.ndarray:
        """(U, 12) float: the per-node std of the last step, m."""
        return self.sig.numpy().astype(np.float64)


def _check_step_inputs(readings, valves, n_units: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(readings)
    v = np.asarray(valves)
    if r.shape != (n_units, N_READINGS):
        raise ValueError(f"readings must have shape ({n_units}, {N_READINGS}), got {r.shape}")
    if v.shape != (n_units, N_VALVES):
        raise ValueError(f"valves must have shape ({n_units}, {N_VALVES}), got {v.shape}")
    _check_finite(r, v)
    return r, v


def _check_finite(r: np.ndarray, v: np.ndarray) -> None:
    # one NaN would poison the recurrent state for every later step: refuse it at the door
    if not (np.isfinite(r).all() and np.isfinite(v).all()):
        what = "readings" if not np.isfinite(r).all() else "valves"
        raise ValueError(f"{what} contain NaN or infinite values (a dropped sample must be filled, not passed on)")


def _check_sequence_inputs(readings, valves, n_units: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(readings, dtype=np.float32)
    v = np.asarray(valves, dtype=np.float32)
    if r.ndim != 3 or r.shape[1:] != (n_units, N_READINGS):
        raise ValueError(f"readings must have shape (T, {n_units}, {N_READINGS}), got {r.shape}")
    if v.shape != r.shape[:2] + (N_VALVES,):
        raise ValueError(f"valves must have shape {r.shape[:2] + (N_VALVES,)}, got {v.shape}")
    _check_finite(r, v)
    return r, v


class ShapeRecognizer:
    """Inference wrapper for a running robot: streaming :meth:`step` and batched :meth:`predict`.

    Works with any :class:`ShapeModel` (the LSTM and the MLP baseline).  The model is put in eval
    mode.  The recognizer works from a snapshot of the weights taken at construction and at every
    :meth:`reset`: after changing the weights, call :meth:`reset` (or build a new recognizer).

    Parameters
    ----------
    model : ShapeModel
    n_units : int
        Units of the robot (5).
    """

    def __init__(self, model: ShapeModel, n_units: int = 5):
        if not isinstance(model, ShapeModel):
            raise TypeError(f"model must be a ShapeModel, got {type(model).__name__}")
        if isinstance(n_units, bool) or not isinstance(n_units, numbers.Integral) or n_units < 1:
            raise ValueError(f"n_units must be an integer >= 1, got {n_units!r}")
        self.model = model
        self.n_units = int(n_units)
        self._unplay = model.config.play_inverse()  # the sensor front end's direction state
        self._kernel: _LSTMKernel | None = None
        self._state = None
        self._sigma: np.ndarray | None = None
        self.reset()

    @property
    def has_sigma(self) -> bool:
        """Whether the model predicts a per-node standard deviation (``config.sigma``)."""
        return bool(self.model.config.sigma)

    @property
    def last_sigma(self) -> np.ndarray | None:
        """(n_units, 12) float, m: per-node std of the last :meth:`step` (None without an
        uncertainty head or before the first step).  Odometry weights: ``1 / last_sigma**2``."""
        if self._kernel is not None and self.has_sigma and self._sigma is not None:
            return self._kernel.sigma()
        return self._sigma

    def reset(self) -> None:
        """Forget the carried state (start of an episode) and re-snapshot the model's weights."""
        self.model.eval()
        if isinstance(self.model, ShapeLSTM) and self.model.rest_shape.device.type == "cpu":
            self._kernel = _LSTMKernel(self.model, self.n_units)
        else:
            self._kernel = None
        self._state = None
        self._sigma = None
        if self._unplay is not None:
            self._unplay.reset()

    def step(self, readings: np.ndarray, valves: np.ndarray) -> np.ndarray:
        """One time step of every unit, carrying the recurrent state.

        Parameters
        ----------
        readings : (n_units, 24) float
            Thread readings, m.
        valves : (n_units, 2) float
            Valve commands in [0, 1].

        Returns
        -------
        (n_units, 12, 3) float
            Unit shapes, m (a new array).
        """
        r, v = _check_step_inputs(readings, valves, self.n_units)
        if self._unplay is not None:
            r = self._unplay.step(r).astype(np.float32)
        if self._kernel is not None:
            out = self._kernel.step(r, v)
            if self.has_sigma:
                self._sigma = True  # marks "a step was taken"; the values live in the kernel
            return out
        with torch.inference_mode():
            if self.has_sigma:
                shapes, sigma, self._state = self.model.forward_sigma(r[None, None], v[None, None], self._state)
                self._sigma = sigma[0, 0].cpu().numpy().astype(np.float64)
            else:
                shapes, self._state = self.model(r[None, None], v[None, None], self._state)
        return shapes[0, 0].cpu().numpy().astype(np.float64)

    def predict(self, readings: np.ndarray, valves: np.ndarray, return_sigma: bool = False):
        """A whole sequence at once from a fresh state (the streaming state is not touched).

        Parameters
        ----------
        readings : (T, n_units, 24) float, m
        valves : (T, n_units, 2) float
        return_sigma : bool
            Also return the per-node std (models with an uncertainty head only).

        Returns
        -------
        shapes : (T, n_units, 12, 3) float
            Equal (to float32 rounding) to ``reset()`` then ``step`` over the T steps.
        sigma : (T, n_units, 12) float, m
            Only with ``return_sigma``.
        """
        r, v = _check_sequence_inputs(readings, valves, self.n_units)
        if self.model.config.unplay:
            r = self.model.config.play_inverse().apply(r).astype(np.float32)
        if return_sigma and not self.has_sigma:
            raise ValueError("this model has no uncertainty head (config.sigma is false)")
        if len(r) == 0:
            empty = np.empty((0, self.n_units, N_NODES, 3))
            return (empty, np.empty((0, self.n_units, N_NODES))) if return_sigma else empty
        self.model.eval()
        with torch.inference_mode():
            if return_sigma:
                shapes, sigma, _ = self.model.forward_sigma(torch.from_numpy(r)[None], torch.from_numpy(v)[None])
                return shapes[0].cpu().numpy().astype(np.float64), sigma[0].cpu().numpy().astype(np.float64)
            shapes, _ = self.model(torch.from_numpy(r)[None], torch.from_numpy(v)[None])
        return shapes[0].cpu().numpy().astype(np.float64)


# ----------------------------------------------------------------------------------------- checkpoints
def read_json(path: pathlib.Path, error: type[Exception] = ModelError):
    """The JSON content of ``path``; a missing, unreadable or malformed file raises ``error`` in one line."""
    from simdata.io import read_json as _read

    try:
        return _read(path, "model metadata")
    except ValueError as exc:
        raise error(str(exc)) from None


def model_class(kind: str) -> type[ShapeModel]:
    """The :class:`ShapeModel` subclass registered for ``kind`` (``lstm``, ``mlp``, ``tcn``).

    Raises
    ------
    KeyError
        An unknown kind (the message lists the known ones).
    """
    from . import baselines, tcn  # noqa: F401  (register the "mlp" and "tcn" kinds)

    if not isinstance(kind, str) or kind not in _KINDS:
        raise KeyError(f"unknown model kind {kind!r}, expected one of {sorted(_KINDS)}")
    return _KINDS[kind]


def save_model(path_dir, model: ShapeModel, normalizer: Normalizer | None = None,
               config: ModelConfig | None = None, extra: dict | None = None) -> pathlib.Path:
    """Write a checkpoint directory: ``model.safetensors`` (weights + normaliser) and ``model.json``.

    Parameters
    ----------
    path_dir : str or path
        Directory, created if needed; existing checkpoint files in it are replaced.
    model : ShapeModel
        :class:`ShapeLSTM` or :class:`recog.baselines.MLPBaseline`.
    normalizer : Normalizer, optional
        Stored instead of the model's own normaliser buffers (default: the model's).
    config : ModelConfig, optional
        Must equal ``model.config`` if given (default: ``model.config``).
    extra : dict, optional
        JSON-serialisable metadata (training run, dataset, metrics ...), stored under ``"extra"``.

    Returns
    -------
    pathlib.Path
        The directory.
    """
    from safetensors.torch import save as st_save

    if not isinstance(model, ShapeModel) or not model.kind:
        raise TypeError(f"model must be a ShapeModel of a registered kind (lstm, mlp, tcn), got {type(model).__name__}")
    if config is not None and config != model.config:
        raise ValueError(f"config {config} does not match the model's {model.config}")
    extra = {} if extra is None else extra
    if not isinstance(extra, dict):
        raise TypeError(f"extra must be a dict, got {type(extra).__name__}")
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous().clone() for k, v in model.state_dict().items()}
    if normalizer is not None:
        for k in _NORM_KEYS:
            tensors[f"norm_{k}"] = torch.tensor(getattr(normalizer, k), dtype=torch.float32)
    blob = st_save(tensors, metadata={"format": FORMAT_NAME, "format_version": str(FORMAT_VERSION), "kind": model.kind})
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "kind": model.kind,
        "config": model.config.to_dict(),
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
        "torch_version": torch.__version__,
        "extra": extra,
    }
    try:
        text = json.dumps(meta, indent=2, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ValueError(f"extra metadata is not JSON-serialisable: {one_line(exc)}") from exc
    path = pathlib.Path(path_dir)
    path.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path / WEIGHTS_FILE, blob, fsync=True)
    write_bytes_atomic(path / META_FILE, text.encode(), fsync=True)
    log.info("saved %s model (%d tensors) to %s", model.kind, len(tensors), path)
    return path


def load_model(path_dir) -> tuple[ShapeModel, dict[str, Any]]:
    """Read a checkpoint written by :func:`save_model` (never unpickles anything).

    Parameters
    ----------
    path_dir : str or path
        The checkpoint directory.

    Returns
    -------
    model : ShapeModel
        The :func:`model_class` of ``kind`` in model.json (:class:`ShapeLSTM`,
        :class:`recog.baselines.MLPBaseline` or :class:`recog.tcn.ShapeTCN`), in eval mode, on the CPU.
    metadata : dict
        The parsed ``model.json`` (``format``, ``format_version``, ``kind``, ``config``,
        ``weights_sha256``, ``torch_version``, ``extra``).

    Raises
    ------
    ModelError
        Missing or corrupt file, wrong format or version, unknown kind, invalid config, or weights
        that do not match the config; the message is one line naming the file.
    """
    from safetensors.torch import load as st_load

    path = pathlib.Path(path_dir)
    meta_path, w_path = path / META_FILE, path / WEIGHTS_FILE
    if not path.is_dir():
        raise ModelError(f"{path}: checkpoint directory not found")
    meta = read_json(meta_path, ModelError)
    if not isinstance(meta, dict):
        raise ModelError(f"{meta_path}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT_NAME:
        raise ModelError(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    version = meta.get("format_version")
    if isinstance(version, bool) or version != FORMAT_VERSION:
        raise ModelError(f"{meta_path}: format_version {version!r} is not supported (this code reads {FORMAT_VERSION})")
    kind = meta.get("kind")
    try:
        cls = model_class(kind)
    except KeyError as exc:
        raise ModelError(f"{meta_path}: {exc.args[0]}") from None
    try:
        config = ModelConfig.from_dict(meta.get("config"))
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{meta_path}: bad config ({one_line(exc)})") from None
    if not isinstance(meta.get("extra", {}), dict):
        raise ModelError(f"{meta_path}: 'extra' must be a JSON object")

    from simdata.io import read_verified

    blob = read_verified(w_path, meta.get("weights_sha256"), ModelError, f"weights {META_FILE}")
    try:
        tensors = st_load(blob)
    except Exception as exc:  # safetensors raises its own error types for malformed files
        raise ModelError(f"{w_path}: not a readable safetensors file ({one_line(exc)})") from None

    model = cls(config, seed=0)  # the initial weights are replaced below; seeded so torch's global stream is left alone
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise ModelError(f"{w_path}: tensors do not match the {kind} config in {META_FILE} "
                         f"(missing {missing}, unexpected {unexpected})")
    for k, want in expected.items():
        got = tensors[k]
        if tuple(got.shape) != tuple(want.shape):
            raise ModelError(f"{w_path}: tensor {k!r} has shape {tuple(got.shape)}, the config in {META_FILE} "
                             f"expects {tuple(want.shape)}")
        if not got.is_floating_point():
            raise ModelError(f"{w_path}: tensor {k!r} has dtype {got.dtype}, expected floating point")
        if not torch.isfinite(got).all():
            raise ModelError(f"{w_path}: tensor {k!r} holds non-finite values")
    try:
        Normalizer(**{k: tensors[f"norm_{k}"].double().numpy() for k in _NORM_KEYS})
    except ValueError as exc:
        raise ModelError(f"{w_path}: invalid normaliser ({one_line(exc)})") from None
    if config.sigma and not float(tensors["sigma_scale"]) > 0:
        raise ModelError(f"{w_path}: sigma_scale must be > 0, got {float(tensors['sigma_scale'])}")
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in tensors.items()}, strict=True)
    model.eval()
    log.info("loaded %s model from %s", kind, path)
    return model, meta
