"""Procedural worlds for the inchworm robot: truth surface, collision tiles, centre-line, radius.

A :class:`World` is the single home of one passage: the true wall surface as a
``trimesh.Trimesh`` (normals pointing into the passage), the MuJoCo collision geometry that
reproduces that surface exactly, the centre-line with its arc length and rotation-minimising
frames, and the local radius (half-spacing between walls, or mean tube radius) used for scoring.
Everything is in SI units (metres).  Random worlds take an integer ``seed`` and draw from
``numpy.random.default_rng(seed)`` only, so the same seed always gives identical arrays.

Collision geometry (``docs/robot.md``): MuJoCo meshes collide as their convex hulls,
so a tube wall is decomposed into one thin convex prism per surface quad, extruded
:data:`TILE_THICKNESS` (20 mm) *outward* from the passage.  The inner face of each prism is the
quad itself and the truth mesh triangulates every quad along the diagonal that lies on the prism's
convex hull, so MuJoCo contacts lie on the truth surface (sub-0.1 mm).  Plane walls are boxes whose
inner faces are the truth surface.

Public API (names kept stable)
------------------------------
World
    Dataclass: ``name``, ``params``, ``seed``, ``kind`` (``"open"`` walls on a floor or
    ``"tube"``), ``mesh``, ``centerline`` ``(n, 3)``, ``arclength`` ``(n,)``, ``radius`` ``(n,)``,
    ``tangents``/``normals``/``binormals`` ``(n, 3)``, ``rings`` ``(n, m)`` (tubes), ``floor_z``,
    ``wall_height``, ``tiles``; methods ``add_to_spec(spec, ...)``, ``start_pose(s=None)``,
    ``pose_at(s)``, ``nearest_centerline(points)``, ``radius_at(s)``, ``wall_distance(points)``,
    ``contains(points)``, ``truth_mesh(include_floor=True)``, ``to_dict()``; properties
    ``length``, ``n_tiles``, ``has_floor``.
Tiles
    Collision tiles of a world: convex prisms ``(k, 8, 3)`` and/or boxes.
StartPose
    ``(position (3,), heading (3,), up (3,), s)`` -- where the robot's rear end goes.
CenterlineQuery
    ``(s, radius, distance, foot, segment, inside_span)`` per queried point.
WORLDS
    ``dict`` name -> factory ``factory(seed=0, **params) -> World`` for ``walls``, ``channel``,
    ``bend`` (alias of ``channel``), ``vertical``, ``pipe``, ``cave``.
RANDOM_WORLDS
    ``("pipe", "cave")``: the worlds whose geometry always depends on the seed (walls and channels
    do with ``variation > 0``: :func:`seed_matters`).
make_world(name, seed=0, **params) -> World
    Build a registered world; ``ValueError`` on unknown names, unknown or out-of-range params.
world_from_dict(d) -> World
    Rebuild a world from :meth:`World.to_dict` output.
default_params(name) -> dict
    The default parameters of a registered world.
sample_params(name, rng, length) -> dict; preset(name, length) -> (factory name, params)
world_rng(seed) -> Generator; seed_matters(name, params) -> bool
    Randomised dataset parameters and exploration presets of each world (``DATA_WORLDS``,
    ``EXPLORE_WORLDS``): a new world type is added here, in one module.
wall_geom_ids(model, prefix=WALL_PREFIX) -> (k,) int
    Ids of the compiled geoms whose names start with ``prefix``.
make_walls, make_channel, make_bend, make_vertical, make_pipe, make_cave
    The factories themselves.
WorldError
    Raised where a world's parameters admit no valid geometry.
WALL_PREFIX, FLOOR_NAME, WALL_CLASS, WALL_GROUP, TILE_THICKNESS, DEFAULT_FRICTION,
DEFAULT_SOLREF, DEFAULT_SOLIMP, DEFAULT_START_S, WORLDS_VERSION
    Constants.

Conventions
-----------
- Open worlds (``walls``, ``channel``/``bend``) stand on a floor at ``z = 0``; their centre-line
  runs at ``axis_height`` (default half the spacing) midway between the walls, ``radius`` is the
  half-spacing and ``normals`` is world up.
- Tube worlds (``vertical``, ``pipe``, ``cave``) have vertex ``j`` of ring ``i`` at
  ``centerline[i] + rings[i, j] * (cos(t_j) normals[i] + sin(t_j) binormals[i])`` with
  ``t_j = 2 pi j / m``; frames are rotation minimising (double reflection), tubes are open at
  both ends.  ``vertical`` also has a floor at ``z = 0`` closing the bottom.
- The robot enters at arc length 0 heading along ``tangents[0]``: +x for all horizontal worlds,
  +z for ``vertical``.  ``pipe``, ``cave`` and ``channel`` start with a straight horizontal ``lead_in``
  (default 0.75 m: the robot, 0.72 m long when extended, starts straight inside it).
- Default tile counts: walls 2 boxes, channel 62 boxes, vertical 1400 prisms, pipe and cave 1876
  prisms (67 x 28).  Measured on 2 CPU cores: build 5 ms, ``add_to_spec`` 30 ms and compile
  ~0.1 s for 1876 prisms; MuJoCo contacts lie within 0.02 mm of :attr:`World.mesh`.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import logging
import math
from typing import Any, Callable, NamedTuple

import mujoco
import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator
from scipy.spatial import cKDTree

logger = logging.getLogger(__name__)

WORLDS_VERSION = 1
"""Bumped whenever a factory would produce different geometry for the same name, seed and params."""
WALL_PREFIX = "wall_"
"""Name prefix of every wall geom (and ``<prefix>mesh`` for the tile mesh assets)."""
FLOOR_NAME = "floor"
"""Name of the floor geom added by :meth:`World.add_to_spec` where the world has a floor."""
WALL_CLASS = "wall"
"""MjSpec default class the wall and floor geoms are created in."""
WALL_GROUP = 3
"""Geom group of walls and floor (toggle in the viewer; filter in builders)."""
TILE_THICKNESS = 0.02
"""Outward extrusion of every collision tile, m (notes: >= 20 mm stops fast struts tunnelling)."""
DEFAULT_FRICTION = (1.0, 0.005, 0.0001)
"""Wall geom friction (sliding, torsional, rolling); MuJoCo combines it with the robot's by max."""
DEFAULT_SOLREF = (0.004, 1.0)
"""Wall contact solref (time constant, damping ratio)."""
DEFAULT_SOLIMP = (0.9, 0.95, 0.001)
"""Wall contact solimp."""
DEFAULT_START_S = 0.05
"""Default arc length of :meth:`World.start_pose`, m (50 mm inside the entrance)."""



class WorldError(RuntimeError):
    """A world's parameters admit no valid geometry (e.g. no self-avoiding centre-line)."""


_UP = np.array([0.0, 0.0, 1.0])
_DEFAULT_RGBA = (0.62, 0.60, 0.56, 0.35)
_FLOOR_RGBA = (0.45, 0.45, 0.45, 1.0)


# ----------------------------------------------------------------------------- small helpers


def _unit(v: np.ndarray) -> np.ndarray:
    """Normalise the last axis of ``v`` (``(..., 3) float``)."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0.0, n, 1.0)


def _smootherstep(x: np.ndarray) -> np.ndarray:
    """C2 ramp from 0 (x <= 0) to 1 (x >= 1)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _check_range(name: str, value: Any, lo: float, hi: float) -> float:
    """Return ``float(value)`` or raise ``ValueError`` unless ``lo <= value <= hi``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name!r} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < lo or v > hi:
        raise ValueError(f"parameter {name!r} = {value!r} is outside the valid range [{lo}, {hi}]")
    return v


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    """Return ``int(value)`` or raise ``ValueError`` unless it is an integer in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"parameter {name!r} must be an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"parameter {name!r} = {value!r} is outside the valid range [{lo}, {hi}]")
    return int(value)


