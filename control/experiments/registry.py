"""Every stage's preset in one place, and one way to override any of its numbers.

``preset(name)`` gives a `Preset`: the configurations the four stages of the chain run with at that preset,
resolved from their own tables (each stage keeps its dataclasses and presets next to its code):

    dataset   data.generate.DatasetConfig, DATASET_PRESETS                     make dataset
    detector  perception.detector_stage.DetectorPreset (model, train, score      make detector
              threshold), DETECTOR_PRESETS, as its init weights make it (with_init_weights)
    rl        control.experiments.presets.RLPreset, PRESET_CONFIGS             make rl
    eval      control.experiments.evaluation.EvalConfig, EVAL_PRESETS          make eval-real-detector

``--set SECTION.FIELD=VALUE`` changes one number of any of them: ``dataset.n_train=400``,
``dataset.world.image_size_px=64`` (a field of a nested config), ``detector.epochs=2`` (the detector's model and
training fields in one namespace: ``detector.fpn_channels``, ``detector.lr``, ``detector.score_threshold``),
``eval.episodes=300``, and the learner's sections as `control.experiments.presets.apply_settings` takes them
(``agent.``, ``ddpg.``, ``her.``, ``loop.``, ``state_*.``, ``stage_loop.STAGE.FIELD``, ``stage_epochs.STAGE``,
``finetune_epochs``, ``sim_detector``). VALUE is read as the field's annotated type by the one parser,
`control.experiments.presets.coerce_setting` ("detector.epochs takes an int, got 'two'"). A stage's dedicated
flags (``make detector ARGS="--epochs 2"``) are `Flag` aliases of the same settings, applied before the
``--set`` ones. `preset_lines` is what `make show-preset` prints: every field, ``section.field = value``, a
line that ``--set section.field=value`` takes back.
"""

from __future__ import annotations

import enum
import json
import typing
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

from control.agents import AgentConfigError
from control.experiments.evaluation import EVAL_PRESETS, EvalConfig
from control.experiments.presets import PRESET_CONFIGS, RLPreset, apply_settings, coerce_setting
from data.generate import DATASET_PRESETS, DatasetConfig
from perception.detector_stage import DETECTOR_PRESETS, DetectorPreset, with_init_weights

#: the stages of the chain, in the order they run
STAGES = ("dataset", "detector", "rl", "eval")
#: stage -> the --set sections that reach its configuration
SECTIONS = {"dataset": ("dataset",), "detector": ("detector",),
            "rl": tuple(f.name for f in fields(RLPreset)) + ("stage_epochs",), "eval": ("eval",)}
#: stage -> the make target that runs it (what a refused section's message names)
COMMANDS = {"dataset": "make dataset", "detector": "make detector", "rl": "make rl", "eval": "make eval-real-detector"}
#: stage -> where its configuration and its presets are defined (the headings of `preset_lines`)
DEFINED_IN = {"dataset": "data.generate.DatasetConfig, DATASET_PRESETS",
              "detector": "perception.detector_stage.DETECTOR_PRESETS: DetectorModelConfig + TrainConfig + threshold",
              "rl": "control.experiments.presets.PRESET_CONFIGS: RLPreset",
              "eval": "control.experiments.evaluation.EvalConfig, EVAL_PRESETS"}
#: the presets every stage has
NAMES = tuple(PRESET_CONFIGS)
#: the parts of a DetectorPreset whose fields ``detector.FIELD`` names directly
DETECTOR_PARTS = ("model", "train")


class SettingError(AgentConfigError):
    """A ``--set`` override (or the flag that is short for one) that no stage takes: no ``=``, an unknown section,
    a section of a stage this command does not run, a field its configuration lacks, a value of another type or
    out of range. The message names what was given and the valid names, the field's type or the fix. An
    AgentConfigError, the error the learner's ``--set`` has always raised."""


class Flag(NamedTuple):
    """A dedicated flag as the setting it is short for: ``Flag("--epochs", "detector.epochs", 2)``; a refusal
    names the flag and its value (``--epochs 0: ...``)."""

    flag: str
    key: str
    value: object


@dataclass(frozen=True)
class Preset:
    """What every stage runs with at one preset, overrides applied."""

    name: str
    dataset: DatasetConfig
    """`make dataset` (the detector trains on the dataset of ``detector.dataset_preset``)."""
    detector: DetectorPreset
    """`make detector`: model, training config, score threshold, as its init weights make it."""
    rl: RLPreset
    """`make rl`: the learner, its loops and curriculum epochs, the simulated detector in the loop."""
    eval: EvalConfig
    """`make eval-real-detector` (and the evaluation of `make paper` / `make pipeline`)."""


