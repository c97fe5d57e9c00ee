"""The one preset registry (control.experiments.registry): each preset gives every stage the configuration it ran
with from its own table, one ``--set SECTION.FIELD=VALUE`` reaches every stage, a stage's flags are aliases of it,
and a wrong section, field or type is refused naming the valid names or the field's type."""

import re
from dataclasses import replace

import pytest

from control.agents import AgentConfigError
from control.experiments.evaluation import EVAL_PRESETS
from control.experiments.presets import PRESET_CONFIGS, apply_settings
from control.experiments.registry import (
    NAMES, STAGES, Flag, SettingError, preset, show_value, split_settings, stage_values,
)
from data.generate import DATASET_PRESETS
from perception.detector_stage import DETECTOR_PRESETS
from pipelines.common import PRESETS


def test_every_stage_has_every_preset_of_the_command_line():
    assert set(NAMES) == set(PRESETS) == set(DATASET_PRESETS) == set(DETECTOR_PRESETS) == set(EVAL_PRESETS)


@pytest.mark.parametrize("name", PRESETS)
def test_the_registry_gives_each_stage_the_configuration_of_its_own_table(name, tmp_path):
    p = preset(name)
    assert p.name == name
    assert p.dataset == DATASET_PRESETS[name]
    assert p.rl == PRESET_CONFIGS[name]
    assert p.eval == EVAL_PRESETS[name]
    base = DETECTOR_PRESETS[name]
    if base.model.pretrained:  # paper: a COCO init; without init weights the stage trains it from scratch
        assert p.detector == replace(base, model=replace(base.model, pretrained=False),
                                     train=replace(base.train, heads_only_epochs=0))
        assert preset(name, weights=tmp_path / "coco.pth").detector == base
    else:
        assert p.detector == base


def test_an_override_of_each_section_reaches_that_stages_configuration_and_nothing_else():
    base = preset("cpu")
    p = preset("cpu", ["dataset.n_train=400", "dataset.world.image_size_px=32", "detector.epochs=2",
                       "detector.fpn_channels=32", "detector.score_threshold=0.5", "eval.episodes=300",
                       "agent.hidden=8", "stage_epochs.distractors=7"])
    assert (p.dataset.n_train, p.dataset.world.image_size_px) == (400, 32)
    assert replace(p.dataset, n_train=base.dataset.n_train,
                   world=replace(p.dataset.world, image_size_px=64)) == base.dataset
    assert (p.detector.train.epochs, p.detector.model.fpn_channels, p.detector.score_threshold) == (2, 32, 0.5)
    assert replace(p.detector, train=base.detector.train, model=base.detector.model,
                   score_threshold=base.detector.score_threshold) == base.detector
    assert replace(p.detector.model, fpn_channels=64) == base.detector.model
    assert replace(p.detector.train, epochs=3) == base.detector.train
    assert p.eval == replace(base.eval, episodes=300)
    # the learner's sections: exactly what apply_settings gives, the preset's own --set
    assert p.rl == apply_settings(PRESET_CONFIGS["cpu"], ["agent.hidden=8", "stage_epochs.distractors=7"])
    assert p.rl.agent.hidden == 8 and p.rl.stage_loop["distractors"]["epochs"] == 7


def test_the_settings_apply_after_the_flags_and_in_order():
    p = preset("smoke", ["detector.epochs=4", "detector.epochs=5"], flags=[Flag("--epochs", "detector.epochs", 9)])
    assert p.detector.train.epochs == 5
    assert preset("smoke", flags=[Flag("--epochs", "detector.epochs", 9)]).detector.train.epochs == 9


def test_the_detector_flags_are_aliases_of_its_settings():
    base = DETECTOR_PRESETS["smoke"]
    cfg = preset("smoke", flags=[Flag("--seed", "detector.seed", 7)]).detector
    assert cfg.model == base.model and cfg.train == replace(base.train, seed=7)
    assert (cfg.score_threshold, cfg.dataset_preset) == (base.score_threshold, "smoke")
    cpu = DETECTOR_PRESETS["cpu"].model
    scaled = preset("cpu", flags=[Flag("--input-scale", "detector.input_scale", 1)]).detector.model
    assert scaled.internal_size_px == 64 and cpu.internal_size_px == 128
    assert replace(scaled, input_scale=cpu.input_scale) == cpu
    narrow = preset("cpu", flags=[Flag("--fpn-channels", "detector.fpn_channels", 32)]).detector.model
    assert narrow.fpn_channels == 32 and replace(narrow, fpn_channels=cpu.fpn_channels) == cpu


def test_an_explicit_fpn_width_wins_over_the_init_weights_one(tmp_path):
    assert preset("cpu", weights=tmp_path / "w.pth").detector.model.fpn_channels == 256
    assert preset("cpu", ["detector.fpn_channels=64"], weights=tmp_path / "w.pth").detector.model.fpn_channels == 64
    coco = preset("cpu", flags=[Flag("--backbone", "detector.backbone", "resnet50")], torchvision_coco=True).detector
    assert coco.model.backbone == "resnet50" and coco.model.pretrained


def test_the_paper_preset_warns_only_when_asked():
    lines = []
    preset("paper", warn=lines.append)
    assert len(lines) == 1 and "trains from scratch" in lines[0]


