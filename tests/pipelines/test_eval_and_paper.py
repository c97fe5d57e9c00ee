import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from control import evaluation as ev
from control import experiments
from control import paper
from control.agents import AgentConfigError
from control.grid import Cell
from pipelines import export_run, rl

REPO = Path(__file__).resolve().parents[2]


def _checkpoint(tmp_path, variant="cam-static"):
    """An untrained agent saved as `make rl` saves it."""
    _, stages = experiments.VARIANTS[variant]
    trainer, _ = experiments.build_stage(variant, stages[-1], experiments.PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
    trainer.save()
    return trainer.checkpoint_path


def test_same_seed_gives_the_same_episode_and_the_video_has_a_frame_per_step(tmp_path):
    ck = _checkpoint(tmp_path)
    recorder = ev.RecordingDetector(ev.SimulatedDetector())
    env = gym.make(ev.EVAL_ENV_ID, detector=recorder)
    agent, record = experiments.load_policy(ck, env)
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


def test_the_eye_record_measures_the_cameras_moves(tmp_path):
    """A random camera moves: its net move is at most its travel, which is at most 20 steps of the largest move."""
    ck = _checkpoint(tmp_path, "cam-random")
    recorder = ev.RecordingDetector(ev.SimulatedDetector())
    env = gym.make(ev.EVAL_ENV_ID, detector=recorder)
    agent, _ = experiments.load_policy(ck, env)
    e = ev.run_episode(env, agent, 20_003, recorder)
    w = env.unwrapped.config.world
    assert 0 < e["camera_displacement_m"] <= e["camera_travel_m"] + 1e-9
    assert e["camera_displacement_m"] <= w.camera_max_travel_m * np.sqrt(2) + 1e-6


def test_a_policy_for_another_observation_size_is_refused(tmp_path):
    ck = _checkpoint(tmp_path)
    env = gym.make(ev.EVAL_ENV_ID, image_size_px=32)
    with pytest.raises(AgentConfigError, match="does not fit this env"):
        experiments.load_policy(ck, env)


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


def _progress(path, steps, success):
    path.mkdir(parents=True)
    with (path / "progress.csv").open("w") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "env_steps", "eval_success_rate"])
        w.writerows([i + 1, s, y] for i, (s, y) in enumerate(zip(steps, success)))


def test_curves_count_env_steps_from_the_start_of_the_curriculum(tmp_path):
    base = tmp_path / "rl" / "cam-active-abstr" / "seed0"
    _progress(base / "static-nodistr", [100, 200], [0.1, 0.2])
    _progress(base / "active-nodistr", [50, 120], [0.3, 0.4])
    x, y = paper.read_curve(tmp_path, "cam-active-abstr", 0, ("active-nodistr",))
    assert x.tolist() == [250, 320] and y.tolist() == [0.3, 0.4]
    x, y = paper.read_curve(tmp_path, "cam-active-abstr", 0, ("static-nodistr", "active-nodistr"))
    assert x.tolist() == [100, 200, 250, 320]
    assert paper.read_curve(tmp_path, "cam-active-abstr", 0, ("distractors",)) is None


def test_a_tagged_run_is_drawn_and_exported_from_its_own_folders(tmp_path):
    """`make paper ARGS="--tag T"` reads rl/<variant>+T/ for Fig. 2 and exports it under that name; the
    untagged run of the same variant is not mixed in."""
    for tag, ys in (("t", [0.5, 0.6]), ("", [0.0, 0.0])):
        base = tmp_path / "rl" / experiments.run_name("cam-static", tag) / "seed0"
        _progress(base / "static-nodistr", [100, 200], ys)
        _progress(base / "distractors", [50, 120], ys)
    rows = paper.figure2("smoke", tmp_path, [0], tmp_path / "paper", tag="t")
    assert rows and {r["variant"] for r in rows} == {"cam-static"}
    assert max(r["success_mean"] for r in rows) == 0.6
    written = paper.export_results(tmp_path, ["cam-static"], [0], tmp_path / "out", tag="t")
    exported = tmp_path / "out" / "rl" / "cam-static+t" / "seed0" / "distractors" / "progress.csv"
    assert exported in written and exported.read_text() == (
        tmp_path / "rl" / "cam-static+t" / "seed0" / "distractors" / "progress.csv").read_text()


