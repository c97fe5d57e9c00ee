import json

import numpy as np

import pytest

from control import experiments
from control.camera import CameraPolicy
from pipelines import rl as stage


def test_unknown_variant_is_refused_with_the_choices(capsys):
    assert stage.main(["--variant", "cam-magic", "--preset", "smoke"]) == 2
    assert "unknown variant 'cam-magic'" in capsys.readouterr().err


def test_every_variant_builds_its_first_stage(tmp_path):
    for variant, (arch, stages) in experiments.VARIANTS.items():
        trainer, record = experiments.build_stage(variant, stages[0], experiments.PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
        assert record["agent"]["architecture"] == arch
        if variant == "cam-active-abstr":
            assert [s.name for s in stages] == ["static-nodistr", "active-nodistr", "distractors"]
            assert trainer.agent.camera_policy is CameraPolicy.STATIC  # static-camera pretraining of the active agent
            assert record["stage"]["camera_override"] == "static" and type(record["stage"]["camera_override"]) is str
        if variant == "cam-active-abstr-vis":
            assert stages[-1].env_kwargs["visibility_reward"] == 0.25


def test_paper_preset_is_the_original_schedule():
    p = experiments.PRESET_CONFIGS["paper"]
    assert (p.loop.cycles_per_epoch, p.loop.episodes_per_cycle * 20, p.loop.updates_per_cycle) == (20, 800, 40)
    assert (p.her.strategy, p.her.k, p.ddpg.batch_size, p.ddpg.random_eps, p.ddpg.noise_std) == ("final", 1, 128, 0.2, 0.01)


@pytest.mark.slow
def test_smoke_chain_runs_and_a_checkpoint_of_another_architecture_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    assert stage.main(["--variant", "state", "--preset", "smoke"]) == 0
    ck = tmp_path / "smoke" / "rl" / "state" / "seed0" / "state" / "checkpoint.pt"
    assert ck.exists()
    assert stage.main(["--variant", "cam-static", "--preset", "smoke", "--init", str(ck)]) == 2
    assert "another agent" in capsys.readouterr().err
    assert stage.main(["--variant", "cam-static", "--preset", "smoke"]) == 0
    rows = (tmp_path / "smoke/rl/cam-static/seed0/distractors/progress.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,env_steps,wall_s,eval_success_rate") and len(rows) == 2
    cfg = json.loads((tmp_path / "smoke/rl/cam-static/seed0/distractors/config.json").read_text())
    assert cfg["variant"] == "cam-static" and "git_sha" in cfg


def test_settings_override_the_preset_and_bad_ones_are_refused_with_the_choices():
    p = experiments.apply_settings(experiments.PRESET_CONFIGS["cpu"], ["agent.critic=privileged", "ddpg.batch_size=256",
                                                            "loop.eval_episodes=100", "agent.cnn_channels=[8, 16, 32]",
                                                            "finetune_epochs=3"])
    assert (p.agent.critic, p.ddpg.batch_size, p.loop.eval_episodes, p.agent.cnn_channels, p.finetune_epochs) == \
        ("privileged", 256, 100, (8, 16, 32), 3)
    for bad, words in (("agent.critic=magic", "critic must be"), ("agent.wings=2", "no field 'wings'"),
                       ("robot.hidden=2", "unknown section 'robot'"), ("agent.hidden", "SECTION.FIELD=VALUE")):
        with pytest.raises(experiments.AgentConfigError, match=words):
            experiments.apply_settings(experiments.PRESET_CONFIGS["cpu"], [bad])


def test_stage_loop_sets_one_stages_loop_fields_and_bad_entries_are_refused():
    cpu = experiments.PRESET_CONFIGS["cpu"]
    static, active, distr = experiments.VARIANTS["cam-active-abstr"][1]
    loops = [experiments.stage_loop_config(cpu, st) for st in (static, active, distr)]
    # the cpu preset: the first stage updates twice as often, the distractor stage trains 10 epochs
    assert [(lc.epochs, lc.updates_per_cycle) for lc in loops] == [(12, 80), (5, 40), (10, 40)]
    assert experiments.stage_loop_config(cpu, static, overrides={"updates_per_cycle": 8}).updates_per_cycle == 8
    p = experiments.apply_settings(cpu, ["stage_epochs.distractors=7", "stage_loop.active-nodistr.updates_per_cycle=60"])
    assert experiments.stage_loop_config(p, distr).epochs == 7
    assert experiments.stage_loop_config(p, distr).updates_per_cycle == 40
    assert experiments.stage_loop_config(p, active).updates_per_cycle == 60
    assert p.stage_loop["static-nodistr"] == {"updates_per_cycle": 80}  # untouched entries stay
    assert experiments.stage_loop_config(p, static).epochs == cpu.loop.epochs
    for bad, words in (("stage_loop.nowhere.epochs=3", "no curriculum has a stage 'nowhere'"),
                       ("stage_loop.distractors.speed=3", "no field 'speed'"),
                       ("stage_epochs.distractors=0", "integer >= 1"),
                       ("stage_loop.distractors=3", "stage_loop.STAGE.FIELD=VALUE"),
                       ('stage_loop=[1]', "JSON object of stage")):
        with pytest.raises(experiments.AgentConfigError, match=words):
            experiments.apply_settings(cpu, [bad])


def _calibration(root, p_full=0.5):
    from perception.detector import PiecewiseLinear, SimulatedDetectorParams

    params = SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0, 1.0), (0.0, p_full)), source="test")
    (root / "detector").mkdir(parents=True, exist_ok=True)
    params.to_json(root / "detector" / "calibration.json")
    return params


