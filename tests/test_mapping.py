"""Tests of the mapping library: metrics, odometry, contacts, reconstruction, export."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mapping import contacts as C
from mapping import metrics as M
from mapping import odometry as O
from mapping import reconstruct as RC
from simdata import frames, t6
from simdata import worlds as W
from simdata.params import GEOMETRY
from simdata.robot import BOTTOM, TOP

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]

L = GEOMETRY.strut_length


# ----------------------------------------------------------------------------- helpers


def open_tube(radius: float, length: float = 1.0, m: int = 128, n: int = 60) -> trimesh.Trimesh:
    """Open cylinder along +x from 0 to ``length`` (m x n vertex grid), normals inward."""
    th = 2 * np.pi * np.arange(m) / m
    x = np.linspace(0.0, length, n)
    v = np.stack([np.repeat(x, m), radius * np.tile(np.cos(th), n), radius * np.tile(np.sin(th), n)], axis=1)
    return RC.tube_mesh(np.stack([x, 0 * x, 0 * x], 1), np.tile([0.0, 1.0, 0.0], (n, 1)),
                        np.tile([0.0, 0.0, 1.0], (n, 1)), np.full((n, m), radius))


def noisy_cylinder_contacts(n: int = 1200, radius: float = 0.1, length: float = 1.0, noise: float = 0.003,
                            seed: int = 0) -> C.ContactCloud:
    """Random wall points of a cylinder along x, Gaussian noise, normals toward the axis."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, length, n)
    th = rng.uniform(0.0, 2 * np.pi, n)
    p = np.stack([x, radius * np.cos(th), radius * np.sin(th)], axis=1)
    axis = np.stack([np.linspace(0, length, 20), np.zeros(20), np.zeros(20)], axis=1)
    return C.oracle_contacts(p + rng.normal(0.0, noise, p.shape), axis_points=axis)


