"""Proprioceptive odometry: unit shapes + grip states -> world poses of every unit.

The robot knows, at every time step ``t`` and for every unit ``k``, its *shape* (its 12 nodes in
its own unit frame, :mod:`simdata.frames`; recognised or true) and whether it grips (Pattern-1
valve on, Pattern-2 off: :func:`grip_from_valves`).  Units are joined node to node: the top
triangle (A2^2, B2^2, C2^2 = :data:`simdata.robot.TOP`) of unit ``k`` coincides with the bottom
triangle (A1^1, B1^1, C1^1 = :data:`simdata.robot.BOTTOM`) of unit ``k + 1``.

Chain rule, per step ``t >= 1`` (poses at ``t = 0`` are given):

1. **Anchors**: units gripping at both ``t - 1`` and ``t`` are assumed not to slip; their world
   poses stay those of ``t - 1``.  A unit that only *starts* gripping at ``t`` is placed by the
   chain at ``t`` and held from ``t + 1`` on.
   ``anchor="longest"`` (default) holds only the anchor with the longest current grip streak
   (ties: the previous step's anchor, else the lowest index) and propagates every other unit
   from it; ``anchor="nearest"`` holds every anchor and propagates each other unit from its
   nearest anchor along the chain (ties: the longer streak).
   If no unit grips at both steps, the previous step's anchor unit is held (assumed not to move)
   and a debug message is logged (``OdometryResult.held`` is False there).
2. **Propagation** through the shared joint triangles, by Kabsch (3 points, exact for consistent
   shapes): forward, unit ``k + 1``'s pose is the rigid fit of its bottom-triangle *shape* nodes
   onto unit ``k``'s top nodes in the world; backward, unit ``k - 1``'s pose is the fit of its
   top-triangle shape nodes onto unit ``k``'s bottom nodes in the world.

A pose ``(R, t)`` maps unit-frame points to the world, ``x_world = R x_unit + t``
(:func:`simdata.frames.to_world`).
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from simdata import frames
from simdata.frames import rigid_fit
from simdata.gait import commanded_grip
from simdata.t6 import BOTTOM, TOP, WAIST as WAIST_NODES


logger = logging.getLogger(__name__)

_TOP = np.asarray(TOP, dtype=np.int64)
_BOTTOM = np.asarray(BOTTOM, dtype=np.int64)


class OdometryResult(NamedTuple):
    """World poses of every unit at every step.

    Attributes
    ----------
    R : (T, U, 3, 3) float
        Rotation unit frame -> world.
    t : (T, U, 3) float
        Unit-frame origin (node centroid of the shape) in the world, m.
    nodes : (T, U, 12, 3) float
        World node positions ``R shape + t``, m.
    anchor : (T,) int
        The unit held fixed at each step (under ``anchor="nearest"``: the longest-gripping of
        the held units); ``-1`` at ``t = 0`` (given poses).
    held : (T,) bool
        Whether the anchor really gripped at both ``t - 1`` and ``t`` (False: fallback).
    """

    R: np.ndarray
    t: np.ndarray
    nodes: np.ndarray
    anchor: np.ndarray
    held: np.ndarray


def grip_from_valves(valves: np.ndarray, threshold: float = 0.5, delay_steps: int = 0) -> np.ndarray:
    """Grip state from valve commands: Pattern 1 on and Pattern 2 off (for ``delay_steps``).

    Parameters
    ----------
    valves : (T, U, 2) float or bool
        Column 0 Pattern 1 (grip), column 1 Pattern 2 (extend), as in :mod:`simdata.gait`.
    threshold : float
        A valve is on above this.
    delay_steps : int
        A unit counts as gripping only once the command has held this many steps (the muscle
        needs about one pressure time constant to press the wall; 0: at once).

    Returns
    -------
    (T, U) bool
    """
    on = commanded_grip(valves, threshold)
    if delay_steps <= 0:
        return on
    run = np.zeros(on.shape, dtype=np.int64)
    for k in range(len(on)):
        run[k] = np.where(on[k], (run[k - 1] if k else 0) + 1, 0)
    return run > delay_steps


def _place_forward(shape_next: np.ndarray, world_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of unit k+1 from unit k's world nodes (its top triangle = k+1's bottom)."""
    return rigid_fit(shape_next[_BOTTOM], world_nodes[_TOP])


