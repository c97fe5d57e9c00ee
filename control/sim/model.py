"""Build the MuJoCo model of the occluded-pushing world with ``mujoco.MjSpec``.

The robot, its meshes and materials come unchanged from the Fetch assets shipped inside
the ``gymnasium-robotics`` package (MIT licence); this module only edits the spec:

- the base is fixed where FetchPush places it (its three base slide joints removed);
- torso, head and finger joints are removed: fingers rigidly closed, as in FetchPush pushing;
- the gripper is driven by a mocap weld whose relative pose is the identity, so the mocap
  pose *is* the gripper-link pose (the assets' weld relies on qpos0 and their mocap has
  visible helper geoms, both dropped);
- a table, a 6 cm cube on a free joint, three distractor slots (mocap bodies), the movable
  camera ``camera`` (a mocap body), an ``overview`` camera, and markers for the goal and the camera that live
  in geom group ``MARKER_GROUP`` which policy images and visibility rays never see.

Per-episode changes (positions, colours, presence) are writes into ``MjData``/``MjModel``
arrays: the model is compiled once per world.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path

from control.sim.gl import select_backend

select_backend()  # before the first import of mujoco, which reads MUJOCO_GL once

import mujoco  # noqa: E402
import numpy as np

from control.sim.config import WorldConfig

#: Geom group of the goal and camera markers: drawn in overviews only.
MARKER_GROUP = 4

#: FetchPush puts the base at its body position plus these slide joint values.
_FETCH_BASE_OFFSET = (0.405, 0.48, 0.0)

#: The gripper's orientation in FetchPush: its x axis pointing down.
GRIPPER_QUAT = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)

#: Grip point (site robot0:grip) in the gripper-link frame.
_GRIP_OFFSET_LOCAL = np.array([0.02, 0.0, 0.0])

_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}

#: Where absent distractors are parked: far below the floor, out of every view and ray.
PARKED_POS = (0.0, 0.0, -10.0)


def fetch_assets_dir() -> Path:
    """The gymnasium-robotics assets folder, found without importing the package (its
    import registers dozens of envs and prints warnings)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "gymnasium-robotics is not installed; it ships the Fetch robot assets. Run `make setup` "
            "(or `pip install gymnasium-robotics`)."
        )
    assets = Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets"
    if not (assets / "fetch" / "robot.xml").exists():
        raise FileNotFoundError(f"Fetch assets not found under {assets}; reinstall gymnasium-robotics.")
    return assets


@dataclass(frozen=True)
class SceneIds:
    """Indices into the compiled model that the world reads or writes every step."""

    cube_body: int
    cube_geom: int
    cube_qpos: int  # first qpos index of the cube's free joint
    cube_qvel: int
    gripper_mocap: int
    gripper_body: int
    goal_mocap: int
    camera_mocap: int
    policy_camera: int
    overview_camera: int
    distractor_mocap: tuple[int, ...]
    distractor_geom: tuple[int, ...]
    arm_qpos: np.ndarray  # qpos indices of the arm joints


def gripper_body_pos_for_grip(grip_pos: np.ndarray) -> np.ndarray:
    """Gripper-link position that puts the grip point at ``grip_pos`` (fixed orientation)."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array(GRIPPER_QUAT))
    return np.asarray(grip_pos, dtype=float) - rot.reshape(3, 3) @ _GRIP_OFFSET_LOCAL


def camera_quat(pitch_deg: float, azimuth_deg: float) -> np.ndarray:
    """MuJoCo camera quaternion looking along azimuth, pitch degrees below horizontal.

    A MuJoCo camera looks along its -z axis with +y up in the image."""
    p, a = math.radians(pitch_deg), math.radians(azimuth_deg)
    forward = np.array([math.cos(p) * math.cos(a), math.cos(p) * math.sin(a), -math.sin(p)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    mat = np.stack([right, up, -forward], axis=1)  # columns: camera x, y, z in world
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def _remove_joints(spec: mujoco.MjSpec, names: list[str]) -> None:
    for name in names:
        joint = spec.joint(name)
        if joint is not None:
            spec.delete(joint)


def build_spec(cfg: WorldConfig) -> mujoco.MjSpec:
    assets = fetch_assets_dir()
    xml = f"""
<mujoco model="occluded_push">
  <compiler angle="radian" meshdir="{assets / 'stls' / 'fetch'}" texturedir="{assets / 'textures'}"/>
  <option timestep="{cfg.timestep_s}"><flag warmstart="enable"/></option>
  <include file="{assets / 'fetch' / 'shared.xml'}"/>
  <worldbody>
    <include file="{assets / 'fetch' / 'robot.xml'}"/>
  </worldbody>
</mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)

    # --- robot: fixed base, closed rigid fingers, identity mocap weld ---
    _remove_joints(spec, ["robot0:slide0", "robot0:slide1", "robot0:slide2"])
    base = spec.body("robot0:base_link")
    base.pos = np.array(base.pos) + np.array(_FETCH_BASE_OFFSET)
    _remove_joints(
        spec,
        [
            "robot0:torso_lift_joint",
            "robot0:head_pan_joint",
            "robot0:head_tilt_joint",
            "robot0:r_gripper_finger_joint",
            "robot0:l_gripper_finger_joint",
        ],
    )
    mocap = spec.body("robot0:mocap")
    for geom in list(mocap.geoms):
        spec.delete(geom)
    for eq in list(spec.equalities):
        spec.delete(eq)
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1="robot0:mocap",
        name2="robot0:gripper_link",
        data=np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1.0, 0.0]),  # anchor, relpose = identity, torquescale, (unused)
        solref=[0.02, 1.0],
        solimp=[0.9, 0.95, 0.001, 0.5, 2.0],
    )

    # --- visual settings tuned for software GL (docs/spec.md; docs/design.md, machine facts) ---
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 0
    spec.visual.global_.offwidth = max(640, cfg.image_size_px)
    spec.visual.global_.offheight = max(480, cfg.image_size_px)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.visual.map.znear = 0.01

    world = spec.worldbody
    world.add_light(
        name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=0, pos=[1.3, 0.75, 4.0], dir=[0, 0, -1],
        ambient=[0.2, 0.2, 0.2], diffuse=[0.6, 0.6, 0.6], specular=[0.2, 0.2, 0.2],
    )
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=[0.8, 0.75, 0], size=[2, 2, 1],
                   material="floor_mat")

    # --- table with a wood-looking top ---
    spec.add_texture(name="wood", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
                     rgb1=[0.62, 0.45, 0.28], rgb2=[0.48, 0.33, 0.19], mark=mujoco.mjtMark.mjMARK_RANDOM,
                     random=0.25, width=128, height=128)
    spec.add_material(name="wood_mat", textures=["", "wood"], texrepeat=[4, 4], specular=0.1, shininess=0.2)
    table = world.add_body(name="table", pos=list(cfg.table_center_m))
    table.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(cfg.table_half_size_m),
                   material="wood_mat", mass=2000)

    # --- cube ---
    h = cfg.cube_half_size_m
    cube = world.add_body(name="cube", pos=[*cfg.region_center_xy_m, cfg.cube_z])
    cube.add_joint(name="cube", type=mujoco.mjtJoint.mjJNT_FREE, damping=[cfg.cube_damping])
    cube.add_geom(name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, h], mass=cfg.cube_mass_kg,
                  friction=list(cfg.cube_friction), rgba=[*cfg.cube_rgb, 1.0], condim=3)

    # --- distractor slots (mocap: placed kinematically, visual-only unless they collide) ---
    for d in cfg.distractors:
        body = world.add_body(name=f"distractor_{d.name}", mocap=True, pos=list(PARKED_POS))
        size = list(d.size) + [0.0] * (3 - len(d.size))
        collide = 1 if cfg.distractors_collide else 0
        body.add_geom(name=f"distractor_{d.name}", type=_GEOM_TYPES[d.kind], size=size,
                      rgba=[0.2, 0.5, 0.8, 1.0], contype=collide, conaffinity=collide)

    # --- goal marker and camera marker: overview only ---
    goal = world.add_body(name="goal_marker", mocap=True, pos=list(PARKED_POS))
    goal.add_geom(name="goal_marker", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.02, 0.002, 0],
                  rgba=[0.1, 0.9, 0.1, 0.8], contype=0, conaffinity=0, group=MARKER_GROUP)
    # The camera: a mocap body carrying the camera and its marker, so moving the camera is a
    # write to data.mocap_pos (the model stays untouched and pickles as compiled).
    quat = camera_quat(cfg.camera_pitch_deg, cfg.camera_azimuth_deg)
    rig = world.add_body(name="camera", mocap=True, pos=[*cfg.camera_start_xy, cfg.camera_z], quat=quat)
    rig.add_camera(name="camera", pos=[0, 0, 0], fovy=cfg.camera_fovy_deg)
    rig.add_geom(name="camera_marker", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.018, 0.018, 0.025],
                 pos=[0, 0, 0.03], rgba=[0.1, 0.1, 0.1, 1.0], contype=0, conaffinity=0, group=MARKER_GROUP)
    rig.add_geom(name="camera_marker_lens", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.012, 0.006, 0],
                 pos=[0, 0, 0.0], rgba=[0.95, 0.85, 0.1, 1.0], contype=0, conaffinity=0, group=MARKER_GROUP)

    # --- overview camera ---
    cx, cy = cfg.region_center_xy_m
    world.add_camera(name="overview", pos=[cx + 0.05, cy - 1.0, cfg.table_top_z + 0.85],
                     quat=camera_quat(40.0, 95.0), fovy=45.0)
    return spec


def build_model(cfg: WorldConfig) -> tuple[mujoco.MjModel, SceneIds]:
    spec = build_spec(cfg)
    model = spec.compile()

    def body(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    def geom(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def camera(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)

    cube_joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "cube")
    arm_joints = [j for j in range(model.njnt) if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("robot0:")]
    ids = SceneIds(
        cube_body=body("cube"),
        cube_geom=geom("cube"),
        cube_qpos=int(model.jnt_qposadr[cube_joint]),
        cube_qvel=int(model.jnt_dofadr[cube_joint]),
        gripper_mocap=int(model.body_mocapid[body("robot0:mocap")]),
        gripper_body=body("robot0:gripper_link"),
        goal_mocap=int(model.body_mocapid[body("goal_marker")]),
        camera_mocap=int(model.body_mocapid[body("camera")]),
        policy_camera=camera("camera"),
        overview_camera=camera("overview"),
        distractor_mocap=tuple(int(model.body_mocapid[body(f"distractor_{d.name}")]) for d in cfg.distractors),
        distractor_geom=tuple(geom(f"distractor_{d.name}") for d in cfg.distractors),
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_joints], dtype=int),
    )
    return model, ids