def test_sim_detector_choices_resolve_to_the_paper_curve_the_calibration_or_a_file(tmp_path):
    from perception.detector import SimulatedDetectorParams

    assert experiments.sim_detector_params("paper", tmp_path)[0] == SimulatedDetectorParams()
    assert experiments.sim_detector_params("auto", tmp_path)[1]["choice"] == "paper"  # no detector run yet
    with pytest.raises(FileNotFoundError, match="make detector"):
        experiments.sim_detector_params("calibrated", tmp_path)
    params = _calibration(tmp_path)
    for choice, name in (("calibrated", "calibrated"), ("auto", "calibrated"),
                         (str(tmp_path / "detector" / "calibration.json"), "file")):
        got, record = experiments.sim_detector_params(choice, tmp_path)
        assert got == params and record["choice"] == name and record["params"]["source"] == "test"
    assert experiments.PRESET_CONFIGS["paper"].sim_detector == "paper"


def test_the_training_envs_detect_with_the_chosen_simulated_detector(tmp_path):
    params = _calibration(tmp_path)
    stage0 = experiments.VARIANTS["cam-static"][1][0]
    trainer, _ = experiments.build_stage("cam-static", stage0, experiments.PRESET_CONFIGS["smoke"], 0, tmp_path / "run", {},
                                         detector=params)
    env = trainer.make_env()
    try:
        assert env.unwrapped.detector.params == params
    finally:
        env.close()


