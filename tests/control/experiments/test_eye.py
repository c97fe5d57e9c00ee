"""The eye's metrics say what the camera achieved: when the cube is first detected, how often, how well the
estimate follows it and how far the camera went, on all and on hidden-start scenes."""

import math

import pytest

from control.experiments.eye import HIDDEN_START_VISIBLE, eye_by_scenes, eye_markdown, eye_metrics, eye_rows


def _episode(first, length=20, start_v=0.9, detection_rate=0.5, success=True, travel=0.2, net=0.1, err=0.03, vis=0.5):
    return {"first_detection_step": first, "length": length, "start_visible_fraction": start_v,
            "detection_rate": detection_rate, "success": success, "camera_travel_m": travel,
            "camera_displacement_m": net, "estimate_error_m": err, "visible_fraction": vis}


def test_an_episode_that_never_detects_counts_as_later_than_any_that_does():
    eps = [_episode(2), _episode(None, detection_rate=0.0), _episode(None, detection_rate=0.0)]
    m = eye_metrics(eps)
    assert m["ever_detected"] == pytest.approx(1 / 3)
    assert m["first_detection_median"] is None  # two of three never detect: the median episode never does
    m = eye_metrics(eps[:1] + [_episode(8), _episode(None, detection_rate=0.0)])
    assert m["first_detection_median"] == 8


def test_step_fractions_and_travel_weigh_each_step_alike():
    eps = [_episode(1, length=10, detection_rate=1.0, travel=0.10), _episode(1, length=30, detection_rate=0.0, travel=0.50)]
    m = eye_metrics(eps)
    assert m["detected_steps"] == pytest.approx(10 / 40)  # not the mean of the per-episode rates (0.5)
    assert m["camera_travel_cm_per_step"] == pytest.approx(100 * 0.6 / 40)
    assert m["camera_net_cm"] == pytest.approx(10.0) and m["estimate_error_cm"] == pytest.approx(3.0)


def test_hidden_start_scenes_are_those_below_the_threshold():
    eps = [_episode(1, start_v=HIDDEN_START_VISIBLE - 0.01, success=False), _episode(1, start_v=HIDDEN_START_VISIBLE),
           _episode(1, start_v=0.95)]
    by = eye_by_scenes(eps)
    assert by["all"]["episodes"] == 3 and by["hidden start"]["episodes"] == 1
    assert by["hidden start"]["success"] == 0.0 and by["all"]["success"] == pytest.approx(2 / 3)


def test_episodes_without_the_cameras_record_are_left_out():
    old = {k: v for k, v in _episode(1).items() if k not in ("camera_travel_m", "camera_displacement_m")}
    assert eye_by_scenes([old, _episode(3)])["all"]["episodes"] == 1


def test_rows_pool_a_runs_seeds_and_keep_runs_apart():
    def record(run, seed, eps):
        return {"policy": {"run": run, "variant": run.split("+")[0], "seed": seed}, "results": {"real": {"episodes": eps}}}

    rows = eye_rows([record("cam-random", 0, [_episode(1)]), record("cam-random", 1, [_episode(None, detection_rate=0.0)]),
                     record("cam-static", 0, [_episode(5, start_v=0.1)])])
    assert rows["cam-random"]["seeds"] == 2 and rows["cam-random"]["all"]["episodes"] == 2
    assert rows["cam-random"]["all"]["ever_detected"] == 0.5
    assert rows["cam-static"]["hidden start"]["first_detection_median"] == 5
    text = eye_markdown(rows)
    assert "| cam-static | 1 | hidden start | 1 |" in text
    assert math.isclose(rows["cam-random"]["all"]["success"], 1.0)


def test_the_table_says_never_for_a_median_that_never_comes():
    rows = {"cam-static": {"seeds": 1, **eye_by_scenes([_episode(None, detection_rate=0.0, start_v=0.05)])}}
    assert "| never |" in eye_markdown(rows)
