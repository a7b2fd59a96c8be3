"""Learned motion model: each unit's motion between keyframes from its own signals (RoNIN/TLIO-style).

No anchoring rule knows how much a gripping unit rolls and slides; the simulator does.  A small
network regresses, per unit and keyframe interval (0.1 s), the unit's rigid motion in its own
frame at the earlier keyframe, as GTSAM's Pose3 tangent ``(rotation vector, translation)``,
with a per-component standard deviation (Gaussian negative log-likelihood), from a 1 s window
of its thread readings, its valves and its neighbours', and optionally its IMU.  The
smoother (:mod:`mapping.smoother`) takes the prediction as a between-factor with that sigma.

Inputs per unit and window step (10 steps of 0.1 s, each the mean of its frames): 24 readings
``(r - l0) / 20 mm``; own and neighbour valves (6); with ``neighbours`` the two neighbours'
readings too (48, zero beyond the ends: they push and pull a gripping unit); with
``sensors="all"`` gyro / 0.5 rad/s and accelerometer / g (6); plus the unit's position in the
chain (one-hot, 5).

Trained on the simulator's true unit poses (``pose/rotation``, ``pose/translation``) of dataset
episodes; the weights ship as safetensors with a JSON config (no pickle).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np

from simdata.params import GEOMETRY
from simdata.sensors import G0
from simdata.t6 import N_THREADS

logger = logging.getLogger(__name__)

WINDOW = 10
"""Window steps (of one keyframe interval each)."""
ROT_SCALE = np.pi / 180.0  # targets in degrees and millimetres inside the network
TRANS_SCALE = 1e-3
MODEL_ROOT = Path(__file__).with_name("motion_models")
"""Shipped models: ``MODEL_ROOT / model_name(...)`` (e.g. ``pad_all``, ``pad_all_recognised``, ``motion_touch``)."""
SHAPES = ("true", "recognised")


def model_name(target: str, sensors: str, shapes: str = "true") -> str:
    """Folder name of a shipped model: ``f"{target}_{sensors}"``, ``_recognised`` appended for recognised shapes."""
    return f"{target}_{sensors}" + ("_recognised" if shapes == "recognised" else "")


@dataclasses.dataclass(frozen=True)
class MotionConfig:
    """Architecture and inputs of a :class:`MotionNet`."""

    sensors: str = "all"
    target: str = "motion"
    """``motion``: the unit's motion over the interval; ``pad``: an anchored unit's motion beyond
    "its pad nodes stay put" (the slip and roll of a gripping unit), learned on anchored intervals."""
    shapes: str = "true"
    """Shapes the pad fit is computed from in training, and must be at use: ``true`` (the
    simulator's) or ``recognised`` (the shipped recogniser's, :func:`mapping.explore.load_recognizer`),
    so the model also learns what the recognition error does to the fit."""
    hidden: int = 128
    n_units: int = 5
    every: int = 5
    """Frames per keyframe interval (50 Hz data: 10 Hz keyframes)."""
    neighbours: bool = False
    """Also read the two neighbouring units' threads (a config without the key: ``False``)."""

    def __post_init__(self):
        if self.sensors not in ("all", "touch"):
            raise ValueError(f"sensors must be 'all' or 'touch', got {self.sensors!r}")
        if self.target not in ("motion", "pad"):
            raise ValueError(f"target must be 'motion' or 'pad', got {self.target!r}")
        if self.shapes not in SHAPES:
            raise ValueError(f"shapes must be one of {SHAPES}, got {self.shapes!r}")
        if self.hidden < 1 or self.every < 1 or self.n_units < 2:
            raise ValueError("hidden, every must be >= 1 and n_units >= 2")

    @property
    def n_features(self) -> int:
        return N_THREADS + 6 + (2 * N_THREADS if self.neighbours else 0) + (6 if self.sensors == "all" else 0) + self.n_units

    @property
    def n_inputs(self) -> int:
        return WINDOW * self.n_features


