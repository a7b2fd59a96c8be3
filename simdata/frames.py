"""The unit frame: defined once, used by the simulator, the dataset writer, recognition and mapping.

A unit's frame is the rigid transform that best aligns its rest shape (the regular T6 in the
paper's frame, centred on its centroid) to its current nodes (Kabsch / Umeyama without scale).
The unit's *shape* is its nodes expressed in that frame, ``(12, 3)``: rest shape plus deformation,
free of the unit's pose.  z of the frame is the unit's axis (the paper's z); the origin is the
centroid of the 12 nodes.
"""

from __future__ import annotations

import functools

import numpy as np

from . import t6
from .params import GEOMETRY


@functools.lru_cache(maxsize=8)
def _rest_shape(strut_length: float) -> np.ndarray:
    X = t6.nodes_from_reduced(t6.rest_reduced(strut_length), strut_length)
    return X - X.mean(axis=0)


def rest_shape(strut_length: float = GEOMETRY.strut_length) -> np.ndarray:
    """The regular T6 in its own unit frame, ``(12, 3) float``, m (centroid at the origin)."""
    return _rest_shape(float(strut_length)).copy()


def unit_pose(X: np.ndarray, strut_length: float = GEOMETRY.strut_length) -> tuple[np.ndarray, np.ndarray]:
    """Pose of unit(s) from node positions.

    Parameters
    ----------
    X : (..., 12, 3) float
        Nodes in the world, m.

    Returns
    -------
    R : (..., 3, 3) float
        Rotation, unit frame -> world.
    t : (..., 3) float
        Origin of the unit frame (node centroid) in the world, m.
    """
    X = np.asarray(X, dtype=float)
    ref = _rest_shape(float(strut_length))
    t = X.mean(axis=-2)
    H = np.einsum("ni,...nj->...ij", ref, X - t[..., None, :])  # cross-covariance ref -> X
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("...ij,...jk->...ik", U, Vt)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.einsum("...ji,...jk,...lk->...il", Vt, D, U)  # V D U^T
    return R, t


def to_unit_frame(X: np.ndarray, strut_length: float = GEOMETRY.strut_length) -> np.ndarray:
    """Unit shape(s): nodes in their own unit frame, ``(..., 12, 3) float`` from world ``(..., 12, 3)``."""
    R, t = unit_pose(X, strut_length)
    return np.einsum("...ji,...nj->...ni", R, np.asarray(X) - t[..., None, :])


def to_world(shape: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_unit_frame`: ``(..., 12, 3)`` shape, ``(..., 3, 3)`` R, ``(..., 3)`` t -> world."""
    return np.einsum("...ij,...nj->...ni", R, shape) + t[..., None, :]
