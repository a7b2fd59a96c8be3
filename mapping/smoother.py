"""Robust factor-graph smoother of the unit poses (GTSAM iSAM2; streams, except the map factors' second pass).

The chain odometry of :mod:`mapping.odometry` holds anchored units still, and that is wrong on
this robot: a gripping unit pitches ~5 deg and slides 2-3 mm per grip (``../shared/notes/
odometry-limits.md``).  Here every unit's pose at every keyframe is a variable and every source
of information is a factor with its own uncertainty, so slip is down-weighted, not assumed away:

* **joints** (every keyframe, every pair of neighbours): the top triangle of unit k coincides
  with the bottom triangle of unit k+1; the relative pose is the rigid fit of the two recognised
  triangles, its covariance that of a 3-point fit with the recogniser's per-node sigma;
* **pads** (units anchored over a keyframe interval): the unit's pad nodes (the waist) stay put;
  relative pose from the rigid fit of its shape's pad nodes at both keyframes; covariance of a
  6-point fit with ``pad_sigma`` plus ``pad_rot_sigma`` of free rotation (the unit rolls about its
  pad line), scaled by 1/p with the contact probability p, behind a Huber kernel;
* **learned motion** (optional; :mod:`mapping.motion`): each unit's predicted motion over the
  interval, with its predicted sigma, Huber;
* **IMU chain** (default, ``imu_chain``; :class:`_ImuChain`): per unit, its IMU's own pose and
  velocity every ``imu_chain_interval_s`` (each keyframe) and a bias per ``bias_segment_s``, GTSAM's preintegrated ``ImuFactor``
  between them, and a link to the unit's pose through the recognised shape's sensor frame with
  the strut's spin about its own axis left loose; it sees falls that no pad factor sees;
* **tilt** (IMU, every 0.5 s; instead of the chain with ``imu_chain=False``): the IMU strut's axis,
  rotated into the world, has the inclination to up that the accelerometer measures along the
  strut (1-D; the strut spins about its own axis, so only spin-invariant quantities are used);
* **gyro yaw** (IMU, option ``use_gyro``): the gyro's rate about the accelerometer's up,
  integrated over 0.5 s, equals the unit's yaw change plus the change of a bounded spin state plus
  ``up . bias``, with a per-unit **bias state** (constant over ``bias_segment_s``, random walk
  between segments, prior from the IMU's turn-on bias figure);
* **map** (option ``map_factors``, a second pass): follow-the-leader point-to-plane links
  (:func:`associate`);
* a weak **constant-pose** prior between consecutive keyframes of each unit keeps the graph
  well-posed while nothing grips (today's chaining also assumes zero velocity there).

The graph is solved incrementally with iSAM2 as keyframes stream in (one update every
``update_every_s`` of data), in segments of ``segment_s`` that hand their shared variables on with
their marginal covariance (:class:`_SegmentedISAM2`); the result is the smoothed estimate at the end.
With ``map_factors`` (the headline) the follow-the-leader links are found on that first estimate and
the whole crawl is smoothed a second time with them: an offline pass, not a streaming one (a robot
running it live would associate against the map as it grows).  Poses between
keyframes follow the shapes, placed by a fit that holds the anchored pads (:func:`_interpolate`).  Poses map unit frame -> world: ``x = R x_unit + t``.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from simdata import frames
from simdata.frames import skew
from simdata.sensors import DEG, ImuModel
from simdata.t6 import BOTTOM, IMU_STRUT, STRUT_NAMES, STRUTS, TOP, WAIST

from .odometry import OdometryResult, local_chain

logger = logging.getLogger(__name__)

_TOP = np.asarray(TOP, dtype=np.int64)
_BOTTOM = np.asarray(BOTTOM, dtype=np.int64)
WAIST_NODES = np.asarray(WAIST, dtype=np.int64)
"""The pad nodes of the pad factors (the waist, which carries the bumpers)."""
_BIAS_KEY0 = 10**9
_SPIN_KEY0 = 2 * 10**9
_IMUX_KEY0 = 3 * 10**9  # IMU chain: the IMU's own pose per unit and IMU keyframe
_IMUV_KEY0 = 4 * 10**9  # its velocity
_IMUB_KEY0 = 5 * 10**9  # its accelerometer and gyro bias (gtsam.imuBias.ConstantBias) per bias segment
_UNIT_STRIDE = 10**8  # key offset between units in the IMU key ranges


def _kind(k: int) -> str:
    """The type of variable ``k`` (key ranges above)."""
    for k0, name in ((_IMUB_KEY0, "imu_bias"), (_IMUV_KEY0, "velocity"), (_IMUX_KEY0, "imu_pose"),
                     (_SPIN_KEY0, "spin"), (_BIAS_KEY0, "gyro_bias")):
        if k >= k0:
            return name
    return "pose"


class SmootherError(RuntimeError):
    """The factor graph cannot be solved (degenerate even in a fresh segment)."""


@dataclasses.dataclass(frozen=True)
class SmootherConfig:
    """Noise figures and schedule of :func:`smooth` (SI: m, rad, s).

    The values were set on development crawls in worlds that are never scored (``bench/
    dev_crawls.py`` and ``bench/dev_drift.py``: the caves and pipes of seeds 100-115, training-dataset
    episodes and the fall crawls of seeds 212, 220 and 224).  A few candidates that passed there were
    then run on the benchmark's caves and pipes of seeds 0-9 and kept or dropped by that run (the
    sigma scale below, the shape gain, the pad models), so those seeds are validation worlds; the
    test worlds, never used for a choice, are seeds 10-19 (README, "Mapping by touch").
    """

    keyframe_rate: float = 10.0
    """Keyframes per second (the surface is sampled at 10 Hz too)."""
    node_sigma: float = 2.5e-3
    """Per-node sigma of a recognised shape where the recogniser gives none, m (the shipped LSTM's
    mean node error is 1.6-1.7 mm on the development crawls, with heavier tails; 1.0 mm gave 25.5 /
    13.5 % drift there, 2.5 mm 17.7 / 13.9 %)."""
    recognizer_sigma_scale: float = 8.0
    """Factor on the recogniser's own per-node sigma (``node_sigma`` of :func:`smooth`).  Its sigma is
    calibrated per frame on 60 s test episodes, but a unit's recognition error persists over many
    keyframes (a wedged or late-episode shape stays wrong for seconds), so independent joint factors
    at 10 Hz would count the same error many times.  Chosen on the ten development crawls
    (``docs/mapping.md``; recognised shapes of the shipped MLP, headline smoother): mean drift
    20.7 / 17.1 % at x4 / 8 (x8 lower on 8 of 10), and on the first six 10.5 / 10.0 / 8.5 / 8.9 %
    at x2 / 4 / 8 / 16.  (For the MLP shipped before, trained on two-pad robots only, x4 was best.)
    Re-chosen with the IMU chain, its 50 mm prior and ``map_self_regrip`` (2026-12-17, eighth session,
    the 11 development and fall crawls, mean / median drift): 7.76 / 5.82 %, 6.94 / 5.74 %,
    7.44 / 7.03 % and 9.14 / 8.97 % at x2 / 4 / 8 / 16 (x4 lower than x8 on 6 of 11); x4 was then run on
    the held-out benchmark and drifted more there (median 6.6 -> 8.3 %, mean 7.7 -> 9.0, lower on 3 of 10),
    so x8 stays: the development crawls do not resolve the difference (``docs/mapping.md``)."""
    pad_sigma: float = 1.0e-3
    """Pad-node motion allowed per keyframe interval while anchored, m."""
    pad_rot_sigma: float = 1.0 * DEG
    """Free rotation of an anchored unit per keyframe interval (it rolls about its pad line), rad."""
    pad_slip: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """Mean motion of an anchored unit per keyframe interval beyond "its pads stay put", in its
    own frame (Pose3 tangent: rad, m): anchored units creep along their axis while they grip."""
    learned_floor: float = 5e-5
    """Smallest translation sigma a learned model may claim per interval, m (keeps the graph well-conditioned)."""
    learned_rot_floor: float = 0.05 * DEG
    """Smallest rotation sigma a learned model may claim per interval, rad."""
    min_contact: float = 0.2
    """Contact probabilities below this add no pad factor."""
    free_sigma: float = 0.01
    """Constant-pose prior between keyframes (translation), m."""
    free_rot_sigma: float = 5.0 * DEG
    """Constant-pose prior between keyframes (rotation), rad."""
    imu_interval_s: float = 0.5
    """Period of the tilt and gyro yaw factors (accelerometer and gyro averaged / integrated over it), and the
    window of the IMU chain's first spin estimate, s."""
    gravity_sigma: float = 0.03
    """Error of the IMU strut's measured inclination (cosine to up; robot accelerations, shape), 1."""
    gyro_sigma: float = 0.5 * DEG
    """Error of one gyro yaw increment beyond the spin state (strut bending, integration), rad."""
    use_gyro: bool = False
    """Add the gyro yaw factors (else the IMU gives tilt only).  Off by default, as in the headline:
    on the development crawls the gyro's yaw drifted (the strut's spin is not observable from the
    shape) and did not help; see ``docs/mapping.md`` for the held-out ablation."""
    spin_sigma: float = 10.0 * DEG
    """Prior sigma of the IMU strut's spin about its axis, as seen in yaw (held by a torsional spring), rad."""
    imu_chain: bool = True
    """Preintegrated IMU chain (GTSAM ``ImuFactor``, as visual-inertial smoothers do) instead of the
    tilt factor: per unit and IMU keyframe (every ``imu_chain_interval_s``) the IMU's own pose, velocity
    and a bias (accelerometer and gyro, constant over ``bias_segment_s``, random walk between),
    linked to the unit's pose through the recognised shape with the strut's spin about its own
    axis left free.  It sees the slides that no pad factor sees (``docs/mapping.md``)."""
    imu_chain_interval_s: float = 0.1
    """Period of the chain's IMU states, s (every keyframe).  On the development / fall crawls
    (mean drift) 0.5 s gave 7.48 / 16.2 %, 0.2 s 5.43 / 14.3 %, 0.1 s 5.40 / 13.2 % (median 6.80,
    5.50, 4.94 %; ``docs/mapping.md``)."""
    imu_noise_scale: float = 1.0
    """Factor on the IMU model's noise densities in the preintegration.  1 (the datasheet figures)
    since the mid-period force is rotated to the step start (``imu_mid_frame``); before that, 3
    hid the mismatch (development crawls, ``docs/mapping.md``)."""
    imu_integration_sigma: float = 1e-4
    """Integration sigma of the preintegration, m/s^2."""
    imu_link_sigma: float = 3e-3
    """IMU pose against unit pose + recognised shape: position sigma of the IMU site, m."""
    imu_link_rot_sigma: float = 2.0 * DEG
    """... and of the strut's direction, rad."""
    imu_link_spin_sigma: float = 0.3
    """... and of the strut's spin about its own axis (held by a torsional spring), rad."""
    imu_chain_tilt: bool = False
    """With the chain, keep the tilt factor too (it counts the accelerometer's gravity twice)."""
    imu_free_robust: bool = True
    """With the chain, the constant-pose prior behind the robust kernel too (a falling unit moves).
    Chosen with ``imu_chain`` on the development and fall crawls (``docs/mapping.md``)."""
    imu_free_sigma: float | None = 0.05
    """With the chain, the constant-pose prior's position sigma, m (None: ``free_sigma``).  The chain
    carries a unit that nothing holds; a tight prior holds back the falls it sees: with every input
    true (shapes, contact, IMU, pad motion) the seed-220 fall crawl drifted 10.4 % at 10 mm and 2.0 %
    at 50 mm.  Chosen on the development and fall crawls from 30 / 50 / 100 mm (``docs/mapping.md``)."""
    imu_link_robust: bool = False
    """The link behind the robust kernel.  Gaussian by default: with the mid-period force rotated,
    a Gaussian link drifts less on the development and fall crawls (``docs/mapping.md``); before,
    the chain's own errors made a robust link necessary."""
    imu_mid_frame: bool = True
    """The IMU's specific force is in the sensor frame at mid-period (``simdata.robot.Robot.imu``):
    rotate it to the period's start before preintegrating (:func:`_to_step_start`)."""
    imu_velocity_sigma: float = 2.0
    """A weak zero-velocity prior on every IMU velocity (regularises; falls stay below 2 m/s), m/s."""
    gyro_bias_sigma: float | None = None
    """Prior sigma of each gyro bias, rad/s (default: the IMU model's turn-on bias)."""
    gyro_bias_walk: float | None = None
    """Bias random walk, rad/s per sqrt(s) (default: the IMU model's)."""
    bias_segment_s: float = 10.0
    """Duration over which a gyro bias is held constant, s."""
    map_factors: bool = True
    """Follow-the-leader map factors (a second pass; see :func:`associate`).  On by default, as in
    the headline (``mapping.explore.HEADLINE_SMOOTHER``)."""
    map_every_s: float = 0.5
    """Period of the map samples of each anchored unit, s."""
    map_sigma: float = 2.0e-3
    """Point-to-plane sigma of a map factor (pad shape, wall roughness), m."""
    map_radius: float = 0.015
    """A trailing pad point is linked to the nearest earlier pad point within this, m (first-pass estimate)."""
    map_min_lag_s: float = 2.0
    """Only pad points at least this much earlier count as 'the map so far', s."""
    map_slope: bool = True
    """Tilt each map factor's wall normal by the local slope of the passage radius (the along-track constraint)."""
    map_self_radius: float = 0.015
    """A pad point is linked to its own unit's earlier pad points only within this, m (0: never).  With
    every input true, 0 drifts less (development crawls 2.9 against 4.4 % mean); with the robot's own
    inputs much more (13.1 against 8.7 %): ``docs/mapping.md``."""
    map_self_regrip: bool = True
    """Link a unit to its own earlier pad points only across a regrip (its contact probability fell below
    0.5 at a keyframe in between).  Within one grip the pad factors already chain the unit, so a link
    to its own point of the same grip counts that twice; across a regrip it is what holds a stalled
    unit.  Development and fall crawls, all 11 (mean / median drift): 7.67 / 7.35 -> 7.44 / 7.03 %,
    lower on 9; with every input true 3.43 / 2.12 -> 3.34 / 2.12 % (``docs/mapping.md``)."""
    pad_reach: float = 0.0248
    """Radial offset from a pad node to the wall, m (``mapping.explore.EFFECTIVE_PAD_REACH``)."""
    kernel: str = "huber"
    """Robust kernel of the pad, learned-motion and IMU factors: ``huber`` (convex) or ``cauchy``."""
    map_kernel: str | None = None
    """Robust kernel of the map factors (``huber`` or ``cauchy``; None: ``kernel``).  Cauchy discounts the
    links of pads that do not touch the wall: on the development and fall crawls with every input true
    3.34 / 2.12 -> 3.06 / 1.90 % mean / median drift (lower on 10 of 11), with the robot's own inputs a
    wash (7.44 / 7.03 -> 7.50 / 6.80 %), so not the default (``docs/mapping.md``)."""
    huber_k: float = 1.345
    """Kernel threshold in whitened units (Huber 1.345: 95 % efficiency for Gaussian noise; Cauchy: its scale)."""
    relinearize_threshold: float = 0.1
    """iSAM2 relinearises a variable whose update exceeds this (rad or m; GTSAM's default).  The robust
    kernels re-weight a factor only when it is relinearised: 1e-3 lets them act fully (the slipping-pad
    test) but costs 15x the time (60 s of pipe: 2.8 s at 0.1, 11 s at 0.01, 43 s at 0.001) for
    6.9-7.4 % drift either way."""
    update_every_s: float = 1.0
    """iSAM2 update period (streaming), s of data."""
    shape_gain: float = 1.0
    """Gain on the shapes' fast changes (:func:`deattenuate`); 1 (off) by default.  For the recogniser's
    shapes the measured attenuation gives ``RECOGNISED_SHAPE_GAIN``, which lowered the development
    crawls' drift and failed its pre-written criterion held out, so nothing passes it by default (``docs/mapping.md``)."""
    shape_gain_tau_s: float = 10.0
    """Time constant of the moving average that :func:`deattenuate` keeps as it is, s."""
    segment_s: float = 30.0
    """Length of one iSAM2 segment (:class:`_SegmentedISAM2`), s of data: bounds the conditioning
    and the cost per update.  On the development crawls (seed-100 cave / pipe, 150 s, true shapes,
    first learned pad model, tilt) drift was 6.8 / 19.6 % unsegmented, 6.6 / 19.8 % at 120 s and 6.5 / 19.9 %
    at 30 s, in 2.8 / 2.0 / 1.1 s (``bench/smoother_segments.py``)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):  # switches
                if not isinstance(v, bool):
                    raise ValueError(f"SmootherConfig.{f.name} must be true or false, got {v!r}")
                continue
            if (v is None and f.name in ("gyro_bias_sigma", "gyro_bias_walk", "imu_free_sigma")) or f.name in (
                    "pad_slip", "kernel", "map_kernel"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"SmootherConfig.{f.name} must be a finite number >= 0, got {v!r}")
        for name in ("kernel", "map_kernel"):
            if getattr(self, name) not in ("huber", "cauchy") and not (name == "map_kernel" and self.map_kernel is None):
                raise ValueError(f"SmootherConfig.{name} must be 'huber' or 'cauchy', got {getattr(self, name)!r}")
        for name in ("keyframe_rate", "node_sigma", "pad_sigma", "free_sigma", "free_rot_sigma", "gravity_sigma",
                     "gyro_sigma", "spin_sigma", "imu_interval_s", "relinearize_threshold", "map_every_s", "map_sigma",
                     "map_radius", "bias_segment_s", "huber_k", "update_every_s", "segment_s", "recognizer_sigma_scale",
                     "imu_noise_scale", "imu_integration_sigma", "imu_link_sigma", "imu_link_rot_sigma",
                     "imu_chain_interval_s",
                     "imu_link_spin_sigma", "imu_velocity_sigma", "shape_gain", "shape_gain_tau_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SmootherConfig.{name} must be > 0")
        if self.imu_free_sigma is not None and self.imu_free_sigma <= 0:
            raise ValueError("SmootherConfig.imu_free_sigma must be > 0 or None")


RECOGNISED_SHAPE_GAIN = 1.063
"""The measured gain that ``SmootherConfig.shape_gain`` can be set to for recognised shapes (not applied by default).