def frame_features(readings: np.ndarray, valves: np.ndarray, gyro=None, accel=None,
                   neighbours: bool = False) -> np.ndarray:
    """Per-frame features of every unit, ``(T, U, F) float32`` (see the module docstring)."""
    r = (np.asarray(readings, dtype=float) - GEOMETRY.natural_length) / 0.02
    v = np.asarray(valves, dtype=float)
    T, U = v.shape[:2]
    nb = np.zeros((T, U, 4))
    nb[:, 1:, :2] = v[:, :-1]
    nb[:, :-1, 2:] = v[:, 1:]
    parts = [r, v, nb]
    if neighbours:
        nr = np.zeros((T, U, 2 * N_THREADS))
        nr[:, 1:, :N_THREADS] = r[:, :-1]
        nr[:, :-1, N_THREADS:] = r[:, 1:]
        parts.append(nr)
    if gyro is not None:
        parts += [np.asarray(gyro, dtype=float) / 0.5, np.asarray(accel, dtype=float) / G0]
    parts.append(np.broadcast_to(np.eye(U), (T, U, U)))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def windows(feat: np.ndarray, idx: np.ndarray, every: int) -> np.ndarray:
    """Inputs for the intervals ending at keyframes ``idx[1:]``: ``(K - 1, U, WINDOW * F) float32``.

    Step ``w`` of the window is the mean of the ``every`` frames ending ``(WINDOW - 1 - w)``
    intervals before the keyframe (frames before the start repeat frame 0).
    """
    T, U, F = feat.shape
    c = np.concatenate([np.zeros((1, U, F), dtype=np.float64), np.cumsum(feat, axis=0, dtype=np.float64)])
    ends = np.asarray(idx[1:])[:, None] - every * np.arange(WINDOW - 1, -1, -1)[None, :]  # (K-1, W) last frame
    hi = np.clip(ends + 1, 1, T)
    lo = np.clip(ends + 1 - every, 0, T - 1)
    lo = np.minimum(lo, hi - 1)
    m = (c[hi] - c[lo]) / (hi - lo)[..., None, None]  # (K-1, W, U, F)
    return np.ascontiguousarray(m.transpose(0, 2, 1, 3).reshape(len(idx) - 1, U, WINDOW * F)).astype(np.float32)


