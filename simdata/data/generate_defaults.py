"""Regenerate the shipped default material tables (``rubber_thread.csv``, ``muscle.csv``).

The paper does not publish its raw curves (Figs. 6-7), so the defaults are synthetic "measurements"
from physically based laws with documented constants (see ``README.md`` in this folder); they are
written with a fixed seed, so running this script reproduces the shipped files byte for byte::

    python -m simdata.data.generate_defaults
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

# Rubber thread: Gent hyperelastic uniaxial load for a ~1.5 mm natural-rubber thread.
RUBBER_MU_A = 0.85   # N, shear modulus x cross-section (0.48 MPa x 1.77 mm^2)
RUBBER_JM = 10.0     # Gent locking parameter: stiffening sets in past stretch ~2.2
RUBBER_MULLINS = 0.05  # N, initial stiff rise (filler network), saturating by stretch ~1.15
HYSTERESIS = 0.12    # unloading sits up to 12 % below loading at mid-range
NOISE = 0.004        # N, load-cell noise (1 sigma)
STRETCH_MAX = 2.6

# McKibben muscle (thin, ~2 mm): threshold pressure, blocked force and free contraction.
P_THRESHOLD = 0.05   # MPa: below it the inner tube does not expand the sleeve
GMAX_AT_04 = 6.0     # N at 0.4 MPa
RMAX_SAT = 0.25      # free contraction ratio approached at high pressure
RMAX_P = 0.10        # MPa, pressure scale of the contraction's rise


def rubber_loading(stretch: np.ndarray) -> np.ndarray:
    lam = stretch
    gent = RUBBER_MU_A * (lam - lam**-2) / (1.0 - (lam**2 + 2.0 / lam - 3.0) / RUBBER_JM)
    return gent + RUBBER_MULLINS * (1.0 - np.exp(-(lam - 1.0) / 0.06))


def write_rubber(path: Path, rng: np.random.Generator) -> None:
    s = np.round(np.linspace(1.0, STRETCH_MAX, 41), 4)
    load = rubber_loading(s)
    band = HYSTERESIS * np.sin(np.pi * (s - 1.0) / (STRETCH_MAX - 1.0))
    unload = load * (1.0 - band)
    with path.open("w") as fh:
        fh.write("# Synthetic rubber-thread tensile test (simdata/data/README.md); 5-sample mean\n")
        fh.write("stretch,load_N,branch\n")
        for b, f in (("loading", load), ("unloading", unload)):
            f = np.maximum(f + rng.normal(0.0, NOISE, f.shape) * (s > 1.0), 0.0)
            for si, fi in zip(s, f):
                fh.write(f"{si:.4f},{fi:.4f},{b}\n")


def write_muscle(path: Path) -> None:
    p = np.round(np.arange(0.0, 0.5001, 0.05), 3)
    over = np.maximum(p - P_THRESHOLD, 0.0)
    gmax = GMAX_AT_04 * over / (0.4 - P_THRESHOLD)
    rmax = RMAX_SAT * (1.0 - np.exp(-over / RMAX_P))
    with path.open("w") as fh:
        fh.write("# Synthetic thin McKibben muscle characteristics (simdata/data/README.md)\n")
        fh.write("pressure_MPa,gmax_N,rmax\n")
        for row in zip(p, gmax, rmax):
            fh.write("{:.3f},{:.4f},{:.4f}\n".format(*row))


def main() -> None:
    rng = np.random.default_rng(20240607)
    write_rubber(HERE / "rubber_thread.csv", rng)
    write_muscle(HERE / "muscle.csv")


if __name__ == "__main__":
    main()
