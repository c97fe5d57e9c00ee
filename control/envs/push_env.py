"""The gymnasium goal env of the paper: push the cube to the goal while moving the camera.

Data flow of one step: action -> PushWorld.step (hand and camera) -> render the 64x64 camera
image -> the injected detector sees it -> the box centre is lifted to the table plane ->
the estimate ô of the cube xy enters the observation. ``achieved_goal`` is the TRUE cube
xy; object-centric features (h - ô, g - ô) are the agent's business (docs/design.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from control.camera import CAMERA_POLICIES, CameraPolicy
from control.sim import ConfigError, WorldConfig, sample_scene
from perception.boxes import box_centre
from perception.camera import lift_to_plane
from perception.detector import Detection, Detector, Frame, SimulatedDetector

#: The camera modes' values (control.camera.CameraPolicy): ('static', 'active', 'random').
CAMERA_MODES = CAMERA_POLICIES

#: Layout of the ``observation`` vector (PushEnvConfig.memory 'age' or 'filter' appends MEMORY_FIELDS).
OBSERVATION_FIELDS = ("gripper_x", "gripper_y", "cube_est_x", "cube_est_y", "camera_x", "camera_y", "detected")
MEMORY_FIELDS = ("estimate_age",)
#: PushEnvConfig.memory's choices.
MEMORY_CHOICES = ("none", "age", "filter")


def observation_fields(memory: str = "none") -> tuple[str, ...]:
    """The ``observation`` vector's fields for PushEnvConfig.memory."""
    return OBSERVATION_FIELDS + (MEMORY_FIELDS if memory != "none" else ())


def privileged_fields(n_distractor_slots: int) -> tuple[str, ...]:
    """Layout of the ``privileged`` observation (simulator truth for an asymmetric critic): true
    gripper and cube xy, the estimate ô, the camera xy, (present, x, y) per distractor slot, the
    visible fraction, the steps since the last detection (/ max_episode_steps, 1 before the first)
    and whether this step detected the cube."""
    slots = tuple(f"distractor{i}_{k}" for i in range(n_distractor_slots) for k in ("present", "x", "y"))
    return ("gripper_x", "gripper_y", "cube_x", "cube_y", "cube_est_x", "cube_est_y", "camera_x", "camera_y",
            *slots, "visible_fraction", "steps_since_detection", "detected")