def ray_contacts(world: W.World, n_stations: int = 220, noise: float = 0.003, seed: int = 0):
    """Sparse wall contacts like gripping units leave: 6 rays 60 deg apart at random stations."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0.1, world.length - 0.1, n_stations))
    pos, _, n, b = world.pose_at(s)
    ang = rng.uniform(0, 2 * np.pi, n_stations)[:, None] + np.arange(6)[None] * np.pi / 3
    d = (np.cos(ang)[..., None] * n[:, None] + np.sin(ang)[..., None] * b[:, None]).reshape(-1, 3)
    o = np.repeat(pos, 6, axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(world.mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(world.mesh.faces.astype(np.uint32)))
    hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))["t_hit"].numpy()
    ok = np.isfinite(hit)
    p = o[ok] + hit[ok, None] * d[ok]
    return p + rng.normal(0.0, noise, p.shape), s


# ----------------------------------------------------------------------------- surface metrics


def test_sample_surface_even_and_seeded():
    mesh = open_tube(0.1)
    a = M.sample_surface(mesh, 5000, seed=3)
    b = M.sample_surface(mesh, 5000, seed=3)
    c = M.sample_surface(mesh, 5000, seed=4)
    assert a.shape == (5000, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # stratified: every one of 10 equal slabs along the tube gets 10 % of the points (+-1 per face)
    counts = np.histogram(a[:, 0], bins=10, range=(0, 1))[0]
    assert np.all(np.abs(counts - 500) < 60)
    assert np.allclose(M.point_mesh_distance(a, mesh), 0.0, atol=1e-6)


def test_identical_reconstruction_scores_zero():
    truth = open_tube(0.1)
    s = M.score_reconstruction(truth.copy(), truth, n_samples=50_000, seed=0)
    for k in ("accuracy", "completeness", "chamfer_l1", "p95"):
        assert s[k] < 1e-6, k
    for tau in ("5mm", "10mm", "20mm"):
        assert s[f"fscore_{tau}"] == 1.0


def test_offset_5mm_scores_5mm():
    """Radius +5 mm: every distance is 5 mm x cos(pi/128) (parallel facets), i.e. 4.998 mm.

    F@5mm sits exactly on the edge: 4.998 mm <= 5 mm gives 1 here, and 0.1 mm more offset gives 0
    (F@tau jumps from 1 to 0 where a uniform error crosses tau); F@10mm and F@20mm are 1.
    """
    truth = open_tube(0.100)
    s = M.score_reconstruction(open_tube(0.105), truth, n_samples=50_000, seed=0)
    assert abs(s["accuracy"] - 0.005) < 3e-4
    assert abs(s["completeness"] - 0.005) < 3e-4
    assert abs(s["chamfer_l1"] - 0.005) < 3e-4
    assert abs(s["p95"] - 0.005) < 3e-4
    assert s["fscore_10mm"] == 1.0 and s["fscore_20mm"] == 1.0
    assert s["fscore_5mm"] > 0.99
    assert M.score_reconstruction(open_tube(0.1051), truth, 20_000, 0)["fscore_5mm"] == 0.0
    assert M.score_reconstruction(open_tube(0.1049), truth, 20_000, 0)["fscore_5mm"] == 1.0


def test_point_cloud_reconstruction():
    truth = open_tube(0.1)
    pts = M.sample_surface(truth, 20_000, seed=5)
    s = M.score_reconstruction(pts, truth, n_samples=50_000, seed=0)
    assert s["accuracy"] < 1e-6 and s["n_recon"] == 20_000
    assert 0.0005 < s["completeness"] < 0.003  # about half the point spacing (~4.4 mm)
    sparse = M.score_reconstruction(pts[:300], truth, 20_000, 0)
    assert sparse["recall_10mm"] < 0.5 and sparse["precision_10mm"] == 1.0


def test_metrics_are_seed_stable_at_default_density():
    """Changing the seed changes every surface metric by < 2 % (default 100 000 samples)."""
    world = W.make_world("cave", seed=0)
    truth = M.crop_truth(world.mesh, world.centerline, world.arclength, 0.2, 1.8)
    rng = np.random.default_rng(0)
    recon = truth.copy()
    q = world.nearest_centerline(recon.vertices)
    radial = recon.vertices - q.foot
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    recon.vertices = recon.vertices + rng.normal(0.0, 0.006, len(radial))[:, None] * radial
    scores = [M.score_reconstruction(recon, truth, seed=seed) for seed in (0, 1, 2)]
    for k in ("accuracy", "completeness", "chamfer_l1", "p95", "fscore_5mm", "fscore_10mm", "fscore_20mm"):
        v = np.array([s[k] for s in scores])
        assert np.ptp(v) / np.mean(v) < 0.02, (k, v)


def test_crop_truth_and_profile_metrics():
    world = W.make_world("pipe", seed=0)
    crop = M.crop_truth(world.mesh, world.centerline, world.arclength, 0.5, 1.2)
    s = world.nearest_centerline(crop.triangles_center).s
    assert s.min() >= 0.5 - 1e-9 and s.max() <= 1.2 + 1e-9
    assert 0.25 < crop.area / world.mesh.area < 0.45
    # the truth scores zero against itself; +2 mm radius shows as a 2 mm bias
    pr = M.score_profile(world.centerline, world.radius, world.centerline, world.arclength, world.radius)
    assert pr["radius_mae"] < 1e-12 and pr["centerline_max"] < 1e-12
    pr = M.score_profile(world.centerline[5:-5], world.radius[5:-5] + 0.002, world.centerline, world.arclength,
                         world.radius)
    assert pr["radius_bias"] == pytest.approx(0.002) and pr["radius_mae"] == pytest.approx(0.002)
    off = world.centerline + 0.003 * world.normals
    assert M.centerline_error(off, world.centerline, world.arclength)["centerline_mean"] == pytest.approx(0.003, rel=0.02)


# ----------------------------------------------------------------------------- trajectory metrics


def _curved_path(T: int = 400) -> np.ndarray:
    """A 2 m helix (radius 0.15 m): curved from the start, so the start window fixes all 6 DOF."""
    th = np.linspace(0.0, 4 * np.pi, T)
    return np.stack([0.15 * np.cos(th), 0.15 * np.sin(th), 0.05 * th], axis=1)


def test_ate_identical_translated_rotated():
    true = _curved_path()
    s = M.score_trajectory(true, true)
    assert s["ate"] < 1e-12 and s["ate_whole"] < 1e-12 and s["drift_pct"] < 1e-9 and s["rpe_pct"] < 1e-9
    # a constant offset: invisible after alignment, the offset itself without
    off = np.array([0.01, -0.02, 0.005])
    s = M.score_trajectory(true + off, true)
    assert s["ate_unaligned"] == pytest.approx(np.linalg.norm(off))
    assert s["ate"] < 1e-9 and s["ate_whole"] < 1e-9 and s["drift_pct"] < 1e-6 and s["rpe_pct"] < 1e-9
    # a rigid motion (curved start window: full SE(3) fit) is removed as well
    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    s = M.score_trajectory(true @ R.T + off, true)
    assert s["ate"] < 1e-9 and s["ate_whole"] < 1e-9


def test_drift_of_scale_error_on_straight_path():
    """3 % over-estimated travel after the first 0.1 m of a straight 2 m path: drift 2.85 %."""
    x = np.linspace(0.0, 2.0, 201)
    true = np.stack([x, 0 * x, 0 * x], axis=1)
    est = true.copy()
    est[:, 0] = np.where(x <= 0.1, x, 0.1 + 1.03 * (x - 0.1))
    s = M.score_trajectory(est, true)
    assert s["final_error"] == pytest.approx(0.03 * 1.9)
    assert s["drift_pct"] == pytest.approx(100 * 0.03 * 1.9 / 2.0)
    assert 2.5 < s["rpe_pct"] <= 3.0 + 1e-9
    # only a translation is fitted on a collinear start window (the roll is unobservable)
    aligned, R, t = M.align_trajectory(est + [0.0, 0.01, 0.0], true, "start")
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(aligned[:11], true[:11], atol=1e-12)


# ----------------------------------------------------------------------------- odometry


def _shape(h_frac: float, tilt: np.ndarray, twist: float) -> np.ndarray:
    """A unit shape: reduced coordinates (h scaled, theta twisted), top triangle tilted rigidly."""
    q = t6.rest_reduced(L)
    q[3] *= h_frac
    q[1] += twist
    X = t6.nodes_from_reduced(q, L)
    top = list(TOP)
    c = X[top].mean(axis=0)
    X[top] = (X[top] - c) @ Rotation.from_rotvec(tilt).as_matrix().T + c
    return frames.to_unit_frame(X)


def _fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fit via scipy (independent of simdata.frames.rigid_fit)."""
    rot, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    R = rot.as_matrix()
    return R, dst.mean(0) - R @ src.mean(0)