def _place_backward(shape_prev: np.ndarray, world_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of unit k-1 from unit k's world nodes (its bottom triangle = k-1's top)."""
    return rigid_fit(shape_prev[_TOP], world_nodes[_BOTTOM])


def chain_poses(shapes: np.ndarray, anchors: dict[int, tuple[np.ndarray, np.ndarray]], owner: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Poses of all units of one step from fixed anchor poses, propagated along the chain.

    Parameters
    ----------
    shapes : (U, 12, 3) float
        Unit shapes in their unit frames, m.
    anchors : dict int -> (R (3, 3), t (3,))
        Units whose world pose is fixed.
    owner : (U,) int, optional
        For each unit, the anchor it is propagated from (default: the nearest anchor, ties to the
        lower index).  Every unit between a unit and its owner must have the same owner.

    Returns
    -------
    R : (U, 3, 3) float
    t : (U, 3) float
    """
    U = len(shapes)
    keys = np.array(sorted(anchors), dtype=np.int64)
    if len(keys) == 0:
        raise ValueError("chain_poses needs at least one anchor")
    if owner is None:
        owner = keys[np.argmin(np.abs(np.arange(U)[:, None] - keys[None, :]), axis=1)]
    R = np.zeros((U, 3, 3))
    t = np.zeros((U, 3))
    for a in keys:
        Ra, ta = anchors[int(a)]
        R[a], t[a] = Ra, ta
        w = frames.to_world(shapes[a], Ra, ta)
        k = a
        while k + 1 < U and owner[k + 1] == a and (k + 1) not in anchors:
            R[k + 1], t[k + 1] = _place_forward(shapes[k + 1], w)
            w = frames.to_world(shapes[k + 1], R[k + 1], t[k + 1])
            k += 1
        w = frames.to_world(shapes[a], Ra, ta)
        k = a
        while k - 1 >= 0 and owner[k - 1] == a and (k - 1) not in anchors:
            R[k - 1], t[k - 1] = _place_backward(shapes[k - 1], w)
            w = frames.to_world(shapes[k - 1], R[k - 1], t[k - 1])
            k -= 1
    return R, t


ANCHORS = ("smoother", "lsq", "longest", "nearest")
GRIPS = ("valves", "settle", "learned")
"""Where odometry reads grip from: the valve commands, :class:`mapping.contact_detect.SettleDetector`, or the
shipped :class:`mapping.contact_detect.LearnedDetector`."""
"""The odometry variants a run can select (``mapping explore/run --odometry``): the factor-graph
smoother of :mod:`mapping.smoother` (default) or one of the chaining anchor rules here."""


def imu_up(shapes: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """World 'up' measured by each unit's accelerometer, in its unit frame.

    Parameters
    ----------
    shapes : (T, U, 12, 3) float
        Unit shapes (they place the IMU strut in the unit frame: :func:`simdata.frames.imu_axes`).
    accel : (T, U, 3) float
        Accelerometer readings (specific force, sensor frame), m/s^2.

    Returns
    -------
    (T, U, 3) float
        Unit vectors; at rest the specific force points up, and the robot's own accelerations
        are a few mm/s^2.
    """
    from simdata.t6 import IMU_STRUT, STRUT_NAMES, STRUTS

    a, b = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
    S = np.asarray(shapes, dtype=float)
    x = S[..., b, :] - S[..., a, :]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    r = 0.5 * (S[..., a, :] + S[..., b, :])
    z = r.copy()
    z[..., 2] = 0.0  # away from the unit axis (z of the unit frame)
    z -= np.sum(z * x, axis=-1, keepdims=True) * x
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    f = np.asarray(accel, dtype=float)
    up = f[..., :1] * x + f[..., 1:2] * y + f[..., 2:3] * z
    return up / np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-9)


