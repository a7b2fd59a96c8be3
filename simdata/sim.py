"""The episode runner: the robot in a world, driven by a valve schedule, with divergence checks.

:class:`Simulation` is what the locomotion experiments, the dataset generator and the mapper all
step.  It places the robot at the world's entrance, lets it settle narrow (every unit on Pattern
2, walls and gravity off, so it fits even a 150 mm passage), then restores walls and gravity and
runs the schedule: the valve command is re-read every control period (``RobotConfig.control_dt``)
and ``mj_step`` runs the steps in between.  Anything non-finite or any MuJoCo warning raises
:class:`SimulationDiverged` naming the world, its seed and the time.
"""

from __future__ import annotations

import logging
from typing import Callable

import mujoco
import numpy as np

from . import frames
from .materials import Materials
from .robot import Robot, RobotConfig, build_spec, rest_nodes_world

log = logging.getLogger(__name__)

Schedule = Callable[[float], np.ndarray]

#: Settling time before an episode starts, s (about 6 pressure time constants).
SETTLE_TIME = 1.5
#: Speeds above this mean the integration has blown up, m/s (the robot crawls at mm/s).
MAX_SPEED = 20.0


class SimulationDiverged(RuntimeError):
    """The simulation produced NaNs, MuJoCo warnings or absurd speeds."""


