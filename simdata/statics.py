"""The paper's static model of one T6 unit (Sec. II-B/C, Eqs. 1-13, Figs. 8-12).

Energy (Eq. 11), summed over the actual 24 threads and 6 muscles rather than 6x four classes, so
the same code also checks the symmetry:

    U_k(q) = sum_threads F(l_t(q)) + eta * sum_muscles G(l_m(q)),   q = (r, theta, phi, h)

with F, G the material energies (``materials``) and eta the bend-friction capstan factor
(``params.Friction``; eta = 1 is the paper's frictionless simulation).

Equilibrium (Eq. 13, grad U = 0) is found by minimising U with a trust-region Newton method
(``scipy.optimize.minimize(method="trust-exact")``): gradient exact (complex-step node Jacobian
times analytic material forces), Hessian by central differences of that gradient.  A trust region
makes every accepted step lower the energy and converges to a point where the gradient vanishes
and the Hessian is positive semi-definite, i.e. a stable equilibrium, even where the Hessian is
indefinite on the way; started from the previous solution of a sweep (continuation) it stays on
the branch it started on instead of jumping to another minimum, as a solver restarted from rest
can.

The paper stops a simulation where a strut-to-strut distance reaches 15 mm (tip component plus
strut radius, ``params.UnitGeometry.contact_distance``); sweeps here do the same and report the
state at the stop.  Lengths are measured as in the experiment, between two parallel plates with
the tip components included (``plate_lengths``).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.optimize import brentq, minimize

from . import t6
from .materials import Materials
from .params import GEOMETRY, Friction, UnitGeometry

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class UnitModel:
    """One unit's static model: geometry, materials, friction variant and active pattern.

    Attributes
    ----------
    materials : Materials
        Rubber and muscle laws (the rubber law's natural length is taken from ``geometry``).
    friction : Friction
        Bend friction; ``Friction(0)`` is the frictionless paper model.
    pattern : int
        Active muscle set, 1 or 2 (0 for none).
    geometry : UnitGeometry
    """

    materials: Materials
    friction: Friction
    pattern: int
    geometry: UnitGeometry = GEOMETRY

    def __post_init__(self):
        if self.pattern not in (0, 1, 2):
            raise ValueError(f"pattern must be 0, 1 or 2, got {self.pattern}")

    @property
    def L(self) -> float:
        return self.geometry.strut_length

    @property
    def rubber(self):
        return self.materials.rubber.with_natural_length(self.geometry.natural_length)

    @property
    def muscle_rest_length(self) -> float:
        """Unpressurised muscle length: 1.1 x the encircled route length of the regular T6."""
        return t6.muscle_rest_length(self.L, self.geometry.muscle_slack_factor)

    def nodes(self, q) -> np.ndarray:
        """(12, 3) float node positions for reduced coordinates q."""
        return t6.nodes_from_reduced(q, self.L)

    def energy(self, q, pressure: float) -> float:
        """U_k(q) of Eq. 11, J."""
        X = self.nodes(q)
        u = float(np.sum(self.rubber.energy(t6.thread_lengths(X))))
        if self.pattern:
            lm = t6.muscle_route_lengths(X, self.pattern)
            u += self.friction.capstan_factor * float(np.sum(
                self.materials.muscle.energy(lm, self.muscle_rest_length, pressure)))
        return u

    def gradient(self, q, pressure: float) -> np.ndarray:
        """dU/dq, exact: sum of element tensions times d(length)/dq, (4,) float."""
        q = np.asarray(q, dtype=float)
        X = self.nodes(q)
        J = t6.reduced_jacobian(q, self.L)  # (12, 3, 4)
        g = np.zeros(4)
        a, b = t6.THREADS[:, 0], t6.THREADS[:, 1]
        d = X[a] - X[b]
        lt = np.linalg.norm(d, axis=1)
        u = d / lt[:, None]
        dl = np.einsum("ti,tik->tk", u, J[a] - J[b])
        g += self.rubber.force(lt) @ dl
        if self.pattern:
            lm = t6.muscle_route_lengths(X, self.pattern)
            tension = self.friction.capstan_factor * self.materials.muscle.force(
                lm, self.muscle_rest_length, pressure)
            for m, tri in enumerate(t6.PATTERNS[self.pattern]):
                for p, s in zip(tri.route[:-1], tri.route[1:]):
                    e = X[p] - X[s]
                    g += tension[m] * (e / np.linalg.norm(e)) @ (J[p] - J[s])
        return g

    def hessian(self, q, pressure: float, step: float = 1e-6) -> np.ndarray:
        """d2U/dq2 by central differences of the exact gradient, (4, 4) float (symmetrised)."""
        q = np.asarray(q, dtype=float)
        H = np.empty((4, 4))
        scale = np.array([self.L, 1.0, 1.0, self.L])
        for k in range(4):
            dq = np.zeros(4)
            dq[k] = step * scale[k]
            H[:, k] = (self.gradient(q + dq, pressure) - self.gradient(q - dq, pressure)) / (2 * dq[k])
        return 0.5 * (H + H.T)


@dataclasses.dataclass
class Equilibrium:
    """A solved equilibrium and the quantities the paper reports.

    Attributes
    ----------
    q : (4,) float
        Reduced coordinates (r, theta, phi, h).
    nodes : (12, 3) float
        Node positions, m.
    pressure : float
        Pa.
    axial_length, radial_length : float
        Plate-measured lengths, m (tip components included).
    axial_ratio, radial_ratio : float
        Over the same lengths at rest.
    min_strut_distance : float
        Smallest strut-to-strut distance, m.
    terminated_by_contact : bool
        The 15 mm stop was reached on the way here; the state is the one at the stop.
    thread_lengths : (24,) float
    muscle_lengths : (6,) float
    energy : float
        J.
    grad_norm : float
        |dU/dq| at the solution (scaled to N), a convergence check.
    """

    q: np.ndarray
    nodes: np.ndarray
    pressure: float
    axial_length: float
    radial_length: float
    axial_ratio: float
    radial_ratio: float
    min_strut_distance: float
    terminated_by_contact: bool
    thread_lengths: np.ndarray
    muscle_lengths: np.ndarray
    energy: float
    grad_norm: float


def plate_lengths(X: np.ndarray, geometry: UnitGeometry = GEOMETRY, n_dirs: int = 180) -> tuple[float, float]:
    """Axial and radial lengths as two parallel plates measure them, tip components included.

    Axial: plates normal to the unit's z axis.  Radial: plates parallel to z; the caliper width
    depends on the plates' azimuth for a three-fold symmetric body, so we report the mean width
    over azimuths (what repeated measurements at random orientations average to).  Each plate
    touches a tip component, which reaches ``geometry.tip_extent`` beyond its node.

    Parameters
    ----------
    X : (12, 3) float
        Node positions in the paper frame (z = unit axis).

    Returns
    -------
    (axial, radial) : float, m
    """
    axial = float(np.ptp(X[:, 2])) + 2 * geometry.tip_extent
    ang = np.linspace(0.0, np.pi, n_dirs, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    widths = np.ptp(X[:, :2] @ dirs.T, axis=0)
    radial = float(np.mean(widths)) + 2 * geometry.tip_extent
    return axial, radial


class Solver:
    """Equilibria of one :class:`UnitModel`, with continuation and the 15 mm contact stop."""

    def __init__(self, model: UnitModel):
        self.model = model
        self.q_rest = t6.rest_reduced(model.L)
        self.rest_axial, self.rest_radial = plate_lengths(model.nodes(self.q_rest), model.geometry)
        # Scale variables to O(1) so the trust region is isotropic (lengths in L, angles in rad).
        self._scale = np.array([model.L, 1.0, 1.0, model.L])

    def minimise(self, pressure: float, q0) -> np.ndarray:
        """Local energy minimum near q0 (trust-region Newton); raises if it does not converge."""
        m, s = self.model, self._scale
        e0 = max(abs(m.energy(q0, pressure)), 1e-6)
        fun = lambda x: m.energy(x * s, pressure) / e0
        jac = lambda x: m.gradient(x * s, pressure) * s / e0
        hess = lambda x: m.hessian(x * s, pressure) * np.outer(s, s) / e0
        res = minimize(fun, np.asarray(q0) / s, jac=jac, hess=hess, method="trust-exact",
                       options={"gtol": 1e-10, "maxiter": 500})
        q = res.x * s
        gn = np.linalg.norm(m.gradient(q, pressure) * s)
        if not np.all(np.isfinite(q)) or gn > 1e-6:
            raise RuntimeError(f"static solve did not converge at {pressure / 1e6:.3f} MPa "
                               f"(|grad| = {gn:.2e} N, {res.message})")
        return q

    def describe(self, q, pressure: float, terminated: bool = False) -> Equilibrium:
        m = self.model
        X = m.nodes(q)
        ax, rad = plate_lengths(X, m.geometry)
        lm = t6.muscle_route_lengths(X, m.pattern) if m.pattern else np.full(6, np.nan)
        return Equilibrium(
            q=np.asarray(q, dtype=float), nodes=X, pressure=float(pressure), axial_length=ax, radial_length=rad,
            axial_ratio=ax / self.rest_axial, radial_ratio=rad / self.rest_radial,
            min_strut_distance=t6.min_strut_distance(X), terminated_by_contact=terminated,
            thread_lengths=t6.thread_lengths(X), muscle_lengths=lm, energy=m.energy(q, pressure),
            grad_norm=float(np.linalg.norm(m.gradient(q, pressure) * self._scale)))

    def sweep(self, pressures, q_start=None) -> list[Equilibrium]:
        """Follow one equilibrium branch continuously through increasing pressures.

        Each solve starts from the previous solution; steps are subdivided where the shape moves
        more than a few millimetres, so the branch is tracked instead of jumped.  Once the strut
        distance falls to the contact stop, the stop pressure is located by bisection and every
        later pressure reports that stopped state with ``terminated_by_contact``.

        Parameters
        ----------
        pressures : (n,) float
            Increasing, Pa.
        """
        stop = self.model.geometry.contact_distance
        q = np.array(self.q_rest if q_start is None else q_start, dtype=float)
        p_prev = float(pressures[0])
        q = self.minimise(p_prev, q)
        out, stopped = [], None
        for p in pressures:
            p = float(p)
            if stopped is not None:
                out.append(dataclasses.replace(stopped, pressure=p))
                continue
            q_new = self._continue(q, p_prev, p)
            X = self.model.nodes(q_new)
            if t6.min_strut_distance(X) <= stop:
                stopped = self._contact_state(q, p_prev, p)
                out.append(dataclasses.replace(stopped, pressure=p))
                continue
            q, p_prev = q_new, p
            out.append(self.describe(q, p))
        return out

    def _continue(self, q, p0: float, p1: float, depth: int = 0) -> np.ndarray:
        """Solve at p1 from the branch point (q, p0), halving the step if the shape jumps."""
        q1 = self.minimise(p1, q)
        jump = np.max(np.abs(self.model.nodes(q1) - self.model.nodes(q)))
        if jump > 0.005 and depth < 12 and p1 - p0 > 1.0:
            pm = 0.5 * (p0 + p1)
            qm = self._continue(q, p0, pm, depth + 1)
            return self._continue(qm, pm, p1, depth + 1)
        return q1

    def _contact_state(self, q, p0: float, p1: float) -> Equilibrium:
        """State where the strut distance reaches the stop, between pressures p0 (free) and p1."""
        stop = self.model.geometry.contact_distance
        cache = {}

        def gap(p):
            qp = self._continue(q, p0, p)
            cache[p] = qp
            return t6.min_strut_distance(self.model.nodes(qp)) - stop

        if gap(p0) <= 0:
            return self.describe(q, p0, terminated=True)
        p_stop = brentq(gap, p0, p1, xtol=1.0)
        return self.describe(cache.get(p_stop, self._continue(q, p0, p_stop)), p_stop, terminated=True)


PAPER_MEASURED = {1: (0.60, 1.25), 2: (1.25, 0.80)}
"""Measured (axial, radial) ratios at 0.4 MPa and 50 mm natural length (Sec. II-D, Fig. 12)."""


def deformation_at(materials: Materials, friction: Friction, pattern: int, pressure: float,
                   geometry: UnitGeometry = GEOMETRY, steps: int = 9) -> Equilibrium:
    """Equilibrium reached by raising the pressure from 0 to ``pressure`` in ``steps`` steps."""
    solver = Solver(UnitModel(materials, friction, pattern, geometry))
    return solver.sweep(np.linspace(0.0, pressure, steps))[-1]


def calibrate(materials: Materials, pressure: float = 0.4e6, geometry: UnitGeometry = GEOMETRY,
              bounds: tuple[float, float] = (0.05, 1.0)) -> tuple[float, float]:
    """Fit the bend friction coefficient to the paper's measured deformations.

    Minimises the worst absolute deviation of the four measured ratios (Pattern 1 and 2, axial and
    radial) from ``PAPER_MEASURED``; minimax rather than least squares because the acceptance test
    is a tolerance on each ratio.

    Returns
    -------
    (bend_mu, worst_deviation) : float
    """
    from scipy.optimize import minimize_scalar

    def worst(mu):
        dev = 0.0
        for pattern, (ax, rad) in PAPER_MEASURED.items():
            e = deformation_at(materials, Friction(bend_mu=mu), pattern, pressure, geometry)
            dev = max(dev, abs(e.axial_ratio - ax), abs(e.radial_ratio - rad))
        return dev

    res = minimize_scalar(worst, bounds=bounds, method="bounded", options={"xatol": 1e-3})
    return float(res.x), float(res.fun)
