"""Every stage's command line takes ``--set`` for its own sections and hands the resolved configuration to its
stage (the stages themselves replaced by recorders); a section of another stage is one line naming the command
that takes it; `make pipeline` and `make paper` forward each section to the stage it belongs to."""

import pytest

from pipelines import dataset, detector, eval_real_detector, paper, pipeline


def _one_error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("warning")]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_the_dataset_stage_builds_the_dataset_its_settings_and_flags_give(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(dataset, "build_dataset", lambda cfg, root, **k: seen.update(cfg=cfg))
    argv = ["--preset", "smoke", "--out", str(tmp_path), "--seed", "3", "--n-train", "5", "--set", "dataset.n_val=2",
            "--set", "dataset.world.image_size_px=32"]
    assert dataset.main(argv) == 0
    cfg = seen["cfg"]
    assert (cfg.seed, cfg.n_train, cfg.n_val, cfg.world.image_size_px) == (3, 5, 2, 32)


def test_the_detector_stage_trains_the_configuration_its_settings_and_flags_give(tmp_path, monkeypatch):
    import data.generate
    import perception.detector_stage as stage

    seen = {}
    monkeypatch.setattr(data.generate, "open_dataset", lambda root, image_size_px: {})
    monkeypatch.setattr(stage, "train_and_calibrate", lambda model, train, threshold, *a, **k:
                        seen.update(model=model, train=train, threshold=threshold))
    monkeypatch.setattr(stage, "headline_metrics", lambda result: {})
    argv = ["--preset", "smoke", "--dataset", str(tmp_path), "--out", str(tmp_path / "d"), "--epochs", "4",
            "--set", "detector.lr=0.01", "--set", "detector.box_head_dim=64", "--set", "detector.score_threshold=0.6"]
    assert detector.main(argv) == 0
    assert (seen["train"].epochs, seen["train"].lr, seen["model"].box_head_dim, seen["threshold"]) == (4, 0.01, 64, 0.6)


def test_the_evaluation_runs_with_the_configuration_its_settings_and_flags_give(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(eval_real_detector, "evaluate_runs", lambda preset, root, v, s, cfg, **k: seen.update(cfg=cfg))
    monkeypatch.setattr(eval_real_detector, "report", lambda out_root: "")
    argv = ["--preset", "smoke", "--out", str(tmp_path), "--videos", "0", "--set", "eval.episodes=7",
            "--set", "eval.eval_seed=50000"]
    assert eval_real_detector.main(argv) == 0
    assert (seen["cfg"].episodes, seen["cfg"].videos, seen["cfg"].eval_seed) == (7, 0, 50_000)


def test_the_test_scenes_are_one_flag_with_their_own_episode_count_and_folder(tmp_path, monkeypatch):
    from control.experiments.evaluation import TEST_EPISODES
    from control.scenes import TEST

    seen = {}
    monkeypatch.setattr(eval_real_detector, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(eval_real_detector, "evaluate_runs",
                        lambda preset, root, v, s, cfg, out_root, **k: seen.update(cfg=cfg, out=out_root))
    monkeypatch.setattr(eval_real_detector, "report", lambda out_root: "")
    test = (TEST.start, TEST_EPISODES["cpu"])
    runs = [(["--scenes", "test"], test, "eval-test"),
            (["--scenes", "test", "--episodes", "9"], (TEST.start, 9), "eval-test"),
            (["--scenes", "test", "--set", "eval.camera=random"], test, "eval-test-random-camera"),
            ([], (20_000, 100), "eval"), (["--set", "eval.camera=random"], (20_000, 100), "eval-random-camera")]
    for argv, (first, episodes), folder in runs:
        assert eval_real_detector.main(["--preset", "cpu", *argv]) == 0
        assert (seen["cfg"].eval_seed, seen["cfg"].episodes, seen["out"]) == (first, episodes, tmp_path / "cpu" / folder)


@pytest.mark.parametrize("main, argv, other", [
    (dataset.main, ["--set", "detector.epochs=2"], "make detector"),
    (detector.main, ["--set", "dataset.n_train=2"], "make dataset"),
    (eval_real_detector.main, ["--set", "agent.hidden=8"], "make rl"),
    (paper.main, ["--set", "detector.epochs=2"], "make detector"),
    (paper.main, ["--set", "dataset.n_train=2"], "make dataset"),
])
def test_a_section_of_another_stage_is_one_line_naming_its_command(capsys, tmp_path, monkeypatch, main, argv, other):
    for m in (dataset, detector, eval_real_detector, paper):
        monkeypatch.setattr(m, "artifacts_dir", lambda preset: tmp_path / preset, raising=False)
    assert main(["--preset", "smoke", *argv]) == 2
    line = _one_error_line(capsys)
    assert other in line and argv[1] in line


def test_rl_refuses_a_section_of_another_stage_before_training(capsys, tmp_path, monkeypatch):
    from pipelines import rl

    monkeypatch.setattr(rl, "artifacts_dir", lambda preset: tmp_path / preset)
    assert rl.main(["--preset", "smoke", "--variant", "state", "--set", "eval.episodes=3"]) == 2
    assert "make eval-real-detector" in _one_error_line(capsys)
    assert not (tmp_path / "smoke").exists()


def test_paper_gives_the_learners_settings_to_every_cell_and_evals_to_the_evaluation(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(paper, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(paper, "run_paper", lambda *a, **k: seen.update(k))
    assert paper.main(["--preset", "smoke", "--seeds", "0", "--set", "agent.hidden=8", "--set", "eval.episodes=4",
                       "--set", "stage_epochs.distractors=2"]) == 0
    assert seen["settings"] == ["agent.hidden=8", "stage_epochs.distractors=2"] and seen["eval_cfg"].episodes == 4
    assert seen["eval_cfg"].eval_seed == 50_000  # Table 1 on the test scenes, the episodes set over their default


def test_paper_reports_on_the_test_scenes_unless_told_validation(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(paper, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(paper, "run_paper", lambda *a, **k: seen.update(k))
    assert paper.main(["--preset", "cpu", "--seeds", "0", "--no-train"]) == 0
    assert (seen["eval_cfg"].eval_seed, seen["eval_cfg"].episodes) == (50_000, 300)
    assert paper.main(["--preset", "cpu", "--seeds", "0", "--no-train", "--scenes", "validation"]) == 0
    assert (seen["eval_cfg"].eval_seed, seen["eval_cfg"].episodes) == (20_000, 100)


def test_pipeline_forwards_each_section_to_its_stage(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(pipeline, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(pipeline, "build_dataset", lambda cfg, root, **k: seen.update(dataset=cfg))
    monkeypatch.setattr(pipeline, "_detector_stage",
                        lambda preset, out, device="auto", settings=None: seen.update(detector=settings) or 0)
    monkeypatch.setattr(pipeline, "run_paper", lambda *a, **k: seen.update(rl=k["settings"], eval=k["eval_cfg"]))
    (tmp_path / "smoke" / "detector").mkdir(parents=True)
    argv = ["--preset", "smoke", "--set", "dataset.n_train=9", "--set", "detector.epochs=1", "--set", "agent.hidden=8",
            "--set", "eval.episodes=5"]
    assert pipeline.main(argv) == 0
    assert seen["dataset"].n_train == 9 and seen["detector"] == ["detector.epochs=1"]
    assert seen["rl"] == ["agent.hidden=8"] and seen["eval"].episodes == 5


def test_pipeline_checks_every_setting_before_the_first_stage(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(pipeline, "build_dataset", lambda *a, **k: pytest.fail("the dataset stage started"))
    assert pipeline.main(["--preset", "smoke", "--set", "eval.episodes=two"]) == 2
    assert "eval.episodes takes an int, got 'two'" in _one_error_line(capsys)
