"""The static model: rest state, calibration to the paper, branch continuity, the shared check."""

import numpy as np
import pytest

from simdata import statics as S, t6
from simdata.materials import load_materials
from simdata.params import FRICTION, FRICTIONLESS, GEOMETRY, MPA

MATS = load_materials()


def test_rest_state_is_regular_t6():
    solver = S.Solver(S.UnitModel(MATS, FRICTION, 1))
    q = solver.minimise(0.0, solver.q_rest + np.array([0.002, 0.03, 0.02, -0.004]))  # perturbed start
    X = solver.model.nodes(q)
    np.testing.assert_allclose(t6.thread_lengths(X), GEOMETRY.rest_thread_length, atol=1e-7)
    eq = solver.describe(q, 0.0)
    assert eq.axial_ratio == pytest.approx(1.0, abs=1e-6) and eq.radial_ratio == pytest.approx(1.0, abs=1e-6)


def test_gradient_is_derivative_of_energy():
    model = S.UnitModel(MATS, FRICTION, 2)
    q = t6.rest_reduced(model.L) + np.array([0.001, -0.05, 0.02, 0.005])
    g = model.gradient(q, 0.3 * MPA)
    for k, h in enumerate((1e-7, 1e-6, 1e-6, 1e-7)):
        dq = np.zeros(4)
        dq[k] = h
        fd = (model.energy(q + dq, 0.3 * MPA) - model.energy(q - dq, 0.3 * MPA)) / (2 * h)
        assert fd == pytest.approx(g[k], rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("pattern", [1, 2])
def test_calibrated_matches_paper_measurement(pattern):
    eq = S.deformation_at(MATS, FRICTION, pattern, 0.4 * MPA)
    ax, rad = S.PAPER_MEASURED[pattern]
    assert eq.axial_ratio == pytest.approx(ax, abs=0.05)
    assert eq.radial_ratio == pytest.approx(rad, abs=0.05)
    assert not eq.terminated_by_contact
    assert eq.grad_norm < 1e-6


@pytest.mark.parametrize("pattern", [1, 2])
def test_frictionless_deforms_more_than_calibrated(pattern):
    free = S.deformation_at(MATS, FRICTIONLESS, pattern, 0.4 * MPA)
    cal = S.deformation_at(MATS, FRICTION, pattern, 0.4 * MPA)
    assert abs(free.axial_ratio - 1) > abs(cal.axial_ratio - 1)
    if pattern == 1:
        assert free.terminated_by_contact  # the paper's simulation saturates at the 15 mm stop
        assert free.min_strut_distance == pytest.approx(GEOMETRY.contact_distance, abs=2e-4)


@pytest.mark.parametrize("pattern", [1, 2])
def test_pressure_sweep_is_continuous(pattern):
    solver = S.Solver(S.UnitModel(MATS, FRICTION, pattern))
    branch = solver.sweep(np.linspace(0, 0.4 * MPA, 21))
    X = np.array([e.nodes for e in branch])
    steps = np.max(np.linalg.norm(np.diff(X, axis=0), axis=-1), axis=1)
    assert steps.max() < 0.008  # no jump between branches: < 8 mm per 0.02 MPa
    ax = np.array([e.axial_ratio for e in branch])
    d = np.diff(ax)
    assert np.all(d <= 1e-9) if pattern == 1 else np.all(d >= -1e-9)  # monotone along the branch