Consistent with a regressor shrinking toward its training mean, the recognised shapes change less
than the true ones: small per frame, but systematic in what odometry integrates (the strides).  On 20 training crawls of ``REC11`` (250 s six-pad caves and pipes; not recogniser
training data, never scored) the shipped MLP's 0.1 s node changes regress on the true ones with a
pooled slope of 0.941 (axial length 0.975): ``bench/shape_gain.py REC11 --episodes 20``; the gain
is its inverse.  Measured, not tuned.  As ``SmootherConfig.shape_gain`` for recognised shapes it took
the development crawls' mean / median drift from 8.80 / 6.17 to 8.59 / 5.09 % but the 19 held-out runs
from 10.88 / 7.12 to 10.95 / 10.32 % (F@10 median 0.865 -> 0.817), so it is not the default: an option
for studying the attenuation (``docs/mapping.md``, "The recogniser's attenuation")."""


def deattenuate(shapes: np.ndarray, rate: float, gain: float, tau_s: float) -> np.ndarray:
    """Shapes whose changes faster than ``tau_s`` are scaled by ``gain``: ``m + gain (shapes - m)``.

    ``m`` is a causal exponential moving average of ``shapes`` (time constant ``tau_s``, starting
    at the first frame), so a slow or static deformation keeps its size and the streaming smoother
    can apply it frame by frame.

    Parameters
    ----------
    shapes : (T, U, 12, 3) float
        Unit shapes, m.
    rate : float
        Frame rate, Hz.
    gain, tau_s : float
        Gain (> 0; 1 returns ``shapes`` unchanged) and time constant, s (> 0).

    Returns
    -------
    (T, U, 12, 3) float
    """
    shapes = np.asarray(shapes, dtype=float)
    if gain == 1.0 or len(shapes) == 0:
        return shapes
    from scipy.signal import lfilter  # here: its import costs ~1.8 s, paid only where a gain is set

    a = min(1.0, 1.0 / (tau_s * rate))
    m = lfilter([a], [1.0, a - 1.0], shapes, axis=0, zi=(1.0 - a) * shapes[:1])[0]
    return m + gain * (shapes - m)


def point_fit_information(points: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Information of a rigid fit onto ``points`` (child frame), in GTSAM's Pose3 tangent (rot, trans).

    A right perturbation ``(w, v)`` moves a child-frame point ``p`` by ``w x p + v``, so each point
    contributes ``J^T J / sigma^2`` with ``J = [-[p]x, I]``.

    Parameters
    ----------
    points : (..., n, 3) float
        Points in the child frame, m.
    sigma : (..., n) float or float
        Per-point isotropic sigma, m.

    Returns
    -------
    (..., 6, 6) float
    """
    p = np.asarray(points, dtype=float)
    w = 1.0 / np.broadcast_to(np.asarray(sigma, dtype=float), p.shape[:-1]) ** 2
    px = skew(p)  # (..., n, 3, 3)
    info = np.zeros(p.shape[:-2] + (6, 6))
    info[..., :3, :3] = np.einsum("...n,...nij->...ij", w, -px @ px)
    info[..., :3, 3:] = np.einsum("...n,...nij->...ij", w, px)
    info[..., 3:, :3] = np.einsum("...n,...nij->...ij", w, -px)
    info[..., 3:, 3:] = np.eye(3) * w.sum(axis=-1)[..., None, None]
    return info