@dataclass(frozen=True)
class PushEnvConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    with_distractors: bool = False
    """Distractor scenes (each slot present with world.distractor_probability) or none."""
    state_only: bool = False
    """The learner's proof setting: the TRUE cube xy is observed as ô and no image is rendered
    (the observation has no 'image' key)."""
    privileged_state: bool = False
    """Add the ``privileged`` observation (simulator truth, see privileged_fields) for an asymmetric
    critic; the policy never reads it."""
    camera_mode: CameraPolicy = CameraPolicy.ACTIVE
    """control.camera.CameraPolicy, or its value: STATIC ('static'): camera action ignored (zero);
    ACTIVE ('active'): executed as given; RANDOM ('random'): the executed camera action is uniform in
    [-1, 1]^2 whatever the agent outputs. Stored as the enum (a str: JSON writes 'active')."""
    memory: str = "none"
    """What the observation keeps of the cube between detections. 'none' (the paper): the last detected estimate
    ô, held unchanged while the cube is missed, and no word of how old it is. 'age': the same ô, and its age
    appended as the field 'estimate_age' (steps since the detection that set it / max_episode_steps; 1 before the
    first). 'filter': the age, and a missed step moves the held ô where the gripper's move ran into it (pushed on
    along the move, `_pushed`), so the estimate follows a push it cannot see."""
    memory_contact_m: float = 0.035
    memory_push_gain: float = 2.25
    """With memory='filter': the gripper-to-cube xy distance at contact, and how far a pushed cube moves per metre
    of the gripper's move after contact (it slides ahead). Chosen by benchmarks/estimate_filter.py: of the settings
    it tries, the smallest one-step error of a held estimate against the true cube (docs/experiments.md,
    "The estimate's memory")."""
    render_images: bool = True
    """False: nothing is rendered and the ``image`` observation is black (zeros), for a stage where nothing reads the
    image: an agent whose actor runs without it (AgentConfig.skip_idle_encoder) and whose critic is privileged, and
    a detector that reads none (the simulated one; another is refused). `control.experiments.curriculum.build_stage`
    sets it there: the same episodes, ~2x faster collection (docs/experiments.md, "Cheaper cells")."""
    max_episode_steps: int = 20
    """Time-out: truncation, not termination (bootstrap)."""
    success_radius_m: float = 0.02
    """Success when the TRUE cube xy is within this of the goal; the episode terminates."""
    step_reward: float = -1.0
    """Reward of every step that does not reach the goal (0 on the step that does)."""
    visibility_reward: float = 0.0
    """Added on every step where the detector detects the cube; the paper's option is 0.25
    (training only)."""
    estimate_reward: float = 0.0
    """Ours, an information reward: added on every step, this x how much the step brought the estimate ô closer to
    the true cube, in metres (``info['estimate_gain']`` = error before the step - error after it). Shaping on the
    potential -|ô - cube| (Ng, Harada & Russell 1999): a look that finds a hidden cube, or a memory that follows a
    pushed one, is paid at once, a stale estimate's growing error costs, and over an episode the terms add up to
    the first error minus the last, so looking away and back again earns nothing. 0: none, the paper (training
    only)."""
    lift_plane_height_m: float = 0.03
    """Box centres are lifted to the plane this high above the table top. Ours: the cube's
    mid-height. docs/spec.md's 4 cm (1 cm above the centre, the original) biases every estimate
    towards the camera here: median error 25 mm vs 4.7 mm at 3 cm for fully visible cubes
    (pipelines/scene_demo.py reports it)."""

    def __post_init__(self) -> None:
        if not isinstance(self.world, WorldConfig):
            raise ConfigError("world must be a WorldConfig")
        object.__setattr__(self, "camera_mode",
                           CameraPolicy.parse(self.camera_mode, name="camera_mode", error=ConfigError))
        if self.max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.memory not in MEMORY_CHOICES:
            raise ConfigError(f"memory must be one of {MEMORY_CHOICES}, got {self.memory!r}")
        if not (self.memory_contact_m > 0 and self.memory_push_gain >= 0):
            raise ConfigError(f"memory_contact_m must be > 0 and memory_push_gain >= 0, got {self.memory_contact_m}, "
                              f"{self.memory_push_gain}")
        if not self.success_radius_m > 0:
            raise ConfigError(f"success_radius_m must be > 0, got {self.success_radius_m}")
        if not all(np.isfinite(v) for v in (self.step_reward, self.visibility_reward, self.estimate_reward)):
            raise ConfigError("step_reward, visibility_reward and estimate_reward must be finite")
        if not 0 <= self.lift_plane_height_m < self.world.camera_height_m:
            raise ConfigError(
                f"lift_plane_height_m must be in [0, camera height {self.world.camera_height_m}), got {self.lift_plane_height_m}"
            )


def _config_from_kwargs(config: PushEnvConfig | None, overrides: Mapping[str, Any]) -> PushEnvConfig:
    config = config or PushEnvConfig()
    env_fields = {f.name for f in fields(PushEnvConfig)}
    world_fields = {f.name for f in fields(WorldConfig)}
    env_kw = {k: v for k, v in overrides.items() if k in env_fields}
    world_kw = {k: v for k, v in overrides.items() if k in world_fields and k not in env_fields}
    unknown = set(overrides) - env_fields - world_fields
    if unknown:
        raise ConfigError(
            f"unknown option(s) {sorted(unknown)}; env options: {sorted(env_fields)}; world options: {sorted(world_fields)}"
        )
    if world_kw:
        env_kw["world"] = replace(env_kw.get("world", config.world), **world_kw)
    return replace(config, **env_kw)


