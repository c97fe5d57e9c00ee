import numpy as np

from control.sim import CameraRegion, WorldConfig


def test_projection_is_identity_inside_and_lands_inside_outside(rng):
    region = CameraRegion.of(WorldConfig())
    start = np.asarray(region.start_xy)
    for _ in range(2000):
        q = start + rng.uniform(-0.5, 0.5, 2)
        p = region.project(q)
        assert region.contains(p, tol=1e-7)
        if region.contains(q):
            np.testing.assert_array_equal(p, q)


def test_projection_is_the_nearest_allowed_point(rng):
    region = CameraRegion.of(WorldConfig())
    start = np.asarray(region.start_xy)
    # brute force: a fine grid of allowed points
    g = np.linspace(-0.2, 0.2, 401)
    grid = start + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    allowed = grid[[region.contains(p) for p in grid]]
    for _ in range(100):
        q = start + rng.uniform(-0.4, 0.4, 2)
        p = region.project(q)
        best = np.min(np.linalg.norm(allowed - q, axis=1))
        assert np.linalg.norm(p - q) <= best + 1e-3  # grid spacing 1 mm


def test_region_rules_match_task_spec():
    cfg = WorldConfig()
    region = CameraRegion.of(cfg)
    start, centre = np.asarray(cfg.camera_start_xy), np.asarray(cfg.region_center_xy_m)
    towards = (centre - start) / np.linalg.norm(centre - start)
    assert region.contains(start + 0.099 * towards)
    assert not region.contains(start + 0.101 * towards)  # > 10 cm closer to the centre
    away = -towards
    assert region.contains(start + 0.199 * away)
    assert not region.contains(start + 0.201 * away)  # > 20 cm from the start


def test_uniform_sample_stays_in_region(rng):
    region = CameraRegion.of(WorldConfig())
    pts = np.array([region.sample(rng) for _ in range(500)])
    assert all(region.contains(p) for p in pts)
    # it covers the region: both sides of the start in the direction across the region
    assert np.ptp(pts[:, 0]) > 0.3 and np.ptp(pts[:, 1]) > 0.3
