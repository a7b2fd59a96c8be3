"""What the follow-the-leader map factors do to along-track and heading drift, in bends and straights.

For each recorded episode (``mapping explore``'s ``OUT/episode`` or a benchmark's ``runs/*/episode``)
the headline smoother runs without and with the map factors (learned contact, learned pad model,
preintegrated IMU chain with the recorded IMU model, as the headline), on the true shapes and on the shipped recogniser's.  Every 5 s window of the crawl is a
*bend* where the true centre-line's curvature at the robot exceeds ``--bend`` (1/m), else a
*straight*.  Per window, the growth of the estimate's error is split into

* **along-track**: the error's component along the true centre-line's tangent;
* **cross-track**: the rest of the position error;
* **heading**: the angle between the estimated and the true body axis (rear unit to front unit).

It prints, per class and variant, the summed absolute change of each over the windows divided by
the summed progress of those windows (mm or deg per metre; stalled windows add error but no
metres), the windows and the metres.  Reporting
only: nothing is fitted here, so it may run on the benchmark's evaluation worlds.

    .venv/bin/python bench/map_factor_effect.py B/runs/*/episode [--bend 1.0] [--window 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _curvature(world) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and curvature (1/m) of the world's centre-line at its vertices."""
    c, s = np.asarray(world.centerline, dtype=float), np.asarray(world.arclength, dtype=float)
    t = np.gradient(c, s, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return s, np.linalg.norm(np.gradient(t, s, axis=0), axis=1)


def window_rates(world, est: np.ndarray, true: np.ndarray, axis_est: np.ndarray, axis_true: np.ndarray,
                 rate: float, window_s: float, bend: float) -> list[tuple[bool, float, float, float, float]]:
    """Per window: (is_bend, progress m, |change| of the along-track error m, of the cross-track error m,
    of the heading error deg).

    Parameters
    ----------
    est, true : (T, 3) float
        Estimated and true body centroid (cycle mean), m.
    axis_est, axis_true : (T, 3) float
        Unit body axes (rear to front).
    """
    proj = world.nearest_centerline(true)
    s_arc, kappa = _curvature(world)
    c = np.asarray(world.centerline, dtype=float)
    tang = np.gradient(c, s_arc, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    i = np.clip(np.searchsorted(s_arc, proj.s), 0, len(s_arc) - 1)
    t_here, k_here = tang[i], kappa[i]
    err = est - true
    along = np.sum(err * t_here, axis=1)
    cross = np.linalg.norm(err - along[:, None] * t_here, axis=1)
    heading = np.degrees(np.arccos(np.clip(np.sum(axis_est * axis_true, axis=1), -1.0, 1.0)))
    n = max(2, int(round(window_s * rate)))
    out = []
    for a in range(0, len(true) - n, n):
        b = a + n
        progress = abs(float(proj.s[b] - proj.s[a]))
        out.append((bool(np.median(k_here[a:b]) > bend), progress, abs(along[b] - along[a]),
                    abs(cross[b] - cross[a]), abs(heading[b] - heading[a])))
    return out


def main(argv=None) -> dict:
    from mapping import explore as X
    from mapping import smoother as SM
    from mapping.contact_detect import detect_episode, load_default_detector
    from mapping.motion import predict_pads
    from simdata.sensors import ImuModel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="recorded episode datasets")
    ap.add_argument("--bend", type=float, default=1.0, help="curvature above which a window is a bend, 1/m")
    ap.add_argument("--window", type=float, default=5.0, help="window length, s")
    args = ap.parse_args(argv)
    models: dict = {}
    recognizer, _ = X.load_recognizer(None)
    rows: dict = {}
    for data in args.data:
        rec = X.load_episode(data, 0)
        T, rate = len(rec["time"]), rec["rate"]
        cycle = max(1, int(round(5 * rec["period"] * rate)))

        def centroid(nodes):
            return X.body_path(nodes, rec["period"], rate)

        def body_axis(nodes):  # rear unit to front unit, cycle-averaged as the path is
            a = X._cycle_mean(nodes[:, -1].mean(axis=1) - nodes[:, 0].mean(axis=1), cycle)
            return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)

        truth, axis_true = centroid(rec["nodes"]), body_axis(rec["nodes"])
        contact = detect_episode(load_default_detector(), rec)
        imu = dict(gyro=rec["imu_gyro"], accel=rec["imu_accel"])
        imu_model = ImuModel(**rec["imu_model"]) if rec["imu_model"] else None
        pads = {s: predict_pads(rec["readings"], rec["valves"], SM.keyframes(T, rate), **imu, shapes=s, models=models)
                for s in ("true", "recognised")}
        est_shapes, est_sigma = X.recognise(recognizer, rec["readings"], rec["valves"])
        for shapes_name, shapes, sigma in (("true", rec["shapes_true"], None), ("recognised", est_shapes, est_sigma)):
            for map_factors in (False, True):
                cfg = SM.SmootherConfig(pad_reach=X.EFFECTIVE_PAD_REACH, map_factors=map_factors)
                odo = SM.smooth(shapes, contact, rec["R"][0], rec["t"][0], rate, pads=pads[shapes_name], node_sigma=sigma,
                                imu_model=imu_model, config=cfg, **imu)
                w = window_rates(rec["world"], centroid(odo.nodes), truth, body_axis(odo.nodes), axis_true, rate,
                                 args.window, args.bend)
                rows.setdefault((shapes_name, map_factors), []).extend(w)
        print(f"{data}: done", flush=True)
    doc = {}
    print(f"\n{'shapes':>10} {'map':>5} {'class':>8} {'windows':>7} {'metres':>7} {'along mm/m':>11} "
          f"{'cross mm/m':>11} {'heading deg/m':>14}")
    for (shapes_name, map_factors), w in rows.items():
        w = np.array(w, dtype=float).reshape(-1, 5)
        for cls, mask in (("bend", w[:, 0] > 0.5), ("straight", w[:, 0] < 0.5)):
            m = w[mask]
            metres = float(m[:, 1].sum())
            vals = m[:, 2:].sum(axis=0) / max(metres, 1e-9) * np.array([1000.0, 1000.0, 1.0])
            doc[f"{shapes_name}/{'map' if map_factors else 'no_map'}/{cls}"] = {
                "windows": int(len(m)), "metres": metres, "along_mm_per_m": float(vals[0]),
                "cross_mm_per_m": float(vals[1]), "heading_deg_per_m": float(vals[2])}
            print(f"{shapes_name:>10} {str(map_factors):>5} {cls:>8} {len(m):7d} {metres:7.2f} {vals[0]:11.1f} "
                  f"{vals[1]:11.1f} {vals[2]:14.1f}")
    return doc


if __name__ == "__main__":
    main()
