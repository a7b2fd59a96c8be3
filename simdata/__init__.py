"""Simulation and data for the soft tensegrity robot.

Modules (one topic each): ``params`` (every physical parameter), ``t6`` (topology and reduced
coordinates), ``materials`` (rubber and muscle laws from CSV tables), ``statics`` (the paper's
static model), ``statics_study`` and ``plots`` (Figs. 8-12), ``cli`` (the ``simdata`` command).
"""

__version__ = "0.1.0"
