"""The episode runner: the robot in a world, driven by a valve schedule, with divergence checks.

:class:`Simulation` is what the locomotion experiments, the dataset generator and the mapper all
step.  It builds the robot at the world's start, lets it settle narrow (every unit on Pattern 2,
walls and gravity off), places it where it fits (the first candidate start at which every robot
geom clears the walls by :data:`PLACEMENT_CLEARANCE`; rejected starts are logged), grips (walls
on), switches gravity on and runs the schedule: the valve command is re-read every control period
(``RobotConfig.control_dt``) and ``mj_step`` runs the steps in between.

After settling and after every :meth:`Simulation.advance` the state is checked: anything
non-finite, any MuJoCo warning, absurd speed, or a physically implausible contact state (a robot
geom :data:`MAX_PENETRATION` deep in a wall, or a unit pressed by more than
:data:`MAX_UNIT_FORCE` in all) raises :class:`SimulationDiverged` naming the world, its seed and
the time, so no such episode is ever recorded.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Iterable

import mujoco
import numpy as np

from . import frames
from .materials import Materials
from .robot import Robot, RobotConfig, build_spec, rest_nodes_world
from .worlds import StartPose

log = logging.getLogger(__name__)

Schedule = Callable[[float], np.ndarray]

#: Settling time before an episode starts, s (about 6 pressure time constants).
SETTLE_TIME = 1.5
#: Speeds above this mean the integration has blown up, m/s (the robot crawls at mm/s).
MAX_SPEED = 20.0
#: Least gap between any robot geom and a wall when the settled (narrow) robot is placed, m.
PLACEMENT_CLEARANCE = 0.002
#: Deepest tolerated robot-wall penetration in any frame, m.  Normal crawling peaks at 0.5-1.3 mm
#: (soft contacts, solref 5 ms); a pinched strut sits 2-10 mm deep (``docs/robot.md``).
MAX_PENETRATION = 0.003
#: Largest tolerated summed normal force of the world on one unit, N.  Muscles deliver a few N
#: and a unit weighs 0.78 N; normal crawls stay below ~6 N per unit, jammed ones at 260-742 N.
MAX_UNIT_FORCE = 20.0
#: Per contact, the force above which it counts towards pressing a wall (``bilateral``), N.
CONTACT_FORCE = 0.05
#: Where the settled robot is wider than the passage (walls under ~160 mm), it is squeezed in:
#: walls switched on soft and stiffened over this time, s (a hand pressing it in).
SQUEEZE_TIME = 0.3
#: Deepest overlap a squeeze may start from, m (box walls only: tiles could pinch a strut).
MAX_SQUEEZE = 0.006


#: How far ahead :meth:`Simulation.advance` evaluates a batch schedule, s (50 frames of 20 ms).
LOOKAHEAD = 1.0


#: Without an explicit start, starts this far apart after the world's own are tried in turn, m.
DEFAULT_START_STEP = 0.05


class SimulationDiverged(RuntimeError):
    """The simulation produced NaNs, MuJoCo warnings, absurd speeds or implausible contact forces."""


class PlacementError(SimulationDiverged):
    """No candidate start leaves the settled robot clear of the walls."""


def _frame(heading: np.ndarray, up: np.ndarray, roll: float) -> np.ndarray:
    """Rest-robot frame -> world for a robot axis ``heading`` and roll reference ``up``."""
    x, z = heading, up
    c, s_ = np.cos(roll), np.sin(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
    return np.stack([x, np.cross(z, x), z], axis=1) @ rx


def start_line(world, s: float | None, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The straight line the robot is laid on when its rear end starts at arc length ``s``.

    The least-squares line through the centre-line over ``[s, s + length]`` (the tangent at ``s``
    on a straight stretch), so a straight robot sits as centrally as it can in a gentle bend.

    Returns
    -------
    rear : (3,) float
        Point of the line nearest the centre-line at ``s`` (the robot's rear end), m.
    heading : (3,) float
        Unit direction into the passage.
    up : (3,) float
        Unit roll reference perpendicular to ``heading`` (world up, or the frame normal where the
        passage is vertical).
    s : float
        The arc length used (the world's default start for ``None``).
    """
    pose = world.start_pose(s)
    ss = np.linspace(pose.s, min(pose.s + length, world.length), 16)
    P, T, N, _ = world.pose_at(ss)
    heading = pose.heading
    if ss[-1] - ss[0] > 0.5 * length:
        c = P.mean(axis=0)
        d = np.linalg.svd(P - c)[2][0]
        heading = d if d @ pose.heading > 0 else -d
        rear = c + ((P[0] - c) @ heading) * heading
    else:
        rear = pose.position
    up = np.array([0.0, 0.0, 1.0]) - heading[2] * heading
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 0.1 else N[0] - (N[0] @ heading) * heading
    return rear, heading, up / np.linalg.norm(up), pose.s


