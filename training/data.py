"""Training data: episodes of a split in RAM, fixed-length windows, a deterministic sharded sampler.

* :func:`load_split` reads the features the models need from every episode of a split
  (:class:`simdata.dataset.Dataset`) into one :class:`SplitData`: the episodes concatenated along
  time, float32 (the 160-episode set, ~160 000 frames x 5 units, is ~200 MB).
* :func:`train_val` returns the train and validation sets; with no validation episodes in the
  dataset (tiny datasets) it holds out train episodes instead, with a logged warning.
* :class:`Windows` lists the windows of length W every S frames of each episode, optionally shifted
  by a seeded random offset per epoch; :func:`gather` cuts them out as tensors.
* :class:`WindowSampler` draws batches: a seeded permutation per epoch, split across DDP
  processes like ``DistributedSampler``; its whole state is ``(epoch, cursor)``, so a resumed run
  draws exactly the batches the interrupted one would have.
* :class:`SensorResampler` (optional augmentation) re-draws the training readings from the true
  thread lengths with the sensor model every few epochs.

Normalisation statistics come from the training split only (:func:`fit_normalizer`).  Nothing here
uses global random state: every random draw comes from ``numpy.random.default_rng([seed, ...])``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import logging
import math

import numpy as np
import torch

from recog import Normalizer
from simdata.dataset import Dataset, DatasetError

log = logging.getLogger(__name__)

FEATURES = ("thread/reading", "valves", "nodes/unit")
"""Features a model is trained on: inputs, valves, target."""

_STREAM_JITTER, _STREAM_PERM, _STREAM_NOISE, _STREAM_SENSOR = 1, 2, 3, 4  # sub-streams of the seed


@dataclasses.dataclass
class SplitData:
    """The episodes of one split, concatenated along time.

    Attributes
    ----------
    readings : (N, U, 24) float32
        Thread readings, m (N = total frames).
    valves : (N, U, 2) float32
    shapes : (N, U, 12, 3) float32
        Target: nodes in the unit frame, m.
    starts : (E + 1,) int64
        Episode e is frames ``starts[e]:starts[e + 1]``.
    indices : list of int
        Dataset index of each episode.
    worlds : list of str
        World type of each episode.
    lengths : (N, U, 24) float32 or None
        True thread lengths, m (loaded on request, for evaluation).
    name : str
        ``"train"``, ``"val"``, ``"test"`` or a description of a hold-out.
    """

    readings: np.ndarray
    valves: np.ndarray
    shapes: np.ndarray
    starts: np.ndarray
    indices: list
    worlds: list
    lengths: np.ndarray | None = None
    name: str = ""

    @property
    def n_episodes(self) -> int:
        return len(self.starts) - 1

    @property
    def n_frames(self) -> int:
        return int(self.starts[-1])

    @property
    def episode_lengths(self) -> np.ndarray:
        """(E,) int: frames per episode."""
        return np.diff(self.starts)

    def episode(self, e: int) -> dict[str, np.ndarray]:
        """Views of episode e: ``readings``, ``valves``, ``shapes`` (and ``lengths``)."""
        s = slice(int(self.starts[e]), int(self.starts[e + 1]))
        out = {"readings": self.readings[s], "valves": self.valves[s], "shapes": self.shapes[s]}
        if self.lengths is not None:
            out["lengths"] = self.lengths[s]
        return out

    def subset(self, episodes, name: str | None = None) -> SplitData:
        """A new SplitData of some of the episodes (copies)."""
        episodes = [int(e) for e in episodes]
        parts = [self.episode(e) for e in episodes]
        return _concat(parts, [self.indices[e] for e in episodes], [self.worlds[e] for e in episodes],
                       name if name is not None else self.name)


def episodewise(split: SplitData, readings: np.ndarray, fn) -> np.ndarray:
    """``fn`` applied to each episode's readings from its first frame (a causal front end such as
    ``simdata.sensors.PlayInverse.apply``), episodes of equal length in one call.

    Parameters
    ----------
    split : SplitData
        Gives the episode boundaries.
    readings : (N, U, 24) float
        Readings of ``split`` (its own or a resampled draw).
    fn : callable
        ``(T, E, U, 24) -> (T, E, U, 24)``, each trailing entry independent.

    Returns
    -------
    (N, U, 24) float32
    """
    out = np.empty(readings.shape, np.float32)
    by_len: dict[int, list[int]] = {}
    for e, T in enumerate(split.episode_lengths):
        by_len.setdefault(int(T), []).append(e)
    for T, eps in sorted(by_len.items()):
        y = np.stack([readings[split.starts[e]:split.starts[e + 1]] for e in eps], axis=1)
        z = fn(y)
        for i, e in enumerate(eps):
            out[split.starts[e]:split.starts[e + 1]] = z[:, i]
    return out


def _concat(parts: list[dict], indices: list, worlds: list, name: str) -> SplitData:
    n = [len(p["readings"]) for p in parts]
    starts = np.concatenate([[0], np.cumsum(n)]).astype(np.int64)

    def cat(key, tail):
        if not parts:
            return np.zeros((0,) + tail, np.float32)
        return np.ascontiguousarray(np.concatenate([p[key] for p in parts]), dtype=np.float32)

    U = parts[0]["readings"].shape[1] if parts else 5
    has_len = bool(parts) and all("lengths" in p for p in parts)
    return SplitData(readings=cat("readings", (U, 24)), valves=cat("valves", (U, 2)),
                     shapes=cat("shapes", (U, 12, 3)), starts=starts, indices=list(indices), worlds=list(worlds),
                     lengths=cat("lengths", (U, 24)) if has_len else None, name=name)


def _load_one(ds: Dataset, entry: dict, with_lengths: bool) -> dict:
    names = list(FEATURES) + (["thread/length"] if with_lengths else [])
    ep = ds.load(entry["index"], names)
    out = {"readings": ep["thread/reading"], "valves": ep["valves"], "shapes": ep["nodes/unit"]}
    if with_lengths:
        out["lengths"] = ep["thread/length"]
    T = len(out["readings"])
    for k, v in out.items():
        if len(v) != T:
            raise DatasetError(f"{ds.path(entry['index'])}: {k} has {len(v)} frames, thread/reading {T}")
    return out


def load_split(root, split: str, *, with_lengths: bool = False, num_workers: int = 0,
               max_episodes: int | None = None, progress: bool = False) -> SplitData:
    """Read one split of a dataset into RAM.

    Parameters
    ----------
    root : str or path or Dataset
        Dataset directory.
    split : str
        ``"train"``, ``"val"`` or ``"test"``.
    with_lengths : bool
        Also read the true thread lengths ``thread/length``.
    num_workers : int
        Threads reading episode files (0: the calling thread).
    max_episodes : int, optional
        Only the first episodes of the split (in index order).
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    SplitData
        Possibly with zero episodes.

    Raises
    ------
    simdata.dataset.DatasetError
        Missing/corrupt dataset or episode file (one line naming the file).
    """
    ds = root if isinstance(root, Dataset) else Dataset(root)
    entries = ds.episodes(split)
    if max_episodes is not None:
        entries = entries[:max_episodes]
    it = None
    if num_workers > 0 and len(entries) > 1:
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=num_workers)
        it = pool.map(lambda e: _load_one(ds, e, with_lengths), entries)
    else:
        pool = None
        it = (_load_one(ds, e, with_lengths) for e in entries)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(entries), desc=f"load {split}", unit="episode", leave=False)
    try:
        parts = list(it)
    finally:
        if pool is not None:
            pool.shutdown()
    out = _concat(parts, [int(e["index"]) for e in entries], [str(e["world"]) for e in entries], split)
    log.info("loaded %s: %d episodes, %d frames", split, out.n_episodes, out.n_frames)
    return out


def split_fingerprint(root, split: str) -> str:
    """sha256 over the (index, file sha256) of a split's episodes: identifies the data of a run."""
    ds = root if isinstance(root, Dataset) else Dataset(root)
    doc = [[int(e["index"]), e.get("sha256", "")] for e in ds.episodes(split)]
    return hashlib.sha256(json.dumps(doc).encode()).hexdigest()