def stage_of(key: str, source: str, stages: Sequence[str] = STAGES) -> str:
    """The stage whose configuration the setting ``key`` (SECTION.FIELD) changes; SettingError when no stage has
    its section (naming the sections of ``stages``) or when ``stages`` (what this command runs) lacks it."""
    section = key.partition(".")[0]
    owner = next((st for st in STAGES if section in SECTIONS[st]), None)
    allowed = sorted(s for st in stages for s in SECTIONS[st])
    if owner is None:
        raise SettingError(f"{source}: unknown section {section!r}; choose one of {allowed}")
    if owner not in stages:
        raise SettingError(f"{source}: {section} is the {owner} stage's section ({COMMANDS[owner]}, or make pipeline "
                           f"for every stage); this command takes {allowed}")
    return owner


def split_settings(settings: Sequence[str], stages: Sequence[str] = STAGES) -> dict[str, list[str]]:
    """``settings`` (``--set`` items) by the stage they change, as given: what a command forwards to each stage it
    runs (the learner's go to `train_curriculum`, which records them in config.json). Raises SettingError for an
    item without ``=`` or of a section no stage of ``stages`` has."""
    out: dict[str, list[str]] = {st: [] for st in STAGES}
    for item in settings:
        key, sep, _ = item.partition("=")
        if not sep or not key:
            raise SettingError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. detector.epochs=2")
        out[stage_of(key, f"--set {item!r}", stages)].append(item)
    return out


def preset(name: str, settings: Sequence[str] = (), *, flags: Sequence[Flag] = (), stages: Sequence[str] = STAGES,
           weights: Path | None = None, torchvision_coco: bool = False,
           warn: Callable[[str], None] | None = None) -> Preset:
    """The preset ``name`` (one of NAMES) with ``flags`` and then ``settings`` (``--set SECTION.FIELD=VALUE``
    items) applied, in order. ``stages``: the stages whose sections this command line may set (the others are
    refused, naming the command that takes them). ``weights`` / ``torchvision_coco``: the detector's init
    (`perception.detector_stage.with_init_weights`, before the detector's settings; ``warn`` gets its line).
    Raises SettingError (an AgentConfigError) naming the setting and the fix."""
    if name not in NAMES:
        raise SettingError(f"--preset {name}: unknown preset; choose one of {list(NAMES)}")
    items = [(f.key, f.value, f"{f.flag} {f.value}") for f in flags]
    for item in settings:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise SettingError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. detector.epochs=2")
        items.append((key, raw, f"--set {item!r}"))
    by_stage: dict[str, list] = {st: [] for st in STAGES}
    for key, raw, source in items:
        by_stage[stage_of(key, source, stages)].append((key, raw, source))
    dataset, ev = DATASET_PRESETS[name], EVAL_PRESETS[name]
    for key, raw, source in by_stage["dataset"]:
        dataset = _set(dataset, _field_of(key, source, dataset), raw, source, "dataset")
    for key, raw, source in by_stage["eval"]:
        ev = _set(ev, _field_of(key, source, ev), raw, source, "eval")
    detector = with_init_weights(DETECTOR_PRESETS[name], weights=weights, torchvision_coco=torchvision_coco, warn=warn)
    for key, raw, source in by_stage["detector"]:
        detector = _set_detector(detector, _field_of(key, source, detector), raw, source)
    rl = apply_settings(PRESET_CONFIGS[name], [f"{key}={raw if isinstance(raw, str) else show_value(raw)}"
                                               for key, raw, _ in by_stage["rl"]])
    return Preset(name, dataset, detector, rl, ev)


def detector_fields() -> list[str]:
    """The names ``detector.FIELD`` takes: the model's and the training config's fields, the threshold's."""
    det = DETECTOR_PRESETS[NAMES[0]]
    return [f.name for part in DETECTOR_PARTS for f in fields(getattr(det, part))] + \
        [f.name for f in fields(DetectorPreset) if f.name not in DETECTOR_PARTS]


def _field_of(key: str, source: str, cfg) -> str:
    section, _, name = key.partition(".")
    if not name:
        names = detector_fields() if isinstance(cfg, DetectorPreset) else [f.name for f in fields(cfg)]
        raise SettingError(f"{source}: expected {section}.FIELD=VALUE; fields: {sorted(names)}")
    return name