def synthetic_crawl(U: int = 5, n: int = 6, cycles: int = 3, seed: int = 0):
    """An exactly kinematic inchworm crawl with rigid gripping units.

    Phases alternate: the rear units 0-1 grip (contracted, unchanged) while the others extend
    and bend; then only the head grips while the others contract.  Between phases one step where
    every unit grips (shapes unchanged).  Truth: the gripping block's reference unit keeps its
    pose, the rest is chained from it through the joint triangles (scipy rigid fit).
    """
    rng = np.random.default_rng(seed)
    hc, he = 0.85, 1.15
    h = np.full(U, hc)
    tilt = np.zeros((U, 3))
    tw = np.zeros(U)
    steps = [(h.copy(), tilt.copy(), tw.copy(), np.ones(U, bool), 0)]
    for _ in range(cycles):
        for front in (True, False):
            grip = np.zeros(U, bool)
            if front:
                grip[:2] = True
                ref = 0
            else:
                grip[-1] = True
                ref = U - 1
            target = rng.normal(0, 0.08, (U, 3))
            target[:, 2] = 0.0
            h0, t0, w0 = h.copy(), tilt.copy(), tw.copy()
            for i in range(1, n + 1):
                a = i / n
                for k in np.flatnonzero(~grip):
                    h[k] = h0[k] + a * ((he if front else hc) - h0[k])
                    tilt[k] = t0[k] + a * (target[k] - t0[k])
                    tw[k] = w0[k] + a * 0.05 * (k + 1) * (1 if front else -1)
                steps.append((h.copy(), tilt.copy(), tw.copy(), grip.copy(), ref))
            steps.append((h.copy(), tilt.copy(), tw.copy(), np.ones(U, bool), ref))
    shapes = np.stack([[_shape(s[0][k], s[1][k], s[2][k]) for k in range(U)] for s in steps])
    grip = np.stack([s[3] for s in steps])
    T = len(steps)
    R = np.zeros((T, U, 3, 3))
    t = np.zeros((T, U, 3))

    def chain(k, ref, Rr, tr):
        R[k, ref], t[k, ref] = Rr, tr
        for j in range(ref + 1, U):
            w = frames.to_world(shapes[k, j - 1], R[k, j - 1], t[k, j - 1])
            R[k, j], t[k, j] = _fit(shapes[k, j][list(BOTTOM)], w[list(TOP)])
        for j in range(ref - 1, -1, -1):
            w = frames.to_world(shapes[k, j + 1], R[k, j + 1], t[k, j + 1])
            R[k, j], t[k, j] = _fit(shapes[k, j][list(TOP)], w[list(BOTTOM)])

    axis_to_world = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # unit z -> world x
    chain(0, 0, axis_to_world, np.zeros(3))
    for k in range(1, T):
        ref = steps[k][4]
        chain(k, ref, R[k - 1, ref], t[k - 1, ref])
    return shapes, grip, R, t, frames.to_world(shapes, R, t)


