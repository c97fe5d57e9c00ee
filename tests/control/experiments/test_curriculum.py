"""Building a stage's trainer, loading a policy, train_curriculum's refusals and determinism."""

import gymnasium as gym
import numpy as np
import pytest

from control.agents import AgentConfigError
from control.camera import CameraPolicy
from control.experiments import evaluation as ev
from control.experiments import paper
from control.experiments.curriculum import build_stage, load_policy, train_curriculum
from control.experiments.presets import PRESET_CONFIGS
from control.experiments.runs import ExperimentError
from control.experiments.variants import VARIANTS
from tests.control.experiments.run_folders import calibration, checkpoint


def test_every_variant_builds_its_first_stage(tmp_path):
    for variant, (arch, stages) in VARIANTS.items():
        trainer, record = build_stage(variant, stages[0], PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
        assert record["agent"]["architecture"] == arch
        if variant == "cam-active-abstr":
            assert [s.name for s in stages] == ["static-nodistr", "active-nodistr", "distractors"]
            assert trainer.agent.camera_policy is CameraPolicy.STATIC  # static-camera pretraining of the active agent
            assert record["stage"]["camera_override"] == "static" and type(record["stage"]["camera_override"]) is str
        if variant == "cam-active-abstr-vis":
            assert stages[-1].env_kwargs["visibility_reward"] == 0.25


def test_the_training_envs_detect_with_the_chosen_simulated_detector(tmp_path):
    params = calibration(tmp_path)
    stage0 = VARIANTS["cam-static"][1][0]
    trainer, _ = build_stage("cam-static", stage0, PRESET_CONFIGS["smoke"], 0, tmp_path / "run", {}, detector=params)
    env = trainer.make_env()
    try:
        assert env.unwrapped.detector.params == params
    finally:
        env.close()


def test_a_policy_for_another_observation_size_is_refused(tmp_path):
    ck = checkpoint(tmp_path)
    env = gym.make(ev.EVAL_ENV_ID, image_size_px=32)
    with pytest.raises(AgentConfigError, match="does not fit this env"):
        load_policy(ck, env)


def test_unknown_variants_and_stages_are_experiment_errors_before_anything_is_written(tmp_path):
    with pytest.raises(ExperimentError, match="unknown variant 'cam-magic'"):
        train_curriculum("cam-magic", "smoke", 0, tmp_path)
    with pytest.raises(ExperimentError, match="has stages"):
        train_curriculum("cam-static", "smoke", 0, tmp_path, stage="nope")
    with pytest.raises(AgentConfigError, match="unknown section"):
        train_curriculum("cam-static", "smoke", 0, tmp_path, settings=["robot.hidden=2"])
    with pytest.raises(ExperimentError, match="unknown variant"):
        paper.run_paper("smoke", tmp_path, ["cam-magic"], [0])
    with pytest.raises(ValueError, match="unknown variant"):
        ev.evaluate_runs("smoke", tmp_path, ["cam-magic"], [0], ev.EVAL_PRESETS["smoke"])
    assert not any(tmp_path.iterdir())


def test_the_same_seed_gives_the_same_first_epoch_of_make_rl_and_another_seed_other_scenes(tmp_path):
    """`make rl` at the smoke preset (the real env with images, sync vectorisation), first stage, one
    epoch: the same seed twice gives identical progress rows (timings aside), weights and replay; another
    seed trains on other scenes."""
    import csv

    import torch

    from control.agents.train import TIMING_COLUMNS, load_checkpoint
    from control.experiments.runs import stage_dir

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


def test_the_compile_cache_lives_in_the_artifacts_folder_unless_one_is_named(tmp_path, monkeypatch):
    from control.experiments.curriculum import use_compile_cache

    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    assert use_compile_cache(tmp_path) == tmp_path.resolve() / "inductor-cache"
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    assert use_compile_cache(tmp_path / "other") == tmp_path / "mine"


def test_a_memory_variant_reads_the_estimates_age_and_is_evaluated_in_an_env_that_remembers(tmp_path):
    from control.experiments.curriculum import policy_observation_kwargs

    _, stages = VARIANTS["cam-active-abstr-mem"]
    assert all(s.env_kwargs["memory"] == "filter" for s in stages)
    trainer, _ = build_stage("cam-active-abstr-mem", stages[0], PRESET_CONFIGS["smoke"], 0, tmp_path / "mem", {})
    plain, _ = build_stage("cam-active-abstr", VARIANTS["cam-active-abstr"][1][0], PRESET_CONFIGS["smoke"], 0,
                           tmp_path / "plain", {})
    assert trainer.agent.layout.memory == (7, 8) and plain.agent.layout.memory is None
    assert trainer.agent.normalizer.mean.shape[0] == plain.agent.normalizer.mean.shape[0] + 1  # + the age
    ck = checkpoint(tmp_path, "cam-active-abstr-mem")
    assert policy_observation_kwargs(ck) == {"memory": "filter"}
    assert policy_observation_kwargs(checkpoint(tmp_path, "cam-static")) == {}
    env = gym.make(ev.EVAL_ENV_ID, **policy_observation_kwargs(ck))
    agent, _ = load_policy(ck, env)
    obs, _ = env.reset(seed=0)
    assert agent.act(obs["observation"][None], obs["desired_goal"][None], obs["image"][None], explore=False).shape == (1, 4)
    with pytest.raises(AgentConfigError, match="does not fit this env"):  # the paper's observation has no age
        load_policy(ck, gym.make(ev.EVAL_ENV_ID))


def test_a_stage_with_reward_terms_clips_its_targets_to_them_and_stores_what_they_read(tmp_path):
    """build_stage: the TD targets' clip spans what the stage's rewards can return (the information reward's
    telescoping sum on both sides, the visibility reward above), and HER stores the info fields they read; the
    information variant's first stages are the memory variant's (one run trains both)."""
    from control.experiments.variants import shared_stages

    preset, gamma = PRESET_CONFIGS["smoke"], PRESET_CONFIGS["smoke"].ddpg.gamma
    built = {}
    for variant in ("cam-active-abstr-mem", "cam-active-abstr-mem-info", "cam-active-abstr-vis"):
        stage = VARIANTS[variant][1][-1]
        trainer, record = build_stage(variant, stage, preset, 0, tmp_path / variant, {})
        built[variant] = (record["ddpg"]["target_clip"], list(record["her"]["info_keys"]), trainer)
    (lo, hi), keys, _ = built["cam-active-abstr-mem"]
    assert (lo, hi) == (-1.0 / (1 - gamma), 0.0) and keys == []
    (lo, hi), keys, trainer = built["cam-active-abstr-mem-info"]
    env = trainer.make_env()
    reach = env.unwrapped.reward_range_per_episode()[1]
    env.close()
    assert reach > 0 and lo == pytest.approx(-1.0 / (1 - gamma) - reach) and hi == pytest.approx(reach)
    assert keys == ["estimate_gain"] and trainer.replay.info.keys() == {"estimate_gain"}
    (lo, hi), keys, _ = built["cam-active-abstr-vis"]
    assert hi == pytest.approx(0.25 / (1 - gamma)) and keys == ["detected"]
    assert shared_stages("cam-active-abstr-mem-info", "cam-active-abstr-mem") == 2


def test_a_stage_sets_its_own_learner_fields_over_the_presets_and_records_them(tmp_path):
    """build_stage: a variant's Stage.ddpg (cam-active-abstr-camera-l2: the camera's action price) reaches the
    agent that trains and the stage's record, in every stage; an override of the preset's other fields (--set)
    still holds, and the plain variant keeps the preset's."""
    from dataclasses import replace

    preset = PRESET_CONFIGS["smoke"]
    preset = replace(preset, ddpg=replace(preset.ddpg, action_l2=0.5))  # as --set ddpg.action_l2=0.5 gives it
    for stage in VARIANTS["cam-active-abstr-camera-l2"][1]:
        trainer, record = build_stage("cam-active-abstr-camera-l2", stage, preset, 0, tmp_path / stage.name, {})
        assert record["stage"]["ddpg"] == {"camera_action_l2": 0.1}
        assert trainer.agent.ddpg.camera_action_l2 == 0.1 == record["ddpg"]["camera_action_l2"]
        assert record["ddpg"]["action_l2"] == 0.5
    _, plain = build_stage("cam-active-abstr", VARIANTS["cam-active-abstr"][1][-1], preset, 0, tmp_path / "plain", {})
    assert plain["ddpg"]["camera_action_l2"] is None and plain["stage"]["ddpg"] == {}


def test_a_stage_where_nothing_reads_the_image_renders_none_and_trains_the_same(tmp_path):
    import torch

    preset = PRESET_CONFIGS["smoke"]
    first, second = VARIANTS["cam-active-abstr"][1][:2]
    trainer, record = build_stage("cam-active-abstr", first, preset, 0, tmp_path / "a", {})
    env = trainer.make_env()
    assert record["render_images"] is False and env.unwrapped.config.render_images is False
    env.close()
    for variant, stage in (("cam-active-abstr", second), ("cam-static", VARIANTS["cam-static"][1][0])):
        assert build_stage(variant, stage, preset, 0, tmp_path / variant, {})[1]["render_images"] is True
    import functools

    other, _ = build_stage("cam-active-abstr", first, preset, 0, tmp_path / "b", {})
    other.make_env = functools.partial(other.make_env, render_images=True)  # the same stage, rendered
    env = other.make_env()
    assert env.unwrapped.config.render_images is True
    env.close()
    trainer.train(), other.train()
    for k, v in trainer.agent.actor.state_dict().items():  # the same episodes and updates: the same weights
        assert torch.equal(v, other.agent.actor.state_dict()[k]), k
    n = trainer.replay.n_episodes
    assert n == other.replay.n_episodes and np.array_equal(trainer.replay.obs[:n], other.replay.obs[:n])


def test_a_rerun_keeps_a_finished_stages_record_and_a_continued_stage_names_what_trained_its_first_epochs(tmp_path):
    """config.json says which commit and settings trained a stage: `make paper` over a finished stage leaves it as
    it is, and a stage trained further keeps the earlier run's commit beside its own, with the epoch it took over at."""
    import csv
    import json

    from control.experiments.runs import stage_dir
    from data.io import git_sha

    quiet = dict(stage="static-nodistr", progress=None, log=lambda s: None)
    train_curriculum("cam-static", "smoke", 0, tmp_path, **quiet)
    d = stage_dir(tmp_path, "cam-static", 0, "static-nodistr")
    record = json.loads((d / "config.json").read_text())
    record["git_sha"] = "0" * 40  # as if an earlier commit had trained it
    (d / "config.json").write_text(json.dumps(record))
    again = train_curriculum("cam-static", "smoke", 0, tmp_path, **quiet)
    assert json.loads((d / "config.json").read_text()) == record
    assert [st.get("finished_before") for st in again] == [True]  # so grid.json keeps the training run's entry
    epochs = len(list(csv.DictReader((d / "progress.csv").open())))
    more = [f"stage_epochs.static-nodistr={epochs + 1}"]
    further = train_curriculum("cam-static", "smoke", 0, tmp_path, settings=more, **quiet)
    assert "finished_before" not in further[0]
    now = json.loads((d / "config.json").read_text())
    assert len(list(csv.DictReader((d / "progress.csv").open()))) == epochs + 1
    assert now["git_sha"] == git_sha() and now["settings"] == more
    assert now["trained_before"] == [{"upto_epoch": epochs, "git_sha": "0" * 40, "settings": []}]
