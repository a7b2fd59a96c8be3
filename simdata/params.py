"""Every physical parameter of the suite, in one place, in SI units.

Values marked *paper* are quoted from the reference paper (Kobayashi et al., Sections II-III).
Values marked *assumed* are not published; each says why it was chosen and what it was
calibrated against.  ``docs/parameters.md`` is the human-readable version of this module; the
material curves themselves live in the CSV tables of ``simdata/data`` (see ``materials``).

The paper's geometry, the material laws' parameters and the supply live here and nowhere else:
the static model, the MuJoCo builder, the dataset writer, recognition and mapping all read them
from here.  The simulator's own modelling parameters (pad size, contact softness, damping, spin
hold, pneumatic lag, time step) are the defaults of ``simdata.robot.RobotConfig``, the sensor
models' those of ``simdata.sensors``; every one is listed, with why and what it was calibrated
against, in ``docs/parameters.md``.
"""

from __future__ import annotations

import dataclasses
import math

MM = 1e-3
"""One millimetre in metres (for edges that talk in mm)."""
MPA = 1e6
"""One megapascal in pascals."""


@dataclasses.dataclass(frozen=True)
class UnitGeometry:
    """Geometry of one T6 tensegrity unit.

    Attributes
    ----------
    strut_length : float
        L, strut length between node centres, m (*paper*: 130 mm).
    strut_radius : float
        Strut radius, m (*paper*: 6 mm diameter plastic rod).
    tip_extent : float
        How far the 3-D printed tip component (Fig. 10a) reaches beyond a node, m (*paper*: the
        contact stop is "12 mm at the apex"; we assume the component reaches equally far outward,
        so the plate measurement adds it at both ends).
    natural_length : float
        Natural length of a rubber thread, m (*paper*: 50 mm is the chosen design).
    muscle_slack_factor : float
        Natural (unpressurised) muscle length over the encircled-route length at rest (*paper*: 1.1).
    """

    strut_length: float = 130.0 * MM
    strut_radius: float = 3.0 * MM
    tip_extent: float = 12.0 * MM
    natural_length: float = 50.0 * MM
    muscle_slack_factor: float = 1.1

    @property
    def contact_distance(self) -> float:
        """Strut-axis to node distance at which a tip component touches a strut, m (*paper*: 15 mm)."""
        return self.tip_extent + self.strut_radius

    @property
    def rest_thread_length(self) -> float:
        """Thread length of the regular T6, L*sqrt(6)/4, m (79.6 mm for L = 130 mm)."""
        return self.strut_length * math.sqrt(6.0) / 4.0


@dataclasses.dataclass(frozen=True)
class Friction:
    """Friction where the muscle bends round strut ends and vertices (Sec. II-D's named cause).

    Attributes
    ----------
    bend_mu : float
        Coulomb coefficient of the muscle sheath sliding on a tip component (*assumed*, fitted:
        ``statics.calibrate`` fits it so the calibrated static model meets the paper's measured
        0.4 MPa deformations; 0 gives the paper's frictionless simulation).  A braided polyester
        sheath on printed PLA is typically 0.2-0.5; the fit gives 0.36 (worst target deviation 0.040).
    """

    bend_mu: float = 0.36

    @property
    def capstan_factor(self) -> float:
        """Share of the muscle tension that reaches the free segments, exp(-mu * pi).

        The route Y -> Z -> X -> Y -> Z bends round the three corners of its triangle, whose
        exterior angles sum to exactly 2*pi for any shape.  With the muscle anchored at both strut
        ends and contracting from the middle, each free segment lies on average half the total
        wrap (pi) from an anchor, so the capstan equation gives T_free = T * exp(-mu * pi).  Being
        shape independent it keeps the model conservative (an energy), which is what lets the
        static solver minimise energy instead of chasing a non-potential force field.
        """
        return math.exp(-self.bend_mu * math.pi)


@dataclasses.dataclass(frozen=True)
class Supply:
    """Pneumatic supply (*paper*: regulator at 0.4 MPa, 10 three-port valves)."""

    pressure: float = 0.4 * MPA


GEOMETRY = UnitGeometry()
FRICTION = Friction()
FRICTIONLESS = Friction(bend_mu=0.0)
SUPPLY = Supply()

VARIANTS = {"frictionless": FRICTIONLESS, "calibrated": FRICTION}
"""The two static-model variants of the issue: the paper's simulation and the fitted one."""


def friction_variant(name: str) -> Friction:
    """Return the :class:`Friction` of a named variant (``frictionless`` or ``calibrated``)."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown model variant {name!r}; expected one of {sorted(VARIANTS)}") from None
