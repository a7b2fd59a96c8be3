"""Contact detection from the robot's own signals: per unit and frame, is it anchored to the walls?

The valves say when a unit is *told* to grip; they do not say when it *touches*: for 0.6-0.8 s after
its Pattern-1 valve opens the unit is still shortening and widening toward the walls.  A unit
pressed against the walls stops widening, so its thread readings settle.  :class:`SettleDetector`
turns that into a probability; :func:`score` compares any detector with the dataset's contact
truth (``contact_truth/bilateral``).

Detectors map ``readings (T, U, 24)`` m and ``valves (T, U, 2)`` at ``rate`` Hz to
``p (T, U)`` in [0, 1].  They are causal (a frame uses only the past), so they can stream.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from simdata.gait import commanded_grip
from simdata.robot import GRAVITY
from simdata.sensors import SensorModel
from simdata.t6 import N_THREADS


@dataclasses.dataclass(frozen=True)
class SettleDetector:
    """Anchored = commanded to grip, long enough for the pressure to build, and the shape has settled.

    The settle cue is the rms over the unit's 24 threads of the causal least-squares slope of its
    readings over the last ``window`` s (white sensor noise of 0.3 mm adds ~3 mm/s to it).
    Measured on 30 s crawls (walls 200 mm and a cave, seed 11, default sensors; not the scored
    worlds): a gripping unit's reading speed has median 4-5 mm/s, a unit still widening toward
    the walls 20-27 mm/s (walls); in wide cave sections a unit can also settle without touching,
    which this cue cannot see.

    Attributes
    ----------
    min_on : float
        Time after the Pattern-1 valve opens before a unit can be anchored, s.
    max_speed : float
        Reading speed below which a unit counts as settled, m/s.
    window : float
        Length of the slope fit, s.
    """

    min_on: float = 0.3
    max_speed: float = 0.012
    window: float = 0.2

    def __call__(self, readings: np.ndarray, valves: np.ndarray, rate: float) -> np.ndarray:
        on, since, _, speed = _grip_timing_and_slope(readings, valves, rate, self.window)
        return (on & (since >= self.min_on) & (speed < self.max_speed)).astype(float)


def _grip_timing_and_slope(readings, valves, rate: float, window: float):
    """Causal cues shared by the detectors.

    Returns
    -------
    on : (T, U) bool
        Pattern 1 on and Pattern 2 off.
    since : (T, U) float
        Time since the grip command began, s (0 while off).
    slope : (T, U, 24) float
        Least-squares slope of each reading over the last ``window`` s (frame k uses k-n+1..k), m/s.
    speed : (T, U) float
        Its rms over the 24 threads (inf until a full window exists), m/s.
    """
    r = np.asarray(readings, dtype=float)
    T = r.shape[0]
    on = commanded_grip(valves)
    since = np.zeros(on.shape)
    for k in range(1, T):
        since[k] = np.where(on[k], since[k - 1] + 1.0 / rate, 0.0)
    n = max(3, int(round(window * rate)))
    x = np.arange(n) - (n - 1) / 2.0
    slope = np.zeros(r.shape)
    if T >= n:
        slope[n - 1:] = np.lib.stride_tricks.sliding_window_view(r, n, axis=0) @ (x / (x @ x) * rate)
    speed = np.sqrt(np.mean(slope ** 2, axis=-1))
    speed[: n - 1] = np.inf
    return on, since, slope, speed


def valve_detector(readings: np.ndarray, valves: np.ndarray, rate: float) -> np.ndarray:
    """The baseline: the valve command itself (Pattern 1 on, Pattern 2 off) as a 0/1 'probability'.

    ``valves`` ``(T, U, 2)`` -> ``(T, U) float``; ``readings`` and ``rate`` are taken for the
    detectors' common signature and not used.
    """
    return commanded_grip(valves).astype(float)


def score(p: np.ndarray, truth: np.ndarray, rate: float, threshold: float = 0.5) -> dict:
    """Precision, recall, F1 and onset delay of a detector against the contact truth.

    Parameters
    ----------
    p : (T, U) float
        Detector output.
    truth : (T, U) bool
        True anchoring (e.g. ``contact_truth/bilateral``).
    rate : float
        Frame rate, Hz.

    Returns
    -------
    dict
        ``precision``, ``recall``, ``f1``, ``onset_delay_s`` (mean over true contact onsets of the
        time to the first detection at or after it, within the contact; NaN if none) and
        ``missed_onsets`` (share of true contact streaks never detected), ``n_onsets``.
    """
    det = np.asarray(p) >= threshold
    tru = np.asarray(truth, dtype=bool)
    tp = float(np.sum(det & tru))
    precision = tp / max(float(det.sum()), 1.0)
    recall = tp / max(float(tru.sum()), 1.0)
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    delays, missed = [], 0
    for u in range(tru.shape[1]):
        t = tru[:, u]
        starts = np.flatnonzero(t & ~np.concatenate([[False], t[:-1]]))
        for s in starts:
            e = s
            while e < len(t) and t[e]:
                e += 1
            hit = np.flatnonzero(det[s:e, u])
            if len(hit):
                delays.append(hit[0] / rate)
            else:
                missed += 1
    n = len(delays) + missed
    return {"precision": precision, "recall": recall, "f1": f1,
            "onset_delay_s": float(np.mean(delays)) if delays else float("nan"),
            "missed_onsets": missed / n if n else float("nan"), "n_onsets": n}




# --------------------------------------------------------------------------- the learned detector

N_FEATURES = 4 + 2 * N_THREADS
"""Per unit and frame: valves (2), time since the grip command (1), settle speed (1), readings (24),
reading slopes (24)."""
IMU_FEATURES = 8
"""Added with the IMU (``LearnedDetector(imu=True)``): the gyro's mean over the last 0.2 s (3, rad/s),
its norm's log over 0.2 s and 1 s (2), the log of the accelerometer's change over 0.2 s and 1 s (2)
and the 0.2 s mean specific force's norm minus g (1).  A unit pressed against the walls turns little:
on the two-pad training crawls (D, 20 episodes) the 0.2 s gyro norm has median 4 deg/s while
anchored and 23 deg/s otherwise (p90 22 vs 60), the 0.2 s change of the accelerometer 0.8 vs 4.6
m/s^3; the BMI270-class noise is far below both."""
_L0, _L1 = SensorModel().range_min, SensorModel().range_max  # the thread sensor's range, m
_ACCEL_OFFSET = GRAVITY  # m/s^2: a fixed offset of one input (the world's g); the learned normalisation absorbs it


def features(readings: np.ndarray, valves: np.ndarray, rate: float, window: float = 0.2,
             gyro: np.ndarray | None = None, accel: np.ndarray | None = None) -> np.ndarray:
    """Causal features of every unit and frame.

    Parameters
    ----------
    readings : (T, U, 24) float
        Thread readings, m.
    valves : (T, U, 2) float
        Valve commands.
    rate : float
        Frame rate, Hz.
    gyro, accel : (T, U, 3) float, optional
        IMU readings (rad/s, m/s^2, sensor frame); both or neither.

    Returns
    -------
    (T, U, 52) float32, or (T, U, 60) with the IMU (:data:`N_FEATURES`, :data:`IMU_FEATURES`)
    """
    _, since, slope, speed = _grip_timing_and_slope(readings, valves, rate, window)
    speed = np.where(np.isfinite(speed), speed, 0.0)  # the learned model was trained with 0 before a full window
    v = np.asarray(valves, dtype=float)
    r = np.asarray(readings, dtype=float)
    parts = [v, np.minimum(since, 3.0)[..., None], 10.0 * speed[..., None], (r - _L0) / (_L1 - _L0), 10.0 * slope]
    if (gyro is None) != (accel is None):
        raise ValueError("contact features: give both gyro and accel, or neither")
    if gyro is not None:
        parts.append(_imu_features(np.asarray(gyro, dtype=float), np.asarray(accel, dtype=float), rate, window))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def _causal_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of frames k-n+1..k along axis 0 (fewer at the start)."""
    c = np.cumsum(x, axis=0)
    out = c.copy()
    out[n:] -= c[:-n]
    return out / np.minimum(np.arange(1, len(x) + 1), n).reshape((-1,) + (1,) * (x.ndim - 1))