def test_a_grid_exports_each_cell_as_it_finishes_and_its_record_grows_across_runs(tmp_path, monkeypatch):
    """`make paper --export DIR`: a cell's curves are in DIR before the next cell starts (a grid stopped
    midway keeps what finished), and grid.json keeps the cells of an earlier run of the grid."""
    root, export = tmp_path / "smoke", tmp_path / "export"
    seen_before = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, log=print, **_):
        seen_before[seed] = sorted(str(p.relative_to(export)) for p in export.rglob("progress.csv")) if export.exists() else []
        out = []
        for i, st in enumerate(experiments.VARIANTS[variant][1]):
            _progress(experiments.stage_dir(root, variant, seed, st.name, tag), [100 * (i + 1)], [0.5])
            (experiments.stage_dir(root, variant, seed, st.name, tag) / "config.json").write_text('{"loop": {"eval_episodes": 10, "epochs": 1}}')
            out.append({"stage": st.name, "epochs": 1, "env_steps": 100, "wall_s": 60.0 + seed, "dir": "x"})
        return out

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-static"], [0, 1], evaluate=False, engine="local", log=lambda _: None,
                    export=export)
    assert seen_before[0] == []
    assert seen_before[1] == ["rl/cam-static/seed0/distractors/progress.csv", "rl/cam-static/seed0/static-nodistr/progress.csv"]
    assert (export / "rl/cam-static/seed1/distractors/progress.csv").exists()
    paper.run_paper("smoke", root, ["cam-static"], [2], evaluate=False, engine="local", log=lambda _: None)

    record = json.loads((root / "paper" / "grid.json").read_text())
    assert [(c["variant"], c["seed"]) for c in record["cells"]] == [("cam-static", 0), ("cam-static", 1), ("cam-static", 2)]
    assert [c["stages_wall_s"] for c in record["cells"]] == [120.0, 122.0, 124.0]  # both stages' clocks
    assert json.loads((export / "grid.json").read_text())["cells"][1]["seed"] == 1  # the export's copy, first run


def test_run_folders_are_preset_root_rl_variant_tag_seed_stage(tmp_path):
    assert experiments.stage_dir(tmp_path, "cam-static", 3, "distractors") == tmp_path / "rl/cam-static/seed3/distractors"
    assert experiments.stage_dir(tmp_path, "cam-static", 0, "distractors", "priv") == \
        tmp_path / "rl/cam-static+priv/seed0/distractors"
    assert experiments.last_stage_checkpoint(tmp_path, "cam-active-abstr", 1, "x") == \
        tmp_path / "rl/cam-active-abstr+x/seed1/distractors/checkpoint.pt"


def test_unknown_variants_and_stages_are_experiment_errors_before_anything_is_written(tmp_path):
    with pytest.raises(experiments.ExperimentError, match="unknown variant 'cam-magic'"):
        experiments.train_curriculum("cam-magic", "smoke", 0, tmp_path)
    with pytest.raises(experiments.ExperimentError, match="has stages"):
        experiments.train_curriculum("cam-static", "smoke", 0, tmp_path, stage="nope")
    with pytest.raises(AgentConfigError, match="unknown section"):
        experiments.train_curriculum("cam-static", "smoke", 0, tmp_path, settings=["robot.hidden=2"])
    with pytest.raises(experiments.ExperimentError, match="unknown variant"):
        paper.run_paper("smoke", tmp_path, ["cam-magic"], [0])
    with pytest.raises(ValueError, match="unknown variant"):
        ev.evaluate_runs("smoke", tmp_path, ["cam-magic"], [0], ev.EVAL_PRESETS["smoke"])
    assert not any(tmp_path.iterdir())