def _check_seed(seed: Any) -> int:
    """Return the seed as ``int`` or raise ``ValueError`` (seeds are non-negative integers)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _n_segments(length: float, ds: float) -> int:
    """Number of equal centre-line segments of about ``ds`` over ``length``."""
    return max(1, int(round(length / ds)))


def project_to_polyline(points: np.ndarray, polyline: np.ndarray, arclength: np.ndarray | None = None, k: int = 8,
                        tree: cKDTree | None = None):
    """Nearest point of a polyline for each query point: the suite's one centre-line projection.

    Candidates are the segments adjacent to the ``k`` nearest vertices (exact unless the polyline
    folds back within a few vertex spacings of the point).

    Parameters
    ----------
    points : (m, 3) float
    polyline : (n, 3) float
        Vertices, n >= 2.
    arclength : (n,) float, optional
        Arc length of the vertices (default: cumulative chord length from 0).
    k : int
    tree : scipy.spatial.cKDTree, optional
        A tree over ``polyline`` to reuse.

    Returns
    -------
    s : (m,) float
        Arc length of the foot, clamped to the polyline.
    distance : (m,) float
    foot : (m, 3) float
    segment : (m,) int
        Index i of the segment i -> i + 1 holding the foot.
    u : (m,) float
        Unclamped position along that segment (< 0 or > 1 beyond the polyline's ends).
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    c = np.asarray(polyline, dtype=float)
    if len(c) < 2:
        raise ValueError("a polyline needs at least 2 points")
    if arclength is None:
        arclength = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    arclength = np.asarray(arclength, dtype=float)
    nseg = len(c) - 1
    kk = min(k, len(c))
    _, idx = (tree if tree is not None else cKDTree(c)).query(p, k=kk)
    idx = np.asarray(idx).reshape(len(p), kk)
    cand = np.concatenate([idx - 1, idx], axis=1).clip(0, nseg - 1)
    a = c[cand]
    d = c[cand + 1] - a
    dd = np.maximum(np.sum(d * d, axis=-1), 1e-300)
    u_raw = np.sum((p[:, None, :] - a) * d, axis=-1) / dd
    u = np.clip(u_raw, 0.0, 1.0)
    foot = a + u[..., None] * d
    dist = np.linalg.norm(p[:, None, :] - foot, axis=-1)
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(p))
    seg = cand[rows, best]
    s = arclength[seg] + u[rows, best] * (arclength[seg + 1] - arclength[seg])
    return s, dist[rows, best], foot[rows, best], seg, u_raw[rows, best]


def _rmf(points: np.ndarray, tangents: np.ndarray, n0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-minimising frames along a polyline (double reflection, Wang et al. 2008).

    Parameters
    ----------
    points : (n, 3) float
        Centre-line points.
    tangents : (n, 3) float
        Unit tangents at the points.
    n0 : (3,) float
        Initial normal hint; it is projected perpendicular to ``tangents[0]``.

    Returns
    -------
    normals, binormals : (n, 3) float
        Unit normals and binormals (``binormal = tangent x normal``).
    """
    n = len(points)
    normals = np.empty((n, 3))
    r = n0 - np.dot(n0, tangents[0]) * tangents[0]
    normals[0] = r / np.linalg.norm(r)
    for i in range(n - 1):
        v1 = points[i + 1] - points[i]
        c1 = float(v1 @ v1)
        r_l = normals[i] - (2.0 / c1) * float(v1 @ normals[i]) * v1
        t_l = tangents[i] - (2.0 / c1) * float(v1 @ tangents[i]) * v1
        v2 = tangents[i + 1] - t_l
        c2 = float(v2 @ v2)
        r_next = r_l - (2.0 / c2) * float(v2 @ r_l) * v2 if c2 > 1e-18 else r_l
        r_next = r_next - float(r_next @ tangents[i + 1]) * tangents[i + 1]
        normals[i + 1] = r_next / np.linalg.norm(r_next)
    binormals = np.cross(tangents, normals)
    return normals, binormals


def _initial_normal(t0: np.ndarray) -> np.ndarray:
    """Frame normal hint at the entrance: world up, or +x where the passage starts vertical."""
    return _UP.copy() if abs(float(t0 @ _UP)) < 0.9 else np.array([1.0, 0.0, 0.0])


def _self_clearance_ok(points: np.ndarray, s: np.ndarray, rmax: np.ndarray, margin: float = 0.05,
                       min_sep: float = 0.45) -> bool:
    """True unless two centre-line points far apart in arc length come closer than their radii.

    Parameters
    ----------
    points : (n, 3) float
        Centre-line points.
    s : (n,) float
        Their arc lengths.
    rmax : (n,) float
        Largest wall radius of each ring.
    margin : float
        Extra clearance required between the two walls, m.
    min_sep : float
        Pairs closer than this in arc length are neighbours and are not checked, m.
    """
    reach = 2.0 * float(rmax.max()) + margin
    pairs = cKDTree(points).query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return True
    i, j = pairs[:, 0], pairs[:, 1]
    far = np.abs(s[i] - s[j]) > min_sep
    d = np.linalg.norm(points[i] - points[j], axis=1)
    return not np.any(far & (d < rmax[i] + rmax[j] + margin))


# ----------------------------------------------------------------------------- data classes


class StartPose(NamedTuple):
    """Where the robot starts.

    Attributes
    ----------
    position : (3,) float
        Centre-line point for the robot's rear end (its axis passes through it), m.
    heading : (3,) float
        Unit centre-line tangent: the robot's axis, pointing into the passage.
    up : (3,) float
        Unit roll reference perpendicular to ``heading`` (world up projected, or the frame normal
        where the passage is vertical).
    s : float
        Arc length of ``position`` along the centre-line, m.
    """

    position: np.ndarray
    heading: np.ndarray
    up: np.ndarray
    s: float


class CenterlineQuery(NamedTuple):
    """Nearest centre-line point of each query point.

    Attributes
    ----------
    s : (m,) float
        Arc length of the nearest centre-line point, clamped to ``[0, length]``, m.
    radius : (m,) float
        Local radius (half-spacing or mean tube radius) at ``s``, m.
    distance : (m,) float
        Distance from the point to the centre-line, m.
    foot : (m, 3) float
        The nearest centre-line point.
    segment : (m,) int
        Index ``i`` of the centre-line segment ``i -> i + 1`` holding ``foot``.
    inside_span : (m,) bool
        False where the point lies beyond either end of the centre-line.
    """

    s: np.ndarray
    radius: np.ndarray
    distance: np.ndarray
    foot: np.ndarray
    segment: np.ndarray
    inside_span: np.ndarray


@dataclasses.dataclass(eq=False)
class Tiles:
    """Collision tiles of a world.

    Attributes
    ----------
    prisms : (k, 8, 3) float
        Convex prism tiles: vertices 0-3 are the inner surface quad (on the truth surface),
        4-7 the same vertices moved :data:`TILE_THICKNESS` outward.  ``(0, 8, 3)`` if none.
    box_pos : (b, 3) float
        Box tile centres.
    box_quat : (b, 4) float
        Box orientations (w, x, y, z): local x along the wall, local z up; the inner face
        (local +-y, towards the passage) is the truth surface.
    box_size : (b, 3) float
        Box half-sizes (half length, half :data:`TILE_THICKNESS`, half wall height).
    """

    prisms: np.ndarray
    box_pos: np.ndarray
    box_quat: np.ndarray
    box_size: np.ndarray

    @property
    def n(self) -> int:
        """Total number of tiles (prisms plus boxes)."""
        return int(len(self.prisms) + len(self.box_pos))

    @staticmethod
    def empty_boxes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Empty ``(0, 3)``, ``(0, 4)``, ``(0, 3)`` box arrays."""
        return np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3))


