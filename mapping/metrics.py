"""Reconstruction and trajectory metrics for mapping by touch (definitions: ``docs/mapping.md``).

Every metric is one function whose docstring is its definition.  Distances are in metres (SI);
reports convert to millimetres.  Nothing here draws global randomness: surface sampling takes an
integer ``seed`` and uses ``numpy.random.default_rng(seed)`` only.

Surface distances
-----------------
``d(p -> Q)`` is the distance from a point ``p`` to the nearest point of ``Q``.  When ``Q`` is a
mesh it is the *exact* point-to-triangle distance (open3d ``RaycastingScene.compute_distance``,
coordinates re-centred before the float32 conversion, so errors stay below 1e-6 m over a few
metres); when ``Q`` is a point cloud (a raw contact map) it is the nearest-point distance
(``scipy.spatial.cKDTree``).  Meshes are represented by :func:`sample_surface` samples
(stratified, area-weighted: every face gets its expected share of points up to one, so changing
the seed changes the metrics by far less than 1 % at the default density).

For the reconstruction ``X`` (mesh or points) and the truth surface ``Y`` (mesh):

- ``d_rt`` = ``d(x -> Y)`` for the samples ``x`` of ``X``; ``d_tr`` = ``d(y -> X)`` for the samples
  ``y`` of ``Y``.
- :func:`accuracy` = mean ``d_rt``; :func:`completeness` = mean ``d_tr``;
  :func:`chamfer_l1` = (accuracy + completeness) / 2 (Occupancy Networks convention, *not* the sum
  open3d/point-cloud-utils return).
- :func:`precision` = share of ``d_rt <= tau``; :func:`recall` = share of ``d_tr <= tau``;
  :func:`f_score` = 2PR/(P+R) (0 when P = R = 0), as a fraction (not percent), ``<=`` (ConvONet).
- :func:`percentile_distance` (``p95``) = max(95th percentile of ``d_rt``, 95th percentile of
  ``d_tr``) -- the "HD95" robust Hausdorff distance.

Path metrics
------------
- :func:`radius_profile_error`: estimated radius samples at arc lengths ``s`` minus the true
  radius interpolated at ``s``.
- :func:`centerline_error`: distance of estimated centre-line points to the true centre-line
  polyline.
- :func:`score_profile` combines them, locating each estimated centre-line point on the true
  centre-line by :func:`project_to_centerline`.

Trajectory metrics (TUM RGB-D conventions, positions only, rigid SE(3): proprioception has true scale)
------------------------------------------------------------------------------------------------
- :func:`align_trajectory` ``mode="start"``: the rigid (Umeyama, no scale) transform fitted on the
  *start window* -- the poses whose true travelled distance from the first pose is at most
  ``align_distance`` (default 0.1 m; at least 3 poses) -- applied to the whole estimate ("rigidly
  aligned at the start": what the robot cannot know, its initial pose, is given; everything after
  is drift).  If the window's true positions are (near) collinear, the roll about the line is not
  observable; the rotation is then the minimal one turning the estimated principal direction onto
  the true one.  ``mode="whole"``: Umeyama on all poses (the classical ATE alignment).
  ``mode="none"``: no alignment.
- :func:`ate` = RMSE of the position differences after alignment.
- :func:`drift_percent` = final-position error after start alignment / true path length x 100.
- :func:`rpe_percent` = RMSE over start poses ``i`` of ``|(p^_j - p^_i) - (p_j - p_i)|`` with ``j``
  the first pose at least ``delta`` (1 m) of true travel after ``i``, over ``delta`` x 100 (positions
  only: heading error accumulated before ``i`` is not removed).

Entry points: :func:`score_reconstruction`, :func:`score_trajectory`, :func:`score_profile`.
"""

from __future__ import annotations

import logging
from typing import NamedTuple, Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from simdata.frames import rigid_fit

logger = logging.getLogger(__name__)

DEFAULT_THRESHOLDS: tuple[float, ...] = (0.005, 0.010, 0.020)
"""F-score thresholds tau, m (5, 10, 20 mm)."""
DEFAULT_N_SAMPLES = 100_000
"""Default number of surface samples per mesh (about 3.5 mm spacing on 2 m of a 100 mm-radius tube)."""
DEFAULT_ALIGN_DISTANCE = 0.1
"""Start window of :func:`align_trajectory` ``mode="start"``: true travel from the first pose, m."""