def relative_poses(shapes_child: np.ndarray, shapes_parent: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms mapping child points onto parent points (``rigid_fit``)."""
    R, t = frames.rigid_fit(shapes_child, shapes_parent)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def _imu_strut_axis(shapes: np.ndarray) -> np.ndarray:
    """Unit vector along the IMU strut (the sensor's x), in the unit frame: ``(..., 12, 3)`` -> ``(..., 3)``."""
    a, b = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
    x = np.asarray(shapes, dtype=float)[..., b, :] - np.asarray(shapes, dtype=float)[..., a, :]
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _gravity_error(x_unit: np.ndarray, cos_meas: float):
    """CustomFactor (1-D, key: pose): the IMU strut's inclination to world up, ``(R x).z = cos``.

    Only the accelerometer's component along the strut is used: the strut spins about its own
    axis (up to tens of degrees under pad friction), which turns the other two axes unseen by
    the shape.
    """
    z = np.array([0.0, 0.0, 1.0])

    def error(this, values, H):
        R = values.atPose3(this.keys()[0]).rotation().matrix()
        e = np.array([(R @ x_unit)[2] - cos_meas])
        if H is not None:
            H[0] = np.r_[np.cross(x_unit, R.T @ z), np.zeros(3)][None, :]
        return e

    return error


def _yaw_error(yaw_meas: float, up_dt: np.ndarray):
    """CustomFactor (1-D; keys: pose a, pose b, gyro bias, spin a, spin b): the yaw the gyro saw.

    The gyro's rate about world up is ``up_s . w_s`` (``up_s`` the accelerometer's up, in the
    sensor frame, so the strut's spin angle drops out); integrated over the interval it is the
    unit's yaw change plus the change of the strut's spin projected on up (a bounded state per
    keyframe, so gyro yaw accumulates without random-walking) plus ``up_dt . bias``.
    """
    z = np.array([0.0, 0.0, 1.0])

    def error(this, values, H):
        ka, kb, kbias, ksa, ksb = this.keys()
        Ra = values.atPose3(ka).rotation().matrix()
        Rb = values.atPose3(kb).rotation().matrix()
        bias = np.asarray(values.atPoint3(kbias), dtype=float)
        sa, sb = values.atVector(ksa)[0], values.atVector(ksb)[0]
        w = _rot_log(Rb @ Ra.T)
        e = np.array([w[2] + sb - sa + up_dt @ bias - yaw_meas])
        if H is not None:
            zb = (z @ Rb)[None, :]
            H[0] = np.hstack([-zb, np.zeros((1, 3))])
            H[1] = np.hstack([zb, np.zeros((1, 3))])
            H[2] = up_dt[None, :].copy()
            H[3] = np.array([[-1.0]])
            H[4] = np.array([[1.0]])
        return e

    return error


def pad_wall_points(shapes: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Wall points of the pad nodes in the unit frame and their inward normals: ``(..., 6, 3)`` each.

    As :func:`mapping.contacts.contacts_from_nodes`: each pad node pushed out by ``reach`` along
    its radial direction from the unit's axis (z of the unit frame).
    """
    p = np.asarray(shapes, dtype=float)[..., WAIST_NODES, :]
    radial = p.copy()
    radial[..., 2] = 0.0
    radial /= np.maximum(np.linalg.norm(radial, axis=-1, keepdims=True), 1e-12)
    return p + reach * radial, -radial


class WallMap:
    """The map so far of the follow-the-leader factors: pad wall points of anchored units' samples.

    A *sample* is one unit anchored (probability >= 0.5) at one keyframe, every ``map_every_s``:
    its six pad wall points in the world (:func:`pad_wall_points` placed by the unit's estimated
    pose), their normals, its cross-section centre (their mean) and radius (their mean distance
    from its axis).  :meth:`links` links each pad point of a new sample to the nearest pad point
    of an earlier sample (at least ``map_min_lag_s`` before, any unit) within ``map_radius`` whose
    normal agrees (cos > 0.8): the two units pressed the same stretch of wall, so the trailing
    point must lie on the wall's tangent plane there.  A unit's own earlier points count only
    within ``map_self_radius`` (by default the same 15 mm) and, with ``map_self_regrip``, only from
    an earlier grip: while a unit stalls, these links hold it across regrips.  The wall normal is
    the leader's inward radial direction tilted by the local slope of the passage radius along its
    axis, fitted to the samples of the map so far within 40 mm (``map_slope``), so a passage whose
    radius changes constrains the along-track position too.

    Samples are added in any order; only those ``map_min_lag_s`` older than the trailing one are
    its map, so a streaming association and the second pass over a whole first-pass estimate
    (:func:`associate`) can share this one definition.  (Streaming, on the filtered estimate, was
    tried: the seed-100 development cave drifted 10.9 % against 6.6 % with the second pass, for 12 %
    less time: ``docs/mapping.md``.)
    """

    def __init__(self, cfg: SmootherConfig):
        self.cfg = cfg
        self._pts, self._nrm, self._local = [], [], []  # per sample: (6, 3) world, world, unit frame
        self._centre, self._axis, self._radius, self._time, self._key, self._grip = [], [], [], [], [], []
        self._built = 0  # samples in the trees (:meth:`_build`)

    def add(self, j: int, u: int, time: float, wall: np.ndarray, normal: np.ndarray, R: np.ndarray,
            t: np.ndarray, grip: int = 0) -> int:
        """Add the sample of unit ``u`` at keyframe ``j``; returns its index.

        Parameters
        ----------
        wall, normal : (6, 3) float
            Pad wall points and inward normals in the unit frame (:func:`pad_wall_points`).
        R, t : (3, 3), (3,) float
            The unit's estimated pose (unit frame -> world).
        grip : int
            Which of the unit's grips this sample belongs to (``map_self_regrip``).
        """
        wp = np.einsum("ab,cb->ca", R, wall) + t
        ax = R[:, 2]
        centre = wp.mean(axis=0)
        rel = wp - centre
        rel -= np.sum(rel * ax, axis=-1, keepdims=True) * ax
        self._pts.append(wp)
        self._nrm.append(np.einsum("ab,cb->ca", R, normal))
        self._local.append(np.asarray(wall, dtype=float))
        self._centre.append(centre)
        self._axis.append(ax)
        self._radius.append(float(np.linalg.norm(rel, axis=-1).mean()))
        self._time.append(float(time))
        self._key.append((int(j), int(u)))
        self._grip.append(int(grip))
        return len(self._time) - 1

    def _build(self) -> None:
        from scipy.spatial import cKDTree

        if self._built != len(self._time):  # rebuilt only when samples came in since
            self._P, self._N = np.concatenate(self._pts), np.concatenate(self._nrm)
            self._C, self._A = np.asarray(self._centre), np.asarray(self._axis)
            self._r, self._T = np.asarray(self._radius), np.asarray(self._time)
            self._tree, self._ctree = cKDTree(self._P), cKDTree(self._C)
            self._built = len(self._time)

    def links(self, samples) -> list:
        """Follow-the-leader links of the pad points of ``samples`` (indices from :meth:`add`).

        Returns
        -------
        list of (j_trailing, unit, j_leader, unit_leader, p (3,), q (3,), n (3,))
            Pad points in their units' frames and the wall normal in the world.
        """
        cfg = self.cfg
        samples = list(samples)
        if not samples:
            return []
        self._build()
        P, N, C, A, r, T = self._P, self._N, self._C, self._A, self._r, self._T
        rows = np.concatenate([6 * si + np.arange(6) for si in samples])
        links = []
        for i, neigh in zip(rows, self._tree.query_ball_point(P[rows], cfg.map_radius)):
            si = i // 6
            best, best_d = -1, np.inf
            for k in neigh:
                sk = k // 6
                if T[si] - T[sk] < cfg.map_min_lag_s or N[i] @ N[k] < 0.8:
                    continue
                d = np.sum((P[i] - P[k]) ** 2)
                if self._key[sk][1] == self._key[si][1] and (cfg.map_self_radius <= 0 or d > cfg.map_self_radius ** 2 or (
                        cfg.map_self_regrip and self._grip[sk] == self._grip[si])):
                    continue
                if d < best_d:
                    best, best_d = k, d
            if best < 0:
                continue
            sb = best // 6
            # local radius slope along the leader's axis, from the map so far around it
            near = [k for k in self._ctree.query_ball_point(C[sb], 0.04) if T[si] - T[k] >= cfg.map_min_lag_s]
            g = 0.0
            if cfg.map_slope and len(near) >= 4:
                sd = (C[near] - C[sb]) @ A[sb]
                if np.ptp(sd) > 0.02:
                    g = float(np.polyfit(sd, r[near], 1)[0])
            n = N[best] + g * A[sb]  # inward normal of a wall whose radius grows by g per metre along the axis
            n /= np.linalg.norm(n)
            (ja, ua), (jb, ub) = self._key[si], self._key[sb]
            links.append((ja, ua, jb, ub, self._local[si][i % 6], self._local[sb][best % 6], n))
        return links


def map_samples(K: int, cfg: SmootherConfig) -> np.ndarray:
    """Keyframes at which anchored units become map samples (every ``map_every_s``): ``(n,) int``."""
    step = max(1, int(round(cfg.map_every_s * cfg.keyframe_rate)))
    return np.arange(step, K, step)


def associate(S: np.ndarray, contact_k: np.ndarray, Rk: np.ndarray, tk: np.ndarray, idx: np.ndarray, rate: float,
              cfg: SmootherConfig) -> list:
    """Follow-the-leader links from a whole first-pass estimate (:class:`WallMap`, every sample at once).

    Parameters
    ----------
    S : (K, U, 12, 3) float
        Keyframe shapes in their unit frames, m.
    contact_k : (K, U) float
        Contact probability at each keyframe.
    Rk, tk : (K, U, 3, 3), (K, U, 3) float
        The first pass's keyframe poses.
    idx : (K,) int
        Frame index of each keyframe.

    Returns
    -------
    list of (j_trailing, unit, j_leader, unit_leader, p (3,), q (3,), n (3,))
        As :meth:`WallMap.links`.
    """
    K, U = S.shape[:2]
    js = map_samples(K, cfg)
    wall, normal = pad_wall_points(S[js], cfg.pad_reach)  # (n, U, 6, 3) unit frame
    on = contact_k >= 0.5
    grip = np.cumsum(np.vstack([on[:1], on[1:] & ~on[:-1]]), axis=0)  # (K, U) grip count of each unit
    wmap = WallMap(cfg)
    added = [wmap.add(js[a], u, idx[js[a]] / rate, wall[a, u], normal[a, u], Rk[js[a], u], tk[js[a], u], grip[js[a], u])
             for a, u in zip(*np.nonzero(on[js]))]
    return wmap.links(added)


def _map_error(p_a: np.ndarray, q_b: np.ndarray, n: np.ndarray):
    """CustomFactor (1-D; keys: trailing pose a, leader pose b): ``n . (X_a p_a - X_b q_b) = 0``, n in the world."""

    def error(this, values, H):
        ka, kb = this.keys()
        Pa, Pb = values.atPose3(ka), values.atPose3(kb)
        Ra, ta = Pa.rotation().matrix(), np.asarray(Pa.translation())
        Rb, tb = Pb.rotation().matrix(), np.asarray(Pb.translation())
        d = Ra @ p_a + ta - Rb @ q_b - tb
        if H is not None:
            H[0] = np.r_[-(n @ Ra @ skew(p_a)), n @ Ra][None, :]
            H[1] = np.r_[n @ Rb @ skew(q_b), -(n @ Rb)][None, :]
        return np.array([n @ d])

    return error


def _expmap(xi: np.ndarray) -> np.ndarray:
    """GTSAM Pose3 exponential of tangents ``(..., 6)`` (rotation vector, translation) -> ``(..., 4, 4)``."""
    import gtsam

    xi = np.asarray(xi, dtype=float)
    flat = xi.reshape(-1, 6)
    out = np.stack([gtsam.Pose3.Expmap(v).matrix() for v in flat]) if len(flat) else np.zeros((0, 4, 4))
    return out.reshape(xi.shape[:-1] + (4, 4))


def _rot_log(W: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (3, 3) -> (3,)."""
    c = np.clip((np.trace(W) - 1.0) / 2.0, -1.0, 1.0)
    th = math.acos(c)
    v = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])
    return 0.5 * v if th < 1e-6 else v * (th / (2.0 * math.sin(th)))


def smooth(shapes: np.ndarray, contact: np.ndarray, R0: np.ndarray, t0: np.ndarray, rate: float, *,
           gyro: np.ndarray | None = None, accel: np.ndarray | None = None, imu_model=None,
           motion: tuple[np.ndarray, np.ndarray] | None = None,
           pads: tuple[np.ndarray, np.ndarray] | None = None, node_sigma: np.ndarray | None = None,
           config: SmootherConfig | None = None, progress=None, _map: list | None = None) -> OdometryResult:
    """Smoothed world poses of every unit from shapes, contact probabilities and (optionally) IMU and learned motion.

    Parameters
    ----------
    shapes : (T, U, 12, 3) float
        Unit shapes in their unit frames, m (recognised or true).
    contact : (T, U) float
        Probability that each unit is anchored (:mod:`mapping.contact_detect`; a bool grip works).
    R0 : (U, 3, 3) float
        Unit rotations at t = 0.
    t0 : (U, 3) float
        Unit origins at t = 0, m.
    rate : float
        Frame rate, Hz.
    gyro, accel : (T, U, 3) float, optional
        IMU readings in each unit's sensor frame (rad/s, m/s^2): both or neither.
    imu_model : simdata.sensors.ImuModel, optional
        The IMU's error figures (noise, bias prior and walk); default ``ImuModel()``, the
        simulator's default part (an episode recorded without them).
    motion : tuple of (K - 1, U, 6) float, optional
        Learned per-unit motion between consecutive keyframes (:func:`keyframes`) in the earlier
        keyframe's unit frame, GTSAM Pose3 tangent (rotation vector, translation), and its sigma.
    pads : tuple of (K - 1, U, 6) float, optional
        Learned pad model (:mod:`mapping.motion`, ``target="pad"``): an anchored unit's motion
        beyond its pad-node fit and its sigma, replacing ``config.pad_slip`` and the geometric
        pad covariance.
    node_sigma : (T, U, 12) float, optional
        Per-node sigma of the shapes (the recogniser's uncertainty), m.
    config : SmootherConfig, optional
    progress : callable(float), optional
        Called with the share of keyframes done.

    Returns
    -------
    OdometryResult
        ``anchor`` is the most-anchored unit of each frame, ``held`` whether any pad factor holds it.
    """
    import gtsam

    cfg = config or SmootherConfig()
    shapes = np.asarray(shapes, dtype=float)
    contact = np.clip(np.asarray(contact, dtype=float), 0.0, 1.0)
    if shapes.ndim != 4 or shapes.shape[2:] != (12, 3):
        raise ValueError(f"shapes must be (T, U, 12, 3), got {shapes.shape}")
    T, U = shapes.shape[:2]
    if contact.shape != (T, U):
        raise ValueError(f"contact must be {(T, U)}, got {contact.shape}")
    if (gyro is None) != (accel is None):
        raise ValueError("pass both gyro and accel, or neither")
    imu_model = ImuModel() if imu_model is None else imu_model
    if not np.all(np.isfinite(shapes)):
        raise ValueError("shapes contain NaN or inf")
    shapes = deattenuate(shapes, rate, cfg.shape_gain, cfg.shape_gain_tau_s)
    idx = keyframes(T, rate, cfg.keyframe_rate)
    K = len(idx)
    if motion is not None:
        mu, msig = (np.asarray(m, dtype=float) for m in motion)
        if mu.shape != (K - 1, U, 6) or msig.shape != (K - 1, U, 6):
            raise ValueError(f"motion must be two ({K - 1}, {U}, 6) arrays, got {mu.shape} and {msig.shape}")
    sig = (np.full((T, U, 12), cfg.node_sigma) if node_sigma is None
           else cfg.recognizer_sigma_scale * np.asarray(node_sigma, dtype=float))
    S = shapes[idx]  # (K, U, 12, 3)

    def key(j, u):
        return j * U + u

    est_ = gtsam.noiseModel.mEstimator

    def kernel(name):
        return (est_.Huber if name == "huber" else est_.Cauchy).Create(cfg.huber_k)

    huber = kernel(cfg.kernel)

    def robust(model):
        return gtsam.noiseModel.Robust.Create(huber, model)

    # joints: unit k+1 relative to unit k (child: k+1), every keyframe
    Zj = relative_poses(S[:, 1:][:, :, _BOTTOM], S[:, :-1][:, :, _TOP])  # (K, U-1, 4, 4)
    sj = np.sqrt(sig[idx][:, 1:][:, :, _BOTTOM] ** 2 + sig[idx][:, :-1][:, :, _TOP] ** 2)
    Ij = point_fit_information(S[:, 1:][:, :, _BOTTOM], sj)
    # pads: unit at keyframe j relative to itself at j-1, from the pad nodes
    Zp = relative_poses(S[1:][:, :, WAIST_NODES], S[:-1][:, :, WAIST_NODES])  # (K-1, U, 4, 4)
    floor = np.r_[np.full(3, cfg.learned_rot_floor), np.full(3, cfg.learned_floor)]
    if pads is not None:
        pmu, psig = (np.asarray(m, dtype=float) for m in pads)
        if pmu.shape != (K - 1, U, 6) or psig.shape != (K - 1, U, 6):
            raise ValueError(f"pads must be two ({K - 1}, {U}, 6) arrays, got {pmu.shape} and {psig.shape}")
        Zp = Zp @ _expmap(pmu)
        cov_p = np.zeros(psig.shape + (6,))
        floor = np.r_[np.full(3, cfg.learned_rot_floor), np.full(3, cfg.learned_floor)]
        cov_p[..., np.arange(6), np.arange(6)] = np.maximum(psig, floor) ** 2
    else:
        if any(cfg.pad_slip):
            Zp = Zp @ _expmap(np.asarray(cfg.pad_slip, dtype=float))
        cov_p = np.linalg.inv(point_fit_information(S[1:][:, :, WAIST_NODES], cfg.pad_sigma))
        cov_p[..., :3, :3] += np.eye(3) * cfg.pad_rot_sigma**2
    p_int = interval_contact(contact, idx)
    use_imu = gyro is not None
    chained = use_imu and cfg.imu_chain
    free_sigma = cfg.imu_free_sigma if chained and cfg.imu_free_sigma is not None else cfg.free_sigma
    free = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.free_rot_sigma), np.full(3, free_sigma)])
    if chained and cfg.imu_free_robust:
        free = robust(free)  # the chain sees falls: let them move a unit that nothing holds
    if use_imu:
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        if gyro.shape != (T, U, 3) or accel.shape != (T, U, 3):
            raise ValueError(f"gyro and accel must be {(T, U, 3)}, got {gyro.shape} and {accel.shape}")
        dt = 1.0 / rate
        m_imu = max(1, int(round(cfg.imu_interval_s * cfg.keyframe_rate)))
        ua = accel / np.maximum(np.linalg.norm(accel, axis=-1, keepdims=True), 1e-9)  # up, sensor frame
        yaw_rate = np.sum(ua * gyro, axis=-1)  # (T, U): gyro rate about world up
        strut = _imu_strut_axis(S)  # (K, U, 3) in the unit frame
        bias_sigma = cfg.gyro_bias_sigma if cfg.gyro_bias_sigma is not None else imu_model.gyro_bias
        bias_walk = cfg.gyro_bias_walk if cfg.gyro_bias_walk is not None else imu_model.gyro_bias_walk
        grav = robust(gtsam.noiseModel.Isotropic.Sigma(1, cfg.gravity_sigma))
        yaw_model = robust(gtsam.noiseModel.Isotropic.Sigma(1, cfg.gyro_sigma))
        spin_prior = gtsam.noiseModel.Isotropic.Sigma(1, cfg.spin_sigma)
        seg_len = max(1, int(round(cfg.bias_segment_s * cfg.keyframe_rate)))
        bias_prior = gtsam.noiseModel.Isotropic.Sigma(3, max(bias_sigma, 1e-9))
        bias_between = gtsam.noiseModel.Isotropic.Sigma(3, max(bias_walk * math.sqrt(cfg.bias_segment_s), 1e-9))
        bias_seen: set = set()

        def spin_key(u, j):
            return _SPIN_KEY0 + u * 1_000_000 + j

        def add_spin(u, j):
            values.insert(spin_key(u, j), np.zeros(1))
            graph.add(gtsam.PriorFactorVector(spin_key(u, j), np.zeros(1), spin_prior))

        def add_imu(j, u):
            lo, hi = idx[j - m_imu] + 1, idx[j] + 1
            if chain is None or cfg.imu_chain_tilt:
                f = accel[lo:hi, u].mean(axis=0)
                cos = float(f[0] / max(np.linalg.norm(f), 1e-9))  # strut axis . up (the sensor's x is the strut)
                graph.add(gtsam.CustomFactor(grav, [key(j, u)], _gravity_error(strut[j, u], cos)))
            if chain is not None and not cfg.use_gyro:
                return
            seg = (j - 1) // seg_len
            bk = _BIAS_KEY0 + u * 100000 + seg
            if bk not in bias_seen:
                bias_seen.add(bk)
                values.insert(bk, np.zeros(3))
                if seg == 0:
                    graph.add(gtsam.PriorFactorPoint3(bk, np.zeros(3), bias_prior))
                else:
                    graph.add(gtsam.BetweenFactorPoint3(bk - 1, bk, np.zeros(3), bias_between))
            if not cfg.use_gyro:
                return
            add_spin(u, j)
            yaw = float(yaw_rate[lo:hi, u].sum() * dt)
            up_dt = ua[lo:hi, u].sum(axis=0) * dt
            graph.add(gtsam.CustomFactor(yaw_model, [key(j - m_imu, u), key(j, u), bk, spin_key(u, j - m_imu),
                                                     spin_key(u, j)], _yaw_error(yaw, up_dt)))

    chain = None
    m_chain = max(1, int(round(cfg.imu_chain_interval_s * cfg.keyframe_rate)))
    if use_imu and cfg.imu_chain:
        chain = _ImuChain(cfg, gtsam, S, idx, gyro, accel, rate, m_imu, imu_model, key,
                          lambda: graph, lambda: values, robust)
    map_links: dict = {}
    for link in _map or ():
        map_links.setdefault(link[0], []).append(link)
    map_model = gtsam.noiseModel.Robust.Create(kernel(cfg.map_kernel or cfg.kernel),
                                               gtsam.noiseModel.Isotropic.Sigma(1, cfg.map_sigma))
    solver = _SegmentedISAM2(cfg, gtsam)
    est = {}  # key -> Pose3 of the latest estimate (initial guesses for new keyframes)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 1e-4), np.full(3, 1e-5)])
    for u in range(U):
        P = gtsam.Pose3(gtsam.Rot3(np.asarray(R0[u], dtype=float)), np.asarray(t0[u], dtype=float))
        graph.add(gtsam.PriorFactorPose3(key(0, u), P, prior))
        values.insert(key(0, u), P)
        est[key(0, u)] = P
    if use_imu and cfg.use_gyro:
        for u in range(U):
            add_spin(u, 0)
    if chain is not None:
        for u in range(U):
            chain.start(u, est[key(0, u)])
    for k in range(U - 1):
        graph.add(gtsam.BetweenFactorPose3(key(0, k), key(0, k + 1), gtsam.Pose3(Zj[0, k]),
                                           gtsam.noiseModel.Gaussian.Information(Ij[0, k])))
    every = max(1, int(round(cfg.update_every_s * cfg.keyframe_rate)))
    seg_kf = max(every, int(round(cfg.segment_s * cfg.keyframe_rate)))
    n_pads = 0
    for j in range(1, K):
        for u in range(U):
            prev = est[key(j - 1, u)]
            if motion is not None:
                guess = prev.compose(gtsam.Pose3.Expmap(mu[j - 1, u]))
            elif p_int[j - 1, u] >= cfg.min_contact:
                guess = prev.compose(gtsam.Pose3(Zp[j - 1, u]))
            else:
                guess = prev
            values.insert(key(j, u), guess)
            est[key(j, u)] = guess
            graph.add(gtsam.BetweenFactorPose3(key(j - 1, u), key(j, u), gtsam.Pose3(), free))
            p = p_int[j - 1, u]
            if p >= cfg.min_contact:
                graph.add(gtsam.BetweenFactorPose3(key(j - 1, u), key(j, u), gtsam.Pose3(Zp[j - 1, u]),
                                                   robust(gtsam.noiseModel.Gaussian.Covariance(cov_p[j - 1, u] / p))))
                n_pads += 1
            if motion is not None:
                graph.add(gtsam.BetweenFactorPose3(
                    key(j - 1, u), key(j, u), gtsam.Pose3.Expmap(mu[j - 1, u]),
                    robust(gtsam.noiseModel.Diagonal.Sigmas(np.maximum(msig[j - 1, u], floor)))))
            if chain is not None and j % m_chain == 0:
                chain.add(j, u)
            if use_imu and j % m_imu == 0 and (chain is None or cfg.imu_chain_tilt or cfg.use_gyro):
                add_imu(j, u)
        for k in range(U - 1):
            graph.add(gtsam.BetweenFactorPose3(key(j, k), key(j, k + 1), gtsam.Pose3(Zj[j, k]),
                                               gtsam.noiseModel.Gaussian.Information(Ij[j, k])))
        for (ja, u_a, jb, u_b, pa, qb, nb) in map_links.get(j, ()):
            graph.add(gtsam.CustomFactor(map_model, [key(ja, u_a), key(jb, u_b)], _map_error(pa, qb, nb)))
        if j % every == 0 or j == K - 1:
            solver.update(graph, values, j, restart=j - solver.start >= seg_kf)
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for u in range(U):
                est[key(j, u)] = solver.pose(key(j, u))
            if chain is not None:
                chain.refresh(solver)
            if progress:
                progress(j / (K - 1))
    if use_imu or motion is not None:
        solver.refine()  # one more relinearisation pass over the last segment
    final = solver.estimate()
    Rk = np.zeros((K, U, 3, 3))
    tk = np.zeros((K, U, 3))
    for j in range(K):
        for u in range(U):
            P = final[key(j, u)]
            Rk[j, u], tk[j, u] = P.rotation().matrix(), P.translation()
    if cfg.map_factors and _map is None:
        links = associate(S, contact[idx], Rk, tk, idx, rate, cfg)
        logger.debug("smoother: %d map factors, second pass", len(links))
        # the second pass gets the shapes with the gain already applied
        return smooth(shapes, contact, R0, t0, rate, gyro=gyro, accel=accel, imu_model=imu_model, motion=motion,
                      pads=pads, node_sigma=node_sigma, config=dataclasses.replace(cfg, shape_gain=1.0),
                      progress=progress, _map=links)
    R, t = _interpolate(shapes, idx, Rk, tk, contact)
    logger.debug("smoother: %d keyframes, %d pad factors, imu %s, learned motion %s", K, n_pads, use_imu,
                 motion is not None)
    anchor = np.argmax(contact, axis=1).astype(np.int64)
    anchor[0] = -1
    return OdometryResult(R=R, t=t, nodes=frames.to_world(shapes, R, t), anchor=anchor,
                          held=(contact >= cfg.min_contact).any(axis=1))