def train_val(root, *, num_workers: int = 0, holdout_fraction: float = 0.1, with_lengths: bool = False,
              progress: bool = False) -> tuple[SplitData, SplitData]:
    """The training and validation sets of a dataset.

    Without validation episodes (small datasets), the last ``ceil(holdout_fraction * E)`` training
    episodes (at least one) become the validation set; with a single training episode, its last
    20 % of frames.  Both cases log a warning; either way no frame is in both sets.

    Returns
    -------
    train, val : SplitData

    Raises
    ------
    DatasetError
        No training episodes at all.
    """
    ds = root if isinstance(root, Dataset) else Dataset(root)
    train = load_split(ds, "train", with_lengths=with_lengths, num_workers=num_workers, progress=progress)
    if train.n_episodes == 0:
        raise DatasetError(f"{ds.root}: no episodes in the 'train' split "
                           f"({len(ds)} episodes in all; splits are by world seed)")
    val = load_split(ds, "val", with_lengths=with_lengths, num_workers=num_workers, progress=progress)
    if val.n_episodes > 0:
        return train, val
    if train.n_episodes >= 2:
        k = max(1, math.ceil(holdout_fraction * train.n_episodes))
        keep, hold = list(range(train.n_episodes - k)), list(range(train.n_episodes - k, train.n_episodes))
        log.warning("%s has no validation episodes: holding out the last %d of %d training episodes "
                    "(indices %s) for validation", ds.root, k, train.n_episodes, [train.indices[e] for e in hold])
        return train.subset(keep, "train"), train.subset(hold, "val (held-out train episodes)")
    T = train.n_frames
    cut = int(round(0.8 * T))
    if cut < 2 or T - cut < 2:
        raise DatasetError(f"{ds.root}: one training episode of {T} frames and no validation split; too short to hold out frames")
    log.warning("%s has no validation episodes and one training episode: validating on its last %d of %d frames",
                ds.root, T - cut, T)
    ep = train.episode(0)
    first = {k: v[:cut] for k, v in ep.items()}
    last = {k: v[cut:] for k, v in ep.items()}
    return (_concat([first], train.indices, train.worlds, "train"),
            _concat([last], train.indices, train.worlds, "val (last 20 % of the training episode)"))