@dataclasses.dataclass(eq=False)
class World:
    """One procedural passage: truth surface, collision tiles, centre-line and radius.

    Attributes
    ----------
    name : str
        Registered world name (key of :data:`WORLDS`).
    params : dict
        Fully resolved, JSON-serialisable parameters (defaults filled in).
    seed : int
        Seed the world was generated from (ignored by deterministic worlds, but recorded).
    kind : str
        ``"open"`` (walls standing on a floor, open at the top) or ``"tube"``.
    mesh : trimesh.Trimesh
        True wall surface (walls only, no floor), face normals pointing into the passage.
    centerline : (n, 3) float
        Centre-line points, m, equally spaced in arc length.
    arclength : (n,) float
        Arc length of each centre-line point, from 0 at the entrance, m.
    radius : (n,) float
        Local radius for scoring: half-spacing (open worlds) or mean ring radius (tubes), m.
    tangents, normals, binormals : (n, 3) float
        Rotation-minimising unit frames (open worlds: ``normals`` is world up).
    rings : (n, m) float or None
        Tube wall radius of vertex ``j`` of ring ``i`` (``None`` for open worlds), m.
    floor_z : float or None
        Height of the floor plane, or ``None`` where the world has no floor.
    wall_height : float or None
        Height of open-world walls above the floor, m (``None`` for tubes).
    tiles : Tiles
        The collision decomposition that :meth:`add_to_spec` adds.
    """

    name: str
    params: dict
    seed: int
    kind: str
    mesh: trimesh.Trimesh
    centerline: np.ndarray
    arclength: np.ndarray
    radius: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    binormals: np.ndarray
    rings: np.ndarray | None
    floor_z: float | None
    wall_height: float | None
    tiles: Tiles
    _tree: cKDTree | None = dataclasses.field(default=None, init=False, repr=False)

    # ------------------------------------------------------------------ basic properties

    @property
    def length(self) -> float:
        """Centre-line length, m."""
        return float(self.arclength[-1])

    @property
    def n_tiles(self) -> int:
        """Number of collision tiles (wall geoms, floor excluded)."""
        return self.tiles.n

    @property
    def has_floor(self) -> bool:
        """Whether :meth:`add_to_spec` adds a floor plane."""
        return self.floor_z is not None

    @property
    def n_around(self) -> int:
        """Vertices per tube ring (0 for open worlds)."""
        return 0 if self.rings is None else int(self.rings.shape[1])

    # ------------------------------------------------------------------ centre-line queries

    def radius_at(self, s: np.ndarray | float) -> np.ndarray:
        """Local radius at arc lengths ``s`` (``(m,) float`` or scalar), linear interpolation, m."""
        return np.interp(s, self.arclength, self.radius)

    def pose_at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centre-line point and frame at arc lengths ``s``.

        Parameters
        ----------
        s : (m,) float or float
            Arc lengths, clamped to ``[0, length]``.

        Returns
        -------
        position, tangent, normal, binormal : (m, 3) float (or (3,) for scalar ``s``)
            Linearly interpolated and re-orthonormalised.
        """
        scalar = np.ndim(s) == 0
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        i = np.clip(np.searchsorted(self.arclength, s, side="right") - 1, 0, len(self.arclength) - 2)
        w = ((s - self.arclength[i]) / (self.arclength[i + 1] - self.arclength[i]))[:, None]
        pos = (1 - w) * self.centerline[i] + w * self.centerline[i + 1]
        t = _unit((1 - w) * self.tangents[i] + w * self.tangents[i + 1])
        nrm = (1 - w) * self.normals[i] + w * self.normals[i + 1]
        nrm = _unit(nrm - np.sum(nrm * t, axis=1, keepdims=True) * t)
        b = np.cross(t, nrm)
        if scalar:
            return pos[0], t[0], nrm[0], b[0]
        return pos, t, nrm, b

    def start_pose(self, s: float | None = None) -> StartPose:
        """Start pose of the robot's rear end at the passage entrance.

        Parameters
        ----------
        s : float, optional
            Arc length of the rear end, m; default ``params['start_s']`` if present, else
            :data:`DEFAULT_START_S`.

        Returns
        -------
        StartPose
            Position (3,), unit heading (3,) along the centre-line, unit up (3,), and ``s``.
        """
        if s is None:
            s = float(self.params.get("start_s", DEFAULT_START_S))
        s = float(np.clip(s, 0.0, self.length))
        pos, t, nrm, _ = self.pose_at(s)
        up = _UP - float(_UP @ t) * t
        up = _unit(up) if np.linalg.norm(up) > 0.1 else nrm
        return StartPose(position=pos, heading=t, up=up, s=s)

    def _kdtree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.centerline)
        return self._tree

    def nearest_centerline(self, points: np.ndarray) -> CenterlineQuery:
        """Project points onto the centre-line polyline.

        Parameters
        ----------
        points : (m, 3) float
            Query points, m.

        Returns
        -------
        CenterlineQuery
            Arc length ``s`` (m,), local ``radius`` (m,), ``distance`` (m,) to the centre-line,
            ``foot`` (m, 3), ``segment`` (m,) int, ``inside_span`` (m,) bool.
        """
        s, dist, foot, seg, ur = project_to_polyline(points, self.centerline, self.arclength, k=6,
                                                     tree=self._kdtree())
        nseg = len(self.centerline) - 1
        inside = ~(((seg == 0) & (ur < 0.0)) | ((seg == nseg - 1) & (ur > 1.0)))
        return CenterlineQuery(s=s, radius=self.radius_at(s), distance=dist, foot=foot, segment=seg,
                               inside_span=inside)

    def wall_distance(self, points: np.ndarray, floor: bool = True) -> np.ndarray:
        """Distance from points to the wall within their cross-section, positive inside.

        Open worlds: ``min(half_spacing - |lateral offset|, z - floor_z)`` (``floor=False``: the
        lateral term only).  Tubes: the wall radius
        of the (piecewise planar) cross-section in the point's direction minus the point's distance
        from the centre-line.  Exact on straight sections; first order in ``radius / bend radius``
        elsewhere.

        Parameters
        ----------
        points : (m, 3) float
            Query points, m.
        floor : bool
            Open worlds: count the floor as a wall.

        Returns
        -------
        (m,) float
            Signed distance-ish to the wall, m (negative outside the wall).
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        q = self.nearest_centerline(p)
        rel = p - q.foot
        _, t, nrm, b = self.pose_at(q.s)
        if self.kind == "open":
            lateral = _unit(np.cross(_UP, t))
            d = q.radius - np.abs(np.sum(rel * lateral, axis=1))
            return np.minimum(d, p[:, 2] - float(self.floor_z)) if floor else d
        x = np.sum(rel * nrm, axis=1)
        y = np.sum(rel * b, axis=1)
        rho = np.hypot(x, y)
        ang = np.mod(np.arctan2(y, x), 2.0 * np.pi)
        m = self.n_around
        dth = 2.0 * np.pi / m
        j = np.floor(ang / dth).astype(int) % m
        j1 = (j + 1) % m
        i = q.segment
        w = (q.s - self.arclength[i]) / (self.arclength[i + 1] - self.arclength[i])
        r_wall = np.zeros(len(p))
        ux, uy = np.cos(ang), np.sin(ang)
        for ring, wt in ((i, 1.0 - w), (i + 1, w)):
            r0 = self.rings[ring, j]
            r1 = self.rings[ring, j1]
            p0 = np.stack([r0 * np.cos(j * dth), r0 * np.sin(j * dth)], axis=1)
            p1 = np.stack([r1 * np.cos((j + 1) * dth), r1 * np.sin((j + 1) * dth)], axis=1)
            e = p1 - p0
            num = p0[:, 0] * e[:, 1] - p0[:, 1] * e[:, 0]
            den = ux * e[:, 1] - uy * e[:, 0]
            r_wall += wt * num / den
        return r_wall - rho

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether points lie inside the passage, between its two ends.

        Parameters
        ----------
        points : (m, 3) float
            Query points, m.

        Returns
        -------
        (m,) bool
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        inside = (self.wall_distance(p) > 0.0) & self.nearest_centerline(p).inside_span
        if self.kind == "open":
            inside &= p[:, 2] < float(self.floor_z) + float(self.wall_height)
        return inside

    # ------------------------------------------------------------------ meshes

    def truth_mesh(self, include_floor: bool = True) -> trimesh.Trimesh:
        """Truth surface for mapping scores, optionally with the floor the robot can touch.

        The floor part covers only the passage footprint: the strip between the walls of an open
        world, or the disc closing the bottom of the vertical pipe.

        Parameters
        ----------
        include_floor : bool
            Add the floor patch where the world has a floor.

        Returns
        -------
        trimesh.Trimesh
            Normals pointing into the passage (floor normals +z).
        """
        if not include_floor or self.floor_z is None:
            return self.mesh.copy()
        z0 = float(self.floor_z)
        if self.kind == "open":
            lateral = _unit(np.cross(_UP, self.tangents))
            left = self.centerline + self.radius[:, None] * lateral
            right = self.centerline - self.radius[:, None] * lateral
            left[:, 2] = z0
            right[:, 2] = z0
            n = len(left)
            v = np.concatenate([left, right])
            i = np.arange(n - 1)
            f = np.concatenate([np.stack([i, n + i, i + 1], 1), np.stack([i + 1, n + i, n + i + 1], 1)])
        else:
            ring0 = self.centerline[0] + self.rings[0][:, None] * (
                np.cos(self._angles())[:, None] * self.normals[0] + np.sin(self._angles())[:, None] * self.binormals[0]
            )
            ring0[:, 2] = z0
            centre = np.array([[self.centerline[0, 0], self.centerline[0, 1], z0]])
            v = np.concatenate([centre, ring0])
            m = len(ring0)
            j = np.arange(m)
            f = np.stack([np.zeros(m, int), 1 + j, 1 + (j + 1) % m], 1)
        floor = trimesh.Trimesh(v, f, process=False)
        if floor.face_normals[:, 2].mean() < 0:
            floor = trimesh.Trimesh(v, f[:, ::-1], process=False)
        return trimesh.util.concatenate([self.mesh, floor])

    def _angles(self) -> np.ndarray:
        return 2.0 * np.pi * np.arange(self.n_around) / max(self.n_around, 1)

    # ------------------------------------------------------------------ MuJoCo

    def add_to_spec(
        self,
        spec: mujoco.MjSpec,
        *,
        body: mujoco.MjsBody | None = None,
        prefix: str = WALL_PREFIX,
        friction: tuple[float, float, float] = DEFAULT_FRICTION,
        solref: tuple[float, float] = DEFAULT_SOLREF,
        solimp: tuple[float, float, float] = DEFAULT_SOLIMP,
        condim: int = 3,
        contype: int = 1,
        conaffinity: int = 1,
        priority: int = 0,
        group: int = WALL_GROUP,
        classname: str = WALL_CLASS,
        floor: bool = True,
        floor_name: str = FLOOR_NAME,
        floor_friction: tuple[float, float, float] | None = None,
        rgba: tuple[float, float, float, float] = _DEFAULT_RGBA,
    ) -> list[str]:
        """Add the collision geometry (and the floor, where the world has one) to an MjSpec.

        Wall tiles become geoms ``f"{prefix}{k:05d}"`` (prism tiles use mesh assets
        ``f"{prefix}mesh{k:05d}"``), all created in the default class ``classname`` (made a child
        of the root default if missing; its geom defaults are overwritten with these contact
        parameters) with the given contact parameters and ``group``.  To change wall friction
        later, edit the geoms of ``spec.geoms`` whose ``classname.name == classname`` before
        compiling, or ``model.geom_friction[wall_geom_ids(model, prefix)]`` after.

        MuJoCo combines the two geoms of a contact: friction by maximum, solref/solimp by a
        solmix-weighted average (unless ``priority`` differs, when the higher priority wins), so
        robot geoms should use the same solref/solimp for the documented contact stiffness.

        Parameters
        ----------
        spec : mujoco.MjSpec
            Spec to add to.
        body : mujoco.MjsBody, optional
            Static body to attach the geoms to; default ``spec.worldbody``.
        prefix : str
            Name prefix of the wall geoms and mesh assets (must be unique per world in a spec).
        friction, solref, solimp, condim, contype, conaffinity, priority, group
            Geom contact and grouping attributes of walls and floor.
        classname : str
            Default class to create the geoms in.
        floor : bool
            Add the floor plane where the world has one (``self.floor_z`` not ``None``).
        floor_name : str
            Name of the floor geom.
        floor_friction : tuple of 3 float, optional
            Floor friction; default ``friction``.
        rgba : tuple of 4 float
            Wall colour (translucent by default so the robot stays visible).

        Returns
        -------
        list of str
            Names of the added geoms (walls in tile order, then the floor if added).
        """
        body = spec.worldbody if body is None else body
        solimp = tuple(solimp) + (0.5, 2.0)[len(solimp) - 3:] if len(solimp) in (3, 4) else tuple(solimp)
        cls = spec.find_default(classname)
        if cls is None:
            cls = spec.add_default(classname, spec.default)
        cls.geom.friction = list(friction)
        cls.geom.solref = list(solref)
        cls.geom.solimp = list(solimp)
        cls.geom.condim = condim
        cls.geom.group = group
        common = dict(
            friction=list(friction), solref=list(solref), solimp=list(solimp), condim=condim,
            contype=contype, conaffinity=conaffinity, priority=priority, group=group,
        )
        names: list[str] = []
        k = 0
        for verts in self.tiles.prisms:
            mname = f"{prefix}mesh{k:05d}"
            spec.add_mesh(name=mname, uservert=verts.ravel().tolist())
            gname = f"{prefix}{k:05d}"
            body.add_geom(default=cls, name=gname, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mname,
                          rgba=list(rgba), **common)
            names.append(gname)
            k += 1
        for pos, quat, size in zip(self.tiles.box_pos, self.tiles.box_quat, self.tiles.box_size):
            gname = f"{prefix}{k:05d}"
            body.add_geom(default=cls, name=gname, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos.tolist(),
                          quat=quat.tolist(), size=size.tolist(), rgba=list(rgba), **common)
            names.append(gname)
            k += 1
        if floor and self.floor_z is not None:
            lo, hi = self.mesh.bounds
            centre = 0.5 * (lo + hi)
            half = 0.5 * (hi - lo) + 0.5
            fc = dict(common)
            if floor_friction is not None:
                fc["friction"] = list(floor_friction)
            body.add_geom(default=cls, name=floor_name, type=mujoco.mjtGeom.mjGEOM_PLANE,
                          pos=[float(centre[0]), float(centre[1]), float(self.floor_z)],
                          size=[float(half[0]), float(half[1]), 0.05], rgba=list(_FLOOR_RGBA), **fc)
            names.append(floor_name)
        logger.debug("world %s: added %d wall tiles%s to spec", self.name, k,
                     " and a floor" if names and names[-1] == floor_name else "")
        return names

    # ------------------------------------------------------------------ metadata

    def to_dict(self) -> dict:
        """JSON-serialisable metadata; :func:`world_from_dict` rebuilds the world from it."""
        sp = self.start_pose()
        lo, hi = self.mesh.bounds
        d = {
            "name": self.name,
            "seed": int(self.seed),
            "params": dict(self.params),
            "version": WORLDS_VERSION,
            "kind": self.kind,
            "length": self.length,
            "n_centerline": int(len(self.centerline)),
            "n_around": self.n_around,
            "n_tiles": self.n_tiles,
            "n_faces": int(len(self.mesh.faces)),
            "floor_z": None if self.floor_z is None else float(self.floor_z),
            "wall_height": None if self.wall_height is None else float(self.wall_height),
            "radius_min": float(self.radius.min()),
            "radius_mean": float(self.radius.mean()),
            "radius_max": float(self.radius.max()),
            "bounds": [[float(x) for x in lo], [float(x) for x in hi]],
            "start": {
                "position": [float(x) for x in sp.position],
                "heading": [float(x) for x in sp.heading],
                "up": [float(x) for x in sp.up],
                "s": float(sp.s),
            },
        }
        json.dumps(d)  # fail early if anything is not serialisable
        return d


