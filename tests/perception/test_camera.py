import math

import numpy as np

from perception.boxes import box_area, box_centre, mask_to_box_xyxy, xywh_to_xyxy, xyxy_to_xywh
from perception.camera import CameraPose, Intrinsics, lift_to_plane, project


def _down_looking_camera(height=1.0):
    # MuJoCo camera looking straight down (-z world) with image-up = world +y:
    # camera x = world x, camera y = world y, camera z = world z (it looks along -z).
    return CameraPose(position=np.array([0.0, 0.0, height]), rotation=np.eye(3))


def test_intrinsics_from_fovy_match_hand_computation():
    intr = Intrinsics.from_fovy(90.0, 64, 64)
    assert math.isclose(intr.focal_px, 32.0)  # (H/2) / tan(45 deg)
    assert (intr.cx, intr.cy) == (32.0, 32.0)


def test_known_point_projects_to_hand_computed_pixel():
    intr = Intrinsics.from_fovy(90.0, 64, 64)
    pose = _down_looking_camera(1.0)
    # A point 0.5 m to +x and 0.25 m to +y of the optical axis, 1 m below the camera:
    # u = 32 + 32 * 0.5 / 1 = 48, v = 32 - 32 * 0.25 / 1 = 24 (image y runs down, world +y is up).
    uv = project(np.array([0.5, 0.25, 0.0]), pose, intr)
    np.testing.assert_allclose(uv, [48.0, 24.0], atol=1e-12)


def test_point_behind_camera_projects_to_nan():
    intr = Intrinsics.from_fovy(60.0, 64, 64)
    assert np.all(np.isnan(project(np.array([0.0, 0.0, 2.0]), _down_looking_camera(1.0), intr)))


def test_project_then_lift_round_trips_within_1mm(rng):
    intr = Intrinsics.from_fovy(55.0, 64, 64)
    for _ in range(50):
        # random oblique camera like the env's: pitch 20-60 deg, any azimuth
        p, a = math.radians(rng.uniform(20, 60)), math.radians(rng.uniform(0, 360))
        fwd = np.array([math.cos(p) * math.cos(a), math.cos(p) * math.sin(a), -math.sin(p)])
        right = np.cross(fwd, [0, 0, 1.0]); right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        pose = CameraPose(position=rng.uniform(-1, 1, 3) + [0, 0, 1.5], rotation=np.stack([right, up, -fwd], axis=1))
        plane_z = rng.uniform(0.0, 0.5)
        pts = pose.position + 1.0 * fwd + rng.uniform(-0.2, 0.2, (20, 3))
        pts[:, 2] = plane_z
        uv = project(pts, pose, intr)
        lifted = lift_to_plane(uv, pose, intr, plane_z)
        assert np.max(np.linalg.norm(lifted - pts, axis=1)) < 1e-3


def test_box_formats_round_trip_and_centre():
    box = np.array([3.0, 4.0, 10.0, 14.0])
    np.testing.assert_allclose(xyxy_to_xywh(box), [3, 4, 7, 10])
    np.testing.assert_allclose(xywh_to_xyxy(xyxy_to_xywh(box)), box)
    np.testing.assert_allclose(box_centre(box), [6.5, 9.0])
    assert box_area(box) == 70


def test_mask_box_uses_pixel_edges():
    mask = np.zeros((8, 8), bool)
    mask[2:5, 3:6] = True  # rows 2..4, cols 3..5
    np.testing.assert_array_equal(mask_to_box_xyxy(mask), [3, 2, 6, 5])
    assert mask_to_box_xyxy(np.zeros((4, 4), bool)) is None
