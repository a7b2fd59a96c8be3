"""Surface reconstruction from contact points: a swept tube model and a general Poisson surface.

Tube model (:func:`fit_tube`)
    The passage as a generalised cylinder around a centre-line estimate (usually
    :func:`body_axis` of the odometry's unit centroids, smoothed by :func:`smooth_centerline`).
    Every contact point is located on the centre-line (arc length ``s``) and in its cross-section
    plane (rotation-minimising frame ``n, b``: ``x = rel . n``, ``y = rel . b``).  At stations
    every ``spacing`` along the line, the points within ``window`` of arc length give a
    cross-section: a least-squares circle (Kasa fit: centre offset and radius; the robot's body
    axis is not the passage centre) or, with ``cross_section="bins"``, that circle refined by
    the median radius in ``n_bins`` angle bins.  Stations with too few points or too little
    angular coverage fall back to the mean distance about the line, or are interpolated from
    their neighbours.  Profiles are smoothed along ``s`` (Gaussian, ``smooth``) and swept into a
    triangle tube, normals pointing into the passage, open at both ends unless ``cap``.

Poisson (:func:`poisson_surface`)
    open3d screened Poisson on the points with normals pointing into the passage (toward the
    body axis), then the vertices of lowest density (``trim_quantile``, default the lowest 10 %)
    are removed and, optionally, vertices farther than ``max_distance`` from every input point.
    Reference (``docs/mapping.md``, metrics): depth 8 gave F@10mm ~0.8 on sparse gripping contacts.

Export: :func:`export_mesh` (PLY/GLB/OBJ/STL by extension), :func:`export_points` (PLY).
"""

from __future__ import annotations

import dataclasses
import logging
import pathlib

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from .metrics import project_to_centerline

logger = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- centre-line


def body_axis(centroids: np.ndarray) -> np.ndarray:
    """Ordered body-axis samples along the travelled passage from unit centroids over time.

    The chain at ``t = 0`` (rear to front) followed by the path of the leading unit (the head
    ``U - 1`` if the robot advanced toward it, else unit 0, in which case the order is reversed
    so the polyline still runs from the start of the travelled stretch).

    Parameters
    ----------
    centroids : (T, U, 3) float
        Unit centroids (:func:`mapping.odometry.unit_centroids`), m.

    Returns
    -------
    (T + U - 1, 3) float
        Polyline points in travel order (not smoothed; see :func:`smooth_centerline`).
    """
    c = np.asarray(centroids, dtype=float)
    if c.ndim != 3:
        raise ValueError(f"centroids must be (T, U, 3), got {c.shape}")
    if c.shape[1] == 1:
        return c[:, 0]
    fwd = c[0, -1] - c[0, 0]
    moved = c[-1].mean(axis=0) - c[0].mean(axis=0)
    if float(moved @ fwd) >= 0.0:
        return np.concatenate([c[0], c[1:, -1]])
    return np.concatenate([c[0, ::-1], c[1:, 0]])