# ----------------------------------------------------------------------------- assembly


def _assemble_tube(name: str, params: dict, seed: int, s: np.ndarray, pts: np.ndarray,
                   tangents: np.ndarray, normals: np.ndarray, binormals: np.ndarray,
                   rings: np.ndarray, floor_z: float | None) -> World:
    """Build the truth mesh and prism tiles of a tube from rings of wall radii.

    Parameters
    ----------
    s : (n,) float
        Arc lengths.
    pts, tangents, normals, binormals : (n, 3) float
        Centre-line and rotation-minimising frames.
    rings : (n, m) float
        Wall radius of vertex ``j`` of ring ``i``.
    floor_z : float or None
        Floor height, if any.
    """
    n, m = rings.shape
    th = 2.0 * np.pi * np.arange(m) / m
    radial = np.cos(th)[None, :, None] * normals[:, None, :] + np.sin(th)[None, :, None] * binormals[:, None, :]
    grid = pts[:, None, :] + rings[:, :, None] * radial  # (n, m, 3)

    # inward vertex normals: d/ds x d/dtheta points into the passage
    d_s = np.gradient(grid, axis=0)
    d_t = np.roll(grid, -1, axis=1) - np.roll(grid, 1, axis=1)
    vnorm = _unit(np.cross(d_s, d_t))

    ii, jj = np.meshgrid(np.arange(n - 1), np.arange(m), indexing="ij")
    jn = (jj + 1) % m
    vid = lambda i, j: i * m + j  # noqa: E731
    ia, ib, ic, idd = vid(ii, jj), vid(ii + 1, jj), vid(ii + 1, jn), vid(ii, jn)
    flat = grid.reshape(-1, 3)
    a, b, c, d = flat[ia], flat[ib], flat[ic], flat[idd]
    # triangulate along the diagonal on the convex hull of the (outward-extruded) prism:
    # a-c if d lies on or below the plane of abc (seen from inside), else b-d
    n_abc = np.cross(b - a, c - a)
    use_ac = np.sum((d - a) * n_abc, axis=-1) <= 0.0
    f_ac = np.stack([np.stack([ia, ib, ic], -1), np.stack([ia, ic, idd], -1)], axis=-2)
    f_bd = np.stack([np.stack([ia, ib, idd], -1), np.stack([ib, ic, idd], -1)], axis=-2)
    faces = np.where(use_ac[..., None, None], f_ac, f_bd).reshape(-1, 3)
    mesh = trimesh.Trimesh(vertices=flat.copy(), faces=faces, process=False)

    vn = vnorm.reshape(-1, 3)
    quad = np.stack([ia, ib, ic, idd], axis=-1).reshape(-1, 4)
    inner = flat[quad]
    outer = inner - TILE_THICKNESS * vn[quad]
    prisms = np.concatenate([inner, outer], axis=1)  # (k, 8, 3)

    radius = rings.mean(axis=1)
    if len(prisms) > 5000:
        logger.warning("world %s: %d tiles (n_around %d, %d rings); compile time and memory grow with "
                       "the tile count (~0.1 s per 1300 tiles)", name, len(prisms), m, n)
    bp, bq, bs = Tiles.empty_boxes()
    world = World(name=name, params=params, seed=seed, kind="tube", mesh=mesh, centerline=pts,
                  arclength=s, radius=radius, tangents=tangents, normals=normals,
                  binormals=binormals, rings=rings, floor_z=floor_z, wall_height=None,
                  tiles=Tiles(prisms=prisms, box_pos=bp, box_quat=bq, box_size=bs))
    logger.debug("world %s (seed %d): tube %.2f m, %d rings x %d, %d tiles, radius %.3f-%.3f m",
                name, seed, world.length, n, m, world.n_tiles, radius.min(), radius.max())
    return world