def test_a_stage_continues_only_with_the_simulated_detector_it_started_with(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    _calibration(tmp_path / "smoke")
    args = ["--variant", "state", "--preset", "smoke", "--epochs", "1"]
    assert stage.main(args + ["--sim-detector", "calibrated"]) == 0
    run = tmp_path / "smoke/rl/state/seed0/state"
    assert json.loads((run / "config.json").read_text())["sim_detector"]["choice"] == "calibrated"
    capsys.readouterr()
    assert stage.main(args + ["--sim-detector", "paper"]) == 2
    err = capsys.readouterr().err
    assert "trained with the calibrated simulated detector" in err and "--sim-detector" in err
    assert stage.main(["--resume", str(run), "--preset", "smoke"]) == 0  # --resume takes the recorded one


def test_a_resumed_run_keeps_its_recorded_detector_after_make_detector_rewrites_the_calibration(tmp_path, monkeypatch):
    """`--resume` goes on with the simulated detector of the run's record, not with what calibration.json
    says now: a new `make detector` between the two must not stop (or change) a calibrated run."""
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    first = _calibration(tmp_path / "smoke", p_full=0.5)
    args = ["--variant", "state", "--preset", "smoke"]
    assert stage.main(args + ["--epochs", "1", "--sim-detector", "calibrated"]) == 0
    run = tmp_path / "smoke/rl/state/seed0/state"
    _calibration(tmp_path / "smoke", p_full=0.8)  # `make detector` again: another calibration in the same file
    assert stage.main(["--resume", str(run), "--preset", "smoke", "--epochs", "2"]) == 0
    record = json.loads((run / "config.json").read_text())
    assert record["loop"]["epochs"] == 2 and record["sim_detector"]["choice"] == "calibrated"
    assert record["sim_detector"]["params"]["detection_probability"]["y"] == list(first.detection_probability.y)


def test_by_default_a_new_run_trains_with_the_calibration_and_a_trained_run_keeps_its_own(tmp_path, monkeypatch, capsys):
    """smoke and cpu default to 'auto': the paper's p(v) before `make detector` has run, its calibration
    after; a run that trained before the calibration existed goes on (and counts as finished) with the
    detector it began with, instead of being refused for the new default."""
    assert experiments.PRESET_CONFIGS["cpu"].sim_detector == experiments.PRESET_CONFIGS["smoke"].sim_detector == "auto"
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    args = ["--variant", "state", "--preset", "smoke", "--epochs", "1"]
    record = lambda tag: json.loads((tmp_path / f"smoke/rl/state{tag}/seed0/state/config.json").read_text())
    assert stage.main(args) == 0  # no detector run yet
    assert record("")["sim_detector"]["choice"] == "paper"
    params = _calibration(tmp_path / "smoke", p_full=0.5)
    capsys.readouterr()
    assert stage.main(args + ["--epochs", "2"]) == 0  # the same run, one epoch more
    assert "as the run began" in capsys.readouterr().out
    assert record("")["sim_detector"]["choice"] == "paper" and record("")["loop"]["epochs"] == 2
    assert stage.main(args + ["--tag", "new"]) == 0  # a new run: the calibration
    assert record("+new")["sim_detector"]["choice"] == "calibrated"
    assert record("+new")["sim_detector"]["params"]["detection_probability"]["y"] == list(params.detection_probability.y)
    assert stage.main(args + ["--sim-detector", "calibrated"]) == 2  # an explicit other one is still refused


@pytest.mark.parametrize("content", [b"", b"not a checkpoint at all", None])
def test_a_garbage_or_truncated_checkpoint_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, content):
    """--init with a garbage file, and a truncated checkpoint.pt found by a resuming run."""
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    if content is None:  # a real checkpoint cut in half
        assert stage.main(["--variant", "state", "--preset", "smoke"]) == 0
        ck = tmp_path / "smoke/rl/state/seed0/state/checkpoint.pt"
        ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
        capsys.readouterr()
        rc = stage.main(["--variant", "state", "--preset", "smoke"])  # resumes from it
    else:
        ck = tmp_path / "garbage.pt"
        ck.write_bytes(content)
        rc = stage.main(["--variant", "state", "--preset", "smoke", "--init", str(ck)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and str(ck) in err[0] and "not a readable RL checkpoint" in err[0]
    assert "Traceback" not in err[0]


def test_a_privileged_critic_run_exports_a_policy_that_acts_in_a_plain_env(tmp_path, monkeypatch):
    """The privileged critic trains on simulator truth; acting needs none of it (evaluation envs
    without the privileged observation load the policy)."""
    import gymnasium as gym
    import numpy as np

    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    assert stage.main(["--variant", "cam-active-abstr", "--preset", "smoke", "--stage", "static-nodistr",
                       "--set", "agent.critic=privileged", "--tag", "priv"]) == 0
    run = tmp_path / "smoke/rl/cam-active-abstr+priv/seed0/static-nodistr"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["agent"]["critic"] == "privileged" and cfg["settings"] == ["agent.critic=privileged"]
    assert cfg["tag"] == "priv"
    env = gym.make("control.envs:OccludedPushDistractors-v0")
    assert "privileged" not in env.observation_space.spaces
    agent, record = experiments.load_policy(run / "checkpoint.pt", env)
    assert agent.critic.encoder is None and record["variant"] == "cam-active-abstr"
    obs, _ = env.reset(seed=0)
    a = agent.act(obs["observation"][None], obs["desired_goal"][None], obs["image"][None], explore=False)
    assert a.shape == (1, 4) and np.all(np.abs(a) <= 1)


def test_resume_from_a_folder_that_is_no_stage_folder_is_one_line(tmp_path, capsys):
    assert stage.main(["--preset", "smoke", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path} is not a stage folder of `make rl` (no config.json)" in err[0]


def test_the_same_seed_gives_the_same_first_epoch_of_make_rl_and_another_seed_other_scenes(tmp_path):
    """`make rl` at the smoke preset (the real env with images, sync vectorisation), first stage, one
    epoch: the same seed twice gives identical progress rows (timings aside), weights and replay; another
    seed trains on other scenes."""
    import csv

    import torch

    from control.agents.train import TIMING_COLUMNS, load_checkpoint
    from control.experiments import stage_dir, train_curriculum

    def run(root, seed):
        train_curriculum("cam-static", "smoke", seed, root, stage="static-nodistr", progress=None, log=lambda s: None)
        d = stage_dir(root, "cam-static", seed, "static-nodistr")
        rows = list(csv.DictReader((d / "progress.csv").open()))
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows], load_checkpoint(d / "checkpoint.pt")

    rows_a, ck_a = run(tmp_path / "a", 0)
    rows_b, ck_b = run(tmp_path / "b", 0)
    rows_c, ck_c = run(tmp_path / "c", 1)
    assert rows_a == rows_b and len(rows_a) == 1
    for k, v in ck_a["agent"].items():
        if isinstance(v, dict):
            for name, t in v.items():
                if isinstance(t, torch.Tensor):
                    assert torch.equal(t, ck_b["agent"][k][name]), f"{k}.{name} differs between two runs of seed 0"
    assert any(not torch.equal(t, ck_c["agent"]["actor"][n]) for n, t in ck_a["agent"]["actor"].items())

    def first_observations(root, seed):
        d = stage_dir(root, "cam-static", seed, "static-nodistr") / "replay"
        chunk = torch.load(sorted(d.glob("chunk_*.pt"))[0], weights_only=True)
        return chunk["arrays"]["obs"][:, 0].numpy()  # each training episode's first observation

    a, b, c = (first_observations(tmp_path / r, s) for r, s in (("a", 0), ("b", 0), ("c", 1)))
    np.testing.assert_array_equal(a, b)
    assert not np.isclose(a[:, None], c[None]).all(axis=2).any(), "seeds 0 and 1 share a training scene"