def run_odometry(shapes: np.ndarray, grip: np.ndarray, R0: np.ndarray, t0: np.ndarray, anchor: str = "longest",
                 contact_nodes=WAIST_NODES, up: np.ndarray | None = None, tilt_gain: float = 0.2) -> OdometryResult:
    """Dead-reckon the world poses of all units from shapes and grip states.

    Parameters
    ----------
    shapes : (T, U, 12, 3) float
        Unit shapes in their unit frames (:func:`simdata.frames.to_unit_frame`), m.
    grip : (T, U) bool
        Grip state (:func:`grip_from_valves`).
    R0 : (U, 3, 3) float
        Unit rotations at ``t = 0`` (unit frame -> world).
    t0 : (U, 3) float
        Unit origins at ``t = 0``, m.
    anchor : {"longest", "nearest"}
        Anchor rule (module docstring).
    contact_nodes : sequence of int or None
        Nodes of a gripping unit assumed not to slip (default: the six waist nodes, which carry
        the bumpers): its pose is refitted each step so they stay put while its shape changes.
        ``None`` holds the whole unit frame instead (exact only for rigid gripping units).
    up : (T, U, 3) float, optional
        ``anchor="lsq"`` only: each unit's measured up direction in its unit frame
        (:func:`imu_up`).  After each step the body is turned about its centroid by
        ``tilt_gain`` of the rotation that aligns the units' mean predicted up with the world's
        +z (a complementary filter: the accelerometer fixes pitch and roll, never yaw).
    tilt_gain : float
        Share of the tilt error corrected per step.

    Returns
    -------
    OdometryResult
    """
    shapes = np.asarray(shapes, dtype=float)
    grip = np.asarray(grip, dtype=bool)
    if shapes.ndim != 4 or shapes.shape[2:] != (12, 3):
        raise ValueError(f"shapes must be (T, U, 12, 3), got {shapes.shape}")
    T, U = shapes.shape[:2]
    if grip.shape != (T, U):
        raise ValueError(f"grip must be {(T, U)}, got {grip.shape}")
    if anchor not in ("longest", "nearest", "lsq"):
        raise ValueError(f"unknown anchor rule {anchor!r}; use 'lsq', 'longest' or 'nearest'")
    if anchor == "lsq":
        return _odometry_lsq(shapes, grip, R0, t0, contact_nodes, up, tilt_gain)
    if up is not None:
        raise ValueError("the IMU tilt correction is implemented for anchor='lsq' only")
    contact = None if contact_nodes is None else np.asarray(contact_nodes, dtype=np.int64)
    R = np.zeros((T, U, 3, 3))
    t = np.zeros((T, U, 3))
    R[0] = np.asarray(R0, dtype=float)
    t[0] = np.asarray(t0, dtype=float)
    anchors_out = np.full(T, -1, dtype=np.int64)
    held_out = np.zeros(T, dtype=bool)
    streak = grip[0].astype(np.int64)
    prev_anchor = int(np.argmax(streak)) if streak.any() else 0
    n_fallback = 0
    for k in range(1, T):
        held = grip[k] & grip[k - 1]
        streak = np.where(grip[k], streak + 1, 0)
        if held.any():
            cand = np.flatnonzero(held)
            best = cand[streak[cand] == streak[cand].max()]
            main = prev_anchor if prev_anchor in best else int(best[0])
            if anchor == "longest":
                fixed = [main]
                owner = np.full(U, main)
            else:
                fixed = [int(c) for c in cand]
                dist = np.abs(np.arange(U)[:, None] - cand[None, :])
                # nearest anchor; ties broken by the longer streak, then the lower index
                score = dist * (10 * (T + 1)) - streak[cand][None, :]
                owner = cand[np.argmin(score, axis=1)]
            held_out[k] = True
        else:
            main = prev_anchor
            fixed = [main]
            owner = np.full(U, main)
            n_fallback += 1
            logger.debug("odometry step %d: no unit grips at both t-1 and t; holding unit %d", k, main)
        anchors = {}
        for a in fixed:
            if contact_nodes is None:
                anchors[a] = (R[k - 1, a], t[k - 1, a])
            else:  # its wall-touching nodes stay where they were; the unit may deform around them
                prev = frames.to_world(shapes[k - 1, a][contact], R[k - 1, a], t[k - 1, a])
                anchors[a] = rigid_fit(shapes[k, a][contact], prev)
        R[k], t[k] = chain_poses(shapes[k], anchors, owner)
        anchors_out[k] = main
        prev_anchor = main
    if n_fallback:
        logger.info("odometry: %d of %d steps had no continuously gripping unit (held the previous anchor)",
                    n_fallback, T - 1)
    nodes = frames.to_world(shapes, R, t)
    return OdometryResult(R=R, t=t, nodes=nodes, anchor=anchors_out, held=held_out)


