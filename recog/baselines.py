"""Baselines with the recognizer interface: geometry-only least squares, and a memoryless MLP.

Both answer ``reset()``, ``step(readings (U, 24), valves (U, 2)) -> (U, 12, 3)`` and
``predict(readings (T, U, 24), valves (T, U, 2)) -> (T, U, 12, 3)`` like
:class:`recog.model.ShapeRecognizer`, all in SI metres, shapes in the unit frame
(:func:`simdata.frames.to_unit_frame`).

* :class:`GeometricBaseline` -- no learning: per unit, the 12 nodes that best satisfy the 24 measured
  thread lengths and the 6 rigid struts (nonlinear least squares, warm-started).
* :class:`MLPBaseline` -- a frame-by-frame network with the LSTM's inputs, normalisation, head and
  checkpoint format (``kind`` "mlp"); wrap it in :class:`MLPRecognizer` (= ``ShapeRecognizer``).
"""

from __future__ import annotations

import logging
import numbers

import numpy as np
import scipy.optimize
import torch
from torch import nn

from simdata import frames, t6
from simdata.frames import skew
from simdata.params import GEOMETRY

from .model import (N_OUTPUTS, N_READINGS, ModelConfig, Normalizer, ShapeModel, ShapeRecognizer,
                    _check_sequence_inputs, _check_step_inputs, _seeded)

log = logging.getLogger(__name__)

_EDGES = np.concatenate([t6.THREADS, t6.STRUTS])  # (30, 2): 24 threads then 6 struts
_N_EDGES = len(_EDGES)


_ROWS = np.arange(_N_EDGES)[:, None]
_COLS_A = 3 * _EDGES[:, :1] + np.arange(3)  # (30, 3) columns of each edge's first node
_COLS_B = 3 * _EDGES[:, 1:] + np.arange(3)


def length_jacobian(X: np.ndarray) -> np.ndarray:
    """d(lengths)/d(nodes) of the 24 threads then the 6 struts.

    Parameters
    ----------
    X : (12, 3) float
        Nodes, m (any frame).

    Returns
    -------
    (30, 36) float
        Row e, columns ``3 n .. 3 n + 2``: the unit vector along edge e at its node n (minus it at the
        other end).  Its rank is 30 for a generic shape and 29 where the unit admits a self-stress
        (at rest and in every contact-free static equilibrium): the 30th singular value then is 0,
        and it measures how well the lengths fix the shape near such states.
    """
    X = np.asarray(X, dtype=float)
    d = X[_EDGES[:, 0]] - X[_EDGES[:, 1]]
    u = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    J = np.zeros((_N_EDGES, 36))
    J[_ROWS, _COLS_A] = u
    J[_ROWS, _COLS_B] = -u
    return J


