"""``mapping explore``: crawl into a world, recognise shapes, dead-reckon, map by touch, score, report.

Stages (each also run on oracle inputs, so an error can be attributed to one of them):

1. **Simulation** (``simdata.sim``): the robot crawls with six bumpers per unit (all waist nodes,
   so the whole cross-section is touched) on the travelling wave (ΔT 0.6 s, Δt 0.2 s) until its
   centroid has travelled ``travel`` m or ``max_time`` s have passed; the thread lengths go
   through the default sensor model (``simdata.sensors``) at 50 Hz.
2. **Recognition** (``recog``): the streaming recogniser turns each frame's readings and valve
   commands into the five unit shapes.
3. **Odometry** (:mod:`mapping.smoother`, the default; :mod:`mapping.odometry` for the old
   chaining): a learned contact detector gives each unit's anchoring probability, and a GTSAM
   iSAM2 smoother fuses the joint triangles of the recognised shapes, robust pad factors with a
   learned pad-slip model, the preintegrated IMU and follow-the-leader map factors (a second
   pass), from the known start pose.
4. **Contact surface** (:mod:`mapping.contacts`): the waist nodes of gripping units, pushed out by
   the bumper reach, one point per node and grip episode, normals toward the body axis.
5. **Reconstruction** (:mod:`mapping.reconstruct`): Poisson surface (headline) and a swept tube.
6. **Scoring** (:mod:`mapping.metrics`) against the true wall cropped to the stretch passed.

Modes: ``estimated`` runs 2-5 on the robot's own signals; ``oracle`` maps MuJoCo's true wall
contacts along the true trajectory.  ``metrics.json["attribution"]`` always holds: recognition
error, odometry with true shapes, the surface from true node positions, and MuJoCo's contacts.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Callable

import numpy as np

log = logging.getLogger(__name__)

from simdata.worlds import EXPLORE_WORLDS  # noqa: E402  (the worlds own their lists)
MODES = ("estimated", "oracle")


from simdata.config import ConfigError  # noqa: E402


class ExploreError(ConfigError):
    """Bad arguments to an exploration run (raised before any simulation)."""


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """One exploration run.

    Attributes
    ----------
    world : str
    seed : int
    length : float
        Centre-line length of the world, m.
    travel : float or None
        Stop after the centroid has travelled this far, m (default ``length - 1.0``).
    max_time : float
        Simulated time limit, s.
    mode : str
        ``estimated`` or ``oracle``.
    model : str or None
        Recogniser run/model directory (default: the shipped MLP recogniser, recog/default_mlp).
    period, delay : float
        Gait ΔT and Δt, s.
    rate : float
        Sensor rate, Hz.
    sensor : str
        Sensor level.
    video : bool
    """

    world: str = "cave"
    seed: int = 0
    length: float = 3.0
    travel: float | None = None
    max_time: float = 500.0
    mode: str = "estimated"
    model: str | None = None
    period: float = 0.6
    delay: float = 0.2
    rate: float = 50.0
    sensor: str = "default"
    video: bool = True
    odometry: str = "smoother"
    grip: str = "learned"
    sensors: str = "all"
    ablation: str = "light"

    def __post_init__(self):
        ablation_variants(self.ablation)
        if self.world not in EXPLORE_WORLDS:
            raise ExploreError(f"unknown world {self.world!r}; choose from {', '.join(EXPLORE_WORLDS)}")
        if self.mode not in MODES:
            raise ExploreError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ExploreError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not 1.5 <= self.length <= 10.0:  # >= twice the worlds' 0.75 m straight lead-in
            raise ExploreError(f"length must be 1.5-10 m, got {self.length}")
        if self.travel is not None and not 0.05 <= self.travel <= self.length:
            raise ExploreError(f"travel must be 0.05 m to the world length, got {self.travel}")
        if not 1.0 <= self.max_time <= 7200:
            raise ExploreError(f"max_time must be 1-7200 s, got {self.max_time}")
        from mapping.odometry import ANCHORS, GRIPS

        if self.odometry not in ANCHORS:
            raise ExploreError(f"odometry must be one of {', '.join(ANCHORS)}, got {self.odometry!r}")
        _check_choice("grip", self.grip, GRIPS)
        _check_choice("sensors", self.sensors, SENSOR_SETS)
        if self.model is not None and not Path(self.model).exists():
            raise ExploreError(f"{self.model}: model not found")
        from simdata.gait import TravellingWave
        from simdata.record import check_rate
        from simdata.robot import RobotConfig
        from simdata.sensors import SENSOR_LEVELS

        _check_choice("sensor", self.sensor, tuple(SENSOR_LEVELS))
        robot = RobotConfig()
        try:  # checked here, before ``explore`` writes anything into its folder
            check_rate(self.rate, robot.control_dt)
            TravellingWave(robot.n_units, self.period, self.delay)
        except ValueError as exc:
            raise ExploreError(str(exc)) from None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def target_travel(self) -> float:
        return self.travel if self.travel is not None else max(0.1, self.length - 1.0)


SENSOR_SETS = ("all", "touch")
# the ablation: today's chaining (valve grip, no IMU), contact-gated chaining (+ accelerometer tilt),
# then the smoother with the learned pad model (+ the preintegrated IMU chain, + gyro yaw with bias
# states, + learned motion, + follow-the-leader map factors; the headline with the tilt factor
# instead of the chain, as before 2026-12-17); true contact as oracle (full ablation only)
ODOMETRY_VARIANTS = {"": ("chain", "valves", False), "_settle": ("chain", "settle", False),
                     "_settle_imu": ("chain", "settle", True), "_learned": ("chain", "learned", False),
                     "_learned_imu": ("chain", "learned", True), "_smoother": ("smoother", "learned", False),
                     "_smoother_imu": ("smoother", "learned", True),
                     "_smoother_imu_gyro": ("smoother_gyro", "learned", True),
                     "_smoother_imu_motion": ("smoother_motion", "learned", True),
                     "_smoother_motion": ("smoother_motion", "learned", False),  # touch only + learned motion
                     "_smoother_map": ("smoother_map", "learned", False),
                     "_smoother_imu_map": ("smoother_map", "learned", True),
                     "_smoother_imu_map_tilt": ("smoother_map_tilt", "learned", True)}
"""Odometry rows of the ablation: suffix of ``odometry_{true,estimated}_shapes`` -> (kind, grip, IMU)."""
LIGHT_VARIANTS = ("", "_smoother_imu", "_smoother_imu_map")


def ablation_variants(ablation: str) -> dict:
    """The :data:`ODOMETRY_VARIANTS` an ``ablation`` setting scores in ``metrics.json["attribution"]``.

    ``full``: all; ``light``: today's chaining and the smoother with the IMU, without and with map
    factors; or a comma-separated list of row names (e.g. ``_smoother,_smoother_motion``; ``valves``
    is the old chaining).  Each on true and recognised shapes; the headline is always scored.
    :class:`ExploreError` for an unknown setting.
    """
    if ablation == "full":
        return dict(ODOMETRY_VARIANTS)
    if ablation == "light":
        return {k: ODOMETRY_VARIANTS[k] for k in LIGHT_VARIANTS}
    names = [n.strip() for n in str(ablation).split(",") if n.strip()]
    names = ["" if n in ("valves", "_valves") else n if n.startswith("_") else "_" + n for n in names]
    bad = [n for n in names if n not in ODOMETRY_VARIANTS]
    if not names or bad:
        known = ", ".join(["light", "full", "valves"] + [k for k in ODOMETRY_VARIANTS if k])
        raise ExploreError(f"ablation must be light, full or a comma-separated list of rows ({known}), "
                           f"got {ablation!r}")
    return {n: ODOMETRY_VARIANTS[n] for n in dict.fromkeys(names)}

"""The robot's sensors a run may use: ``all`` (threads, valves, IMU) or ``touch`` (threads and valves)."""


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ExploreError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


