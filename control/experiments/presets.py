"""The learner's presets (smoke / cpu / paper), the ``--set SECTION.FIELD=VALUE`` overrides of their numbers
with the checks that name what to fix, and the LoopConfig each curriculum stage trains with. `coerce_setting` reads
the value of every section's settings (the dataset's, the detector's and the evaluation's too:
`control.experiments.registry`, where every stage's preset is)."""

from __future__ import annotations

import enum
import json
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace

from control.agents import AgentConfig, AgentConfigError, DDPGConfig, HERConfig, LoopConfig
from control.experiments.variants import VARIANTS, Stage


@dataclass(frozen=True)
class RLPreset:
    agent: AgentConfig
    ddpg: DDPGConfig
    her: HERConfig
    loop: LoopConfig
    state_agent: AgentConfig
    state_ddpg: DDPGConfig
    state_loop: LoopConfig
    finetune_epochs: int
    """Epochs of each curriculum stage after the first (the first trains loop.epochs)."""
    sim_detector: str = "paper"
    """The simulated detector in the training loop (`sim_detector_params`): 'paper' (the paper's p(v)),
    'calibrated' (``<artifacts>/detector/calibration.json`` of `make detector`), 'auto' (calibrated where
    that file exists, else paper) or the path of a calibration JSON. ``--sim-detector`` overrides it; a
    run that has trained goes on with its own (`train_curriculum`). smoke and cpu: 'auto'; paper: 'paper'."""
    stage_loop: dict = field(default_factory=dict)
    """Stage name -> the LoopConfig fields in which that stage differs from ``loop`` and the epochs rule above,
    e.g. ``{"distractors": {"epochs": 10}}`` (``--set stage_loop.distractors.epochs=10``, or the shorthand
    ``--set stage_epochs.distractors=10``)."""


ORIGINAL_DDPG = DDPGConfig()  # lr 1e-3, batch 128, gamma 0.98, tau 0.05, action L2 1, eps 0.2, noise 0.01
TUNED_DDPG = DDPGConfig(random_eps=0.3, noise_std=0.2)
#: The image agents' learner at the cpu preset: a privileged critic (no CNN in it), 256 wide, batch 256,
#: the hand exploring with N(0, 0.2), the camera with the original's N(0, 0.01) (docs/experiments.md, "The learner on the first curriculum stage").
#: Cheaper cells (docs/experiments.md, "Cheaper cells"): no CNN pass where the actor's image reaches no action
#: (cam-active-abstr's static stage), the updates in bf16 where the CPU or GPU computes it natively.
CPU_AGENT = AgentConfig(critic="privileged", hidden=256, skip_idle_encoder=True)
CPU_DDPG = replace(TUNED_DDPG, batch_size=256, camera_noise_std=0.01, precision="auto")
STATE_AGENT = AgentConfig(architecture="state", hidden=256, n_layers=3)

PRESET_CONFIGS = {
    "smoke": RLPreset(  # the cpu preset's learner at toy sizes
        agent=replace(CPU_AGENT, hidden=32), ddpg=replace(CPU_DDPG, batch_size=32), her=HERConfig(capacity_transitions=2000),
        loop=LoopConfig(epochs=1, cycles_per_epoch=2, episodes_per_cycle=2, updates_per_cycle=4, n_envs=2,
                        vectorization="sync", eval_episodes=2),
        state_agent=STATE_AGENT, state_ddpg=replace(TUNED_DDPG, batch_size=32),
        state_loop=LoopConfig(epochs=1, cycles_per_epoch=2, episodes_per_cycle=2, updates_per_cycle=4, n_envs=2,
                              vectorization="sync", eval_episodes=2),
        finetune_epochs=1, sim_detector="auto",
    ),
    # The best this 2-core machine does (docs/results.md has what it reaches).
    "cpu": RLPreset(
        # compile_updates: the same updates ~1.3x faster on 2 cores (docs/experiments.md, "Measured on 2 cores"); smoke stays eager
        agent=CPU_AGENT, ddpg=replace(CPU_DDPG, compile_updates=True), her=HERConfig(strategy="future", k=4, capacity_transitions=100_000),
        # the per-epoch curve on the first 50 of its 100 scenes, a stage's last epoch on all 100
        loop=LoopConfig(epochs=12, cycles_per_epoch=10, episodes_per_cycle=20, updates_per_cycle=40, n_envs=2,
                        eval_episodes=100, curve_eval_episodes=50),
        state_agent=STATE_AGENT, state_ddpg=replace(TUNED_DDPG, batch_size=256),
        state_loop=LoopConfig(epochs=40, cycles_per_epoch=10, episodes_per_cycle=10, updates_per_cycle=40, n_envs=2,
                              eval_episodes=20),
        # 12 epochs (~48k env steps) for the first stage, 5 for each later one, 20 for the distractor stage
        # (its curves still rose after 5, and against the 5-px detector's calibration after 10: docs/experiments.md,
        # "A longer distractor stage"). The first stage updates twice as often per env step (80
        # per cycle, the state learner's 0.2 updates per step: >= 0.9 at 32-33k env steps instead of 0.59-0.76
        # after 45k; docs/experiments.md, "The learner on the first curriculum stage"); later stages start from its weights and keep 40.
        finetune_epochs=5,
        stage_loop={"static-nodistr": {"updates_per_cycle": 80}, "distractors": {"epochs": 20}},
        # the occlusion-calibrated simulated detector of `make detector` where it exists (docs/experiments.md,
        # "Training with the calibrated simulated detector"); a run that has trained keeps the one it began with
        sim_detector="auto",
    ),
    # The original: epoch = 20 cycles x (800 env steps + 40 gradient steps), HER 'final' k = 1.
    "paper": RLPreset(
        agent=AgentConfig(), ddpg=ORIGINAL_DDPG, her=HERConfig(strategy="final", k=1, capacity_transitions=1_000_000),
        loop=LoopConfig(epochs=100, cycles_per_epoch=20, episodes_per_cycle=40, updates_per_cycle=40, n_envs=2,
                        eval_episodes=100),
        state_agent=STATE_AGENT, state_ddpg=ORIGINAL_DDPG,
        state_loop=LoopConfig(epochs=50, cycles_per_epoch=20, episodes_per_cycle=40, updates_per_cycle=40, n_envs=2,
                              eval_episodes=100),
        finetune_epochs=100,
    ),
}


