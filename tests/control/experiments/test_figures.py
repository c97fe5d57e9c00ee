"""Fig. 2's curves from the runs and the eye figure from the evaluations."""

import numpy as np
import pytest

from control.experiments.figures import eye_figure, mean_se, read_curve
from tests.control.experiments.run_folders import progress


def test_curves_count_env_steps_from_the_start_of_the_curriculum(tmp_path):
    base = tmp_path / "rl" / "cam-active-abstr" / "seed0"
    progress(base / "static-nodistr", [100, 200], [0.1, 0.2])
    progress(base / "active-nodistr", [50, 120], [0.3, 0.4])
    x, y = read_curve(tmp_path, "cam-active-abstr", 0, ("active-nodistr",))
    assert x.tolist() == [250, 320] and y.tolist() == [0.3, 0.4]
    x, y = read_curve(tmp_path, "cam-active-abstr", 0, ("static-nodistr", "active-nodistr"))
    assert x.tolist() == [100, 200, 250, 320]
    assert read_curve(tmp_path, "cam-active-abstr", 0, ("distractors",)) is None


def test_seed_curves_are_averaged_on_their_common_range():
    c0 = (np.array([0, 100]), np.array([0.0, 1.0]))
    c1 = (np.array([20, 80, 200]), np.array([0.0, 0.6, 0.6]))
    x, m, se = mean_se([c0, c1], points=3)
    assert x.tolist() == [20, 60, 100]  # from the latest start to the earliest end
    y0, y1 = np.interp(x, *c0), np.interp(x, *c1)
    assert m == pytest.approx((y0 + y1) / 2)
    assert se == pytest.approx(np.abs(y0 - y1) / 2)  # std(ddof=1)/sqrt(2) of two values


def test_eye_figure_bins_the_cameras_move_by_the_occlusion_at_the_start(tmp_path):
    import json

    def episode(v0, moved, success):
        return {"start_visible_fraction": v0, "camera_displacement_m": moved, "camera_travel_m": moved,
                "success": success}

    runs = {"cam-active-abstr": [episode(0.05, 0.10, True), episode(0.15, 0.06, False), episode(0.95, 0.0, True)],
            "cam-static": [episode(0.1, 0.0, False), episode(0.9, 0.0, True)]}
    for run, episodes in runs.items():
        path = tmp_path / "eval" / run / "seed0" / "eval.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"results": {"real": {"episodes": episodes}}}))
    old = tmp_path / "eval" / "cam-random" / "seed0" / "eval.json"  # evaluated before the eye record
    old.parent.mkdir(parents=True)
    old.write_text(json.dumps({"results": {"real": {"episodes": [{"success": True}]}}}))
    rows = eye_figure(tmp_path / "eval", tmp_path / "out")
    got = {(r["run"], r["occlusion_lo"]): (r["episodes"], r["camera_moved_cm"], r["success"]) for r in rows}
    assert got == {("cam-active-abstr", 0.8): (2, 8.0, 0.5), ("cam-active-abstr", 0.0): (1, 0.0, 1.0),
                   ("cam-static", 0.8): (1, 0.0, 0.0), ("cam-static", 0.0): (1, 0.0, 1.0)}
    assert (tmp_path / "out" / "eye_behaviour.png").stat().st_size > 0
    assert (tmp_path / "out" / "eye_behaviour.csv").read_text().splitlines()[0].startswith("run,occlusion_lo")


def test_the_eye_swap_figure_draws_each_policys_two_eyes_and_the_eyes_metrics_pooled_per_run(tmp_path):
    """Two evaluations of the same policies (own eye, random eye) on the same scenes: the figure's points are each
    policy's success under each, its bars the eye metrics of each run's seeds pooled, hidden-start scenes apart."""
    import json

    from control.experiments.compare import compare_eval_roots
    from control.experiments.figures import eye_swap_figure

    def episode(scene, v0, success, detected, travel, first=0):
        return {"seed": 20_000 + scene, "start_visible_fraction": v0, "success": success, "length": 10,
                "detection_rate": detected, "visible_fraction": v0, "estimate_error_m": 0.02,
                "first_detection_step": first, "camera_travel_m": travel, "camera_displacement_m": travel / 2}

    # the hidden start (scene 0): the learned eye detects the cube at step 0; the random one never (seed 0), at step 0 (seed 1)
    for root, succ, det, travel, first in (("own", (True, True), 0.5, 0.1, (0, 0)),
                                           ("random", (False, True), 0.2, 0.4, (None, 0))):
        for seed in (0, 1):
            path = tmp_path / root / "cam-active-abstr" / f"seed{seed}" / "eval.json"
            path.parent.mkdir(parents=True)
            eps = [episode(0, 0.1, succ[0], det, travel, first[seed]), episode(1, 0.9, succ[1], det, travel)]
            summary = {"success_rate": sum(e["success"] for e in eps) / 2, "detection_rate": det, "estimate_error_m": 0.02}
            path.write_text(json.dumps({"results": {"real": {"summary": summary, "episodes": eps}}}))
    drawn = eye_swap_figure(compare_eval_roots(tmp_path / "own", tmp_path / "random"), ("learned", "random"),
                            tmp_path / "swap.png")
    assert drawn["policies"] == [("cam-active-abstr", 0, 1.0, 0.5), ("cam-active-abstr", 1, 1.0, 0.5)]
    learned, rand = (drawn["eyes"][k]["cam-active-abstr"] for k in ("learned", "random"))
    assert learned["seeds"] == 2 and learned["hidden start"]["episodes"] == 2 and learned["all"]["episodes"] == 4
    assert (learned["hidden start"]["success"], rand["hidden start"]["success"]) == (1.0, 0.0)
    assert (learned["all"]["detected_steps"], rand["all"]["detected_steps"]) == (0.5, 0.2)
    assert rand["all"]["camera_travel_cm_per_step"] == 4.0
    assert drawn["first"] == {"cam-active-abstr": (0.5, 0.0, 0.5)}  # learned first on seed 0's, the same step on seed 1's
    assert (tmp_path / "swap.png").read_bytes()[:4] == b"\x89PNG"