def smooth_centerline(points: np.ndarray, spacing: float = 0.02, sigma: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Smooth an ordered path and resample it at equal arc-length spacing.

    Steps: drop repeated points, Gaussian-smooth the coordinates as functions of the cumulative
    chord length (standard deviation ``sigma``, renormalised at the ends), resample every
    ``spacing``, and drop samples that fold back (that do not advance along the local direction).

    Parameters
    ----------
    points : (N, 3) float
        Ordered path samples, m (e.g. :func:`body_axis`).
    spacing : float
        Output spacing, m.
    sigma : float
        Smoothing length, m (0: none).

    Returns
    -------
    centerline : (m, 3) float
        Smoothed polyline, m >= 2.
    arclength : (m,) float
        Its cumulative arc length from 0, m.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    p = p[keep]
    if len(p) < 2:
        raise ValueError("smooth_centerline needs at least 2 distinct points")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    grid = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / spacing)) + 1))
    if sigma > 0:
        # weights of every input sample at every grid point, by chord-length segment (trapezoid)
        ds = np.gradient(s)
        w = np.exp(-0.5 * ((grid[:, None] - s[None, :]) / sigma) ** 2) * ds[None, :]
        q = (w @ p) / np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
    else:
        q = np.stack([np.interp(grid, s, p[:, k]) for k in range(3)], axis=1)
    # drop fold-backs
    out = [q[0]]
    for x in q[1:]:
        if np.linalg.norm(x - out[-1]) > 0.25 * spacing:
            if len(out) >= 2:
                d = out[-1] - out[-2]
                if float((x - out[-1]) @ d) <= 0.0:
                    continue
            out.append(x)
    c = np.asarray(out)
    if len(c) < 2:
        c = q[[0, -1]]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    # final even resampling
    g = np.linspace(0.0, arc[-1], max(2, int(np.ceil(arc[-1] / spacing)) + 1))
    c = np.stack([np.interp(g, arc, c[:, k]) for k in range(3)], axis=1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    return c, arc


def rmf_frames(centerline: np.ndarray, up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-minimising frames along a polyline (double reflection, Wang et al. 2008).

    Parameters
    ----------
    centerline : (m, 3) float
    up : (3,) float, optional
        Hint for the first normal (default world +z, or +x for a vertical start).

    Returns
    -------
    tangents, normals, binormals : (m, 3) float
        Unit vectors, ``binormal = tangent x normal``.
    """
    c = np.asarray(centerline, dtype=float)
    t = np.gradient(c, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    if up is None:
        up = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    r = np.asarray(up, dtype=float) - float(np.dot(up, t[0])) * t[0]
    nrm = np.zeros_like(c)
    nrm[0] = r / np.linalg.norm(r)
    for i in range(len(c) - 1):
        v1 = c[i + 1] - c[i]
        c1 = float(v1 @ v1)
        if c1 < 1e-300:
            nrm[i + 1] = nrm[i]
            continue
        rl = nrm[i] - (2.0 / c1) * float(v1 @ nrm[i]) * v1
        tl = t[i] - (2.0 / c1) * float(v1 @ t[i]) * v1
        v2 = t[i + 1] - tl
        c2 = float(v2 @ v2)
        rn = rl - (2.0 / c2) * float(v2 @ rl) * v2 if c2 > 1e-18 else rl
        rn -= float(rn @ t[i + 1]) * t[i + 1]
        nrm[i + 1] = rn / np.linalg.norm(rn)
    return t, nrm, np.cross(t, nrm)


# ----------------------------------------------------------------------------- tube model


@dataclasses.dataclass(eq=False)
class TubeModel:
    """A swept-tube passage estimate.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The tube surface, normals into the passage.
    s : (m,) float
        Station arc lengths along ``centerline``, m.
    centers : (m, 3) float
        Cross-section centres (centre-line plus fitted offset), m: the estimated passage centre-line.
    radius : (m,) float
        Cross-section radius (circle radius, or mean of the bins), m.
    rings : (m, k) float
        Radius of every ring vertex, m (vertex ``j`` at angle ``2 pi j / k`` from ``normals``).
    tangents, normals, binormals : (m, 3) float
        Station frames.
    n_points : (m,) int
        Contact points inside each station's window.
    """

    mesh: trimesh.Trimesh
    s: np.ndarray
    centers: np.ndarray
    radius: np.ndarray
    rings: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    binormals: np.ndarray
    n_points: np.ndarray


def fit_circle(x: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> tuple[float, float, float]:
    """Weighted algebraic (Kasa) circle fit ``(x - a)^2 + (y - b)^2 = r^2``.

    Parameters
    ----------
    x, y : (k,) float
        Point coordinates, k >= 3.
    w : (k,) float, optional
        Weights.

    Returns
    -------
    a, b, r : float
        Centre and radius (NaN if degenerate).
    """
    w = np.ones_like(x) if w is None else np.asarray(w, dtype=float)
    A = np.stack([x, y, np.ones_like(x)], axis=1) * np.sqrt(w)[:, None]
    rhs = (x * x + y * y) * np.sqrt(w)
    try:
        sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    except np.linalg.LinAlgError:
        return float("nan"), float("nan"), float("nan")
    a, b = 0.5 * sol[0], 0.5 * sol[1]
    r2 = sol[2] + a * a + b * b
    return float(a), float(b), float(np.sqrt(r2)) if r2 > 0 else float("nan")


def _max_angular_gap(theta: np.ndarray) -> float:
    """Largest gap between sorted angles on the circle, rad (2 pi for < 2 angles)."""
    if len(theta) < 2:
        return 2.0 * np.pi
    a = np.sort(np.mod(theta, 2.0 * np.pi))
    gaps = np.diff(np.concatenate([a, [a[0] + 2.0 * np.pi]]))
    return float(gaps.max())


def _gauss_smooth(values: np.ndarray, s: np.ndarray, sigma: float, weight: np.ndarray) -> np.ndarray:
    """Weighted Gaussian smoothing of ``values`` ``(m, ...)`` over positions ``s`` ``(m,)``."""
    if sigma <= 0:
        return values
    k = np.exp(-0.5 * ((s[:, None] - s[None, :]) / sigma) ** 2) * weight[None, :]
    k /= np.maximum(k.sum(axis=1, keepdims=True), 1e-300)
    return np.tensordot(k, values, axes=(1, 0))


def tube_mesh(centers: np.ndarray, normals: np.ndarray, binormals: np.ndarray, rings: np.ndarray,
              cap: bool = False) -> trimesh.Trimesh:
    """Sweep cross-section rings into a triangle tube with normals pointing inward.

    Parameters
    ----------
    centers : (m, 3) float
        Ring centres.
    normals, binormals : (m, 3) float
        Cross-section axes.
    rings : (m, k) float
        Radius of vertex ``j`` (angle ``2 pi j / k`` from ``normals`` toward ``binormals``).
    cap : bool
        Close both ends with a fan (watertight), normals still inward.

    Returns
    -------
    trimesh.Trimesh
    """
    m, k = rings.shape
    th = 2.0 * np.pi * np.arange(k) / k
    dirs = np.cos(th)[None, :, None] * normals[:, None, :] + np.sin(th)[None, :, None] * binormals[:, None, :]
    v = (centers[:, None, :] + rings[..., None] * dirs).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(m - 1), np.arange(k), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b = i * k + j, i * k + (j + 1) % k
    c, d = (i + 1) * k + j, (i + 1) * k + (j + 1) % k
    f = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    if cap:
        v = np.concatenate([v, centers[[0, -1]]])
        c0, c1 = m * k, m * k + 1
        jj = np.arange(k)
        f0 = np.stack([np.full(k, c0), (jj + 1) % k, jj], axis=1)
        f1 = np.stack([np.full(k, c1), (m - 1) * k + jj, (m - 1) * k + (jj + 1) % k], axis=1)
        f = np.concatenate([f, f0, f1])
    mesh = trimesh.Trimesh(v, f, process=False)
    # orient inward: wall faces should point toward their ring centre
    fc = mesh.triangles_center[: 2 * (m - 1) * k]
    ring_of_face = np.concatenate([i, i])
    toward = centers[ring_of_face] - fc
    if np.mean(np.sum(mesh.face_normals[: len(fc)] * toward, axis=1)) < 0:
        mesh = trimesh.Trimesh(v, f[:, ::-1], process=False)
    return mesh


def fit_tube(points: np.ndarray, centerline: np.ndarray, spacing: float = 0.02, window: float = 0.08,
             smooth: float = 0.03, n_around: int = 32, cross_section: str = "circle", n_bins: int = 12,
             min_points: int = 6, max_gap: float = np.deg2rad(200.0), cap: bool = False,
             extend: float = 0.0) -> TubeModel:
    """Fit a swept tube to contact points around a centre-line estimate.

    Parameters
    ----------
    points : (N, 3) float
        Contact (wall) points, m.
    centerline : (n, 3) float
        Centre-line estimate (smoothed body axis), m; resampled at ``spacing``.
    spacing : float
        Station spacing along the centre-line, m.
    window : float
        Arc-length window of points used at each station, m.
    smooth : float
        Gaussian smoothing of the profiles along arc length, m (0: none).
    n_around : int
        Vertices per ring.
    cross_section : {"circle", "bins"}
        Circle per station, or the circle refined by the median radius per angle bin.
    n_bins : int
        Angle bins for ``"bins"``.
    min_points : int
        Stations with fewer points are interpolated from their neighbours.
    max_gap : float
        A circle (centre offset) is fitted only where the largest angular gap between the
        station's points is below this, rad; otherwise radius = mean distance about the line.
    cap : bool
        Close the tube ends.
    extend : float
        Stations span the points' arc-length range extended by this much at each end, m.

    Returns
    -------
    TubeModel
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < min_points:
        raise ValueError(f"fit_tube needs at least {min_points} points, got {len(p)}")
    if cross_section not in ("circle", "bins"):
        raise ValueError(f"unknown cross_section {cross_section!r}; use 'circle' or 'bins'")
    c_in, _ = smooth_centerline(centerline, spacing=spacing, sigma=0.0)
    tan, nrm, bin_ = rmf_frames(c_in)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c_in, axis=0), axis=1))])
    proj = project_to_centerline(p, c_in, arc)
    seg = proj.segment
    w = np.clip((proj.s - arc[seg]) / np.maximum(arc[seg + 1] - arc[seg], 1e-300), 0.0, 1.0)[:, None]
    n_p = (1 - w) * nrm[seg] + w * nrm[seg + 1]
    b_p = (1 - w) * bin_[seg] + w * bin_[seg + 1]
    rel = p - proj.foot
    x = np.sum(rel * n_p, axis=1)
    y = np.sum(rel * b_p, axis=1)
    theta = np.arctan2(y, x)
    s_lo = max(arc[0], float(proj.s.min()) - extend)
    s_hi = min(arc[-1], float(proj.s.max()) + extend)
    st = np.linspace(s_lo, s_hi, max(2, int(np.ceil((s_hi - s_lo) / spacing)) + 1))
    m = len(st)
    off = np.full((m, 2), np.nan)
    rad = np.full(m, np.nan)
    bins = np.full((m, n_bins), np.nan)
    count = np.zeros(m, dtype=np.int64)
    order = np.argsort(proj.s)
    ss = proj.s[order]
    for i, s0 in enumerate(st):
        lo, hi = np.searchsorted(ss, [s0 - 0.5 * window, s0 + 0.5 * window])
        idx = order[lo:hi]
        count[i] = len(idx)
        if len(idx) < min_points:
            continue
        wt = np.exp(-0.5 * ((proj.s[idx] - s0) / (0.25 * window)) ** 2)
        xi, yi = x[idx], y[idx]
        ok = False
        if _max_angular_gap(theta[idx]) < max_gap:
            a, b, r = fit_circle(xi, yi, wt)
            mean_r = float(np.average(np.hypot(xi, yi), weights=wt))
            if np.isfinite(r) and 0.5 * mean_r < r < 2.0 * mean_r and np.hypot(a, b) < 0.5 * mean_r:
                off[i] = (a, b)
                rad[i] = r
                ok = True
        if not ok:
            off[i] = (0.0, 0.0)
            rad[i] = float(np.average(np.hypot(xi, yi), weights=wt))
        if cross_section == "bins":
            ang = np.arctan2(yi - off[i, 1], xi - off[i, 0])
            rr = np.hypot(xi - off[i, 0], yi - off[i, 1])
            kb = (np.floor(np.mod(ang, 2 * np.pi) / (2 * np.pi) * n_bins).astype(int)) % n_bins
            for q in range(n_bins):
                sel = kb == q
                if sel.sum() >= 2:
                    bins[i, q] = float(np.median(rr[sel])) - rad[i]
    good = np.isfinite(rad)
    if not good.any():
        raise ValueError("fit_tube: no station has enough points; increase window or lower min_points")
    if not good.all():
        logger.debug("fit_tube: %d of %d stations interpolated", int((~good).sum()), m)
        for arr in (off[:, 0], off[:, 1], rad):
            arr[~good] = np.interp(st[~good], st[good], arr[good])
    weight = np.maximum(count, 1).astype(float)
    off = _gauss_smooth(off, st, smooth, weight)
    rad = _gauss_smooth(rad, st, smooth, weight)
    th = 2.0 * np.pi * np.arange(n_around) / n_around
    rings = np.repeat(rad[:, None], n_around, axis=1)
    if cross_section == "bins":
        # fill missing bins per station with 0 (the circle), smooth along s, interpolate around
        b = np.where(np.isfinite(bins), bins, 0.0)
        bw = np.where(np.isfinite(bins), 1.0, 0.05)
        b = np.stack([_gauss_smooth(b[:, q] * bw[:, q], st, smooth, weight) /
                      np.maximum(_gauss_smooth(bw[:, q], st, smooth, weight), 1e-12) for q in range(n_bins)], axis=1)
        centres_b = (np.arange(n_bins) + 0.5) * 2 * np.pi / n_bins
        ext_c = np.concatenate([centres_b - 2 * np.pi, centres_b, centres_b + 2 * np.pi])
        for i in range(m):
            rings[i] += np.interp(th, ext_c, np.tile(b[i], 3))
    # station frames and centres
    P, tn, nn, bn = _frames_at(c_in, arc, tan, nrm, bin_, st)
    centers = P + off[:, :1] * nn + off[:, 1:] * bn
    mesh = tube_mesh(centers, nn, bn, rings, cap=cap)
    return TubeModel(mesh=mesh, s=st, centers=centers, radius=rings.mean(axis=1), rings=rings, tangents=tn,
                     normals=nn, binormals=bn, n_points=count)


