"""Per-episode scene sampling (docs/spec.md "World" and "Distractors"), with the generator
passed in: the same generator state gives the same scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.sim.config import WorldConfig

_MAX_TRIES = 10_000


@dataclass(frozen=True)
class Scene:
    """Everything that varies between episodes. Positions are world xy (m)."""

    cube_xy: np.ndarray
    goal_xy: np.ndarray
    gripper_xy: np.ndarray
    camera_xy: np.ndarray
    distractor_present: tuple[bool, ...]
    distractor_xy: np.ndarray  # (n_slots, 2), meaningful where present
    distractor_rgb: np.ndarray  # (n_slots, 3)

    @property
    def n_distractors(self) -> int:
        return int(sum(self.distractor_present))


def _uniform_in_region(rng: np.random.Generator, cfg: WorldConfig) -> np.ndarray:
    return rng.uniform(cfg.region_low, cfg.region_high)


def _sample_near(rng: np.random.Generator, cfg: WorldConfig, anchor: np.ndarray, lo: float, hi: float,
                 closed: bool, what: str) -> np.ndarray:
    for _ in range(_MAX_TRIES):
        p = _uniform_in_region(rng, cfg)
        d = float(np.linalg.norm(p - anchor))
        if (lo <= d <= hi) if closed else (lo < d < hi):
            return p
    raise RuntimeError(f"could not sample the {what} within {lo}-{hi} m of the cube in the region; widen the distances")


def sample_scene(rng: np.random.Generator, cfg: WorldConfig, with_distractors: bool,
                 camera_xy: np.ndarray | None = None) -> Scene:
    """Cube uniform in the region; goal 5-10 cm from it; gripper 7-20 cm from it (rejection
    sampling); each distractor slot present with probability p; camera at its start unless
    ``camera_xy`` is given. All random draws happen whatever the outcome of earlier ones
    (presence included), so a scene's layout does not depend on ``with_distractors``."""
    cube = _uniform_in_region(rng, cfg)
    goal = _sample_near(rng, cfg, cube, cfg.goal_min_distance_m, cfg.goal_max_distance_m, True, "goal")
    gripper = _sample_near(rng, cfg, cube, cfg.gripper_min_distance_m, cfg.gripper_max_distance_m, False, "gripper start")
    n = len(cfg.distractors)
    present = rng.uniform(size=n) < cfg.distractor_probability
    rgb = rng.uniform(size=(n, 3))
    rgb[:, 0] *= cfg.distractor_max_red
    if cfg.distractor_placement == "towards_camera":
        centre = np.array([min(cube[0], goal[0]), (cube[1] + goal[1]) / 2]) + np.asarray(cfg.distractor_offset_m)
    else:  # "halfway": the paper's words, between the object and the start camera
        centre = (cube + np.asarray(cfg.camera_start_xy)) / 2
    half = np.asarray(cfg.distractor_area_m) / 2
    xy = centre + rng.uniform(-half, half, size=(n, 2))
    cam = np.asarray(cfg.camera_start_xy, dtype=float) if camera_xy is None else np.asarray(camera_xy, dtype=float)
    return Scene(
        cube_xy=cube,
        goal_xy=goal,
        gripper_xy=gripper,
        camera_xy=cam,
        distractor_present=tuple(bool(p) for p in present) if with_distractors else (False,) * n,
        distractor_xy=xy,
        distractor_rgb=rgb,
    )