def _assemble_open(name: str, params: dict, seed: int, s: np.ndarray, pts: np.ndarray,
                   tangents: np.ndarray, half: np.ndarray, wall_height: float) -> World:
    """Build the truth mesh and box tiles of two vertical walls on a floor at z = 0.

    Parameters
    ----------
    s : (n,) float
        Arc lengths.
    pts, tangents : (n, 3) float
        Horizontal centre-line (at the axis height) and its unit tangents.
    half : (n,) float
        Half-spacing between the walls.
    wall_height : float
        Wall height above the floor, m.
    """
    n = len(pts)
    lateral = _unit(np.cross(_UP, tangents))  # to the left of the direction of travel
    nz = max(1, int(math.ceil(wall_height / 0.05)))
    zs = np.linspace(0.0, wall_height, nz + 1)
    verts, faces = [], []
    box_pos, box_quat, box_size = [], [], []
    offset = 0
    for side in (1.0, -1.0):
        foot = pts + side * half[:, None] * lateral
        foot[:, 2] = 0.0
        g = foot[:, None, :] + zs[None, :, None] * _UP  # (n, nz+1, 3)
        ii, kk = np.meshgrid(np.arange(n - 1), np.arange(nz), indexing="ij")
        v00 = offset + ii * (nz + 1) + kk
        v10, v01, v11 = v00 + (nz + 1), v00 + 1, v00 + nz + 2
        # (v00, v10, v01) has normal T x up = -lateral: inward on the left wall
        if side > 0:
            f = np.stack([np.stack([v00, v10, v01], -1), np.stack([v10, v11, v01], -1)], axis=-2)
        else:
            f = np.stack([np.stack([v00, v01, v10], -1), np.stack([v10, v01, v11], -1)], axis=-2)
        verts.append(g.reshape(-1, 3))
        faces.append(f.reshape(-1, 3))
        offset += g.shape[0] * g.shape[1]
        # box tiles: one per run of collinear chords
        chords = np.diff(foot, axis=0)
        dirs = _unit(chords)
        start = 0
        for k in range(1, n):
            last = k == n - 1
            if not last and float(dirs[k] @ dirs[start]) > 1.0 - 1e-12:
                continue
            p0, p1 = foot[start], foot[k]
            e = _unit(p1 - p0)
            inward = -side * _unit(np.cross(_UP, e))
            centre = 0.5 * (p0 + p1) - 0.5 * TILE_THICKNESS * inward + 0.5 * wall_height * _UP
            rot = np.column_stack([e, np.cross(_UP, e), _UP])
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, rot.ravel())
            box_pos.append(centre)
            box_quat.append(q)
            box_size.append([0.5 * np.linalg.norm(p1 - p0), 0.5 * TILE_THICKNESS, 0.5 * wall_height])
            start = k
    mesh = trimesh.Trimesh(vertices=np.concatenate(verts), faces=np.concatenate(faces), process=False)
    normals = np.tile(_UP, (n, 1))
    binormals = np.cross(tangents, normals)
    tiles = Tiles(prisms=np.zeros((0, 8, 3)), box_pos=np.array(box_pos), box_quat=np.array(box_quat),
                  box_size=np.array(box_size))
    world = World(name=name, params=params, seed=seed, kind="open", mesh=mesh, centerline=pts,
                  arclength=s, radius=np.asarray(half, dtype=float), tangents=tangents,
                  normals=normals, binormals=binormals, rings=None, floor_z=0.0,
                  wall_height=wall_height, tiles=tiles)
    logger.debug("world %s (seed %d): open passage %.2f m, %d wall boxes, half-spacing %.3f m",
                name, seed, world.length, world.n_tiles, float(np.mean(half)))
    return world


# ----------------------------------------------------------------------------- path primitives


@dataclasses.dataclass
class _Seg:
    """A straight run (``radius == 0``) or circular arc of a centre-line chain."""

    p0: np.ndarray
    t0: np.ndarray
    length: float
    axis: np.ndarray | None = None
    radius: float = 0.0

    def eval(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points and unit tangents (``(k, 3) float``) at local arc lengths ``u`` ``(k,)``."""
        u = np.asarray(u, dtype=float)[:, None]
        if self.radius == 0.0:
            return self.p0 + u * self.t0, np.broadcast_to(self.t0, (len(u), 3)).copy()
        side = np.cross(self.axis, self.t0)
        th = u / self.radius
        centre = self.p0 + self.radius * side
        pts = centre + self.radius * (-np.cos(th) * side + np.sin(th) * self.t0)
        tan = np.cos(th) * self.t0 + np.sin(th) * side
        return pts, tan

    def end(self) -> tuple[np.ndarray, np.ndarray]:
        """End point and unit tangent."""
        p, t = self.eval(np.array([self.length]))
        return p[0], _unit(t[0])


def _eval_chain(segs: list[_Seg], s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate a chain of segments at global arc lengths ``s`` (``(n,)``) -> points, tangents."""
    starts = np.concatenate([[0.0], np.cumsum([g.length for g in segs])])
    k = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(segs) - 1)
    pts = np.empty((len(s), 3))
    tan = np.empty((len(s), 3))
    for i, g in enumerate(segs):
        sel = k == i
        if np.any(sel):
            pts[sel], tan[sel] = g.eval(s[sel] - starts[i])
    return pts, _unit(tan)


def _chain_append(segs: list[_Seg], length: float, axis: np.ndarray | None = None, radius: float = 0.0) -> None:
    if segs:
        p, t = segs[-1].end()
    else:
        p, t = np.zeros(3), np.array([1.0, 0.0, 0.0])
    segs.append(_Seg(p0=p, t0=t, length=float(length), axis=None if axis is None else _unit(axis),
                     radius=float(radius)))



def _spacing_profile(seed: int, s: np.ndarray, variation: float) -> np.ndarray:
    """Seeded smooth relative spacing profile of the open worlds: ``1 + variation * f(s)``.

    ``f`` is a sum of three cosines with wavelengths drawn in 0.4-1.5 m and random phases from
    ``numpy.random.default_rng([seed, 11])``, scaled so that ``max |f| = 1``: the passage narrows
    and widens by up to ``variation`` of its spacing, differently for every seed.

    Parameters
    ----------
    seed : int
    s : (n,) float
        Arc lengths, m.
    variation : float
        Relative amplitude (0: constant spacing, no draw).

    Returns
    -------
    (n,) float
        Multiplier on the nominal spacing.
    """
    if variation <= 0.0:
        return np.ones_like(s, dtype=float)
    rng = np.random.default_rng([seed, 11])
    wavelength = rng.uniform(0.4, 1.5, size=3)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=3)
    weight = rng.uniform(0.5, 1.0, size=3)
    f = np.sum(weight[:, None] * np.cos(2.0 * math.pi * s[None, :] / wavelength[:, None] + phase[:, None]), axis=0)
    return 1.0 + variation * f / max(float(np.max(np.abs(f))), 1e-12)


# ----------------------------------------------------------------------------- factories


def make_walls(seed: int = 0, *, spacing: float = 0.21, length: float = 1.5, wall_height: float = 0.25,
               axis_height: float | None = None, start_s: float = DEFAULT_START_S,
               segment_length: float = 0.03, variation: float = 0.0) -> World:
    """Two parallel vertical walls on a floor, along +x from x = 0.

    Parameters
    ----------
    seed : int
        Recorded; with ``variation > 0`` it also draws the spacing profile.
    spacing : float
        Nominal distance between the inner wall faces, m, in [0.10, 0.30].
    length : float
        Wall length along +x, m, in [0.3, 10].
    wall_height : float
        Wall height above the floor, m, in [0.05, 1].
    axis_height : float, optional
        Height of the centre-line (robot axis) above the floor; default ``spacing / 2``.
    start_s : float
        Default arc length of :meth:`World.start_pose`, m.
    segment_length : float
        Centre-line sample spacing, m, in [0.01, 0.1].
    variation : float
        Relative amplitude of the seeded smooth spacing profile (:func:`_spacing_profile`), in
        [0, 0.3]; 0 (default) gives flat parallel walls that do not depend on the seed.  The local
        spacing stays within [0.10, 0.30] m.

    Returns
    -------
    World
        ``kind == "open"``; walls at y = +-spacing/2 (times the profile), floor at z = 0.
    """
    seed = _check_seed(seed)
    spacing = _check_range("spacing", spacing, 0.10, 0.30)
    length = _check_range("length", length, 0.3, 10.0)
    wall_height = _check_range("wall_height", wall_height, 0.05, 1.0)
    axis_height = spacing / 2 if axis_height is None else _check_range("axis_height", axis_height, 0.0, wall_height)
    start_s = _check_range("start_s", start_s, 0.0, length)
    segment_length = _check_range("segment_length", segment_length, 0.01, 0.1)
    variation = _check_range("variation", variation, 0.0, 0.3)
    params = dict(spacing=spacing, length=length, wall_height=wall_height, axis_height=axis_height,
                  start_s=start_s, segment_length=segment_length)
    if variation > 0.0:
        params["variation"] = variation
    s = np.linspace(0.0, length, _n_segments(length, segment_length) + 1)
    pts = np.stack([s, np.zeros_like(s), np.full_like(s, axis_height)], axis=1)
    tangents = np.tile([1.0, 0.0, 0.0], (len(s), 1))
    half = np.clip(spacing * _spacing_profile(seed, s, variation), 0.10, 0.30) / 2
    return _assemble_open("walls", params, seed, s, pts, tangents, half, wall_height)