EXPLORE_HELP = {
    "world": "cave, pipe, channel, bend or vertical", "length": "centre-line length of the world, m",
    "travel": "stop after this much travel, m (default length - 1)", "max_time": "simulated time limit, s",
    "mode": "estimated or oracle", "model": "recogniser run or model folder (default: the shipped MLP, recog/default_mlp)",
    "period": "gait ΔT, s", "delay": "gait Δt, s", "rate": "sensor rate, Hz", "sensor": "clean, default or harsh",
    "video": "write explore.mp4",
    "ablation": "attribution rows: light (oracle, true nodes, old chaining, smoother + IMU, + map factors), full (every odometry variant) or a comma-separated list of rows (e.g. _smoother,_smoother_motion)", "odometry": "odometry: smoother (factor graph), or chaining: lsq, longest or nearest (mapping.odometry.ANCHORS)",
    "grip": "grip source: valves, settle (detector) or learned (the shipped learned detector of the sensor set)",
    "sensors": "all (threads, valves, IMU) or touch (threads and valves)",
}
"""Help text of the ``mapping explore`` flags (the flags themselves come from :class:`ExploreConfig`)."""


def _world(config: ExploreConfig):
    from simdata import worlds

    name, params = worlds.preset(config.world, config.length)
    return worlds.make_world(name, seed=config.seed, **params)


def load_recognizer(model: str | None):
    """The streaming recogniser and its metadata for a run or model directory.

    ``None``: the shipped MLP (``recog.DEFAULT_MLP_DIR``), the most accurate shipped recogniser
    (``rec2_v1`` test split 1.11 mm mean against the LSTM's 1.19, six-pad ``rec6`` test 1.16 against
    1.29; ``docs/training.md``) and, in its earlier version, the better one for odometry on the
    development crawls (seed-100 cave / pipe, smoother drift 12 / 8 % against 24 / 47 % with the LSTM).
    """
    import recog

    net, meta = recog.load_model_dir(recog.DEFAULT_MLP_DIR if model is None else model)
    return recog.ShapeRecognizer(net, n_units=5), meta


