"""The pushing world: physics, the movable camera, rendering and what the camera sees of the cube.

``PushWorld`` knows nothing about rewards, detectors or gymnasium; the env wraps it.
"""

from __future__ import annotations

from dataclasses import dataclass

from control.sim.gl import select_backend

select_backend()  # before the first import of mujoco, which reads MUJOCO_GL once

import mujoco  # noqa: E402
import numpy as np

from control.sim.config import WorldConfig
from control.sim.camera_region import CameraRegion
from control.sim.scene import Scene
from control.sim.model import GRIPPER_QUAT, MARKER_GROUP, PARKED_POS, build_model, gripper_body_pos_for_grip
from perception.boxes import mask_to_box_xyxy
from perception.camera import CameraPose, Intrinsics, pixel_centres, pixel_rays_camera, project

#: Where the cube waits while the arm settles at reset (on the floor, far from everything).
_CUBE_PARKING_XY = (3.0, 3.0)


#: The 8 corners of a box of half-sizes 1 (times geom_size: a box geom's corners in its frame).
_BOX_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


@dataclass(frozen=True)
class CubeView:
    """What the camera sees of the cube at the policy resolution (docs/spec.md "Perception").

    ``amodal_*``: the cube alone (its silhouette inside the image); ``modal_*``: the cube as
    seen through everything else. v = modal / amodal pixels (0 when out of view)."""

    visible_fraction: float
    amodal_box_xyxy: np.ndarray | None
    modal_box_xyxy: np.ndarray | None
    amodal_pixels: int
    modal_pixels: int


def _load_torch_compiler_first() -> None:
    """In a process that has imported torch, load torch's compiler stack (torch._dynamo, and with it triton's
    LLVM) before the first GL context: once Mesa's software renderer (its own LLVM) has been loaded and a closed
    env's renderer torn down, triton's first import crashes the process (seen here: the first torch optimiser,
    which imports torch._dynamo, built after an env was closed and collected). Processes without torch pay
    nothing; one that imports torch only after closing its envs is not covered (import torch first).
    tests/control/test_env.py::test_a_torch_optimiser_after_a_closed_env_does_not_crash."""
    import sys

    if "torch" in sys.modules and "torch._dynamo" not in sys.modules:
        import torch._dynamo  # noqa: F401


