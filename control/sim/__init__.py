"""The MuJoCo world (scene, physics, eye, rendering, visibility). Importing this package
chooses a headless OpenGL backend before mujoco is imported (see control.sim.gl)."""

from control.sim.gl import select_backend as _select_backend

_select_backend()

from control.sim.config import ConfigError, DistractorShape, WorldConfig  # noqa: E402
from control.sim.sampling import Scene, camera_region, sample_scene  # noqa: E402
from control.sim.world import CubeView, PushWorld  # noqa: E402

__all__ = ["ConfigError", "CubeView", "DistractorShape", "PushWorld", "Scene", "WorldConfig", "camera_region", "sample_scene"]
