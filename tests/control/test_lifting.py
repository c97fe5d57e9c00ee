"""Lifting the amodal-box centre of a fully visible cube to the table-parallel plane lands
near the truth (paper Sec. 3): the camera model of perception/ matches MuJoCo's camera."""

import numpy as np

from control.envs import PushEnvConfig
from control.sim import sample_scene
from perception.boxes import box_centre
from perception.camera import lift_to_plane, project


def test_lifted_box_centre_within_2_5cm_on_90_percent_of_scenes(world, rng):
    plane_z = world.cfg.table_top_z + PushEnvConfig().lift_plane_height_m
    n = world.cfg.image_size_px
    errors, tries = [], 0
    while len(errors) < 60 and tries < 300:  # ~90 scenes give 60 fully visible cubes (measured)
        tries += 1
        world.reset(sample_scene(rng, world.cfg, with_distractors=False))
        view = world.cube_view()
        b = view.amodal_box_xyxy
        if view.visible_fraction < 1.0 or b is None or b[0] <= 0 or b[1] <= 0 or b[2] >= n or b[3] >= n:
            continue  # fully visible cubes only
        p = lift_to_plane(box_centre(b), world.camera_pose(), world.intrinsics, plane_z)
        errors.append(np.linalg.norm(p[:2] - world.cube_xy))
    assert len(errors) == 60, f"only {len(errors)} of {tries} scenes had a fully visible cube: nothing much was checked"
    errors = np.array(errors)
    print(f"lifting error: median {1e3 * np.median(errors):.1f} mm over {errors.size} scenes")
    assert np.mean(errors < 0.025) >= 0.9
    assert np.median(errors) < 0.012  # docs/spec.md expects about 1.2 cm


def test_projected_cube_centre_falls_inside_its_rendered_mask(world, rng):
    checked = 0
    for _ in range(10):
        world.reset(sample_scene(rng, world.cfg, with_distractors=False))
        seg = world.render_segmentation() == world.ids.cube_geom
        if seg.sum() < 30:
            continue
        checked += 1
        u, v = project(world.cube_pos, world.camera_pose(), world.intrinsics)
        rows, cols = np.nonzero(seg)
        assert cols.min() <= u <= cols.max() + 1 and rows.min() <= v <= rows.max() + 1
        # and close to the mask's centroid (within 2 px)
        assert abs(u - (cols.mean() + 0.5)) < 2 and abs(v - (rows.mean() + 0.5)) < 2
    # 9 of these 10 scenes show >= 30 cube pixels (measured): a test that skips them all checks nothing
    assert checked >= 8, f"only {checked} of 10 scenes showed the cube"
