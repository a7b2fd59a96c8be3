"""Scene styling shared by the model builder and the renderer (no other imports: no loops)."""

from __future__ import annotations

import mujoco


def style_scene(spec: mujoco.MjSpec) -> None:
    """Lighting and background for offscreen frames (the worlds define no lights)."""
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.65, 0.65, 0.65]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.85, 0.88, 0.92], rgb2=[0.55, 0.6, 0.7], width=64, height=64)


__all__ = ["style_scene"]