class OccludedPushEnv(gym.Env):
    """GoalEnv contract (Gymnasium-Robotics): Dict observation with ``observation``,
    ``achieved_goal``, ``desired_goal`` (+ ``image``), vectorised ``compute_reward``,
    ``compute_terminated`` and ``compute_truncated`` consistent with ``step``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: PushEnvConfig | None = None, detector: Detector | None = None,
                 render_mode: str | None = None, **overrides: Any):
        self.config = _config_from_kwargs(config, overrides)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if detector is not None and not isinstance(detector, Detector):
            raise TypeError("detector must have reset(rng) and detect(frame) -> Detection (perception.detector.Detector)")
        self.render_mode = render_mode
        step_s = self.config.world.substeps * self.config.world.timestep_s
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / step_s))}
        self.detector: Detector = detector if detector is not None else SimulatedDetector()
        if not self.config.render_images and not isinstance(self.detector, SimulatedDetector):
            raise ConfigError(f"render_images=False gives the detector black images; {type(self.detector).__name__} "
                              f"reads them: render them (the default), or use the SimulatedDetector")
        from control.sim.world import PushWorld  # mujoco (and the GL backend) on first use only

        self.world = PushWorld(self.config.world)
        w = self.config.world
        n = w.image_size_px
        self._table_low, self._table_high = self._table_bounds()
        travel = w.camera_max_travel_m
        cam_lo, cam_hi = np.asarray(w.camera_start_xy) - travel, np.asarray(w.camera_start_xy) + travel
        self.observation_fields = observation_fields(self.config.memory)
        memory = [0.0] * (len(self.observation_fields) - len(OBSERVATION_FIELDS))
        obs_low = np.array([*w.workspace_low, *self._table_low, *cam_lo, 0.0, *memory], dtype=np.float32)
        obs_high = np.array([*w.workspace_high, *self._table_high, *cam_hi, 1.0, *[1.0 for _ in memory]],
                            dtype=np.float32)
        # The cube can be pushed off the table edge; 0.5 m around the table bounds where it can land.
        goal_low, goal_high = (self._table_low - 0.5).astype(np.float32), (self._table_high + 0.5).astype(np.float32)
        obs_spaces = {
            "observation": spaces.Box(obs_low, obs_high, dtype=np.float32),
            "image": spaces.Box(0, 255, shape=(n, n, 3), dtype=np.uint8),
            "achieved_goal": spaces.Box(goal_low, goal_high, dtype=np.float32),
            "desired_goal": spaces.Box(goal_low, goal_high, dtype=np.float32),
        }
        if self.config.state_only:
            del obs_spaces["image"]
        if self.config.privileged_state:
            self.privileged_fields = privileged_fields(len(w.distractors))
            obs_spaces["privileged"] = spaces.Box(-np.inf, np.inf, shape=(len(self.privileged_fields),), dtype=np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._steps = 0
        self._estimate: np.ndarray | None = None
        self._since_detection = self.config.max_episode_steps
        self._last_gripper = np.zeros(2)
        self._last_info: dict[str, Any] = {}
        self._estimate_error: float | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scene = sample_scene(self.np_random, self.config.world, self.config.with_distractors)
        if options and "scene" in options:  # a constructed scene (tests, demos)
            scene = options["scene"]
        self.world.reset(scene)
        self.detector.reset(self.np_random)
        self._steps = 0
        self._estimate = None
        self._since_detection = self.config.max_episode_steps
        self._last_gripper = self.world.gripper_xy.copy()
        self._estimate_error = None
        obs, info = self._observe(np.zeros(2))
        return obs, info

    def step(self, action):
        a = self._validate_action(action)
        if self.config.camera_mode is CameraPolicy.STATIC:
            cam = np.zeros(2)
        elif self.config.camera_mode is CameraPolicy.RANDOM:
            cam = self.np_random.uniform(-1.0, 1.0, size=2)
        else:
            cam = a[2:]
        w = self.config.world
        self.world.step(a[:2] * w.gripper_step_m, cam * w.camera_step_m)
        self._steps += 1
        obs, info = self._observe(cam)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        terminated = bool(self.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info))
        truncated = (not terminated) and self._steps >= self.config.max_episode_steps
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self.world.render_overview()
        return None

    def close(self):
        self.world.close()

    # ------------------------------------------------------------------ goal-env functions
    def _distance(self, achieved_goal, desired_goal) -> np.ndarray:
        return np.linalg.norm(np.asarray(achieved_goal, dtype=np.float64) - np.asarray(desired_goal, dtype=np.float64), axis=-1)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """step_reward unless within success_radius_m (then 0), plus visibility_reward where
        ``info['detected']`` and estimate_reward x ``info['estimate_gain']``. Batched: goals (..., 2) and info a dict
        of arrays or a sequence of dicts."""
        success = self._distance(achieved_goal, desired_goal) < self.config.success_radius_m
        reward = np.where(success, 0.0, self.config.step_reward)
        if self.config.visibility_reward:
            reward = reward + self.config.visibility_reward * _info_field(info, "detected", np.shape(success))
        if self.config.estimate_reward:
            reward = reward + self.config.estimate_reward * _info_field(info, "estimate_gain", np.shape(success))
        return reward

    @property
    def reward_info_keys(self) -> tuple[str, ...]:
        """The info fields compute_reward reads (HER relabelling stores them with each step)."""
        return (("detected",) if self.config.visibility_reward else ()) + \
               (("estimate_gain",) if self.config.estimate_reward else ())

    def reward_range_per_episode(self) -> tuple[float, float]:
        """Bounds on what the estimate_reward terms can add to a return: their telescoping sum lies within +- the
        table's diagonal (the estimate and the cube both lie on it) x estimate_reward. (visibility_reward's
        bound depends on the discount: build_stage adds it to the TD clip.)"""
        low, high = self._table_bounds()
        reach = abs(self.config.estimate_reward) * float(np.linalg.norm(high - low))
        return -reach, reach

    def compute_terminated(self, achieved_goal, desired_goal, info) -> np.ndarray | bool:
        return self._distance(achieved_goal, desired_goal) < self.config.success_radius_m

    def compute_truncated(self, achieved_goal, desired_goal, info) -> np.ndarray | bool:
        """Time-outs depend on the step count, not on goals: never from goals alone."""
        return np.zeros(np.shape(self._distance(achieved_goal, desired_goal)), dtype=bool)

    # ------------------------------------------------------------------ internals
    def _table_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.config.world
        centre, half = np.asarray(w.table_center_m[:2]), np.asarray(w.table_half_size_m[:2])
        return centre - half, centre + half

    def _validate_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(
                f"action must have shape (4,) = gripper (dx, dy), camera (dx, dy) in [-1, 1]; got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a.tolist()}; check the policy's outputs")
        return np.clip(a, -1.0, 1.0)

    def _observe(self, executed_camera_action: np.ndarray):
        world, cfg = self.world, self.config
        view = world.cube_view()
        if cfg.state_only:
            image, det = None, Detection(True, None, 1.0)
            self._estimate, detected = world.cube_xy, True
        else:
            n = cfg.world.image_size_px
            image = world.render_rgb() if cfg.render_images else np.zeros((n, n, 3), np.uint8)
            det = self.detector.detect(Frame(image, view.amodal_box_xyxy, view.visible_fraction))
            detected = False
        if not cfg.state_only and det.detected and det.box_xyxy is not None:
            point = lift_to_plane(box_centre(det.box_xyxy), world.camera_pose(), world.intrinsics,
                                  cfg.world.table_top_z + cfg.lift_plane_height_m)
            if np.all(np.isfinite(point)):
                # A lifted point off the table is certainly wrong about where the cube is:
                # keep the estimate on the table top.
                self._estimate = np.clip(point[:2], self._table_low, self._table_high)
                detected = True
        gripper = world.gripper_xy
        T = cfg.max_episode_steps
        if cfg.memory == "filter" and not detected and self._since_detection < T:
            self._estimate = self._pushed(self._estimate, gripper)
        if self._estimate is None:  # nothing detected yet this episode: the gripper xy (docs/spec.md)
            self._estimate = gripper.copy()
        self._since_detection = 0 if detected else min(self._since_detection + 1, T)
        self._last_gripper = gripper.copy()
        cube = world.cube_xy
        goal = np.asarray(world.scene.goal_xy)
        memory = [self._since_detection / T] if cfg.memory != "none" else []
        obs = {
            "observation": np.array([*gripper, *self._estimate, *world.camera_xy, float(detected), *memory],
                                    dtype=np.float32),
            "image": image,
            "achieved_goal": cube.astype(np.float32),
            "desired_goal": goal.astype(np.float32),
        }
        if cfg.state_only:
            del obs["image"]
        if cfg.privileged_state:
            scene = world.scene
            slots = [v for present, xy in zip(scene.distractor_present, scene.distractor_xy)
                     for v in ((1.0, *xy) if present else (0.0, 0.0, 0.0))]
            obs["privileged"] = np.array([*gripper, *cube, *self._estimate, *world.camera_xy, *slots,
                                          view.visible_fraction, self._since_detection / T, float(detected)],
                                         dtype=np.float32)
        error = float(np.linalg.norm(self._estimate - cube))
        gain, self._estimate_error = (0.0 if self._estimate_error is None else self._estimate_error - error), error
        info = {
            "is_success": bool(np.linalg.norm(cube - goal) < cfg.success_radius_m),
            "estimate_gain": gain,
            "visible_fraction": float(view.visible_fraction),
            "detected": detected,
            "cube_xy": cube,
            "executed_camera_action": np.asarray(executed_camera_action, dtype=np.float64),
            "detection_score": float(det.score),
        }
        return obs, info


    def _pushed(self, estimate: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """memory='filter': a held estimate that the gripper's last move (from ``_last_gripper`` to ``gripper``)
        ran into, pushed on along that move: contact where the moving gripper first comes within
        memory_contact_m of it, then memory_push_gain x the rest of the move (a pushed cube slides ahead of the
        gripper). An estimate the move does not reach stays where it is."""
        move = gripper - self._last_gripper
        length = float(np.linalg.norm(move))
        if length < 1e-9:
            return estimate
        ahead = move / length
        along = float((estimate - self._last_gripper) @ ahead)
        aside2 = float(np.sum((estimate - self._last_gripper) ** 2)) - along * along
        r = self.config.memory_contact_m
        if along < 0 or aside2 >= r * r:
            return estimate
        contact = max(along - float(np.sqrt(r * r - aside2)), 0.0)
        if contact >= length:
            return estimate
        return estimate + self.config.memory_push_gain * (length - contact) * ahead


def _info_field(info, key: str, shape: tuple) -> np.ndarray:
    """``info[key]`` from a single info dict, a dict of arrays, or a sequence of dicts."""
    if isinstance(info, Mapping):
        if key not in info:
            raise KeyError(f"compute_reward needs info['{key}'] when its reward term is on; pass the step's info")
        value = np.asarray(info[key], dtype=np.float64)
    elif isinstance(info, (Sequence, np.ndarray)):
        try:
            value = np.array([i[key] for i in info], dtype=np.float64)
        except (KeyError, TypeError):
            raise KeyError(f"compute_reward needs '{key}' in every info when its reward term is on") from None
    else:
        raise TypeError(f"info must be a dict or a sequence of dicts, got {type(info).__name__}")
    return np.broadcast_to(value, shape)
