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

import numpy as np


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
        r = np.asarray(readings, dtype=float)
        v = np.asarray(valves, dtype=float)
        T = r.shape[0]
        on = (v[..., 0] > 0.5) & ~(v[..., 1] > 0.5)
        since = np.zeros(on.shape)
        for k in range(1, T):
            since[k] = np.where(on[k], since[k - 1] + 1.0 / rate, 0.0)
        n = max(3, int(round(self.window * rate)))
        x = np.arange(n) - (n - 1) / 2.0
        kernel = x / (x @ x) * rate
        slope = np.zeros(r.shape)
        if T >= n:  # causal: frame k uses frames k-n+1 .. k
            win = np.lib.stride_tricks.sliding_window_view(r, n, axis=0)  # (T-n+1, U, 24, n)
            slope[n - 1:] = win @ kernel
        speed = np.sqrt(np.mean(slope ** 2, axis=-1))
        speed[: n - 1] = np.inf
        return (on & (since >= self.min_on) & (speed < self.max_speed)).astype(float)


def valve_detector(readings: np.ndarray, valves: np.ndarray, rate: float) -> np.ndarray:
    """The baseline: the valve command itself (Pattern 1 on, Pattern 2 off) as a 0/1 'probability'."""
    v = np.asarray(valves, dtype=float)
    return ((v[..., 0] > 0.5) & ~(v[..., 1] > 0.5)).astype(float)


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


__all__ = ["SettleDetector", "valve_detector", "score"]