class PushWorld:
    """MuJoCo world of docs/spec.md: Fetch arm, table, cube, goal, three distractor slots, camera.

    The model is compiled once; ``reset(scene)`` writes the episode's layout into MjData."""

    def __init__(self, cfg: WorldConfig | None = None):
        self.cfg = cfg or WorldConfig()
        self.model, self.ids = build_model(self.cfg)
        self.data = mujoco.MjData(self.model)
        self.region = CameraRegion.of(self.cfg)
        self.intrinsics = Intrinsics.from_fovy(self.cfg.camera_fovy_deg, self.cfg.image_size_px, self.cfg.image_size_px)
        # Visibility rays: the geom groups policy images show (markers excluded).
        self._ray_groups = np.ones(6, dtype=np.uint8)
        self._ray_groups[MARKER_GROUP] = 0
        self._make_render_state()
        n = self.cfg.image_size_px
        self._pixel_dirs_cam = pixel_rays_camera(pixel_centres(self.intrinsics).reshape(-1, 2), self.intrinsics)
        self._ray_geomid = np.zeros(n * n, dtype=np.int32)
        self._ray_dist = np.zeros(n * n, dtype=np.float64)
        self._home_qpos = self._settle_home()
        self.scene: Scene | None = None

    # ------------------------------------------------------------------ physics
    def _set_gripper_target(self, xy: np.ndarray) -> None:
        target = gripper_body_pos_for_grip(np.array([xy[0], xy[1], self.cfg.gripper_z]))
        self.data.mocap_pos[self.ids.gripper_mocap] = target
        self.data.mocap_quat[self.ids.gripper_mocap] = GRIPPER_QUAT

    def _set_cube(self, xy: np.ndarray, z: float) -> None:
        q, v = self.ids.cube_qpos, self.ids.cube_qvel
        self.data.qpos[q : q + 3] = (xy[0], xy[1], z)
        self.data.qpos[q + 3 : q + 7] = (1.0, 0.0, 0.0, 0.0)
        self.data.qvel[v : v + 6] = 0.0

    def _settle_home(self) -> np.ndarray:
        """Arm joint angles with the grip point at the region centre (computed once)."""
        mujoco.mj_resetData(self.model, self.data)
        self._set_cube(np.array(_CUBE_PARKING_XY), self.cfg.cube_half_size_m)
        self._set_gripper_target(np.array(self.cfg.region_center_xy_m))
        mujoco.mj_step(self.model, self.data, 2 * self.cfg.settle_steps)
        return self.data.qpos[self.ids.arm_qpos].copy()

    def reset(self, scene: Scene) -> None:
        """Lay out ``scene``: arm from its home pose to the gripper start (cube parked out of
        the way while it moves), then cube, goal, distractors and camera. Deterministic."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.ids.arm_qpos] = self._home_qpos
        self._set_cube(np.array(_CUBE_PARKING_XY), self.cfg.cube_half_size_m)
        self._set_gripper_target(scene.gripper_xy)
        mujoco.mj_step(m, d, self.cfg.settle_steps)
        d.qvel[:] = 0.0
        self._set_cube(scene.cube_xy, self.cfg.cube_z)
        d.mocap_pos[self.ids.goal_mocap] = (scene.goal_xy[0], scene.goal_xy[1], self.cfg.table_top_z + 0.001)
        for i, (present, mocap, geom) in enumerate(
            zip(scene.distractor_present, self.ids.distractor_mocap, self.ids.distractor_geom)
        ):
            if present:
                # Centred at the cube's mid-height so the table cuts them (docs/spec.md).
                d.mocap_pos[mocap] = (scene.distractor_xy[i, 0], scene.distractor_xy[i, 1], self.cfg.cube_z)
                m.geom_rgba[geom, :3] = scene.distractor_rgb[i]
            else:
                d.mocap_pos[mocap] = PARKED_POS
        self._set_camera_xy(scene.camera_xy)
        mujoco.mj_forward(m, d)
        self.scene = scene

    def _set_camera_xy(self, xy: np.ndarray) -> None:
        self.data.mocap_pos[self.ids.camera_mocap] = (xy[0], xy[1], self.cfg.camera_z)

    def step(self, gripper_delta_m: np.ndarray, camera_delta_m: np.ndarray) -> None:
        """Command the grip point to its current xy + delta (clipped to the workspace) and the
        camera to its xy + delta (projected onto its allowed region), then integrate one env step."""
        target = np.clip(self.gripper_xy + gripper_delta_m, self.cfg.workspace_low, self.cfg.workspace_high)
        self._set_gripper_target(target)
        self._set_camera_xy(self.region.project(self.camera_xy + camera_delta_m))
        # nstep in one call: the same integration as a Python loop of mj_step (bit for bit), ~4 % cheaper
        mujoco.mj_step(self.model, self.data, self.cfg.substeps)
        mujoco.mj_forward(self.model, self.data)  # positions of the state after the last substep

    def step_physics_only(self, n: int) -> None:
        """Integrate ``n`` substeps without touching commands (the benchmark's baseline)."""
        mujoco.mj_step(self.model, self.data, n)

    # ------------------------------------------------------------------ state
    @property
    def grip_pos(self) -> np.ndarray:
        """World position of the grip point (between the closed fingers)."""
        rot = self.data.xmat[self.ids.gripper_body].reshape(3, 3)
        return self.data.xpos[self.ids.gripper_body] + rot @ np.array([0.02, 0.0, 0.0])

    @property
    def gripper_xy(self) -> np.ndarray:
        return self.grip_pos[:2].copy()

    @property
    def cube_pos(self) -> np.ndarray:
        return self.data.xpos[self.ids.cube_body].copy()

    @property
    def cube_xy(self) -> np.ndarray:
        return self.data.xpos[self.ids.cube_body][:2].copy()

    @property
    def camera_xy(self) -> np.ndarray:
        return self.data.mocap_pos[self.ids.camera_mocap][:2].copy()

    def camera_pose(self) -> CameraPose:
        cam = self.ids.policy_camera
        return CameraPose(position=self.data.cam_xpos[cam].copy(), rotation=self.data.cam_xmat[cam].reshape(3, 3).copy())

    # ------------------------------------------------------------------ rendering
    def _renderer(self, height: int, width: int) -> mujoco.Renderer:
        key = (height, width)
        if key not in self._renderers:
            _load_torch_compiler_first()
            self._renderers[key] = mujoco.Renderer(self.model, height, width)
        return self._renderers[key]

    def render_rgb(self, size: int | None = None) -> np.ndarray:
        """Policy view from the camera: uint8 (H, W, 3), rows top to bottom, markers hidden."""
        n = size or self.cfg.image_size_px
        r = self._renderer(n, n)
        r.update_scene(self.data, camera=self.ids.policy_camera, scene_option=self._policy_option)
        return r.render()

    def render_segmentation(self, size: int | None = None) -> np.ndarray:
        """(H, W) int32 geom id seen at each pixel from the camera (-1: none / not a geom)."""
        n = size or self.cfg.image_size_px
        r = self._renderer(n, n)
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=self.ids.policy_camera, scene_option=self._policy_option)
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != mujoco.mjtObj.mjOBJ_GEOM] = -1
        return ids

    def render_overview(self, height: int = 240, width: int = 320) -> np.ndarray:
        """A larger view of the table showing the camera and the goal markers."""
        r = self._renderer(height, width)
        r.update_scene(self.data, camera=self.ids.overview_camera, scene_option=self._overview_option)
        return r.render()

    def project_to_overview(self, points_world: np.ndarray, height: int = 240, width: int = 320) -> np.ndarray:
        """Pixel (u, v) of world points in ``render_overview(height, width)`` (drawing on overviews)."""
        cam = self.ids.overview_camera
        pose = CameraPose(position=self.data.cam_xpos[cam].copy(), rotation=self.data.cam_xmat[cam].reshape(3, 3).copy())
        intr = Intrinsics.from_fovy(float(self.model.cam_fovy[cam]), width, height)
        return project(np.asarray(points_world, dtype=float).reshape(-1, 3), pose, intr)

    # ------------------------------------------------------------------ what the camera sees
    def cube_amodal_mask(self, pose: CameraPose | None = None, every_pixel: bool = False) -> np.ndarray:
        """Pixels whose centre ray meets the cube, ignoring everything else (exact, by ray-box
        intersection in the cube's frame: the cube's silhouette inside the image). Only the pixels inside
        the box of the cube's projected corners (+1 px) are tested, since the silhouette lies inside it;
        ``every_pixel`` tests them all (the reference the tests compare with), as does a corner behind
        the camera."""
        pose = pose or self.camera_pose()
        n = self.cfg.image_size_px
        g = self.ids.cube_geom
        rot = self.data.geom_xmat[g].reshape(3, 3)
        h = self.model.geom_size[g]
        mask = np.zeros(n * n, dtype=bool)
        idx = None
        if not every_pixel:
            uv = project(self.data.geom_xpos[g] + (_BOX_CORNERS * h) @ rot.T, pose, self.intrinsics)
            if np.all(np.isfinite(uv)):
                c0, r0 = np.maximum(np.floor(uv.min(axis=0) - 0.5).astype(int) - 1, 0)
                c1, r1 = np.minimum(np.ceil(uv.max(axis=0) - 0.5).astype(int) + 1, n - 1)
                if c0 > c1 or r0 > r1:
                    return mask.reshape(n, n)  # entirely outside the image
                idx = (np.arange(r0, r1 + 1)[:, None] * n + np.arange(c0, c1 + 1)[None]).ravel()
        dirs_cam = self._pixel_dirs_cam if idx is None else self._pixel_dirs_cam[idx]
        origin = (pose.position - self.data.geom_xpos[g]) @ rot
        dirs = dirs_cam @ (pose.rotation.T @ rot)  # world dirs expressed in the cube frame
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-h - origin) / dirs
            t2 = (h - origin) / dirs
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = tmax >= np.maximum(tmin, 0.0)
        if idx is None:
            return hit.reshape(n, n)
        mask[idx] = hit
        return mask.reshape(n, n)

    def cube_view(self) -> CubeView:
        """Visible fraction and boxes of the cube from the camera, by casting the amodal pixels'
        rays into the scene (``mj_multiRay``): a pixel is modal when its first hit is the cube.
        Agrees with the segmentation render (tests/control/test_world.py) at a fraction of
        the cost of a second render."""
        pose = self.camera_pose()
        amodal = self.cube_amodal_mask(pose)
        flat = np.flatnonzero(amodal.ravel())
        n_amodal = int(flat.size)
        if n_amodal == 0:
            return CubeView(0.0, None, None, 0, 0)
        dirs = np.ascontiguousarray(self._pixel_dirs_cam[flat] @ pose.rotation.T)
        geomid = self._ray_geomid[:n_amodal]
        dist = self._ray_dist[:n_amodal]
        mujoco.mj_multiRay(self.model, self.data, pose.position, dirs.ravel(), self._ray_groups, 1, -1,
                           geomid, dist, None, n_amodal, 1e3)
        modal = np.zeros(amodal.size, dtype=bool)
        modal[flat[geomid == self.ids.cube_geom]] = True
        modal = modal.reshape(amodal.shape)
        n_modal = int(modal.sum())
        return CubeView(
            visible_fraction=n_modal / n_amodal,
            amodal_box_xyxy=mask_to_box_xyxy(amodal),
            modal_box_xyxy=mask_to_box_xyxy(modal),
            amodal_pixels=n_amodal,
            modal_pixels=n_modal,
        )

    def cube_view_from_segmentation(self) -> CubeView:
        """The same quantities from a segmentation render (the reference the rays are tested against)."""
        amodal = self.cube_amodal_mask()
        modal = (self.render_segmentation() == self.ids.cube_geom)
        n_amodal, n_modal = int(amodal.sum()), int(modal.sum())
        return CubeView(
            visible_fraction=(n_modal / n_amodal) if n_amodal else 0.0,
            amodal_box_xyxy=mask_to_box_xyxy(amodal),
            modal_box_xyxy=mask_to_box_xyxy(modal),
            amodal_pixels=n_amodal,
            modal_pixels=n_modal,
        )

    # ------------------------------------------------------------------ pickling
    def _make_render_state(self) -> None:
        self._policy_option = mujoco.MjvOption()
        self._policy_option.geomgroup[MARKER_GROUP] = 0
        self._overview_option = mujoco.MjvOption()
        self._overview_option.geomgroup[MARKER_GROUP] = 1
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def __getstate__(self) -> dict:
        # GL contexts and render options do not pickle; they are rebuilt on unpickling.
        return {k: v for k, v in self.__dict__.items() if k not in ("_renderers", "_policy_option", "_overview_option")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_render_state()

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