def make_channel(seed: int = 0, *, spacing: float = 0.21, bend_radius: float = 0.55, angle_deg: float = 90.0,
                 lead_in: float = 0.75, lead_out: float = 0.3, turn: str = "left", wall_height: float = 0.25,
                 axis_height: float | None = None, start_s: float = DEFAULT_START_S,
                 segment_length: float = 0.03, variation: float = 0.0) -> World:
    """Curved channel on a floor: straight lead-in along +x, a circular bend, a straight lead-out.

    Parameters
    ----------
    seed : int
        Recorded; with ``variation > 0`` it also draws the spacing profile.
    spacing : float
        Nominal distance between the inner wall faces, m, in [0.10, 0.30].
    bend_radius : float
        Centre-line radius of the bend, m, in [0.3, 5].
    angle_deg : float
        Bend angle, degrees, in [1, 180].
    lead_in, lead_out : float
        Straight lengths before and after the bend, m, in [0, 3].
    turn : {"left", "right"}
        Bend direction seen from the robot (left = towards +y).
    wall_height, axis_height, start_s, segment_length, variation
        As in :func:`make_walls`.

    Returns
    -------
    World
        ``kind == "open"``.
    """
    seed = _check_seed(seed)
    spacing = _check_range("spacing", spacing, 0.10, 0.30)
    bend_radius = _check_range("bend_radius", bend_radius, 0.3, 5.0)
    angle_deg = _check_range("angle_deg", angle_deg, 1.0, 180.0)
    lead_in = _check_range("lead_in", lead_in, 0.0, 3.0)
    lead_out = _check_range("lead_out", lead_out, 0.0, 3.0)
    if turn not in ("left", "right"):
        raise ValueError(f"parameter 'turn' must be 'left' or 'right', got {turn!r}")
    wall_height = _check_range("wall_height", wall_height, 0.05, 1.0)
    axis_height = spacing / 2 if axis_height is None else _check_range("axis_height", axis_height, 0.0, wall_height)
    segment_length = _check_range("segment_length", segment_length, 0.01, 0.1)
    variation = _check_range("variation", variation, 0.0, 0.3)
    arc = bend_radius * math.radians(angle_deg)
    length = lead_in + arc + lead_out
    start_s = _check_range("start_s", start_s, 0.0, length)
    params = dict(spacing=spacing, bend_radius=bend_radius, angle_deg=angle_deg, lead_in=lead_in,
                  lead_out=lead_out, turn=turn, wall_height=wall_height, axis_height=axis_height,
                  start_s=start_s, segment_length=segment_length)
    if variation > 0.0:
        params["variation"] = variation
    segs: list[_Seg] = []
    if lead_in > 0:
        _chain_append(segs, lead_in)
    _chain_append(segs, arc, axis=_UP if turn == "left" else -_UP, radius=bend_radius)
    if lead_out > 0:
        _chain_append(segs, lead_out)
    # sample each piece on its own so that segment boundaries are centre-line points
    s_parts = []
    s0 = 0.0
    for g in segs:
        s_parts.append(s0 + np.linspace(0.0, g.length, _n_segments(g.length, segment_length) + 1)[:-1])
        s0 += g.length
    s = np.concatenate(s_parts + [[length]])
    pts, tangents = _eval_chain(segs, s)
    pts[:, 2] = axis_height
    half = np.clip(spacing * _spacing_profile(seed, s, variation), 0.10, 0.30) / 2
    return _assemble_open("channel", params, seed, s, pts, tangents, half, wall_height)


@functools.wraps(make_channel)
def make_bend(seed: int = 0, **params: Any) -> World:
    """Alias of :func:`make_channel` registered as ``bend`` (same parameters)."""
    return dataclasses.replace(make_channel(seed, **params), name="bend")


make_bend.__name__ = make_bend.__qualname__ = "make_bend"
make_bend.__doc__ = "Alias of :func:`make_channel` registered as ``bend`` (same parameters and geometry)."


def make_vertical(seed: int = 0, *, diameter: float = 0.21, length: float = 1.5, floor: bool = True,
                  start_s: float = DEFAULT_START_S, segment_length: float = 0.03, n_around: int = 28) -> World:
    """Vertical circular pipe along +z from z = 0 (the robot climbs).

    Parameters
    ----------
    seed : int
        Recorded only (the world is deterministic).
    diameter : float
        Inner diameter, m, in [0.10, 0.30].
    length : float
        Pipe length, m, in [0.3, 10].
    floor : bool
        Close the bottom with a floor plane at z = 0.
    start_s : float
        Default arc length of :meth:`World.start_pose`, m.
    segment_length : float
        Ring spacing, m, in [0.01, 0.1].
    n_around : int
        Vertices per ring, in [8, 64].

    Returns
    -------
    World
        ``kind == "tube"``.
    """
    seed = _check_seed(seed)
    diameter = _check_range("diameter", diameter, 0.10, 0.30)
    length = _check_range("length", length, 0.3, 10.0)
    if not isinstance(floor, (bool, np.bool_)):
        raise ValueError(f"parameter 'floor' must be a bool, got {floor!r}")
    start_s = _check_range("start_s", start_s, 0.0, length)
    segment_length = _check_range("segment_length", segment_length, 0.01, 0.1)
    n_around = _check_int("n_around", n_around, 8, 64)
    params = dict(diameter=diameter, length=length, floor=bool(floor), start_s=start_s,
                  segment_length=segment_length, n_around=n_around)
    s = np.linspace(0.0, length, _n_segments(length, segment_length) + 1)
    pts = np.stack([np.zeros_like(s), np.zeros_like(s), s], axis=1)
    tangents = np.tile(_UP, (len(s), 1))
    normals, binormals = _rmf(pts, tangents, _initial_normal(tangents[0]))
    rings = np.full((len(s), n_around), diameter / 2)
    return _assemble_tube("vertical", params, seed, s, pts, tangents, normals, binormals, rings,
                          0.0 if floor else None)


_MAX_TRIES = 100


