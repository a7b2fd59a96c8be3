"""The paper's static study as one job: Figs. 8-12 from the static model, written to a folder.

``run_study`` computes the natural-length sweep (Fig. 11), the pressure sweep (Fig. 12) and the
rest state for both model variants, and returns the ``statics.json`` document; ``write_study``
also draws the figures.  The CLI (``simdata statics``) is a thin wrapper over ``write_study``.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Callable

import numpy as np

from . import t6
from .materials import Materials, load_materials
from .params import GEOMETRY, MM, MPA, SUPPLY, friction_variant, VARIANTS
from .io import write_json_atomic
from .statics import PAPER_MEASURED, Solver, UnitModel

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """What the static study computes.

    Attributes
    ----------
    natural_lengths_mm : tuple of float
        Fig. 11 abscissa.
    pressures_mpa : tuple of float
        Fig. 12 abscissa (increasing, from 0).
    pressure_mpa : float
        Pressure of the natural-length sweep.
    models : tuple of str
        Variants (``frictionless``, ``calibrated``).
    materials_dir : str or None
        User CSV tables; None for the shipped defaults.
    """

    natural_lengths_mm: tuple = tuple(float(v) for v in range(30, 81, 5))
    pressures_mpa: tuple = tuple(round(0.02 * k, 3) for k in range(21))
    pressure_mpa: float = SUPPLY.pressure / MPA
    models: tuple = ("frictionless", "calibrated")
    materials_dir: str | None = None

    def __post_init__(self):
        for m in self.models:
            friction_variant(m)
        p = np.asarray(self.pressures_mpa)
        if len(p) < 2 or p[0] != 0 or np.any(np.diff(p) <= 0):
            raise ValueError("pressures_mpa must increase from 0")
        if any(not 10 <= n <= 200 for n in self.natural_lengths_mm):
            raise ValueError("natural lengths must lie in 10-200 mm")

    @classmethod
    def quick(cls, **kw) -> "StudyConfig":
        """A coarse grid for tests and smoke runs (about a tenth of the work)."""
        return cls(natural_lengths_mm=(40.0, 50.0, 60.0), pressures_mpa=(0.0, 0.1, 0.2, 0.3, 0.4), **kw)


def _row(model: str, pattern: int, eq) -> dict:
    return {
        "model": model, "pattern": pattern,
        "axial_ratio": eq.axial_ratio, "radial_ratio": eq.radial_ratio,
        "axial_length_mm": eq.axial_length / MM, "radial_length_mm": eq.radial_length / MM,
        "terminated_by_contact": bool(eq.terminated_by_contact),
        "min_strut_distance_mm": eq.min_strut_distance / MM,
        "max_thread_length_mm": float(np.max(eq.thread_lengths)) / MM,
        "muscle_length_mm": float(eq.muscle_lengths[0]) / MM,
        "reduced_coordinates": {"r_mm": eq.q[0] / MM, "theta_deg": float(np.degrees(eq.q[1])),
                                "phi_deg": float(np.degrees(eq.q[2])), "h_mm": eq.q[3] / MM},
    }


def run_study(config: StudyConfig = StudyConfig(), progress: Callable[[int], None] | None = None,
              materials: Materials | None = None) -> tuple[dict, dict]:
    """Compute everything ``statics.json`` holds.

    Parameters
    ----------
    progress : callable, optional
        Called with the number of finished work items (for a progress bar); see ``n_items``.

    Returns
    -------
    doc : dict
        The JSON document.
    shapes : dict
        ``{(model, pattern): [(pressure_Pa, (12, 3) nodes), ...]}`` for the Fig. 8/9 drawings.
    """
    tick = progress or (lambda n: None)
    base = materials or load_materials(config.materials_dir, GEOMETRY.natural_length)
    doc = {"natural_length_sweep": [], "pressure_sweep": []}
    shapes = {}
    p_end = config.pressure_mpa * MPA
    for model in config.models:
        friction = friction_variant(model)
        for pattern in (1, 2):
            for nl in config.natural_lengths_mm:
                geom = dataclasses.replace(GEOMETRY, natural_length=nl * MM)
                solver = Solver(UnitModel(base, friction, pattern, geom))
                eq = solver.sweep(np.linspace(0.0, p_end, 9))[-1]
                doc["natural_length_sweep"].append({**_row(model, pattern, eq), "natural_length_mm": nl,
                                                    "pressure_mpa": config.pressure_mpa})
                tick(1)
            solver = Solver(UnitModel(base, friction, pattern, GEOMETRY))
            branch = solver.sweep(np.asarray(config.pressures_mpa) * MPA)
            stop = next((e.pressure for e in branch if e.terminated_by_contact), None)
            for eq in branch:
                doc["pressure_sweep"].append({**_row(model, pattern, eq), "pressure_mpa": eq.pressure / MPA,
                                              "natural_length_mm": GEOMETRY.natural_length / MM,
                                              "contact_stop_pressure_mpa": None if stop is None else stop / MPA})
            shapes[(model, pattern)] = [(e.pressure, e.nodes) for e in branch]
            tick(1)
    rest_solver = Solver(UnitModel(base, friction_variant(config.models[0]), 0, GEOMETRY))
    q_rest = rest_solver.minimise(0.0, rest_solver.q_rest)
    rest_nodes = rest_solver.model.nodes(q_rest)
    doc["rest_thread_lengths_mm"] = [float(v) for v in t6.thread_lengths(rest_nodes) / MM]
    doc["rest_nodes_mm"] = (rest_nodes / MM).tolist()
    doc["rubber_fit_order"] = base.rubber.order
    doc["paper_measured"] = {str(k): {"axial_ratio": v[0], "radial_ratio": v[1]} for k, v in PAPER_MEASURED.items()}
    doc["parameters"] = {
        "strut_length_mm": GEOMETRY.strut_length / MM,
        "natural_length_mm": GEOMETRY.natural_length / MM,
        "tip_extent_mm": GEOMETRY.tip_extent / MM,
        "contact_stop_mm": GEOMETRY.contact_distance / MM,
        "muscle_slack_factor": GEOMETRY.muscle_slack_factor,
        "muscle_rest_length_mm": rest_solver.model.muscle_rest_length / MM,
        "supply_pressure_mpa": config.pressure_mpa,
        "variants": {name: {"bend_mu": VARIANTS[name].bend_mu, "capstan_factor": VARIANTS[name].capstan_factor}
                     for name in config.models},
        "rubber_table": base.rubber.source, "muscle_table": base.muscle.source,
        "rubber_fit_coefficients": [float(c) for c in base.rubber.coef],
        "solver": "trust-region Newton (scipy trust-exact), pressure continuation, 15 mm contact stop",
        "radial_measure": "mean caliper width over azimuths + 2 tip extents",
    }
    tick(1)
    return doc, shapes


def n_items(config: StudyConfig) -> int:
    """Work items reported through ``progress`` by :func:`run_study`."""
    return len(config.models) * 2 * (len(config.natural_lengths_mm) + 1) + 1


def write_study(out_dir: Path | str, config: StudyConfig = StudyConfig(),
                progress: Callable[[int], None] | None = None) -> dict:
    """Run the study and write ``statics.json``, ``fig11.png``, ``fig12.png``, ``fig8.png``, ``fig9.png``."""
    from . import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc, shapes = run_study(config, progress)
    write_json_atomic(out / "statics.json", doc)
    plots.fig11(doc, out / "fig11.png")
    plots.fig12(doc, out / "fig12.png")
    for pattern, name in ((1, "fig8.png"), (2, "fig9.png")):
        model = "frictionless" if "frictionless" in config.models else config.models[0]
        plots.unit_drawings(shapes[(model, pattern)], out / name,
                            title=f"Pattern {pattern}, {model} model, natural length "
                                  f"{GEOMETRY.natural_length / MM:.0f} mm")
    return doc
