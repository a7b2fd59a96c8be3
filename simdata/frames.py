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


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform ``dst ~ R src + t`` (Kabsch / Umeyama without scale).

    The suite's one rigid fit: unit frames, odometry and trajectory alignment all use it.

    Parameters
    ----------
    src, dst : (..., n, 3) float
        Corresponding points (n >= 3, not collinear, for a unique answer); leading axes batch.

    Returns
    -------
    R : (..., 3, 3) float
        Proper rotation.
    t : (..., 3) float
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    ms, md = src.mean(axis=-2), dst.mean(axis=-2)
    H = np.einsum("...ni,...nj->...ij", dst - md[..., None, :], src - ms[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = np.where(d == 0, 1.0, d)
    R = U @ D @ Vt
    return R, md - np.einsum("...ij,...j->...i", R, ms)


def unit_pose(X: np.ndarray, strut_length: float = GEOMETRY.strut_length) -> tuple[np.ndarray, np.ndarray]:
    """Pose of unit(s) from node positions: :func:`rigid_fit` of the rest shape onto them.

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
    ref = np.broadcast_to(_rest_shape(float(strut_length)), X.shape)
    return rigid_fit(ref, X)


def imu_axes(pa: np.ndarray, pb: np.ndarray, axis_point: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Axes of an IMU mounted at the midpoint of the strut ``pa -> pb``: the one definition.

    x along the strut, z away from the unit's axis (the line through ``axis_point`` along
    ``axis``), y = z x x.  Used by the MuJoCo builder (at rest) and by mapping (on a recognised
    shape, in the unit frame: ``axis_point = 0``, ``axis = z``).

    Parameters
    ----------
    pa, pb : (..., 3) float
        Strut ends (batched alike).
    axis_point, axis : (3,) or (..., 3) float
        A point on the unit's axis and its unit direction.

    Returns
    -------
    (..., 3, 3) float
        Columns x, y, z of the sensor frame in the frame of the inputs.
    """
    pa, pb = np.asarray(pa, dtype=float), np.asarray(pb, dtype=float)
    axis = np.asarray(axis, dtype=float)
    x = pb - pa
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    r = 0.5 * (pa + pb) - axis_point
    z = r - np.sum(r * axis, axis=-1, keepdims=True) * axis
    z = z - np.sum(z * x, axis=-1, keepdims=True) * x
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=-1)


def to_unit_frame(X: np.ndarray, strut_length: float = GEOMETRY.strut_length) -> np.ndarray:
    """Unit shape(s): nodes in their own unit frame, ``(..., 12, 3) float`` from world ``(..., 12, 3)``."""
    R, t = unit_pose(X, strut_length)
    return np.einsum("...ji,...nj->...ni", R, np.asarray(X) - t[..., None, :])


def to_world(shape: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_unit_frame`: ``(..., 12, 3)`` shape, ``(..., 3, 3)`` R, ``(..., 3)`` t -> world."""
    return np.einsum("...ij,...nj->...ni", R, shape) + t[..., None, :]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices: ``(..., 3)`` -> ``(..., 3, 3) float`` with ``skew(a) @ x == cross(a, x)``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S
