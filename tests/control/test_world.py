import dataclasses

import numpy as np
import pytest

from control.sim import ConfigError, PushWorld, Scene, WorldConfig, sample_scene
from control.sim.model import MARKER_GROUP


def _scene(cfg, cube, gripper, goal=None, camera=None, distractors=()):
    """A constructed scene: distractors given as {slot index: xy}."""
    n = len(cfg.distractors)
    present = tuple(i in dict(distractors) for i in range(n))
    xy = np.zeros((n, 2))
    for i, p in dict(distractors).items():
        xy[i] = p
    return Scene(
        cube_xy=np.asarray(cube, float),
        goal_xy=np.asarray(goal if goal is not None else (cube[0] + 0.07, cube[1]), float),
        gripper_xy=np.asarray(gripper, float),
        camera_xy=np.asarray(camera if camera is not None else cfg.camera_start_xy, float),
        distractor_present=present,
        distractor_xy=xy,
        distractor_rgb=np.full((n, 3), 0.3),
    )


def test_scene_sampling_follows_task_spec(rng):
    cfg = WorldConfig()
    lo, hi = np.array(cfg.region_low), np.array(cfg.region_high)
    for _ in range(2000):
        s = sample_scene(rng, cfg, with_distractors=True)
        for p in (s.cube_xy, s.goal_xy, s.gripper_xy):
            assert np.all(p >= lo) and np.all(p <= hi)
        assert 0.05 <= np.linalg.norm(s.goal_xy - s.cube_xy) <= 0.10
        assert 0.07 < np.linalg.norm(s.gripper_xy - s.cube_xy) < 0.20
        assert np.all(s.distractor_rgb[:, 0] <= 0.5)
        centre = np.array([min(s.cube_xy[0], s.goal_xy[0]), (s.cube_xy[1] + s.goal_xy[1]) / 2]) - 0.10
        assert np.all(np.abs(s.distractor_xy - centre) <= np.array([0.04, 0.08]) + 1e-12)


def test_distractor_counts_follow_binomial_3_half(rng):
    cfg = WorldConfig()
    n = 4000
    counts = np.bincount([sample_scene(rng, cfg, True).n_distractors for _ in range(n)], minlength=4)
    expected = n * np.array([1, 3, 3, 1]) / 8
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert chi2 < 16.27, (counts, chi2)  # p = 0.001 critical value at 3 degrees of freedom
    assert sum(sample_scene(rng, cfg, False).n_distractors for _ in range(200)) == 0


def test_raycast_visibility_matches_segmentation_render(world, rng):
    diffs, amodal = [], 0
    for _ in range(40):
        world.reset(sample_scene(rng, world.cfg, with_distractors=True))
        a, b = world.cube_view(), world.cube_view_from_segmentation()
        diffs.append(abs(a.visible_fraction - b.visible_fraction))
        amodal += a.amodal_pixels
    assert amodal > 0
    assert np.mean(diffs) < 0.01 and np.max(diffs) < 0.1


def test_the_amodal_mask_tested_inside_the_projected_box_equals_the_one_tested_at_every_pixel(world, rng):
    from perception.camera import CameraPose

    seen = 0
    for i in range(60):
        world.reset(sample_scene(rng, world.cfg, with_distractors=True))
        pose = world.camera_pose()
        if i % 3 == 1:  # other camera positions, some with the cube at or past the image's border
            pose = CameraPose(position=pose.position + rng.uniform(-0.15, 0.15, 3), rotation=pose.rotation)
        fast, full = world.cube_amodal_mask(pose), world.cube_amodal_mask(pose, every_pixel=True)
        np.testing.assert_array_equal(fast, full)
        seen += int(full.any())
    assert seen > 30


def test_amodal_mask_matches_render_of_unoccluded_cube(world):
    cfg = world.cfg
    cube = np.array(cfg.region_center_xy_m)
    world.reset(_scene(cfg, cube, gripper=cube + [0.15, 0.1]))
    seg = world.render_segmentation() == world.ids.cube_geom
    amodal = world.cube_amodal_mask()
    assert seg.sum() > 40
    assert (seg ^ amodal).sum() <= 0.05 * seg.sum()


def test_visibility_is_a_fraction_and_drops_behind_a_distractor(world):
    cfg = world.cfg
    cube = np.array(cfg.region_center_xy_m)
    gripper = cube + [0.15, 0.10]  # behind the cube as seen from the camera
    world.reset(_scene(cfg, cube, gripper))
    clear = world.cube_view()
    assert clear.visible_fraction == 1.0
    # the box distractor halfway between the camera and the cube
    between = (np.asarray(cfg.camera_start_xy) + cube) / 2
    world.reset(_scene(cfg, cube, gripper, distractors={0: between}))
    blocked = world.cube_view()
    assert 0.0 <= blocked.visible_fraction < 1.0
    assert blocked.amodal_pixels == clear.amodal_pixels
    np.testing.assert_array_equal(blocked.amodal_box_xyxy, clear.amodal_box_xyxy)


