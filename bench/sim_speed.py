"""Simulation speed: the five-unit robot crawling in a random cave, on one core.

Prints the real-time factor (simulated s per wall s), microseconds per step and where the wall
time goes: inside ``mj_step`` (MuJoCo's own ``mjData.timer``, split by pipeline stage), Python
control (valve schedule, pressure lag, muscle gains, divergence check: ``Simulation.advance``
minus ``mj_step``), recording (what the dataset recorder reads per 50 Hz frame: sensors and nodes,
then contact extraction, ``contact_truth`` and ``contacts``, on its own) and, with
``--render``, video frames.  "Overhead over mj_step" is the whole loop (step plus the recorder's
reads) over MuJoCo's own step time on the same states, "step overhead" the project's step alone
(``Simulation.advance``).

``--baseline-ref REF`` also measures a git ref of this repository side by side: it checks REF
out into a temporary ``git worktree``, runs this same script there and here in subprocesses
(``PYTHONPATH`` pointed at each tree), alternating A B B A ..., and prints both real-time
factors (median over the runs) and their ratio, also per CPU second of each process (simulated s
per ``time.process_time()`` s: the time the scheduler gave other processes drops out, their cache
pollution does not).  Timings on a shared machine are noisy: only the interleaved ratios are
meaningful.

    .venv/bin/python bench/sim_speed.py [--seconds 20] [--world cave] [--seed 0] [--noslip 5]
    .venv/bin/python bench/sim_speed.py --baseline-ref 372baad --runs 4 --noslip 0
    .venv/bin/python bench/sim_speed.py --explore --render 1    # what ``mapping explore`` does per frame
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

#: MuJoCo pipeline timers reported as us per step (their sum is about mjTIMER_STEP).
STAGES = ("POS_KINEMATICS", "POS_INERTIA", "COL_BROAD", "COL_NARROW", "POS_MAKE", "POS_PROJECT", "VELOCITY",
          "ACTUATION", "CONSTRAINT", "ADVANCE")
REPO = Path(__file__).resolve().parents[1]


def measure(seconds: float, world: str, seed: int, rate: float, noslip: int | None, render_fps: float,
            explore: bool = False) -> dict:
    """One run in this process (whatever ``simdata`` the import path gives).

    ``explore``: the robot of ``mapping explore`` (six bumpers per unit) and its per-frame work
    (centre-line progress every 25 frames).
    """
    import simdata
    from simdata import gait, worlds
    from simdata.robot import VERTICAL_BUMPERS, RobotConfig
    from simdata.sim import Simulation

    kw = {} if noslip is None else {"noslip_iterations": noslip}
    if explore:
        kw["bumper_nodes"] = VERTICAL_BUMPERS
    config = RobotConfig(**kw)
    sim = Simulation(worlds.make_world(world, seed=seed), gait.TravellingWave(5, 0.6, 0.2, reverse=True), config)
    m, d = sim.model, sim.data
    writer = None
    if render_fps > 0:
        from simdata.render import VideoWriter, camera_for

        writer = VideoWriter(m, Path(tempfile.mkdtemp()) / "bench.mp4", **camera_for(sim._start.heading))
    for tm in d.timer:
        tm.duration, tm.number = 0.0, 0
    walls = dict(advance=0.0, record=0.0, contacts=0.0, render=0.0)
    frames, n_samples = [], int(round(seconds * rate))
    render_every = max(1, int(round(rate / render_fps))) if writer else 0
    t_start, cpu_start = time.perf_counter(), time.process_time()
    for i in range(n_samples):
        t0 = time.perf_counter()
        sim.advance(1.0 / rate)
        t1 = time.perf_counter()
        if hasattr(sim, "contact_truth"):  # what simdata.record reads per frame
            reads = (sim.robot.imu(), sim.thread_lengths(), sim.robot.valves.copy(), sim.robot.pressure.copy(),
                     sim.nodes())
            t2 = time.perf_counter()
            frames.append((*reads, sim.contact_truth(), sim.contacts()))
        else:  # an older tree (the baseline): its recorder's reads
            reads = (sim.nodes(), sim.thread_lengths(), sim.unit_shapes())
            t2 = time.perf_counter()
            frames.append((*reads, sim.contacts()))
        if explore and i % 25 == 0:
            sim.progress()
        t3 = time.perf_counter()
        if writer and i % render_every == 0:
            writer.frame(d, sim.centroid())
        t4 = time.perf_counter()
        walls["advance"] += t1 - t0
        walls["record"] += t2 - t1
        walls["contacts"] += t3 - t2
        walls["render"] += t4 - t3
    wall, cpu = time.perf_counter() - t_start, time.process_time() - cpu_start
    if writer:
        writer.close()
    steps = d.timer[mujoco.mjtTimer.mjTIMER_STEP].number
    step_s = d.timer[mujoco.mjtTimer.mjTIMER_STEP].duration
    us = lambda s: round(1e6 * s / steps, 1)  # noqa: E731
    return {
        "world": world, "seed": seed, "explore": explore, "noslip_iterations": int(m.opt.noslip_iterations),
        "simulated_s": round(sim.time, 3), "wall_s": round(wall, 3),
        "real_time_factor": round(sim.time / wall, 2),
        # simulated s per CPU s of this process: what remains of the speed when other processes
        # take the cores (their cache pollution still counts; threads of other libraries would too)
        "cpu_real_time_factor": round(sim.time / cpu, 2),
        "us_per_step": us(wall),
        "mj_step_us": us(step_s),
        "overhead_over_mj_step": round(wall / step_s - 1.0, 3),
        # the project's step alone (Simulation.advance: control, spin hold, checks, the contact
        # state the sanity guard reads), without what the recorder reads afterwards
        "step_overhead_over_mj_step": round(walls["advance"] / step_s - 1.0, 3),
        "split_us_per_step": {"mj_step": us(step_s), "python_control": us(walls["advance"] - step_s),
                              "recording": us(walls["record"]), "contact_extraction": us(walls["contacts"]),
                              "rendering": us(walls["render"]),
                              "loop": us(wall - sum(walls.values()))},
        "mujoco_us_per_step": {k.lower(): us(d.timer[getattr(mujoco.mjtTimer, "mjTIMER_" + k)].duration)
                               for k in STAGES},
        "timestep_ms": 1000 * m.opt.timestep,
        "ngeom": int(m.ngeom),
        "mean_contacts": round(float(np.mean([len(f[-1]["force"]) for f in frames])), 1),
        "progress_mm": round(1000 * (sim.progress() - sim.start_progress), 1),
        "simdata": str(Path(simdata.__file__).parent),
    }


def _print(out: dict, label: str = "") -> None:
    print(f"--- {label or 'this tree'}")
    for k, v in out.items():
        if isinstance(v, dict):
            v = "  ".join(f"{a} {b}" for a, b in v.items())
        print(f"{k:>24}: {v}")


def _child(tree: Path, argv: list[str]) -> dict:
    """This script, measuring once with ``simdata`` imported from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    res = subprocess.run([sys.executable, __file__, "--_child", *argv], env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def side_by_side(ref: str, runs: int, argv: list[str]) -> dict:
    """Median real-time factor of this tree and of git ``ref``, measured alternately."""
    tmp = Path(tempfile.mkdtemp(prefix="sim_speed_")) / "baseline"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tmp), ref], check=True,
                   capture_output=True)
    results = {"this": [], "baseline": []}
    try:
        for r in range(runs):
            order = ("this", "baseline") if r % 2 == 0 else ("baseline", "this")
            for who in order:
                out = _child(REPO if who == "this" else tmp, argv)
                results[who].append(out)
                print(f"run {r} {who:>8}: RTF {out['real_time_factor']:6.2f} (CPU {out.get('cpu_real_time_factor', 0):6.2f})  "
                      f"{out['us_per_step']:6.1f} us/step  "
                      f"mj_step {out['mj_step_us']:6.1f}  overhead {100 * out['overhead_over_mj_step']:4.0f} % "
                      f"(step alone {100 * out.get('step_overhead_over_mj_step', float('nan')):4.0f} %)",
                      flush=True)
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tmp)], check=False,
                       capture_output=True)
    med = {who: float(np.median([o["real_time_factor"] for o in outs])) for who, outs in results.items()}
    cpu = {who: float(np.median([o["cpu_real_time_factor"] for o in outs])) for who, outs in results.items()}
    for who, outs in results.items():
        _print(outs[int(np.argsort([o["real_time_factor"] for o in outs])[len(outs) // 2])],
               f"{who} ({'HEAD' if who == 'this' else ref}), median run")
    summary = {"baseline_ref": ref, "runs": runs, "rtf_this": med["this"], "rtf_baseline": med["baseline"],
               "ratio": round(med["this"] / med["baseline"], 3),
               "cpu_ratio": round(cpu["this"] / cpu["baseline"], 3),
               "cpu_ratios_per_pair": [round(a["cpu_real_time_factor"] / b["cpu_real_time_factor"], 3)
                                       for a, b in zip(results["this"], results["baseline"])],
               "ratios_per_pair": [round(a["real_time_factor"] / b["real_time_factor"], 3)
                                   for a, b in zip(results["this"], results["baseline"])]}
    print(f"\nreal-time factor: this {med['this']:.2f}, {ref} {med['baseline']:.2f}: ratio {summary['ratio']:.2f} "
          f"(per pair {summary['ratios_per_pair']})")
    print(f"per CPU second of the process: this {cpu['this']:.2f}, {ref} {cpu['baseline']:.2f}: ratio "
          f"{summary['cpu_ratio']:.2f} (per pair {summary['cpu_ratios_per_pair']})")
    return summary


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--world", default="cave")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=50.0, help="recording rate, Hz")
    ap.add_argument("--noslip", type=int, default=None, help="noslip_iterations (default: RobotConfig's)")
    ap.add_argument("--render", type=float, default=0.0, metavar="FPS",
                    help="also render video frames at this many per simulated second (explore: 1)")
    ap.add_argument("--explore", action="store_true",
                    help="the mapping explore crawl: six bumpers per unit, progress every 25 frames (add --render 1 "
                         "for its video)")
    ap.add_argument("--baseline-ref", default=None, help="git ref to measure side by side (temporary worktree)")
    ap.add_argument("--runs", type=int, default=2, help="with --baseline-ref: runs of each, alternating")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    args, _ = ap.parse_known_args(argv)
    if args.baseline_ref:
        raw = list(sys.argv[1:] if argv is None else argv)
        skip = {"--baseline-ref", "--runs"}
        child = [a for i, a in enumerate(raw) if a not in skip and (i == 0 or raw[i - 1] not in skip)
                 and not a.startswith(("--baseline-ref=", "--runs="))]
        out = side_by_side(args.baseline_ref, args.runs, child)
        print(json.dumps(out))
        return out
    out = measure(args.seconds, args.world, args.seed, args.rate, args.noslip, args.render, args.explore)
    if not args._child:
        _print(out)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