class GeometricBaseline:
    """Shape from the thread readings by geometry alone (valves are ignored).

    Per unit and step it solves, by ``scipy.optimize.least_squares`` (Levenberg-Marquardt, analytic
    jacobian), for the 12 nodes ``X`` (36 unknowns) minimising

    * taut threads (reading > l0 + ``slack_tol``): ``|X_a - X_b| - reading``;
    * slack threads (reading <= l0 + ``slack_tol``): the length is only bounded,
      ``max(0, |X_a - X_b| - max(reading, l0))`` (penalised only if the estimate is longer);
    * struts: ``strut_weight * (|X_a - X_b| - L)``;
    * the gauge: the 6 first-order rigid-motion components of ``X - X0`` (translation
      ``sum_i (X_i - X0_i)`` and rotation ``sum_i (X0_i - c0) x (X_i - X0_i) / L``).  Lengths are
      invariant under rigid motions, so these only pick one copy of the shape; they do not bias it;
    * optionally ``prior_weight * (X - X0)``, a pull to the start for the directions the readings
      do not fix (slack threads).  Off by default: it makes the estimate lag (1e-4 already gives
      ~0.01 mm on a 0.4 MPa pressure ramp) and does not help against sensor noise.

    ``X0`` is the unit's previous solution (rest shape after :meth:`reset`).  The result is
    re-expressed in the unit frame (:func:`simdata.frames.to_unit_frame`), which fixes the gauge.

    Limits (measured; ``docs/recognition.md``): 24 threads + 6 struts are 30 constraints on the 30
    shape degrees of freedom.  Wherever the unit carries a self-stress -- at rest and in every
    contact-free static equilibrium, because the muscles pull along thread and strut lines -- the
    T6 has an infinitesimal mechanism (:func:`length_jacobian` has rank 29) that the lengths fix
    only to second order.  So (i) 0.3 mm of reading noise gives ~1.2 mm mean, ~4 mm worst node error
    on the 0-0.4 MPa pressure ramps, and (ii) just off such states a second shape with *exactly* the
    same 30 lengths lies a few mm away (their distance grows with the distance from the
    self-stressed state); a solve lands on the one its start is nearer to, in the basin sense.
    Exact shapes are recovered to rounding from a start within ~1 mm unless the 30th singular value
    of the length jacobian is below ~0.01 (the twin then lies within the start's reach), and
    streaming recovers the static model's pressure ramps exactly from the rest shape.

    Parameters
    ----------
    n_units : int
    strut_length : float
        L, m.
    natural_length : float
        l0 of the threads, m: a reading at or below ``l0 + slack_tol`` is slack.
    slack_tol : float
        m (default 1 mm, about three times the default sensor noise).
    strut_weight : float
        Weight of the strut residuals relative to the thread residuals (struts are rigid).
    prior_weight : float
        Weight of the pull to the start (default 0: off).
    max_nfev : int
        Function evaluations per solve.
    """

    def __init__(self, n_units: int = 5, strut_length: float = GEOMETRY.strut_length,
                 natural_length: float = GEOMETRY.natural_length, slack_tol: float = 1e-3,
                 strut_weight: float = 10.0, prior_weight: float = 0.0, max_nfev: int = 200):
        if isinstance(n_units, bool) or not isinstance(n_units, numbers.Integral) or n_units < 1:
            raise ValueError(f"n_units must be an integer >= 1, got {n_units!r}")
        for name, v in (("strut_length", strut_length), ("natural_length", natural_length),
                        ("strut_weight", strut_weight)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name, v in (("slack_tol", slack_tol), ("prior_weight", prior_weight)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        self.n_units = int(n_units)
        self.strut_length = float(strut_length)
        self.natural_length = float(natural_length)
        self.slack_tol = float(slack_tol)
        self.strut_weight = float(strut_weight)
        self.prior_weight = float(prior_weight)
        self.max_nfev = int(max_nfev)
        self._rest = frames.rest_shape(self.strut_length)
        self.last_cost = np.zeros(self.n_units)
        """(n_units,) float: final least-squares cost of each unit's last solve (0.5 sum r^2, m^2)."""
        self.reset()

    def reset(self) -> None:
        """Start every unit from the rest shape again."""
        self._prev = np.repeat(self._rest[None], self.n_units, axis=0)

    # one unit ----------------------------------------------------------------------------------------
    def solve_unit(self, readings: np.ndarray, x0: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Nodes of one unit from its 24 readings.

        Parameters
        ----------
        readings : (24,) float
            Thread readings, m.
        x0 : (12, 3) float, optional
            Start (and gauge reference); default the rest shape.

        Returns
        -------
        shape : (12, 3) float
            The solution in the unit frame, m.
        cost : float
            Final cost 0.5 * sum of squared residuals (m^2).
        """
        readings = np.asarray(readings, dtype=float)
        if readings.shape != (N_READINGS,) or not np.all(np.isfinite(readings)):
            raise ValueError(f"readings must be a finite (24,) array, got shape {readings.shape}")
        x0 = self._rest if x0 is None else np.asarray(x0, dtype=float)
        if x0.shape != (12, 3) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite (12, 3) array, got shape {x0.shape}")
        l0, L = self.natural_length, self.strut_length
        slack = readings <= l0 + self.slack_tol
        final = np.concatenate([np.where(slack, np.maximum(readings, l0), readings), np.full(6, L)])
        one_sided = np.concatenate([slack, np.zeros(6, bool)])
        weight = np.concatenate([np.ones(N_READINGS), np.full(6, self.strut_weight)])
        x0f = x0.reshape(-1)
        # Constant rows: gauge (translation, rotation about x0's centroid) and the optional prior.
        gauge = np.zeros((6, 36))
        gauge[:3] = np.tile(np.eye(3), t6.N_NODES)  # sum of the 12 node displacements
        gauge[3:] = np.concatenate(list(skew(x0 - x0.mean(axis=0)) / L), axis=1)
        eye = np.eye(36)
        a, b = _EDGES[:, 0], _EDGES[:, 1]

        def edges(xf):
            X = xf.reshape(12, 3)
            d = X[a] - X[b]
            return d, np.sqrt((d * d).sum(-1))

        def solve(x_start, target, pull):
            # Residuals: edges, gauge (anchored at x0), and a pull of weight `pull` to x_start.
            const_jac = np.concatenate([gauge, pull * eye]) if pull > 0 else gauge
            anchor = np.concatenate([gauge @ x0f, pull * x_start]) if pull > 0 else gauge @ x0f

            def fun(xf):
                r = edges(xf)[1] - target
                r = np.where(one_sided, np.maximum(r, 0.0), r) * weight
                return np.concatenate([r, const_jac @ xf - anchor])

            def jac(xf):
                active = ~one_sided | (edges(xf)[1] > target)
                J = length_jacobian(xf.reshape(12, 3)) * (weight * active)[:, None]
                return np.concatenate([J, const_jac])

            res = scipy.optimize.least_squares(fun, x_start, jac=jac, method="lm", xtol=1e-12, ftol=1e-12,
                                               gtol=1e-12, max_nfev=self.max_nfev)
            return res.x, res.fun

        x, fun = solve(x0f.copy(), final, self.prior_weight)
        if not np.all(np.isfinite(x)):
            log.warning("geometric baseline: non-finite solution, keeping the start")
            return frames.to_unit_frame(x0, L), float("inf")
        cost = 0.5 * float(np.sum(fun[:_N_EDGES] ** 2))
        return frames.to_unit_frame(x.reshape(12, 3), L), cost

    # the recognizer interface ---------------------------------------------------------------------------
    def step(self, readings: np.ndarray, valves: np.ndarray) -> np.ndarray:
        """One step of every unit, warm-started from the previous solution.

        Parameters
        ----------
        readings : (n_units, 24) float, m
        valves : (n_units, 2) float
            Checked for shape, otherwise unused.

        Returns
        -------
        (n_units, 12, 3) float
            Unit shapes, m.
        """
        r, _ = _check_step_inputs(readings, valves, self.n_units)
        out = np.empty((self.n_units, 12, 3))
        for u in range(self.n_units):
            out[u], self.last_cost[u] = self.solve_unit(r[u], self._prev[u])
        self._prev = out.copy()
        return out

    def predict(self, readings: np.ndarray, valves: np.ndarray) -> np.ndarray:
        """A whole sequence from the rest shape (the streaming state is kept as it was).

        Parameters
        ----------
        readings : (T, n_units, 24) float, m
        valves : (T, n_units, 2) float

        Returns
        -------
        (T, n_units, 12, 3) float
        """
        r, v = _check_sequence_inputs(readings, valves, self.n_units)
        r = np.asarray(readings, dtype=float)  # full precision for the solver
        saved, saved_cost = self._prev, self.last_cost.copy()
        self.reset()
        try:
            return np.stack([self.step(r[k], v[k]) for k in range(len(r))]) if len(r) else np.empty((0, self.n_units, 12, 3))
        finally:
            self._prev, self.last_cost = saved, saved_cost


class MLPBaseline(ShapeModel):
    """Frame-by-frame shape model without memory: same inputs, normaliser, head and checkpoints as
    :class:`recog.model.ShapeLSTM` (weights shared by all units).

    ``config.hidden_size`` is the width and ``config.num_layers`` the number of hidden layers
    (GELU, dropout after each).  ``seed`` as for :class:`recog.model.ShapeLSTM`.  With
    ``config.history = k > 1`` the input is the stack of the last k frames' features (a
    window-MLP: the first layer is a temporal convolution of kernel k); a fresh sequence repeats
    its first frame into the past, and the state carried between calls is the last ``k - 1``
    frames' features.
    """

    kind = "mlp"

    def __init__(self, config: ModelConfig | None = None, normalizer: Normalizer | None = None,
                 seed: int | None = 0):
        super().__init__(config, normalizer)
        c = self.config
        layers: list[nn.Module] = []
        width = c.n_inputs * c.history
        with _seeded(seed):
            for _ in range(c.num_layers):
                layers += [nn.Linear(width, c.hidden_size), nn.GELU(), nn.Dropout(c.dropout)]
                width = c.hidden_size
            self.body = nn.Sequential(*layers)
            self.head = nn.Linear(width, N_OUTPUTS)
            self._make_sigma_head(width)
        self.drop = nn.Identity()
        if c.levels:
            raise ValueError("ModelConfig.levels is for the TCN; the MLP stacks frames with history")

    def trunk(self, readings, valves, state=None):
        """Hidden features of every unit at every step, from the step (and its history) alone.

        Parameters
        ----------
        readings : (B, T, U, 24) tensor, m
        valves : (B, T, U, 2) tensor
        state : (B, history - 1, U, F) tensor, optional
            Features of the frames before this call (``history > 1`` only; ignored otherwise).

        Returns
        -------
        y : (B, T, U, hidden_size) tensor
        state : (B, history - 1, U, F) tensor or None
            None for the memoryless MLP (``history == 1``).
        """
        x = self.features(readings, valves)
        k = self.config.history
        if k == 1:
            return self.body(x), None
        T = x.shape[1]
        past = x[:, :1].expand(-1, k - 1, -1, -1) if state is None else state
        full = torch.cat([past, x], dim=1)  # (B, k-1+T, U, F)
        stack = torch.cat([full[:, j:j + T] for j in range(k)], dim=-1)  # oldest first
        return self.body(stack), full[:, -(k - 1):].detach()


MLPRecognizer = ShapeRecognizer
"""The inference wrapper of :class:`MLPBaseline`: ``MLPRecognizer(mlp, n_units=5)`` (no state)."""

__all__ = ["GeometricBaseline", "MLPBaseline", "MLPRecognizer", "length_jacobian"]