@pytest.mark.parametrize("flag, key, value, names", [
    ("--backbone", "detector.backbone", "resnet9000", ("--backbone resnet9000", "choose one of")),
    ("--epochs", "detector.epochs", 0, ("--epochs 0", "epochs and batch_size must be >= 1")),
    ("--input-scale", "detector.input_scale", 0, ("--input-scale 0", "integer >= 1")),
    ("--fpn-channels", "detector.fpn_channels", 0, ("--fpn-channels 0", "integer >= 1")),
    ("--checkpoint-every-s", "detector.checkpoint_every_s", -5.0, ("--checkpoint-every-s -5.0", "must be >= 0")),
    ("--checkpoint-every-s", "detector.checkpoint_every_s", float("nan"), ("--checkpoint-every-s nan", "must be >= 0")),
    ("--snapshot-every", "detector.snapshot_every_iters", -1,
     ("--snapshot-every -1", "snapshot_every_iters must be >= 0")),
    ("--n-train", "dataset.n_train", -3, ("--n-train -3", "n_train >= 1")),
    ("--episodes", "eval.episodes", 0, ("--episodes 0", "episodes must be >= 1")),
])
def test_a_bad_flag_names_the_flag_the_value_and_the_fix(flag, key, value, names):
    with pytest.raises(SettingError) as e:
        preset("smoke", flags=[Flag(flag, key, value)])
    assert isinstance(e.value, ValueError) and all(n in str(e.value) for n in names), str(e.value)


@pytest.mark.parametrize("bad, words", [
    ("robot.hidden=2", ("unknown section 'robot'", "'dataset'", "'detector'", "'eval'", "'agent'")),
    ("detector.epoch=2", ("detector has no field 'epoch'", "'epochs'", "'fpn_channels'", "'score_threshold'")),
    ("detector.model=2", ("detector has no field 'model'",)),
    ("dataset.n_trains=2", ("dataset has no field 'n_trains'", "'n_train'", "'world'")),
    ("dataset.world.nope=1", ("dataset.world has no field 'nope'", "'image_size_px'")),
    ("dataset.world=3", ("dataset.world is a WorldConfig", "dataset.world.")),
    ("eval.speed=1", ("eval has no field 'speed'", "'episodes'", "'videos'")),
    ("eval=3", ("expected eval.FIELD=VALUE", "'episodes'")),
    ("detector.epochs", ("expected SECTION.FIELD=VALUE",)),
])
def test_an_unknown_section_or_field_is_refused_with_the_valid_names(bad, words):
    with pytest.raises(SettingError) as e:
        preset("cpu", [bad])
    assert all(w in str(e.value) for w in words), str(e.value)
    assert f"--set {bad!r}" in str(e.value)


def test_a_section_of_a_stage_the_command_does_not_run_names_the_command_that_does():
    with pytest.raises(SettingError) as e:
        preset("cpu", ["dataset.n_train=3"], stages=("rl",))
    assert all(w in str(e.value) for w in ("make dataset", "make pipeline", "'agent'")) and "'eval'" not in str(e.value)
    with pytest.raises(SettingError, match="make detector"):
        split_settings(["detector.epochs=2"], ("rl", "eval"))
    with pytest.raises(SettingError, match="unknown preset"):
        preset("huge")


@pytest.mark.parametrize("bad, words", [
    ("detector.epochs=two", "detector.epochs takes an int, got 'two'"),
    ("detector.lr=fast", "detector.lr takes a number, got 'fast'"),
    ("detector.flip=maybe", "detector.flip takes true or false, got 'maybe'"),
    ("detector.iters_per_epoch=many", "detector.iters_per_epoch takes an int or null"),
    ("dataset.n_train=1.5", "dataset.n_train takes an int, got '1.5'"),
    ("dataset.world.cube_rgb=[1, 2]", "dataset.world.cube_rgb takes a list of 3 numbers"),
    ("eval.episodes=lots", "eval.episodes takes an int, got 'lots'"),
    ("eval.score_threshold=high", "eval.score_threshold takes a number or null"),
    ("ddpg.batch_size=abc", "ddpg.batch_size takes an int, got 'abc'"),
])
def test_a_value_of_the_wrong_type_names_the_fields_type(bad, words):
    with pytest.raises(AgentConfigError, match=re.escape(words)):
        preset("cpu", [bad])


def test_values_are_read_as_the_fields_type():
    p = preset("cpu", ["detector.lr=1", "detector.iters_per_epoch=50", "eval.score_threshold=0.5",
                       "dataset.world.cube_rgb=[1, 0, 0]", "detector.flip=false"])
    assert type(p.detector.train.lr) is float and p.detector.train.iters_per_epoch == 50
    assert p.eval.score_threshold == 0.5 and p.dataset.world.cube_rgb == (1.0, 0.0, 0.0) and not p.detector.train.flip


@pytest.mark.parametrize("name", PRESETS)
def test_every_field_shown_reads_back_to_the_same_preset(name):
    p = preset(name)
    settings = [f"{key}={show_value(value)}" for stage in STAGES for key, value in stage_values(p, stage)]
    assert preset(name, settings) == p


def test_split_settings_gives_each_stage_its_items_as_given():
    items = ["dataset.n_train=4", "agent.hidden=8", "detector.epochs=1", "eval.episodes=2", "finetune_epochs=3",
             "stage_epochs.distractors=2"]
    assert split_settings(items) == {"dataset": ["dataset.n_train=4"], "detector": ["detector.epochs=1"],
                                     "rl": ["agent.hidden=8", "finetune_epochs=3", "stage_epochs.distractors=2"],
                                     "eval": ["eval.episodes=2"]}
