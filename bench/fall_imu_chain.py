"""What a preintegrated IMU chain recovers over a fall: one unit at a time, true shapes and contact.

A feasibility measurement for fall handling, made before the smoother's own chain
(``mapping.smoother._ImuChain``, which links the IMU to the unit poses instead).  For each
unit of a recorded crawl, a factor graph over the IMU's own frame (the midpoint of strut A1) at
10 Hz keyframes, over a window around the fall:

* the unit's pad factor, as the smoother's (its six pad nodes stay put, from the TRUE shapes,
  sigma 1 mm / 1 deg, Huber), while ``contact_truth/bilateral`` holds over the interval, else a
  constant-pose prior (10 mm / 5 deg); the strut's spin about its own axis is left free (0.1 /
  0.2 rad), since the shape does not see it;
* with ``--imu noisy|true``: GTSAM's preintegrated ``ImuFactor`` between consecutive keyframes
  (the recorded IMU, noise figures from ``info.json``), a velocity state per keyframe, one
  constant bias per unit with the IMU model's turn-on prior; the spin at the start from the
  measured gravity; solved incrementally with iSAM2, each new state predicted from the last
  estimate (as a streaming smoother would).

The first keyframe is the true pose.  Prints per unit the error at the window's end and the
true path length; without the IMU the estimate stays where the pads were, so its error is
about the slide.  Record the fall crawls with ``bench/dev_crawls.py OUT --falls``.

    .venv/bin/python bench/fall_imu_chain.py OUT/fall-pipe220-150/episode [--imu none|noisy|true]
        [--start S --end S]
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv=None) -> dict:
    import gtsam

    from mapping import explore as X
    from mapping.smoother import WAIST_NODES, relative_poses
    from simdata import dataset, frames
    from simdata.sensors import ImuModel
    from simdata.t6 import IMU_STRUT, STRUT_NAMES, STRUTS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("episode", help="a recorded one-episode dataset")
    ap.add_argument("--imu", choices=("none", "noisy", "true"), default="noisy")
    ap.add_argument("--start", type=float, help="window start, s (default: 5 s before the centroid first exceeds 0.1 m/s)")
    ap.add_argument("--end", type=float, help="window end, s (default: 5 s after it last does)")
    ap.add_argument("--noise-scale", type=float, default=1.0,
                    help="factor on the IMU model's noise densities in the preintegration (model mismatch)")
    ap.add_argument("--integration-sigma", type=float, default=1e-4, help="preintegration's integration sigma, m/s^2")
    args = ap.parse_args(argv)
    rec = X.load_episode(args.episode, 0)
    rate = rec["rate"]
    T, U = rec["nodes"].shape[:2]
    if args.imu == "true":
        a = dataset.Dataset(args.episode).load(0, ["imu/gyro_true", "imu/accel_true"])
        gyro, acc = (np.asarray(a[k], dtype=float) for k in ("imu/gyro_true", "imu/accel_true"))
    else:
        gyro, acc = rec["imu_gyro"], rec["imu_accel"]
    im = ImuModel(**rec["imu_model"])
    ia, ib = STRUTS[STRUT_NAMES.index(IMU_STRUT)]
    S, R, t = rec["shapes_true"], rec["R"], rec["t"]
    contact = rec["contact_truth"]["bilateral"] > 0.5
    c = rec["nodes"].mean(axis=(1, 2))
    fast = np.flatnonzero(np.linalg.norm(np.diff(c, axis=0), axis=1) * rate > 0.1)
    if len(fast) == 0 and (args.start is None or args.end is None):
        raise SystemExit(f"{args.episode}: no fall (the centroid never exceeds 0.1 m/s); give --start and --end")
    start = int(round(rate * args.start)) if args.start is not None else max(0, fast[0] - int(5 * rate))
    end = int(round(rate * args.end)) if args.end is not None else min(T - 1, fast[-1] + int(5 * rate))
    kf = np.arange(start, end + 1, 5)

    def t_us(k, u):  # the IMU frame in the unit frame (spin-free: the one definition in simdata.frames)
        ax = frames.imu_axes(S[k, u, ia], S[k, u, ib], np.zeros(3), np.array([0.0, 0.0, 1.0]))
        return gtsam.Pose3(gtsam.Rot3(ax), 0.5 * (S[k, u, ia] + S[k, u, ib]))

    def truth(k, u):
        return gtsam.Pose3(gtsam.Rot3(R[k, u]), t[k, u]).compose(t_us(k, u))

    p = gtsam.PreintegrationParams.MakeSharedU(9.81)
    p.setGyroscopeCovariance(np.eye(3) * (args.noise_scale * max(im.gyro_noise_density, 1e-5)) ** 2)
    p.setAccelerometerCovariance(np.eye(3) * (args.noise_scale * max(im.accel_noise_density, 1e-4)) ** 2)
    p.setIntegrationCovariance(np.eye(3) * args.integration_sigma ** 2)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    pad = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[0.1, np.full(2, np.radians(1.0)), np.full(3, 0.001)]))
    free = gtsam.noiseModel.Diagonal.Sigmas(np.r_[0.2, np.full(2, np.radians(5.0)), np.full(3, 0.01)])
    first = gtsam.noiseModel.Diagonal.Sigmas(np.r_[1.0, np.full(2, 1e-3), np.full(3, 1e-4)])
    v_reg = gtsam.noiseModel.Isotropic.Sigma(3, 2.0)  # regularises the velocities (falls stay under 2 m/s)
    xk, vk, bk = (lambda j: gtsam.symbol("x", j)), (lambda j: gtsam.symbol("v", j)), gtsam.symbol("b", 0)
    print(f"{args.episode}: {start / rate:.1f}-{end / rate:.1f} s, IMU {args.imu}, centroid moved "
          f"{1000 * np.linalg.norm(c[end] - c[start]):.0f} mm (height {1000 * (c[end, 2] - c[start, 2]):+.0f} mm)")
    rows = []
    for u in range(U):
        g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
        P = truth(kf[0], u)
        imu = args.imu != "none"
        if imu:  # the spin about the strut from the measured gravity over the first 0.5 s
            f = acc[kf[0]:kf[0] + int(0.5 * rate), u].mean(axis=0)
            up = P.rotation().matrix().T @ np.array([0.0, 0.0, 1.0])
            spin = min(np.linspace(-np.pi, np.pi, 721), key=lambda s: np.linalg.norm(
                gtsam.Rot3.Rx(s).matrix().T @ up - f / np.linalg.norm(f)))
            P = P.compose(gtsam.Pose3(gtsam.Rot3.Rx(spin), np.zeros(3)))
            g.add(gtsam.PriorFactorConstantBias(bk, gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
                np.r_[np.full(3, im.accel_bias), np.full(3, im.gyro_bias)])))
            vals.insert(bk, gtsam.imuBias.ConstantBias())
            vals.insert(vk(0), np.zeros(3))
            g.add(gtsam.PriorFactorVector(vk(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.05)))
        g.add(gtsam.PriorFactorPose3(xk(0), P, first))
        vals.insert(xk(0), P)
        isam = gtsam.ISAM2()
        failed = None
        try:
            isam.update(g, vals)
            cur = isam.calculateEstimate()
            g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for j in range(1, len(kf)):
                k0, k = kf[j - 1], kf[j]
                rel = t_us(k0, u).inverse().compose(gtsam.Pose3(relative_poses(S[k, u][WAIST_NODES], S[k0, u][WAIST_NODES])))
                rel = rel.compose(t_us(k, u))
                if contact[k0:k + 1, u].all():
                    g.add(gtsam.BetweenFactorPose3(xk(j - 1), xk(j), rel, pad))
                    guess = cur.atPose3(xk(j - 1)).compose(rel)
                else:
                    g.add(gtsam.BetweenFactorPose3(xk(j - 1), xk(j), t_us(k0, u).inverse().compose(t_us(k, u)), free))
                    guess = cur.atPose3(xk(j - 1))
                if imu:
                    pim = gtsam.PreintegratedImuMeasurements(p, gtsam.imuBias.ConstantBias())
                    for fr in range(k0 + 1, k + 1):
                        pim.integrateMeasurement(acc[fr, u], gyro[fr, u], 1.0 / rate)
                    g.add(gtsam.ImuFactor(xk(j - 1), vk(j - 1), xk(j), vk(j), bk, pim))
                    g.add(gtsam.PriorFactorVector(vk(j), np.zeros(3), v_reg))
                    ns = pim.predict(gtsam.NavState(cur.atPose3(xk(j - 1)), cur.atVector(vk(j - 1))), cur.atConstantBias(bk))
                    guess = ns.pose()
                    vals.insert(vk(j), ns.velocity())
                vals.insert(xk(j), guess)
                isam.update(g, vals)
                cur = isam.calculateEstimate()
                g, vals = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for _ in range(3):
                isam.update()
            cur = isam.calculateEstimate()
        except RuntimeError as exc:
            failed = str(exc).strip().splitlines()[0]
        row = {"unit": u, "true_path_mm": round(1000 * float(np.linalg.norm(truth(kf[-1], u).translation()
                                                                             - truth(kf[0], u).translation())), 1)}
        if failed:
            row["failed"] = failed
            print(f"unit {u}: iSAM2 failed ({failed})", flush=True)
        else:
            err = np.linalg.norm(cur.atPose3(xk(len(kf) - 1)).translation() - truth(kf[-1], u).translation())
            row["end_error_mm"] = round(1000 * float(err), 1)
            print(f"unit {u}: end error {row['end_error_mm']:7.1f} mm, true path {row['true_path_mm']:6.0f} mm", flush=True)
        rows.append(row)
    ok = [r["end_error_mm"] for r in rows if "end_error_mm" in r]
    doc = {"episode": args.episode, "imu": args.imu, "noise_scale": args.noise_scale,
           "integration_sigma": args.integration_sigma, "window_s": [start / rate, end / rate], "units": rows,
           "mean_end_error_mm": round(float(np.mean(ok)), 1) if ok else None}
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
