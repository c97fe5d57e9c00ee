"""Policies with the real and the simulated detectors in the loop: episodes, videos, Table 1, the skip rule."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from control.experiments import evaluation as ev
from control.experiments.curriculum import build_stage, load_policy
from control.experiments.figures import eye_figure
from control.experiments.presets import PRESET_CONFIGS
from control.experiments.runs import stage_dir
from control.experiments.variants import VARIANTS
from tests.control.experiments.run_folders import checkpoint


def test_same_seed_gives_the_same_episode_and_the_video_has_a_frame_per_step(tmp_path):
    ck = checkpoint(tmp_path)
    recorder = ev.RecordingDetector(ev.SimulatedDetector())
    env = gym.make(ev.EVAL_ENV_ID, detector=recorder)
    agent, record = load_policy(ck, env)
    assert record["variant"] == "cam-static"
    frames = []
    a = ev.run_episode(env, agent, 20_003, recorder, frames)
    b = ev.run_episode(env, agent, 20_003, recorder)
    assert a == b
    assert len(frames) == a["length"] + 1
    assert frames[0].shape == (256, 256 + 4 + 341, 3)
    assert 0 <= a["detection_rate"] <= 1 and a["length"] <= 20
    assert 0 <= a["start_visible_fraction"] <= 1
    assert a["camera_displacement_m"] == 0 and a["camera_travel_m"] == 0  # cam-static: the eye never moves


def test_the_recorder_counts_the_loops_wrong_fires_and_visible_misses_against_the_truth():
    """A fire on the cube's box is a hit; one beside it (IoU < 0.5) or with the cube out of view is a wrong fire; a
    frame with the cube at v >= 0.3 and no hit is a visible miss; a hidden cube missed is neither."""
    from perception.detector import MISS, Detection, Frame

    cube = np.array([20.0, 20.0, 30.0, 30.0])
    answers = iter([Detection(True, cube + 1, 1.0), Detection(True, cube + 8, 1.0), MISS, MISS,
                    Detection(True, cube, 1.0)])

    class Scripted:
        def reset(self, rng):
            pass

        def detect(self, frame):
            return next(answers)

    rec = ev.RecordingDetector(Scripted())
    rec.reset(np.random.default_rng(0))
    image = np.zeros((64, 64, 3), np.uint8)
    for truth, v in ((cube, 0.9), (cube, 0.9), (cube, 0.9), (cube, 0.1), (None, 0.0)):
        rec.detect(Frame(image, truth, v))
    assert (rec.frames, rec.wrong, rec.visible, rec.visible_missed) == (5, 2, 3, 2)
    episodes = [{"frames": 5, "wrong_fires": 2, "visible_frames": 3, "visible_missed": 2},
                {"frames": 5, "wrong_fires": 0, "visible_frames": 1, "visible_missed": 0}]
    assert ev.loop_detection(episodes) == {"wrong_fire_rate": 0.2, "detection_rate_v_at_least_0.3": 0.5}
    assert ev.loop_detection([{"success": True}])["wrong_fire_rate"] is None  # a record from before the counts
    rec.reset(np.random.default_rng(0))
    assert (rec.frames, rec.wrong, rec.visible, rec.visible_missed) == (0, 0, 0, 0)


def test_the_eye_record_measures_the_cameras_moves(tmp_path):
    """A random camera moves: its net move is at most its travel, which is at most 20 steps of the largest move."""
    ck = checkpoint(tmp_path, "cam-random")
    recorder = ev.RecordingDetector(ev.SimulatedDetector())
    env = gym.make(ev.EVAL_ENV_ID, detector=recorder)
    agent, _ = load_policy(ck, env)
    e = ev.run_episode(env, agent, 20_003, recorder)
    w = env.unwrapped.config.world
    assert 0 < e["camera_displacement_m"] <= e["camera_travel_m"] + 1e-9
    assert e["camera_displacement_m"] <= w.camera_max_travel_m * np.sqrt(2) + 1e-6


def test_another_eye_at_evaluation_moves_the_camera_its_way_whatever_the_policy_says(tmp_path):
    """EvalConfig.camera: 'static' holds a random-camera policy's camera, 'random' moves a still one's, the same
    scenes each time (deterministic), the policy's own camera otherwise; such evaluations go to their own folder and
    their table says whose eye it was."""
    quiet = lambda *a: None  # noqa: E731
    det = {"simulated": ev.SimulatedDetector()}
    travel = lambda r: [e["camera_travel_m"] for e in r["results"]["simulated"]["episodes"]]  # noqa: E731
    own, held, moved = (ev.EvalConfig(episodes=2, videos=0, camera=c) for c in (None, "static", "random"))
    rand_ck, still_ck = checkpoint(tmp_path, "cam-random"), checkpoint(tmp_path, "cam-static")
    assert all(t > 0 for t in travel(ev.evaluate_policy(rand_ck, det, own, tmp_path / "a", log=quiet)))
    assert travel(ev.evaluate_policy(rand_ck, det, held, tmp_path / "b", log=quiet)) == [0.0, 0.0]
    assert travel(ev.evaluate_policy(still_ck, det, own, tmp_path / "c", log=quiet)) == [0.0, 0.0]
    first, second = (ev.evaluate_policy(still_ck, det, moved, tmp_path / f"d{k}", log=quiet) for k in range(2))
    episodes = lambda r: r["results"]["simulated"]["episodes"]  # noqa: E731
    assert all(t > 0 for t in travel(first)) and episodes(first) == episodes(second)
    assert ev.default_eval_root(tmp_path, moved) == tmp_path / "eval-random-camera"
    assert ev.default_eval_root(tmp_path, own) == tmp_path / "eval"
    test_own, test_moved = (ev.EvalConfig(episodes=2, videos=0, camera=c, eval_seed=50_000) for c in (None, "random"))
    assert ev.default_eval_root(tmp_path, test_own) == tmp_path / "eval-test"
    assert ev.default_eval_root(tmp_path, test_moved) == tmp_path / "eval-test-random-camera"
    assert "camera replaced by a random one" in ev.table_markdown({}, 2, "random")
    with pytest.raises(ValueError, match="eval.camera"):
        ev.EvalConfig(camera="wobbly")


def _eval(variant, seed, real, sim):
    return {"policy": {"variant": variant, "seed": seed, "env_steps": 100},
            "results": {"real": {"summary": {"success_rate": real}}, "simulated": {"summary": {"success_rate": sim}}}}


def test_table_is_mean_and_standard_error_over_seeds():
    agg = ev.aggregate([_eval("cam-static", 0, 0.5, 0.7), _eval("cam-static", 1, 0.7, 0.9), _eval("cam-random", 0, 0.4, 0.4)])
    s = agg["cam-static"]
    assert s["real"]["mean"] == pytest.approx(0.6)
    assert s["real"]["se"] == pytest.approx(np.std([0.5, 0.7], ddof=1) / np.sqrt(2))
    assert agg["cam-random"]["real"]["se"] is None  # one seed: no error bar
    md = ev.table_markdown(agg, 100)
    assert "| static | 2 | 60.0 ± 10.0 | 80.0 ± 10.0 | - | 55.8 ± 6.6 |" in md
    assert "| random camera | 1 | 40.0 | 40.0 | - | 55.7 ± 5.7 |" in md
    md = ev.table_markdown(ev.aggregate([_eval("cam-active-abstr-scratch", 0, 0.05, 0.1)]), 100)
    assert "| active + abstr, no curriculum (distractors from scratch) | 1 | 5.0 | 10.0 | - | - |" in md  # not the id
    assert s["trained_with_sim_detector"] == ["paper"]  # evaluations from before the record: the paper's p(v)
    calibrated = _eval("cam-static", 2, 0.6, 0.6)
    calibrated["policy"]["trained_with_sim_detector"] = {"choice": "calibrated", "file": "x/calibration.json"}
    agg = ev.aggregate([_eval("cam-static", 0, 0.5, 0.7), calibrated])
    assert agg["cam-static"]["trained_with_sim_detector"] == ["calibrated", "paper"]


def test_overview_projection_puts_the_optical_axis_at_the_image_centre(world):
    cam = world.ids.overview_camera
    pos, rot = world.data.cam_xpos[cam], world.data.cam_xmat[cam].reshape(3, 3)
    uv = world.project_to_overview(pos - 0.8 * rot[:, 2], 240, 320)[0]  # MuJoCo cameras look along -z
    assert uv == pytest.approx([160.0, 120.0], abs=1e-6)


def _tiny_real_detector(threshold):
    """An untrained smoke-sized Faster R-CNN behind the Detector protocol (deterministic weights)."""
    import torch

    from perception.frcnn import DetectorModelConfig, FasterRCNNDetector, build_model

    torch.manual_seed(0)
    cfg = DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=64)
    return FasterRCNNDetector(build_model(cfg), cfg, score_threshold=threshold)


def test_real_detector_evaluation_gives_identical_episode_records_on_two_runs(tmp_path):
    """evaluate_policy with a real FasterRCNNDetector in the loop: the same checkpoint, detector and
    seeds give the same per-episode records, run after run (the detector object is reused, as run()
    reuses it for every policy)."""
    import torch

    torch.set_num_threads(2)
    ck = checkpoint(tmp_path)
    det = _tiny_real_detector(threshold=0.0)  # every frame with a box is a detection: the real boxes drive the estimate
    cfg = ev.EvalConfig(episodes=2, videos=0, eval_seed=20_000)
    runs = [ev.evaluate_policy(ck, {"real": det}, cfg, tmp_path / f"eval{k}", log=lambda *a: None) for k in range(2)]
    first, second = (r["results"]["real"]["episodes"] for r in runs)
    assert len(first) == 2 and [e["seed"] for e in first] == [20_000, 20_001]
    assert all(e["detection_rate"] == 1.0 for e in first)  # the detector's hit path ran on every step
    assert first == second
    assert runs[0]["policy"]["trained_with_sim_detector"] == {"choice": "paper", "file": None}


def _write_detector(path, seed):
    """A smoke-sized detector checkpoint as `make detector` writes it (untrained weights drawn from ``seed``)."""
    from perception.frcnn import DetectorModelConfig, build_model

    torch.manual_seed(seed)
    cfg = DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=64)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": build_model(cfg).state_dict(), "model_config": cfg.to_dict()}, path)


def test_a_detector_retrained_in_place_evaluates_the_policies_again_and_table_1_counts_only_its_evaluations(tmp_path):
    """The eval record names the detector by its weights, not only by its path: after `make detector` writes
    other weights to the same last.pt (retrained, another machine's run), an evaluation of the old weights is
    neither taken as done nor averaged into Table 1 beside the new one."""
    torch.set_num_threads(2)
    root = tmp_path / "smoke"
    run_dir = stage_dir(root, "cam-static", 0, "distractors")
    _, stages = VARIANTS["cam-static"]
    trainer, _ = build_stage("cam-static", stages[-1], PRESET_CONFIGS["smoke"], 0, run_dir, {})
    trainer.save()
    det = root / "detector" / "last.pt"
    cfg = ev.EvalConfig(episodes=1, videos=0, score_threshold=0.5)
    lines = []
    _write_detector(det, seed=0)
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], cfg, log=lines.append, device="cpu")
    first = json.loads((root / "eval/cam-static/seed0/eval.json").read_text())["settings"]
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], cfg, log=lines.append, device="cpu")
    assert any("already evaluated" in x for x in lines)  # the same weights: nothing to do
    _write_detector(det, seed=1)  # other weights, the same path
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], cfg, log=lines.append, device="cpu")
    assert not any("already evaluated" in x for x in lines)
    second = json.loads((root / "eval/cam-static/seed0/eval.json").read_text())["settings"]
    assert second["detector"] == first["detector"] and second["detector_weights"] != first["detector_weights"]
    table = json.loads((root / "eval/table1.json").read_text())
    assert table["settings"]["detector_weights"] == second["detector_weights"]
    # an evaluation of the other weights (kept from an earlier checkout) is left out of the table, and the log says so
    old = root / "eval/cam-static/seed1/eval.json"
    old.parent.mkdir(parents=True)
    record = json.loads((root / "eval/cam-static/seed0/eval.json").read_text())
    record["policy"]["seed"] = 1
    old.write_text(json.dumps({**record, "settings": first}))
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], cfg, log=lines.append, device="cpu")
    assert json.loads((root / "eval/table1.json").read_text())["rows"]["cam-static"]["seeds"] == [0]
    assert any("left out of the table" in x and "cam-static/seed1" in x for x in lines)
    hint = next(x for x in lines if "left out of the table" in x)
    assert 'make eval-real-detector PRESET=smoke VARIANTS="cam-static" SEEDS="1"`' in hint
    # a tagged run's folder is <variant>+<tag>: the command names the variant and passes the tag
    tagged = root / "eval/cam-static+abl/seed2/eval.json"
    tagged.parent.mkdir(parents=True)
    tagged.write_text(json.dumps({**record, "policy": {**record["policy"], "seed": 2, "run": "cam-static+abl"},
                                  "settings": first}))
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], cfg, log=lines.append, device="cpu")
    hint = next(x for x in lines if "left out of the table" in x)
    assert "VARIANTS=\"cam-static\" SEEDS=\"2\" ARGS='--tag abl'`" in hint and "cam-static+abl\"" not in hint
    # the claims and the eye figure read the evaluations Table 1 counts, not every eval.json of the folder
    from control.experiments.claims import real_detector_rates

    rates, episodes = real_detector_rates(root, "cam-static")
    assert len(rates) == 1 and episodes == 1
    assert sum(r["episodes"] for r in eye_figure(root / "eval", tmp_path / "eye")) == 1


def test_asking_for_other_videos_does_not_evaluate_again_and_every_evaluation_names_its_commit_and_machine(tmp_path):
    torch.set_num_threads(2)
    root = tmp_path / "smoke"
    _, stages = VARIANTS["cam-static"]
    trainer, _ = build_stage("cam-static", stages[-1], PRESET_CONFIGS["smoke"], 0,
                             stage_dir(root, "cam-static", 0, "distractors"), {})
    trainer.save()
    _write_detector(root / "detector" / "last.pt", seed=0)
    lines = []
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], ev.EvalConfig(episodes=1, videos=0, score_threshold=0.5),
                     log=lines.append, device="cpu")
    record = json.loads((root / "eval/cam-static/seed0/eval.json").read_text())
    assert record["git_sha"] and record["machine"]["cpus"] >= 1 and record["machine"]["cpu"]
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], ev.EvalConfig(episodes=1, videos=1, score_threshold=0.5),
                     log=lines.append, device="cpu")
    assert any("already evaluated" in x for x in lines)  # the GIFs do not change the numbers
    lines.clear()
    ev.evaluate_runs("smoke", root, ["cam-static"], [0], ev.EvalConfig(episodes=2, videos=0, score_threshold=0.5),
                     log=lines.append, device="cpu")
    assert not any("already evaluated" in x for x in lines)  # more episodes do, and the log says what changed
    assert any("evaluated before with other settings (eval.episodes: 1 -> 2)" in x for x in lines), lines
    # a detector retrained to the same path (on another machine: other weights) is another evaluation, named so
    assert ev.evaluation_differences({"detector": "d/last.pt", "detector_weights": "aa", "eval": {"episodes": 1}},
                                     {"detector": "d/last.pt", "detector_weights": "bb", "eval": {"episodes": 1}}
                                     ) == ["detector_weights: aa -> bb"]
    assert not ev.same_evaluation({"eval": {"episodes": 1, "videos": 0}}, {"eval": {"episodes": 2, "videos": 0}})
    # a record written before the eye could be replaced is one of the policy's own eye, not of a random one
    assert ev.same_evaluation({"eval": {"episodes": 1}}, {"eval": {"episodes": 1, "camera": None}})
    assert not ev.same_evaluation({"eval": {"episodes": 1}}, {"eval": {"episodes": 1, "camera": "random"}})