def _imu_features(gyro: np.ndarray, accel: np.ndarray, rate: float, window: float) -> np.ndarray:
    """The :data:`IMU_FEATURES` of ``(T, U, 3)`` gyro and accel readings, ``(T, U, 8)``."""
    n, n1 = max(2, int(round(window * rate))), max(2, int(round(1.0 * rate)))
    g_short = _causal_mean(gyro, n)
    a_short, a_long = _causal_mean(accel, n), _causal_mean(accel, n1)

    def change(a_mean, k):  # |mean over the last window - mean over the window before it|, per s
        d = np.zeros(a_mean.shape[:2])
        d[k:] = np.linalg.norm(a_mean[k:] - a_mean[:-k], axis=-1) * rate / k
        return np.log1p(d)

    return np.concatenate([g_short, np.log1p(np.degrees(np.linalg.norm(g_short, axis=-1)))[..., None],
                           np.log1p(np.degrees(np.linalg.norm(_causal_mean(gyro, n1), axis=-1)))[..., None],
                           change(a_short, n)[..., None], change(a_long, n1)[..., None],
                           (np.linalg.norm(a_short, axis=-1) - _ACCEL_OFFSET)[..., None]], axis=-1)


class LearnedDetector:
    """A small MLP on :func:`features` (shared over units), trained on ``contact_truth/bilateral``.

    Load a trained one with :meth:`load`; train with :func:`train_detector`.  With ``imu`` it also
    reads the unit's gyro and accelerometer (:data:`IMU_FEATURES`) and must be called with them.
    """

    def __init__(self, hidden: int = 32, seed: int = 0, imu: bool = False):
        import torch

        g = torch.Generator().manual_seed(seed)
        self.hidden, self.imu = hidden, bool(imu)
        self.n_features = N_FEATURES + (IMU_FEATURES if imu else 0)
        self.net = torch.nn.Sequential(torch.nn.Linear(self.n_features, hidden), torch.nn.ReLU(),
                                       torch.nn.Linear(hidden, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
        for p in self.net.parameters():  # seeded initialisation, no global RNG
            with torch.no_grad():
                p.copy_((torch.rand(p.shape, generator=g) * 2 - 1) / np.sqrt(p.shape[-1]))
        self.mean = np.zeros(self.n_features, np.float32)
        self.std = np.ones(self.n_features, np.float32)

    def __call__(self, readings: np.ndarray, valves: np.ndarray, rate: float,
                 gyro: np.ndarray | None = None, accel: np.ndarray | None = None) -> np.ndarray:
        """``p (T, U)`` from readings (T, U, 24), valves (T, U, 2) and, for an IMU detector, gyro and
        accel (T, U, 3); a detector without the IMU ignores them."""
        import torch

        if self.imu and (gyro is None or accel is None):
            raise ValueError("this contact detector reads the IMU: pass gyro and accel (T, U, 3)")
        f = features(readings, valves, rate, gyro=gyro if self.imu else None, accel=accel if self.imu else None)
        f = (f - self.mean) / self.std
        with torch.no_grad():
            return torch.sigmoid(self.net(torch.from_numpy(f))[..., 0]).numpy().astype(np.float64)

    def save(self, directory, extra: dict | None = None):
        """``detector.safetensors`` + ``detector.json`` (no pickle)."""
        from safetensors.torch import save as st_save

        import torch
        from simdata.io import write_bytes_atomic, write_json_atomic

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().contiguous() for k, v in self.net.state_dict().items()}
        tensors["mean"], tensors["std"] = torch.from_numpy(self.mean), torch.from_numpy(self.std)
        blob = st_save(tensors)
        write_bytes_atomic(d / "detector.safetensors", blob)
        import hashlib

        write_json_atomic(d / "detector.json", {"format": "contact-detector", "version": 1, "hidden": self.hidden,
                                                "n_features": self.n_features, "imu": self.imu, "sha256": hashlib.sha256(blob).hexdigest(),
                                                "extra": extra or {}})
        return d

    @classmethod
    def load(cls, directory) -> "LearnedDetector":
        """Load a saved detector; ``ValueError`` with one line naming the file if it is unusable."""
        from safetensors.torch import load as st_load

        from simdata.io import read_json, read_verified

        d = Path(directory)
        meta = read_json(d / "detector.json", "contact detector")
        imu = bool(meta.get("imu", False))
        if meta.get("format") != "contact-detector" or meta.get("n_features") != N_FEATURES + (IMU_FEATURES if imu else 0):
            raise ValueError(f"{d / 'detector.json'}: not a contact detector of this version")
        blob = read_verified(d / "detector.safetensors", meta.get("sha256"), ValueError, "weights")
        try:
            t = st_load(blob)
            det = cls(hidden=int(meta["hidden"]), imu=imu)
            det.mean, det.std = t.pop("mean").numpy(), t.pop("std").numpy()
            det.net.load_state_dict(t)
        except Exception as exc:  # noqa: BLE001 -- any malformed file is one line
            raise ValueError(f"{d / 'detector.safetensors'}: unusable ({type(exc).__name__}: {exc})".splitlines()[0]) from None
        det.meta = meta
        return det


DEFAULT_DETECTOR_DIRS = {"all": Path(__file__).resolve().parent / "contact_model_imu",
                         "touch": Path(__file__).resolve().parent / "contact_model_touch"}
"""The shipped learned detectors per sensor set (``mapping explore --sensors``), each trained by
:func:`train_detector` (its ``detector.json`` says on what and why it was chosen).

``all`` (``contact_model_imu``) also reads each unit's gyro and accelerometer
(:data:`IMU_FEATURES`); trained on four datasets of both robots, it replaced the two-pad detector
without the IMU in the eleventh session (held-out headline drift 6.60 -> 6.48 % median, 7.70 ->
7.39 % mean; ``docs/mapping.md``); the shipped ``pad_all`` models were trained on that older
detector's grips and run beside it as measured (retrained on its grips they failed the held-out
check).  ``touch`` reads no IMU: trained on the two-pad
set plus 48 six-pad 120 s caves and pipes (the robot ``mapping explore`` drives), which detects
better (development crawls F1 0.82 -> 0.89) and drifts less touch only; the touch pad models were
trained on its grips."""

DEFAULT_DETECTOR_DIR = DEFAULT_DETECTOR_DIRS["all"]


def detect_episode(detector, rec: dict, imu: bool = True) -> np.ndarray:
    """``p (T, U)`` of a detector on an episode as :func:`mapping.explore.load_episode` returns it.

    ``imu``: the sensor set has the IMU, so a :class:`LearnedDetector` that reads it gets the
    episode's gyro and accel (with ``imu=False`` such a detector is refused: touch-only rows never
    see the IMU).  Other detectors read the threads and valves only.
    """
    if isinstance(detector, LearnedDetector) and imu:
        return detector(rec["readings"], rec["valves"], rec["rate"], rec["imu_gyro"], rec["imu_accel"])
    return detector(rec["readings"], rec["valves"], rec["rate"])


def load_default_detector(sensors: str = "all") -> LearnedDetector:
    """The shipped :class:`LearnedDetector` of a sensor set, ``all`` or ``touch``."""
    if sensors not in DEFAULT_DETECTOR_DIRS:
        raise ValueError(f"sensors {sensors!r}: expected one of {sorted(DEFAULT_DETECTOR_DIRS)}")
    return LearnedDetector.load(DEFAULT_DETECTOR_DIRS[sensors])


STILL_SPEED = 5e-3
"""Waist speed (m/s) below which a unit in bilateral contact counts as anchored and still
(:func:`anchored_truth`, ``mapping contact-train --still-speed 5``; an experiment, not the shipped
detector's label).

A unit in contact is not still for ~0.2 s at each end of a grip: on the development crawls its
waist moves at 15 mm/s (median) in the first frame of contact, 4 mm/s by the 10th, and speeds up
from 2 to 23 mm/s over the last 10 frames before the contact ends (``docs/mapping.md``).  5 mm/s
is about where the settled part of a grip begins; not tuned further."""


def anchored_truth(bilateral: np.ndarray, nodes_world: np.ndarray, rate: float,
                   still_speed: float | None = None) -> np.ndarray:
    """Which units are anchored: in bilateral contact and, unless ``still_speed`` is None, still.

    Parameters
    ----------
    bilateral : (T, U) bool
        ``contact_truth/bilateral``.
    nodes_world : (T, U, 12, 3) float
        ``nodes/world``, m.
    rate : float
        Frame rate, Hz.
    still_speed : float or None
        Largest waist-centroid speed into or out of the frame, m/s.

    Returns
    -------
    (T, U) bool
    """
    from .smoother import WAIST_NODES

    out = np.asarray(bilateral, dtype=bool)
    if still_speed is None:
        return out
    W = np.asarray(nodes_world, dtype=float)[:, :, WAIST_NODES].mean(axis=2)  # (T, U, 3)
    v = np.zeros(W.shape[:2])
    v[1:] = np.linalg.norm(np.diff(W, axis=0), axis=-1) * rate
    v = np.maximum(v, np.r_[v[1:], v[-1:]])  # into and out of the frame
    return out & (v < still_speed)


def _finite_mean(values) -> float | None:
    """Mean of the finite values (None if there are none: e.g. no onset in a short val episode)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else None


def train_detector(data, out, epochs: int = 30, seed: int = 0, max_frames: int = 400_000,
                   still_speed: float | None = None, imu: bool = False) -> dict:
    """Train a :class:`LearnedDetector` on datasets' train splits, select on val; save it into ``out``.

    ``data`` is one dataset directory or a list of them (e.g. the two-pad and the six-pad robot's:
    the six-pad robot presses its walls harder and reads differently while it grips), all at one
    frame rate.

    The label is :func:`anchored_truth`: bilateral contact (the shipped detector's) or, with
    ``still_speed`` (m/s, e.g. :data:`STILL_SPEED`), contact with a waist slower than that.
    ``imu``: the detector also reads ``imu/gyro`` and ``imu/accel`` (format v3 datasets).

    Returns
    -------
    dict
        Scores (:func:`score`) of the learned, settle and valve detectors on the val split, against
        the same label.
    """
    import torch

    from simdata import dataset

    paths = [data] if isinstance(data, (str, Path)) else list(data)
    sets = [dataset.Dataset(d) for d in paths]
    rate = sets[0].rate_hz
    for d, ds in zip(paths, sets):
        if ds.rate_hz != rate:
            raise ValueError(f"{d}: frame rate {ds.rate_hz} Hz, but {paths[0]} has {rate} Hz; train on one rate")
    keys = ["thread/reading", "valves", "contact_truth/bilateral", "nodes/world"] + (["imu/gyro", "imu/accel"] if imu else [])
    n_feat = N_FEATURES + (IMU_FEATURES if imu else 0)

    def feats(a):
        return features(a["thread/reading"], a["valves"], rate, gyro=a.get("imu/gyro") if imu else None,
                        accel=a.get("imu/accel") if imu else None)

    def split(name):
        X, Y, eps = [], [], []
        for ds, e in ((ds, e) for ds in sets for e in ds.episodes(name)):
            a = ds.load(e["index"], keys)
            a["anchored"] = anchored_truth(a["contact_truth/bilateral"], a["nodes/world"], rate, still_speed)
            X.append(feats(a).reshape(-1, n_feat))
            Y.append(a["anchored"].reshape(-1).astype(np.float32))
            eps.append(a)
        return (np.concatenate(X), np.concatenate(Y), eps) if X else (None, None, [])

    Xtr, Ytr, _ = split("train")
    Xva, Yva, val_eps = split("val")
    if Xtr is None or not val_eps:
        raise ValueError(f"{', '.join(map(str, paths))}: needs train and val episodes to train a contact detector")
    rng = np.random.default_rng(seed)
    if len(Xtr) > max_frames:
        keep = rng.choice(len(Xtr), max_frames, replace=False)
        Xtr, Ytr = Xtr[keep], Ytr[keep]
    det = LearnedDetector(seed=seed, imu=imu)
    det.mean, det.std = Xtr.mean(axis=0), Xtr.std(axis=0) + 1e-6
    xt = torch.from_numpy((Xtr - det.mean) / det.std)
    yt = torch.from_numpy(Ytr)
    xv = torch.from_numpy((Xva - det.mean) / det.std)
    opt = torch.optim.Adam(det.net.parameters(), lr=2e-3)
    lossf = torch.nn.BCEWithLogitsLoss()
    best, best_state = np.inf, None
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        perm = torch.randperm(len(xt), generator=g)
        for i in range(0, len(xt), 4096):
            idx = perm[i:i + 4096]
            opt.zero_grad()
            loss = lossf(det.net(xt[idx])[:, 0], yt[idx])
            loss.backward()
            opt.step()
        with torch.no_grad():
            v = float(lossf(det.net(xv)[:, 0], torch.from_numpy(Yva)))
        if v < best:
            best, best_state = v, {k: t.clone() for k, t in det.net.state_dict().items()}
    det.net.load_state_dict(best_state)
    scores = {}
    for name, d in (("learned", det), ("settle", SettleDetector()), ("valves", valve_detector)):
        per = [score(d(a["thread/reading"], a["valves"], rate, a.get("imu/gyro"), a.get("imu/accel")) if d is det else
                     d(a["thread/reading"], a["valves"], rate), a["anchored"], rate) for a in val_eps]
        scores[name] = {k: _finite_mean([p[k] for p in per]) for k in ("precision", "recall", "f1",
                                                                         "onset_delay_s", "missed_onsets")}
    det.save(out, extra={"data": ", ".join(map(str, paths)), "val_bce": best, "val_scores": scores, "epochs": epochs, "seed": seed,
                         "train_frames": int(len(Xtr)), "still_speed": still_speed, "imu": imu,
                         "label": "bilateral contact" + ("" if still_speed is None else f" and waist speed < {still_speed} m/s")})
    return scores


__all__ = ["SettleDetector", "valve_detector", "score", "features", "LearnedDetector", "train_detector", "N_FEATURES", "IMU_FEATURES",
           "load_default_detector", "detect_episode", "DEFAULT_DETECTOR_DIR", "DEFAULT_DETECTOR_DIRS", "anchored_truth", "STILL_SPEED"]
