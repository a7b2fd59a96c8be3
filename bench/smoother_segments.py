"""Drift and time of the smoother against its iSAM2 segment length, on development crawls.

Runs the smoother (true shapes, learned contact, learned pads, IMU tilt, no map factors) on recorded
explore episodes with ``SmootherConfig.segment_s`` unsegmented, 120, 60 and 30 s, and prints drift,
ATE and seconds.  Use development worlds only (the seed-100 cave and pipe of ``docs/mapping.md``:
``mapping explore --world cave|pipe --seed 100 --max-time 150 --out DIR``), never a benchmark one:

    .venv/bin/python bench/smoother_segments.py DEV_CAVE/episode DEV_PIPE/episode
"""

from __future__ import annotations

import argparse
import time

SEGMENTS = (1e9, 120.0, 60.0, 30.0)


def main(argv=None) -> None:
    from mapping import evaluate as E
    from mapping import explore as X
    from mapping import smoother as SM
    from mapping.contact_detect import detect_episode, load_default_detector
    from mapping.motion import load_motion

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", help="recorded episode datasets (an explore run's OUT/episode)")
    args = ap.parse_args(argv)
    pads_model = load_motion(sensors="all", target="pad")
    for data in args.data:
        rec = X.load_episode(data, 0)
        T, rate = len(rec["time"]), rec["rate"]
        truth = X.body_path(rec["nodes"], rec["period"], rate)
        contact = detect_episode(load_default_detector(), rec)
        imu = dict(gyro=rec["imu_gyro"], accel=rec["imu_accel"])
        pads = pads_model.predict(rec["readings"], rec["valves"], SM.keyframes(T, rate), **imu)
        for seg in SEGMENTS:
            t0 = time.perf_counter()
            odo = SM.smooth(rec["shapes_true"], contact, rec["R"][0], rec["t"][0], rate, pads=pads,
                            config=SM.SmootherConfig(segment_s=seg, map_factors=False), **imu)
            s = E.M.score_trajectory(X.body_path(odo.nodes, rec["period"], rate), truth)
            label = "none" if seg >= 1e9 else f"{seg:g} s"
            print(f"{data}  {T / rate:.0f} s  segment {label:>6}: drift {s['drift_pct']:6.1f} %  "
                  f"ATE {1000 * s['ate']:6.1f} mm  {time.perf_counter() - t0:5.1f} s", flush=True)


if __name__ == "__main__":
    main()