def test_seed_curves_are_averaged_on_their_common_range():
    c0 = (np.array([0, 100]), np.array([0.0, 1.0]))
    c1 = (np.array([20, 80, 200]), np.array([0.0, 0.6, 0.6]))
    x, m, se = paper.mean_se([c0, c1], points=3)
    assert x.tolist() == [20, 60, 100]  # from the latest start to the earliest end
    y0, y1 = np.interp(x, *c0), np.interp(x, *c1)
    assert m == pytest.approx((y0 + y1) / 2)
    assert se == pytest.approx(np.abs(y0 - y1) / 2)  # std(ddof=1)/sqrt(2) of two values


def test_overview_projection_puts_the_optical_axis_at_the_image_centre(world):
    cam = world.ids.overview_camera
    pos, rot = world.data.cam_xpos[cam], world.data.cam_xmat[cam].reshape(3, 3)
    uv = world.project_to_overview(pos - 0.8 * rot[:, 2], 240, 320)[0]  # MuJoCo cameras look along -z
    assert uv == pytest.approx([160.0, 120.0], abs=1e-6)


def test_product_check_names_what_is_missing(tmp_path, monkeypatch):
    from data.generate import DatasetError
    from pipelines import pipeline

    monkeypatch.setattr(pipeline, "artifacts_dir", lambda preset: tmp_path / preset)
    with pytest.raises(DatasetError, match="make dataset"):
        pipeline.check_products("smoke", "cam-static", 0)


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
    ck = _checkpoint(tmp_path)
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
    other weights to the same last.pt (retrained, another session's run), an evaluation of the old weights is
    neither taken as done nor averaged into Table 1 beside the new one."""
    torch.set_num_threads(2)
    root = tmp_path / "smoke"
    run_dir = experiments.stage_dir(root, "cam-static", 0, "distractors")
    _, stages = experiments.VARIANTS["cam-static"]
    trainer, _ = experiments.build_stage("cam-static", stages[-1], experiments.PRESET_CONFIGS["smoke"], 0, run_dir, {})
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
    from control.claims import real_detector_rates

    rates, episodes = real_detector_rates(root, "cam-static")
    assert len(rates) == 1 and episodes == 1
    assert sum(r["episodes"] for r in paper.eye_figure(root / "eval", tmp_path / "eye")) == 1


def test_an_exported_policy_loads_through_load_policy_and_acts_as_the_checkpoint(tmp_path, monkeypatch):
    """paper --export writes policy.pt without optimiser state or RNG streams; load_policy takes it and
    the policy acts exactly as the stage's checkpoint does. A committed first-wave policy loads too."""
    import torch

    from control.experiments import load_policy

    monkeypatch.setattr(rl, "artifacts_dir", lambda preset: tmp_path / preset)
    assert rl.main(["--variant", "cam-static", "--preset", "smoke"]) == 0
    written = paper.export_results(tmp_path / "smoke", ["cam-static"], [0], tmp_path / "export")
    policy = tmp_path / "export/rl/cam-static/seed0/policy.pt"
    assert policy in written
    saved = torch.load(policy, weights_only=True)
    assert not any(k.endswith("_opt") for k in saved["agent"]) and "rng" not in saved
    env = gym.make("control.envs:OccludedPushDistractors-v0")
    obs, _ = env.reset(seed=3)
    args = (obs["observation"][None], obs["desired_goal"][None], obs["image"][None])
    exported, record = load_policy(policy, env)
    original, _ = load_policy(experiments.stage_dir(tmp_path / "smoke", "cam-static", 0, "distractors") / "checkpoint.pt", env)
    assert record["variant"] == "cam-static"
    np.testing.assert_array_equal(exported.act(*args, explore=False), original.act(*args, explore=False))
    # one stage on its own (`python -m pipelines.export_run STAGE DEST`): the same three files, the same policy
    stage = experiments.stage_dir(tmp_path / "smoke", "cam-static", 0, "distractors")
    assert export_run.main([str(stage), str(tmp_path / "one")]) == 0
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["config.json", "policy.pt", "progress.csv"]
    alone, _ = load_policy(tmp_path / "one" / "policy.pt", env)
    np.testing.assert_array_equal(alone.act(*args, explore=False), original.act(*args, explore=False))
    first_wave, rec = load_policy(REPO / "results/cpu/rl/cam-static/seed0/policy.pt", env)
    assert first_wave.cfg.image_merge == "after_first" and rec["variant"] == "cam-static"
    assert np.all(np.abs(first_wave.act(*args, explore=False)) <= 1)


def test_export_run_refuses_a_folder_that_is_no_stage_and_says_what_to_give(tmp_path, capsys):
    assert export_run.main([str(tmp_path), str(tmp_path / "out")]) == 2
    assert "no progress.csv" in capsys.readouterr().err and not (tmp_path / "out").exists()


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
    rows = paper.eye_figure(tmp_path / "eval", tmp_path / "out")
    got = {(r["run"], r["occlusion_lo"]): (r["episodes"], r["camera_moved_cm"], r["success"]) for r in rows}
    assert got == {("cam-active-abstr", 0.8): (2, 8.0, 0.5), ("cam-active-abstr", 0.0): (1, 0.0, 1.0),
                   ("cam-static", 0.8): (1, 0.0, 0.0), ("cam-static", 0.0): (1, 0.0, 1.0)}
    assert (tmp_path / "out" / "eye_behaviour.png").stat().st_size > 0
    assert (tmp_path / "out" / "eye_behaviour.csv").read_text().splitlines()[0].startswith("run,occlusion_lo")


def _stage_files(run_dir, epochs_done, epochs, wall0=0.0):
    """A stage folder's progress.csv (``epochs_done`` rows) and config.json (``epochs`` asked for)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "progress.csv").open("w") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "env_steps", "wall_s", "eval_success_rate"])
        w.writerows([e + 1, 100 * (e + 1), 30.0 * (e + 1) + wall0, 0.5] for e in range(epochs_done))
    (run_dir / "config.json").write_text(json.dumps({"loop": {"epochs": epochs, "eval_episodes": 10}}))


def _exported_cell(export, variant, seed, done, policy):
    """What `export_cell` leaves of a cell whose first ``done`` stages finished (2 epochs each) and whose next
    one stopped after 1: per stage progress.csv and config.json, and the policy to go on from."""
    run = export / "rl" / variant / f"seed{seed}"
    stages = experiments.VARIANTS[variant][1]
    for i, st in enumerate(stages):
        _stage_files(run / st.name, 2 if i < done else 1, 2, wall0=i)
    paper.export_policy(policy, run / "policy.pt" if done == len(stages) else run / stages[done - 1].name / "policy.pt")
    return run


def test_a_finished_cell_of_an_export_is_put_back_and_its_stages_are_not_trained_again(tmp_path, monkeypatch):
    """A new checkout keeps only results/: `make paper --export results/...` puts the cells that finished
    there back, `train_curriculum` skips their stages and evaluation takes the exported policy."""
    root, export = tmp_path / "root", tmp_path / "export"
    ck = _checkpoint(tmp_path)
    _exported_cell(export, "cam-static", 0, 2, ck)
    assert paper.restore_cell(export, root, "cam-static", 0) == ["static-nodistr", "distractors"]
    assert paper.restore_cell(export, root, "cam-static", 0) == []  # root's run is never overwritten

    def no_training(*a, **k):
        raise AssertionError("a restored stage was built for training")

    monkeypatch.setattr(experiments, "build_stage", no_training)
    summary = experiments.train_curriculum("cam-static", "smoke", 0, root, progress=None, log=lambda _: None)
    assert [(s["stage"], s["epochs"], s["env_steps"], s["wall_s"], s["restored"]) for s in summary] == [
        ("static-nodistr", 2, 200, 60.0, True), ("distractors", 2, 200, 61.0, True)]
    last = experiments.last_stage_checkpoint(root, "cam-static", 0)
    assert last.name == experiments.RESTORED_POLICY and last.read_bytes() == (export / "rl/cam-static/seed0/policy.pt").read_bytes()
    agent, record = experiments.load_policy(last, gym.make("control.envs:OccludedPush-v0"))
    assert record["variant"] == "cam-static"


def test_a_cell_exported_mid_curriculum_goes_on_from_its_last_finished_stage(tmp_path, capsys):
    root, export = tmp_path / "root", tmp_path / "export"
    _exported_cell(export, "cam-static", 1, 1, _checkpoint(tmp_path))  # distractors stopped after 1 of 2 epochs
    assert paper.restore_cell(export, root, "cam-static", 1) == ["static-nodistr"]
    assert not experiments.stage_dir(root, "cam-static", 1, "distractors").exists()  # its epoch is not kept
    summary = experiments.train_curriculum("cam-static", "smoke", 1, root, progress=None, log=lambda _: None)
    assert [s["stage"] for s in summary] == ["static-nodistr", "distractors"] and summary[0]["restored"]
    trained = experiments.stage_dir(root, "cam-static", 1, "distractors")
    assert "restored" not in summary[1] and summary[1]["epochs"] == experiments.read_stage_record(trained)["loop"]["epochs"]
    restored = experiments.stage_dir(root, "cam-static", 1, "static-nodistr") / experiments.RESTORED_POLICY
    assert f"initialised from {restored} (weights + normaliser" in capsys.readouterr().out  # the trainer's log


def test_a_cell_put_back_from_an_export_goes_on_with_the_detector_it_began_with(tmp_path):
    """The smoke and cpu presets train with the calibration of `make detector` where it exists; a cell of an
    export that began with the paper's p(v) (a record from before the option) still finishes with it."""
    from perception.detector import PiecewiseLinear, SimulatedDetectorParams

    root, export = tmp_path / "root", tmp_path / "export"
    _exported_cell(export, "cam-static", 1, 1, _checkpoint(tmp_path))
    paper.restore_cell(export, root, "cam-static", 1)
    (root / "detector").mkdir(parents=True)
    SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0, 1.0), (0.0, 0.5)), source="test").to_json(
        root / "detector" / "calibration.json")
    experiments.train_curriculum("cam-static", "smoke", 1, root, progress=None, log=lambda _: None)
    trained = experiments.read_stage_record(experiments.stage_dir(root, "cam-static", 1, "distractors"))
    assert trained["sim_detector"]["choice"] == "paper"
    assert SimulatedDetectorParams.from_dict(trained["sim_detector"]["params"]) == SimulatedDetectorParams()
    experiments.train_curriculum("cam-static", "smoke", 2, root, progress=None, log=lambda _: None)  # a new cell
    fresh = experiments.read_stage_record(experiments.stage_dir(root, "cam-static", 2, "static-nodistr"))
    assert fresh["sim_detector"]["choice"] == "calibrated" and fresh["sim_detector"]["params"]["source"] == "test"