def test_absent_distractor_vanishes_from_rgb_segmentation_and_visibility(world, rng):
    cfg = world.cfg
    cube = np.array(cfg.region_center_xy_m)
    gripper = cube + [0.15, 0.10]
    between = (np.asarray(cfg.camera_start_xy) + cube) / 2
    world.reset(_scene(cfg, cube, gripper))
    rgb_none, view_none = world.render_rgb(), world.cube_view()
    world.reset(_scene(cfg, cube, gripper, distractors={1: between}))
    assert np.isin(world.ids.distractor_geom[1], world.render_segmentation())
    world.reset(_scene(cfg, cube, gripper))  # the same slot absent again
    seg = world.render_segmentation()
    assert not np.isin(list(world.ids.distractor_geom), seg).any()
    np.testing.assert_array_equal(world.render_rgb(), rgb_none)
    view = world.cube_view()
    assert (view.visible_fraction, view.amodal_pixels) == (view_none.visible_fraction, view_none.amodal_pixels)


def test_markers_never_appear_in_policy_images(world, rng):
    marker_geoms = [g for g in range(world.model.ngeom) if world.model.geom_group[g] == MARKER_GROUP]
    assert len(marker_geoms) >= 2  # goal and camera markers
    for _ in range(5):
        world.reset(sample_scene(rng, world.cfg, True))
        assert not np.isin(marker_geoms, world.render_segmentation()).any()


def test_gripper_reaches_commanded_position_within_5mm(world, rng):
    cfg = world.cfg
    far_cube = np.array(cfg.region_high) + [0.0, 0.0]  # a corner, away from the gripper's path
    world.reset(_scene(cfg, far_cube, gripper=np.array(cfg.region_low)))
    errors = []
    for _ in range(60):
        delta = rng.uniform(-1, 1, 2) * cfg.gripper_step_m
        target = np.clip(world.gripper_xy + delta, cfg.workspace_low, cfg.workspace_high)
        if np.linalg.norm(target - far_cube) < 0.08:  # do not push the cube in this test
            continue
        world.step(delta, np.zeros(2))
        errors.append(np.linalg.norm(world.gripper_xy - target))
        assert abs(world.grip_pos[2] - cfg.gripper_z) < 0.005
    assert len(errors) > 30
    assert max(errors) < 0.005, max(errors)


def test_gripper_command_is_clipped_to_workspace(world):
    cfg = world.cfg
    world.reset(_scene(cfg, np.array(cfg.region_center_xy_m), gripper=np.array(cfg.region_low)))
    for _ in range(10):
        world.step(np.array([-0.05, -0.05]), np.zeros(2))
    np.testing.assert_allclose(world.gripper_xy, cfg.workspace_low, atol=0.005)


def test_pushing_moves_the_cube(world):
    cfg = world.cfg
    cube = np.array(cfg.region_center_xy_m)
    world.reset(_scene(cfg, cube, gripper=cube - [0.10, 0.0]))
    for _ in range(5):
        world.step(np.array([0.05, 0.0]), np.zeros(2))
    assert world.cube_xy[0] - cube[0] > 0.05
    assert abs(world.cube_pos[2] - cfg.cube_z) < 0.01  # still on the table


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("substeps", 0, "substeps"),
        ("goal_min_distance_m", 0.2, "goal_min_distance_m"),
        ("camera_fovy_deg", 190.0, "camera_fovy_deg"),
        ("distractor_probability", 1.5, "distractor_probability"),
        ("distractor_placement", "everywhere", "distractor_placement"),
        ("region_size_m", (0.8, 0.4), "sampling region must lie on the table"),
        ("cube_half_size_m", float("nan"), "finite"),
        ("region_center_xy_m", (1.3, float("inf")), "finite"),
    ],
)
def test_bad_world_config_is_refused_with_a_message(field, value, match):
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(WorldConfig(), **{field: value})


def test_halfway_placement_option(rng):
    cfg = WorldConfig(distractor_placement="halfway")
    s = sample_scene(rng, cfg, True)
    centre = (s.cube_xy + np.asarray(cfg.camera_start_xy)) / 2
    assert np.all(np.abs(s.distractor_xy - centre) <= np.array([0.04, 0.08]) + 1e-12)


def test_colliding_distractors_option_builds_obstacles():
    w = PushWorld(WorldConfig(distractors_collide=True))
    assert all(w.model.geom_contype[g] == 1 for g in w.ids.distractor_geom)
    assert all(PushWorld().model.geom_contype[g] == 0 for g in PushWorld().ids.distractor_geom)