def _tilt_correction(R: np.ndarray, up: np.ndarray, gain: float) -> np.ndarray:
    """Rotation (3, 3) turning the units' mean world up (R_u up_u) by ``gain`` of the way onto +z."""
    m = np.einsum("uij,uj->i", R, up)
    m /= max(np.linalg.norm(m), 1e-12)
    axis = np.cross(m, [0.0, 0.0, 1.0])
    sin = np.linalg.norm(axis)
    if sin < 1e-12:
        return np.eye(3)
    angle = gain * np.arctan2(sin, m[2])
    k = axis / sin
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _odometry_lsq(shapes, grip, R0, t0, contact_nodes, up=None, tilt_gain=0.2) -> OdometryResult:
    """Least-squares no-slip odometry: one rigid motion of the whole body per step.

    The unit shapes fix the body's configuration up to a rigid motion (the chain through the
    joint triangles is exact); that motion is the Kabsch fit that keeps the contact nodes of all
    units gripping at both steps where they were.  Slip of one gripper is averaged with the
    others instead of being inherited whole at an anchor hand-over.  With no gripping unit the
    body keeps the previous step's motion of its centroid frame (zero velocity).
    """
    T, U = shapes.shape[:2]
    contact = np.arange(12) if contact_nodes is None else np.asarray(contact_nodes, dtype=np.int64)
    Rl, tl = local_chain(shapes)  # the body's configuration at every step, in unit 0's frame
    local = frames.to_world(shapes, Rl, tl)
    R = np.zeros((T, U, 3, 3))
    t = np.zeros((T, U, 3))
    R[0], t[0] = np.asarray(R0, dtype=float), np.asarray(t0, dtype=float)
    world_prev = frames.to_world(shapes[0], R[0], t[0])
    anchors_out = np.full(T, -1, dtype=np.int64)
    held_out = np.zeros(T, dtype=bool)
    for k in range(1, T):
        held = grip[k] & grip[k - 1]
        units = np.flatnonzero(held) if held.any() else np.arange(U)
        G, g = rigid_fit(local[k][units][:, contact].reshape(-1, 3), world_prev[units][:, contact].reshape(-1, 3))
        R[k] = G @ Rl[k]
        t[k] = tl[k] @ G.T + g
        if up is not None:  # accelerometer: turn the body about its centroid toward the measured tilt
            C = _tilt_correction(R[k], up[k], tilt_gain)
            c = t[k].mean(axis=0)
            R[k] = C @ R[k]
            t[k] = (t[k] - c) @ C.T + c
        world_prev = frames.to_world(shapes[k], R[k], t[k])
        held_out[k] = bool(held.any())
        anchors_out[k] = int(units[0])
    nodes = frames.to_world(shapes, R, t)
    return OdometryResult(R=R, t=t, nodes=nodes, anchor=anchors_out, held=held_out)


def local_chain(shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of every unit with unit 0 at the identity, for all steps at once: ``(T, U, 3, 3)``, ``(T, U, 3)``.

    Unit k+1 is the rigid fit of its bottom-triangle shape nodes onto unit k's top nodes (exact
    for consistent shapes), as in :func:`chain_poses`, batched over time.  ``shapes``: ``(T, U, 12, 3)
    float``, each unit's nodes in its own frame, m.
    """
    T, U = shapes.shape[:2]
    R = np.zeros((T, U, 3, 3))
    t = np.zeros((T, U, 3))
    R[:, 0] = np.eye(3)
    w = shapes[:, 0]
    for k in range(1, U):
        R[:, k], t[:, k] = frames.rigid_fit(shapes[:, k][:, _BOTTOM], w[:, _TOP])
        w = frames.to_world(shapes[:, k], R[:, k], t[:, k])
    return R, t


def robot_centroid(nodes: np.ndarray) -> np.ndarray:
    """Centroid of all nodes of all units per step: ``(T, U, 12, 3)`` -> ``(T, 3)``, m."""
    return np.asarray(nodes, dtype=float).mean(axis=(-3, -2))


def unit_centroids(nodes: np.ndarray) -> np.ndarray:
    """Node centroid of every unit: ``(T, U, 12, 3)`` -> ``(T, U, 3)``, m."""
    return np.asarray(nodes, dtype=float).mean(axis=-2)