@pytest.fixture(scope="module")
def crawl():
    return synthetic_crawl()


def test_synthetic_crawl_is_consistent(crawl):
    shapes, grip, R, t, nodes = crawl
    # joints coincide, gripping units do not move, the robot advances along +x
    assert np.abs(nodes[:, :-1, list(TOP)] - nodes[:, 1:, list(BOTTOM)]).max() < 1e-12
    still = grip[1:] & grip[:-1]
    assert np.abs(nodes[1:] - nodes[:-1])[still].max() < 1e-12
    c = O.robot_centroid(nodes)
    assert c[-1, 0] - c[0, 0] > 0.1, c[[0, -1]]
    assert np.abs(c[:, 1:]).max() > 0.005  # it bends


@pytest.mark.parametrize("anchor", ["longest", "nearest", "lsq"])
def test_odometry_exact_with_oracle_shapes(crawl, anchor):
    shapes, grip, R, t, nodes = crawl
    od = O.run_odometry(shapes, grip, R[0], t[0], anchor=anchor)
    assert od.nodes.shape == nodes.shape and od.R.shape == R.shape and od.t.shape == t.shape
    assert np.abs(od.nodes - nodes).max() < 1e-6
    assert np.abs(od.t - t).max() < 1e-6
    assert od.held[1:].all()
    assert M.score_trajectory(O.robot_centroid(od.nodes), O.robot_centroid(nodes))["ate"] < 1e-6


def test_odometry_fallback_without_grip(crawl, caplog):
    shapes, grip, R, t, _ = crawl
    none = np.zeros_like(grip)
    with caplog.at_level(logging.INFO, logger="mapping.odometry"):
        od = O.run_odometry(shapes, none, R[0], t[0])
    assert not od.held.any() and "no continuously gripping unit" in caplog.text
    # unit 0 is held throughout
    np.testing.assert_allclose(od.t[:, 0], np.repeat(t[:1, 0], len(t), axis=0), atol=1e-12)


