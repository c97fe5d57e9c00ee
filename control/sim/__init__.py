"""The MuJoCo world: configuration (`config`), per-episode scene sampling (`scene`), the MjSpec
model it builds (`model`), the camera's allowed region (`camera_region`), physics, rendering and
visibility (`world`), and the headless OpenGL backend (`gl`).

Importing this package starts nothing: the GL backend is chosen (probed in a subprocess when
``MUJOCO_GL`` is unset) when the first module that needs ``mujoco`` is imported, i.e. when a
`PushWorld` is first used (see control.sim.gl).
"""

from control.sim.camera_region import CameraRegion
from control.sim.config import ConfigError, DistractorShape, WorldConfig
from control.sim.scene import Scene, sample_scene

__all__ = ["CameraRegion", "ConfigError", "CubeView", "DistractorShape", "PushWorld", "Scene", "WorldConfig", "sample_scene"]


def __getattr__(name: str):
    # PushWorld and CubeView need mujoco, and so a GL backend: import them on first use only.
    if name in ("PushWorld", "CubeView"):
        from control.sim import world

        return getattr(world, name)
    raise AttributeError(f"module 'control.sim' has no attribute {name!r}")
