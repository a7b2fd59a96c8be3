"""The MuJoCo model of the N-unit soft tensegrity robot, built in code with ``mujoco.MjSpec``.

Modelling decisions (see ``docs/robot.md`` for the why):

* Every strut is a free body: a capsule (radius 3 mm, L = 130 mm between node centres) with a
  sphere at each end for the tip component (Fig. 10a).  The robot's 397 g (paper, without tubes)
  is spread evenly over the 6N struts, 60 % in the rod and 20 % in each tip.
* Threads (24 per unit) and muscles (12 per unit: Pattern 1 and 2, 6 each) are spatial tendons
  between strut-end sites; a muscle runs Y -> Z -> X -> Y -> Z, so its length is 2L plus its
  triangle's two threads, exactly as in the static model.  The two Y -> Z legs run along one
  rigid strut (constant length, no net force or torque on it), so the tendon is routed Z -> X -> Y
  and the constant 2L is folded into the actuator gain (:meth:`Robot.muscle_lengths`).
* Forces come from the same material laws as the static model (``simdata.materials``), applied
  each step by a ``motor`` actuator per tendon whose control is set between ``mj_step1`` and
  ``mj_step2`` (positions are current, so the law is realised exactly; see :class:`Robot`).  The
  bend friction of the chosen variant scales the muscle tension (``params.Friction``).
* Pressure per valve set (unit, pattern) follows its valve command with a first-order lag.
* Units are joined as in Fig. 14: the top triangle of unit k and the bottom triangle of unit k+1
  coincide at rest and each pair of coincident nodes is pinned by a ``connect`` equality (a pin
  joint: no rotation is locked).
* Robot geoms collide with the world (contype 2, conaffinity 1) but not with each other.
"""

from __future__ import annotations

import dataclasses
import logging

import mujoco
import numpy as np

from . import frames, t6
from .materials import Materials, load_materials
from .style import style_scene
from .params import GEOMETRY, SUPPLY, Friction, UnitGeometry, friction_variant

log = logging.getLogger(__name__)

# Paper frame (unit axis z) -> world (robot axis x): the cyclic permutation (x, y, z) -> (z, x, y).
AXIS_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
WAIST, TOP, BOTTOM = t6.WAIST, t6.TOP, t6.BOTTOM  # node sets live in t6
#: Six anti-slip bumpers per unit (all waist nodes), as for the vertical pipe (Sec. IV-B.3).
VERTICAL_BUMPERS = t6.WAIST_NAMES
MAX_MUSCLE_FORCE = 100.0  # N; only a clamp (Eq. 10 at 0.5 MPa is < 10 N over the working range)
#: Period of the strut spin hold's torque update, s (a whole number of control periods).
SPIN_PERIOD = 0.02
IMU_STRUT = t6.IMU_STRUT  # defined with the topology
GRAVITY = 9.81
"""Gravitational acceleration of the simulated world (MuJoCo's default), m/s^2, along -z."""


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Everything the builder needs; validated on construction.

    Attributes
    ----------
    n_units : int
    variant : str
        Static-model variant for the muscle bend friction: ``calibrated`` or ``frictionless``.
    total_mass : float
        kg, struts and tips of all units (paper: 0.397 kg).
    tip_radius : float
        Radius of the tip-component sphere at each node, m.
    bumper_nodes : tuple of str
        Nodes of each unit that carry an anti-slip bumper (their own friction).  The default pair
        (A1^2, A2^1) are diametrically opposite waist nodes: the robot is rolled so that they face
        the two side walls (Fig. 14); ``VERTICAL_BUMPERS`` gives all six waist nodes (Sec. IV-B.3).
    bumper_radius, bumper_offset : float
        The pad is a sphere of this radius whose centre sits ``bumper_offset`` outward (radially,
        at rest) from its node, so it reaches ``bumper_offset + bumper_radius`` (25 mm) beyond
        the node: sized so a gripping unit (waist radius 87 mm) touches walls up to about 225 mm
        apart and an extending one (53 mm) clears 150 mm walls but for a light drag (Figs. 16-17).
    bumper_friction, strut_friction : float
    thread_damping, muscle_damping : float
        Tendon damping, N s/m (rubber and muscle viscosity; keeps the chain from ringing).
    spin_stiffness, spin_damping, spin_armature : float
        The torsional hold of each strut about its own axis: N m/rad toward its rest orientation
        relative to the unit, N m s/rad, and kg m^2 added to that one dof.  Threads and muscles
        attach on the strut axis in the model, so without it nothing resists a strut's spin (a
        null mode) and wall friction on the offset bumpers spun struts at 27-120 rad/s; on the
        robot the threads leave the tip component through off-axis holes and hold it.  0.02 N m/rad
        turns a bumper ~15 deg under the ~5 mN m its friction exerts; the armature keeps the
        spin's natural frequency (14 rad/s) well below the rate at which the torque is updated
        (every :data:`SPIN_PERIOD`, 20 ms) (``docs/robot.md``, "Strut spin").
    pressure_tau : float
        First-order time constant from valve to muscle pressure, s.
    supply_pressure : float
        Pa.
    timestep : float
        s.  Default 1/300 s (3.33 ms, was 2.5 ms): the physics figures hold (``docs/robot.md``,
        "Time step"); 4 and 5 ms do not.
    control_dt : float
        Period of the pressure/muscle-gain update, s (a multiple of ``timestep``; 20 ms, the
        50 Hz frame, must be a whole number of them).  Default 1/150 s (2 steps).
    impratio : float
        Ratio of frictional to normal constraint impedance (MuJoCo ``opt.impratio``).
    noslip_iterations : int
        MuJoCo's post-solve no-slip iterations.  Default 5: without them MuJoCo's regularised
        friction lets gripping pads creep ~1.5 mm/s per newton of load far inside the friction
        cone; 5 iterations remove the creep (< 0.01 mm/s at 1 N, ``tests/test_sim.py``) at a few
        per cent of run time.  See ``docs/robot.md`` ("Friction without creep").
    gravity : bool
    contact_solref, contact_solimp, joint_solref, joint_solimp : tuple of float
        Time constants are used as given: MuJoCo's ``refsafe`` clamp to 2 ``timestep`` is
        disabled (:func:`configure_options`), so the 5 ms contacts and joints stay 5 ms.
    contact_margin : float
        MuJoCo geom margin of the robot's collision geoms, m (default 0; studied, no gain).
    """

    n_units: int = 5
    variant: str = "calibrated"
    total_mass: float = 0.397
    tip_radius: float = 0.006
    bumper_nodes: tuple = ("A1^2", "A2^1")
    bumper_radius: float = 0.010
    bumper_offset: float = 0.015
    bumper_friction: float = 1.2
    strut_friction: float = 0.3
    thread_damping: float = 0.8
    spin_stiffness: float = 0.02
    spin_damping: float = 0.005
    spin_armature: float = 1e-4
    muscle_damping: float = 0.2
    pressure_tau: float = 0.45
    supply_pressure: float = SUPPLY.pressure
    timestep: float = 1.0 / 300.0
    control_dt: float = 1.0 / 150.0
    impratio: float = 1.0
    muscle_friction: str = "factor"
    friction_solref: tuple = (0.004, 1.0)
    friction_solimp: tuple = (0.9999, 0.99999, 0.001, 0.5, 2.0)
    noslip_iterations: int = 5
    gravity: bool = True
    contact_solref: tuple = (0.005, 1.0)
    contact_solimp: tuple = (0.9, 0.95, 0.001, 0.5, 2.0)
    joint_solref: tuple = (0.005, 1.0)
    joint_solimp: tuple = (0.99, 0.999, 0.001, 0.5, 2.0)
    contact_margin: float = 0.0

    def __post_init__(self):
        friction_variant(self.variant)
        if self.muscle_friction not in ("coulomb", "factor"):
            raise ValueError(f"muscle_friction must be 'coulomb' or 'factor', got {self.muscle_friction!r}")
        if not 1 <= self.n_units <= 20:
            raise ValueError(f"n_units must be 1-20, got {self.n_units}")
        for name in self.bumper_nodes:
            if name not in t6.NODE_INDEX:
                raise ValueError(f"unknown bumper node {name!r}; nodes are {', '.join(t6.NODE_NAMES)}")
        for field in ("total_mass", "tip_radius", "bumper_radius", "pressure_tau", "timestep", "control_dt",
                      "supply_pressure"):
            if not getattr(self, field) > 0:
                raise ValueError(f"{field} must be positive")

    @property
    def friction(self) -> Friction:
        return friction_variant(self.variant)

    @property
    def roll(self) -> float:
        """Roll about the robot axis (rad) that turns the first bumper node toward the rest frame's +y."""
        if not self.bumper_nodes:
            return 0.0
        p = rest_nodes_world(1)[0, t6.NODE_INDEX[self.bumper_nodes[0]]]
        return -float(np.arctan2(p[2], p[1]))


