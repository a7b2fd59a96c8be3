"""Dataset generation: the robot crawling through random worlds, recorded in the dataset format.

Every episode is a pure function of ``(config, index)``: its random numbers come from
``numpy.random.default_rng([config.seed, index, attempt])``, so the arrays do not depend on the
worker count or the backend.  An episode draws a world type and seed, gait parameters (ΔT, Δt,
supply pressure) and domain-randomised physics (friction, rubber and muscle strength, pressure
time constant) from the ranges of :class:`GenerateConfig` (documented in ``docs/dataset.md``),
runs the simulation for ``duration`` s, samples it at ``rate`` Hz and applies the sensor model.

A diverging episode (NaN, MuJoCo warning) is logged with its seed and reason and replaced by the
next attempt of the same index; it is never written.  Episodes are written atomically and the
index (``info.json``) is updated after each one, so a killed run loses only the episodes in
flight and a re-run with the same config resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from . import __version__, dataset, worlds
from .gait import TravellingWave
from .materials import Materials, load_materials
from .params import GEOMETRY, MPA
from .robot import VERTICAL_BUMPERS, RobotConfig
from .record import record
from .sensors import imu_model, sensor_model
from .sim import SimulationDiverged

log = logging.getLogger(__name__)

GENERATOR_NAME = "simdata.generate"
DATA_WORLDS = worlds.DATA_WORLDS


START_MARGIN = 0.9
"""Room kept ahead of a random start, m: the robot (~0.45 m) plus the most a 20 s episode travels."""
START_CANDIDATES = 24
"""Random starts drawn per episode; the simulator keeps the first where the robot fits (logged)."""


from .config import ConfigError, from_file as _from_file  # noqa: E402  (the one config error type)


def _range(name: str, value, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a [low, high] pair, got {value!r}") from None
    if not (lo <= a <= b <= hi):
        raise ConfigError(f"{name} = [{a}, {b}] must satisfy {lo} <= low <= high <= {hi}")
    return (a, b)


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What ``simdata generate`` makes; validated on construction.

    Attributes
    ----------
    episodes : int
    worlds : tuple of str
        World types to draw from (``cave``, ``pipe``, ``channel``, ``walls``, ``vertical``).
    seed : int
    duration : float
        Recorded seconds per training episode (after the settling phase).
    eval_duration : float
        Recorded seconds per val and test episode (at least ``duration``; 0: ``duration``): long
        enough for sensor drift and hysteresis to build up as on a real exploration (default 60 s).
        The split is known before the episode runs (it is a function of the world seed).
    rate : float
        Sensor rate, Hz.
    sensor : str
        Sensor level: ``clean``, ``default`` or ``harsh`` (``simdata.sensors``).
    world_length : float
        Centre-line length of tube/cave worlds, m.
    random_start : bool
        Start the robot's rear end at a uniform arc length in
        ``[worlds.DEFAULT_START_S, length - START_MARGIN]`` (every world but the vertical pipe,
        which starts on its floor) instead of at the entrance, redrawn (up to
        :data:`START_CANDIDATES` times, logged) where the robot does not fit: a 20 s episode covers only 0.1-0.4 m, so without it every episode would
        stay in the 0.75 m straight lead-in and the bends, narrowings and rough sections of the
        world would never be seen in training.
    period, delay, supply_mpa : (2,) float
        Gait ranges: ΔT (s), Δt (s, capped below ΔT), supply pressure (MPa).
    bumper_friction, strut_friction : (2,) float
        Friction coefficient ranges.
    rubber_scale, gmax_scale : (2,) float
        Multipliers on the rubber-thread force and the muscle blocked force.
    pressure_tau : (2,) float
        Pneumatic time-constant range, s.
    six_bumpers : float
        Probability of six bumpers per unit (as for climbing) instead of two.
    max_attempts : int
        Replacements tried for an episode that diverges before giving up.
    """

    episodes: int = 8
    worlds: tuple = ("cave", "pipe", "channel")
    seed: int = 0
    duration: float = 20.0
    eval_duration: float = 60.0
    rate: float = 50.0
    sensor: str = "default"
    world_length: float = 2.5
    random_start: bool = True
    period: tuple = (0.4, 1.5)
    delay: tuple = (0.0, 0.4)
    supply_mpa: tuple = (0.3, 0.45)
    bumper_friction: tuple = (0.8, 1.6)
    strut_friction: tuple = (0.2, 0.4)
    rubber_scale: tuple = (0.9, 1.1)
    gmax_scale: tuple = (0.85, 1.15)
    pressure_tau: tuple = (0.25, 0.55)
    six_bumpers: float = 0.3
    max_attempts: int = 5

    def __post_init__(self):
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise ConfigError(f"episodes must be a positive integer, got {self.episodes!r}")
        ws = (self.worlds.split(",") if isinstance(self.worlds, str) else tuple(self.worlds))
        ws = tuple(w.strip() for w in ws if w.strip())
        bad = [w for w in ws if w not in DATA_WORLDS]
        if not ws or bad:
            raise ConfigError(f"unknown world type(s) {bad or ws}; choose from {', '.join(DATA_WORLDS)}")
        object.__setattr__(self, "worlds", ws)
        if not isinstance(self.random_start, bool):
            raise ConfigError(f"random_start must be true or false, got {self.random_start!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (0.5 <= float(self.duration) <= 3600):
            raise ConfigError(f"duration must be 0.5-3600 s, got {self.duration!r}")
        if not (float(self.eval_duration) == 0.0 or 0.5 <= float(self.eval_duration) <= 3600):
            raise ConfigError(f"eval_duration must be 0 or 0.5-3600 s, got {self.eval_duration!r}")
        if not (1 <= float(self.rate) <= 500):
            raise ConfigError(f"rate must be 1-500 Hz, got {self.rate!r}")
        try:
            sensor_model(self.sensor)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if not (1.5 <= float(self.world_length) <= 10.0):  # >= twice the 0.75 m straight lead-in
            raise ConfigError(f"world_length must be 1.5-10 m, got {self.world_length!r}")
        limits = {"period": (0.2, 5.0), "delay": (0.0, 2.0), "supply_mpa": (0.1, 0.5), "bumper_friction": (0.05, 3.0),
                  "strut_friction": (0.05, 2.0), "rubber_scale": (0.5, 2.0), "gmax_scale": (0.5, 2.0),
                  "pressure_tau": (0.02, 2.0)}
        for name, (lo, hi) in limits.items():
            object.__setattr__(self, name, _range(name, getattr(self, name), lo, hi))
        if not 0.0 <= float(self.six_bumpers) <= 1.0:
            raise ConfigError(f"six_bumpers must be a probability, got {self.six_bumpers!r}")
        if not (isinstance(self.max_attempts, int) and 1 <= self.max_attempts <= 100):
            raise ConfigError(f"max_attempts must be 1-100, got {self.max_attempts!r}")
        periods = 1.0 / (self.rate * RobotConfig().control_dt)
        if abs(periods - round(periods)) > 1e-6 or round(periods) < 1:
            raise ConfigError(f"rate {self.rate} Hz must be a whole number of {1000 * RobotConfig().control_dt:.3g} ms "
                              f"control periods per frame (e.g. 50 or 10 Hz)")

    def duration_of(self, split: str) -> float:
        """Recorded seconds of an episode of ``split`` (``train``, ``val`` or ``test``)."""
        if split == "train":
            return float(self.duration)
        return max(float(self.duration), float(self.eval_duration))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_file(cls, path, **overrides) -> "GenerateConfig":
        """Load YAML, JSON or TOML; keys are the attribute names; ``overrides`` (not None) win."""
        return _from_file(cls, path, **overrides)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """Everything random about one episode, drawn from its own generator."""

    index: int
    attempt: int
    world: str
    world_seed: int
    world_params: dict
    period: float
    delay: float
    supply_pressure: float
    robot: dict
    rubber_scale: float
    gmax_scale: float
    sensor_seed: int
    start_u: tuple = ()

    @property
    def split(self) -> str:
        return dataset.split_of(self.world_seed)


def draw_episode(config: GenerateConfig, index: int, attempt: int = 0) -> EpisodeSpec:
    """The episode's random choices: a function of ``(config.seed, index, attempt)`` only."""
    rng = np.random.default_rng([config.seed, index, attempt])
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    world = str(config.worlds[int(rng.integers(len(config.worlds)))])
    world_seed = int(rng.integers(2**31 - 1))
    # the geometry is a function of (world, seed): the seed that decides the split decides the shape
    params = worlds.sample_params(world, worlds.world_rng(world_seed), length=config.world_length)
    period = u(config.period)
    delay = min(u(config.delay), 0.8 * period)
    six = bool(rng.random() < config.six_bumpers) or world == "vertical"
    robot = {"bumper_friction": u(config.bumper_friction), "strut_friction": u(config.strut_friction),
             "pressure_tau": u(config.pressure_tau), "supply_pressure": u(config.supply_mpa) * MPA}
    if six:
        robot["bumper_nodes"] = list(VERTICAL_BUMPERS)
    return EpisodeSpec(index=index, attempt=attempt, world=world, world_seed=world_seed, world_params=params,
                       period=period, delay=delay, supply_pressure=robot["supply_pressure"], robot=robot,
                       rubber_scale=u(config.rubber_scale), gmax_scale=u(config.gmax_scale),
                       sensor_seed=int(rng.integers(2**31 - 1)),
                       start_u=tuple(float(x) for x in rng.random(START_CANDIDATES)) if (
                           config.random_start and world != "vertical") else ())


def _materials(spec: EpisodeSpec) -> Materials:
    base = load_materials(None, GEOMETRY.natural_length)
    rubber = dataclasses.replace(base.rubber, coef=base.rubber.coef * spec.rubber_scale,
                                 max_load=base.rubber.max_load * spec.rubber_scale)
    muscle = dataclasses.replace(base.muscle, gmax=base.muscle.gmax * spec.gmax_scale)
    return Materials(rubber=rubber, muscle=muscle)


def start_candidates(world, spec: EpisodeSpec) -> list[float] | None:
    """The episode's candidate starts in ``world`` (``None``: the world's default start).

    Uniform draws ``spec.start_u`` mapped to ``[worlds.DEFAULT_START_S, length - START_MARGIN]``,
    tried in order by :class:`simdata.sim.Simulation`, which keeps the first where the robot fits.
    """
    if not spec.start_u:
        return None
    hi = max(worlds.DEFAULT_START_S, world.length - START_MARGIN)
    return [round(worlds.DEFAULT_START_S + u * (hi - worlds.DEFAULT_START_S), 3) for u in spec.start_u]


def simulate_episode(config: GenerateConfig, spec: EpisodeSpec) -> tuple[dict, dict]:
    """Run one episode and return ``(arrays, attrs)`` in the dataset layout (raises on divergence)."""
    world = worlds.make_world(spec.world, seed=spec.world_seed, **spec.world_params)
    robot_kw = dict(spec.robot)
    if "bumper_nodes" in robot_kw:
        robot_kw["bumper_nodes"] = tuple(robot_kw["bumper_nodes"])
    rconf = RobotConfig(**robot_kw)
    gait = TravellingWave(rconf.n_units, spec.period, spec.delay, reverse=True)
    ep = record(world, gait, rconf, duration=config.duration_of(spec.split), rate=config.rate, sensor=config.sensor,
                rng=np.random.default_rng(spec.sensor_seed), materials=_materials(spec),
                start_s=start_candidates(world, spec),
                label=f"world {world.name!r} seed {world.seed} (episode {spec.index}, attempt {spec.attempt})")
    attrs = {
        "world": world.to_dict(),
        "gait": gait.to_dict(),
        "robot": {**dataclasses.asdict(rconf), "rubber_scale": spec.rubber_scale, "gmax_scale": spec.gmax_scale},
        "episode": {"index": spec.index, "seed": config.seed, "attempt": spec.attempt,
                    "sensor_seed": spec.sensor_seed, "start_s": ep.info["start_s"], "progress_m": ep.info["progress_m"]},
    }
    return ep.arrays, attrs


def _run_index(config_dict: dict, root: str, index: int) -> tuple[dict, list[dict]]:
    """Worker entry: simulate (with replacements) and write one episode; returns its index entry."""
    config = GenerateConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in config_dict.items()})
    replaced = []
    for attempt in range(config.max_attempts):
        spec = draw_episode(config, index, attempt)
        try:
            arrays, attrs = simulate_episode(config, spec)
        except SimulationDiverged as exc:
            log.warning("episode %d attempt %d diverged (world %s seed %d): %s; replacing it",
                        index, attempt, spec.world, spec.world_seed, exc)
            replaced.append({"index": index, "attempt": attempt, "world": spec.world,
                             "world_seed": spec.world_seed, "reason": str(exc)})
            continue
        entry = dataset.write_episode(root, index, arrays, attrs, spec.split)
        entry["attempt"] = attempt
        return entry, replaced
    raise SimulationDiverged(f"episode {index}: all {config.max_attempts} attempts diverged; last: {replaced[-1]['reason']}")