def _set_detector(det: DetectorPreset, name: str, raw, source: str) -> DetectorPreset:
    head = name.partition(".")[0]
    for part in DETECTOR_PARTS:
        cfg = getattr(det, part)
        if head in {f.name for f in fields(cfg)}:
            return replace(det, **{part: _set(cfg, name, raw, source, "detector")})
    if head in DETECTOR_PARTS or head not in detector_fields():
        raise SettingError(f"{source}: detector has no field {head!r}; fields: {sorted(detector_fields())}")
    return _set(det, name, raw, source, "detector")


def _set(cfg, path: str, raw, source: str, label: str):
    """``cfg`` (a frozen dataclass) with its field ``path`` (dotted into nested configs: ``world.image_size_px``)
    set to ``raw`` read as the field's annotated type (`coerce_setting`), then checked by the config itself."""
    head, _, rest = path.partition(".")
    names = [f.name for f in fields(cfg)]
    if head not in names:
        raise SettingError(f"{source}: {label} has no field {head!r}; fields: {sorted(names)}")
    current, hint, where = getattr(cfg, head), typing.get_type_hints(type(cfg))[head], f"{label}.{head}"
    if is_dataclass(current):
        if not rest:
            raise SettingError(f"{source}: {where} is a {type(current).__name__}: set one of its fields, e.g. "
                               f"{where}.{fields(current)[0].name}=...")
        value = _set(current, rest, raw, source, where)
    elif rest:
        raise SettingError(f"{source}: {where} has no fields: set it whole, {where}=VALUE")
    else:
        try:
            value = _dataclass_items(coerce_setting(where, raw, hint), hint)
        except AgentConfigError as e:
            raise SettingError(f"{source}: {e}") from None
    try:
        return replace(cfg, **{head: value})
    except (TypeError, ValueError) as e:
        raise SettingError(f"{source}: {e}") from None


def _dataclass_items(value, hint):
    """A tuple of JSON objects where the field holds a tuple of configs (``dataset.world.distractors``: one
    DistractorShape each) as those configs, so that the line `preset_lines` prints for it reads back."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args and is_dataclass(args[0]) and isinstance(value, tuple):
        hints = typing.get_type_hints(args[0])
        return tuple(args[0](**{k: coerce_setting(k, v, hints[k]) if k in hints else v for k, v in item.items()})
                     if isinstance(item, dict) else item for item in value)
    return value


def show_value(value) -> str:
    """A value as ``--set`` reads it back: a string bare, everything else JSON (tuples as lists, null, true)."""
    if isinstance(value, enum.Enum):
        value = value.value
    return value if isinstance(value, str) else json.dumps(_plain(value))


def _plain(value):
    if isinstance(value, enum.Enum):
        return value.value
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _walk(prefix: str, cfg):
    for f in fields(cfg):
        value, key = getattr(cfg, f.name), f"{prefix}{f.name}"
        if is_dataclass(value) and not isinstance(value, type):
            yield from _walk(f"{key}.", value)
        elif isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            for stage, entries in value.items():  # stage_loop.STAGE.FIELD
                yield from ((f"{key}.{stage}.{k}", v) for k, v in entries.items())
        else:
            yield key, value


def stage_values(p: Preset, stage: str) -> list[tuple[str, object]]:
    """(``section.field``, value) for every field of ``stage``'s configuration in ``p``: the keys ``--set`` takes
    (the detector's model and training fields under ``detector.``, the learner's under its own sections)."""
    if stage == "detector":
        det = p.detector
        return [kv for part in DETECTOR_PARTS for kv in _walk("detector.", getattr(det, part))] + \
            [(f"detector.{f.name}", getattr(det, f.name)) for f in fields(det) if f.name not in DETECTOR_PARTS]
    if stage == "rl":
        return list(_walk("", p.rl))
    return list(_walk(f"{stage}.", getattr(p, stage)))


def preset_lines(p: Preset) -> list[str]:
    """What `make show-preset` prints: a heading per stage (its make target, where its presets live), then one
    ``section.field = value`` line per field of its configuration."""
    lines = [f"# preset {p.name}: every number of every stage; --set section.field=value changes one"]
    for stage in STAGES:
        lines += ["", f"## {stage} ({COMMANDS[stage]}; {DEFINED_IN[stage]})"]
        lines += [f"{key} = {show_value(value)}" for key, value in stage_values(p, stage)]
    return lines