def make_pipe(seed: int = 0, *, length: float = 2.0, lead_in: float = 0.75, start_diameter: float = 0.21,
              min_diameter: float = 0.15, max_diameter: float = 0.24, min_bend_radius: float = 0.4,
              max_bend_radius: float = 0.8, vertical: bool = True, vertical_prob: float = 0.35,
              transition: float = 0.25, start_s: float = DEFAULT_START_S, segment_length: float = 0.03,
              n_around: int = 28) -> World:
    """Random pipe: a chain of straight runs and circular bends with smooth diameter changes.

    The chain starts with a straight ``lead_in`` along +x, then alternates bends and straight runs
    (0.15-0.5 m).  From a horizontal run a bend either turns left/right by 30-90 degrees or, with
    probability ``vertical_prob`` (if ``vertical``), bends 90 degrees up or down into a vertical run
    that later bends back to a horizontal run of random azimuth.  After the lead-in the diameter
    jumps to a new uniform random value every 0.3-0.7 m, blended over ``transition`` metres with a
    C2 ramp.  Chains that would pass within 5 mm wall-to-wall of themselves are redrawn (from the
    same generator, so the result stays a function of the seed).

    Parameters
    ----------
    seed : int
        Generator seed.
    length : float
        Centre-line length, m, in [0.5, 10].
    lead_in : float
        Straight entrance length, m, in [0, length / 2].
    start_diameter : float
        Diameter of the entrance section, m, in [min_diameter, max_diameter].
    min_diameter, max_diameter : float
        Diameter range, m, within [0.10, 0.30].
    min_bend_radius, max_bend_radius : float
        Bend radius range, m; ``min_bend_radius`` must exceed ``max_diameter``.
    vertical : bool
        Allow vertical sections.
    vertical_prob : float
        Chance that a bend from a horizontal run goes vertical, in [0, 1].
    transition : float
        Length of each diameter transition, m, in [0.02, 0.3].
    start_s, segment_length, n_around
        As in :func:`make_vertical`.

    Returns
    -------
    World
        ``kind == "tube"``, no floor.
    """
    seed = _check_seed(seed)
    length = _check_range("length", length, 0.5, 10.0)
    lead_in = _check_range("lead_in", lead_in, 0.0, length / 2)
    min_diameter = _check_range("min_diameter", min_diameter, 0.10, 0.30)
    max_diameter = _check_range("max_diameter", max_diameter, min_diameter, 0.30)
    start_diameter = _check_range("start_diameter", start_diameter, min_diameter, max_diameter)
    min_bend_radius = _check_range("min_bend_radius", min_bend_radius, max_diameter + 1e-9, 5.0)
    max_bend_radius = _check_range("max_bend_radius", max_bend_radius, min_bend_radius, 5.0)
    if not isinstance(vertical, (bool, np.bool_)):
        raise ValueError(f"parameter 'vertical' must be a bool, got {vertical!r}")
    vertical_prob = _check_range("vertical_prob", vertical_prob, 0.0, 1.0)
    transition = _check_range("transition", transition, 0.02, 0.3)
    start_s = _check_range("start_s", start_s, 0.0, length)
    segment_length = _check_range("segment_length", segment_length, 0.01, 0.1)
    n_around = _check_int("n_around", n_around, 8, 64)
    params = dict(length=length, lead_in=lead_in, start_diameter=start_diameter, min_diameter=min_diameter,
                  max_diameter=max_diameter, min_bend_radius=min_bend_radius, max_bend_radius=max_bend_radius,
                  vertical=bool(vertical), vertical_prob=vertical_prob, transition=transition, start_s=start_s,
                  segment_length=segment_length, n_around=n_around)
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, length, _n_segments(length, segment_length) + 1)
    for attempt in range(_MAX_TRIES):
        segs: list[_Seg] = []
        _chain_append(segs, max(lead_in, 1e-6))
        total = segs[0].length
        horizontal = True
        while total < length:
            _, t = segs[-1].end()
            radius = rng.uniform(min_bend_radius, max_bend_radius)
            if horizontal and vertical and rng.random() < vertical_prob:
                sign = rng.choice([-1.0, 1.0])
                _chain_append(segs, radius * np.pi / 2, axis=sign * np.cross(t, _UP), radius=radius)
                horizontal = False
            elif horizontal:
                ang = np.radians(rng.uniform(30.0, 90.0))
                sign = rng.choice([-1.0, 1.0])
                _chain_append(segs, radius * ang, axis=sign * _UP, radius=radius)
            else:
                az = rng.uniform(0.0, 2.0 * np.pi)
                h = np.array([np.cos(az), np.sin(az), 0.0])
                _chain_append(segs, radius * np.pi / 2, axis=np.cross(t, h), radius=radius)
                horizontal = True
            _chain_append(segs, rng.uniform(0.15, 0.5))
            total = sum(g.length for g in segs)
        # diameter profile
        knots, diams = [0.0], [start_diameter]
        pos = lead_in
        while pos < length:
            knots.append(pos)
            diams.append(rng.uniform(min_diameter, max_diameter))
            pos += rng.uniform(0.3, 0.7)
        diameter = np.full_like(s, start_diameter)
        for k in range(1, len(knots)):
            ramp = _smootherstep((s - knots[k]) / transition)
            diameter = diameter + (diams[k] - diams[k - 1]) * ramp
        pts, tangents = _eval_chain(segs, s)
        rad = diameter / 2
        if _self_clearance_ok(pts, s, rad):
            break
        logger.debug("pipe seed %d: attempt %d self-intersects, redrawing", seed, attempt)
    else:
        raise WorldError(f"pipe seed {seed}: no self-avoiding chain in {_MAX_TRIES} attempts")
    normals, binormals = _rmf(pts, tangents, _initial_normal(tangents[0]))
    rings = np.repeat(rad[:, None], n_around, axis=1)
    return _assemble_tube("pipe", params, seed, s, pts, tangents, normals, binormals, rings, None)


def make_cave(seed: int = 0, *, length: float = 2.0, lead_in: float = 0.75, min_bend_radius: float = 0.4,
              max_slope_deg: float = 12.0, semi_axis_min: float = 0.075, semi_axis_max: float = 0.12,
              roughness: float = 0.003, control_spacing: float = 0.3, start_s: float = DEFAULT_START_S,
              segment_length: float = 0.03, n_around: int = 28) -> World:
    """Random cave: smooth wandering 3-D centre-line with noisy elliptical cross-sections.

    The heading is integrated from a random yaw rate and a random pitch, each a monotone cubic
    (PCHIP) spline through uniform random control values every ``control_spacing`` metres, faded
    in after a straight horizontal ``lead_in``; both are scaled so that the curvature never exceeds
    ``0.9 / min_bend_radius`` and the slope never exceeds ``max_slope_deg``.  Cross-sections are
    ellipses whose semi-axes (PCHIP through uniform values in
    ``[semi_axis_min + roughness, semi_axis_max - roughness]`` every 0.25 m) and orientation
    (within +-30 degrees of level) vary smoothly, plus a zero-mean roughness of angular harmonics
    1-4 with smoothly varying coefficients, scaled so its largest deviation is ``roughness``; every
    wall radius therefore lies in ``[semi_axis_min, semi_axis_max]``.  Self-intersecting draws are
    redrawn from the same generator.

    Parameters
    ----------
    seed : int
        Generator seed.
    length : float
        Centre-line length, m, in [0.5, 10].
    lead_in : float
        Straight horizontal entrance length, m, in [0, length / 2].
    min_bend_radius : float
        Smallest centre-line radius of curvature, m; at least ``2 * semi_axis_max``.
    max_slope_deg : float
        Largest slope of the centre-line, degrees, in [0, 45].
    semi_axis_min, semi_axis_max : float
        Wall radius range, m, within [0.05, 0.15].
    roughness : float
        Largest roughness deviation, m, in [0, 0.01]; must leave room inside the radius range.
    control_spacing : float
        Spacing of the centre-line control values, m, in [0.1, 1].
    start_s, segment_length, n_around
        As in :func:`make_vertical`.

    Returns
    -------
    World
        ``kind == "tube"``, no floor.
    """
    seed = _check_seed(seed)
    length = _check_range("length", length, 0.5, 10.0)
    lead_in = _check_range("lead_in", lead_in, 0.0, length / 2)
    semi_axis_min = _check_range("semi_axis_min", semi_axis_min, 0.05, 0.15)
    semi_axis_max = _check_range("semi_axis_max", semi_axis_max, semi_axis_min, 0.15)
    min_bend_radius = _check_range("min_bend_radius", min_bend_radius, 2 * semi_axis_max, 5.0)
    max_slope_deg = _check_range("max_slope_deg", max_slope_deg, 0.0, 45.0)
    roughness = _check_range("roughness", roughness, 0.0, min(0.01, (semi_axis_max - semi_axis_min) / 2))
    control_spacing = _check_range("control_spacing", control_spacing, 0.1, 1.0)
    start_s = _check_range("start_s", start_s, 0.0, length)
    segment_length = _check_range("segment_length", segment_length, 0.01, 0.1)
    n_around = _check_int("n_around", n_around, 8, 64)
    params = dict(length=length, lead_in=lead_in, min_bend_radius=min_bend_radius, max_slope_deg=max_slope_deg,
                  semi_axis_min=semi_axis_min, semi_axis_max=semi_axis_max, roughness=roughness,
                  control_spacing=control_spacing, start_s=start_s, segment_length=segment_length,
                  n_around=n_around)
    rng = np.random.default_rng(seed)
    kappa_max = 0.9 / min_bend_radius
    alpha_max = math.radians(max_slope_deg)
    h = 0.002
    sf = np.linspace(0.0, length, int(math.ceil(length / h)) + 1)
    s = np.linspace(0.0, length, _n_segments(length, segment_length) + 1)
    nk = max(2, int(round(length / control_spacing)) + 1)
    knots = np.linspace(0.0, length, nk)
    fade = _smootherstep((sf - lead_in) / control_spacing)
    for attempt in range(_MAX_TRIES):
        yaw_rate = kappa_max * PchipInterpolator(knots, rng.uniform(-1.0, 1.0, nk))(sf) * fade
        pitch = alpha_max * PchipInterpolator(knots, rng.uniform(-1.0, 1.0, nk))(sf) * fade
        for _ in range(20):
            kappa = np.hypot(np.gradient(pitch, sf), np.cos(pitch) * yaw_rate)
            if kappa.max() <= kappa_max:
                break
            scale = kappa_max / kappa.max()
            yaw_rate = yaw_rate * scale
            pitch = pitch * scale
        yaw = np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * np.diff(sf))])
        tf = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
        pf = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (tf[1:] + tf[:-1]) * np.diff(sf)[:, None], axis=0)])
        pts = np.stack([np.interp(s, sf, pf[:, k]) for k in range(3)], axis=1)
        tangents = _unit(np.stack([np.interp(s, sf, tf[:, k]) for k in range(3)], axis=1))
        # cross-section
        lo, hi = semi_axis_min + roughness, semi_axis_max - roughness
        nx = max(2, int(round(length / 0.25)) + 1)
        xk = np.linspace(0.0, length, nx)
        a = PchipInterpolator(xk, rng.uniform(lo, hi, nx))(s)
        b = PchipInterpolator(xk, rng.uniform(lo, hi, nx))(s)
        phi = PchipInterpolator(xk, rng.uniform(-np.pi / 6, np.pi / 6, nx))(s)
        nr = max(2, int(round(length / 0.15)) + 1)
        rk = np.linspace(0.0, length, nr)
        coef = [(PchipInterpolator(rk, rng.normal(0.0, 1.0 / k, nr))(s),
                 PchipInterpolator(rk, rng.normal(0.0, 1.0 / k, nr))(s)) for k in range(1, 5)]
        if _self_clearance_ok(pts, s, np.full(len(s), semi_axis_max)):
            break
        logger.debug("cave seed %d: attempt %d self-intersects, redrawing", seed, attempt)
    else:
        raise WorldError(f"cave seed {seed}: no self-avoiding centre-line in {_MAX_TRIES} attempts")
    normals, binormals = _rmf(pts, tangents, _initial_normal(tangents[0]))
    th = 2.0 * np.pi * np.arange(n_around) / n_around
    up = _unit(_UP - (tangents @ _UP)[:, None] * tangents)
    beta = np.arctan2(np.sum(up * binormals, axis=1), np.sum(up * normals, axis=1))  # up in ring coords
    rel = th[None, :] - beta[:, None]  # angle measured from local up
    gamma = rel - (phi[:, None] - np.pi / 2)  # angle from the (tilted) horizontal semi-axis a
    ellipse = (a * b)[:, None] / np.sqrt((b[:, None] * np.cos(gamma)) ** 2 + (a[:, None] * np.sin(gamma)) ** 2)
    noise = sum(c[:, None] * np.cos(k * rel) + d[:, None] * np.sin(k * rel) for k, (c, d) in enumerate(coef, 1))
    peak = float(np.abs(noise).max())
    rings = ellipse + (roughness / peak * noise if peak > 0 else 0.0)
    return _assemble_tube("cave", params, seed, s, pts, tangents, normals, binormals, rings, None)