def _frames_at(c, arc, tan, nrm, bin_, s):
    """Centre-line points and re-orthonormalised frames at arc lengths ``s``."""
    i = np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(arc) - 2)
    w = ((s - arc[i]) / np.maximum(arc[i + 1] - arc[i], 1e-300))[:, None]
    P = (1 - w) * c[i] + w * c[i + 1]
    t = (1 - w) * tan[i] + w * tan[i + 1]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = (1 - w) * nrm[i] + w * nrm[i + 1]
    n -= np.sum(n * t, axis=1, keepdims=True) * t
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return P, t, n, np.cross(t, n)


# ----------------------------------------------------------------------------- Poisson


def poisson_surface(points: np.ndarray, normals: np.ndarray, depth: int = 8, trim_quantile: float = 0.10,
                    max_distance: float | None = None, scale: float = 1.1, n_threads: int = 1) -> trimesh.Trimesh:
    """Screened Poisson surface (open3d) with low-density trimming.

    Parameters
    ----------
    points : (N, 3) float
        Contact points, m.
    normals : (N, 3) float
        Unit normals pointing into the passage (toward the body axis).
    depth : int
        Octree depth.
    trim_quantile : float
        Remove vertices whose Poisson density is below this quantile (0: keep all).
    max_distance : float, optional
        Also remove vertices farther than this from every input point, m.
    scale : float
        Reconstruction cube over the points' bounding cube.
    n_threads : int
        Threads of the solver (1 keeps the result reproducible; -1: all cores).

    Returns
    -------
    trimesh.Trimesh
        The trimmed surface (possibly empty).
    """
    import open3d as o3d

    p = np.asarray(points, dtype=float).reshape(-1, 3)
    nr = np.asarray(normals, dtype=float).reshape(-1, 3)
    if len(p) < 10:
        raise ValueError(f"poisson_surface needs at least 10 points, got {len(p)}")
    origin = p.mean(axis=0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p - origin))
    pcd.normals = o3d.utility.Vector3dVector(nr)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=depth, scale=scale, linear_fit=False, n_threads=n_threads)
    dens = np.asarray(dens)
    v = np.asarray(mesh.vertices) + origin
    f = np.asarray(mesh.triangles)
    keep = np.ones(len(v), dtype=bool)
    if trim_quantile > 0 and len(dens):
        keep &= dens >= np.quantile(dens, trim_quantile)
    if max_distance is not None:
        d, _ = cKDTree(p).query(v)
        keep &= d <= max_distance
    fk = keep[f].all(axis=1)
    out = trimesh.Trimesh(v, f[fk], process=False)
    out.remove_unreferenced_vertices()
    logger.debug("poisson_surface: %d points -> %d faces (%d after trimming)", len(p), len(f), len(out.faces))
    return out


