"""Contract tests of ``simdata.worlds``: geometry, determinism, MuJoCo tiles and contact accuracy."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
import trimesh

from simdata import worlds as W

ALL = sorted(W.WORLDS)
BALL_R = 0.010
PUSH = 3.0  # N


@pytest.fixture(scope="module", params=ALL)
def world(request) -> W.World:
    return W.make_world(request.param, seed=0)


def _inward_dirs(world: W.World, points: np.ndarray) -> np.ndarray:
    """Unit directions from points toward the centre-line within their cross-section."""
    q = world.nearest_centerline(points)
    _, t, _, _ = world.pose_at(q.s)
    d = q.foot - points
    if world.kind == "open":
        d[:, 2] = 0.0  # walls face the centre plane, not the axis height
    d -= np.sum(d * t, axis=1, keepdims=True) * t
    return W._unit(d)


# ----------------------------------------------------------------------------- geometry


def test_mesh_and_centerline(world):
    m = world.mesh
    assert isinstance(m, trimesh.Trimesh)
    assert len(m.faces) > 0 and np.all(np.isfinite(m.vertices))
    n = len(world.centerline)
    assert world.centerline.shape == (n, 3) and world.radius.shape == (n,)
    assert world.arclength.shape == (n,) and world.arclength[0] == 0.0
    assert np.all(np.diff(world.arclength) > 0)
    for frame in (world.tangents, world.normals, world.binormals):
        assert frame.shape == (n, 3)
        np.testing.assert_allclose(np.linalg.norm(frame, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(world.tangents * world.normals, axis=1), 0.0, atol=1e-9)
    # tangents follow the polyline
    chords = W._unit(np.diff(world.centerline, axis=0))
    assert np.min(np.sum(chords * world.tangents[1:], axis=1)) > 0.99
    # face normals point into the passage
    dots = np.sum(_inward_dirs(world, m.triangles_center) * m.face_normals, axis=1)
    assert dots.mean() > 0.9 and dots.min() > 0.0
    assert 0 < world.n_tiles < 3000


def test_queries_and_metadata(world):
    q = world.nearest_centerline(world.centerline)
    np.testing.assert_allclose(q.s, world.arclength, atol=1e-9)
    np.testing.assert_allclose(q.distance, 0.0, atol=1e-9)
    assert np.all(q.inside_span)
    assert np.all(world.contains(world.centerline))
    np.testing.assert_allclose(world.wall_distance(world.centerline), world.radius, rtol=0.3)
    # wall vertices lie on the wall; points pushed 5 mm outward are outside
    vd = world.wall_distance(world.mesh.vertices)
    assert np.abs(vd).max() < 1.5e-3
    outward = world.mesh.vertices - 0.005 * world.mesh.vertex_normals
    inside = world.nearest_centerline(outward).inside_span
    assert not np.any(world.contains(outward[inside]))
    # start pose
    sp = world.start_pose()
    assert sp.position.shape == (3,) and np.all(np.isfinite(sp.position))
    assert abs(np.linalg.norm(sp.heading) - 1) < 1e-9 and abs(np.linalg.norm(sp.up) - 1) < 1e-9
    assert abs(float(sp.heading @ sp.up)) < 1e-9
    assert world.contains(sp.position[None])[0]
    # metadata round trip
    d = json.loads(json.dumps(world.to_dict()))
    again = W.world_from_dict(d)
    assert again.name == world.name
    np.testing.assert_array_equal(again.mesh.vertices, world.mesh.vertices)
    np.testing.assert_array_equal(again.mesh.faces, world.mesh.faces)
    # truth mesh with the floor (normals up on the floor part)
    tm = world.truth_mesh(include_floor=True)
    assert len(tm.faces) >= len(world.mesh.faces)
    if world.has_floor:
        extra = tm.face_normals[len(world.mesh.faces):]
        assert len(extra) > 0 and np.all(extra[:, 2] > 0.999)


def test_determinism(world):
    a = W.make_world(world.name, seed=0)
    np.testing.assert_array_equal(a.mesh.vertices, world.mesh.vertices)
    np.testing.assert_array_equal(a.centerline, world.centerline)
    np.testing.assert_array_equal(a.tiles.prisms, world.tiles.prisms)
    np.testing.assert_array_equal(a.tiles.box_pos, world.tiles.box_pos)
    b = W.make_world(world.name, seed=1)
    if world.name in W.RANDOM_WORLDS:
        assert b.mesh.vertices.shape != a.mesh.vertices.shape or not np.array_equal(b.mesh.vertices, a.mesh.vertices)
    else:
        np.testing.assert_array_equal(b.mesh.vertices, a.mesh.vertices)


def test_truth_triangles_are_tile_hull_faces(world):
    """Each truth triangle supports its tile's convex hull, so contacts land on the truth mesh."""
    prisms = world.tiles.prisms
    if len(prisms) == 0:
        # box tiles: every truth vertex lies on the inner face of some box
        q = world.nearest_centerline(world.mesh.vertices)
        np.testing.assert_allclose(np.abs(world.wall_distance(world.mesh.vertices)), 0.0, atol=1e-3)
        assert np.all(q.inside_span)
        return
    tri = world.mesh.triangles.reshape(len(prisms), 2, 3, 3)
    nrm = world.mesh.face_normals.reshape(len(prisms), 2, 3)
    height = np.einsum("ktvi,kti->ktv", prisms[:, None, :, :] - tri[:, :, None, 0, :], nrm)
    assert height.max() < 1e-9  # no tile vertex in front of its truth triangles
    assert height[..., 4:].max() < -0.5 * W.TILE_THICKNESS  # outer vertices well behind