def _tau_key(tau: float) -> str:
    """``0.01 -> "10mm"`` (``0.0025 -> "2.5mm"``)."""
    mm = tau * 1000.0
    return f"{mm:g}mm"


# ----------------------------------------------------------------------------- sampling & distances


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0, return_index: bool = False):
    """Evenly spread, seeded random samples of a triangle mesh's surface.

    Stratified area-weighted sampling: face ``f`` of area ``A_f`` receives ``floor(n A_f / A)``
    points plus one more for the faces picked by systematic sampling (one random offset) of the
    fractional remainders, so exactly ``n`` points; positions within a face are uniform
    (square-root barycentric).  Much lower variance than i.i.d. area-weighted sampling.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Surface to sample (degenerate faces get no points).
    n : int
        Number of samples.
    seed : int
        Seed of ``numpy.random.default_rng``.
    return_index : bool
        Also return the face of each sample.

    Returns
    -------
    points : (n, 3) float
        Samples, m.
    faces : (n,) int
        Face index of each sample (only if ``return_index``).
    """
    n = int(n)
    if n <= 0 or len(mesh.faces) == 0:
        raise ValueError("sample_surface needs n > 0 and a mesh with faces")
    rng = np.random.default_rng(seed)
    tri = np.asarray(mesh.triangles, dtype=float)
    area = np.asarray(mesh.area_faces, dtype=float)
    total = float(area.sum())
    if not total > 0.0:
        raise ValueError("mesh has zero area")
    expected = n * area / total
    base = np.floor(expected).astype(np.int64)
    rest = n - int(base.sum())
    if rest > 0:
        frac = expected - base
        cum = np.cumsum(frac)
        picks = (rng.uniform() + np.arange(rest)) * (cum[-1] / rest)
        extra = np.searchsorted(cum, picks, side="right").clip(0, len(area) - 1)
        np.add.at(base, extra, 1)
    face = np.repeat(np.arange(len(area)), base)
    rng.shuffle(face)
    u = np.sqrt(rng.uniform(size=len(face)))
    v = rng.uniform(size=len(face))
    t = tri[face]
    pts = (1.0 - u)[:, None] * t[:, 0] + (u * (1.0 - v))[:, None] * t[:, 1] + (u * v)[:, None] * t[:, 2]
    return (pts, face) if return_index else pts


class MeshDistance:
    """Exact unsigned point-to-mesh distances (open3d raycasting scene, built once).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Reference surface.
    """

    def __init__(self, mesh: trimesh.Trimesh):
        import open3d as o3d  # local: open3d is heavy to import

        self._o3d = o3d
        v = np.asarray(mesh.vertices, dtype=float)
        self.origin = v.mean(axis=0) if len(v) else np.zeros(3)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((v - self.origin).astype(np.float32)),
                                 o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Distances ``(m,) float`` of ``points`` ``(m, 3)`` to the mesh, m."""
        q = np.asarray(points, dtype=float).reshape(-1, 3) - self.origin
        if len(q) == 0:
            return np.zeros(0)
        d = self.scene.compute_distance(self._o3d.core.Tensor(q.astype(np.float32)))
        return d.numpy().astype(float)


def point_mesh_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Exact distance from each point to the nearest point of a triangle mesh.

    Parameters
    ----------
    points : (m, 3) float
    mesh : trimesh.Trimesh

    Returns
    -------
    (m,) float
        Distances, m.
    """
    return MeshDistance(mesh)(points)


