"""Time-step study: physics figures and speed of RobotConfig variants on a few crawls.

For each variant and scenario: us per step (wall / steps, recording-free), the largest joint gap
(distance between the two sites of each unit-joining ``connect``) and the deepest robot-world
penetration, both sampled every 5 ms, and the crawl speed after the first gait cycle.  Variants
run interleaved in this one process (one simulation at a time).

    PYTHONPATH=. .venv/bin/python bench/dt_study.py --variants base dt5 --scenarios cave walls2 walls06
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

from simdata import gait, sim as sim_mod, worlds
from simdata.robot import RobotConfig

SCENARIOS = {  # world, world params, ΔT, Δt, seconds
    "cave": ("cave", {}, 0.6, 0.2, 20.0),
    "walls2": ("walls", {"spacing": 0.2, "length": 1.5}, 2.0, 0.2, 20.0),
    "walls06": ("walls", {"spacing": 0.2, "length": 1.5}, 0.6, 0.2, 20.0),
}
VARIANTS: dict[str, dict] = {
    "base": {},
    "old": {"timestep": 0.0025, "control_dt": 0.005},
    "dt5": {"timestep": 0.005},
    "dt4": {"timestep": 0.004, "control_dt": 0.004},
    "dt333": {"timestep": 0.01 / 3, "control_dt": 0.02 / 3},
}


def _noref(spec):
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_REFSAFE


def _add(name, base, **kw):
    VARIANTS[name] = {**VARIANTS[base], **kw}


for _b in ("dt5", "dt4", "dt333"):
    _add(_b + "_noref", _b, _spec=_noref)
    # direct format (-stiffness, -damping): time constant 5 ms, critical damping, never clamped
    _add(_b + "_dj", _b, joint_solref=(-1 / 0.005 ** 2, -2 / 0.005))
    _add(_b + "_djc", _b, joint_solref=(-1 / 0.005 ** 2, -2 / 0.005), contact_solref=(-1 / 0.005 ** 2, -2 / 0.005))
    _add(_b + "_djc_imp", _b, joint_solref=(-1 / 0.005 ** 2, -2 / 0.005), contact_solref=(-1 / 0.005 ** 2, -2 / 0.005),
         joint_solimp=(0.999, 0.9999, 0.001, 0.5, 2.0))
    _add(_b + "_ns3", _b, noslip_iterations=3)
    _add(_b + "_djc_ns3", _b + "_djc", noslip_iterations=3)


def _same_static(d: float, factor: float) -> float:
    """Impedance d giving the same static softness (1 - d) / d / k at a time constant sqrt(factor) x longer."""
    return 1.0 / (1.0 + (1.0 - d) / d / factor)


def scaled(dt: float, control_dt: float, **kw) -> dict:
    """Time constants 2 dt (what refsafe would clamp to) with solimp raised so static penetration and
    joint gaps stay those of 5 ms time constants."""
    base = RobotConfig()
    tc = max(2 * dt, 0.005)
    f = (tc / 0.005) ** 2
    ci, ji = base.contact_solimp, base.joint_solimp
    return {"timestep": dt, "control_dt": control_dt, "contact_solref": (tc, 1.0), "joint_solref": (tc, 1.0),
            "contact_solimp": (_same_static(ci[0], f), _same_static(ci[1], f), *ci[2:]),
            "joint_solimp": (_same_static(ji[0], f), _same_static(ji[1], f), *ji[2:]), **kw}


def _euler(spec):
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER


# speed study (docs/robot.md "Speed"): semi-implicit Euler (dof damping implicit, tendon damping
# explicit) instead of implicitfast; fewer noslip iterations
VARIANTS["euler"] = {"_spec": _euler}
VARIANTS["base_ns2"] = {"noslip_iterations": 2}
VARIANTS["base_ns3"] = {"noslip_iterations": 3}
VARIANTS["imp100_ns0"] = {"noslip_iterations": 0, "impratio": 100.0}
VARIANTS["imp30_ns0"] = {"noslip_iterations": 0, "impratio": 30.0}
VARIANTS["dt5_ns0"] = {"timestep": 0.005, "noslip_iterations": 0}
VARIANTS["base_ns0"] = {"noslip_iterations": 0}
for _mm in (0.1, 0.2, 0.5):
    VARIANTS[f"dt5_m{_mm}"] = {"timestep": 0.005, "contact_margin": _mm / 1000}
    VARIANTS[f"dt4_m{_mm}"] = {"timestep": 0.004, "control_dt": 0.004, "contact_margin": _mm / 1000}
    VARIANTS[f"base_m{_mm}"] = {"contact_margin": _mm / 1000}
VARIANTS["dt5_imp"] = scaled(0.005, 0.005)
VARIANTS["dt4_imp"] = scaled(0.004, 0.004)
VARIANTS["dt333_imp"] = scaled(0.01 / 3, 0.02 / 3)
VARIANTS["dt5_imp_ns3"] = scaled(0.005, 0.005, noslip_iterations=3)
VARIANTS["dt5_impj"] = {**scaled(0.005, 0.005), "contact_solimp": RobotConfig().contact_solimp}


def _discrete(spec):
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE


# MuJoCo's discrete integrator (3.13): constraint solve and implicit velocity update in one metric
VARIANTS["discrete"] = {"_spec": _discrete}
VARIANTS["dt4_discrete"] = {**VARIANTS["dt4"], "_spec": _discrete}
VARIANTS["dt5_discrete"] = {**VARIANTS["dt5"], "_spec": _discrete}


def _speculative(spec):
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SPECULATIVE


# speculative contacts (MuJoCo 4.1): swept collision for geoms that move more than their thickness per step
for _b in ("base", "dt4", "dt5"):
    VARIANTS[_b + "_spec"] = {**VARIANTS[_b], "_spec": _speculative}


def gaps(m, d, eq):
    a, b = m.eq_obj1id[eq], m.eq_obj2id[eq]
    return np.linalg.norm(d.site_xpos[a] - d.site_xpos[b], axis=1)


def run(variant: dict, scenario: str, seconds: float | None = None) -> dict:
    world_name, wp, period, delay, dur = SCENARIOS[scenario]
    dur = seconds or dur
    cfg_kw = {k: v for k, v in variant.items() if not k.startswith("_")}
    hook = variant.get("_model")
    orig = sim_mod.build_spec
    if "_spec" in variant:
        def build(*a, **k):
            spec = orig(*a, **k)
            variant["_spec"](spec)
            return spec
        sim_mod.build_spec = build
    try:
        cfg = RobotConfig(**cfg_kw)
        g = gait.TravellingWave(cfg.n_units, period, delay, reverse=True)
        s = sim_mod.Simulation(worlds.make_world(world_name, seed=0, **wp), g, cfg)
    finally:
        sim_mod.build_spec = orig
    m, d = s.model, s.data
    if hook:
        hook(m)
    eq = np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_CONNECT)
    gmax, pmax, t_p = 0.0, 0.0, []
    settle_gap = float(gaps(m, d, eq).max())
    sample = s._substeps * m.opt.timestep  # one control period
    n = int(round(dur / sample))
    wall = 0.0
    steps0 = d.timer[mujoco.mjtTimer.mjTIMER_STEP].number
    err = None
    per = max(1, int(round(0.02 / sample)))
    for i in range(n):
        t0 = time.perf_counter()
        try:
            s.advance(sample)
        except sim_mod.SimulationDiverged as exc:
            err = str(exc)
            break
        wall += time.perf_counter() - t0
        gmax = max(gmax, float(gaps(m, d, eq).max()))
        pmax = max(pmax, s.sanity_figures()[0])
        if i % per == 0:
            t_p.append((s.time, s.progress() - s.start_progress))
    steps = d.timer[mujoco.mjtTimer.mjTIMER_STEP].number - steps0
    t, p = np.array(t_p).T
    warm = min(g.cycle, 0.5 * t[-1])
    i0 = int(np.searchsorted(t, warm))
    speed = (p[-1] - p[i0]) / max(t[-1] - t[i0], 1e-9)
    return {"scenario": scenario, "us_step": round(1e6 * wall / max(steps, 1), 1),
            "us_per_sim_s": round(1e6 * wall / max(s.time, 1e-9)), "gap_mm": round(1000 * gmax, 3),
            "settle_gap_mm": round(1000 * settle_gap, 3), "pen_mm": round(1000 * pmax, 3),
            "speed_mm_s": round(1000 * speed, 3), "dist_mm": round(1000 * p[-1], 2), "error": err}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--variants", nargs="+", default=["base", "dt5"])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args(argv)
    out = []
    for sc in args.scenarios:
        for v in args.variants:
            r = run(VARIANTS[v], sc, args.seconds)
            r["variant"] = v
            out.append(r)
            print(json.dumps(r), flush=True)
    return out


if __name__ == "__main__":
    main()
