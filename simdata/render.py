"""Offscreen MP4 rendering of a running simulation (``mujoco.Renderer`` + imageio-ffmpeg).

Without a display MuJoCo needs ``MUJOCO_GL=egl`` or ``osmesa`` (Debian's libegl1 /
libosmesa6 with Mesa's software rasteriser); :mod:`simdata` sets ``egl`` when nothing is set and
there is no display.  A tracking camera follows the robot's centroid; the translucent wall tiles
(group 3) are shown, the invisible strut-stop capsules (group 4) are not.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import mujoco
import numpy as np

from .style import style_scene  # noqa: F401  (re-exported)

log = logging.getLogger(__name__)


class VideoWriter:
    """Write frames of a simulation to an MP4.

    Parameters
    ----------
    model : mujoco.MjModel
    path : path-like
        Output ``.mp4`` (written to a temporary name and moved into place on :meth:`close`).
    width, height : int
    fps : float
        Playback frame rate.
    distance, azimuth, elevation : float
        Tracking camera: metres from the robot's centroid, degrees.
    samples : int
        Multisample anti-aliasing of the offscreen buffer (the model's ``vis.quality.offsamples``
        is left as it is).  Default none: without a GPU (EGL/OSMesa software GL) MuJoCo's 4x
        costs about 3x per frame (~250 vs ~90 ms for a cave frame on 2 cores).
    slices : int
        Tessellation of the rendered capsules, spheres and tendons (``vis.quality.numslices``,
        ``numstacks`` half of it) while the context is made; the model's values are left as they
        are.  Default 12 (MuJoCo's 28): software GL spends most of a frame on the robot's ~400
        tessellated geoms and tendons, so a cave frame takes ~75 instead of ~145 ms at 480 x 360
        with no visible difference (``docs/robot.md``, "Speed").
    """

    def __init__(self, model: mujoco.MjModel, path, width: int = 480, height: int = 360, fps: float = 20.0,
                 distance: float = 1.0, azimuth: float = -120.0, elevation: float = -35.0, samples: int = 0,
                 slices: int = 12):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(self.path.stem + ".partial.mp4")
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        q = model.vis.quality
        saved = q.offsamples, q.numslices, q.numstacks
        q.offsamples, q.numslices, q.numstacks = samples, slices, max(2, slices // 2)
        try:
            self.renderer = mujoco.Renderer(model, height, width)  # the context reads the quality here
        finally:
            q.offsamples, q.numslices, q.numstacks = saved
        self.camera = mujoco.MjvCamera()
        self.camera.distance, self.camera.azimuth, self.camera.elevation = distance, azimuth, elevation
        self.option = mujoco.MjvOption()
        self.option.geomgroup[3] = 1
        self.option.geomgroup[4] = 0
        self.writer = imageio.get_writer(self._tmp, fps=fps, codec="libx264", quality=6,
                                         macro_block_size=8, ffmpeg_log_level="error")
        self.n_frames = 0

    def frame(self, data: mujoco.MjData, lookat) -> None:
        """Render the current state with the camera aimed at ``lookat`` (3,) m."""
        self.camera.lookat[:] = lookat
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        self.writer.append_data(self.renderer.render())
        self.n_frames += 1

    def close(self) -> Path:
        """Finish the file; returns its path."""
        self.writer.close()
        self.renderer.close()  # explicit: OSMesa contexts are not freed by the garbage collector
        os.replace(self._tmp, self.path)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.writer.close()
            self.renderer.close()
            self._tmp.unlink(missing_ok=True)


def camera_for(heading: np.ndarray) -> dict:
    """Camera angles that look at the robot from the side for a travel direction (3,)."""
    if abs(heading[2]) > 0.7:  # climbing: look from the side, level
        return {"azimuth": 90.0, "elevation": -5.0, "distance": 1.1}
    az = float(np.degrees(np.arctan2(heading[1], heading[0])))
    return {"azimuth": az - 120.0, "elevation": -35.0, "distance": 1.0}


__all__ = ["VideoWriter", "style_scene", "camera_for", "render_episode"]


def _min_rotation_quat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the smallest rotation taking direction a to direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + c, *np.cross(a, b)])
    return q / np.linalg.norm(q)


def render_episode(root, index: int, out, width: int = 480, height: int = 360, fps: float = 25.0,
                   every: int = 2) -> Path:
    """Render a recorded episode to MP4 from its file alone (world and robot rebuilt from attrs).

    Each strut body is placed from its two recorded nodes (the roll about the strut's own axis is
    not recorded, so a bumper pad may appear turned about its strut).
    """
    from . import dataset, worlds
    from .robot import RobotConfig, build_spec, index_model, rest_nodes_world
    from .sim import placement
    import dataclasses as _dc

    from . import t6

    ds = dataset.Dataset(root)
    ep = ds.load(index, ["nodes/world"])
    attrs = ep["attrs"]
    world = worlds.world_from_dict(attrs["world"])
    fields = {f.name for f in _dc.fields(RobotConfig)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in attrs["robot"].items() if k in fields}
    config = RobotConfig(**kw)
    origin, rotation = placement(world, config)
    model = build_spec(config, world, origin, rotation).compile()
    data = mujoco.MjData(model)
    idx = index_model(model, config.n_units)
    rest = rest_nodes_world(config.n_units) @ rotation.T + origin
    X = ep["nodes/world"].astype(float)
    adr = model.jnt_qposadr[model.body_jntadr[idx.strut_bodies]]  # (n, 6)
    heading = world.start_pose().heading
    with VideoWriter(model, out, width, height, fps, **camera_for(heading)) as vw:
        for f in range(0, len(X), every):
            for k in range(config.n_units):
                for s, (a, b) in enumerate(t6.STRUTS):
                    q0 = adr[k, s]
                    data.qpos[q0:q0 + 3] = 0.5 * (X[f, k, a] + X[f, k, b])
                    data.qpos[q0 + 3:q0 + 7] = _min_rotation_quat(rest[k, b] - rest[k, a], X[f, k, b] - X[f, k, a])
            mujoco.mj_kinematics(model, data)
            mujoco.mj_tendon(model, data)
            vw.frame(data, X[f].reshape(-1, 3).mean(axis=0))
    return Path(out)