def placement(world, config: RobotConfig, s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Origin and rotation that put the robot's rear end at arc length ``s`` of the centre-line.

    The robot lies straight along the centre-line tangent there (``World.start_pose``), rolled
    by ``config.roll`` from the world's up reference so its bumpers face the side walls.

    Returns
    -------
    origin : (3,) float
        Where the rest robot's frame (unit 0's centroid on the axis) goes, m.
    rotation : (3, 3) float
        Rest-robot frame -> world.
    """
    pose = world.start_pose(s)
    half_h = 0.5 * np.ptp(rest_nodes_world(1)[0][:, 0])  # unit 0's rear triangle is h/2 behind its centroid
    x, z = pose.heading, pose.up
    c, s_ = np.cos(config.roll), np.sin(config.roll)
    roll = np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
    R = np.stack([x, np.cross(z, x), z], axis=1) @ roll
    origin = pose.position + half_h * x
    return origin, R


class Simulation:
    """One robot in one world.

    Parameters
    ----------
    world : simdata.worlds.World
    schedule : callable
        ``schedule(t) -> (n_units, 2)`` valve commands, t in s from the end of settling.
    config : RobotConfig
    materials : Materials, optional
    start_s : float, optional
        Arc length of the robot's rear end (default: the world's start).
    settle : float
        Settling time, s (not part of the episode).
    """

    def __init__(self, world, schedule: Schedule, config: RobotConfig = RobotConfig(),
                 materials: Materials | None = None, start_s: float | None = None, settle: float = SETTLE_TIME):
        self.world, self.schedule, self.config = world, schedule, config
        self.label = f"world {world.name!r} seed {world.seed}"
        origin, rotation = placement(world, config, start_s)
        self._start = world.start_pose(start_s)
        spec = build_spec(config, world, origin, rotation, materials)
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
        self.t0 = self.data.time  # so that a divergence while settling reports its time
        self._settle(settle)
        self.t0 = self.data.time
        self.start_progress = self.progress()

    # -- running -----------------------------------------------------------------------------

    def _settle(self, duration: float) -> None:
        """Narrow (Pattern 2, walls and gravity off), recentre, grip (Pattern 1, walls on), gravity on.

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
        self._recentre()
        m.geom_contype[self.world_geoms] = contype
        m.geom_conaffinity[self.world_geoms] = conaff
        self.robot.set_valves(1.0 - narrow)
        self.robot.step(int(round(duration / m.opt.timestep)))
        m.opt.gravity[:] = gravity
        self.check()

    def _recentre(self) -> None:
        """Move the settled (longer, narrower) robot rigidly so it starts clear of every wall.

        Its rear end goes to the start pose along the heading, its axis onto the centre-line, and
        in open worlds its lowest geom 2 mm above the floor.
        """
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        robot = self.unit_of_geom >= 0
        reach = np.where(m.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE, m.geom_size[:, 0], 0.0)[robot]
        pts = d.geom_xpos[robot]
        start, heading = self._start.position, self._start.heading
        centroid = self.centroid()
        off = centroid - start
        delta = -(off - (off @ heading) * heading)  # axis onto the centre-line
        delta += (start @ heading - np.min(pts @ heading - reach)) * heading  # rear end at the start
        if self.world.kind == "open":
            delta[2] = self.world.floor_z + 0.002 - np.min(pts[:, 2] - reach)
        jnt = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        adr = m.jnt_qposadr[jnt]
        for a in adr:
            d.qpos[a:a + 3] += delta
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)

    @property
    def time(self) -> float:
        """Episode time, s (zero at the end of settling)."""
        return self.data.time - self.t0

    def advance(self, duration: float) -> None:
        """Run the schedule for ``duration`` s (rounded to whole control periods), then check."""
        h = self.model.opt.timestep
        t, times = self.data.time, []
        for _ in range(max(1, int(round(duration / (self._substeps * h))))):
            times.append(t - self.t0)  # the episode time each period starts at, as mj_step will count it
            for _ in range(self._substeps):
                t += h
        self.robot.run([self.schedule(x) for x in times])  # gains for all periods at once
        self.check()

    def check(self) -> None:
        """Raise :class:`SimulationDiverged` on non-finite state, MuJoCo warnings or absurd speed."""
        d = self.data
        reason = None
        counts = d.warning.number  # one array read: iterating the structs costs ~70 us
        warned = [mujoco.mjtWarning(i).name for i in np.flatnonzero(counts)] if counts.any() else []
        if warned:
            reason = "MuJoCo warning " + ", ".join(warned)
        elif not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            reason = "non-finite state (NaN/inf)"
        elif np.max(np.abs(d.qvel)) > MAX_SPEED / 0.01:  # angular velocities count too: be generous
            reason = f"speed above {MAX_SPEED} m/s"
        if reason:
            raise SimulationDiverged(f"simulation diverged in {self.label} at t = {self.time:.3f} s: {reason}")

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
        """Robot-wall contacts now.

        Returns
        -------
        dict with
            ``pos`` (c, 3) float m, ``normal`` (c, 3) float (unit, from the wall into the robot),
            ``force`` (c,) float N (normal force), ``unit`` (c,) int, ``node`` (c,) int (-1: rod),
            ``geom`` (c,) int (the world geom).
        """
        d = self.data
        n = d.ncon
        if n == 0:
            z = np.zeros((0, 3))
            e = np.zeros(0, dtype=np.int64)
            return {"pos": z, "normal": z.copy(), "force": np.zeros(0), "unit": e, "node": e.copy(), "geom": e.copy()}
        con = d.contact
        geom = np.asarray(con.geom[:n])
        u = self.unit_of_geom[geom]
        keep = (u[:, 0] < 0) ^ (u[:, 1] < 0)  # exactly one side is the robot
        geom, u = geom[keep], u[keep]
        robot_side = np.where(u[:, 0] >= 0, 0, 1)
        rows = np.arange(len(geom))
        rg = geom[rows, robot_side]
        wg = geom[rows, 1 - robot_side]
        normal = np.asarray(con.frame[:n])[keep, :3].copy()
        normal[robot_side == 0] *= -1.0  # MuJoCo's normal points from geom1 to geom2
        addr = np.asarray(con.efc_address[:n])[keep]
        force = np.where(addr >= 0, d.efc_force[np.maximum(addr, 0)], 0.0)  # elliptic cone: row 0 = normal
        return {"pos": np.asarray(con.pos[:n])[keep].copy(), "normal": normal, "force": force,
                "unit": self.unit_of_geom[rg], "node": self.node_of_geom[rg], "geom": wg}

    def gripping_units(self, min_force: float = 0.01) -> np.ndarray:
        """Units pressed against opposite walls now, ``(n_units,) bool``.

        A unit grips when two of its wall contacts (each above ``min_force`` N) have normals more
        than 120 degrees apart (the wall pushes it from opposite sides).  Floor contacts alone do
        not count.
        """
        c = self.contacts()
        out = np.zeros(self.config.n_units, dtype=bool)
        for k in range(self.config.n_units):
            nk = c["normal"][(c["unit"] == k) & (c["force"] > min_force)]
            if len(nk) >= 2:
                out[k] = np.min(nk @ nk.T) < -0.5
        return out


__all__ = ["Simulation", "SimulationDiverged", "placement", "SETTLE_TIME"]