def rest_nodes_world(n_units: int, geometry: UnitGeometry = GEOMETRY, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Rest node positions of the whole robot, ``(n_units, 12, 3) float``, m, robot axis +x.

    Unit k is unit 0 turned by k*180 deg about its axis and moved k*h along it, so that its bottom
    triangle coincides with unit k-1's top triangle.  Unit 0 is the tail (smallest x).
    """
    L = geometry.strut_length
    q = t6.rest_reduced(L)
    X = t6.nodes_from_reduced(q, L)
    centre = X.mean(axis=0)
    h = q[3]
    flip = np.diag([-1.0, -1.0, 1.0])
    out = []
    for k in range(n_units):
        Xk = (X - centre) @ (flip.T if k % 2 else np.eye(3)) + np.array([0, 0, k * h])
        out.append(Xk @ AXIS_TO_WORLD.T + np.asarray(origin))
    return np.array(out)


@dataclasses.dataclass
class RobotIndex:
    """Names and ids that tie the compiled model back to the topology.

    Attributes
    ----------
    strut_bodies : (n, 6) int
    node_sites : (n, 12) int
    thread_tendons : (n, 24) int
    muscle_tendons : (n, 2, 6) int
        [unit, pattern-1, muscle].
    muscle_actuators : (n, 2, 6) int
    robot_geoms : (m,) int
    bumper_geoms : (n, k) int
    node_of_geom : dict[int, tuple[int, int]]
        Tip/bumper geom id -> (unit, node).
    imu_sites : (n,) int
    imu_dofs : (n,) int
        First dof of the free joint of the strut body carrying each unit's IMU site (at the body's origin) (linear velocity in the world, then angular in the body).
    imu_qpos : (n,) int
        First ``qpos`` address of that joint (position, then the body's quaternion).
    """

    strut_bodies: np.ndarray
    node_sites: np.ndarray
    thread_tendons: np.ndarray
    muscle_tendons: np.ndarray
    muscle_actuators: np.ndarray
    robot_geoms: np.ndarray
    bumper_geoms: np.ndarray
    node_of_geom: dict
    imu_sites: np.ndarray
    imu_dofs: np.ndarray
    imu_qpos: np.ndarray


def _name(unit: int, what: str) -> str:
    return f"u{unit}_{what.replace('^', '')}"


def add_robot(spec: mujoco.MjSpec, config: RobotConfig, origin=(0.0, 0.0, 0.0), rotation=None,
              geometry: UnitGeometry = GEOMETRY, materials: Materials | None = None) -> None:
    """Add the robot's bodies, tendons, actuators and joints to ``spec``.

    Parameters
    ----------
    origin : (3,) float
        Where the rest robot's frame is placed; ``rotation`` (3, 3) turns its +x axis (default none).
    materials : Materials, optional
        Laws for the thread springs (default: the shipped tables).
    """
    rubber = _rubber(materials, geometry)
    thread_coef, err = rubber.native_cubic()
    if err > 0.01:
        log.warning("native thread spring deviates from the rubber law by %.1f %% of its largest load", 100 * err)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    origin = np.asarray(origin, dtype=float)
    nodes = rest_nodes_world(config.n_units, geometry) @ R.T + origin
    axis = R[:, 0]
    n_struts = 6 * config.n_units
    m_strut = config.total_mass / n_struts
    cls, bumper_cls = _contact_classes(spec, config)
    for k in range(config.n_units):
        for s, (a, b) in enumerate(t6.STRUTS):
            pa, pb = nodes[k, a], nodes[k, b]
            mid = 0.5 * (pa + pb)
            Rb = _strut_rotation(pa, pb)
            body = spec.worldbody.add_body(name=_name(k, f"strut{t6.STRUT_NAMES[s]}"), pos=mid, quat=_quat(Rb))
            body.sleep = mujoco.mjtSleepPolicy.mjSLEEP_NEVER  # see configure_options: only the static world "sleeps"
            body.add_freejoint()
            half = Rb.T @ (0.5 * (pb - pa))  # body frame: z along the strut
            body.add_geom(default=cls, name=_name(k, f"rod{t6.STRUT_NAMES[s]}"), type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=np.concatenate([-half, half]), size=[geometry.strut_radius, 0, 0],
                          mass=0.6 * m_strut, rgba=[0.9, 0.9, 0.85, 1])
            for node, rel in ((a, -half), (b, half)):
                name = t6.NODE_NAMES[node]
                body.add_site(name=_name(k, name), pos=rel, size=[0.002, 0, 0])
                bumper = name in config.bumper_nodes
                pos = rel
                if bumper:
                    radial = nodes[k, node] - origin
                    radial = radial - (radial @ axis) * axis
                    pos = rel + config.bumper_offset * Rb.T @ radial / np.linalg.norm(radial)
                body.add_geom(default=bumper_cls if bumper else cls, name=_name(k, ("bumper_" if bumper else "tip_") + name),
                              type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=pos,
                              size=[config.bumper_radius if bumper else config.tip_radius, 0, 0],
                              mass=0.2 * m_strut, rgba=[0.1, 0.1, 0.1, 1] if bumper else [0.3, 0.5, 0.9, 1])
        for j, (a, b) in enumerate(t6.THREADS):
            # the rubber law as a native deadband spring: tension-only, computed inside mj_step
            ten = spec.add_tendon(name=_name(k, f"thread{j}"), damping=[config.thread_damping, 0, 0],
                                  stiffness=list(thread_coef), springlength=[0.0, rubber.natural_length],
                                  rgba=[0.8, 0.3, 0.1, 1], width=0.001)
            ten.wrap_site(_name(k, t6.NODE_NAMES[a]))
            ten.wrap_site(_name(k, t6.NODE_NAMES[b]))
        for pattern in (1, 2):
            for m, tri in enumerate(t6.PATTERNS[pattern]):
                tname = _name(k, f"muscle{pattern}_{m}")
                ten = spec.add_tendon(name=tname, damping=[config.muscle_damping, 0, 0],
                                      solref_friction=config.friction_solref, solimp_friction=config.friction_solimp,
                                      rgba=[0.2, 0.7, 0.2, 1] if pattern == 1 else [0.6, 0.2, 0.7, 1], width=0.0015)
                # the 4/3 route Y -> Z -> X -> Y -> Z less its two Y -> Z legs along the rigid strut:
                # they add a constant 2L and apply no net force or torque to the strut, so the tendon
                # runs Z -> X -> Y and Robot folds 2L into the affine gain (Robot.muscle_lengths)
                for node in tri.route[1:4]:
                    ten.wrap_site(_name(k, t6.NODE_NAMES[node]))
                # Eq. 10 is affine in the route length: force = gainprm[0] + gainprm[1] * l at ctrl 1;
                # Robot sets gainprm from the current pressure; forcerange keeps it pull-only.
                spec.add_actuator(name=tname, target=tname, trntype=mujoco.mjtTrn.mjTRN_TENDON,
                                  gaintype=mujoco.mjtGain.mjGAIN_AFFINE, gainprm=[0.0] * 10,
                                  biastype=mujoco.mjtBias.mjBIAS_NONE,
                                  forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE, forcerange=[-MAX_MUSCLE_FORCE, 0.0])
    _add_imus(spec, nodes, axis, origin, config.n_units)
    _add_strut_stops(spec, nodes, geometry)
    for k in range(config.n_units - 1):
        for top, bottom in zip(TOP, BOTTOM):
            if not np.allclose(nodes[k, top], nodes[k + 1, bottom], atol=1e-9):
                raise RuntimeError(f"units {k} and {k + 1} do not meet at their joint nodes")
            spec.add_equality(type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_SITE,
                              name1=_name(k, t6.NODE_NAMES[top]), name2=_name(k + 1, t6.NODE_NAMES[bottom]),
                              solref=config.joint_solref, solimp=config.joint_solimp)


ROBOT_CLASS = "robot"
"""MjSpec default class of the robot's collision geoms (``robot_bumper`` below it for the pads)."""


def _contact_classes(spec: mujoco.MjSpec, config: RobotConfig):
    """The robot's contact settings, once, as MuJoCo default classes (like the walls' ``wall`` class).

    Robot geoms collide with the world (contype 2, conaffinity 1) but not with each other.
    """
    cls = spec.find_default(ROBOT_CLASS) or spec.add_default(ROBOT_CLASS, spec.default)
    cls.geom.contype, cls.geom.conaffinity, cls.geom.condim = 2, 1, 3
    cls.geom.friction = [config.strut_friction, 0.005, 0.0001]
    cls.geom.solref = list(config.contact_solref)
    cls.geom.solimp = list(config.contact_solimp)
    cls.geom.margin = config.contact_margin
    pad = spec.find_default(ROBOT_CLASS + "_bumper") or spec.add_default(ROBOT_CLASS + "_bumper", cls)
    pad.geom.contype, pad.geom.conaffinity, pad.geom.condim = 2, 1, 3
    pad.geom.friction = [config.bumper_friction, 0.005, 0.0001]
    pad.geom.solref = list(config.contact_solref)
    pad.geom.solimp = list(config.contact_solimp)
    pad.geom.margin = config.contact_margin
    return cls, pad


def _strut_rotation(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Body frame of the strut from node ``pa`` to ``pb``: z along the strut (so dof 5 of its free joint is its spin)."""
    z = (pb - pa) / np.linalg.norm(pb - pa)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


def _add_imus(spec: mujoco.MjSpec, nodes: np.ndarray, axis: np.ndarray, origin: np.ndarray, n_units: int) -> None:
    """One MEMS IMU per unit: a site at the midpoint (the body origin) of strut :data:`IMU_STRUT`.

    Sensor frame: x along the strut (node X_1^1 -> X_1^2), z away from the robot's axis at rest,
    y = z x x.  :meth:`Robot.imu` reads the site's rotation and specific force from the joint
    state; ``simdata.sensors.ImuModel`` turns them into readings.  No MuJoCo ``gyro`` or
    ``accelerometer``: the accelerometer reads the forward pass's ``qacc``, which under
    ``implicitfast`` with the threads' damping is not the acceleration the integrator applies
    (docs/robot.md, "Per-unit IMU").
    """
    s = t6.STRUT_NAMES.index(IMU_STRUT)
    a, b = t6.STRUTS[s]
    for k in range(n_units):
        axes = frames.imu_axes(nodes[k, a], nodes[k, b], origin, axis)
        quat = _quat(_strut_rotation(nodes[k, a], nodes[k, b]).T @ axes)
        body = spec.body(_name(k, f"strut{IMU_STRUT}"))
        site = _name(k, "imu")
        body.add_site(name=site, pos=[0, 0, 0], quat=quat, size=[0.004, 0.003, 0.001],
                      type=mujoco.mjtGeom.mjGEOM_BOX, rgba=[0.1, 0.6, 0.1, 1])


def _add_strut_stops(spec: mujoco.MjSpec, nodes: np.ndarray, geometry: UnitGeometry) -> None:
    """Strut-strut contact: the static model's 15 mm stop (a tip component touching a strut).

    One explicit, frictionless contact pair per two rods of the same unit, with a margin that
    makes the two 3 mm rods act as capsules of radius ``contact_distance / 2``: contact (and its
    solref/solimp, MuJoCo's defaults) starts where the axes come within ``contact_distance``,
    exactly as two invisible stop capsules of that radius would.  Neighbouring units, which meet
    at joint nodes, never test each other (mujoco.md: shared nodes report false overlaps); nor do
    units two or more apart (they never come close).  Explicit pairs skip the broadphase and
    midphase, so the struts' own bounding volumes stay those of the visible geoms.
    """
    margin = geometry.contact_distance - 2 * geometry.strut_radius
    for k in range(nodes.shape[0]):
        rods = [_name(k, f"rod{name}") for name in t6.STRUT_NAMES]
        for i, a in enumerate(rods):
            for b in rods[i + 1:]:
                spec.add_pair(name=f"{a}_{b[len(_name(k, '')):]}_stop", geomname1=a, geomname2=b, condim=1,
                              margin=margin)


def configure_options(spec: mujoco.MjSpec, config: RobotConfig) -> None:
    """Integrator and solver settings measured to work for this robot (``docs/robot.md``)."""
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.gravity = [0, 0, -GRAVITY] if config.gravity else [0, 0, 0]
    spec.option.impratio = config.impratio
    spec.option.noslip_iterations = config.noslip_iterations
    # solref time constants as configured (5 ms), not clamped to 2 timesteps (docs/robot.md "Time step")
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_REFSAFE
    # MuJoCo's sleep machinery also skips the static world's geoms in mj_kinematics (their poses
    # are computed once): ~25 us per step with 1876 wall tiles.  The robot's trees are marked
    # mjSLEEP_NEVER (add_robot), so nothing ever falls asleep and the dynamics are bit-identical
    # (docs/robot.md, "Speed").
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP


def index_model(model: mujoco.MjModel, n_units: int) -> RobotIndex:
    """Look up the ids of the robot's elements in a compiled model."""
    def ids(obj, names):
        return np.array([mujoco.mj_name2id(model, obj, n) for n in names], dtype=np.int64)

    o = mujoco.mjtObj
    strut = np.array([ids(o.mjOBJ_BODY, [_name(k, f"strut{s}") for s in t6.STRUT_NAMES]) for k in range(n_units)])
    sites = np.array([ids(o.mjOBJ_SITE, [_name(k, n) for n in t6.NODE_NAMES]) for k in range(n_units)])
    thr = [[_name(k, f"thread{j}") for j in range(24)] for k in range(n_units)]
    mus = [[[_name(k, f"muscle{p}_{m}") for m in range(6)] for p in (1, 2)] for k in range(n_units)]
    node_of_geom, bumpers, geoms = {}, [], []
    for k in range(n_units):
        row = []
        for n, name in enumerate(t6.NODE_NAMES):
            for prefix in ("tip_", "bumper_"):
                g = mujoco.mj_name2id(model, o.mjOBJ_GEOM, _name(k, prefix + name))
                if g >= 0:
                    node_of_geom[g] = (k, n)
                    geoms.append(g)
                    if prefix == "bumper_":
                        row.append(g)
        bumpers.append(row)
        geoms += [mujoco.mj_name2id(model, o.mjOBJ_GEOM, _name(k, f"rod{s}")) for s in t6.STRUT_NAMES]
    imu_sites = ids(o.mjOBJ_SITE, [_name(k, "imu") for k in range(n_units)])
    imu_joints = model.body_jntadr[model.site_bodyid[imu_sites]]
    return RobotIndex(
        imu_sites=imu_sites, imu_dofs=model.jnt_dofadr[imu_joints],
        imu_qpos=model.jnt_qposadr[imu_joints],
        strut_bodies=strut, node_sites=sites,
        thread_tendons=np.array([ids(o.mjOBJ_TENDON, r) for r in thr]),
        muscle_tendons=np.array([[ids(o.mjOBJ_TENDON, p) for p in u] for u in mus]),
        muscle_actuators=np.array([[ids(o.mjOBJ_ACTUATOR, p) for p in u] for u in mus]),
        robot_geoms=np.array(sorted(geoms)), bumper_geoms=np.array(bumpers, dtype=np.int64), node_of_geom=node_of_geom)


@dataclasses.dataclass
class _Plan:
    """Precomputed control periods of :meth:`Robot.run`: commands, gain rows, end pressures; ``pos`` is the next."""

    valves: np.ndarray
    rows: np.ndarray
    pressure: np.ndarray
    start: np.ndarray
    pos: int = 0


class Robot:
    """A compiled robot model with its force laws and pneumatic state.

    Thread forces are MuJoCo's native deadband springs (the rubber law's cubic fit, see
    :meth:`simdata.materials.RubberLaw.native_cubic`), so they are exact at every step.  Muscle
    forces follow Eq. 10, which is affine in the route length: every control period
    (``config.control_dt``) the pressure of each valve set is advanced by the exact solution of
    the first-order lag, and each muscle actuator's affine gain is set to Eq. 10 at that period's
    mean pressure.  ``mj_step`` then runs the period's steps in C with no Python in between.

    Valve commands are ``(n_units, 2)`` in [0, 1]: column 0 is Pattern 1 (grip: axial
    contraction, radial expansion), column 1 Pattern 2 (extend).

    Parameters
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    config : RobotConfig
    materials : Materials, optional
        Defaults to the shipped tables at the configured natural length.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, config: RobotConfig,
                 materials: Materials | None = None, geometry: UnitGeometry = GEOMETRY):
        self.model, self.data, self.config = model, data, config
        self.rubber = _rubber(materials, geometry)
        self.muscle = (materials or load_materials(None, geometry.natural_length)).muscle
        self.thread_coef = self.rubber.native_cubic()[0]
        self.idx = index_model(model, config.n_units)
        self.muscle_rest_length = t6.muscle_rest_length(geometry.strut_length, geometry.muscle_slack_factor)
        self.capstan = config.friction.capstan_factor
        #: ten_length of a muscle tendon + this = its 4/3 route (the two same-strut Y-Z legs, 2L).
        self.muscle_route_offset = 2.0 * geometry.strut_length
        self.valves = np.zeros((config.n_units, 2))
        self.pressure = np.zeros((config.n_units, 2))
        self._substeps = max(1, int(round(config.control_dt / model.opt.timestep)))
        self._imu_site_quat = model.site_quat[self.idx.imu_sites].copy()  # sensor frame in its strut body
        self._imu_qpos = self.idx.imu_qpos[:, None] + np.arange(3, 7)
        self._imu_lin = self.idx.imu_dofs[:, None] + np.arange(3)
        self._imu_ang = self._imu_lin + 3
        self._imu_ref = self._imu_state()
        self._imu_acc = np.zeros((config.n_units, 3))  # world acceleration of the last interval
        self._thr_t = self.idx.thread_tendons.ravel()
        self._mus_t, self._mus_a = self.idx.muscle_tendons.ravel(), self.idx.muscle_actuators.ravel()
        data.ctrl[self._mus_a] = 1.0
        self._set_muscle_gains(self.pressure)
        # a strut's spin about its own axis is a null mode of the model (threads and muscles attach
        # on the axis); the real tip component holds them off-axis: a torsional hold on that dof
        self._bodies = self.idx.strut_bodies.ravel()
        b = self._bodies  # a slice where the strut bodies are contiguous (they are): no gather
        self._body_rows = slice(int(b[0]), int(b[0]) + len(b)) if np.array_equal(b, np.arange(b[0], b[0] + len(b))) else b
        self._spin_dof = model.jnt_dofadr[model.body_jntadr[self._bodies]] + 5
        model.dof_damping[self._spin_dof] = config.spin_damping
        model.dof_armature[self._spin_dof] = config.spin_armature
        self._spin0 = self._spin_angle()
        self._plan: _Plan | None = None
        self._spin_count = 0
        self._spin_every = max(1, int(round(SPIN_PERIOD / (self._substeps * model.opt.timestep))))
        a = self._mus_a
        self._mus_slice = slice(int(a[0]), int(a[0]) + len(a)) if np.array_equal(a, np.arange(a[0], a[0] + len(a))) else a
        # views into MuJoCo's buffers where the rows are contiguous (they are; the buffers live as
        # long as model and data): no new wrapper and no gather per control period
        sd = self._spin_dof
        spin = slice(int(sd[0]), int(sd[0]) + 6 * len(sd), 6) if np.array_equal(sd, sd[0] + 6 * np.arange(len(sd))) else None
        self._views = {
            "gain": model.actuator_gainprm[self._mus_slice, :2] if isinstance(self._mus_slice, slice) else None,
            "spin": data.qfrc_applied[spin] if spin is not None else None,
            "xpos": data.xpos[self._body_rows] if isinstance(self._body_rows, slice) else None,
            "xmat": data.xmat[self._body_rows] if isinstance(self._body_rows, slice) else None,
        }

    def _spin_angle(self) -> np.ndarray:
        """Each strut's spin: angle of its body x about its axis from the unit's outward radial, (6n,) rad.

        With r the strut's offset from its unit's centre, sin = (r x bx) . axis = -r . by (the
        body frame is right-handed, z the axis) and cos = r . bx; r's axial part drops out of both.
        """
        views = getattr(self, "_views", None)
        if views is None or views["xpos"] is None:
            xpos, xmat = self.data.xpos[self._body_rows], self.data.xmat[self._body_rows]
        else:
            xpos, xmat = views["xpos"], views["xmat"]
        p = xpos.reshape(self.config.n_units, 6, 3)
        r = (p - p.mean(axis=1, keepdims=True)).reshape(-1, 3)
        c = np.einsum("ij,ijk->ik", r, xmat.reshape(-1, 3, 3))  # r . (body x, y, z) per strut
        return np.arctan2(-c[:, 1], c[:, 0])

    def _hold_spin(self) -> None:
        """Torsional spring on each strut's spin dof toward its rest angle (held over a control period)."""
        err = np.remainder(self._spin_angle() - self._spin0 + np.pi, 2.0 * np.pi) - np.pi
        view = self._views["spin"]
        if view is not None:
            view[:] = -self.config.spin_stiffness * err
        else:
            self.data.qfrc_applied[self._spin_dof] = -self.config.spin_stiffness * err

    def set_valves(self, valves) -> None:
        """Valve commands, ``(n_units, 2)`` of 0/1 (or fractions of the supply pressure)."""
        v = np.asarray(valves, dtype=float)
        if v.shape != self.valves.shape:
            raise ValueError(f"valves must have shape {self.valves.shape}, got {v.shape}")
        self.valves = np.clip(v, 0.0, 1.0)

    def thread_tensions(self) -> np.ndarray:
        """Thread tensions MuJoCo applies now (native spring, no damping), ``(n_units, 24) float``, N."""
        dx = np.maximum(self.data.ten_length[self._thr_t] - self.rubber.natural_length, 0.0)
        k1, k2, k3 = self.thread_coef
        return (dx * (k1 + dx * (k2 + dx * k3))).reshape(self.config.n_units, 24)

    @property
    def pull_scale(self) -> float:
        """Actuator force / Eq. 10 tension: (c + 1/c) / 2 with Coulomb bend friction, else c."""
        c = self.capstan
        return 0.5 * (c + 1.0 / c) if self.config.muscle_friction == "coulomb" else c

    def muscle_tensions(self) -> np.ndarray:
        """Each muscle's own Eq. 10 pull at its current pressure and length, ``(n_units, 2, 6) float``, N.

        What reaches the structure is this times the bend-friction factor c while the muscle
        shortens (see :meth:`_set_muscle_gains`).
        """
        return -self.data.actuator_force[self._mus_a].reshape(self.config.n_units, 2, 6) / self.pull_scale

    def _set_muscle_gains(self, pressure: np.ndarray) -> None:
        """Eq. 10 at ``pressure`` (n, 2) as each muscle's affine gain, and its bend friction.

        With ``config.muscle_friction == "coulomb"`` the bend friction is dry friction along the
        muscle: the pull is the mean of the capstan limits, T (c + 1/c) / 2, and a tendon
        ``frictionloss`` of T (1/c - c) / 2 opposes sliding, so the structure feels c T while the
        muscle shortens (the static model's factor), T / c while it is pulled out, and anything
        in between while it sticks.  ``"factor"`` applies c T always.
        """
        self.model.actuator_gainprm[self._mus_a, :2] = self._gain_rows(pressure)
        if self.config.muscle_friction == "coulomb":
            a0, a1 = self._eq10_terms(pressure)
            c = self.capstan
            tension = np.maximum(a0 + a1 * self.muscle_lengths().ravel(), 0.0)
            self.model.tendon_frictionloss[self._mus_t] = 0.5 * (1.0 / c - c) * tension

    def _gain_rows(self, pressure: np.ndarray) -> np.ndarray:
        """Affine gains (gainprm[0], gainprm[1]) of every muscle actuator, ``(..., 6 n, 2)``, at
        ``pressure`` ``(..., n, 2)`` Pa.

        The arithmetic of :meth:`_eq10_terms` per valve set, then repeated for its 6 muscles
        (the same numbers, a sixth of the operations).
        """
        p = np.asarray(pressure, dtype=float)
        gmax, rmax = self.muscle.params(p.reshape(*p.shape[:-2], -1))
        on = (gmax > 0) & (rmax > 0)
        r = np.where(on, rmax, 1.0)
        g = np.where(on, gmax, 0.0)
        a1 = g / (r * self.muscle_rest_length)
        a0 = g * (1.0 - 1.0 / r) + a1 * self.muscle_route_offset  # the tendon is the route less 2L
        c = self.pull_scale
        return np.repeat(np.stack([-c * a0, -c * a1], axis=-1), 6, axis=-2)

    def muscle_lengths(self) -> np.ndarray:
        """Each muscle's 4/3 route length (2L plus its triangle's two threads), ``(n_units, 2, 6) float``, m."""
        return (self.data.ten_length[self._mus_t] + self.muscle_route_offset).reshape(self.config.n_units, 2, 6)

    def _eq10_terms(self, pressure: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 10 as a0 + a1 l per muscle, ``(..., 6 n)`` each, at ``pressure`` ``(..., n, 2)`` Pa
        (one value per valve set, repeated for its 6 muscles)."""
        gmax, rmax = self.muscle.params(pressure)
        on = (gmax > 0) & (rmax > 0)
        r = np.where(on, rmax, 1.0)
        g = np.where(on, gmax, 0.0)
        lead = np.shape(pressure)[:-2]
        a0 = np.repeat((g * (1.0 - 1.0 / r)).reshape(*lead, -1), 6, axis=-1)
        a1 = np.repeat((g / (r * self.muscle_rest_length)).reshape(*lead, -1), 6, axis=-1)
        return a0, a1

    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps: pressure lag and muscle gains per control period, then ``mj_step``."""
        m, tau = self.model, self.config.pressure_tau
        target = self.valves * self.config.supply_pressure
        while n > 0:
            k = min(n, self._substeps)
            dt = k * m.opt.timestep
            decay = np.exp(-dt / tau)
            gap = self.pressure - target
            # mean of the exponential over the period, then its end value
            self._set_muscle_gains(target + gap * (tau / dt) * (1.0 - decay))
            self.pressure = target + gap * decay
            self._step_period(k)
            n -= k

    def _step_period(self, k: int) -> None:
        """One control period of ``k`` steps with its gains set: the spin hold, then ``mj_step``."""
        if self._spin_count % self._spin_every == 0:
            self._hold_spin()
        self._spin_count += 1
        mujoco.mj_step(self.model, self.data, nstep=k)

    def _imu_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Time, the IMU sites' world quaternions ``(n, 4)`` and world velocities ``(n, 3)``, from qpos/qvel.

        The joint state, not ``site_xmat``/``cvel``: after ``mj_step`` those still describe the
        state before the last step's integration.
        """
        d = self.data
        qpos = d.qpos[self._imu_qpos]
        q = np.empty_like(qpos)
        for k in range(len(q)):
            mujoco.mju_mulQuat(q[k], qpos[k], self._imu_site_quat[k])
        return float(d.time), q, d.qvel[self._imu_lin].copy()

    def imu(self) -> tuple[np.ndarray, np.ndarray]:
        """True IMU signals averaged since the last call: what a MEMS IMU's decimation filter outputs.

        The mean angular rate is the rotation between the two calls over their interval (exact
        for a constant rate), the mean specific force the change of the site's velocity over the
        interval minus gravity, in the sensor frame at mid-interval.  Both follow from the joint
        state, so integrating them reproduces the motion MuJoCo integrated.  With no time since
        the last call: the current rate and the last interval's acceleration.

        Returns
        -------
        gyro : (n_units, 3) float
            Angular velocity of the IMU strut in its sensor frame, rad/s.
        accel : (n_units, 3) float
            Specific force (acceleration minus gravity) in the sensor frame, m/s^2.
        """
        t0, q0, v0 = self._imu_ref
        t1, q1, v1 = self._imu_ref = self._imu_state()
        span = t1 - t0
        n = len(q1)
        gyro, accel = np.empty((n, 3)), np.empty((n, 3))
        qm, qc = np.empty(4), np.empty(4)
        if span > 0.0:
            self._imu_acc = (v1 - v0) / span
        force = self._imu_acc - self.model.opt.gravity
        # per unit, MuJoCo's quaternion routines: a few us in all, where numpy's small-array calls cost ~170 us
        for k in range(n):
            if span > 0.0:
                mujoco.mju_subQuat(gyro[k], q1[k], q0[k])  # q0 * exp(gyro) = q1: rotation in the sensor frame at t0
                qm[:] = q0[k]
                mujoco.mju_quatIntegrate(qm, gyro[k], 0.5)  # mid-interval attitude
                gyro[k] /= span
            else:
                qm[:] = q1[k]
                w = self.data.qvel[self._imu_ang[k]]  # a free joint's angular velocity is in its body frame
                mujoco.mju_negQuat(qc, self._imu_site_quat[k])
                mujoco.mju_rotVecQuat(gyro[k], w, qc)
            mujoco.mju_negQuat(qc, qm)
            mujoco.mju_rotVecQuat(accel[k], force[k], qc)
        return gyro, accel

    def run(self, valves, ahead=None) -> None:
        """Run control periods back to back, ``valves`` ``(k, n_units, 2)``: one command per period.

        The same arithmetic, in the same order, as ``set_valves(valves[i]); step(substeps)`` for
        each i, but the pressures and muscle gains of all k periods are computed in one go, so
        Python only sets each period's gain rows between the ``mj_step`` calls.

        Parameters
        ----------
        valves : (k, n_units, 2) array
        ahead : (h, n_units, 2) array, optional
            The commands expected for the periods after these (a valve schedule is known in
            advance).  Pressures and gains of ``valves`` and ``ahead`` are then computed together,
            in the same arithmetic, and later calls whose commands continue them use the rows
            computed here: the pressure lag needs no state but the valves, so its per-period Python
            is paid once per horizon.  A call whose commands or starting pressure differ
            recomputes.
        """
        v = np.clip(np.asarray(valves, dtype=float), 0.0, 1.0)
        if v.ndim != 3 or v.shape[1:] != self.valves.shape:
            raise ValueError(f"valves must have shape (k, {', '.join(map(str, self.valves.shape))}), got {v.shape}")
        if self.config.muscle_friction == "coulomb":  # its friction loss reads the current lengths
            for vi in v:
                self.set_valves(vi)
                self.step(self._substeps)
            return
        k = len(v)
        if k == 0:
            return
        plan = self._plan
        if not (plan is not None and plan.pos + k <= len(plan.valves)
                and np.array_equal(plan.valves[plan.pos:plan.pos + k], v) and np.array_equal(plan.start, self.pressure)):
            if ahead is not None and len(ahead):
                v = np.concatenate([v, np.clip(np.asarray(ahead, dtype=float).reshape(-1, *v.shape[1:]), 0.0, 1.0)])
            plan = self._plan = self._make_plan(v)
        self._run_plan(plan, k)

    def continue_plan(self, plan: "_Plan", k: int) -> bool:
        """Run the next ``k`` periods of ``plan`` if it is still this robot's plan and holds them.

        What :meth:`run` does when called with the commands ``plan`` already holds (the
        continuation of an ``ahead`` it was given), without comparing them: for a caller that
        knows it is continuing its own lookahead (``Simulation.advance``).  Returns ``False``,
        running nothing, where ``plan`` is not the current plan, is too short, or the pressure
        was set since it was made.
        """
        if plan is None or plan is not self._plan or plan.pos + k > len(plan.valves) or plan.start is not self.pressure or k < 1:
            return False
        self._run_plan(plan, k)
        return True

    def _run_plan(self, plan: "_Plan", k: int) -> None:
        """Periods ``plan.pos .. plan.pos + k - 1`` of ``plan``: gain rows, then each period's steps."""
        rows, substeps, gain = plan.rows, self._substeps, self._views["gain"]
        prm, act = self.model.actuator_gainprm, self._mus_slice
        for i in range(plan.pos, plan.pos + k):
            if gain is not None:
                gain[...] = rows[i]
            else:
                prm[act, :2] = rows[i]
            self._step_period(substeps)
        plan.pos += k
        self.pressure = plan.start = plan.pressure[plan.pos - 1]
        self.valves = plan.valves[plan.pos - 1]

    def _make_plan(self, valves: np.ndarray) -> "_Plan":
        """Pressures and gain rows of consecutive control periods ``valves`` (k, n, 2) from the current pressure."""
        tau, k = self.config.pressure_tau, self._substeps
        dt = k * self.model.opt.timestep
        decay = np.exp(-dt / tau)
        target = valves * self.config.supply_pressure
        mean, after = np.empty_like(target), np.empty_like(target)
        p = self.pressure
        for i in range(len(valves)):
            gap = p - target[i]
            mean[i] = target[i] + gap * (tau / dt) * (1.0 - decay)  # mean of the exponential over the period
            p = after[i] = target[i] + gap * decay  # its end value
        return _Plan(valves=valves, rows=self._gain_rows(mean), pressure=after, start=self.pressure)

    def node_positions(self) -> np.ndarray:
        """World positions of all nodes, ``(n_units, 12, 3) float``, m."""
        return self.data.site_xpos[self.idx.node_sites]


def _rubber(materials: Materials | None, geometry: UnitGeometry):
    mats = materials or load_materials(None, geometry.natural_length)
    return mats.rubber.with_natural_length(geometry.natural_length)


def build_spec(config: RobotConfig = RobotConfig(), world=None, origin=None, rotation=None,
               materials: Materials | None = None) -> mujoco.MjSpec:
    """A spec with the robot (and, optionally, a world from ``simdata.worlds``)."""
    spec = mujoco.MjSpec()
    configure_options(spec, config)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    style_scene(spec)
    if world is not None:
        # MuJoCo combines friction by the max of the pair: walls get the low (strut) value so the
        # bumpers' own friction decides the grip; solref/solimp are averaged, so match the robot's.
        world.add_to_spec(spec, friction=(config.strut_friction, 0.005, 0.0001),
                          solref=config.contact_solref, solimp=config.contact_solimp[:3])
    add_robot(spec, config, origin=(0, 0, 0) if origin is None else origin, rotation=rotation, materials=materials)
    return spec


def make_robot(config: RobotConfig = RobotConfig(), world=None, origin=None, rotation=None,
               materials: Materials | None = None) -> Robot:
    """Build, compile and wrap the robot in one call."""
    spec = build_spec(config, world, origin, rotation, materials)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return Robot(model, data, config, materials)


__all__ = ["RobotConfig", "Robot", "RobotIndex", "add_robot", "build_spec", "make_robot", "rest_nodes_world",
           "index_model", "configure_options", "IMU_STRUT", "GRAVITY"]