def _json_or_text(raw: str):
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def _type_words(t) -> str:
    """What a value of annotated type ``t`` is, in the words of `coerce_setting`'s refusals."""
    args = typing.get_args(t)
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        return " or ".join(_type_words(a) if a is not type(None) else "null" for a in args)
    if typing.get_origin(t) is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_words(args[0]).partition(' ')[2]}s"
        inner = {_type_words(a).partition(" ")[2] for a in args}
        return f"a list of {len(args)} {inner.pop()}s" if len(inner) == 1 else f"a list of {len(args)} values"
    if isinstance(t, type) and issubclass(t, enum.Enum):
        return "one of " + "|".join(str(m.value) for m in t)
    return {bool: "true or false", int: "an int", float: "a number", str: "a string"}.get(t, f"a {t}")


def coerce_setting(section_field: str, value: str, field_type):
    """``value``, the text after ``=`` of ``--set SECTION.FIELD=VALUE``, as ``field_type`` (the field's annotated
    type: int, float, bool, str, an Enum, tuple[X, ...] / tuple[X, Y], X | None; anything else: JSON, else the
    text). Raises AgentConfigError naming the field and its type, e.g. "ddpg.batch_size takes an int, got 'abc'"."""
    def refuse():
        return AgentConfigError(f"{section_field} takes {_type_words(field_type)}, got {value!r}")

    def coerce(raw, t):  # raw: the text, or an element of a JSON list
        origin, args = typing.get_origin(t), typing.get_args(t)
        if origin in (typing.Union, types.UnionType):
            if raw is None or (isinstance(raw, str) and raw.strip().lower() in ("null", "none")):
                if type(None) in args:
                    return None
                raise refuse()
            for a in (a for a in args if a is not type(None)):
                try:
                    return coerce(raw, a)
                except AgentConfigError:
                    pass
            raise refuse()
        if origin is tuple:
            items = _json_or_text(raw) if isinstance(raw, str) else raw
            variadic = len(args) == 2 and args[1] is Ellipsis
            if not isinstance(items, list) or (not variadic and len(items) != len(args)):
                raise refuse()
            return tuple(coerce(x, a) for x, a in zip(items, [args[0]] * len(items) if variadic else args))
        if isinstance(t, type) and issubclass(t, enum.Enum):
            try:
                return t(raw)
            except ValueError:
                raise refuse() from None
        if t is bool:
            words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            if isinstance(raw, bool) or str(raw).strip().lower() in words:
                return raw if isinstance(raw, bool) else words[str(raw).strip().lower()]
            raise refuse()
        if t in (int, float):
            number = _json_or_text(raw) if isinstance(raw, str) else raw
            if isinstance(number, bool) or not isinstance(number, (int, float)) or (t is int and not isinstance(number, int)):
                raise refuse()
            return t(number)
        if t is str:
            text = _json_or_text(raw) if isinstance(raw, str) and raw.startswith('"') else raw
            if not isinstance(text, str):
                raise refuse()
            return text
        parsed = _json_or_text(raw) if isinstance(raw, str) else raw
        return tuple(parsed) if isinstance(parsed, list) else parsed

    return coerce(value, field_type)


