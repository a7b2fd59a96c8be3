"""Simulation and data for the soft tensegrity robot.

Modules (one topic each): ``params`` (every physical parameter), ``t6`` (topology and reduced
coordinates), ``materials`` (rubber and muscle laws from CSV tables), ``statics`` (the paper's
static model), ``statics_study`` and ``plots`` (Figs. 8-12), ``robot``, ``worlds``, ``gait`` and ``sim`` (the MuJoCo model and episode runner),
``locomotion`` (the paper's experiments), ``render`` (MP4s), ``sensors`` and ``dataset`` (the
data format), ``cli`` (the ``simdata`` command).
"""

import os as _os

# Offscreen rendering needs a GL backend chosen before mujoco is imported; without a display, use
# EGL (Mesa's software rasteriser on machines without a GPU).  An explicit MUJOCO_GL wins.
if not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