# ----------------------------------------------------------------------------- MuJoCo


def _pad_sites(world: W.World) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(centre, outward unit push direction, tangent) of pads to press against the wall."""
    L = world.length
    out = []
    if world.kind == "open":
        for frac, side in ((0.3, 1.0), (0.55, -1.0), (0.8, 1.0)):
            pos, t, _, _ = world.pose_at(frac * L)
            u = side * W._unit(np.cross([0.0, 0.0, 1.0], t))
            c = pos + u * (float(world.radius_at(frac * L)) - BALL_R - 0.003)
            c[2] = 0.12
            out.append((c, u, t))
    else:
        for frac, ang in ((0.3, 0.3), (0.5, 2.2), (0.65, 4.0), (0.8, math.pi)):
            pos, t, n, b = world.pose_at(frac * L)
            u = math.cos(ang) * n + math.sin(ang) * b
            probe = pos + 0.05 * u
            r_wall = float(world.wall_distance(probe[None])[0]) + 0.05
            out.append((pos + u * (r_wall - BALL_R - 0.006), u, t))
    return out


def _build(world: W.World):
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    names = world.add_to_spec(spec)
    assert len(names) == world.n_tiles + (1 if world.has_floor else 0)
    contact = dict(friction=[1.0, 0.005, 0.0001], solref=list(W.DEFAULT_SOLREF),
                   solimp=list(W.DEFAULT_SOLIMP) + [0.5, 2.0])
    pads = _pad_sites(world)
    for k, (c, u, t) in enumerate(pads):
        w = np.cross(u, t)
        body = spec.worldbody.add_body(name=f"pad{k}", pos=c.tolist())
        body.add_freejoint()
        for j in range(3):
            a = 2 * math.pi * j / 3
            off = 0.02 * (math.cos(a) * t + math.sin(a) * w)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BALL_R, 0, 0], pos=off.tolist(),
                          mass=0.02, **contact)
    pos, t, _, _ = world.pose_at(0.45 * world.length)
    body = spec.worldbody.add_body(name="drop", pos=pos.tolist())
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=(-0.05 * t).tolist() + (0.05 * t).tolist(),
                  size=[0.006, 0, 0], mass=0.03, **contact)
    model = spec.compile()
    return model, pads


def test_mujoco_contacts_on_truth_surface(world):
    model, pads = _build(world)
    data = mujoco.MjData(model)
    for k, (_, u, _) in enumerate(pads):
        data.xfrc_applied[model.body(f"pad{k}").id, :3] = PUSH * u
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    warnings = [data.warning[i].number for i in range(int(mujoco.mjtWarning.mjNWARNING))]
    assert warnings == [0] * len(warnings), warnings

    wall = set(W.wall_geom_ids(model).tolist())
    assert len(wall) == world.n_tiles
    floor_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, W.FLOOR_NAME)
    pos, normal, on_floor = [], [], []
    for i in range(data.ncon):
        c = data.contact[i]
        if c.geom1 in wall or c.geom2 in wall or floor_id in (c.geom1, c.geom2):
            pos.append(c.pos.copy())
            n = c.frame[:3].copy()
            static = c.geom1 if (c.geom1 in wall or c.geom1 == floor_id) else c.geom2
            normal.append(n if static == c.geom1 else -n)  # from the static geom into the passage
            on_floor.append(floor_id in (c.geom1, c.geom2))
    pos, normal, on_floor = np.array(pos), np.array(normal), np.array(on_floor)
    n_wall = int(np.sum(~on_floor))
    assert n_wall >= 3 * len(pads), f"only {n_wall} wall contacts"
    truth = world.truth_mesh(include_floor=True)
    _, dist, tri = trimesh.proximity.closest_point(truth, pos)
    assert dist.max() < 1e-3, dist.max()
    assert np.min(np.sum(normal * truth.face_normals[tri], axis=1)) > 0.9
    # the pads stay pressed against the wall
    for k, (c, u, _) in enumerate(pads):
        p = data.xpos[model.body(f"pad{k}").id]
        assert np.linalg.norm(p - c) < 0.05


# ----------------------------------------------------------------------------- random worlds


@pytest.mark.parametrize("name", W.RANDOM_WORLDS)
def test_random_world_profiles(name):
    for seed in range(6):
        w = W.make_world(name, seed=seed)
        assert abs(w.length - 2.0) < 1e-9
        assert np.all((w.radius >= 0.075 - 1e-9) & (w.radius <= 0.12 + 1e-9))
        assert np.all((w.rings >= 0.075 - 1e-9) & (w.rings <= 0.12 + 1e-9))
        # radius of curvature of the centre-line >= 0.4 m
        turn = np.linalg.norm(np.diff(w.tangents, axis=0), axis=1) / np.diff(w.arclength)
        assert 1.0 / turn.max() >= 0.4 - 1e-6
        # ring spacing and resolution
        assert 0.025 <= np.diff(w.arclength).max() <= 0.04 and 24 <= w.n_around <= 32
        # the tube keeps clear of itself
        assert W._self_clearance_ok(w.centerline, w.arclength, w.rings.max(axis=1), margin=0.0)
        # straight horizontal lead-in
        lead = w.arclength <= 0.3
        np.testing.assert_allclose(w.tangents[lead], [[1.0, 0.0, 0.0]] * int(lead.sum()), atol=1e-9)
        if name == "cave":
            slope = np.degrees(np.arcsin(np.abs(w.tangents[:, 2])))
            assert slope.max() <= 12.0 + 1e-6


def test_pipe_has_vertical_sections_and_diameter_changes():
    vertical = 0
    for seed in range(8):
        w = W.make_world("pipe", seed=seed)
        vertical += bool(np.any(np.abs(w.tangents[:, 2]) > 0.999))
        assert np.ptp(w.radius) > 0.005
        # smooth transitions: wall taper below ~20 degrees
        assert np.max(np.abs(np.diff(w.radius)) / np.diff(w.arclength)) < 0.36
    assert vertical >= 1
    flat = W.make_world("pipe", seed=0, vertical=False)
    assert np.abs(flat.tangents[:, 2]).max() < 1e-9


# ----------------------------------------------------------------------------- fixed worlds


def test_fixed_world_geometry():
    w = W.make_world("walls", spacing=0.18, length=1.2)
    assert w.n_tiles == 2 and w.has_floor
    y = w.mesh.vertices[:, 1]
    np.testing.assert_allclose(np.abs(y), 0.09)
    assert w.mesh.vertices[:, 0].max() == pytest.approx(1.2)
    c = W.make_world("channel")
    assert c.length == pytest.approx(0.75 + 0.55 * math.pi / 2 + 0.3)
    np.testing.assert_allclose(c.tangents[-1], [0.0, 1.0, 0.0], atol=1e-9)
    r = W.make_world("channel", turn="right", angle_deg=45)
    assert r.tangents[-1, 1] < 0
    assert W.make_world("bend").name == "bend"
    v = W.make_world("vertical")
    np.testing.assert_allclose(np.hypot(v.mesh.vertices[:, 0], v.mesh.vertices[:, 1]), 0.105)
    np.testing.assert_allclose(v.start_pose().heading, [0.0, 0.0, 1.0])
    assert v.floor_z == 0.0


def test_errors():
    with pytest.raises(ValueError, match="unknown world"):
        W.make_world("moon")
    with pytest.raises(ValueError, match="unknown parameter"):
        W.make_world("walls", widht=0.2)
    with pytest.raises(ValueError, match="spacing"):
        W.make_world("walls", spacing=0.35)
    with pytest.raises(ValueError, match="spacing"):
        W.make_world("channel", spacing=0.05)
    with pytest.raises(ValueError, match="seed"):
        W.make_world("cave", seed=-1)
    with pytest.raises(ValueError, match="turn"):
        W.make_world("channel", turn="up")
    with pytest.raises(ValueError, match="min_bend_radius"):
        W.make_world("pipe", min_bend_radius=0.1)
    assert set(W.default_params("walls")) >= {"spacing", "length"}


def test_strut_slides_along_tiles_without_tunnelling(world):
    """A strut-like capsule pressed outward and dragged along the wall at ~0.3 m/s stays inside."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    world.add_to_spec(spec, friction=(0.3, 0.005, 0.0001))
    s0 = 0.3 * world.length
    ends = []
    for ds in (-0.065, 0.065):  # strut ends 4 mm from the wall (1 mm clear), parallel to it
        pos, t, n, b = world.pose_at(s0 + ds)
        if world.kind == "open":
            d = -W._unit(np.cross([0.0, 0.0, 1.0], t))
            ends.append(pos + d * (float(world.radius_at(s0 + ds)) - 0.004) + np.array([0, 0, 0.0045 - pos[2]]))
        else:
            d = W._unit(n + b)
            ends.append(pos + d * (float(world.wall_distance((pos + 0.05 * d)[None])[0]) + 0.05 - 0.004))
    ends = np.array(ends)
    centre = ends.mean(axis=0)
    probe = np.array([ends[0], centre, ends[1]])
    shortfall = 0.004 - world.wall_distance(probe)  # (the floor term is 4.5 mm in open worlds)
    inward = W._unit(world.pose_at(s0)[0] - centre)
    if world.kind == "open":
        inward[2] = 0.0
    start = centre + max(0.0, float(shortfall.max())) * W._unit(inward)
    half = 0.5 * (ends[1] - ends[0])
    body = spec.worldbody.add_body(name="strut", pos=start.tolist())
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=(-half).tolist() + half.tolist(),
                  size=[0.003, 0, 0], mass=0.0132, friction=[0.3, 0.005, 0.0001],
                  solref=list(W.DEFAULT_SOLREF), solimp=list(W.DEFAULT_SOLIMP) + [0.5, 2.0])
    model = spec.compile()
    data = mujoco.MjData(model)
    bid = model.body("strut").id
    worst, worst_settled = np.inf, np.inf
    for step in range(1000):
        if step % 10 == 0:  # press outward, drag along the local centre-line up to 0.3 m/s
            p = data.xpos[bid].copy()
            q = world.nearest_centerline(p[None])
            _, tl, _, _ = world.pose_at(q.s[0])
            out = p - q.foot[0]
            if world.kind == "open":
                out[2] = 0.0
            out = W._unit(out - (out @ tl) * tl)
            ramp = min(1.0, step / 100)  # ramp in over 0.1 s: no impact when the strut settles
            drag = 1.0 if float(data.qvel[:3] @ tl) < 0.3 else 0.0
            data.xfrc_applied[bid, :3] = ramp * (2.0 * out + drag * tl)
        mujoco.mj_step(model, data)
        if step % 10 == 9:
            axis = data.xmat[bid].reshape(3, 3) @ (half / np.linalg.norm(half))
            tips = data.xpos[bid] + np.outer([-1.0, 1.0], axis * np.linalg.norm(half))
            if np.all(world.nearest_centerline(tips).inside_span):
                clearance = float(world.wall_distance(tips).min())
                worst = min(worst, clearance)
                if step >= 150:
                    worst_settled = min(worst_settled, clearance)
    assert np.all(np.isfinite(data.qpos))
    assert [data.warning[i].number for i in range(int(mujoco.mjtWarning.mjNWARNING))] == [0] * 7
    assert np.linalg.norm(data.xpos[bid] - start) > 0.15  # it really slid over several tile rows
    assert worst > 0.0, worst  # the strut axis never reaches the wall surface
    assert worst_settled > 0.003 - 0.001, worst_settled  # radius 3 mm: sub-mm penetration