INDEX_OFFSET = 1_000_000
"""Episode ``i`` of the ``d``-th dataset of several is ``i + d * INDEX_OFFSET`` in a joined split."""


def join_splits(splits: list[SplitData], name: str | None = None) -> SplitData:
    """Splits of several datasets as one (copies); indices offset by :data:`INDEX_OFFSET` per dataset."""
    if len(splits) == 1:
        return splits[0]
    parts, indices, worlds = [], [], []
    for d, sp in enumerate(splits):
        parts += [sp.episode(e) for e in range(sp.n_episodes)]
        indices += [int(i) + d * INDEX_OFFSET for i in sp.indices]
        worlds += list(sp.worlds)
    return _concat(parts, indices, worlds, name if name is not None else " + ".join(sorted({s.name for s in splits})))


def check_disjoint(roots) -> None:
    """Refuse datasets whose splits share a world: a val or test world of one may not be another's train world.

    Each dataset keeps its own splits disjoint (``simdata inspect``); joined, they must stay so.
    Worlds are compared by name and world seed from ``info.json`` (no episode file is opened).

    Raises
    ------
    DatasetError
        One line naming the world, its seed and the two datasets and splits.
    """
    owner: dict[tuple, tuple[str, str]] = {}
    for r in roots:
        ds = r if isinstance(r, Dataset) else Dataset(r)
        for e in ds.episodes():
            key = (e["world"], int(e["world_seed"]))
            prev = owner.setdefault(key, (str(ds.root), e["split"]))
            if prev[1] != e["split"]:
                raise DatasetError(f"split leak across datasets: world {key[0]!r} seed {key[1]} is in the "
                                   f"{prev[1]!r} split of {prev[0]} and the {e['split']!r} split of {ds.root}")


