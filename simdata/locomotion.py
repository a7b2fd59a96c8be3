"""The paper's locomotion experiments (Sec. IV-B, Figs. 16-19) on the MuJoCo robot.

Scenarios (``simdata locomotion --out DIR [--quick]``):

``spacing``
    Two walls 150-240 mm apart (10 mm steps), ten cycles of the gait at ΔT = 2.0 s (Fig. 17).
``bend``
    The 550 mm bend at 210 mm spacing, ΔT = 0.6 s, Δt = 0.2 s (Fig. 18b): passed when the robot's
    centroid leaves the bend.
``vertical``
    The vertical 210 mm pipe with six bumpers per unit, ΔT = 1.0 s, Δt = 0.2 s, plus a short ΔT
    (0.4 s) that the paper reports slipping (Fig. 18c).
``frequency``
    Speed over ΔT in {0.2, ..., 2.0} s for Δt in {0, 0.2, 0.4} s at 210 mm (Fig. 19).

Measures, per run (all from the robot's centroid projected on the world's centre-line):

* ``distance_mm``: net progress over the run; ``speed_mm_s``: progress after the first gait
  cycle (a start-up transient) divided by the remaining time;
* ``stalled``: ``|speed| < STALL_SPEED``; ``slipped``: it slid back more than ``SLIP_DISTANCE``
  from its furthest point at some time; ``fell``: it slid back more than ``FALL_DISTANCE``;
* ``grip_fraction``: the share of (sample, commanded-gripping unit) pairs in which that unit
  actually pressed opposite walls (the recorder's ``contact_truth/bilateral``: two contacts above
  0.05 N with opposed normals); ``lost_contact`` below 0.2.

Every run is one episode of the suite's recorder (``simdata.record.record``) at 10 Hz.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import worlds
from .gait import TravellingWave
from .robot import VERTICAL_BUMPERS, RobotConfig
from .record import record
from .sim import SimulationDiverged

log = logging.getLogger(__name__)

STALL_SPEED = 0.5e-3  # m/s
SLIP_DISTANCE = 0.010  # m
FALL_DISTANCE = 0.050  # m
LOST_CONTACT = 0.2
SAMPLE_DT = 0.1  # s between trajectory samples
LEAD_IN = 0.65  # m of straight passage before a bend: the 0.56 m robot starts straight
SPACINGS_MM = tuple(range(150, 241, 10))
PERIODS = (0.2, 0.4, 0.6, 0.8, 1.0, 1.5, 2.0)
DELAYS = (0.0, 0.2, 0.4)
SCENARIOS = ("spacing", "bend", "vertical", "frequency")


@dataclasses.dataclass(frozen=True)
class Run:
    """One locomotion run.

    Attributes
    ----------
    scenario : str
    name : str
        Unique, file-name safe.
    world : str
    world_params : dict
    period, delay : float
        ΔT and Δt, s.
    duration : float
        Simulated time after settling, s.
    robot : dict
        ``RobotConfig`` overrides.
    start_s : float or None
    goal_s : float or None
        Stop early once the centroid passes this arc length (m).
    video : bool
    """

    scenario: str
    name: str
    world: str
    world_params: dict
    period: float
    delay: float
    duration: float
    robot: dict = dataclasses.field(default_factory=dict)
    start_s: float | None = None
    goal_s: float | None = None
    video: bool = False


def plan(quick: bool = False, scenarios=SCENARIOS) -> list[Run]:
    """The runs of each scenario; ``quick`` keeps a few short ones of each (< 3 min in all)."""
    runs: list[Run] = []
    unknown = set(scenarios) - set(SCENARIOS)
    if unknown:
        raise ValueError(f"unknown scenario(s) {sorted(unknown)}; choose from {', '.join(SCENARIOS)}")
    if "spacing" in scenarios:
        spacings = (150, 210, 240) if quick else SPACINGS_MM
        cycles = 2 if quick else 10
        for mm in spacings:
            runs.append(Run("spacing", f"spacing_{mm}mm", "walls", {"spacing": mm / 1000, "length": 1.5},
                            2.0, 0.2, cycles * 5 * 2.0, video=(mm == 210)))
    if "bend" in scenarios:
        bend = {"spacing": 0.21, "bend_radius": 0.55, "angle_deg": 90.0, "lead_in": LEAD_IN, "lead_out": 0.4}
        goal = LEAD_IN + 0.55 * math.pi / 2
        runs.append(Run("bend", "bend_550mm", "channel", bend, 0.6, 0.2, 25.0 if quick else 150.0,
                        goal_s=goal, video=True))
    if "vertical" in scenarios:
        six = {"bumper_nodes": list(VERTICAL_BUMPERS)}
        pipe = {"diameter": 0.21, "length": 1.2}
        runs.append(Run("vertical", "vertical_dT1.0", "vertical", pipe, 1.0, 0.2, 10.0 if quick else 30.0, six,
                        start_s=0.0, video=True))
        runs.append(Run("vertical", "vertical_dT0.4", "vertical", pipe, 0.4, 0.2, 6.0 if quick else 20.0, six,
                        start_s=0.0))
    if "frequency" in scenarios:
        periods = (0.2, 0.6, 2.0) if quick else PERIODS
        delays = (0.0, 0.2) if quick else DELAYS
        for dt in delays:
            for dT in periods:
                cycles = 2 if quick else 4
                runs.append(Run("frequency", f"frequency_dT{dT}_dt{dt}", "walls", {"spacing": 0.21, "length": 1.5},
                                dT, dt, max(cycles * 5 * dT, 6.0), video=(dT == 0.6 and dt == 0.2)))
    return runs


def run_one(run: Run, video_path: Path | None = None, seed: int = 0) -> dict:
    """Simulate one run and measure it (see the module docstring); never raises on divergence."""
    world = worlds.make_world(run.world, seed=seed, **run.world_params)
    robot_kw = dict(run.robot)
    if "bumper_nodes" in robot_kw:
        robot_kw["bumper_nodes"] = tuple(robot_kw["bumper_nodes"])
    config = RobotConfig(**robot_kw)
    gait = TravellingWave(config.n_units, run.period, run.delay, reverse=True)  # wave to the rear: robot forward
    record_ = {"scenario": run.scenario, "name": run.name, "world": run.world, "world_seed": seed,
               "parameters": {"world": run.world_params, "period_s": run.period, "delay_s": run.delay,
                              "robot": run.robot, "duration_s": run.duration}}
    t_wall = time.perf_counter()
    writer = [None]
    frame_every = max(1, int(round(0.5 / SAMPLE_DT)))  # a video frame per 0.5 s simulated

    def on_frame(sim, i):
        if video_path is not None and writer[0] is None:
            from .render import VideoWriter, camera_for

            writer[0] = VideoWriter(sim.model, video_path, **camera_for(sim._start.heading))
        if writer[0] is not None and i and i % frame_every == 0:
            writer[0].frame(sim.data, sim.centroid())

    stop = None if run.goal_s is None else (lambda sim: sim.progress() >= run.goal_s)
    try:
        ep = record(world, gait, config, duration=run.duration + 0.9 * SAMPLE_DT, rate=1.0 / SAMPLE_DT,
                    sensor="clean", start_s=run.start_s, stop=stop, on_frame=on_frame)
    except SimulationDiverged as exc:
        log.error("%s: %s", run.name, exc)
        record_.update({"error": str(exc), "speed_mm_s": None, "distance_mm": None, "stalled": None,
                        "slipped": None, "fell": None})
        return record_
    finally:
        if writer[0] is not None:
            writer[0].close()
    sim, a = ep.sim, ep.arrays
    t = a["time"]
    centroid = a["nodes/world"].astype(np.float64).reshape(len(t), -1, 3).mean(axis=1)
    p = world.nearest_centerline(centroid).s - sim.start_progress
    commanded = a["valves"][:, :, 0] > 0.5
    grip = a["contact_truth/bilateral"].astype(bool)[commanded]
    t, p = np.array(t), np.array(p)
    warm = min(gait.cycle, 0.5 * t[-1])
    i0 = int(np.searchsorted(t, warm))
    speed = (p[-1] - p[i0]) / max(t[-1] - t[i0], 1e-9)
    backslide = float(np.max(np.maximum.accumulate(p) - p))
    grip_fraction = float(np.mean(grip)) if grip.size else 0.0
    record_.update({
        "speed_mm_s": 1000 * speed,
        "speed_overall_mm_s": 1000 * p[-1] / max(t[-1], 1e-9),
        "distance_mm": 1000 * float(p[-1]),
        "simulated_s": float(t[-1]),
        "wall_s": time.perf_counter() - t_wall,
        "stalled": bool(abs(speed) < STALL_SPEED),
        "slipped": bool(backslide > SLIP_DISTANCE),
        "fell": bool(backslide > FALL_DISTANCE),
        "max_backslide_mm": 1000 * backslide,
        "grip_fraction": grip_fraction,
        "lost_contact": bool(grip_fraction < LOST_CONTACT),
        "trajectory": {"t_s": np.round(t, 3).tolist(), "progress_mm": np.round(1000 * p, 2).tolist()},
    })
    if run.goal_s is not None:
        record_["goal_s_m"] = run.goal_s
        record_["passed"] = bool(sim.progress() >= run.goal_s)
    return record_


def findings(records: list[dict]) -> dict:
    """The paper's claims, checked on the records (True/False, or None where not run)."""
    by = {}
    for r in records:
        by.setdefault(r["scenario"], []).append(r)
    out = {}
    ok = lambda r: r.get("error") is None  # noqa: E731
    sp = [r for r in by.get("spacing", []) if ok(r)]
    if sp:
        narrow = [r for r in sp if r["parameters"]["world"]["spacing"] <= 0.2105]
        wide = [r for r in sp if r["parameters"]["world"]["spacing"] >= 0.2395]
        out["forward_at_150_210mm"] = all(r["speed_mm_s"] > 1000 * STALL_SPEED for r in narrow) if narrow else None
        out["contact_lost_at_240mm"] = all(r["lost_contact"] for r in wide) if wide else None
    bend = [r for r in by.get("bend", []) if ok(r)]
    out["bend_passed"] = all(r.get("passed", False) for r in bend) if bend else None
    vert = [r for r in by.get("vertical", []) if ok(r)]
    if vert:
        v1 = [r for r in vert if r["parameters"]["period_s"] == 1.0]
        short = [r for r in vert if r["parameters"]["period_s"] < 1.0]
        out["climbs_at_dT_1.0"] = all(r["speed_mm_s"] > 1000 * STALL_SPEED and not r["fell"] for r in v1) if v1 else None
        out["short_dT_slips"] = all(r["slipped"] for r in short) if short else None
    fr = [r for r in by.get("frequency", []) if ok(r)]
    if fr:
        interior, beats = {}, []
        for dt in sorted({r["parameters"]["delay_s"] for r in fr}):
            rows = sorted((r["parameters"]["period_s"], r["speed_mm_s"]) for r in fr if r["parameters"]["delay_s"] == dt)
            speeds = [s for _, s in rows]
            k = int(np.argmax(speeds))
            interior[str(dt)] = {"best_period_s": rows[k][0], "interior": bool(0 < k < len(rows) - 1)}
        out["interior_maximum_over_dT"] = interior
        base = {r["parameters"]["period_s"]: r["speed_mm_s"] for r in fr if r["parameters"]["delay_s"] == 0.0}
        for r in fr:
            if r["parameters"]["delay_s"] > 0 and r["parameters"]["period_s"] in base:
                beats.append(r["speed_mm_s"] > base[r["parameters"]["period_s"]])
        out["delay_beats_zero_share"] = float(np.mean(beats)) if beats else None
    return out


def run_locomotion(out: Path, quick: bool = False, scenarios=SCENARIOS, video: bool = True,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Run the plan, write ``locomotion.json``, plots and MP4s into ``out``; returns the document."""
    from .io import write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(quick, scenarios)
    records = []
    for run in runs:
        video_path = out / f"{run.scenario}.mp4" if (video and run.video) else None
        records.append(run_one(run, video_path))
        if progress:
            progress(run.name)
    doc = {"quick": quick, "findings": findings(records), "runs": records,
           "definitions": {"stall_speed_mm_s": 1000 * STALL_SPEED, "slip_distance_mm": 1000 * SLIP_DISTANCE,
                           "fall_distance_mm": 1000 * FALL_DISTANCE, "lost_contact_grip_fraction": LOST_CONTACT}}
    write_json_atomic(out / "locomotion.json", doc)
    from .plots import locomotion_figures

    locomotion_figures(doc, out)
    return doc


__all__ = ["Run", "plan", "run_one", "run_locomotion", "findings", "SCENARIOS"]
