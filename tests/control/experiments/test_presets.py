"""The learner's presets and the --set overrides of their numbers."""

import re

import pytest

from control.agents import AgentConfigError
from control.experiments.presets import PRESET_CONFIGS, apply_settings, stage_loop_config, training_episodes
from control.experiments.variants import VARIANTS


def test_paper_preset_is_the_original_schedule():
    p = PRESET_CONFIGS["paper"]
    assert (p.loop.cycles_per_epoch, p.loop.episodes_per_cycle * 20, p.loop.updates_per_cycle) == (20, 800, 40)
    assert (p.her.strategy, p.her.k, p.ddpg.batch_size, p.ddpg.random_eps, p.ddpg.noise_std) == ("final", 1, 128, 0.2, 0.01)


def test_settings_override_the_preset_and_bad_ones_are_refused_with_the_choices():
    p = apply_settings(PRESET_CONFIGS["cpu"], ["agent.critic=privileged", "ddpg.batch_size=256",
                                               "loop.eval_episodes=100", "agent.cnn_channels=[8, 16, 32]",
                                               "finetune_epochs=3"])
    assert (p.agent.critic, p.ddpg.batch_size, p.loop.eval_episodes, p.agent.cnn_channels, p.finetune_epochs) == \
        ("privileged", 256, 100, (8, 16, 32), 3)
    for bad, words in (("agent.critic=magic", "critic must be"), ("agent.wings=2", "no field 'wings'"),
                       ("robot.hidden=2", "unknown section 'robot'"), ("agent.hidden", "SECTION.FIELD=VALUE")):
        with pytest.raises(AgentConfigError, match=words):
            apply_settings(PRESET_CONFIGS["cpu"], [bad])


def test_stage_loop_sets_one_stages_loop_fields_and_bad_entries_are_refused():
    cpu = PRESET_CONFIGS["cpu"]
    static, active, distr = VARIANTS["cam-active-abstr"][1]
    loops = [stage_loop_config(cpu, st) for st in (static, active, distr)]
    # the cpu preset: the first stage updates twice as often, the distractor stage trains 20 epochs
    assert [(lc.epochs, lc.updates_per_cycle) for lc in loops] == [(12, 80), (5, 40), (20, 40)]
    assert stage_loop_config(cpu, static, overrides={"updates_per_cycle": 8}).updates_per_cycle == 8
    p = apply_settings(cpu, ["stage_epochs.distractors=7", "stage_loop.active-nodistr.updates_per_cycle=60"])
    assert stage_loop_config(p, distr).epochs == 7
    assert stage_loop_config(p, distr).updates_per_cycle == 40
    assert stage_loop_config(p, active).updates_per_cycle == 60
    assert p.stage_loop["static-nodistr"] == {"updates_per_cycle": 80}  # untouched entries stay
    assert stage_loop_config(p, static).epochs == cpu.loop.epochs
    for bad, words in (("stage_loop.nowhere.epochs=3", "no curriculum has a stage 'nowhere'"),
                       ("stage_loop.distractors.speed=3", "no field 'speed'"),
                       ("stage_epochs.distractors=0", "integer >= 1"),
                       ("stage_loop.distractors=3", "stage_loop.STAGE.FIELD=VALUE"),
                       ('stage_loop=[1]', "JSON object of stage")):
        with pytest.raises(AgentConfigError, match=words):
            apply_settings(cpu, [bad])


def test_the_from_scratch_baseline_collects_as_many_env_steps_as_the_curriculum_it_is_compared_with():
    (scratch,) = VARIANTS["cam-active-abstr-scratch"][1]
    for name, preset in PRESET_CONFIGS.items():
        for p in (preset, apply_settings(preset, ["stage_epochs.distractors=2", "loop.cycles_per_epoch=3"])):
            curriculum = sum(training_episodes(stage_loop_config(p, st)) for st in VARIANTS["cam-active-abstr"][1])
            own = stage_loop_config(p, scratch)
            per_epoch = own.cycles_per_epoch * own.episodes_per_cycle
            # the curriculum's episodes, rounded up to whole epochs
            assert curriculum <= training_episodes(own) < curriculum + per_epoch, name
    cpu = PRESET_CONFIGS["cpu"]
    assert stage_loop_config(cpu, scratch).epochs == 12 + 5 + 20  # every stage of the cpu curriculum: 200 episodes an epoch
    assert stage_loop_config(cpu, scratch, overrides={"epochs": 2}).epochs == 2  # a run's --epochs wins
    assert stage_loop_config(cpu, VARIANTS["cam-active-abstr"][1][2]).epochs == 20  # the curriculum's own stage keeps its


def test_a_setting_of_the_wrong_type_names_the_fields_type():
    cpu = PRESET_CONFIGS["cpu"]
    for bad, words in (("ddpg.batch_size=abc", "ddpg.batch_size takes an int, got 'abc'"),
                       ("loop.epochs=1.5", "loop.epochs takes an int, got '1.5'"),
                       ("ddpg.batch_size=true", "ddpg.batch_size takes an int, got 'true'"),
                       ("ddpg.actor_lr=fast", "ddpg.actor_lr takes a number, got 'fast'"),
                       ("ddpg.twin_critics=maybe", "ddpg.twin_critics takes true or false, got 'maybe'"),
                       ("agent.cnn_channels=[8, 16]", "agent.cnn_channels takes a list of 3 ints"),
                       ("ddpg.target_clip=low", "ddpg.target_clip takes a list of 2 numbers or null"),
                       ("agent.camera_override=sideways", "agent.camera_override takes one of"),
                       ("finetune_epochs=x", "finetune_epochs takes an int, got 'x'"),
                       ("stage_loop.distractors.epochs=1.5", "stage_loop.distractors.epochs takes an int"),
                       ("agent=3", "agent takes SECTION.FIELD=VALUE")):
        with pytest.raises(AgentConfigError, match=re.escape(words)):
            apply_settings(cpu, [bad])


def test_settings_are_coerced_to_the_fields_annotated_type():
    from control.camera import CameraPolicy
    from control.experiments.presets import coerce_setting

    p = apply_settings(PRESET_CONFIGS["cpu"], ["ddpg.actor_lr=1", "ddpg.camera_noise_std=null", "ddpg.twin_critics=True",
                                               "ddpg.target_clip=[-10, 0]", "her.info_keys=[\"detected\"]",
                                               "agent.camera_override=static", "ddpg.precision=bf16"])
    assert type(p.ddpg.actor_lr) is float and p.ddpg.actor_lr == 1.0 and p.ddpg.camera_noise_std is None
    assert p.ddpg.twin_critics is True and p.ddpg.target_clip == (-10.0, 0.0) and p.her.info_keys == ("detected",)
    assert p.agent.camera_override is CameraPolicy.STATIC and p.ddpg.precision == "bf16"
    assert coerce_setting("loop.epochs", "7", int) == 7 and coerce_setting("x.y", "0.5", float | None) == 0.5
    assert coerce_setting("x.y", "[1, 2, 3]", tuple[int, ...]) == (1, 2, 3)
