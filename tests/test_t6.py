"""Topology invariants of the one T6 definition (simdata.t6)."""

import numpy as np
import pytest

from simdata import t6
from simdata.params import GEOMETRY

L = GEOMETRY.strut_length


def test_counts_and_degrees():
    assert len(t6.NODE_NAMES) == 12 and t6.STRUTS.shape == (6, 2) and t6.THREADS.shape == (24, 2)
    assert np.all(np.bincount(t6.THREADS.ravel(), minlength=12) == 4)  # every node: 4 threads
    assert np.all(np.bincount(t6.STRUTS.ravel(), minlength=12) == 1)  # every node: one strut end
    assert np.all(np.bincount(t6.THREAD_CLASS)[1:] == 6)  # six threads per symmetry class
    pairs = {frozenset(map(int, p)) for p in t6.THREADS}
    assert len(pairs) == 24
    assert not pairs & {frozenset(map(int, s)) for s in t6.STRUTS}


def test_paper_examples():
    k = t6.thread_index(t6.NODE_INDEX["A1^2"], t6.NODE_INDEX["B1^1"])
    assert t6.THREAD_CLASS[k] == 2  # the paper's own example
    assert t6.THREAD_CLASS[t6.thread_index(t6.NODE_INDEX["A1^1"], t6.NODE_INDEX["B1^1"])] == 1


def test_triangles_and_patterns():
    assert len(t6.TRIANGLES) == 12
    assert sorted(t.x for t in t6.TRIANGLES) == list(range(12))
    for pattern, classes in ((1, {1, 2}), (2, {3, 4})):
        tris = t6.PATTERNS[pattern]
        assert len(tris) == 6
        for tri in tris:
            assert {int(t6.THREAD_CLASS[k]) for k in tri.threads} == classes
            assert tri.route == (tri.y, tri.z, tri.x, tri.y, tri.z)
    first = t6.PATTERNS[1][0]
    assert {t6.NODE_NAMES[n] for n in (first.x, first.y, first.z)} == {"A1^1", "A1^2", "B1^1"}
    assert {t6.NODE_NAMES[n] for n in (t6.PATTERNS[2][0].x,)} == {"B2^1"}


@pytest.mark.parametrize("seed", range(5))
def test_struts_rigid_and_muscle_length_for_any_coordinates(seed):
    rng = np.random.default_rng(seed)
    q = np.array([rng.uniform(0.04, 0.12), rng.uniform(0.2, 1.4), rng.uniform(-np.pi, np.pi), rng.uniform(0.03, 0.2)])
    X = t6.nodes_from_reduced(q, L)
    np.testing.assert_allclose(t6.strut_lengths(X), L, rtol=1e-12)
    lt = t6.thread_lengths(X)
    for cls in (1, 2, 3, 4):  # the symmetry of Eqs. 6-8: each class shares one length
        np.testing.assert_allclose(lt[t6.THREAD_CLASS == cls], lt[t6.THREAD_CLASS == cls][0], rtol=1e-12)
    for pattern in (1, 2):
        tri = t6.PATTERNS[pattern][0]
        np.testing.assert_allclose(t6.muscle_route_lengths(X, pattern), 2 * L + lt[list(tri.threads)].sum(), rtol=1e-12)


def test_rest_is_regular_t6():
    X = t6.nodes_from_reduced(t6.rest_reduced(L), L)
    np.testing.assert_allclose(t6.thread_lengths(X), L * np.sqrt(6) / 4, rtol=1e-12)
    np.testing.assert_allclose(t6.min_strut_distance(X), L / 4, rtol=1e-9)  # Jessen: parallel struts L/4 apart


def test_complex_step_jacobian_matches_finite_differences():
    q = t6.rest_reduced(L) + np.array([0.003, 0.1, 0.05, -0.01])
    J = t6.reduced_jacobian(q, L)
    for k in range(4):
        dq = np.zeros(4)
        dq[k] = 1e-7
        fd = (t6.nodes_from_reduced(q + dq, L) - t6.nodes_from_reduced(q - dq, L)) / 2e-7
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-6)