def apply_settings(preset: RLPreset, settings: list[str]) -> RLPreset:
    """``SECTION.FIELD=VALUE`` overrides of a preset (``--set``): sections agent, ddpg, her, loop,
    state_agent, state_ddpg, state_loop, stage_loop (``stage_loop.STAGE.FIELD=VALUE``, one stage's LoopConfig
    field; ``stage_epochs.STAGE=N`` is short for ``stage_loop.STAGE.epochs=N``), or finetune_epochs alone.
    VALUE is read as the field's annotated type (`coerce_setting`: numbers, true/false, null, [a, b] lists, a
    bare string)."""
    sections = {f.name for f in fields(RLPreset)}
    preset_types = typing.get_type_hints(RLPreset)
    for item in settings:
        key, sep, raw = item.partition("=")
        if not sep:
            raise AgentConfigError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. agent.critic=privileged")
        section, _, name = key.partition(".")
        if section == "stage_epochs" and name:
            section, name = "stage_loop", f"{name}.epochs"
        if section not in sections:
            raise AgentConfigError(f"--set {item!r}: unknown section {section!r}; choose one of {sorted(sections)}")
        if not name:
            if is_dataclass(preset_types[section]):
                raise AgentConfigError(f"--set {item!r}: {section} takes SECTION.FIELD=VALUE settings, e.g. "
                                       f"{section}.{fields(preset_types[section])[0].name}=...")
            preset = replace(preset, **{section: coerce_setting(section, raw, preset_types[section])})
            continue
        cfg = getattr(preset, section)
        if isinstance(cfg, dict):  # stage_loop.<stage>.<field>=VALUE
            stage, _, field_ = name.rpartition(".")
            if not stage:
                raise AgentConfigError(f"--set {item!r}: expected stage_loop.STAGE.FIELD=VALUE, "
                                       f"e.g. stage_loop.distractors.epochs=10")
            loop_types = typing.get_type_hints(LoopConfig)
            value = coerce_setting(key, raw, loop_types[field_]) if field_ in loop_types else _json_or_text(raw)
            preset = replace(preset, **{section: {**cfg, stage: {**cfg.get(stage, {}), field_: value}}})
            continue
        names = {f.name for f in fields(cfg)}
        if name not in names:
            raise AgentConfigError(f"--set {item!r}: {section} has no field {name!r}; fields: {sorted(names)}")
        value = coerce_setting(key, raw, typing.get_type_hints(type(cfg))[name])
        try:
            preset = replace(preset, **{section: replace(cfg, **{name: value})})
        except (TypeError, ValueError) as e:
            raise AgentConfigError(f"--set {item!r}: {e}") from None
    _check_stage_loop(preset.stage_loop)
    return preset


def _check_stage_loop(stage_loop) -> None:
    example = '--set stage_loop=\'{"distractors": {"epochs": 10}}\''
    if not isinstance(stage_loop, dict) or not all(isinstance(v, dict) for v in stage_loop.values()):
        raise AgentConfigError(f"stage_loop must be a JSON object of stage -> {{LoopConfig field: value}}, e.g. "
                               f"{example}, got {stage_loop!r}")
    stages = {st.name for _, chain in VARIANTS.values() for st in chain}
    loop_fields = {f.name for f in fields(LoopConfig)}
    for name, values in stage_loop.items():
        if name not in stages:
            raise AgentConfigError(f"stage_loop: no curriculum has a stage {name!r}; stages: {sorted(stages)}")
        for key, value in values.items():
            if key not in loop_fields:
                raise AgentConfigError(f"stage_loop.{name}: LoopConfig has no field {key!r}; fields: "
                                       f"{sorted(loop_fields)}")
            if key in ("epochs", "updates_per_cycle") and (isinstance(value, bool) or not isinstance(value, int)
                                                             or value < 1):
                raise AgentConfigError(f"stage_loop.{name}.{key} must be an integer >= 1, got {value!r}")


def stage_loop_config(preset: RLPreset, stage: Stage, is_state: bool = False, overrides: dict | None = None) -> LoopConfig:
    """The LoopConfig one stage trains with: the preset's loop (state_loop for the state learner), the
    finetune epochs for a later stage, then the stage's ``stage_loop`` entry, then ``overrides``. A stage with a
    ``budget_of`` trains the epochs that collect as many env steps as that variant's whole curriculum (rounded
    up to whole epochs; its stage_loop entry's other fields apply), unless ``overrides`` (a run's ``--epochs``)
    name its epochs outright."""
    loop_cfg = preset.state_loop if is_state else preset.loop
    if stage.finetune:
        loop_cfg = replace(loop_cfg, epochs=preset.finetune_epochs)
    loop_cfg = replace(loop_cfg, **{**preset.stage_loop.get(stage.name, {}), **(overrides or {})})
    if stage.budget_of and "epochs" not in (overrides or {}):
        others = {k: v for k, v in (overrides or {}).items() if k != "epochs"}
        episodes = sum(training_episodes(stage_loop_config(preset, s, is_state, others))
                       for s in VARIANTS[stage.budget_of][1])
        loop_cfg = replace(loop_cfg, epochs=-(-episodes // training_episodes(replace(loop_cfg, epochs=1))))
    return loop_cfg


def training_episodes(loop_cfg: LoopConfig) -> int:
    """The training episodes a stage of ``loop_cfg`` collects, epochs x cycles x episodes per cycle (the per-epoch
    evaluation's not counted); every stage's episodes have the same length, so env steps are proportional."""
    return loop_cfg.epochs * loop_cfg.cycles_per_epoch * loop_cfg.episodes_per_cycle