def test_grip_from_valves():
    v = np.array([[[1, 0], [0, 1], [1, 1], [0, 0]]], dtype=float)
    np.testing.assert_array_equal(O.grip_from_valves(v), [[True, False, False, False]])


# ----------------------------------------------------------------------------- contacts


def test_contacts_from_nodes(crawl):
    shapes, grip, R, t, nodes = crawl
    cloud = C.contacts_from_nodes(nodes, grip, reach=0.006)
    n_episodes = sum(len(C._episodes(grip[:, k])) for k in range(grip.shape[1]))
    assert len(cloud) == 6 * n_episodes
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0)
    # each point is its node pushed 6 mm outward, normals point back toward the unit axis
    Ru, cu = frames.unit_pose(nodes[cloud.step, cloud.unit])
    node = nodes[cloud.step, cloud.unit, cloud.node]
    np.testing.assert_allclose(np.linalg.norm(cloud.points - node, axis=1), 0.006, atol=1e-9)
    axis = Ru[:, :, 2]
    rel = cloud.points - cu
    radial = rel - np.sum(rel * axis, axis=1, keepdims=True) * axis
    assert np.all(np.sum(cloud.normals * radial, axis=1) < 0)
    assert np.abs(np.sum(cloud.normals * axis, axis=1)).max() < 1e-9
    per_step = C.contacts_from_nodes(nodes, grip, per_episode=False)
    assert len(per_step) == 6 * int(grip.sum())
    reach = C.node_reach()
    assert reach.shape == (12,) and reach.min() > 0


def test_oracle_contacts_orient_normals():
    cloud = noisy_cylinder_contacts(200, noise=0.0)
    flipped = C.oracle_contacts(cloud.points, -cloud.normals, axis_points=[[0, 0, 0], [1, 0, 0]])
    np.testing.assert_allclose(flipped.normals, cloud.normals, atol=1e-9)
    inward = -cloud.points[:, 1:] / np.linalg.norm(cloud.points[:, 1:], axis=1, keepdims=True)
    np.testing.assert_allclose(cloud.normals[:, 1:], inward, atol=1e-9)


# ----------------------------------------------------------------------------- reconstruction


@pytest.fixture(scope="module")
def cylinder_case():
    cloud = noisy_cylinder_contacts(1200, radius=0.1, length=1.0, noise=0.003, seed=1)
    truth = open_tube(0.1, 1.0)
    return cloud, truth


def test_poisson_on_noisy_cylinder(cylinder_case):
    cloud, truth = cylinder_case
    mesh = RC.poisson_surface(cloud.points, cloud.normals, depth=8)
    s = M.score_reconstruction(mesh, truth, n_samples=50_000, seed=0)
    assert s["fscore_10mm"] > 0.8, s
    assert s["chamfer_l1"] < 0.006


@pytest.mark.parametrize("cross_section", ["circle", "bins"])
def test_tube_on_noisy_cylinder(cylinder_case, cross_section):
    cloud, truth = cylinder_case
    axis = np.stack([np.linspace(0, 1, 30), np.full(30, 0.01), np.full(30, -0.01)], axis=1)  # off-centre axis
    tube = RC.fit_tube(cloud.points, axis, cross_section=cross_section)
    s = M.score_reconstruction(tube.mesh, truth, n_samples=50_000, seed=0)
    assert s["fscore_10mm"] > 0.8, s
    assert np.abs(tube.radius - 0.1).max() < 0.003
    assert np.abs(tube.centers[:, 1:]).max() < 0.003  # the fitted centre, not the off-centre axis
    # normals point into the passage
    fc = tube.mesh.triangles_center
    toward = -fc[:, 1:] / np.linalg.norm(fc[:, 1:], axis=1, keepdims=True)
    assert np.mean(np.sum(tube.mesh.face_normals[:, 1:] * toward, axis=1)) > 0.9


