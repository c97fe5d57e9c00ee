"""Configuration of the pushing world. Every number of docs/spec.md "World", "Camera" and
"Distractors" is a field here, with its unit in the name or docstring.

Coordinates are MuJoCo world coordinates of the Fetch scene (metres). The robot stands at
low x; the table top is the rectangle x in [1.05, 1.55], y in [0.40, 1.10] at z = 0.40.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math


class ConfigError(ValueError):
    """A configuration value is out of range or inconsistent; the message says what to change."""


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass(frozen=True)
class DistractorShape:
    """One distractor slot. ``size`` follows MuJoCo's convention for ``kind``:
    box = half-extents (x, y, z); cylinder = (radius, half-height); ellipsoid = semi-axes."""

    name: str
    kind: str
    size: tuple[float, ...]


#: docs/spec.md "Distractors": a box 4 x 8 x 20 cm, a cylinder of diameter 8 cm and height 20 cm,
#: an ellipsoid with semi-axes 3 / 5 / 10 cm.
DEFAULT_DISTRACTORS = (
    DistractorShape("box", "box", (0.02, 0.04, 0.10)),
    DistractorShape("cylinder", "cylinder", (0.04, 0.10)),
    DistractorShape("ellipsoid", "ellipsoid", (0.03, 0.05, 0.10)),
)


@dataclass(frozen=True)
class WorldConfig:
    # --- table (the Fetch assets' table0) ---
    table_center_m: tuple[float, float, float] = (1.30, 0.75, 0.20)
    """Centre of the table box (m); its top is at table_center_m[2] + table_half_size_m[2]."""
    table_half_size_m: tuple[float, float, float] = (0.25, 0.35, 0.20)
    """Half extents of the table box (m)."""

    # --- sampling region (docs/spec.md "World") ---
    region_center_xy_m: tuple[float, float] = (1.30, 0.75)
    """Centre of the sampling rectangle on the table (m)."""
    region_size_m: tuple[float, float] = (0.30, 0.40)
    """Full size (x, y) of the sampling rectangle: 30 cm by 40 cm."""
    goal_min_distance_m: float = 0.05
    """Goal sampled with goal_min_distance_m <= |goal - cube| <= goal_max_distance_m."""
    goal_max_distance_m: float = 0.10
    gripper_min_distance_m: float = 0.07
    """Gripper start sampled with gripper_min_distance_m < |gripper - cube| < gripper_max_distance_m."""
    gripper_max_distance_m: float = 0.20

    # --- cube ---
    cube_half_size_m: float = 0.03
    """Half the edge of the cube (6 cm cube)."""
    cube_mass_kg: float = 0.1
    cube_friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    """Sliding, torsional, rolling friction."""
    cube_rgb: tuple[float, float, float] = (0.85, 0.08, 0.08)
    cube_damping: float = 0.01
    """Damping on the cube's free joint (FetchPush's value)."""

    # --- gripper ---
    gripper_step_m: float = 0.05
    """Gripper action (dx, dy) in [-1, 1]^2 is scaled by this per step."""
    gripper_workspace_margin_m: float = 0.10
    """Commanded gripper positions are clipped to the sampling region grown by this on each side."""
    gripper_height_m: float = 0.03
    """Height of the grip point above the table top (the cube's mid-height): the closed
    fingers then clear the table by about 1.2 cm."""

    # --- time ---
    timestep_s: float = 0.002
    substeps: int = 75
    """Physics steps per env step: 75 x 2 ms = 0.15 s, the original's step, brings the grip
    point within 5 mm of any command (max 4.5 mm over 200 random 5 cm moves; 50 substeps
    left 6.2 mm; tests/control/test_world.py checks it)."""
    settle_steps: int = 400
    """Physics steps at reset to bring the arm from its home pose to the sampled start."""

    # --- camera (docs/spec.md "Camera") ---
    camera_start_offset_m: tuple[float, float] = (-0.35, -0.30)
    """Start camera xy relative to the sampling-region centre."""
    camera_height_m: float = 0.23
    """Camera height above the table top (fixed)."""
    camera_pitch_deg: float = 32.0
    """Degrees below horizontal."""
    camera_azimuth_deg: float = 40.6
    """Heading in the xy plane, degrees from +x towards +y. Ours: 40.6 = atan2(0.30, 0.35) aims
    at the region centre; the original's 36 left 7% of 600 cube starts partly out of frame
    here, 40.6 leaves 4.8% of 1000 (results/scene_stats.json)."""
    camera_fovy_deg: float = 55.0
    camera_step_m: float = 0.06
    """Camera action (dx, dy) in [-1, 1]^2 is scaled by this per axis per step."""
    camera_max_travel_m: float = 0.20
    """The camera stays within this distance of its start xy."""
    camera_max_approach_m: float = 0.10
    """...and never comes more than this much closer to the region centre than its start."""

    # --- distractors (docs/spec.md "Distractors") ---
    distractors: tuple[DistractorShape, ...] = DEFAULT_DISTRACTORS
    distractor_probability: float = 0.5
    """Each slot is present independently with this probability (in distractor scenes)."""
    distractor_max_red: float = 0.5
    """Distractor colour is uniform RGB with red <= this (never confusable with the cube)."""
    distractor_placement: str = "towards_camera"
    """'towards_camera': centre = (min(cube_x, goal_x), mean(cube_y, goal_y)) + distractor_offset_m
    (the original code); 'halfway': centre = midpoint of the cube and the start camera (the paper's words)."""
    distractor_offset_m: tuple[float, float] = (-0.10, -0.10)
    """Offset of the placement rectangle's centre from the cube/goal pair (towards the camera)."""
    distractor_area_m: tuple[float, float] = (0.08, 0.16)
    """Full size (x, y) of the placement rectangle."""
    distractors_collide: bool = False
    """Paper task: visual only. True makes them immovable obstacles."""

    # --- rendering ---
    image_size_px: int = 64
    """Policy and detector images are image_size_px x image_size_px RGB."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            values = v if isinstance(v, tuple) else (v,)
            for x in values:
                if isinstance(x, float):
                    _require(math.isfinite(x), f"WorldConfig.{f.name} must be finite, got {v}")
        _require(self.region_size_m[0] > 0 and self.region_size_m[1] > 0, "WorldConfig.region_size_m must be positive")
        _require(
            0 <= self.goal_min_distance_m < self.goal_max_distance_m,
            f"WorldConfig: need 0 <= goal_min_distance_m < goal_max_distance_m, got "
            f"{self.goal_min_distance_m} and {self.goal_max_distance_m}",
        )
        _require(
            0 <= self.gripper_min_distance_m < self.gripper_max_distance_m,
            f"WorldConfig: need 0 <= gripper_min_distance_m < gripper_max_distance_m, got "
            f"{self.gripper_min_distance_m} and {self.gripper_max_distance_m}",
        )
        _require(
            self.goal_min_distance_m < math.hypot(*self.region_size_m),
            "WorldConfig.goal_min_distance_m is larger than the sampling region's diagonal: no goal can be sampled",
        )
        _require(self.cube_half_size_m > 0, "WorldConfig.cube_half_size_m must be > 0")
        _require(self.cube_mass_kg > 0, "WorldConfig.cube_mass_kg must be > 0")
        _require(self.gripper_step_m > 0, "WorldConfig.gripper_step_m must be > 0")
        _require(self.camera_step_m >= 0, "WorldConfig.camera_step_m must be >= 0")
        _require(self.gripper_workspace_margin_m >= 0, "WorldConfig.gripper_workspace_margin_m must be >= 0")
        _require(self.timestep_s > 0, "WorldConfig.timestep_s must be > 0")
        _require(self.substeps >= 1, f"WorldConfig.substeps must be >= 1, got {self.substeps}")
        _require(self.settle_steps >= 1, f"WorldConfig.settle_steps must be >= 1, got {self.settle_steps}")
        _require(0 < self.camera_fovy_deg < 180, f"WorldConfig.camera_fovy_deg must be in (0, 180), got {self.camera_fovy_deg}")
        _require(0 < self.camera_pitch_deg < 90, f"WorldConfig.camera_pitch_deg must be in (0, 90), got {self.camera_pitch_deg}")
        _require(self.camera_height_m > 0, "WorldConfig.camera_height_m must be > 0 (the camera looks down at the table)")
        _require(self.camera_max_travel_m >= 0, "WorldConfig.camera_max_travel_m must be >= 0")
        _require(
            0 <= self.camera_max_approach_m < math.hypot(*self.camera_start_offset_m),
            "WorldConfig.camera_max_approach_m must be >= 0 and smaller than the start camera's distance to the region centre",
        )
        _require(0 <= self.distractor_probability <= 1, f"WorldConfig.distractor_probability must be in [0, 1], got {self.distractor_probability}")
        _require(0 <= self.distractor_max_red <= 1, f"WorldConfig.distractor_max_red must be in [0, 1], got {self.distractor_max_red}")
        _require(
            self.distractor_placement in ("towards_camera", "halfway"),
            f"WorldConfig.distractor_placement must be 'towards_camera' or 'halfway', got {self.distractor_placement!r}",
        )
        _require(self.distractor_area_m[0] >= 0 and self.distractor_area_m[1] >= 0, "WorldConfig.distractor_area_m must be >= 0")
        for d in self.distractors:
            _require(d.kind in ("box", "cylinder", "ellipsoid", "sphere", "capsule"), f"distractor {d.name!r}: unknown kind {d.kind!r}")
            _require(all(s > 0 for s in d.size), f"distractor {d.name!r}: sizes must be > 0, got {d.size}")
        _require(8 <= self.image_size_px <= 1024, f"WorldConfig.image_size_px must be in [8, 1024], got {self.image_size_px}")
        # The workspace must contain the gripper's reachable starts and the table must hold the region.
        tx, ty, _ = self.table_center_m
        hx, hy, _ = self.table_half_size_m
        cx, cy = self.region_center_xy_m
        _require(
            abs(cx - tx) + self.region_size_m[0] / 2 <= hx + 1e-9 and abs(cy - ty) + self.region_size_m[1] / 2 <= hy + 1e-9,
            "WorldConfig: the sampling region must lie on the table top; shrink region_size_m or move region_center_xy_m",
        )

    # --- derived quantities (one place) ---
    @property
    def table_top_z(self) -> float:
        return self.table_center_m[2] + self.table_half_size_m[2]

    @property
    def region_low(self) -> tuple[float, float]:
        return (self.region_center_xy_m[0] - self.region_size_m[0] / 2, self.region_center_xy_m[1] - self.region_size_m[1] / 2)

    @property
    def region_high(self) -> tuple[float, float]:
        return (self.region_center_xy_m[0] + self.region_size_m[0] / 2, self.region_center_xy_m[1] + self.region_size_m[1] / 2)

    @property
    def workspace_low(self) -> tuple[float, float]:
        m = self.gripper_workspace_margin_m
        lo = self.region_low
        return (lo[0] - m, lo[1] - m)

    @property
    def workspace_high(self) -> tuple[float, float]:
        m = self.gripper_workspace_margin_m
        hi = self.region_high
        return (hi[0] + m, hi[1] + m)

    @property
    def camera_start_xy(self) -> tuple[float, float]:
        return (
            self.region_center_xy_m[0] + self.camera_start_offset_m[0],
            self.region_center_xy_m[1] + self.camera_start_offset_m[1],
        )

    @property
    def camera_z(self) -> float:
        return self.table_top_z + self.camera_height_m

    @property
    def cube_z(self) -> float:
        """Height of the cube's centre when it rests on the table."""
        return self.table_top_z + self.cube_half_size_m

    @property
    def gripper_z(self) -> float:
        return self.table_top_z + self.gripper_height_m