def train_val_many(roots, **kw) -> tuple[SplitData, SplitData]:
    """:func:`train_val` of each dataset in ``roots``, joined (:func:`join_splits`); :func:`check_disjoint` first."""
    if len(roots) > 1:
        check_disjoint(roots)
    pairs = [train_val(r, **kw) for r in roots]
    return join_splits([p[0] for p in pairs], "train"), join_splits([p[1] for p in pairs])


def fit_normalizer(train: SplitData) -> Normalizer:
    """:meth:`recog.Normalizer.fit` on every frame and unit of the training set."""
    return Normalizer.fit(train.readings, train.valves, train.shapes)


# ------------------------------------------------------------------------------------------- windows
class Windows:
    """All windows of ``window`` frames, ``stride`` apart, inside each episode of a split.

    Episode e of length T gives ``n_e = (T - window) // stride + 1`` windows (none if T < window),
    base starts ``k * stride``.  With random starts each window moves by an offset in
    ``[0, stride)`` drawn per epoch, clipped so it stays inside its episode.

    Parameters
    ----------
    episode_lengths : (E,) int
    window, stride : int
    """

    def __init__(self, episode_lengths, window: int, stride: int):
        lengths = np.asarray(episode_lengths, dtype=np.int64)
        self.window, self.stride = int(window), int(stride)
        offsets = np.concatenate([[0], np.cumsum(lengths)])[:-1]
        n = np.where(lengths >= self.window, (lengths - self.window) // self.stride + 1, 0)
        ep = np.repeat(np.arange(len(lengths)), n)
        k = np.concatenate([np.arange(m) for m in n]) if len(n) else np.zeros(0, np.int64)
        self.episode = ep.astype(np.int64)
        """(N,) int: episode of each window."""
        self.base = (offsets[ep] + k * self.stride).astype(np.int64)
        """(N,) int: start frame (in the concatenated split) of each window without offset."""
        self.last = (offsets[ep] + lengths[ep] - self.window).astype(np.int64)
        """(N,) int: the latest start frame that keeps the window in its episode."""

    def __len__(self) -> int:
        return len(self.base)

    def starts(self, epoch: int, seed: int, random_starts: bool) -> np.ndarray:
        """(N,) int64 start frames of the windows in ``epoch`` (a pure function of the arguments)."""
        if not random_starts or self.stride == 1:
            return self.base.copy()
        rng = np.random.default_rng([int(seed), _STREAM_JITTER, int(epoch)])
        jitter = rng.integers(0, self.stride, size=len(self.base))
        return np.minimum(self.base + jitter, self.last)


def effective_window(lengths, window: int) -> int:
    """The window length used: ``window``, or the shortest episode if that is shorter (logged)."""
    shortest = int(np.min(lengths)) if len(lengths) else 0
    if shortest >= window:
        return int(window)
    log.warning("episodes as short as %d frames: training windows cut from %d to %d frames", shortest, window, shortest)
    return shortest


def gather(split: SplitData, starts: np.ndarray, window: int,
           readings: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cut windows out of a split.

    Parameters
    ----------
    split : SplitData
    starts : (B,) int
        Start frames (in the concatenated split).
    window : int
    readings : (N, U, 24) float32, optional
        Readings to use instead of ``split.readings`` (e.g. from :class:`SensorResampler`).

    Returns
    -------
    readings : (B, W, U, 24) float32 tensor, m
    valves : (B, W, U, 2) float32 tensor
    shapes : (B, W, U, 12, 3) float32 tensor, m
    """
    idx = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(window)
    r = split.readings if readings is None else readings
    return (torch.from_numpy(r[idx]), torch.from_numpy(split.valves[idx]),
            torch.from_numpy(split.shapes[idx]))


def augment_noise(readings: torch.Tensor, std: float, seed: int, step: int, rank: int) -> torch.Tensor:
    """Readings plus white noise of ``std`` m drawn from ``default_rng([seed, 3, step, rank])``."""
    if std <= 0.0:
        return readings
    rng = np.random.default_rng([int(seed), _STREAM_NOISE, int(step), int(rank)])
    noise = rng.standard_normal(tuple(readings.shape), dtype=np.float32) * np.float32(std)
    return readings + torch.from_numpy(noise)


class SensorResampler:
    """Fresh sensor readings of the training set from its true lengths, a new draw every few epochs.

    The readings of "epoch group" g = ``epoch // every`` are ``SensorModel.apply`` (the one sensor
    model, ``simdata.sensors``) of the true thread lengths of every episode, with the generator
    ``default_rng([seed, 4, g])``: a pure function of ``(seed, g)``, so a resumed run gets the same
    readings.  Noise and drift are new with every draw; hysteresis and quantisation follow the
    lengths as in the recorded data.  The next group's readings are computed in a background
    thread while training runs (numpy releases the GIL), so a refresh costs little wall time on a
    machine with a spare core.

    Parameters
    ----------
    split : SplitData
        With ``lengths`` loaded.
    level : str
        Sensor level: ``clean``, ``default`` or ``harsh``.
    rate : float
        Frame rate, Hz (the drift per sample depends on it).
    seed : int
    every : int
        Epochs per draw (>= 1).
    front_end : callable, optional
        ``(T, E, U, 24) -> (T, E, U, 24)`` applied to every draw (:func:`episodewise`): the
        model's sensor front end (``ModelConfig.unplay``), so it sees its training readings as the
        recogniser will feed them.
    drift_start_s : float
        Start every episode's drift where the random walk would be after ``t0 ~ U(0, drift_start_s)``
        s (an offset per thread ~ N(0, drift_per_minute^2 t0 / 60)), as for a window late in a long
        exploration; 0 (default): drift starts at zero with the episode, as recorded.  Drawn from
        ``default_rng([seed, 4, g, 1])``, so the readings without it are unchanged.
    """

    def __init__(self, split: SplitData, level: str, rate: float, seed: int, every: int = 1,
                 drift_start_s: float = 0.0, front_end=None):
        from simdata.sensors import sensor_model

        if split.lengths is None:
            raise ValueError("SensorResampler needs the true thread lengths (load_split(with_lengths=True))")
        self.split, self.model, self.rate = split, sensor_model(level), float(rate)
        self.seed, self.every = int(seed), max(1, int(every))
        self.drift_start_s = float(drift_start_s)
        self.front_end = front_end  # applied to each draw, episode by episode (the model's sensor front end)
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        self._futures: dict[int, concurrent.futures.Future] = {}
        self._cache: tuple[int, np.ndarray] | None = None

    def _compute(self, group: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, _STREAM_SENSOR, int(group)])
        rng_start = np.random.default_rng([self.seed, _STREAM_SENSOR, int(group), 1])
        sp, out = self.split, np.empty_like(self.split.readings)
        by_len: dict[int, list[int]] = {}
        for e, T in enumerate(sp.episode_lengths):
            by_len.setdefault(int(T), []).append(e)
        for T, eps in sorted(by_len.items()):  # episodes of equal length in one vectorised call
            lengths = np.stack([sp.lengths[sp.starts[e]:sp.starts[e + 1]] for e in eps], axis=1)  # (T, E, U, 24)
            noisy = self.model.apply(lengths, self.rate, rng).astype(np.float32)
            if self.drift_start_s > 0.0 and self.model.drift_per_minute > 0.0:
                t0 = rng_start.uniform(0.0, self.drift_start_s, size=(1, len(eps), 1, 1))
                off = rng_start.standard_normal((1,) + noisy.shape[1:]) * self.model.drift_per_minute * np.sqrt(t0 / 60.0)
                noisy = np.clip(noisy + off, self.model.range_min, self.model.range_max).astype(np.float32)
            for i, e in enumerate(eps):
                out[sp.starts[e]:sp.starts[e + 1]] = noisy[:, i]
        return out if self.front_end is None else episodewise(sp, out, self.front_end)

    def readings(self, epoch: int) -> np.ndarray:
        """(N, U, 24) float32 readings for ``epoch``; starts computing the next draw in the background."""
        g = int(epoch) // self.every
        if self._cache is None or self._cache[0] != g:
            fut = self._futures.pop(g, None)
            self._cache = (g, fut.result() if fut is not None else self._compute(g))
            for old in [k for k in self._futures if k < g]:
                self._futures.pop(old).cancel()
            if g + 1 not in self._futures:
                self._futures[g + 1] = self._pool.submit(self._compute, g + 1)
        return self._cache[1]

    def close(self) -> None:
        for f in self._futures.values():
            f.cancel()
        self._pool.shutdown(wait=True)


class WindowSampler:
    """Batches of window indices: a new seeded permutation every epoch, sharded across processes.

    Global batch b of epoch e is ``perm_e[b * B:(b + 1) * B]`` with
    ``perm_e = default_rng([seed, 2, e]).permutation(N)`` (the incomplete last batch is dropped);
    process ``rank`` of ``world_size`` takes every ``world_size``-th window of it, so the union of
    the processes' batches is exactly the single-process batch.

    Parameters
    ----------
    n_windows : int
    batch_size : int
        Global batch (all processes); must be a multiple of ``world_size`` and <= ``n_windows``.
    seed : int
    rank, world_size : int
    """

    def __init__(self, n_windows: int, batch_size: int, seed: int, rank: int = 0, world_size: int = 1):
        if batch_size % world_size:
            raise ValueError(f"batch_size {batch_size} is not a multiple of the {world_size} processes")
        if n_windows < batch_size:
            raise ValueError(f"only {n_windows} training windows, fewer than batch_size {batch_size}; "
                             f"lower batch_size, window or stride")
        self.n, self.batch_size, self.seed = int(n_windows), int(batch_size), int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.batches_per_epoch = self.n // self.batch_size
        self.epoch, self.cursor = 0, 0
        self._perm_epoch, self._perm = -1, None

    def _permutation(self) -> np.ndarray:
        if self._perm_epoch != self.epoch:
            self._perm = np.random.default_rng([self.seed, _STREAM_PERM, self.epoch]).permutation(self.n)
            self._perm_epoch = self.epoch
        return self._perm

    def next(self) -> tuple[int, np.ndarray]:
        """``(epoch, local window indices)`` of the next batch; advances the state."""
        if self.cursor >= self.batches_per_epoch:
            self.epoch, self.cursor = self.epoch + 1, 0
        b = self.cursor
        batch = self._permutation()[b * self.batch_size:(b + 1) * self.batch_size]
        self.cursor += 1
        return self.epoch, batch[self.rank::self.world_size]

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "cursor": self.cursor, "n": self.n, "batch_size": self.batch_size,
                "seed": self.seed, "world_size": self.world_size}

    def load_state_dict(self, state: dict) -> None:
        for k in ("n", "batch_size", "seed"):
            if int(state[k]) != getattr(self, k):
                raise ValueError(f"sampler state has {k}={state[k]}, this run {getattr(self, k)}")
        self.epoch, self.cursor = int(state["epoch"]), int(state["cursor"])

    @property
    def epochs_done(self) -> float:
        """Passes over the training windows so far (fractional)."""
        return self.epoch + self.cursor / self.batches_per_epoch


__all__ = ["FEATURES", "SplitData", "load_split", "train_val", "fit_normalizer", "split_fingerprint", "Windows",
           "effective_window", "gather", "augment_noise", "SensorResampler", "WindowSampler"]