def test_reconstruction_of_sparse_contacts_in_a_pipe():
    """Curved pipe, ~1300 sparse contacts (6 per station, 3 mm noise), body axis 5 mm off."""
    world = W.make_world("pipe", seed=0)
    pts, s = ray_contacts(world)
    axis = world.centerline + np.random.default_rng(1).normal(0.0, 0.005, world.centerline.shape)
    cl, _ = RC.smooth_centerline(axis, spacing=0.02, sigma=0.05)
    cloud = C.oracle_contacts(pts, axis_points=cl)
    truth = M.crop_truth(world.mesh, world.centerline, world.arclength, s.min(), s.max())
    tube = RC.fit_tube(cloud.points, cl)
    st = M.score_reconstruction(tube.mesh, truth, n_samples=50_000, seed=0)
    pr = M.score_profile(tube.centers, tube.radius, world.centerline, world.arclength, world.radius)
    assert st["fscore_10mm"] > 0.9 and pr["radius_mae"] < 0.003 and pr["centerline_mean"] < 0.004
    mesh = RC.poisson_surface(cloud.points, cloud.normals, depth=8)
    assert M.score_reconstruction(mesh, truth, n_samples=50_000, seed=0)["fscore_10mm"] > 0.8


def test_body_axis_and_smoothing(crawl):
    *_, nodes = crawl
    ax = RC.body_axis(O.unit_centroids(nodes))
    cl, arc = RC.smooth_centerline(ax, spacing=0.01, sigma=0.02)
    assert cl.shape[1] == 3 and len(cl) == len(arc) and np.all(np.diff(arc) > 0)
    assert np.all(np.diff(cl[:, 0]) > 0)  # runs forward, no fold-backs
    assert np.allclose(np.diff(arc), np.diff(arc).mean(), rtol=0.01)  # (nearly) even spacing


def test_export_roundtrip(tmp_path, cylinder_case):
    cloud, truth = cylinder_case
    for ext in ("ply", "glb", "obj", "stl"):
        p = RC.export_mesh(truth, tmp_path / f"m.{ext}")
        back = trimesh.load(p, force="mesh")
        assert len(back.faces) == len(truth.faces)
    assert not list(tmp_path.glob("*.tmp"))  # written through a temporary file, moved into place
    p = RC.export_points(cloud.points, tmp_path / "c.ply", normals=cloud.normals)
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(p))
    np.testing.assert_allclose(np.asarray(pc.points), cloud.points, atol=1e-6)
    np.testing.assert_allclose(np.asarray(pc.normals), cloud.normals, atol=1e-6)


def test_mapping_does_not_import_training():
    code = ("import sys, mapping.metrics, mapping.odometry, mapping.contacts, mapping.reconstruct, mapping.report;"
            "assert not any(m == 'training' or m.startswith('training.') for m in sys.modules), 'training imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_evaluate_run_and_report(tmp_path):
    from mapping import evaluate, report

    world = W.make_world("pipe", seed=0)
    pts, _ = ray_contacts(world, n_stations=120, seed=2)
    cl, _ = RC.smooth_centerline(world.centerline, spacing=0.02, sigma=0.0)
    tube = RC.fit_tube(pts, cl)
    traj = world.centerline[10:-10]
    run = evaluate.evaluate_run("tube", world, tube=tube, points=pts, traj_est=traj + 0.002, traj_true=traj,
                                n_samples=20_000)
    m = run["metrics"]
    assert m["fscore_10mm"] > 0.9 and m["ate"] < 1e-9 and m["radius_mae"] < 0.003
    assert run["truth"].area < world.mesh.area and run["profile"]["s_est"].shape == tube.radius.shape
    raw = evaluate.evaluate_run("raw", world, pts, n_samples=20_000)
    assert raw["recon"] is None and raw["points"] is not None and raw["metrics"]["fscore_20mm"] > 0.5
    page = report.write_report(tmp_path, [run, raw])
    text = page.read_text(encoding="utf-8")
    assert page.stat().st_size < 10e6 and "window.__plotsTotal=4" in text  # 3-D x2, trajectory, profile
