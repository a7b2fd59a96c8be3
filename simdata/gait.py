"""Valve schedules (Fig. 15).  A schedule maps time (s) to valve commands ``(n_units, 2)``.

Column 0 of a command is Pattern 1 (grip: the unit shortens and widens against the walls), column 1
Pattern 2 (extend: it lengthens and narrows).  Any callable ``schedule(t) -> (n, 2) array`` can
drive :class:`simdata.robot.Robot`; :class:`TravellingWave` is the paper's gait.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TravellingWave:
    """The paper's inchworm gait: one unit extends while the others grip.

    The extending unit moves on every ``period`` seconds (ΔT), from ``order[0]`` to ``order[-1]``
    and round again; the robot moves opposite to the wave.  The unit that just stopped extending
    keeps Pattern 2 for ``delay`` seconds (Δt) before it grips again, so it finishes extending
    before its grip fixes it ("re-grip delayed by Δt", Sec. III-B.4).

    Attributes
    ----------
    n_units : int
    period : float
        ΔT, s.
    delay : float
        Δt, s (0 <= delay <= (n_units - 2) * period).
    reverse : bool
        Run the wave from the last unit to the first (moves the robot toward -x instead of +x).
    """

    n_units: int = 5
    period: float = 1.0
    delay: float = 0.2
    reverse: bool = False

    def __post_init__(self):
        if self.n_units < 2:
            raise ValueError("a travelling wave needs at least 2 units")
        if not self.period > 0:
            raise ValueError(f"period (ΔT) must be positive, got {self.period}")
        if not 0 <= self.delay <= (self.n_units - 2) * self.period:
            raise ValueError(f"delay (Δt) must be in [0, {(self.n_units - 2) * self.period:g}] s "
                             f"(at least two units must grip), got {self.delay}")

    @property
    def cycle(self) -> float:
        """Duration of one full wave, s."""
        return self.n_units * self.period

    def __call__(self, t: float) -> np.ndarray:
        return self.batch(np.array([t], dtype=float))[0]

    def batch(self, times) -> np.ndarray:
        """The commands at several times at once: the same values as ``[self(t) for t in times]``.

        Parameters
        ----------
        times : (k,) float
            Times, s.

        Returns
        -------
        (k, n_units, 2) float
            Valve commands, 0 or 1 (column 0 Pattern 1, column 1 Pattern 2).
        """
        # unit at wave position j extends during [j ΔT, (j + 1) ΔT) of every cycle, plus Δt after
        # (Δt >= ΔT keeps several units extended at once, as the paper's ΔT = 0.2 s, Δt = 0.4 s run)
        n = self.n_units
        u = np.asarray(times, dtype=float).reshape(-1, 1) - np.arange(n) * self.period
        extend = (u >= 0) & (np.mod(u, self.cycle) < self.period + self.delay)
        if self.reverse:
            extend = extend[:, ::-1]  # wave position j drives unit n - 1 - j
        v = np.empty((len(u), n, 2))
        v[:, :, 0] = ~extend
        v[:, :, 1] = extend
        return v

    def to_dict(self) -> dict:
        return {"type": "travelling_wave", **dataclasses.asdict(self)}


def commanded_grip(valves, threshold: float = 0.5) -> np.ndarray:
    """Where the valves command a grip: Pattern 1 on and Pattern 2 off.

    Parameters
    ----------
    valves : (..., 2) float or bool
        Column 0 Pattern 1 (grip), column 1 Pattern 2 (extend).
    threshold : float
        A valve is on above this.

    Returns
    -------
    (...) bool
    """
    v = np.asarray(valves, dtype=float)
    return (v[..., 0] > threshold) & ~(v[..., 1] > threshold)
