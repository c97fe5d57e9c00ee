import json

import pytest

from control.experiments.curriculum import load_policy
from control.experiments.presets import PRESET_CONFIGS
from pipelines import rl as stage
from tests.control.experiments.run_folders import calibration


def test_unknown_variant_is_refused_with_the_choices(capsys):
    assert stage.main(["--variant", "cam-magic", "--preset", "smoke"]) == 2
    assert "unknown variant 'cam-magic'" in capsys.readouterr().err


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


def test_a_stage_continues_only_with_the_simulated_detector_it_started_with(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    calibration(tmp_path / "smoke")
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
    first = calibration(tmp_path / "smoke", p_full=0.5)
    args = ["--variant", "state", "--preset", "smoke"]
    assert stage.main(args + ["--epochs", "1", "--sim-detector", "calibrated"]) == 0
    run = tmp_path / "smoke/rl/state/seed0/state"
    calibration(tmp_path / "smoke", p_full=0.8)  # `make detector` again: another calibration in the same file
    assert stage.main(["--resume", str(run), "--preset", "smoke", "--epochs", "2"]) == 0
    record = json.loads((run / "config.json").read_text())
    assert record["loop"]["epochs"] == 2 and record["sim_detector"]["choice"] == "calibrated"
    assert record["sim_detector"]["params"]["detection_probability"]["y"] == list(first.detection_probability.y)


def test_by_default_a_new_run_trains_with_the_calibration_and_a_trained_run_keeps_its_own(tmp_path, monkeypatch, capsys):
    """smoke and cpu default to 'auto': the paper's p(v) before `make detector` has run, its calibration
    after; a run that trained before the calibration existed goes on (and counts as finished) with the
    detector it began with, instead of being refused for the new default."""
    assert PRESET_CONFIGS["cpu"].sim_detector == PRESET_CONFIGS["smoke"].sim_detector == "auto"
    monkeypatch.setattr(stage, "artifacts_dir", lambda preset: tmp_path / preset)
    args = ["--variant", "state", "--preset", "smoke", "--epochs", "1"]
    record = lambda tag: json.loads((tmp_path / f"smoke/rl/state{tag}/seed0/state/config.json").read_text())
    assert stage.main(args) == 0  # no detector run yet
    assert record("")["sim_detector"]["choice"] == "paper"
    params = calibration(tmp_path / "smoke", p_full=0.5)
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
    agent, record = load_policy(run / "checkpoint.pt", env)
    assert agent.critic.encoder is None and record["variant"] == "cam-active-abstr"
    obs, _ = env.reset(seed=0)
    a = agent.act(obs["observation"][None], obs["desired_goal"][None], obs["image"][None], explore=False)
    assert a.shape == (1, 4) and np.all(np.abs(a) <= 1)


def test_resume_from_a_folder_that_is_no_stage_folder_is_one_line(tmp_path, capsys):
    assert stage.main(["--preset", "smoke", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{tmp_path} is not a stage folder of `make rl` (no config.json)" in err[0]