def point_cloud_distance(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest point of a reference point cloud.

    Parameters
    ----------
    points : (m, 3) float
    reference : (k, 3) float

    Returns
    -------
    (m,) float
        Distances, m.
    """
    d, _ = cKDTree(np.asarray(reference, dtype=float)).query(np.asarray(points, dtype=float), workers=-1)
    return np.asarray(d, dtype=float)


def _is_mesh(x) -> bool:
    return isinstance(x, trimesh.Trimesh)


def surface_distances(recon, truth: trimesh.Trimesh, n_samples: int = DEFAULT_N_SAMPLES, seed: int = 0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Distances both ways between a reconstruction and the truth surface.

    Parameters
    ----------
    recon : trimesh.Trimesh or (k, 3) float
        Reconstructed surface (sampled with ``n_samples`` points) or point cloud (used as is).
    truth : trimesh.Trimesh
        True surface (sampled with ``n_samples`` points, seed ``seed + 1``).
    n_samples : int
        Samples per mesh.
    seed : int
        Sampling seed.

    Returns
    -------
    d_rt : (n_r,) float
        ``d(x -> truth)`` for the reconstruction samples ``x``, m.
    d_tr : (n_t,) float
        ``d(y -> recon)`` for the truth samples ``y``, m.
    """
    if hasattr(recon, "points") and not _is_mesh(recon):  # a ContactCloud or PointCloud
        recon = np.asarray(recon.points)
    if _is_mesh(recon):
        xr = sample_surface(recon, n_samples, seed)
    else:
        xr = np.asarray(recon, dtype=float).reshape(-1, 3)
    yt = sample_surface(truth, n_samples, seed + 1)
    d_rt = MeshDistance(truth)(xr)
    d_tr = MeshDistance(recon)(yt) if _is_mesh(recon) else point_cloud_distance(yt, xr)
    return d_rt, d_tr


# ----------------------------------------------------------------------------- the metrics


def accuracy(d_rt: np.ndarray) -> float:
    """Accuracy: mean distance from the reconstruction's samples to the truth, ``mean d(x -> Y)``, m.

    ``d_rt`` : ``(n,) float``, each reconstruction sample's distance to the truth, m.
    """
    d = np.asarray(d_rt, dtype=float)
    return float(d.mean()) if d.size else float("nan")


def completeness(d_tr: np.ndarray) -> float:
    """Completeness: mean distance from the truth's samples to the reconstruction, ``mean d(y -> X)``, m.

    ``d_tr`` : ``(m,) float``, each truth sample's distance to the reconstruction, m.
    """
    d = np.asarray(d_tr, dtype=float)
    return float(d.mean()) if d.size else float("nan")


def chamfer_l1(d_rt: np.ndarray, d_tr: np.ndarray) -> float:
    """Chamfer-L1 = (accuracy + completeness) / 2, m (the mean of the two, not their sum);
    ``d_rt (n,) float`` and ``d_tr (m,) float`` as in :func:`accuracy` and :func:`completeness`."""
    return 0.5 * (accuracy(d_rt) + completeness(d_tr))


def precision(d_rt: np.ndarray, tau: float) -> float:
    """Precision at ``tau`` (m): share of reconstruction samples with ``d(x -> Y) <= tau``; ``d_rt (n,) float``, m."""
    d = np.asarray(d_rt, dtype=float)
    return float(np.mean(d <= tau)) if d.size else float("nan")


def recall(d_tr: np.ndarray, tau: float) -> float:
    """Recall at ``tau`` (m): share of truth samples with ``d(y -> X) <= tau``; ``d_tr (m,) float``, m."""
    d = np.asarray(d_tr, dtype=float)
    return float(np.mean(d <= tau)) if d.size else float("nan")


def f_score(d_rt: np.ndarray, d_tr: np.ndarray, tau: float) -> float:
    """F-score at ``tau`` (Tanks and Temples, ``<=``): ``2 P R / (P + R)``, 0 when ``P = R = 0``; a fraction.

    ``d_rt (n,) float`` and ``d_tr (m,) float``: the two directions' distances, m.
    """
    p, r = precision(d_rt, tau), recall(d_tr, tau)
    if not (np.isfinite(p) and np.isfinite(r)):
        return float("nan")
    return 0.0 if p + r == 0.0 else 2.0 * p * r / (p + r)


def percentile_distance(d_rt: np.ndarray, d_tr: np.ndarray, q: float = 95.0) -> float:
    """Robust Hausdorff ("HD95" for ``q = 95``): ``max(P_q(d_rt), P_q(d_tr))``, m; ``d_rt (n,)``, ``d_tr (m,) float``."""
    d_rt, d_tr = np.asarray(d_rt, dtype=float), np.asarray(d_tr, dtype=float)
    if not (d_rt.size and d_tr.size):
        return float("nan")
    return float(max(np.percentile(d_rt, q), np.percentile(d_tr, q)))


def score_reconstruction(recon, truth_mesh: trimesh.Trimesh, n_samples: int = DEFAULT_N_SAMPLES, seed: int = 0,
                         thresholds: Sequence[float] = DEFAULT_THRESHOLDS) -> dict:
    """Score a reconstruction against the (cropped) true wall.

    Parameters
    ----------
    recon : trimesh.Trimesh or (k, 3) float
        Reconstructed mesh (sampled) or raw point cloud (used as is; anything with a
        ``points`` attribute, e.g. a :class:`mapping.contacts.ContactCloud`, too).
    truth_mesh : trimesh.Trimesh
        True surface, usually :func:`crop_truth` of the stretch the robot passed.
    n_samples : int
        Surface samples per mesh.
    seed : int
        Sampling seed.
    thresholds : sequence of float
        F-score thresholds, m.

    Returns
    -------
    dict
        ``accuracy``, ``completeness``, ``chamfer_l1``, ``p95``, ``p95_accuracy``,
        ``p95_completeness`` (m); ``precision_<t>``, ``recall_<t>``, ``fscore_<t>`` for each
        threshold (``<t>`` like ``"10mm"``; fractions); ``n_recon``, ``n_truth`` (sample counts).
        All NaN (counts 0) for an empty reconstruction.
    """
    if hasattr(recon, "points") and not _is_mesh(recon):  # a ContactCloud or PointCloud
        recon = np.asarray(recon.points)
    empty = (_is_mesh(recon) and (len(recon.faces) == 0 or not recon.area > 0)) or (
        not _is_mesh(recon) and np.asarray(recon).size == 0)
    if empty:
        logger.warning("score_reconstruction: empty reconstruction")
        d_rt = d_tr = np.zeros(0)
    else:
        d_rt, d_tr = surface_distances(recon, truth_mesh, n_samples, seed)
    out = {
        "accuracy": accuracy(d_rt),
        "completeness": completeness(d_tr),
        "chamfer_l1": chamfer_l1(d_rt, d_tr),
        "p95": percentile_distance(d_rt, d_tr, 95.0),
        "p95_accuracy": float(np.percentile(d_rt, 95.0)) if d_rt.size else float("nan"),
        "p95_completeness": float(np.percentile(d_tr, 95.0)) if d_tr.size else float("nan"),
    }
    for tau in thresholds:
        k = _tau_key(tau)
        out[f"precision_{k}"] = precision(d_rt, tau)
        out[f"recall_{k}"] = recall(d_tr, tau)
        out[f"fscore_{k}"] = f_score(d_rt, d_tr, tau)
    out["n_recon"] = int(d_rt.size)
    out["n_truth"] = int(d_tr.size)
    return out


def vertex_errors(mesh: trimesh.Trimesh, truth_mesh: trimesh.Trimesh) -> np.ndarray:
    """Distance of every vertex of ``mesh`` to the truth surface, ``(v,) float``, m (for colouring)."""
    return MeshDistance(truth_mesh)(np.asarray(mesh.vertices))


# ----------------------------------------------------------------------------- centre-line


class CenterlineProjection(NamedTuple):
    """Nearest point of a centre-line polyline for each query point.

    Attributes
    ----------
    s : (m,) float
        Arc length of the foot point, m (clamped to the polyline).
    distance : (m,) float
        Distance from the query point to the polyline, m.
    foot : (m, 3) float
        Nearest polyline point.
    segment : (m,) int
        Segment ``i -> i + 1`` holding the foot.
    """

    s: np.ndarray
    distance: np.ndarray
    foot: np.ndarray
    segment: np.ndarray


def project_to_centerline(points: np.ndarray, centerline: np.ndarray, arclength: np.ndarray | None = None,
                          k: int = 8) -> CenterlineProjection:
    """Project points onto a centre-line polyline.

    Candidates are the segments adjacent to the ``k`` nearest polyline vertices (exact unless the
    polyline folds back within a few vertex spacings of the point).

    Parameters
    ----------
    points : (m, 3) float
    centerline : (n, 3) float
        Polyline vertices, n >= 2.
    arclength : (n,) float, optional
        Arc length of the vertices (default: cumulative chord length from 0).
    k : int
        Nearest vertices searched.

    Returns
    -------
    CenterlineProjection
    """
    from simdata.worlds import project_to_polyline

    s, dist, foot, seg, _ = project_to_polyline(points, centerline, arclength, k=k)
    return CenterlineProjection(s=s, distance=dist, foot=foot, segment=seg)


def crop_truth(truth_mesh: trimesh.Trimesh, centerline: np.ndarray, arclength: np.ndarray, s_min: float,
               s_max: float) -> trimesh.Trimesh:
    """The stretch of the true wall between two arc lengths.

    Keeps the faces whose centroid's nearest centre-line point has arc length in
    ``[s_min, s_max]`` (floor patches included if present in ``truth_mesh``).

    Parameters
    ----------
    truth_mesh : trimesh.Trimesh
        Full truth surface (``World.mesh`` or ``World.truth_mesh()``).
    centerline : (n, 3) float
        World centre-line.
    arclength : (n,) float
        Its arc length, m.
    s_min, s_max : float
        Arc-length window, m.

    Returns
    -------
    trimesh.Trimesh
        The cropped surface (unreferenced vertices removed; normals kept).
    """
    s = project_to_centerline(truth_mesh.triangles_center, centerline, arclength).s
    keep = (s >= s_min) & (s <= s_max)
    out = truth_mesh.copy()
    out.update_faces(keep)
    out.remove_unreferenced_vertices()
    if len(out.faces) == 0:
        logger.warning("crop_truth: no faces between s = %.3f and %.3f m", s_min, s_max)
    return out


def radius_profile_error(s: np.ndarray, radius_est: np.ndarray, arclength: np.ndarray, radius: np.ndarray) -> dict:
    """Radius-profile error: ``e_i = radius_est_i - r_true(s_i)`` (linear interpolation of the truth).

    Samples with ``s`` outside ``[arclength[0], arclength[-1]]`` or a non-finite estimate are
    ignored.

    Parameters
    ----------
    s : (m,) float
        Arc lengths of the estimate samples on the true centre-line, m.
    radius_est : (m,) float
        Estimated radius, m.
    arclength, radius : (n,) float
        True profile (``World.arclength``, ``World.radius``), m.

    Returns
    -------
    dict
        ``radius_mae`` (mean |e|), ``radius_rmse``, ``radius_bias`` (mean e), ``radius_max``
        (max |e|), m; ``radius_n`` (samples used).
    """
    s = np.asarray(s, dtype=float)
    r = np.asarray(radius_est, dtype=float)
    ok = np.isfinite(r) & (s >= arclength[0]) & (s <= arclength[-1])
    e = r[ok] - np.interp(s[ok], arclength, radius)
    if e.size == 0:
        nan = float("nan")
        return {"radius_mae": nan, "radius_rmse": nan, "radius_bias": nan, "radius_max": nan, "radius_n": 0}
    return {"radius_mae": float(np.mean(np.abs(e))), "radius_rmse": float(np.sqrt(np.mean(e * e))),
            "radius_bias": float(np.mean(e)), "radius_max": float(np.max(np.abs(e))), "radius_n": int(e.size)}


def centerline_error(points: np.ndarray, centerline: np.ndarray, arclength: np.ndarray | None = None) -> dict:
    """Centre-line error: distance of each estimated centre-line point to the true centre-line polyline.

    Parameters
    ----------
    points : (m, 3) float
        Estimated centre-line samples, m.
    centerline : (n, 3) float
        True centre-line.
    arclength : (n,) float, optional
        Its arc length.

    Returns
    -------
    dict
        ``centerline_mean``, ``centerline_rmse``, ``centerline_max``, m.
    """
    d = project_to_centerline(points, centerline, arclength).distance
    return {"centerline_mean": float(d.mean()), "centerline_rmse": float(np.sqrt(np.mean(d * d))),
            "centerline_max": float(d.max())}


def score_profile(centers: np.ndarray, radius_est: np.ndarray, centerline: np.ndarray, arclength: np.ndarray,
                  radius: np.ndarray) -> dict:
    """Radius-profile and centre-line errors of an estimated passage profile.

    Each estimated centre point is located on the true centre-line (:func:`project_to_centerline`);
    its radius is compared with the true radius there (:func:`radius_profile_error`) and its
    distance to the line is the centre-line error (:func:`centerline_error`).

    Parameters
    ----------
    centers : (m, 3) float
        Estimated centre-line samples (e.g. :class:`mapping.reconstruct.TubeModel` ``centers``), m.
    radius_est : (m,) float
        Estimated radius at those samples, m.
    centerline, arclength, radius
        The world's ``(n, 3)``, ``(n,)``, ``(n,)`` centre-line, arc length and radius.

    Returns
    -------
    dict
        The keys of :func:`radius_profile_error` and :func:`centerline_error`, plus ``s`` ``(m,)``
        (arc length of each sample on the true centre-line, m).
    """
    proj = project_to_centerline(centers, centerline, arclength)
    out = radius_profile_error(proj.s, radius_est, arclength, radius)
    out.update(centerline_error(centers, centerline, arclength))
    out["s"] = proj.s
    return out


# ----------------------------------------------------------------------------- trajectories


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation turning unit vector ``a`` onto unit vector ``b`` (3, 3)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: rotate pi about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def path_length(points: np.ndarray) -> np.ndarray:
    """Cumulative travelled distance along a trajectory, ``(T,) float`` from 0, m."""
    p = np.asarray(points, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def align_trajectory(est: np.ndarray, true: np.ndarray, mode: str = "start",
                     align_distance: float = DEFAULT_ALIGN_DISTANCE, collinear_tol: float = 1e-2
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigidly align an estimated trajectory to the true one.

    Parameters
    ----------
    est, true : (T, 3) float
        Time-synchronised positions, m.
    mode : {"start", "whole", "none"}
        ``"start"``: Umeyama (SE(3)) on the poses whose true travel from the first pose is at
        most ``align_distance`` (at least 3 poses; all if fewer); ``"whole"``: Umeyama on all
        poses; ``"none"``: identity.
    align_distance : float
        Start window, m.
    collinear_tol : float
        If the second principal spread (singular value) of the window's true positions is below
        ``collinear_tol`` x the first, the roll about the line is unobservable: the rotation is
        the minimal one turning the estimate's principal direction onto the truth's; a window of
        (numerically) coincident points aligns by translation only.

    Returns
    -------
    aligned : (T, 3) float
        ``R est + t``.
    R : (3, 3) float
    t : (3,) float
    """
    est = np.asarray(est, dtype=float)
    true = np.asarray(true, dtype=float)
    if est.shape != true.shape or est.ndim != 2 or est.shape[1] != 3:
        raise ValueError(f"trajectories must both be (T, 3); got {est.shape} and {true.shape}")
    if mode == "none":
        return est.copy(), np.eye(3), np.zeros(3)
    if mode == "whole":
        idx = np.arange(len(true))
    elif mode == "start":
        s = path_length(true)
        idx = np.flatnonzero(s <= align_distance)
        if len(idx) < 3:
            idx = np.arange(min(3, len(true)))
    else:
        raise ValueError(f"unknown alignment mode {mode!r}; use 'start', 'whole' or 'none'")
    a, b = est[idx], true[idx]
    sb = np.linalg.svd(b - b.mean(axis=0), compute_uv=False)
    if len(idx) >= 3 and sb[0] > 1e-12 and sb[1] >= collinear_tol * sb[0]:
        R, t = rigid_fit(a, b)
    else:
        R = np.eye(3)
        if sb[0] > 1e-12:  # a line: minimal rotation between the principal directions
            da = np.linalg.svd(a - a.mean(axis=0))[2][0]
            db = np.linalg.svd(b - b.mean(axis=0))[2][0]
            # orient both along the direction of travel
            da = da if float(da @ (a[-1] - a[0])) >= 0 else -da
            db = db if float(db @ (b[-1] - b[0])) >= 0 else -db
            R = _minimal_rotation(da, db)
        t = b.mean(axis=0) - R @ a.mean(axis=0)
    return est @ R.T + t, R, t


def ate(est: np.ndarray, true: np.ndarray, mode: str = "start", align_distance: float = DEFAULT_ALIGN_DISTANCE
        ) -> float:
    """Absolute trajectory error: RMSE of ``|p^_i - p_i|`` after :func:`align_trajectory` ``(mode)``, m.

    ``est``, ``true`` : ``(T, 3) float``, estimated and true positions at the same times, m.
    """
    aligned, _, _ = align_trajectory(est, true, mode, align_distance)
    return float(np.sqrt(np.mean(np.sum((aligned - true) ** 2, axis=1))))


def drift_percent(est: np.ndarray, true: np.ndarray, align_distance: float = DEFAULT_ALIGN_DISTANCE) -> float:
    """Drift: final-position error after start alignment over the true path length, in percent.

    ``est``, ``true`` : ``(T, 3) float``, estimated and true positions at the same times, m.
    """
    aligned, _, _ = align_trajectory(est, true, "start", align_distance)
    length = float(path_length(true)[-1])
    if not length > 0:
        return float("nan")
    return 100.0 * float(np.linalg.norm(aligned[-1] - true[-1])) / length


def rpe_percent(est: np.ndarray, true: np.ndarray, delta: float = 1.0) -> float:
    """Relative position error per ``delta`` of travel, percent (NaN if the path is shorter).

    For every pose ``i`` with a pose ``j`` (the first) at least ``delta`` of true travel later:
    ``e_i = |(p^_j - p^_i) - (p_j - p_i)|``; result ``100 RMSE(e) / delta``.  Invariant to a
    translation of the estimate, not to its rotation (positions only).  ``est``, ``true``:
    ``(T, 3) float``, m.
    """
    est = np.asarray(est, dtype=float)
    true = np.asarray(true, dtype=float)
    s = path_length(true)
    j = np.searchsorted(s, s + delta, side="left")
    ok = j < len(s)
    if not ok.any():
        return float("nan")
    i = np.flatnonzero(ok)
    j = j[ok]
    e = (est[j] - est[i]) - (true[j] - true[i])
    return 100.0 * float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) / delta


def score_trajectory(est: np.ndarray, true: np.ndarray, align_distance: float = DEFAULT_ALIGN_DISTANCE,
                     rpe_delta: float = 1.0) -> dict:
    """Trajectory metrics of an estimated path (e.g. the robot's centroid) against the truth.

    Parameters
    ----------
    est, true : (T, 3) float
        Time-synchronised positions, m.
    align_distance : float
        Start window of the start alignment, m.
    rpe_delta : float
        Travel of the relative error, m.

    Returns
    -------
    dict
        ``ate`` (start-aligned RMSE, the headline number), ``ate_whole`` (Umeyama on all poses),
        ``ate_unaligned``, ``mean_error``, ``max_error``, ``final_error`` (start-aligned), m;
        ``path_length`` (true), m; ``drift_pct`` (final error / path length, %);
        ``rpe_pct`` (per ``rpe_delta``, %, NaN if the path is shorter); ``n_poses``.
    """
    est = np.asarray(est, dtype=float)
    true = np.asarray(true, dtype=float)
    aligned, _, _ = align_trajectory(est, true, "start", align_distance)
    err = np.linalg.norm(aligned - true, axis=1)
    length = float(path_length(true)[-1])
    return {
        "ate": float(np.sqrt(np.mean(err * err))),
        "ate_whole": ate(est, true, "whole"),
        "ate_unaligned": ate(est, true, "none"),
        "mean_error": float(err.mean()),
        "max_error": float(err.max()),
        "final_error": float(err[-1]),
        "path_length": length,
        "drift_pct": 100.0 * float(err[-1]) / length if length > 0 else float("nan"),
        "rpe_pct": rpe_percent(est, true, rpe_delta),
        "n_poses": int(len(true)),
    }
