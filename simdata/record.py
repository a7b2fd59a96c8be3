"""The episode recorder: one simulated crawl in, one episode in the dataset schema out.

Every loop that records the robot (the dataset generator, the locomotion experiments, the mapper's
exploration) goes through :func:`record`: it builds the :class:`simdata.sim.Simulation`, samples it
at ``rate`` Hz, applies the sensor models once, with one seeding rule, and returns the arrays under
the names of :data:`simdata.dataset.FEATURES` (contact truth and IMU included).

Seeding rule: the ``rng`` passed in is split with ``rng.spawn(2)`` into the thread-sensor stream
and the IMU stream, so adding or changing one sensor never changes the other's readings.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Callable

import numpy as np

from . import dataset, frames
from .materials import Materials
from .robot import RobotConfig
from .sensors import imu_model, sensor_model
from .sim import Schedule, Simulation

log = logging.getLogger(__name__)

#: Per-frame quantities read from the simulation, named as in the dataset.
_FRAME_KEYS = ("time", "thread/length", "valves", "pressure", "nodes/world", "imu/gyro_true", "imu/accel_true",
               "contact_truth/unit_force", "contact_truth/bilateral", "contact_truth/pad_slip",
               "contact_truth/penetration")
_CONTACT_KEYS = ("pos", "normal", "force", "unit", "node")


@dataclasses.dataclass
class Episode:
    """A recorded episode.

    Attributes
    ----------
    arrays : dict
        Every feature of :data:`simdata.dataset.FEATURES` (the world's arrays included).
    sim : Simulation
        The simulation, at the end of the episode (for video, progress, further stepping).
    info : dict
        ``start_s`` (m), ``progress_m`` (centre-line progress of the centroid), ``frames``.
    """

    arrays: dict
    sim: Simulation
    info: dict


def check_rate(rate: float, control_dt: float) -> None:
    """Raise ``ValueError`` unless a frame at ``rate`` Hz is a whole number of ``control_dt`` s periods."""
    if not (isinstance(rate, (int, float)) and np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    periods = 1.0 / (rate * control_dt)
    if abs(periods - round(periods)) > 1e-6 or round(periods) < 1:
        raise ValueError(f"rate {rate} Hz is not a whole number of {1000 * control_dt:.3g} ms control periods "
                         f"per frame (e.g. 50 or 10 Hz)")


def record(world, schedule: Schedule, config: RobotConfig = RobotConfig(), *, duration: float, rate: float = 50.0,
           sensor: str = "default", rng: np.random.Generator | None = None, materials: Materials | None = None,
           start_s=None, stop: Callable[[Simulation], bool] | None = None,
           on_frame: Callable[[Simulation, int], None] | None = None, label: str | None = None) -> Episode:
    """Simulate and record one episode.

    Parameters
    ----------
    world : simdata.worlds.World
    schedule : callable
        ``schedule(t) -> (n_units, 2)`` valve commands (e.g. a ``simdata.gait.TravellingWave``).
    config : RobotConfig
    duration : float
        Longest recorded time, s (the first frame is at t = 0, after settling).
    rate : float
        Frame rate, Hz.
    sensor : str
        Sensor level (``clean``, ``default``, ``harsh``) of the thread sensors and the IMU.
    rng : numpy.random.Generator
        Source of all sensor randomness (see the module docstring); required unless ``sensor`` is
        ``clean``.
    materials : Materials, optional
    start_s : float or sequence of float, optional
        Start arc length or candidates (:class:`simdata.sim.Simulation`).
    stop : callable, optional
        ``stop(sim) -> bool`` checked after each frame: True ends the episode early.
    on_frame : callable, optional
        ``on_frame(sim, i)`` after frame ``i`` was read (video, progress bars).
    label : str, optional
        Replaces the simulation's label in error messages.

    Returns
    -------
    Episode
        Raises :class:`simdata.sim.SimulationDiverged` (or ``PlacementError``) on failure.
    """
    check_rate(rate, config.control_dt)
    thread_model, imu = sensor_model(sensor), imu_model(sensor)
    if rng is None:
        rng = np.random.default_rng(0) if sensor == "clean" else None
        if rng is None:
            raise TypeError("record needs rng=numpy.random.default_rng(seed) for a noisy sensor level")
    sim = Simulation(world, schedule, config, materials=materials, start_s=start_s)
    if label:
        sim.label = label
    n = max(1, int(round(duration * rate)))
    dt = 1.0 / rate
    rec = {k: [] for k in _FRAME_KEYS}
    cons = {k: [] for k in _CONTACT_KEYS}
    start = [0]
    sim.robot.imu()  # discard the settling samples
    for i in range(n):
        if i:
            sim.advance(dt)
        gyro, accel = sim.robot.imu()
        truth = sim.contact_truth()
        rec["time"].append(sim.time)
        rec["thread/length"].append(sim.thread_lengths())
        rec["valves"].append(sim.robot.valves.copy())
        rec["pressure"].append(sim.robot.pressure.copy())
        rec["nodes/world"].append(sim.nodes())
        rec["imu/gyro_true"].append(gyro)
        rec["imu/accel_true"].append(accel)
        for k in ("unit_force", "bilateral", "pad_slip", "penetration"):
            rec[f"contact_truth/{k}"].append(truth[k])
        c = sim.contacts()
        for k in cons:
            cons[k].append(c[k])
        start.append(start[-1] + len(c["force"]))
        if on_frame is not None:
            on_frame(sim, i)
        if stop is not None and stop(sim):
            break
    a = {k: np.array(v) for k, v in rec.items()}
    X = a["nodes/world"]
    R, t = frames.unit_pose(X)
    thread_rng, imu_rng = rng.spawn(2)
    a["thread/reading"] = thread_model.apply(a["thread/length"], rate, thread_rng)
    a["imu/gyro"], a["imu/accel"] = imu.apply(a["imu/gyro_true"], a["imu/accel_true"], rate, imu_rng)
    a["contact_truth/bilateral"] = a["contact_truth/bilateral"].astype(np.uint8)
    a.update({
        "nodes/unit": np.einsum("tkji,tknj->tkni", R, X - t[..., None, :]), "pose/rotation": R, "pose/translation": t,
        "contacts/start": np.array(start, dtype=np.int64),
        "contacts/pos": np.concatenate(cons["pos"]).reshape(-1, 3),
        "contacts/normal": np.concatenate(cons["normal"]).reshape(-1, 3),
        "contacts/force": np.concatenate(cons["force"]),
        "contacts/unit": np.concatenate(cons["unit"]).astype(np.int16),
        "contacts/node": np.concatenate(cons["node"]).astype(np.int16),
    })
    mesh = world.truth_mesh()
    a.update({"world/centerline": world.centerline, "world/arclength": world.arclength, "world/radius": world.radius,
              "world/mesh_vertices": np.asarray(mesh.vertices), "world/mesh_faces": np.asarray(mesh.faces)})
    missing = set(dataset.FEATURES) - set(a)
    assert not missing, f"recorder lacks features {sorted(missing)}"
    info = {"start_s": float(sim.start_s), "progress_m": float(sim.progress() - sim.start_progress),
            "frames": int(len(a["time"]))}
    return Episode(arrays={k: a[k] for k in dataset.FEATURES}, sim=sim, info=info)


__all__ = ["record", "check_rate", "Episode"]