# ----------------------------------------------------------------------------- export


def export_mesh(mesh: trimesh.Trimesh, path: str | pathlib.Path) -> pathlib.Path:
    """Write a mesh; the format follows the extension (``.ply``, ``.glb``, ``.obj``, ``.stl``).

    Returns
    -------
    pathlib.Path
        The written path.
    """
    from simdata.io import write_bytes_atomic

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = mesh.export(file_type=path.suffix.lstrip(".").lower())
    return write_bytes_atomic(path, data.encode("utf-8") if isinstance(data, str) else data)  # OBJ is text


def export_points(points: np.ndarray, path: str | pathlib.Path, normals: np.ndarray | None = None,
                  colors: np.ndarray | None = None) -> pathlib.Path:
    """Write a point cloud as PLY (binary, with normals and ``(N, 3) uint8`` colours if given).

    Returns
    -------
    pathlib.Path
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from simdata.io import write_bytes_atomic

    if normals is None:
        return write_bytes_atomic(path, trimesh.PointCloud(np.asarray(points, dtype=float), colors=colors)
                                  .export(file_type="ply"))
    # trimesh's point-cloud PLY writer drops normals: write the header ourselves
    p = np.asarray(points, dtype=np.float32)
    n = np.asarray(normals, dtype=np.float32)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    cols = [p[:, 0], p[:, 1], p[:, 2], n[:, 0], n[:, 1], n[:, 2]]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8)
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        cols += [c[:, 0], c[:, 1], c[:, 2]]
    rec = np.zeros(len(p), dtype=[(k, "<" + t) for k, t in fields])
    for (k, _), col in zip(fields, cols):
        rec[k] = col
    names = {"f4": "float", "u1": "uchar"}
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % len(p)
    header += "".join(f"property {names[t]} {k}\n" for k, t in fields) + "end_header\n"
    return write_bytes_atomic(path, header.encode("ascii") + rec.tobytes())