def _to_step_start(accel: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """Specific force in the sensor frame at the start of each output period: ``(T, U, 3)``.

    The IMU (:meth:`simdata.robot.Robot.imu`) gives each period's mean specific force in the
    sensor frame at mid-period, with the period's mean rate; GTSAM's preintegration holds each
    sample in the frame at the start of its step.  Rotating by half the period's rotation
    (Rodrigues) moves the force there.
    """
    phi = 0.5 * dt * np.asarray(gyro, dtype=float)
    th = np.linalg.norm(phi, axis=-1, keepdims=True)
    k = phi / np.maximum(th, 1e-12)
    a = np.asarray(accel, dtype=float)
    kxa = np.cross(k, a)
    return a + np.sin(th) * kxa + (1.0 - np.cos(th)) * np.cross(k, kxa)


class _ImuChain:
    """The preintegrated IMU chain of :func:`smooth` (``SmootherConfig.imu_chain``), per unit.

    Variables: the IMU's own pose (``_IMUX_KEY0``) and velocity (``_IMUV_KEY0``) at every IMU
    keyframe, and a ``ConstantBias`` (``_IMUB_KEY0``) per unit and bias segment.  Factors:
    GTSAM's ``ImuFactor`` between consecutive IMU keyframes (the readings of the frames between
    them, preintegrated), a link from the unit pose to the IMU pose through the shape's spin-free
    sensor frame (:func:`simdata.frames.imu_axes`; spin about the strut left loose), a weak
    zero-velocity prior, the turn-on bias prior and the bias random walk.  New states are
    predicted from the latest estimate (:meth:`refresh` after every solver update).
    """

    def __init__(self, cfg, gtsam, S, idx, gyro, accel, rate, m_imu, imu_model, key, graph, values, robust):
        from simdata.robot import GRAVITY

        self.cfg, self.gtsam, self.idx, self.gyro = cfg, gtsam, idx, gyro
        self.accel = _to_step_start(accel, gyro, 1.0 / rate) if cfg.imu_mid_frame else accel
        self.dt, self.m, self.key, self.graph, self.values = 1.0 / rate, m_imu, key, graph, values
        a, b = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
        self.a, self.b = a, b
        # every keyframe's mount at once (one numpy pass instead of one per IMU state)
        self.mount_R = frames.imu_axes(S[:, :, a], S[:, :, b], np.zeros(3), np.array([0.0, 0.0, 1.0]))
        self.mount_t = 0.5 * (S[:, :, a] + S[:, :, b])
        p = gtsam.PreintegrationParams.MakeSharedU(GRAVITY)
        im = imu_model
        g_nd = max(im.gyro_noise_density, 1e-5)
        a_nd = max(im.accel_noise_density, 1e-4)
        p.setGyroscopeCovariance(np.eye(3) * (cfg.imu_noise_scale * g_nd) ** 2)
        p.setAccelerometerCovariance(np.eye(3) * (cfg.imu_noise_scale * a_nd) ** 2)
        p.setIntegrationCovariance(np.eye(3) * cfg.imu_integration_sigma ** 2)
        self.params = p
        a_bias, g_bias, a_walk, g_walk = im.accel_bias, im.gyro_bias, im.accel_bias_walk, im.gyro_bias_walk
        sq = math.sqrt(cfg.bias_segment_s)
        self.bias_prior = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, max(a_bias, 1e-6)), np.full(3, max(g_bias, 1e-7))])
        self.bias_walk = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, max(a_walk * sq, 1e-6)),
                                                               np.full(3, max(g_walk * sq, 1e-7))])
        link = gtsam.noiseModel.Diagonal.Sigmas(np.r_[cfg.imu_link_spin_sigma, cfg.imu_link_rot_sigma,
                                                      cfg.imu_link_rot_sigma, np.full(3, cfg.imu_link_sigma)])
        self.link = robust(link) if cfg.imu_link_robust else link
        self.v_reg = gtsam.noiseModel.Isotropic.Sigma(3, cfg.imu_velocity_sigma)
        self.seg_len = max(1, int(round(cfg.bias_segment_s * cfg.keyframe_rate)))
        self.nav: dict = {}  # unit -> (j, Pose3, velocity, ConstantBias) of its latest IMU keyframe

    def _mount(self, j, u):
        """The IMU frame in the unit frame at keyframe ``j`` from the shape (no spin): a Pose3."""
        return self.gtsam.Pose3(self.gtsam.Rot3(self.mount_R[j, u]), self.mount_t[j, u])

    def _keys(self, j, u):
        return _IMUX_KEY0 + u * _UNIT_STRIDE + j, _IMUV_KEY0 + u * _UNIT_STRIDE + j

    def _bias_key(self, j, u):
        return _IMUB_KEY0 + u * _UNIT_STRIDE + max(0, j - 1) // self.seg_len

    def start(self, u, pose):
        """The first IMU state of unit ``u`` at keyframe 0, the unit at ``pose``: spin from the measured gravity."""
        gtsam = self.gtsam
        X = pose.compose(self._mount(0, u))
        f = self.accel[: max(1, self.idx[min(self.m, len(self.idx) - 1)] + 1), u].mean(axis=0)
        up = X.rotation().matrix().T @ np.array([0.0, 0.0, 1.0])
        # the spin about the strut (x) that turns the nominal up onto the measured one: Rx(s)^T turns
        # a vector's angle atan2(z, y) by -s
        spin = math.atan2(up[2], up[1]) - math.atan2(f[2], f[1])
        X = X.compose(gtsam.Pose3(gtsam.Rot3.Rx(spin), np.zeros(3)))
        xk, vk = self._keys(0, u)
        bk = self._bias_key(0, u)
        g, v = self.graph(), self.values()
        v.insert(xk, X)
        v.insert(vk, np.zeros(3))
        v.insert(bk, gtsam.imuBias.ConstantBias())
        g.add(gtsam.PriorFactorVector(vk, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.05)))
        g.add(gtsam.PriorFactorConstantBias(bk, gtsam.imuBias.ConstantBias(), self.bias_prior))
        g.add(gtsam.BetweenFactorPose3(self.key(0, u), xk, self._mount(0, u), self.link))
        self.nav[u] = (0, X, np.zeros(3), gtsam.imuBias.ConstantBias())

    def add(self, j, u):
        """The chain of unit ``u`` from its last IMU keyframe to keyframe ``j``."""
        gtsam = self.gtsam
        j0, X0, V0, b0 = self.nav[u]
        pim = gtsam.PreintegratedImuMeasurements(self.params, b0)
        for f in range(self.idx[j0] + 1, self.idx[j] + 1):
            pim.integrateMeasurement(self.accel[f, u], self.gyro[f, u], self.dt)
        (x0, v0), (xk, vk) = self._keys(j0, u), self._keys(j, u)
        b_prev, bk = self._bias_key(j0, u), self._bias_key(j, u)
        g, v = self.graph(), self.values()
        if bk != b_prev:
            v.insert(bk, b0)
            g.add(gtsam.BetweenFactorConstantBias(b_prev, bk, gtsam.imuBias.ConstantBias(), self.bias_walk))
        g.add(gtsam.ImuFactor(x0, v0, xk, vk, bk, pim))
        g.add(gtsam.PriorFactorVector(vk, np.zeros(3), self.v_reg))
        g.add(gtsam.BetweenFactorPose3(self.key(j, u), xk, self._mount(j, u), self.link))
        ns = pim.predict(gtsam.NavState(X0, V0), b0)
        v.insert(xk, ns.pose())
        v.insert(vk, ns.velocity())
        self.nav[u] = (j, ns.pose(), ns.velocity(), b0)

    def refresh(self, solver):
        """Take each unit's latest IMU state from the solver (after an update)."""
        for u, (j, X, V, b) in self.nav.items():
            xk, vk = self._keys(j, u)
            try:
                self.nav[u] = (j, solver.value(xk), np.asarray(solver.value(vk)), solver.value(self._bias_key(j, u)))
            except (RuntimeError, IndexError, ValueError):
                pass  # not (yet) in the current segment: keep the prediction


