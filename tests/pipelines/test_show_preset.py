"""`make show-preset` (pipelines.show_preset): every field of every stage's configuration, one
``section.field = value`` line under its stage's heading, with ``--set`` overrides shown; a bad setting is one line."""

import typing
from dataclasses import fields, is_dataclass

import pytest

from control.experiments.evaluation import EvalConfig
from control.experiments.presets import RLPreset
from control.experiments.registry import STAGES
from data.generate import DatasetConfig
from perception.detector_stage import DetectorPreset
from perception.detector_train import TrainConfig
from perception.frcnn import DetectorModelConfig
from pipelines import show_preset


def _leaves(prefix, cls):
    """Every leaf field of the config class ``cls`` under ``prefix`` (nested configs walked into), from the
    dataclasses themselves."""
    out, hints = [], typing.get_type_hints(cls)
    for f in fields(cls):
        if is_dataclass(hints[f.name]):
            out += _leaves(f"{prefix}{f.name}.", hints[f.name])
        else:
            out.append(f"{prefix}{f.name}")
    return out


def _shown(capsys, argv):
    assert show_preset.main(argv) == 0
    groups, stage = {}, None
    for line in capsys.readouterr().out.splitlines():
        if line.startswith("## "):
            stage = line.split()[1]
            groups[stage] = {}
        elif " = " in line:
            key, _, value = line.partition(" = ")
            groups[stage][key] = value
    return groups


@pytest.mark.parametrize("name", ["smoke", "cpu", "paper"])
def test_show_preset_prints_every_field_of_every_stage_under_its_stage(capsys, name):
    groups = _shown(capsys, ["--preset", name])
    assert list(groups) == list(STAGES)
    assert set(groups["dataset"]) == set(_leaves("dataset.", DatasetConfig))
    detector = _leaves("detector.", DetectorModelConfig) + _leaves("detector.", TrainConfig) + \
        [f"detector.{f.name}" for f in fields(DetectorPreset) if f.name not in ("model", "train")]
    assert set(groups["detector"]) == set(detector)
    rl = {k for k in groups["rl"] if not k.startswith("stage_loop")}
    assert rl == set(_leaves("", RLPreset)) - {"stage_loop"} and "finetune_epochs" in rl
    assert set(groups["eval"]) == set(_leaves("eval.", EvalConfig))


def test_show_preset_prints_the_presets_numbers(capsys):
    groups = _shown(capsys, ["--preset", "cpu"])
    assert groups["dataset"]["dataset.n_train"] == "8000"
    assert groups["detector"]["detector.epochs"] == "3" and groups["detector"]["detector.fpn_channels"] == "64"
    assert groups["rl"]["ddpg.batch_size"] == "256" and groups["rl"]["stage_loop.distractors.epochs"] == "20"
    assert groups["eval"]["eval.episodes"] == "100" and groups["eval"]["eval.score_threshold"] == "null"


def test_show_preset_shows_the_effect_of_overrides(capsys):
    groups = _shown(capsys, ["--preset", "smoke", "--set", "dataset.n_train=400", "--set", "detector.epochs=7",
                             "--set", "agent.hidden=8", "--set", "eval.episodes=300"])
    assert groups["dataset"]["dataset.n_train"] == "400" and groups["detector"]["detector.epochs"] == "7"
    assert groups["rl"]["agent.hidden"] == "8" and groups["eval"]["eval.episodes"] == "300"


def test_a_bad_setting_is_one_line_naming_the_type(capsys):
    assert show_preset.main(["--preset", "smoke", "--set", "detector.epochs=two"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "detector.epochs takes an int, got 'two'" in err[0]
