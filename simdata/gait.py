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
        Δt, s (0 <= delay < period).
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
        if not 0 <= self.delay < self.period:
            raise ValueError(f"delay (Δt) must be in [0, ΔT), got {self.delay}")

    @property
    def cycle(self) -> float:
        """Duration of one full wave, s."""
        return self.n_units * self.period

    def __call__(self, t: float) -> np.ndarray:
        k = int(np.floor(t / self.period))
        order = np.arange(self.n_units)[::-1] if self.reverse else np.arange(self.n_units)
        ext = order[k % self.n_units]
        v = np.zeros((self.n_units, 2))
        v[:, 0] = 1.0
        v[ext] = (0.0, 1.0)
        if k > 0 and t - k * self.period < self.delay:
            prev = order[(k - 1) % self.n_units]
            v[prev] = (0.0, 1.0)
        return v