def placement(world, config: RobotConfig, s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Origin and rotation that put the rest robot's rear end at arc length ``s`` (see :func:`start_line`).

    Returns
    -------
    origin : (3,) float
        Where the rest robot's frame (unit 0's centroid on the axis) goes, m.
    rotation : (3, 3) float
        Rest-robot frame -> world.
    """
    rest = rest_nodes_world(config.n_units)
    rear, heading, up, _ = start_line(world, s, float(np.ptp(rest[..., 0])))
    half_h = 0.5 * np.ptp(rest[0][:, 0])  # unit 0's rear triangle is h/2 behind its centroid
    return rear + half_h * heading, _frame(heading, up, config.roll)


class Simulation:
    """One robot in one world.

    Parameters
    ----------
    world : simdata.worlds.World
    schedule : callable
        ``schedule(t) -> (n_units, 2)`` valve commands, t in s from the end of settling.
    config : RobotConfig
    materials : Materials, optional
    start_s : float or sequence of float, optional
        Arc length of the robot's rear end (default: the world's start, then every
        :data:`DEFAULT_START_STEP` further in along the first metre until one fits).  A sequence gives
        candidates, tried in order: the first where the settled robot clears the walls by
        :data:`PLACEMENT_CLEARANCE` is used (the others are logged as rejected);
        :class:`PlacementError` if none does.
    settle : float
        Settling time, s (not part of the episode).
    sanity : bool
        Check the contact state for physical plausibility (:data:`MAX_PENETRATION`,
        :data:`MAX_UNIT_FORCE`) after settling and after every :meth:`advance`.
    """

    def __init__(self, world, schedule: Schedule, config: RobotConfig = RobotConfig(),
                 materials: Materials | None = None, start_s: float | Iterable[float] | None = None,
                 settle: float = SETTLE_TIME, sanity: bool = True):
        self.world, self.schedule, self.config, self.sanity = world, schedule, config, sanity
        self.label = f"world {world.name!r} seed {world.seed}"
        if start_s is None:  # the world's start, then further in along its first metre
            s0 = world.start_pose().s
            candidates = [None] + [s0 + k * DEFAULT_START_STEP for k in range(1, 21) if s0 + k * DEFAULT_START_STEP
                                   < world.length - 0.5]
        else:
            candidates = [float(x) for x in np.atleast_1d(start_s)]
        origin, self._rotation = placement(world, config, candidates[0])
        spec = build_spec(config, world, origin, self._rotation, materials)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.robot = Robot(self.model, self.data, config, materials)
        self._substeps = self.robot._substeps
        idx = self.robot.idx
        m = self.model
        self.unit_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
        self.node_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
        body_unit = np.full(m.nbody, -1, dtype=np.int64)
        for k in range(config.n_units):
            body_unit[idx.strut_bodies[k]] = k
        self.unit_of_geom[:] = body_unit[m.geom_bodyid]
        for g, (k, n) in idx.node_of_geom.items():
            self.node_of_geom[g] = n
        self.world_geoms = np.flatnonzero(self.unit_of_geom < 0)
        self.is_floor = np.zeros(m.ngeom, dtype=bool)
        fid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        if fid >= 0:
            self.is_floor[fid] = True
        self.is_wall = (~self.is_floor).astype(float)  # 1.0 / 0.0 per geom: a product masks the floor out
        self._free_adr = m.jnt_qposadr[np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)]
        self._clearance_points = self._geom_samples()
        self._root_of_body = m.body_rootid.copy()
        self._unit_range = np.arange(config.n_units)
        self._state_key, self._state = None, None  # see _contact_state
        self._ahead = None  # (schedule, period start times, valve commands) of a batch schedule, see advance
        self.t0 = self.data.time  # so that a divergence while settling reports its time
        self._settle(settle, candidates)
        self.t0 = self.data.time
        self.start_progress = self.progress()

    # -- placing -----------------------------------------------------------------------------

    def _geom_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Robot collision geoms as spheres: (geom, offset along its axis, radius) per sample."""
        m = self.model
        geoms, offs, rads = [], [], []
        for g in np.flatnonzero((self.unit_of_geom >= 0) & (m.geom_contype & 2 > 0)):
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                for u in np.linspace(-1.0, 1.0, 9):
                    geoms.append(g), offs.append(u * m.geom_size[g, 1]), rads.append(m.geom_size[g, 0])
            else:
                geoms.append(g), offs.append(0.0), rads.append(m.geom_size[g, 0])
        return np.array(geoms), np.array(offs), np.array(rads)

    def clearance(self) -> float:
        """Smallest gap between a robot geom and a wall now, m (negative: overlap; floor excluded).

        From :meth:`World.wall_distance` of points along every robot collision geom (exact on
        straight stretches, first order in radius / bend radius elsewhere).
        """
        g, off, rad = self._clearance_points
        d = self.data
        axis = d.geom_xmat[g].reshape(-1, 3, 3)[:, :, 2]
        pts = d.geom_xpos[g] + off[:, None] * axis
        return float(np.min(self.world.wall_distance(pts, floor=False) - rad))

    def _rigid_move(self, rotation: np.ndarray, pivot: np.ndarray, shift: np.ndarray) -> None:
        """Move every strut body rigidly: p -> rotation (p - pivot) + pivot + shift; velocities zeroed."""
        d = self.data
        qrot = np.zeros(4)
        mujoco.mju_mat2Quat(qrot, np.ascontiguousarray(rotation).ravel())
        for a in self._free_adr:
            d.qpos[a:a + 3] = rotation @ (d.qpos[a:a + 3] - pivot) + pivot + shift
            q = np.zeros(4)
            mujoco.mju_mulQuat(q, qrot, d.qpos[a + 3:a + 7].copy())
            d.qpos[a + 3:a + 7] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)

    def _place(self, s: float | None) -> float:
        """Lay the settled robot on :func:`start_line` at ``s``; returns the arc length used.

        Its rear end goes to the line's rear point, its axis onto the line, its bumpers face the
        side walls, and in open worlds its lowest geom sits 2 mm above the floor.
        """
        m, d = self.model, self.data
        robot = self.unit_of_geom >= 0
        reach = np.where(m.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE, m.geom_size[:, 0], 0.0)[robot]
        X = self.robot.node_positions()
        length = float(np.ptp(X.reshape(-1, 3) @ self._rotation[:, 0])) + 0.05
        rear, heading, up, s_used = start_line(self.world, s, length)
        self._start = StartPose(position=rear, heading=heading, up=up, s=s_used)
        target = _frame(heading, up, self.config.roll)
        self._rigid_move(target @ self._rotation.T, self.centroid(), np.zeros(3))
        self._rotation = target
        pts = d.geom_xpos[robot]
        off = self.centroid() - rear
        delta = -(off - (off @ heading) * heading)  # axis onto the line
        delta += (rear @ heading - np.min(pts @ heading - reach)) * heading  # rear end at the start
        if self.world.kind == "open":
            delta[2] = self.world.floor_z + 0.002 - np.min(pts[:, 2] - reach)
        self._rigid_move(np.eye(3), np.zeros(3), delta)
        return s_used

    def _settle(self, duration: float, candidates: list) -> None:
        """Narrow (Pattern 2, walls and gravity off), place, grip (Pattern 1, walls on), gravity on.

        Like a researcher placing the robot in the passage and pressurising it before the gait.
        """
        m = self.model
        contype, conaff = m.geom_contype[self.world_geoms].copy(), m.geom_conaffinity[self.world_geoms].copy()
        gravity = m.opt.gravity.copy()
        m.geom_contype[self.world_geoms] = 0
        m.geom_conaffinity[self.world_geoms] = 0
        m.opt.gravity[:] = 0
        narrow = np.zeros((self.config.n_units, 2))
        narrow[:, 1] = 1.0
        self.robot.set_valves(narrow)
        self.robot.step(int(round(duration / m.opt.timestep)))
        squeeze = self._choose_start(candidates)
        m.geom_contype[self.world_geoms] = contype
        m.geom_conaffinity[self.world_geoms] = conaff
        self.robot.set_valves(1.0 - narrow)
        n = int(round(duration / m.opt.timestep))
        if squeeze:
            # soft walls stiffened over SQUEEZE_TIME: they press the too-wide robot in gently
            solref = m.geom_solref[self.world_geoms].copy()
            k = max(1, int(round(SQUEEZE_TIME / m.opt.timestep / 10)))
            for w in np.linspace(1.0, 0.0, 10):
                m.geom_solref[self.world_geoms, 0] = solref[:, 0] + w * 0.1
                self.robot.step(k)
                n -= k
            m.geom_solref[self.world_geoms] = solref
        self.robot.step(max(n, 1))
        m.opt.gravity[:] = gravity
        self.check()

    def _choose_start(self, candidates: list) -> bool:
        """Place the robot at the first candidate start where it fits; returns whether it must be squeezed."""
        best = -np.inf
        for s in candidates:
            s_used = self._place(s)
            gap = self.clearance()
            if gap >= PLACEMENT_CLEARANCE:
                self.start_s = s_used
                return False
            half = float(self.world.radius_at(s_used))
            if self.world.kind == "open" and gap > -MAX_SQUEEZE:
                log.info("%s: passage (half-width %.1f mm) too narrow for the settled robot (clearance %.1f mm, "
                         "needs %.1f mm): squeezing it in", self.label, 1000 * half, 1000 * gap,
                         1000 * PLACEMENT_CLEARANCE)
                self.start_s = s_used
                return True
            best = max(best, gap)
            log.info("%s: start s = %.3f m rejected: the robot would be %.1f mm from the wall (needs %.1f mm)",
                     self.label, s_used, 1000 * gap, 1000 * PLACEMENT_CLEARANCE)
        raise PlacementError(f"no safe start in {self.label}: {len(candidates)} candidate(s) tried, best clearance "
                             f"{1000 * best:.1f} mm (needs {1000 * PLACEMENT_CLEARANCE:.0f} mm)")

    @property
    def time(self) -> float:
        """Episode time, s (zero at the end of settling)."""
        return self.data.time - self.t0

    def advance(self, duration: float) -> None:
        """Run the schedule for ``duration`` s (rounded to whole control periods), then check.

        A schedule with a ``batch(times)`` method (``TravellingWave``) is evaluated
        :data:`LOOKAHEAD` s ahead in one call and handed to :meth:`Robot.run` as ``ahead``, so the
        pressures and gains of later calls are already computed (the same numbers).
        """
        n = max(1, int(round(duration / (self._substeps * self.model.opt.timestep))))
        times = self._period_times(n)
        batch = getattr(self.schedule, "batch", None)
        if batch is None:
            self.robot.run([self.schedule(x) for x in times])
        else:
            la = self._ahead  # (schedule, times, commands, the robot's plan of them) still ahead
            if la is None or la[0] is not self.schedule or la[1][:n] != times:
                t_la = self._period_times(max(n, int(round(LOOKAHEAD / (self._substeps * self.model.opt.timestep)))))
                la = (self.schedule, t_la, batch(t_la), None)
            # the robot planned exactly these commands with the last call: continue without comparing
            if not self.robot.continue_plan(la[3], n):
                self.robot.run(la[2][:n], ahead=la[2][n:])
            self._ahead = (la[0], la[1][n:], la[2][n:], self.robot._plan)
        self.check()

    def _period_times(self, n: int) -> list:
        """Episode times at which the next ``n`` control periods start, as ``mj_step`` will count them."""
        h, k = self.model.opt.timestep, self._substeps
        t, times = self.data.time, []
        for _ in range(n):
            times.append(t - self.t0)
            for _ in range(k):
                t += h
        return times

    def check(self) -> None:
        """Raise :class:`SimulationDiverged` on non-finite state, MuJoCo warnings, absurd speed or,
        with ``sanity``, an implausible contact state (:meth:`sanity_figures` beyond the bounds)."""
        d = self.data
        reason = None
        counts = d.warning.number  # one array read: iterating the structs costs ~70 us
        # MuJoCo C calls, no numpy: a NaN or inf anywhere makes the norm non-finite, and the
        # L2 norm bounds the largest speed (linear and angular alike: be generous)
        speed = mujoco.mju_norm(d.qvel)
        if counts.any():
            reason = "MuJoCo warning " + ", ".join(mujoco.mjtWarning(i).name for i in np.flatnonzero(counts))
        elif not (math.isfinite(mujoco.mju_norm(d.qpos)) and math.isfinite(speed)):
            reason = "non-finite state (NaN/inf)"
        elif speed > MAX_SPEED / 0.01:
            reason = f"speed above {MAX_SPEED} m/s"
        elif self.sanity:
            state = self._contact_state(labels=False)
            pen, force = state["sanity_penetration"], state["sanity_force"]
            if pen > MAX_PENETRATION:
                reason = (f"physically implausible contact: a robot geom is {1000 * pen:.1f} mm inside a wall "
                          f"(bound {1000 * MAX_PENETRATION:.0f} mm)")
            elif force.max() > MAX_UNIT_FORCE:
                k = int(np.argmax(force))
                reason = (f"physically implausible contact: unit {k} is pressed by {force[k]:.0f} N "
                          f"(bound {MAX_UNIT_FORCE:.0f} N per unit)")
        if reason:
            raise SimulationDiverged(f"simulation diverged in {self.label} at t = {self.time:.3f} s: {reason}")

    def _contact_state(self, labels: bool = True) -> dict:
        """Robot-world contacts now and their per-unit figures, read from MuJoCo once per state.

        :meth:`check` (every frame), :meth:`contact_truth`, :meth:`contacts` and
        :meth:`gripping_units` all read this one table, cached until the state moves (the time,
        the contact count or their distances change: a rigid move at the same time changes the
        distances).  Python after ``mj_step`` runs on cold caches (each numpy call costs 1-3 us
        there), so it is built in as few array operations as the figures allow.  The guard needs
        only the sanity figures (``labels=False``); the rest (positions, normals, slip, the labels)
        is added to the same cached table the first time a reader asks for it, so a step that
        records nothing does not pay for it.

        Returns
        -------
        dict
            Per contact (c = robot-world contacts): ``pos`` (c, 3), ``normal`` (c, 3) from the
            wall into the robot, ``force`` (c,) normal force (elliptic cones: the first row of
            each contact), ``dist`` (c,), ``unit`` (c,), ``node`` (c,), ``body`` (c,) robot
            body, ``geom`` (c,) world geom, ``floor`` (c,) bool.  Per unit (U,):
            ``sanity_force`` (walls and floor), ``unit_force``, ``bilateral``, ``pad_slip``,
            ``penetration`` (walls only, see :meth:`contact_truth`); ``sanity_penetration``
            float (walls and floor).  With ``labels=False`` possibly only ``force``, ``dist``,
            ``unit``, ``sanity_force`` and ``sanity_penetration``.
        """
        d = self.data
        con = d.contact
        dist = con.dist  # (n,)
        n = len(dist)
        key = (d.time, n, float(dist.sum()) if n else 0.0)
        state = self._state
        if self._state_key != key:
            state = None
            if n:
                geom = con.geom
                u = self.unit_of_geom[geom]
                r0 = u[:, 0] >= 0
                keep = r0 ^ (u[:, 1] >= 0)  # exactly one side is the robot
                if keep.all():
                    idx = slice(None)
                else:
                    idx = np.flatnonzero(keep)
                    geom, u, r0, dist = geom[idx], u[idx], r0[idx], dist[idx]
                if len(dist):
                    state = self._sanity_table(idx, geom, u, r0, dist)
            if state is None:
                state = self._empty_state()
            self._state_key, self._state = key, state
        if labels and "_todo" in state:
            self._add_labels(state, con)
        return state

    def _empty_state(self) -> dict:
        """The table of :meth:`_contact_state` where the robot touches nothing."""
        U = self.config.n_units
        e = np.zeros(0, dtype=np.int64)
        z = np.zeros(U)
        return {"pos": np.zeros((0, 3)), "normal": np.zeros((0, 3)), "force": np.zeros(0), "dist": np.zeros(0),
                "unit": e, "node": e.copy(), "body": e.copy(), "geom": e.copy(), "floor": np.zeros(0, bool),
                "sanity_force": z, "sanity_penetration": 0.0, "unit_force": z, "bilateral": np.zeros(U, bool),
                "pad_slip": z, "penetration": z}

    def _sanity_table(self, idx, geom, u, r0, dist) -> dict:
        """What the guard reads for robot-world contacts ``idx`` (none empty): forces, units, figures."""
        d = self.data
        if r0.all():  # the usual order (the robot is geom 0): no per-contact selection
            rg, wg, unit = geom[:, 0], geom[:, 1], u[:, 0]
        elif not r0.any():
            rg, wg, unit = geom[:, 1], geom[:, 0], u[:, 1]
        else:
            rg, wg, unit = np.where(r0, geom[:, 0], geom[:, 1]), np.where(r0, geom[:, 1], geom[:, 0]), np.where(r0, u[:, 0], u[:, 1])
        addr = d.contact.efc_address[idx]
        force = d.efc_force[addr]
        if addr.min() < 0:  # a contact without constraint rows carries no force
            force[addr < 0] = 0.0
        np.maximum(force, 0.0, out=force)
        # per unit: one (U, c) table of the contacts each unit owns
        own = unit == self._unit_range[:, None]
        depth = own * -dist  # zero where the unit has no contact: penetration is at least 0
        return {"force": force, "dist": dist, "unit": unit, "sanity_force": own @ force,
                "sanity_penetration": max(0.0, float(depth.max())),
                "_todo": (idx, r0, rg, wg, own, depth)}

    def _add_labels(self, state: dict, con) -> None:
        """Complete a :meth:`_sanity_table` (same state) with positions, normals, slip and the labels."""
        d, U = self.data, self.config.n_units
        idx, r0, rg, wg, own, depth = state.pop("_todo")
        force, unit = state["force"], state["unit"]
        normal = con.frame[idx, :3]  # from geom 0 to geom 1
        if r0.all():
            normal = -normal
        elif not r0.any():
            normal = normal.copy()
        else:
            normal = normal * np.where(r0, -1.0, 1.0)[:, None]  # a new array: never write into MuJoCo's buffers
        pos = con.pos[idx]
        body = self.model.geom_bodyid[rg]
        fw = force * self.is_wall[wg]  # wall contacts only for the labels
        # velocity of the robot's material point at the contact (the walls are static): cvel is
        # [rot, lin] in world axes at the subtree centre of mass of the body's root (what
        # mj_objectVelocity shifts from); shift it to the contact point, keep its tangential part
        v = d.cvel[body]
        r = pos - d.subtree_com[self._root_of_body[body]]
        lin = v[:, 3:] + (v[:, _YZX] * r[:, _ZXY] - v[:, _ZXY] * r[:, _YZX])  # + w x r (w = v[:, :3])
        vn = np.einsum("ij,ij->i", lin, normal)
        slip = np.sqrt(np.maximum(np.einsum("ij,ij->i", lin, lin) - vn * vn, 0.0))
        unit_force = own @ fw
        wall_depth = depth * self.is_wall[wg]
        state.update({"pos": pos, "normal": normal, "node": self.node_of_geom[rg], "body": body, "geom": wg,
                      "floor": self.is_floor[wg], "unit_force": unit_force,
                      "pad_slip": np.divide(own @ (fw * slip), unit_force, out=np.zeros(U), where=unit_force > 0),
                      "penetration": np.maximum(wall_depth.max(axis=1), 0.0),
                      "bilateral": _pressed_from_opposite_sides(unit, normal, fw, CONTACT_FORCE, U)})

    def sanity_figures(self) -> tuple[float, np.ndarray]:
        """The physical-sanity figures now.

        Returns
        -------
        penetration : float
            Deepest robot-world penetration (floor included), m (0 if none).
        unit_force : (n_units,) float
            Summed normal force of the world (walls and floor) on each unit, N.
        """
        c = self._contact_state(labels=False)
        return c["sanity_penetration"], c["sanity_force"].copy()

    def contact_truth(self) -> dict:
        """Per-unit contact labels now (walls only: floor contacts are left out).

        Returns
        -------
        dict with, each ``(n_units,)``:
            ``unit_force`` float, N: summed wall normal force on the unit;
            ``bilateral`` bool: the walls press it from opposite sides (two contacts above
            :data:`CONTACT_FORCE` whose normals are more than 120 degrees apart);
            ``pad_slip`` float, m/s: tangential speed of the robot's material points at its wall
            contacts, weighted by their normal forces (0 where the unit touches no wall);
            ``penetration`` float, m: its deepest wall penetration (0 if none).
        """
        c = self._contact_state()
        return {k: c[k].copy() for k in ("unit_force", "bilateral", "pad_slip", "penetration")}

    # -- observations ------------------------------------------------------------------------

    def nodes(self) -> np.ndarray:
        """Node positions, ``(n_units, 12, 3) float``, m, world frame."""
        return self.robot.node_positions().copy()

    def unit_shapes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each unit's shape in its own frame and its pose (``simdata.frames``).

        Returns
        -------
        shape : (n_units, 12, 3) float
        R : (n_units, 3, 3) float
        t : (n_units, 3) float
        """
        X = self.nodes()
        R, t = frames.unit_pose(X)
        return np.einsum("kji,knj->kni", R, X - t[:, None, :]), R, t

    def thread_lengths(self) -> np.ndarray:
        """True thread lengths, ``(n_units, 24) float``, m."""
        return self.data.ten_length[self.robot.idx.thread_tendons].copy()

    def centroid(self) -> np.ndarray:
        """Centroid of all nodes, ``(3,) float``, m."""
        return self.robot.node_positions().reshape(-1, 3).mean(axis=0)

    def progress(self) -> float:
        """Arc length of the robot's centroid along the world's centre-line, m."""
        return float(self.world.nearest_centerline(self.centroid()[None])[0][0])

    def contacts(self) -> dict:
        """Robot-world contacts now (walls and floor).

        Returns
        -------
        dict with
            ``pos`` (c, 3) float m, ``normal`` (c, 3) float (unit, from the wall into the robot),
            ``force`` (c,) float N (normal force), ``unit`` (c,) int, ``node`` (c,) int (-1: rod),
            ``geom`` (c,) int (the world geom).
        """
        c = self._contact_state()
        return {k: c[k].copy() for k in ("pos", "normal", "force", "unit", "node", "geom")}

    def gripping_units(self, min_force: float = 0.01) -> np.ndarray:
        """Units pressed against opposite walls now, ``(n_units,) bool``.

        A unit grips when two of its wall contacts (each above ``min_force`` N) have normals more
        than 120 degrees apart (the wall pushes it from opposite sides).  Floor contacts alone do
        not count.
        """
        c = self._contact_state()
        return _pressed_from_opposite_sides(c["unit"], c["normal"], c["force"], min_force, self.config.n_units)


#: Index permutations for a row-wise cross product ``a x b = a[:, _YZX] b[:, _ZXY] - a[:, _ZXY] b[:, _YZX]``.
_YZX, _ZXY = np.array([1, 2, 0]), np.array([2, 0, 1])


def _pressed_from_opposite_sides(unit, normal, force, min_force: float, n_units: int) -> np.ndarray:
    """Units with two contacts above ``min_force`` whose normals are more than 120 deg apart, (n_units,) bool."""
    out = np.zeros(n_units, dtype=bool)
    strong = np.flatnonzero(force > min_force)
    if len(strong) >= 2:
        us, ns = unit[strong], normal[strong]
        opposed = (ns @ ns.T < -0.5) & (us[:, None] == us[None, :])
        out[us[opposed.any(axis=1)]] = True
    return out


__all__ = ["Simulation", "SimulationDiverged", "PlacementError", "placement", "start_line", "SETTLE_TIME",
           "PLACEMENT_CLEARANCE", "MAX_PENETRATION", "MAX_UNIT_FORCE"]