def recognise(recognizer, readings: np.ndarray, valves: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Every unit's shape over a recorded episode, and its per-node sigma where the recogniser gives one.

    The whole sequence in one batched call (``ShapeRecognizer.predict``, equal to streaming
    ``step`` from a fresh state to float32 rounding; the tests check it), not one call per frame.

    Parameters
    ----------
    recognizer : recog.ShapeRecognizer (or anything with ``step``/``reset``)
    readings : (T, U, 24) float, m
    valves : (T, U, 2) float

    Returns
    -------
    shapes : (T, U, 12, 3) float, m
    sigma : (T, U, 12) float, m, or None
    """
    if hasattr(recognizer, "predict") and hasattr(recognizer, "has_sigma"):
        if recognizer.has_sigma:
            return recognizer.predict(readings, valves, return_sigma=True)
        return recognizer.predict(readings, valves), None
    recognizer.reset()  # a streaming-only recogniser
    shapes = np.stack([recognizer.step(readings[k], valves[k]) for k in range(len(readings))])
    return shapes, None


EPISODE_DIR = "episode"
"""Where ``explore`` saves the crawl it records, as a one-episode dataset (``mapping run`` reads it)."""


def record_crawl(config: ExploreConfig, world, progress: Callable[[float], None] | None = None, video_path=None):
    """Crawl until the centroid has travelled ``config.target_travel`` or ``max_time`` passed.

    One episode through ``simdata.record.record`` (the suite's one recorder): six bumpers per
    unit, the travelling wave, the thread and IMU sensor models of ``config.sensor``.

    Returns
    -------
    arrays : dict
        The episode in the dataset schema (``simdata.dataset.FEATURES``).
    attrs : dict
        The episode file's attributes (world, gait, robot, episode).
    """
    from simdata.gait import TravellingWave
    from simdata.record import record
    from simdata.robot import VERTICAL_BUMPERS, RobotConfig

    rconf = RobotConfig(bumper_nodes=VERTICAL_BUMPERS)
    gait = TravellingWave(rconf.n_units, config.period, config.delay, reverse=True)
    state = {"writer": None, "travelled": 0.0}
    frame_every = int(round(config.rate))  # one video frame per simulated second

    def on_frame(sim, i):
        if video_path is not None and state["writer"] is None:
            from simdata.render import VideoWriter, camera_for

            state["writer"] = VideoWriter(sim.model, video_path, **camera_for(sim._start.heading))
        if state["writer"] is not None and i % frame_every == 0:
            state["writer"].frame(sim.data, sim.centroid())
        if i % 25 == 0:
            state["travelled"] = sim.progress() - sim.start_progress
            if progress:
                progress(state["travelled"])

    def stop(sim):
        return state["travelled"] >= config.target_travel

    try:
        ep = record(world, gait, rconf, duration=config.max_time + 1.0 / config.rate, rate=config.rate,
                    sensor=config.sensor, rng=np.random.default_rng([config.seed, 7]), stop=stop, on_frame=on_frame)
    finally:
        if state["writer"] is not None:
            state["writer"].close()
    attrs = {"world": world.to_dict(), "gait": gait.to_dict(), "robot": dataclasses.asdict(rconf),
             "episode": {"index": 0, "seed": config.seed, "start_s": ep.info["start_s"],
                         "progress_m": ep.info["progress_m"], "sensor": config.sensor,
                         "explore": dataclasses.asdict(config)}}
    return ep.arrays, attrs


def save_episode(directory, arrays: dict, attrs: dict, rate: float, sensor: str) -> Path:
    """Write one recorded crawl as a one-episode dataset in ``directory`` (atomic files)."""
    from simdata import dataset
    from simdata.sensors import imu_model, sensor_model

    directory = Path(directory)
    if (directory / dataset.INFO_FILE).exists():  # re-running into the same folder replaces it
        (directory / dataset.INFO_FILE).unlink()
    info = dataset.init_dataset(directory, {"name": "mapping.explore"}, rate, len(arrays["valves"][0]),
                                {**sensor_model(sensor).to_dict(), "level": sensor, "imu": imu_model(sensor).to_dict()})
    entry = dataset.write_episode(directory, 0, arrays, attrs, dataset.split_of(int(attrs["world"]["seed"])))
    dataset.add_episode(info, entry)
    dataset.write_info(directory, info)
    return directory


def load_episode(data, index: int) -> dict:
    """A recorded episode, checksum-verified, as the mapping stages read it.

    Returns
    -------
    dict
        ``time`` (T,), ``lengths``/``readings`` (T, U, 24), ``valves`` (T, U, 2), ``nodes`` (T, U, 12, 3),
        ``R`` (T, U, 3, 3), ``t`` (T, U, 3), ``shapes_true`` (T, U, 12, 3), the true wall contacts
        above 0.05 N (``contact_points``/``contact_normals`` (c, 3), ``contact_step``/``contact_unit``
        (c,) int), ``contact_truth`` (dict of (T, U)), ``world`` (rebuilt from its recorded name,
        seed and parameters), ``bumper_config`` (the RobotConfig), ``period``, ``delay``, ``rate``,
        ``attrs``, ``imu_model`` (the IMU error figures of ``info.json``, a dict, or None).  Lengths in m.
    """
    from simdata import dataset, worlds
    from simdata.robot import RobotConfig

    ds = dataset.Dataset(data)
    a = ds.load(index, verify=True)
    attrs = a["attrs"]
    f64 = lambda k: np.asarray(a[k], dtype=np.float64)  # noqa: E731
    start = a["contacts/start"]
    step = np.repeat(np.arange(len(start) - 1), np.diff(start))
    keep = a["contacts/force"] > 0.05
    fields = {f.name for f in dataclasses.fields(RobotConfig)}
    robot = {k: tuple(v) if isinstance(v, list) else v for k, v in attrs["robot"].items() if k in fields}
    where = ds.path(index)
    if "imu/accel" not in a or "imu/gyro" not in a:
        raise dataset.DatasetError(f"{where}: no imu/accel and imu/gyro (a format-{ds.info.get('format_version')} "
                                   f"dataset, recorded before the true IMU): re-record the episode")
    try:
        world = worlds.world_from_dict(attrs["world"])
        rconf = RobotConfig(**robot)
        period, delay = float(attrs["gait"]["period"]), float(attrs["gait"]["delay"])
    except (KeyError, TypeError, ValueError) as exc:
        raise dataset.DatasetError(f"{where}: episode attributes cannot be used ({type(exc).__name__}: {exc})") from None
    return {
        "time": f64("time"), "lengths": f64("thread/length"), "readings": f64("thread/reading"),
        "valves": f64("valves"), "nodes": f64("nodes/world"), "R": f64("pose/rotation"), "t": f64("pose/translation"),
        "shapes_true": f64("nodes/unit"),
        "contact_points": f64("contacts/pos")[keep], "contact_normals": f64("contacts/normal")[keep],
        "contact_step": step[keep], "contact_unit": a["contacts/unit"][keep].astype(np.int64),
        "contact_truth": {k.split("/")[1]: f64(k) for k in dataset.FEATURES if k.startswith("contact_truth/")},
        "imu_accel": f64("imu/accel"), "imu_gyro": f64("imu/gyro"),
        "world": world, "bumper_config": rconf, "period": period, "delay": delay, "rate": ds.rate_hz, "attrs": attrs,
        "imu_model": (ds.info.get("sensor") or {}).get("imu"),
    }


def explore(config: ExploreConfig, out, progress: Callable[[str, float], None] | None = None) -> dict:
    """Record one crawl into ``out/episode`` (a dataset), then map it with :func:`run_episode`.

    Writes ``metrics.json``, meshes, MP4 and ``report.html`` into ``out``; the same bytes as
    ``mapping run --data out/episode`` gives.
    """
    from simdata.io import write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", config.to_dict())
    recognizer = None if config.mode == "oracle" and config.model is None else load_recognizer(config.model)
    world = _world(config)
    t0 = time.perf_counter()
    arrays, attrs = record_crawl(config, world, progress=(lambda d: progress("simulate", d)) if progress else None,
                                 video_path=out / "explore.mp4" if config.video else None)
    save_episode(out / EPISODE_DIR, arrays, attrs, config.rate, config.sensor)
    simulate_s = time.perf_counter() - t0
    return run_episode(out / EPISODE_DIR, 0, out, mode=config.mode, recognizer=recognizer,
                       timings={"simulate_s": simulate_s}, progress=progress, odometry=config.odometry,
                       grip_source=config.grip, sensors=config.sensors, ablation=config.ablation)


def run(data, out, episodes=None, mode: str = "estimated", model: str | None = None,
        progress: Callable[[str, float], None] | None = None, odometry: str = "smoother", grip: str = "learned",
        sensors: str = "all", ablation: str = "light", shape_gain: float = 1.0) -> list[dict]:
    """``mapping run``: map recorded episodes of the dataset ``data`` without simulating.

    One episode writes its outputs into ``out``; several write ``out/episode_{k:06d}/`` each.
    ``shape_gain``: ``SmootherConfig.shape_gain`` for the recognised shapes (1: off, the default;
    a study option, ``mapping.smoother.RECOGNISED_SHAPE_GAIN``).
    """
    from simdata import dataset

    from mapping.odometry import ANCHORS

    if mode not in MODES:
        raise ExploreError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if odometry not in ANCHORS:
        raise ExploreError(f"odometry must be one of {', '.join(ANCHORS)}, got {odometry!r}")
    from mapping.odometry import GRIPS

    _check_choice("grip", grip, GRIPS)
    _check_choice("sensors", sensors, SENSOR_SETS)
    ablation_variants(ablation)
    from mapping import smoother as SM

    try:  # the smoother's own check, before any work
        SM.SmootherConfig(shape_gain=shape_gain)
    except ValueError as exc:
        raise ExploreError(str(exc)) from None
    ds = dataset.Dataset(data)
    indices = [e["index"] for e in ds.episodes()] if episodes is None else [int(k) for k in episodes]
    for k in indices:
        ds.path(k)  # unknown indices fail before any work
    recognizer = None if mode == "oracle" and model is None else load_recognizer(model)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from simdata.io import write_json_atomic

    write_json_atomic(out / "run_config.json", {"data": str(Path(data).resolve()), "episodes": indices, "mode": mode,
                                                "model": None if model is None else str(model), "odometry": odometry,
                                                "grip": grip, "sensors": sensors, "shape_gain": shape_gain})
    results = []
    for k in indices:
        target = out if len(indices) == 1 else out / f"episode_{k:06d}"
        results.append(run_episode(data, k, target, mode=mode, recognizer=recognizer, progress=progress,
                                   odometry=odometry, grip_source=grip, sensors=sensors, ablation=ablation,
                                   shape_gain=shape_gain))
    return results


def run_episode(data, index: int, out, *, mode: str = "estimated", recognizer=None, timings: dict | None = None,
                progress: Callable[[str, float], None] | None = None, odometry: str = "smoother",
                grip_source: str = "learned", sensors: str = "all", ablation: str = "light",
                shape_gain: float = 1.0) -> dict:
    """Recognise, dead-reckon, map and score one recorded episode; write every artefact into ``out``."""
    from mapping import contacts as C
    from mapping import evaluate as E
    from mapping import odometry as O
    from mapping import reconstruct as RC
    from mapping import smoother as SM
    from mapping.report import write_report
    from simdata.sensors import ImuModel

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings = dict(timings or {})
    rec = load_episode(data, index)
    recognizer, meta = (None, {}) if recognizer is None else recognizer
    world = rec["world"]
    label = rec["attrs"]["world"]["name"]
    seed = int(rec["attrs"]["world"]["seed"])
    explore_cfg = rec["attrs"].get("episode", {}).get("explore", {})
    world_name = explore_cfg.get("world", label)
    rate, period = rec["rate"], rec["period"]
    T = len(rec["time"])
    imu_model = ImuModel(**rec["imu_model"]) if rec["imu_model"] else None
    traj_true = body_path(rec["nodes"], period, rate)
    from mapping.contact_detect import SettleDetector, detect_episode, load_default_detector, score as score_detection

    contact = {"valves": O.grip_from_valves(rec["valves"]).astype(float),
               "settle": SettleDetector()(rec["readings"], rec["valves"], rate),
               "learned": detect_episode(load_default_detector("all"), rec),
               "learned_touch": detect_episode(load_default_detector("touch"), rec, imu=False),
               "truth": rec["contact_truth"]["bilateral"]}  # (T, U) probability that a unit is anchored
    grips = {k: v > 0.5 for k, v in contact.items()}

    def grip_of(name, imu):
        # each sensor set runs the learned detector its pad models were trained and chosen with
        return "learned_touch" if name == "learned" and not imu else name

    grip = grips[grip_of(grip_source, sensors == "all")]
    valve_grip, truth_grip = grips["valves"], grips["truth"]
    ups: dict = {}  # the accelerometer's up per set of shapes, computed once
    learned: dict = {}  # the learned pad and motion models' predictions, per (target, sensors)

    def odometry_of(which, shapes, grip_name, imu, anchor=None):
        anchor = anchor or (odometry if odometry != "smoother" else "lsq")
        up = None
        if imu and anchor == "lsq":
            if which not in ups:
                ups[which] = O.imu_up(shapes, rec["imu_accel"])
            up = ups[which]
        return O.run_odometry(shapes, grips[grip_of(grip_name, imu)], rec["R"][0], rec["t"][0], anchor=anchor, up=up)

    models: dict = {}

    def predicted(target, imu, shapes="true"):
        from mapping import motion as MO

        key = (target, imu, shapes)
        if key not in learned:
            idx = SM.keyframes(T, rate, SM.SmootherConfig().keyframe_rate)
            gyro_accel = (rec["imu_gyro"], rec["imu_accel"]) if imu else (None, None)
            sensors_ = "all" if imu else "touch"
            if target == "pad":  # the pad factor's sigma depends on where the shapes come from
                learned[key] = MO.predict_pads(rec["readings"], rec["valves"], idx, *gyro_accel, sensors=sensors_,
                                               shapes=shapes, models=models)
            else:
                learned[key] = MO.load_motion(sensors=sensors_, target=target).predict(rec["readings"], rec["valves"],
                                                                                       idx, *gyro_accel)
        return learned[key]

    def smoother_of(shapes, grip_name, imu, gyro=False, motion=False, map_factors=False, node_sigma=None,
                    which="true", chain=True):
        cfg = SM.SmootherConfig(use_gyro=gyro, map_factors=map_factors, pad_reach=EFFECTIVE_PAD_REACH,
                                imu_chain=chain, shape_gain=shape_gain if which == "estimated" else 1.0)
        return SM.smooth(shapes, contact[grip_of(grip_name, imu)], rec["R"][0], rec["t"][0], rate, node_sigma=node_sigma,
                         gyro=rec["imu_gyro"] if imu else None, accel=rec["imu_accel"] if imu else None,
                         imu_model=imu_model, pads=predicted("pad", imu, "recognised" if which == "estimated" else "true"),
                         motion=predicted("motion", imu) if motion else None, config=cfg)

    def traj_of(odo):
        return body_path(odo.nodes, period, rate)

    # the pad's effective reach along the unit's radial direction (calibrated: EFFECTIVE_PAD_REACH)
    reach = np.minimum(C.node_reach(rec["bumper_config"]), EFFECTIVE_PAD_REACH)

    if progress:
        progress("recognise", 0.0)
    t0 = time.perf_counter()
    shapes_est = sigma_est = None
    if recognizer is not None:
        shapes_est, sigma_est = recognise(recognizer, rec["readings"], rec["valves"])
    timings["recognise_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    def surface(nodes):
        cloud = C.contacts_from_nodes(nodes, grip, reach=reach, per_episode=False)
        return cloud.subset(np.arange(0, len(cloud), 5))  # every 5th frame: 10 Hz of wall points

    def reconstruct(cloud, traj):
        centre, _ = RC.smooth_centerline(traj, spacing=0.02, sigma=0.04)
        mesh = RC.poisson_surface(cloud.points, cloud.normals, **POISSON)
        tube = RC.fit_tube(cloud.points, centre, cross_section="bins")
        return mesh, tube

    results = {}

    stage_s = {}

    def score(name, cloud, traj_est):
        if progress:
            progress(f"map and score: {name}", 0.0)
        t_start = time.perf_counter()
        mesh, tube = reconstruct(cloud, traj_est)
        run = E.evaluate_run(name, world, mesh, points=cloud.points, traj_est=traj_est, traj_true=traj_true,
                             s_range=E.passed_range(world, rec["contact_points"], traj_true))
        tube_run = E.evaluate_run(name + " (tube)", world, tube.mesh, points=cloud.points, traj_est=traj_est,
                                  traj_true=traj_true, tube=tube, s_range=run["s_range"])
        run["profile"] = tube_run["profile"]
        for k in ("radius_mae", "radius_rmse", "centerline_mean", "centerline_max"):
            if k in tube_run["metrics"]:
                run["metrics"][k] = tube_run["metrics"][k]
        stage_s[name] = time.perf_counter() - t_start
        return run, tube_run, mesh, tube

    keep = _voxel_subsample(rec["contact_points"], ORACLE_VOXEL)  # every frame's contacts: thin them
    true_cloud = C.oracle_contacts(rec["contact_points"][keep], rec["contact_normals"][keep], axis_points=traj_true,
                                   step=rec["contact_step"][keep], unit=rec["contact_unit"][keep])
    oracle_run, oracle_tube, oracle_mesh, _ = score("oracle contacts", true_cloud, traj_true)
    results["oracle"] = oracle_run["metrics"]
    nodes_cloud = surface(rec["nodes"])
    tn_run, _, _, _ = score("true nodes", nodes_cloud, traj_true)
    results["true_nodes"] = tn_run["metrics"]
    variants = ablation_variants(ablation)

    def odometry_variant(which, shapes, kind, g, imu):
        if kind == "chain":
            return odometry_of(which, shapes, g, imu)
        return smoother_of(shapes, g, imu, gyro=kind == "smoother_gyro", motion=kind == "smoother_motion",
                           map_factors=kind.startswith("smoother_map"),
                           node_sigma=sigma_est if which == "estimated" else None, which=which,
                           chain=kind != "smoother_map_tilt")

    if progress:
        progress("odometry variants", 0.0)
    true_variants = {**variants, **({"_truth_contact_imu": ("chain", "truth", True),
                                     "_smoother_truth_contact_imu": ("smoother", "truth", True)}
                                    if ablation == "full" else {})}
    for n, (suffix, v) in enumerate(true_variants.items()):
        results["odometry_true_shapes" + suffix] = E.M.score_trajectory(
            traj_of(odometry_variant("true", rec["shapes_true"], *v)), traj_true)
        if progress:
            progress("odometry variants", (n + 1) / (len(true_variants) + len(variants)))
    results["contact_detection"] = {name: score_detection(grips[name].astype(float), truth_grip, rate)
                                    for name in ("valves", "settle", "learned", "learned_touch")}
    if shapes_est is not None:
        err = np.linalg.norm(shapes_est - rec["shapes_true"], axis=-1)
        results["recognition"] = {"mean_mm": 1000 * float(err.mean()), "median_mm": 1000 * float(np.median(err)),
                                  "p95_mm": 1000 * float(np.percentile(err, 95))}
        headline = (HEADLINE_SMOOTHER if odometry == "smoother" else "chain", grip_source, sensors == "all")
        odo = None
        for n, (suffix, v) in enumerate(variants.items()):
            t_odo = time.perf_counter()
            o = odometry_variant("estimated", shapes_est, *v)
            if v == headline:
                odo, timings["odometry_s"] = o, time.perf_counter() - t_odo
            results["odometry_estimated_shapes" + (suffix or "_valves")] = E.M.score_trajectory(traj_of(o), traj_true)
            if progress:
                progress("odometry variants", (len(true_variants) + n + 1) / (len(true_variants) + len(variants)))
        if odo is None:  # a combination the ablation does not run (e.g. valves + IMU)
            t_odo = time.perf_counter()
            odo = odometry_variant("estimated", shapes_est, *headline)
            timings["odometry_s"] = time.perf_counter() - t_odo
        traj_est = traj_of(odo)
        est_run, est_tube, est_mesh, est_tubemodel = score("estimated", surface(odo.nodes), traj_est)
        results["estimated"] = est_run["metrics"]
    timings["map_and_score_s"] = time.perf_counter() - t0

    if mode == "oracle":
        head, head_tube, head_mesh, head_cloud = oracle_run, oracle_tube, oracle_mesh, true_cloud
    else:
        head, head_tube, head_mesh, head_cloud = est_run, est_tube, est_mesh, surface(odo.nodes)
    m = head["metrics"]
    path_length = float(np.sum(np.linalg.norm(np.diff(traj_true, axis=0), axis=1)))
    metrics = {
        "mode": mode, "world": world_name, "seed": seed, "odometry": odometry, "grip": grip_source,
        "sensors": sensors,
        "accuracy_mm": 1000 * m["accuracy"], "completeness_mm": 1000 * m["completeness"],
        "chamfer_l1_mm": 1000 * m["chamfer_l1"],
        "fscore": {"5": m["fscore_5mm"], "10": m["fscore_10mm"], "20": m["fscore_20mm"]},
        "p95_mm": 1000 * m.get("p95", float("nan")),
        "ate_mm": 1000 * m.get("ate", 0.0), "drift_pct": m.get("drift_pct", 0.0),
        "path_length_m": path_length, "progress_m": metrics_progress(world, traj_true),
        "simulated_s": float(rec["time"][-1]), "n_frames": int(T), "n_contact_points": int(len(head_cloud)),
        "radius_mae_mm": 1000 * head["metrics"].get("radius_mae", float("nan")),
        "tube": {"chamfer_l1_mm": 1000 * head_tube["metrics"]["chamfer_l1"],
                 "fscore": {"5": head_tube["metrics"]["fscore_5mm"], "10": head_tube["metrics"]["fscore_10mm"],
                            "20": head_tube["metrics"]["fscore_20mm"]}},
        "attribution": _si_to_mm(results),
        "model": meta.get("extra", {}).get("name") if meta else None,
        "timings_s": {**timings, "mapping_s_per_m": (stage_s["oracle contacts" if mode == "oracle" else "estimated"]
                                                     + timings.get("odometry_s", 0.0))
                      / max(metrics_progress(world, traj_true), 1e-6)},
    }
    if progress:
        progress("write meshes and report", 0.0)
    RC.export_mesh(head_mesh, out / "reconstruction_poisson.ply")
    RC.export_mesh(head_tube.get("recon") or head_mesh, out / "reconstruction_tube.ply")
    RC.export_mesh(head["truth"], out / "truth_crop.ply")
    RC.export_points(head_cloud.points, out / "contacts.ply", head_cloud.normals)
    prof = head.get("profile") or {}
    np.savez_compressed(out / "trajectory.npz", time=rec["time"], true=traj_true,
                        estimated=head["traj_est"] if head["traj_est"] is not None else traj_true,
                        **{f"profile_{k}": np.asarray(v) for k, v in prof.items()})
    _write_json(out / "metrics.json", metrics)
    head["metrics"] = {**head["metrics"], "mode": mode}
    head["anchoring"] = {"time": rec["time"], "valves": valve_grip, "detected": grip, "truth": truth_grip}
    head["attribution"] = metrics["attribution"]
    write_report(out, [head], title=f"Mapping by touch: {world_name} seed {seed} ({mode})")
    return metrics


HEADLINE_SMOOTHER = "smoother_map"
"""The smoother variant of the headline (``--odometry smoother``): learned pad model, the IMU
(with ``--sensors all``: the preintegrated chain of ``SmootherConfig.imu_chain`` since 2026-12-17,
the tilt factor before) and the follow-the-leader map factors.  Chosen on the four development
crawls (seed-100 cave and pipe, 150 s and 250 s; ``docs/mapping.md``), mean drift true /
recognised shapes: tilt 13.5 / 13.7 %, + gyro 19.3 / 13.2 %, + map factors 6.0 / 11.0 %, + both
8.4 / 10.0 % (median 8.8 / 11.6 %)."""
ORACLE_VOXEL = 0.002  # m
POISSON = {"depth": 8, "trim_quantile": 0.02, "max_distance": 0.03}
"""Poisson reconstruction of every map (:func:`mapping.reconstruct.poisson_surface`).

Set on the development crawls only (seed-100 cave / pipe, 150 s; ``bench/calibrate_surface.py``),
never on a scored world.  Trimming the lowest 10 % of the Poisson density (the reference
setting of ``../shared/notes/metrics.md``) cut away real wall: a gripping robot samples the wall in
sparse bands, whose density is low.  F@10 oracle / true nodes / estimated, cave then pipe:
trim 10 %: 0.881 / 0.909 / 0.270 and 0.835 / 0.884 / 0.246; trim 2 %: 0.951 / 0.974 / 0.321 and
0.939 / 0.917 / 0.271; no trim: 0.956 / 0.973 / 0.329 and 0.940 / 0.913 / 0.280 (2 % kept: the
same within noise, and it still drops the odd low-density bulge).  ``max_distance`` 30 mm bounds
what Poisson may invent away from every wall point."""
EFFECTIVE_PAD_REACH = 0.0248
"""Pad reach at which node-based wall points sit on MuJoCo's contacts (median signed distance 0), m.

Calibrated on TRAINING worlds only, never on a scored one: ``bench/calibrate_pad_reach.py`` on the
train split of ``simdata generate --episodes 16 --worlds cave,pipe --seed 202 --duration 10`` with
``six_bumpers: 1.0`` (11 episodes, 94 k touching waist nodes): 24.85 mm; 24.83 mm on the seed-101
dataset's three six-pad tube episodes.  (It was 19.5 mm, set on the demo cave with the old
simulator, whose struts spun and swung the pads round.)"""


def metrics_progress(world, traj) -> float:
    """Distance travelled along the centre-line between the first and last sample, m."""
    s = world.nearest_centerline(np.asarray(traj)[[0, -1]]).s
    return float(s[1] - s[0])


def _voxel_subsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel (the first), ``(k,) int``."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    key = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def body_path(nodes: np.ndarray, period: float, rate: float) -> np.ndarray:
    """The body's path as drift and ATE score it: the node centroid averaged over one gait cycle.

    Parameters
    ----------
    nodes : (T, U, 12, 3) float
        World nodes (true or estimated), m.
    period, rate : float
        Gait ΔT (s; a cycle is five of them) and frame rate (Hz).

    Returns
    -------
    (T, 3) float
    """
    nodes = np.asarray(nodes, dtype=float)
    return _cycle_mean(nodes.reshape(len(nodes), -1, 3).mean(axis=1), max(1, int(round(5 * period * rate))))


def _cycle_mean(traj: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over one gait cycle, ``(T, 3)``: removes the body's in-cycle surge.

    Inside a cycle the centroid moves back and forth by a few mm; summing that would inflate the
    path length (and shrink the drift percentage) several times over.
    """
    if n <= 1 or len(traj) < 2:
        return traj
    pad = np.concatenate([np.repeat(traj[:1], n // 2, 0), traj, np.repeat(traj[-1:], n - 1 - n // 2, 0)])
    c = np.cumsum(np.concatenate([np.zeros((1, 3)), pad]), axis=0)
    return (c[n:] - c[:-n]) / n


def _si_to_mm(d):
    """Attribution metrics: lengths in m -> mm keys; fractions as they are."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _si_to_mm(v)
        elif (k.endswith(("_mm", "_s")) or "pct" in k or "fscore" in k or k in ("precision", "recall", "f1", "missed_onsets")
              or "precision" in k or "recall" in k):
            out[k] = v
        elif isinstance(v, float):
            out[k + "_mm"] = 1000 * v
        else:
            out[k] = v
    return out


def _write_json(path: Path, doc: dict) -> None:
    from simdata.io import write_json_atomic

    write_json_atomic(path, doc, default=float, allow_nan=True)


def load_run(directory) -> dict:
    """Rebuild a report run from an ``explore`` output folder (for ``mapping report``)."""
    import trimesh

    d = Path(directory)
    if not (d / "metrics.json").is_file():
        raise ExploreError(f"{d}: no metrics.json (not a mapping explore output)")
    from simdata.io import read_json

    metrics = read_json(d / "metrics.json", "metrics file")
    try:
        z = np.load(d / "trajectory.npz")
    except (OSError, ValueError) as exc:
        raise ExploreError(f"{d / 'trajectory.npz'}: unreadable ({type(exc).__name__}: {exc})") from None
    prof = {k[len("profile_"):]: z[k] for k in z.files if k.startswith("profile_")}
    si = {"accuracy": metrics["accuracy_mm"] / 1000, "completeness": metrics["completeness_mm"] / 1000,
          "chamfer_l1": metrics["chamfer_l1_mm"] / 1000, "fscore_5mm": metrics["fscore"]["5"],
          "fscore_10mm": metrics["fscore"]["10"], "fscore_20mm": metrics["fscore"]["20"],
          "ate": metrics["ate_mm"] / 1000, "drift_pct": metrics["drift_pct"], "mode": metrics["mode"]}
    pts = trimesh.load(d / "contacts.ply")
    return {"name": f"{d.name}: {metrics['world']} seed {metrics['seed']} ({metrics['mode']})", "metrics": si,
            "recon": trimesh.load(d / "reconstruction_poisson.ply", force="mesh"),
            "truth": trimesh.load(d / "truth_crop.ply", force="mesh"),
            "points": np.asarray(pts.vertices), "traj_est": z["estimated"], "traj_true": z["true"],
            "profile": prof or None,
            "attribution": metrics.get("attribution") if isinstance(metrics.get("attribution"), dict) else None}


__all__ = ["ExploreConfig", "ODOMETRY_VARIANTS", "ablation_variants", "load_run", "ExploreError", "explore", "run", "run_episode", "record_crawl", "save_episode",
           "load_episode", "load_recognizer", "EXPLORE_WORLDS", "MODES", "EPISODE_DIR"]