def test_an_exported_cell_keeps_one_policy_the_final_one_or_the_one_to_go_on_from(tmp_path):
    root, export = tmp_path / "root", tmp_path / "export"
    first, last = (experiments.stage_dir(root, "cam-static", 0, st) for st in ("static-nodistr", "distractors"))
    _stage_files(first, 2, 2)
    _stage_files(last, 1, 2)
    for d in (first, last):
        (d / "checkpoint.pt").write_bytes(_checkpoint(tmp_path / d.name).read_bytes())
    run = export / "rl" / "cam-static" / "seed0"
    paper.export_cell(root, "cam-static", 0, export)
    assert (run / "static-nodistr" / "policy.pt").exists() and not (run / "policy.pt").exists()
    _stage_files(last, 2, 2)  # the last stage finishes
    paper.export_cell(root, "cam-static", 0, export)
    assert (run / "policy.pt").exists() and not (run / "static-nodistr" / "policy.pt").exists()


def test_a_grid_puts_back_the_finished_cells_of_its_export_before_it_trains(tmp_path, monkeypatch):
    root, export = tmp_path / "root", tmp_path / "export"
    _exported_cell(export, "cam-static", 0, 2, _checkpoint(tmp_path))
    put_back = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, log=print):
        put_back[seed] = experiments.restored_policy(experiments.stage_dir(root, variant, seed, "distractors")) is not None
        return [{"stage": "distractors", "epochs": 1, "env_steps": 100, "wall_s": 1.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-static"], [0, 1], evaluate=False, engine="local", log=lambda _: None, export=export)
    assert put_back == {0: True, 1: False}


def test_a_grid_puts_back_from_its_export_the_cells_that_lend_stages_to_its_own(tmp_path, monkeypatch):
    earlier, root, export = tmp_path / "earlier", tmp_path / "root", tmp_path / "export"
    policy = _checkpoint(tmp_path, "cam-active-abstr")
    for st in ("static-nodistr", "active-nodistr", "distractors"):  # a checkout that trained cam-active-abstr, seed 0
        _stage_files(experiments.stage_dir(earlier, "cam-active-abstr", 0, st), 2, 2)
        (experiments.stage_dir(earlier, "cam-active-abstr", 0, st) / "checkpoint.pt").write_bytes(policy.read_bytes())
    paper.export_cell(earlier, "cam-active-abstr", 0, export)
    run = export / "rl" / "cam-active-abstr" / "seed0"
    assert sorted(p.relative_to(run).as_posix() for p in run.rglob("policy.pt")) == ["active-nodistr/policy.pt", "policy.pt"]
    lent = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, log=print):
        lent[seed] = paper.borrow_stages(root, variant, seed, tag)
        return [{"stage": "distractors", "epochs": 1, "env_steps": 100, "wall_s": 1.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-active-abstr-vis"], [0, 1], evaluate=False, engine="local", log=lambda _: None,
                    export=export)
    assert lent == {0: ("cam-active-abstr", ["static-nodistr", "active-nodistr"]), 1: None}


def test_variants_share_the_stages_before_the_first_that_differs_and_only_with_the_same_architecture():
    assert experiments.shared_stages("cam-active-abstr-vis", "cam-active-abstr") == 2  # the reward is the distractors'
    assert experiments.shared_stages("cam-active-abstr", "cam-active-abstr-vis") == 2
    assert experiments.shared_stages("cam-active-abstr-randpre", "cam-active-abstr") == 0  # another first stage
    assert experiments.shared_stages("cam-active-abstr-nopretrain", "cam-active-abstr") == 0
    assert experiments.shared_stages("cam-active-full", "cam-active-abstr") == 0  # another architecture
    assert experiments.shared_stages("cam-random", "cam-static") == 0
    assert experiments.shared_stages("cam-active-abstr", "cam-active-abstr") == 0


def test_a_cell_takes_the_stages_another_variant_trained_and_trains_only_the_rest(tmp_path, capsys):
    root = tmp_path / "root"
    lender = [experiments.stage_dir(root, "cam-active-abstr", 0, st) for st in ("static-nodistr", "active-nodistr")]
    for d in lender:
        _stage_files(d, 2, 2)
        (d / "config.json").write_text(json.dumps({"variant": "cam-active-abstr", "loop": {"epochs": 2}}))
        (d / "checkpoint.pt").write_bytes(_checkpoint(tmp_path / d.name, "cam-active-abstr").read_bytes())
    summary = paper.train_cell("cam-active-abstr-vis", 0, preset="smoke", root=root)
    assert [s["stage"] for s in summary] == ["static-nodistr", "active-nodistr", "distractors"]
    assert summary[0]["restored"] and summary[1]["restored"] and "restored" not in summary[2]
    assert summary[1]["trained_by"] == "cam-active-abstr" and "trained_by" not in summary[2]
    paper.record_cell(tmp_path / "grid.json", Cell("cam-active-abstr-vis", 0), {"wall_s": 1.0, "result": summary}, "local", 2)
    cell = json.loads((tmp_path / "grid.json").read_text())["cells"][0]
    assert cell["stages_wall_s"] == round(summary[2]["wall_s"], 1)  # the lender's stages count in its own cell
    taken = experiments.stage_dir(root, "cam-active-abstr-vis", 0, "active-nodistr")
    assert (taken / "progress.csv").read_bytes() == (lender[1] / "progress.csv").read_bytes()
    out = capsys.readouterr().out
    assert "stages ['static-nodistr', 'active-nodistr'] are cam-active-abstr's of seed 0" in out
    assert "stage active-nodistr is cam-active-abstr's (the same run, taken from it); skipping" in out
    assert f"initialised from {taken / experiments.RESTORED_POLICY} (weights + normaliser" in out
    trained = experiments.stage_dir(root, "cam-active-abstr-vis", 0, "distractors")
    assert experiments.read_stage_record(trained)["stage"]["env_kwargs"] == {"visibility_reward": 0.25}


def test_a_cell_put_back_from_an_export_keeps_the_time_and_date_of_the_run_that_trained_it(tmp_path):
    """Naming a finished cell again in a later piece of the grid (a new checkout restoring it) trains nothing:
    its grid.json entry must stay the training run's, not become the restore's few seconds and today's date."""
    grid, cell = tmp_path / "grid.json", Cell("cam-static", 0)
    trained = [{"stage": "static-nodistr", "epochs": 2, "env_steps": 200, "wall_s": 1000.0, "dir": "x"},
               {"stage": "distractors", "epochs": 2, "env_steps": 200, "wall_s": 2000.0, "dir": "y"}]
    paper.record_cell(grid, cell, {"wall_s": 3010.0, "result": trained}, "local", 2)
    first = json.loads(grid.read_text())["cells"][0]
    put_back = [{**st, "restored": True} for st in trained]
    paper.record_cell(grid, cell, {"wall_s": 7.0, "result": put_back}, "local", 2)
    assert json.loads(grid.read_text())["cells"] == [first]
    paper.record_cell(tmp_path / "new.json", cell, {"wall_s": 7.0, "result": put_back}, "local", 2)
    assert json.loads((tmp_path / "new.json").read_text())["cells"][0]["stages_wall_s"] == 3000.0  # lacked it: added
    resumed = [put_back[0], {**trained[1], "wall_s": 2500.0}]  # a stage trained here: the new entry replaces it
    paper.record_cell(grid, cell, {"wall_s": 600.0, "result": resumed}, "local", 2)
    assert json.loads(grid.read_text())["cells"][0]["wall_s"] == 600.0


def test_grid_time_sums_each_machine_and_sizes_the_grid_for_n_cores_from_the_measured_cells():
    fast = {"cpu": "Xeon", "cache": "480 MB", "cpus": 2, "gpu": None}
    st = lambda name, s, **kw: {"stage": name, "wall_s": s, **kw}  # noqa: E731
    cells = [{"variant": "cam-active-abstr", "seed": 0, "stages_wall_s": 3600.0, "machine": fast,
              "stages": [st("static-nodistr", 2400.0), st("distractors", 1200.0)]},
             {"variant": "cam-active-abstr-vis", "seed": 0, "stages_wall_s": 1800.0, "machine": fast,
              "stages": [st("static-nodistr", 2400.0, restored=True, trained_by="cam-active-abstr"),
                         st("distractors", 1800.0)]},
             {"variant": "cam-static", "seed": 0, "stages_wall_s": 7200.0,
              "stages": [st("static-nodistr", 7200.0)]}]
    text = paper.grid_time_markdown({"cells": cells}, cpus_per_cell=2, cores=(2, 4, 8))
    assert "| Xeon, cache 480 MB, 2 CPUs | 2 | 1.5 |" in text  # the lender's stage counts in its own cell only
    assert "| not recorded (an entry from before grid.json named machines) | 1 | 2.0 |" in text
    assert "| all | 3 | 3.5 |" in text
    assert "| 2 | 1 | 3.5 |" in text  # one at a time: the vis cell takes its pretraining from its lender
    assert "| 4 | 2 | 2.2 |" in text  # 2 h | 1.17 h (vis, training its own pretraining) + 1 h
    assert "| 8 | 4 | 2.0 |" in text  # the longest cell


def test_only_finished_shared_stages_are_taken_and_never_over_a_run_of_the_cells_own(tmp_path):
    root = tmp_path / "root"
    first, second = (experiments.stage_dir(root, "cam-active-abstr", 1, st) for st in ("static-nodistr", "active-nodistr"))
    _stage_files(first, 2, 2)
    (first / "checkpoint.pt").write_bytes(_checkpoint(tmp_path, "cam-active-abstr").read_bytes())
    _stage_files(second, 1, 2)  # stopped mid-way: not the same run yet
    (second / "checkpoint.pt").write_bytes(b"not a finished stage")
    assert paper.borrow_stages(root, "cam-active-abstr-vis", 1) == ("cam-active-abstr", ["static-nodistr"])
    taken = experiments.stage_dir(root, "cam-active-abstr-vis", 1, "static-nodistr") / experiments.RESTORED_POLICY
    assert "critic_opt" not in torch.load(taken, weights_only=True)["agent"]  # the policy, not the optimiser
    assert not experiments.stage_dir(root, "cam-active-abstr-vis", 1, "active-nodistr").exists()
    assert paper.borrow_stages(root, "cam-active-abstr-vis", 1) is None  # it has a run of its own now
    assert paper.borrow_stages(root, "cam-active-abstr-vis", 2) is None  # nothing trained at that seed
    assert paper.borrow_stages(root, "cam-active-full", 1) is None  # another architecture


def test_every_stage_a_grid_variant_trains_is_read_by_table_1_fig_2_or_a_claim():
    """A grid cell's last stage is what something reads: the real-detector evaluation (Table 1 and the
    claims on it) or a curve of Fig. 2; a stage after the last one read would be hours of training for
    nothing (the paper trains cam-static-absolute / cam-static-image without distractors only, Fig. 2a)."""
    drawn = {(variant, stage) for entries in paper.FIG2.values() for _, variant, stages in entries for stage in stages}
    for variant in paper.GRID:
        last = experiments.VARIANTS[variant][1][-1].name
        assert variant in paper.EVALUATED or (variant, last) in drawn, (variant, last)
    assert experiments.VARIANTS["cam-static-absolute"][1] == experiments.VARIANTS["cam-static"][1][:1]


def test_a_grid_run_in_pieces_draws_fig_2_the_claims_and_grid_json_from_its_whole_export(tmp_path, monkeypatch):
    """A later piece of the grid (other variants or seeds, a new checkout) must not draw Fig. 2 and the claims
    from its own cells alone, nor replace the export's grid.json with a record of only its cells."""
    root, export = tmp_path / "root", tmp_path / "export"
    ck = _checkpoint(tmp_path)
    for seed in (0, 1):  # an earlier piece: cam-static seeds 0 and 1, finished, with their grid.json and evaluation
        _exported_cell(export, "cam-static", seed, 2, ck)
        (export / "eval" / "cam-static" / f"seed{seed}").mkdir(parents=True)
        (export / "eval" / "cam-static" / f"seed{seed}" / "eval.json").write_text(json.dumps(
            {"results": {"real": {"summary": {"success_rate": 0.6 + 0.1 * seed, "episodes": 10}}}}))
    earlier = [{"variant": "cam-static", "seed": s, "wall_s": 60.0, "stages_wall_s": 60.0, "stages": []} for s in (0, 1)]
    (export / "grid.json").write_text(json.dumps({"cells": earlier}))

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, log=print):
        _stage_files(experiments.stage_dir(root, variant, seed, "static-nodistr"), 2, 2)
        return [{"stage": "static-nodistr", "epochs": 2, "env_steps": 200, "wall_s": 60.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    out = paper.run_paper("smoke", root, ["cam-static-absolute"], [0], evaluate=False, engine="local",
                          log=lambda _: None, export=export)
    with (out / "fig2_curves.csv").open() as f:
        drawn = {(r["variant"], r["seeds"]) for r in csv.DictReader(f)}
    assert ("cam-static", "2") in drawn and ("cam-static-absolute", "1") in drawn
    claim = next(c for c in json.loads((out / "claims.json").read_text()) if c["b"] == "cam-static-absolute")
    assert claim["per_seed"] == {"cam-static": [0.5, 0.5], "cam-static-absolute": [0.5]}
    cells = {(c["variant"], c["seed"]) for c in json.loads((export / "grid.json").read_text())["cells"]}
    assert cells == {("cam-static", 0), ("cam-static", 1), ("cam-static-absolute", 0)}
    static = next(c for c in json.loads((out / "claims.json").read_text()) if c["b"] == "cam-static")
    assert static["per_seed"]["cam-static"] == [0.6, 0.7]  # the exported evaluations, put back