class _SegmentedISAM2:
    """iSAM2 that starts a new segment every ``segment_s`` of data, or when an update fails.

    A long chain of stiff pad factors (sigmas of 0.05 mm against a 10 mm constant-pose prior)
    makes the information matrix ill-conditioned as it grows: iSAM2's Cholesky then meets an
    "indeterminate" system (the demo cave did at 434 s), and its cost per update grows with the
    whole history.  A new segment re-enters every variable that the pending factors share with
    the past (the latest poses, gyro biases, spins, map-linked poses) at its current estimate, with
    a prior of its marginal covariance: the Gaussian summary of everything before, as a fixed-lag
    smoother's marginalisation gives (the old segment's poses are no longer refined; without loop
    closures later data barely moves them).  A variable of an older segment, or one re-entered
    after a failed update (whose Bayes tree is half re-eliminated), gets a fixed prior instead.
    """

    def __init__(self, cfg: SmootherConfig, gtsam):
        self.gtsam, self.cfg = gtsam, cfg
        self.params = gtsam.ISAM2Params()
        self.params.setRelinearizeThreshold(cfg.relinearize_threshold)
        self.params.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(self.params)
        self._good = gtsam.Values()  # the estimate after the last successful update (see ``good``)
        self._stale = False
        self.keys: set = set()  # variables of the current segment
        self.frozen: dict = {}  # key -> value (Pose3 or array) of finished segments
        self.start = 0  # keyframe at which the current segment began
        self.segments = 1

    @property
    def good(self):
        """The current segment's whole estimate, computed only when asked for (a full back-substitution)."""
        if self._stale:
            self._good = self.isam.calculateEstimate()
            self._stale = False
        return self._good

    def pose(self, k):
        """The latest estimate of pose ``k`` of the current segment: solves for that variable only."""
        return self.isam.calculateEstimatePose3(k)

    def _solved(self, values) -> None:
        self.keys.update(values.keys())
        self._stale = True

    def _get(self, est, k):
        kind = _kind(k)
        if kind in ("spin", "velocity"):
            return est.atVector(k)
        if kind == "imu_bias":
            return est.atConstantBias(k)
        return est.atPoint3(k) if kind == "gyro_bias" else est.atPose3(k)

    def value(self, k):
        """The latest estimate of variable ``k`` of the current segment (solves for that variable only)."""
        kind = _kind(k)
        if kind in ("spin", "velocity"):
            return self.isam.calculateEstimateVector(k)
        if kind == "imu_bias":
            return self.isam.calculateEstimateConstantBias(k)
        return self.isam.calculateEstimatePoint3(k) if kind == "gyro_bias" else self.isam.calculateEstimatePose3(k)

    def _reenter(self, g, v, k, cov=None) -> None:
        """Add variable ``k`` to ``(g, v)`` at its latest value with a prior (covariance ``cov`` or a fixed one)."""
        gtsam, cfg = self.gtsam, self.cfg
        val = self._get(self.good, k) if k in self.keys else self.frozen[k]
        kind = _kind(k)
        if kind == "spin":
            factor, sig = gtsam.PriorFactorVector, np.full(1, cfg.spin_sigma)
        elif kind == "gyro_bias":
            factor, sig = gtsam.PriorFactorPoint3, np.full(3, 0.2 * DEG)
        elif kind == "velocity":
            factor, sig = gtsam.PriorFactorVector, np.full(3, 0.05)
        elif kind == "imu_bias":  # accelerometer (10 mg), then gyro (gtsam.imuBias.ConstantBias)
            from simdata.robot import GRAVITY

            factor, sig = gtsam.PriorFactorConstantBias, np.r_[np.full(3, 0.01 * GRAVITY), np.full(3, 0.2 * DEG)]
        else:
            factor, sig = gtsam.PriorFactorPose3, np.r_[np.full(3, cfg.free_rot_sigma), np.full(3, cfg.free_sigma)]
        noise = gtsam.noiseModel.Gaussian.Covariance(cov) if cov is not None else gtsam.noiseModel.Diagonal.Sigmas(sig)
        g.add(factor(k, val, noise))
        v.insert(k, val)

    def _missing(self, graph, values, have: set) -> list:
        return sorted({k for k in graph.keyVector() if not values.exists(k) and k not in have})

    def update(self, graph, values, j: int, restart: bool = False) -> None:
        """Add the factors and new variables of keyframes up to ``j`` and re-solve."""
        if restart:
            self._restart(graph, values, j, "segment of %.0f s" % self.cfg.segment_s)
            return
        g, v = graph, values
        missing = self._missing(graph, values, self.keys)  # variables of an earlier segment (map links)
        if missing:
            g, v = self.gtsam.NonlinearFactorGraph(), self.gtsam.Values()
            g.push_back(graph)
            v.insert(values)
            for k in missing:
                self._reenter(g, v, k)
        try:
            self.isam.update(g, v)
        except RuntimeError as exc:
            why = str(exc).strip().splitlines()[0]
            logger.warning("smoother: iSAM2 update at keyframe %d failed (%s); starting a new segment", j, why)
            if self._stale:  # the estimate before the failure was not computed: the best left of it
                try:
                    self._good = self.isam.calculateEstimate()
                except RuntimeError:
                    self._good = self.isam.getLinearizationPoint()
                self._stale = False
            self._restart(graph, values, j, why, failed=True)
            return
        self._solved(v)

    def _restart(self, graph, values, j: int, why: str, failed: bool = False) -> None:
        gtsam = self.gtsam
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        g.push_back(graph)
        v.insert(values)
        good = self.good
        missing = self._missing(graph, values, set())
        covs = {} if failed else self._marginals([k for k in missing if k in self.keys])
        for k in missing:
            self._reenter(g, v, k, covs.get(k))
        for k in good.keys():
            self.frozen[k] = self._get(good, k)
        self.isam = gtsam.ISAM2(self.params)
        self._good, self._stale, self.keys = gtsam.Values(), False, set()
        self.start = j
        self.segments += 1
        logger.debug("smoother: new segment at keyframe %d (%s)", j, why)
        try:
            self.isam.update(g, v)
        except RuntimeError as exc:
            raise SmootherError(f"smoother: iSAM2 failed at keyframe {j} in a fresh segment "
                               f"({str(exc).strip().splitlines()[0]}): the factor graph is degenerate") from None
        self._solved(v)

    def _marginals(self, keys: list) -> dict:
        """Marginal covariances of ``keys`` of the current segment: key -> (d, d) array.

        One joint query: its diagonal blocks are the single marginals (the demo crawl's result
        equal to 3e-9 mm), in 6.2 instead of 7.7 s over that crawl's 32 segment starts (26 keys on
        average).  Where the joint query fails (a key not yet in the tree), per key; a key without
        one is re-entered with its default prior.
        """
        if not keys:
            return {}
        try:
            joint = self.isam.jointMarginalCovariance(keys)
            return {k: joint.at(k, k) for k in keys}
        except (RuntimeError, IndexError):
            pass
        out = {}
        for k in keys:
            try:
                out[k] = self.isam.marginalCovariance(k)
            except (RuntimeError, IndexError):  # not (yet) in iSAM2's tree: re-entered with its default prior
                logger.debug("no marginal covariance for key %s; its default prior is used", k)
        return out

    def refine(self) -> None:
        """One more relinearisation pass over the current segment (kept only if it succeeds)."""
        try:
            self.isam.update()
            self._stale = True
        except RuntimeError as exc:
            logger.warning("smoother: final relinearisation failed (%s); keeping the last estimate",
                           str(exc).strip().splitlines()[0])

    def estimate(self) -> dict:
        """Pose key -> Pose3 over all segments (the latest segment's estimate wins)."""
        out = {k: val for k, val in self.frozen.items() if k < _BIAS_KEY0}
        for k in self.good.keys():
            if k < _BIAS_KEY0:
                out[k] = self.good.atPose3(k)
        return out