def targets(R: np.ndarray, t: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """True per-unit motion over each keyframe interval, ``(K - 1, U, 6)``: Pose3 tangent of ``X_a^-1 X_b``.

    ``R`` ``(T, U, 3, 3) float`` and ``t`` ``(T, U, 3) float``, m: the units' poses per frame;
    ``idx`` ``(K,) int``: the keyframes' frame indices.
    """
    import gtsam

    Ra, Rb, ta, tb = R[idx[:-1]], R[idx[1:]], t[idx[:-1]], t[idx[1:]]
    out = np.zeros(Ra.shape[:2] + (6,))
    for j in range(Ra.shape[0]):
        for u in range(Ra.shape[1]):
            Z = gtsam.Pose3(gtsam.Rot3(Ra[j, u].T @ Rb[j, u]), Ra[j, u].T @ (tb[j, u] - ta[j, u]))
            out[j, u] = gtsam.Pose3.Logmap(Z)
    return out


def _net(config: MotionConfig):
    import torch.nn as nn

    h = config.hidden
    return nn.Sequential(nn.Linear(config.n_inputs, h), nn.GELU(), nn.Linear(h, h), nn.GELU(), nn.Linear(h, 12))


class MotionModel:
    """A trained motion network with its input normalisation: ``predict`` -> (mean, sigma) in SI."""

    def __init__(self, config: MotionConfig, state: dict | None = None, mean=None, std=None):
        import torch

        self.config = config
        with torch.random.fork_rng(devices=[]):  # the initial weights (replaced by ``state``) leave torch's global stream alone
            torch.manual_seed(0)
            self.net = _net(config)
        if state is not None:
            self.net.load_state_dict(state)
        self.net.eval()
        self.mean = torch.zeros(config.n_inputs) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        self.std = torch.ones(config.n_inputs) if std is None else torch.as_tensor(std, dtype=torch.float32)

    def _forward(self, x):
        out = self.net((x - self.mean) / self.std)
        return out[..., :6], out[..., 6:].clamp(-6.0, 6.0)

    def predict(self, readings, valves, idx, gyro=None, accel=None) -> tuple[np.ndarray, np.ndarray]:
        """Per-unit motion over each keyframe interval.

        Parameters
        ----------
        readings : (T, U, 24) float
        valves : (T, U, 2) float
        idx : (K,) int
            Keyframe frame indices (:func:`mapping.smoother.keyframes`).
        gyro, accel : (T, U, 3) float, optional
            Needed (and only used) when the model was trained with ``sensors="all"``.

        Returns
        -------
        mean, sigma : (K - 1, U, 6) float
            Pose3 tangent (rotation vector rad, translation m) and its standard deviation.
        """
        import torch

        if self.config.sensors == "all" and (gyro is None or accel is None):
            raise ValueError("this motion model uses the IMU: pass gyro and accel")
        feat = frame_features(readings, valves, *((gyro, accel) if self.config.sensors == "all" else (None, None)),
                              neighbours=self.config.neighbours)
        x = torch.from_numpy(windows(feat, idx, self.config.every))
        with torch.no_grad():
            mu, logs = self._forward(x)
        scale = np.r_[np.full(3, ROT_SCALE), np.full(3, TRANS_SCALE)]
        return mu.numpy().astype(float) * scale, np.exp(logs.numpy().astype(float)) * scale

    def save(self, directory, extra: dict | None = None) -> Path:
        """Write ``model.safetensors`` and ``config.json`` (with the weights' sha256) atomically."""
        import hashlib

        from safetensors.torch import save as st_save

        from simdata.io import write_bytes_atomic, write_json_atomic

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tensors = {f"net.{k}": v.detach().contiguous() for k, v in self.net.state_dict().items()}
        tensors["norm.mean"], tensors["norm.std"] = self.mean.contiguous(), self.std.contiguous()
        blob = st_save(tensors)
        write_bytes_atomic(d / "model.safetensors", blob)
        write_json_atomic(d / "config.json", {"format": "motion-model", "version": 1, **dataclasses.asdict(self.config),
                                              "sha256": hashlib.sha256(blob).hexdigest(), "extra": extra or {}})
        return d


class MotionEnsemble:
    """Several :class:`MotionModel` of one architecture and inputs, trained at different seeds.

    ``predict`` returns the average of the members' means (seeds of one recipe move a crawl's
    drift by several points; their average is steadier) and the members' root-mean-square sigma.
    The members' disagreement is not added to the sigma: with it (a deep ensemble's mixture
    sigma) the 34 development crawls' median drift rose (6.29 -> 6.38 %, mean 8.80 % either way;
    ``docs/mapping.md``, "An ensemble of pad models").
    """

    def __init__(self, members: list):
        if not members:
            raise ValueError("an ensemble needs at least one member")
        if any(m.config != members[0].config for m in members):
            raise ValueError("ensemble members must share one MotionConfig")
        self.members = list(members)
        self.config = members[0].config

    def predict_members(self, readings, valves, idx, gyro=None, accel=None) -> tuple[np.ndarray, np.ndarray]:
        """Every member's prediction: mean, sigma ``(M, K - 1, U, 6) float`` (arguments as :meth:`MotionModel.predict`)."""
        out = [m.predict(readings, valves, idx, gyro, accel) for m in self.members]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])

    def predict(self, readings, valves, idx, gyro=None, accel=None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and sigma, ``(K - 1, U, 6) float`` each (arguments as :meth:`MotionModel.predict`)."""
        mu, sig = self.predict_members(readings, valves, idx, gyro, accel)
        return mu.mean(axis=0), np.sqrt((sig ** 2).mean(axis=0))


MEMBERS = "members"
"""Sub-folder of a motion model folder holding more ensemble members (one folder each)."""


def load_motion(directory=None, sensors: str = "all", target: str = "motion",
                shapes: str = "true") -> "MotionModel | MotionEnsemble":
    """Load a motion model folder (default: the shipped one for ``target``, ``sensors`` and ``shapes``).

    A folder with a ``members/`` sub-folder is an ensemble: its own model and every model folder
    in ``members/`` (sorted by name) load as one :class:`MotionEnsemble`.  Safetensors (no
    pickle), each checked against the sha256 in its ``config.json``; ``ValueError`` with one line
    naming the file if one is unusable, ``FileNotFoundError`` if one is missing.
    """
    d = Path(directory) if directory is not None else MODEL_ROOT / model_name(target, sensors, shapes)
    own = _load_one(d)
    if not (d / MEMBERS).is_dir():
        return own
    members = [_load_one(m) for m in sorted((d / MEMBERS).iterdir()) if m.is_dir()]
    try:
        return MotionEnsemble([own] + members)
    except ValueError as exc:
        raise ValueError(f"{d / MEMBERS}: {exc}") from None


def _load_one(d: Path) -> MotionModel:
    from safetensors.torch import load as st_load

    from simdata.io import read_json, read_verified

    cfg_path, w_path = d / "config.json", d / "model.safetensors"
    if not cfg_path.is_file() or not w_path.is_file():
        raise FileNotFoundError(f"{d}: not a motion model folder (needs config.json and model.safetensors)")
    doc = read_json(cfg_path, "motion model config")
    if doc.get("format") != "motion-model" or doc.get("version") != 1:
        raise ValueError(f"{cfg_path}: not a motion model of this version")
    fields = {f.name for f in dataclasses.fields(MotionConfig)}
    try:
        config = MotionConfig(**{k: v for k, v in doc.items() if k in fields})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{cfg_path}: {exc}") from None
    blob = read_verified(w_path, doc.get("sha256"), ValueError, "weights")
    try:
        t = st_load(blob)
        state = {k[4:]: v for k, v in t.items() if k.startswith("net.")}
        return MotionModel(config, state, t["norm.mean"], t["norm.std"])
    except Exception as exc:  # safetensors raises its own error types for a malformed blob
        raise ValueError(f"{w_path}: weights do not match {cfg_path} ({type(exc).__name__}: {exc})") from None


def predict_pads(readings, valves, idx, gyro=None, accel=None, sensors: str = "all", shapes: str = "true",
                 models: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The shipped pad model's prediction for pad fits made from ``shapes`` (``true`` or ``recognised``).

    True shapes: the ``pad_{sensors}`` model's mean and sigma (for an ensemble folder, e.g. the
    shipped ``pad_all``, its members' average, :class:`MotionEnsemble`).  Recognised shapes: the same
    mean, with the sigma of ``pad_{sensors}_recognised``, a model trained on the shipped
    recogniser's pad fits (``mapping motion-train --shapes recognised``).  Its sigma knows
    when a recognised fit is unreliable; its own mean is not used (with the MLP shipped before, on
    the seed-100 development crawls: sigma 1.1-1.4x the true-shape one at the median, 3-10x at the
    90th percentile; drift 13.3 % with its mean, 6.3 % with the true-shape model alone, 5.2 % with
    the mix; ``docs/mapping.md``).

    Parameters
    ----------
    readings : (T, U, 24) float
    valves : (T, U, 2) float
    idx : (K,) int
        Keyframe frame indices.
    gyro, accel : (T, U, 3) float, optional
        Used when ``sensors="all"``.
    models : dict, optional
        Cache of loaded models keyed by folder name (filled on first use).

    Returns
    -------
    mean, sigma : (K - 1, U, 6) float
    """
    if shapes not in SHAPES:
        raise ValueError(f"shapes must be one of {SHAPES}, got {shapes!r}")
    models = {} if models is None else models
    imu = (gyro, accel) if sensors == "all" else (None, None)

    def get(name):
        if name not in models:
            models[name] = load_motion(MODEL_ROOT / name)
        return models[name]

    mu, sigma = get(model_name("pad", sensors)).predict(readings, valves, idx, *imu)
    if shapes == "recognised":
        sigma = get(model_name("pad", sensors, "recognised")).predict(readings, valves, idx, *imu)[1]
    return mu, sigma


def pad_residuals(shapes: np.ndarray, R: np.ndarray, t: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """True motion of each unit beyond its pad-node fit, ``(K - 1, U, 6)`` Pose3 tangent of ``Zpad^-1 Z``.

    ``shapes`` ``(T, U, 12, 3) float`` (unit frames, m), ``R`` ``(T, U, 3, 3)``, ``t`` ``(T, U, 3)`` and
    ``idx`` ``(K,) int`` as in :func:`targets`.
    """
    import gtsam

    from .smoother import WAIST_NODES, relative_poses

    S = np.asarray(shapes, dtype=float)[idx]
    Zp = relative_poses(S[1:][:, :, WAIST_NODES], S[:-1][:, :, WAIST_NODES])
    y = targets(R, t, idx)
    out = np.zeros_like(y)
    for j in range(y.shape[0]):
        for u in range(y.shape[1]):
            out[j, u] = gtsam.Pose3.Logmap(gtsam.Pose3(Zp[j, u]).between(gtsam.Pose3.Expmap(y[j, u])))
    return out


PAD_MIN_CONTACT = 0.2
"""A training interval counts as anchored when the detector's probability stays above this."""
PAD_OUTLIER = (np.radians(5.0), 5e-3)
"""Anchored intervals moving beyond this (rad, m) beyond their pad fit (a unit snapping round) are not trained on."""


def episode_samples(rec: dict, config: MotionConfig, contact: np.ndarray | None = None,
                    shapes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (n, n_inputs), targets (n, 6) scaled to deg / mm) of one loaded episode.

    ``target="motion"``: every unit and interval; ``target="pad"``: only intervals in which
    ``contact`` ((T, U) probability) stays >= :data:`PAD_MIN_CONTACT`, outliers dropped, the
    pad fit taken from ``shapes`` ((T, U, 12, 3), m; needed when ``config.shapes`` is
    ``recognised``) or else the true shapes.
    """
    from .smoother import interval_contact, keyframes

    T = len(rec["time"])
    idx = keyframes(T, rec["rate"], rec["rate"] / config.every)
    imu = (rec["imu_gyro"], rec["imu_accel"]) if config.sensors == "all" else (None, None)
    x = windows(frame_features(rec["readings"], rec["valves"], *imu, neighbours=config.neighbours), idx, config.every)
    scale = np.r_[np.full(3, ROT_SCALE), np.full(3, TRANS_SCALE)]
    if config.target == "motion":
        y = targets(rec["R"], rec["t"], idx)
        return x.reshape(-1, x.shape[-1]), (y / scale).reshape(-1, 6).astype(np.float32)
    if config.shapes == "recognised" and shapes is None:
        raise ValueError("a pad model on recognised shapes needs the recognised shapes")
    y = pad_residuals(rec["shapes_true"] if config.shapes == "true" else shapes, rec["R"], rec["t"], idx)
    p = interval_contact(contact, idx)
    keep = (p >= PAD_MIN_CONTACT) & (np.abs(y[..., :3]).max(axis=-1) < PAD_OUTLIER[0]) & (
        np.abs(y[..., 3:]).max(axis=-1) < PAD_OUTLIER[1])
    return x[keep], (y[keep] / scale).astype(np.float32)


def gaussian_nll(mu, log_sigma, y, beta: float = 0.0):
    """Mean Gaussian negative log-likelihood (constant dropped), optionally beta-weighted.

    ``beta > 0``: each element's NLL is weighted by ``sigma ** (2 beta)`` with no gradient through
    the weight (beta-NLL, Seitzer et al. 2022), so the mean's gradient is ``(mu - y) sigma**(2 beta - 2)``:
    ``1 / sigma**2`` at 0 (plain NLL), independent of sigma at 1 (MSE).  Tensors of one shape.
    """
    per = 0.5 * ((y - mu) / log_sigma.exp()) ** 2 + log_sigma
    if beta:
        per = per * (2.0 * beta * log_sigma).detach().exp()
    return per.mean()


def train_motion(data, out, sensors: str = "all", epochs: int = 30, seed: int = 0, hidden: int = 128,
                 target: str = "motion", shapes: str = "true", progress=None, detector=None,
                 neighbours: bool = False, beta: float = 0.0) -> dict:
    """Train a motion model on dataset episodes of the train split; validate on the val split.

    ``target="pad"`` trains on the intervals a contact detector calls anchored: ``detector`` (a
    folder saved by ``mapping contact-train``; default the shipped one of ``sensors``,
    :func:`mapping.contact_detect.load_default_detector`), so the pad model matches the detector
    it will run beside.

    ``shapes="recognised"`` (pad target): the pad fit of each training interval comes from the
    shipped recogniser's shapes, as it will in the headline, so the model learns the motion
    beyond *that* fit, and its sigma covers the recognition error too.

    ``beta``: the beta-NLL loss of Seitzer et al. (2022, "On the pitfalls of heteroscedastic
    uncertainty estimation with probabilistic neural networks"): each sample's Gaussian NLL is
    weighted by its predicted ``sigma ** (2 beta)`` (no gradient through the weight).  With plain
    NLL (``beta=0``, the models shipped before) the mean's gradient is scaled by ``1 / sigma**2``,
    so the samples the model finds uncertain (a sliding grip) barely shape its mean and it
    under-predicts them; ``beta=0.5`` is the paper's recommended value, ``1`` is plain MSE for the mean.
    Validation reports the plain NLL either way.

    Parameters
    ----------
    data : path or list of paths
        Datasets (``simdata generate``), split by world seed (``simdata.dataset.split_of``).
    out : path
        Folder for ``model.safetensors``, ``config.json`` and ``train.json``.

    Returns
    -------
    dict
        ``val_nll``, ``val_rmse`` (rotation deg, translation mm), sample counts.
    """
    import torch

    from simdata import dataset

    from .explore import load_episode

    if not 0.0 <= beta <= 1.0:  # before any data is read
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    config = MotionConfig(sensors=sensors, hidden=hidden, target=target, shapes=shapes, neighbours=neighbours)
    contact_model = recognizer = None
    if shapes == "recognised":
        from .explore import load_recognizer

        recognizer, _ = load_recognizer(None)
    if target == "pad":
        from .contact_detect import LearnedDetector, detect_episode, load_default_detector

        contact_model = load_default_detector(sensors) if detector is None else LearnedDetector.load(detector)
    splits: dict = {"train": ([], []), "val": ([], [])}
    for d in [data] if isinstance(data, (str, Path)) else data:
        ds = dataset.Dataset(d)
        for e in ds.episodes():
            split = e.get("split", "train")
            if split not in splits:
                continue
            rec = load_episode(d, e["index"])
            contact = None if contact_model is None else detect_episode(contact_model, rec, imu=sensors == "all")
            est = None
            if recognizer is not None:
                from .explore import recognise

                est = recognise(recognizer, rec["readings"], rec["valves"])[0]
            x, y = episode_samples(rec, config, contact, est)
            splits[split][0].append(x)
            splits[split][1].append(y)
    if not splits["train"][0] or not splits["val"][0]:
        raise ValueError("training needs episodes in both the train and the val split")
    xtr, ytr = (torch.from_numpy(np.concatenate(a)) for a in splits["train"])
    xva, yva = (torch.from_numpy(np.concatenate(a)) for a in splits["val"])
    if not len(xtr) or not len(xva):
        raise ValueError(f"no {'anchored ' if target == 'pad' else ''}intervals to train on "
                         f"(train {len(xtr)}, val {len(xva)}){': the detector never fires' if target == 'pad' else ''}")
    mean, std = xtr.mean(0), xtr.std(0).clamp_min(1e-3)
    g = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):  # the weight init draws from torch's global stream: seed it, keep the caller's
        torch.manual_seed(seed)
        model = MotionModel(config, mean=mean, std=std)
    net = model.net
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)

    def nll(x, y, b=0.0):
        return gaussian_nll(*model._forward(x), y, b)

    history = []
    for ep in range(epochs):
        perm = torch.randperm(len(xtr), generator=g)
        for b in range(0, len(perm), 1024):
            i = perm[b:b + 1024]
            opt.zero_grad()
            loss = nll(xtr[i], ytr[i], beta)
            loss.backward()
            opt.step()
        sched.step()
        with torch.no_grad():
            v = float(nll(xva, yva))
        history.append(v)
        if progress:
            progress(ep + 1, epochs, v)
    net.eval()
    with torch.no_grad():
        mu, logs = model._forward(xva)
        err = (mu - yva).numpy()
        z = np.abs(err) / logs.exp().numpy()
    rmse = np.sqrt((err**2).mean(0))
    zero_rmse = np.sqrt((yva.numpy() ** 2).mean(0))
    report = {"sensors": sensors, "target": target, "shapes": shapes, "epochs": epochs, "seed": seed, "beta": beta, "n_train": int(len(xtr)), "n_val": int(len(xva)),
              "val_nll": history[-1], "val_rmse_deg_mm": rmse.tolist(), "zero_motion_rmse_deg_mm": zero_rmse.tolist(),
              "within_1_sigma": float((z < 1).mean()), "within_2_sigma": float((z < 2).mean()), "history": history}
    from simdata.io import write_json_atomic

    model.save(out, extra={"data": [str(Path(d).resolve()) for d in ([data] if isinstance(data, (str, Path)) else data)],
                           "detector": None if target != "pad" else str(detector or f"shipped ({sensors})"),
                           "beta": beta})
    write_json_atomic(Path(out) / "train.json", report)
    return report
