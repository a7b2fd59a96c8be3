"""Score one mapping run against its world and package it for :func:`mapping.report.write_report`.

:func:`evaluate_run` crops the true wall to the stretch the robot passed (:func:`passed_range`),
scores the reconstruction (:func:`mapping.metrics.score_reconstruction`), the trajectory
(:func:`mapping.metrics.score_trajectory`) and, given a :class:`mapping.reconstruct.TubeModel`,
the radius profile and centre-line (:func:`mapping.metrics.score_profile`), and returns the run
``dict`` the report expects.
"""

from __future__ import annotations

import logging

import numpy as np
import trimesh

from . import metrics as M

logger = logging.getLogger(__name__)


def passed_range(world, points: np.ndarray | None = None, traj: np.ndarray | None = None,
                 margin: float = 0.0) -> tuple[float, float]:
    """Arc-length window of the true wall the robot passed.

    The range of the arc lengths (on the world's centre-line) of the contact points if given,
    else of the true trajectory, widened by ``margin`` at both ends and clamped to the world.

    Parameters
    ----------
    world : simdata.worlds.World
    points : (N, 3) float, optional
        Contact points (true positions preferably), m.
    traj : (T, 3) float, optional
        True trajectory, m.
    margin : float
        Widening at each end, m.

    Returns
    -------
    s_min, s_max : float
        m.
    """
    src = points if points is not None and len(points) else traj
    if src is None or len(src) == 0:
        return 0.0, float(world.length)
    s = world.nearest_centerline(np.asarray(src, dtype=float)).s
    return max(0.0, float(s.min()) - margin), min(float(world.length), float(s.max()) + margin)


def evaluate_run(name: str, world, recon: trimesh.Trimesh | np.ndarray | None = None, *, points=None,
                 traj_est: np.ndarray | None = None, traj_true: np.ndarray | None = None, tube=None,
                 s_range: tuple[float, float] | None = None, include_floor: bool = True,
                 n_samples: int = M.DEFAULT_N_SAMPLES, seed: int = 0) -> dict:
    """Score a run and build its report entry.

    Parameters
    ----------
    name : str
        Run label.
    world : simdata.worlds.World
        The passage.
    recon : trimesh.Trimesh or (k, 3) float, optional
        Reconstructed surface or point cloud (default: ``tube.mesh`` if a tube is given).
    points : (N, 3) float or ContactCloud, optional
        Contact points (shown; also define the default ``s_range``).
    traj_est, traj_true : (T, 3) float, optional
        Estimated and true trajectory, m.
    tube : mapping.reconstruct.TubeModel, optional
        Tube model: adds the radius-profile and centre-line errors and the profile plot.
    s_range : (float, float), optional
        Arc-length window of the truth (default :func:`passed_range` of ``points``/``traj_true``).
    include_floor : bool
        Score against ``world.truth_mesh(include_floor)`` (the floor the robot can touch).
    n_samples, seed
        Surface sampling of :func:`mapping.metrics.score_reconstruction`.

    Returns
    -------
    dict
        Run dict (``name``, ``metrics``, ``recon``, ``truth``, ``points``, ``traj_est``,
        ``traj_true``, ``profile``, ``s_range``); metrics in SI units.
    """
    pts = None if points is None else np.asarray(getattr(points, "points", points), dtype=float).reshape(-1, 3)
    if recon is None and tube is not None:
        recon = tube.mesh
    if s_range is None:
        s_range = passed_range(world, pts, traj_true)
    truth = M.crop_truth(world.truth_mesh(include_floor=include_floor), world.centerline, world.arclength,
                         s_range[0], s_range[1])
    metrics: dict = {}
    if recon is not None:
        metrics.update(M.score_reconstruction(recon, truth, n_samples=n_samples, seed=seed))
    if traj_est is not None and traj_true is not None:
        metrics.update(M.score_trajectory(traj_est, traj_true))
    profile = None
    sel = (world.arclength >= s_range[0]) & (world.arclength <= s_range[1])
    if tube is not None:
        pr = M.score_profile(tube.centers, tube.radius, world.centerline, world.arclength, world.radius)
        profile = dict(s_true=world.arclength[sel], radius_true=world.radius[sel], s_est=pr.pop("s"),
                       radius_est=tube.radius)
        metrics.update(pr)
    logger.info("run %s: %s", name, ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()
                                              if k in ("chamfer_l1", "fscore_10mm", "ate", "drift_pct")))
    return dict(name=name, metrics=metrics, recon=recon if isinstance(recon, trimesh.Trimesh) else None,
                truth=truth, points=pts if pts is not None else (None if isinstance(recon, trimesh.Trimesh) or
                                                                   recon is None else np.asarray(recon)),
                traj_est=traj_est, traj_true=traj_true, profile=profile, s_range=tuple(s_range))