def keyframes(T: int, rate: float, keyframe_rate: float = 10.0) -> np.ndarray:
    """Frame indices of the keyframes: every ``rate / keyframe_rate`` frames and the last frame, ``(K,) int``."""
    every = max(1, int(round(rate / keyframe_rate)))
    idx = np.arange(0, T, every)
    if idx[-1] != T - 1:
        idx = np.r_[idx, T - 1]
    return idx


def interval_contact(contact: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Lowest anchoring probability over each keyframe interval (both ends included): ``(K - 1, U) float``.

    ``contact`` is ``(T, U)`` per frame, ``idx`` the ``(K,)`` keyframe indices.  An interval counts
    as anchored only as far as its least anchored frame: the pad factor, the pad model's training
    intervals and ``bench/pad_bias.py`` all read this.
    """
    contact = np.asarray(contact)
    if len(idx) < 2:
        return np.zeros((0,) + contact.shape[1:])
    return np.stack([contact[idx[j - 1]:idx[j] + 1].min(axis=0) for j in range(1, len(idx))])


def _interpolate(shapes: np.ndarray, idx: np.ndarray, Rk: np.ndarray, tk: np.ndarray, contact: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Poses at every frame from the keyframe poses.

    Between keyframes the body keeps the configuration its shapes give (:func:`mapping.odometry.
    local_chain`, joints exact) and is placed by a weighted rigid fit onto the keyframes' world
    nodes interpolated in time, the pad nodes weighted by the contact probability (so anchored
    pads hold still between keyframes, as they do across them).  Keyframes keep their smoothed poses.
    """
    T, U = shapes.shape[:2]
    Rl, tl = local_chain(shapes)
    local = frames.to_world(shapes, Rl, tl)  # (T, U, 12, 3) in unit 0's frame
    world_k = frames.to_world(shapes[idx], Rk, tk)  # (K, U, 12, 3)
    f = np.arange(T)
    b = np.clip(np.searchsorted(idx, f, side="left"), 1, max(len(idx) - 1, 1)) if len(idx) > 1 else np.zeros(T, int)
    a = np.maximum(b - 1, 0)
    span = np.maximum(idx[b] - idx[a], 1)
    alpha = np.clip((f - idx[a]) / span, 0.0, 1.0)[:, None, None, None]
    target = (1.0 - alpha) * world_k[a] + alpha * world_k[b]
    w = np.full((T, U, 12), 1e-4)  # unanchored nodes only matter when nothing is anchored
    w[:, :, WAIST_NODES] = np.maximum(1e-4, contact)[:, :, None]
    G, g = _weighted_fit(local.reshape(T, -1, 3), target.reshape(T, -1, 3), w.reshape(T, -1))
    R = np.einsum("tij,tujk->tuik", G, Rl)
    t = np.einsum("tij,tuj->tui", G, tl) + g[:, None, :]
    R[idx], t[idx] = Rk, tk
    return R, t


def _weighted_fit(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fit ``dst ~ R src + t`` batched over the first axis: (T, n, 3), (T, n, 3), (T, n)."""
    w = w / w.sum(axis=1, keepdims=True)
    ms = np.einsum("tn,tni->ti", w, src)
    md = np.einsum("tn,tni->ti", w, dst)
    H = np.einsum("tn,tni,tnj->tij", w, dst - md[:, None], src - ms[:, None])
    Uu, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Uu @ Vt))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = Uu @ D @ Vt
    return R, md - np.einsum("tij,tj->ti", R, ms)