def test_spec_options_and_queries():
    spec = mujoco.MjSpec()
    a = W.make_world("walls").add_to_spec(spec, prefix="a_")
    b = W.make_world("vertical", length=0.5).add_to_spec(spec, prefix="b_", floor=False,
                                                        friction=(0.8, 0.005, 0.0001))
    model = spec.compile()
    assert len(W.wall_geom_ids(model, "a_")) == 2 and len(W.wall_geom_ids(model, "b_")) == len(b)
    assert a[-1] == W.FLOOR_NAME and model.geom(W.FLOOR_NAME).type == mujoco.mjtGeom.mjGEOM_PLANE
    np.testing.assert_allclose(model.geom_friction[W.wall_geom_ids(model, "b_"), 0], 0.8)
    np.testing.assert_allclose(model.geom_solref[W.wall_geom_ids(model, "a_")], [W.DEFAULT_SOLREF] * 2)
    assert np.all(model.geom_group[W.wall_geom_ids(model, "a_")] == W.WALL_GROUP)
    # projection onto the vertical pipe's axis is exact
    v = W.make_world("vertical")
    pts = np.array([[0.03, -0.02, 0.4], [0.0, 0.09, 1.234], [0.01, 0.0, -0.1]])
    q = v.nearest_centerline(pts)
    np.testing.assert_allclose(q.s, [0.4, 1.234, 0.0], atol=1e-12)
    np.testing.assert_allclose(q.distance[:2], np.hypot(pts[:2, 0], pts[:2, 1]), atol=1e-12)
    assert list(q.inside_span) == [True, True, False]
    np.testing.assert_allclose(v.wall_distance(pts[:2]), 0.105 * math.cos(math.pi / 28) - q.distance[:2],
                               atol=7e-4)
    assert list(v.contains(pts)) == [True, True, False]


# ----------------------------------------------------------------------------- seed variation (honest splits)


@pytest.mark.parametrize("name", ["walls", "channel"])
def test_open_worlds_vary_with_their_seed(name):
    """With a spacing profile (``variation > 0``) an open world is a function of its seed; the
    dataset parameters are drawn from the world seed, so two seeds never share a geometry."""
    a = W.make_world(name, seed=3, variation=0.05)
    b = W.make_world(name, seed=4, variation=0.05)
    assert not np.allclose(a.radius, b.radius)
    np.testing.assert_array_equal(W.make_world(name, seed=3, variation=0.05).mesh.vertices, a.mesh.vertices)
    assert np.ptp(a.radius) > 0.003
    assert W.seed_matters(name, a.params) and not W.seed_matters(name, W.make_world(name).params)
    p1, p2 = W.sample_params(name, W.world_rng(7)), W.sample_params(name, W.world_rng(7))
    assert p1 == p2 and p1 != W.sample_params(name, W.world_rng(8))
    w = W.make_world(name, seed=7, **p1)
    assert 0.15 - 1e-9 <= 2 * w.radius.min() and 2 * w.radius.max() <= 0.215
    assert W.world_from_dict(w.to_dict()).params == w.params