# ----------------------------------------------------------------------------- registry

WORLDS: dict[str, Callable[..., World]] = {
    "walls": make_walls,
    "channel": make_channel,
    "bend": make_bend,
    "vertical": make_vertical,
    "pipe": make_pipe,
    "cave": make_cave,
}
"""Registered worlds: name -> ``factory(seed=0, **params) -> World``."""

RANDOM_WORLDS: tuple[str, ...] = ("pipe", "cave")
"""Worlds whose geometry always depends on the seed (open worlds: :func:`seed_matters`)."""
DATA_WORLDS: tuple[str, ...] = ("cave", "pipe", "channel", "walls", "vertical")
"""World types a dataset episode can draw (:func:`sample_params`)."""
EXPLORE_WORLDS: tuple[str, ...] = ("cave", "pipe", "channel", "bend", "vertical")
"""World names an exploration accepts (:func:`preset`)."""


def _param_names(name: str) -> list[str]:
    sig = inspect.signature(WORLDS[name])
    return [p for p in sig.parameters if p != "seed"]


def default_params(name: str) -> dict:
    """Default parameters of a registered world (as passed; ``None`` where derived)."""
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; known worlds: {sorted(WORLDS)}")
    sig = inspect.signature(WORLDS[name])
    return {k: p.default for k, p in sig.parameters.items() if k != "seed"}


def _uniform(rng: np.random.Generator, lo: float, hi: float, digits: int) -> float:
    return round(float(rng.uniform(lo, hi)), digits)


def sample_params(name: str, rng: np.random.Generator, length: float = 2.5) -> dict:
    """Randomised parameters of a world for a dataset episode (the ranges of ``docs/dataset.md``).

    ``simdata.generate`` passes the generator of the world seed (:func:`world_rng`), so the
    parameters, and with them the whole geometry, are a function of ``(name, seed)``: a world
    seed that decides the split also decides the spacing, profile, bend radius and angle.

    Parameters
    ----------
    name : str
        Key of :data:`WORLDS`.
    rng : numpy.random.Generator
        The generator to draw from (draws happen in a fixed order per world).
    length : float
        Centre-line length of the worlds that take one, m.

    Returns
    -------
    dict
        Keyword parameters of the factory (``make_world(name, seed, **params)``).
    """
    if name in ("cave", "pipe"):
        return {"length": length}
    if name == "walls":
        return {"spacing": _uniform(rng, 0.165, 0.195, 4), "variation": _uniform(rng, 0.03, 0.08, 3),
                "length": length}
    if name in ("channel", "bend"):
        # lead-out >= 0.6 m: a random start (up to length - 0.9 m) can fall inside the bend
        return {"spacing": _uniform(rng, 0.175, 0.2, 4), "bend_radius": _uniform(rng, 0.45, 0.9, 3),
                "angle_deg": _uniform(rng, 30.0, 120.0, 1), "turn": str(rng.choice(["left", "right"])),
                "lead_in": _uniform(rng, 0.3, 0.75, 3), "lead_out": _uniform(rng, 0.6, 0.9, 3),
                "variation": _uniform(rng, 0.02, 0.06, 3)}
    if name == "vertical":
        return {"diameter": _uniform(rng, 0.18, 0.21, 4), "length": min(length, 1.5)}
    raise ValueError(f"unknown world {name!r}; known worlds: {sorted(WORLDS)}")


def world_rng(seed: int) -> np.random.Generator:
    """The generator :func:`sample_params` draws a dataset world's parameters from: a function of
    the world seed only (``default_rng([seed, 3])``, independent of the factories' own streams)."""
    return np.random.default_rng([_check_seed(seed), 3])


def seed_matters(name: str, params: dict) -> bool:
    """Whether a world's geometry depends on its seed: the random tubes (:data:`RANDOM_WORLDS`)
    always, open worlds with a spacing profile (``variation > 0``) too; flat walls and channels
    are fixed by their parameters alone."""
    return name in RANDOM_WORLDS or float((params or {}).get("variation", 0.0) or 0.0) > 0.0


def preset(name: str, length: float = 3.0) -> tuple[str, dict]:
    """The factory and parameters of a named exploration world about ``length`` m long.

    ``bend`` is the paper's 550 mm bend at 210 mm (a ``channel`` whose angle fills the length).
    """
    if name in ("cave", "pipe", "vertical"):
        return name, {"length": length}
    if name in ("channel", "bend"):
        arc = max(length - 0.75 - 0.3, 0.3)
        return "channel", {"spacing": 0.21, "bend_radius": 0.55, "angle_deg": min(180.0, float(np.degrees(arc / 0.55)))}
    if name == "walls":
        return "walls", {"length": length}
    raise ValueError(f"unknown world {name!r}; known worlds: {sorted(WORLDS)}")


def make_world(name: str, seed: int = 0, **params: Any) -> World:
    """Build a registered world.

    Parameters
    ----------
    name : str
        Key of :data:`WORLDS`.
    seed : int
        Non-negative generator seed (recorded, and used by the random worlds).
    **params
        World parameters (see the factory); unknown names raise ``ValueError``.

    Returns
    -------
    World
    """
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; known worlds: {sorted(WORLDS)}")
    allowed = _param_names(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for world {name!r}; valid: {allowed}")
    return WORLDS[name](seed, **params)


def world_from_dict(d: dict) -> World:
    """Rebuild a world from :meth:`World.to_dict` output (checks the geometry version)."""
    if int(d.get("version", WORLDS_VERSION)) != WORLDS_VERSION:
        logger.warning("world metadata version %s differs from this module's %d; geometry may differ",
                       d.get("version"), WORLDS_VERSION)
    return make_world(d["name"], int(d["seed"]), **d["params"])


def wall_geom_ids(model: mujoco.MjModel, prefix: str = WALL_PREFIX) -> np.ndarray:
    """Ids of the geoms of a compiled model whose names start with ``prefix``.

    Parameters
    ----------
    model : mujoco.MjModel
        Compiled model.
    prefix : str
        Geom name prefix.

    Returns
    -------
    (k,) int
    """
    ids = [i for i in range(model.ngeom) if (model.geom(i).name or "").startswith(prefix)]
    return np.asarray(ids, dtype=np.int64)
