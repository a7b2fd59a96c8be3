"""Contact surface estimate: where gripping units touch the wall, as an oriented point cloud.

A gripping unit presses its outermost nodes against the wall.  From the world nodes of the
gripping units (odometry output, :func:`mapping.odometry.run_odometry`) each *contact node*
(default the six waist nodes A1^2, B1^2, C1^2, A2^1, B2^1, C2^1, which sit 70 mm from the axis
at rest against 46 mm for the end-triangle nodes) gives one wall point:

- the unit's axis is the z axis of its unit frame through its node centroid
  (:func:`simdata.frames.unit_pose`);
- the radial direction ``u`` of a node is its offset from the axis, perpendicular to the axis;
- the wall point is the node moved outward by its *reach* along ``u``: the tip-sphere radius,
  or for bumper nodes the bumper offset plus the bumper radius
  (:func:`node_reach` from :class:`simdata.robot.RobotConfig`);
- its normal is ``-u``: pointing into the passage, toward the body axis (the orientation
  Poisson reconstruction expects in :mod:`mapping.reconstruct`).

With ``per_episode=True`` (default) a unit contributes one point per node per *grip episode*
(maximal run of consecutive gripping steps): the mean over the episode of the per-step wall
points, so a long grip does not weigh more than a short one.  :func:`oracle_contacts` packages
true contact points (e.g. MuJoCo contacts) the same way, orienting their normals toward a body
axis polyline.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Sequence

import numpy as np

from simdata import frames, t6
from simdata.t6 import WAIST, WAIST_NAMES as WAIST_NODES  # noqa: F401  (re-exported; the node sets live in t6)

logger = logging.getLogger(__name__)


@dataclasses.dataclass(eq=False)
class ContactCloud:
    """An oriented contact point cloud.

    Attributes
    ----------
    points : (N, 3) float
        Wall points in the world, m.
    normals : (N, 3) float
        Unit normals pointing into the passage (toward the body axis).
    step : (N,) int
        Time step of each point (middle step of its grip episode; -1 if unknown).
    unit : (N,) int
        Unit of each point (-1 if unknown).
    node : (N,) int
        Node index of each point (-1 if unknown).
    """

    points: np.ndarray
    normals: np.ndarray
    step: np.ndarray
    unit: np.ndarray
    node: np.ndarray

    def __len__(self) -> int:
        return int(len(self.points))

    @classmethod
    def empty(cls) -> "ContactCloud":
        """A cloud with no points."""
        z = np.zeros((0, 3))
        i = np.zeros(0, dtype=np.int64)
        return cls(z, z.copy(), i, i.copy(), i.copy())

    @classmethod
    def concatenate(cls, clouds: Sequence["ContactCloud"]) -> "ContactCloud":
        """Join several clouds."""
        clouds = [c for c in clouds if len(c)]
        if not clouds:
            return cls.empty()
        return cls(*(np.concatenate([getattr(c, f.name) for c in clouds])
                     for f in dataclasses.fields(cls)))

    def subset(self, mask: np.ndarray) -> "ContactCloud":
        """The points selected by a boolean mask or index array."""
        return ContactCloud(self.points[mask], self.normals[mask], self.step[mask], self.unit[mask], self.node[mask])

    def with_noise(self, sigma: float, seed: int = 0) -> "ContactCloud":
        """A copy with isotropic Gaussian noise of standard deviation ``sigma`` (m) on the points."""
        rng = np.random.default_rng(seed)
        return ContactCloud(self.points + rng.normal(0.0, sigma, self.points.shape), self.normals.copy(),
                            self.step.copy(), self.unit.copy(), self.node.copy())


def node_reach(config=None) -> np.ndarray:
    """How far beyond each node the robot's surface reaches, ``(12,) float``, m.

    Tip nodes: ``tip_radius``; bumper nodes: ``bumper_offset + bumper_radius`` (``bumper_offset``
    is 0 where the config has none).

    Parameters
    ----------
    config : simdata.robot.RobotConfig, optional
        Default ``RobotConfig()``.
    """
    if config is None:
        from simdata.robot import RobotConfig

        config = RobotConfig()
    reach = np.full(t6.N_NODES, float(config.tip_radius))
    bump = float(getattr(config, "bumper_offset", 0.0)) + float(config.bumper_radius)
    for name in config.bumper_nodes:
        reach[t6.NODE_INDEX[name]] = bump
    return reach


def _episodes(g: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of True in a (T,) bool array."""
    d = np.diff(np.concatenate([[0], g.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def contacts_from_nodes(nodes: np.ndarray, grip: np.ndarray, contact_nodes: Sequence[int] = WAIST,
                        reach: np.ndarray | float | None = None, per_episode: bool = True,
                        min_steps: int = 1) -> ContactCloud:
    """Wall points from the world nodes of gripping units.

    Parameters
    ----------
    nodes : (T, U, 12, 3) float
        World nodes (odometry or truth), m.
    grip : (T, U) bool
        Grip state.
    contact_nodes : sequence of int
        Node indices that touch the wall (default :data:`WAIST`).
    reach : (12,) float or float, optional
        Outward offset of each node to the robot's surface, m (default :func:`node_reach`).
    per_episode : bool
        One point per node and grip episode (mean over the episode) instead of one per step.
    min_steps : int
        Ignore grip episodes shorter than this many steps.

    Returns
    -------
    ContactCloud
    """
    nodes = np.asarray(nodes, dtype=float)
    grip = np.asarray(grip, dtype=bool)
    T, U = grip.shape
    if nodes.shape[:2] != (T, U):
        raise ValueError(f"nodes {nodes.shape} and grip {grip.shape} disagree")
    reach = node_reach() if reach is None else np.broadcast_to(np.asarray(reach, dtype=float), (t6.N_NODES,))
    cn = np.asarray(contact_nodes, dtype=np.int64)
    R, c = frames.unit_pose(nodes)  # (T, U, 3, 3), (T, U, 3)
    axis = R[..., :, 2]  # unit z in the world
    rel = nodes[:, :, cn] - c[:, :, None, :]
    radial = rel - np.sum(rel * axis[:, :, None, :], axis=-1, keepdims=True) * axis[:, :, None, :]
    u = radial / np.maximum(np.linalg.norm(radial, axis=-1, keepdims=True), 1e-12)
    wall = nodes[:, :, cn] + reach[cn][None, None, :, None] * u  # (T, U, k, 3)
    pts, nrm, st, un, nd = [], [], [], [], []
    for k in range(U):
        if per_episode:
            for a, b in _episodes(grip[:, k]):
                if b - a < min_steps:
                    continue
                p = wall[a:b, k].mean(axis=0)
                n = -u[a:b, k].mean(axis=0)
                pts.append(p)
                nrm.append(n)
                st.append(np.full(len(cn), (a + b - 1) // 2))
                un.append(np.full(len(cn), k))
                nd.append(cn)
        else:
            idx = np.flatnonzero(grip[:, k])
            if len(idx) < min_steps:
                continue
            pts.append(wall[idx, k].reshape(-1, 3))
            nrm.append(-u[idx, k].reshape(-1, 3))
            st.append(np.repeat(idx, len(cn)))
            un.append(np.full(len(idx) * len(cn), k))
            nd.append(np.tile(cn, len(idx)))
    if not pts:
        logger.warning("contacts_from_nodes: no gripping unit, empty contact cloud")
        return ContactCloud.empty()
    normals = np.concatenate(nrm)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return ContactCloud(np.concatenate(pts), normals, np.concatenate(st).astype(np.int64),
                        np.concatenate(un).astype(np.int64), np.concatenate(nd).astype(np.int64))


def axis_normals(points: np.ndarray, axis_points: np.ndarray) -> np.ndarray:
    """Unit directions from points toward a body-axis polyline, perpendicular to it.

    Parameters
    ----------
    points : (N, 3) float
    axis_points : (m, 3) float
        Body axis / centre-line estimate (e.g. smoothed unit centroids), m >= 2.

    Returns
    -------
    (N, 3) float
        Unit normals pointing from each point toward the axis (into the passage).
    """
    from .metrics import project_to_centerline

    p = np.asarray(points, dtype=float)
    a = np.asarray(axis_points, dtype=float)
    proj = project_to_centerline(p, a)
    tang = a[proj.segment + 1] - a[proj.segment]
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    d = proj.foot - p
    d -= np.sum(d * tang, axis=1, keepdims=True) * tang
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def oracle_contacts(points: np.ndarray, normals: np.ndarray | None = None, axis_points: np.ndarray | None = None,
                    step: np.ndarray | None = None, unit: np.ndarray | None = None) -> ContactCloud:
    """Package true contact points (e.g. MuJoCo wall contacts) as a :class:`ContactCloud`.

    Parameters
    ----------
    points : (N, 3) float
        Contact positions, m.
    normals : (N, 3) float, optional
        Contact normals of either sign; flipped to point toward ``axis_points`` if given.  If
        omitted, the normals are :func:`axis_normals` (``axis_points`` then required).
    axis_points : (m, 3) float, optional
        Body-axis polyline used to orient the normals.
    step, unit : (N,) int, optional
        Time step and unit of each contact (default -1).

    Returns
    -------
    ContactCloud
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    n_pts = len(p)
    if normals is None:
        if axis_points is None:
            raise ValueError("oracle_contacts needs normals or axis_points")
        nrm = axis_normals(p, axis_points)
    else:
        nrm = np.asarray(normals, dtype=float).reshape(-1, 3)
        nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        if axis_points is not None and n_pts:
            flip = np.sum(nrm * axis_normals(p, axis_points), axis=1) < 0.0
            nrm[flip] *= -1.0
    neg = np.full(n_pts, -1, dtype=np.int64)
    return ContactCloud(p, nrm, neg.copy() if step is None else np.asarray(step, dtype=np.int64),
                        neg.copy() if unit is None else np.asarray(unit, dtype=np.int64), neg.copy())