def _generator_doc(config: GenerateConfig) -> dict:
    return {"name": GENERATOR_NAME, "version": __version__, "config": config.to_dict()}


def open_or_resume(root: Path, config: GenerateConfig) -> dict:
    """Create the dataset, or reopen it for resuming if it was made with the same config."""
    sensor = {**sensor_model(config.sensor).to_dict(), "level": config.sensor,
              "imu": imu_model(config.sensor).to_dict()}
    info = dataset.init_dataset(root, _generator_doc(config), config.rate, RobotConfig().n_units, sensor,
                                exist_ok=True)
    old = info.get("generator", {}).get("config")
    if old is not None and old != config.to_dict():
        diff = sorted(k for k in set(old) | set(config.to_dict()) if old.get(k) != config.to_dict().get(k))
        raise ConfigError(f"{root}: dataset was generated with a different config ({', '.join(diff)} differ); "
                          f"use a new --out or the same options to resume")
    return info


def generate_dataset(root, config: GenerateConfig, workers: int = 1, backend: str = "local",
                     progress: Callable[[dict], None] | None = None) -> dict:
    """Generate (or resume) a dataset in ``root``; returns the final ``info.json`` content.

    Parameters
    ----------
    workers : int
        Parallel processes (local) or Ray tasks in flight.
    backend : str
        ``local`` (a process pool) or ``ray`` (``ray.init()`` locally, or the cluster named by
        ``RAY_ADDRESS``).
    progress : callable, optional
        Called with each finished episode's index entry (also for ones already on disk).
    """
    if backend not in ("local", "ray"):
        raise ConfigError(f"backend must be 'local' or 'ray', got {backend!r}")
    if not (isinstance(workers, int) and 1 <= workers <= 256):
        raise ConfigError(f"workers must be 1-256, got {workers!r}")
    root = Path(root)
    info = open_or_resume(root, config)
    done = {e["index"] for e in info["episodes"] if (root / e["file"]).is_file()}
    for e in info["episodes"]:
        if e["index"] in done and progress:
            progress(e)
    todo = [i for i in range(config.episodes) if i not in done]
    info["episodes"] = [e for e in info["episodes"] if e["index"] in done]
    info.setdefault("replaced", [])
    cfg = config.to_dict()

    def finish(entry, replaced):
        dataset.add_episode(info, entry)
        info["episodes"].sort(key=lambda e: e["index"])
        info["replaced"].extend(replaced)
        dataset.write_info(root, info)
        if progress:
            progress(entry)

    t0 = time.perf_counter()
    if backend == "ray":
        for entry, replaced in _ray_map(cfg, str(root), todo, workers):
            finish(entry, replaced)
    elif workers == 1 or len(todo) <= 1:
        for i in todo:
            finish(*_run_index(cfg, str(root), i))
    else:
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        errors = []
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = [pool.submit(_run_index, cfg, str(root), i) for i in todo]
            try:
                for f in as_completed(futures):
                    try:
                        result = f.result()
                    except Exception as exc:  # keep indexing the other workers' episodes, then raise
                        errors.append(exc)
                        continue
                    finish(*result)
            except BaseException:  # Ctrl-C: do not start the episodes still queued
                pool.shutdown(wait=True, cancel_futures=True)
                raise
        if errors:
            for exc in errors[1:]:  # the first is raised; the others would be lost
                log.error("another worker failed too: %s", exc)
            raise errors[0]
    log.info("generated %d episodes in %.1f s", len(todo), time.perf_counter() - t0)
    return dataset.load_info(root)


def _ray_map(cfg: dict, root: str, todo: Iterable[int], workers: int):
    from .parallel import ray_imap

    try:
        yield from (result for _, result in ray_imap(_run_index, [(cfg, root, i) for i in todo], workers))
    except ImportError as exc:
        raise ConfigError(str(exc)) from None


__all__ = ["GenerateConfig", "ConfigError", "EpisodeSpec", "draw_episode", "simulate_episode", "generate_dataset",
           "open_or_resume", "DATA_WORLDS"]
