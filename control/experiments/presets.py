"""The learner's presets (smoke / cpu / paper), the ``--set SECTION.FIELD=VALUE`` overrides of their numbers
with the checks that name what to fix, and the LoopConfig each curriculum stage trains with."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace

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
#: the hand exploring with N(0, 0.2), the camera with the original's N(0, 0.01) (README, "the learner").
CPU_AGENT = AgentConfig(critic="privileged", hidden=256)
CPU_DDPG = replace(TUNED_DDPG, batch_size=256, camera_noise_std=0.01)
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
    # The best this 2-core machine does (see README for what it reaches).
    "cpu": RLPreset(
        # compile_updates: the same updates ~1.3x faster on 2 cores (README, "the learner"); smoke stays eager
        agent=CPU_AGENT, ddpg=replace(CPU_DDPG, compile_updates=True), her=HERConfig(strategy="future", k=4, capacity_transitions=100_000),
        loop=LoopConfig(epochs=12, cycles_per_epoch=10, episodes_per_cycle=20, updates_per_cycle=40, n_envs=2,
                        eval_episodes=100),
        state_agent=STATE_AGENT, state_ddpg=replace(TUNED_DDPG, batch_size=256),
        state_loop=LoopConfig(epochs=40, cycles_per_epoch=10, episodes_per_cycle=10, updates_per_cycle=40, n_envs=2,
                              eval_episodes=20),
        # 12 epochs (~48k env steps) for the first stage, 5 for each later one, 10 for the distractor stage
        # (its curves still rose after 5: README). The first stage updates twice as often per env step (80
        # per cycle, the state learner's 0.2 updates per step: >= 0.9 at 32-33k env steps instead of 0.59-0.76
        # after 45k; README, "the learner"); later stages start from its weights and keep 40.
        finetune_epochs=5,
        stage_loop={"static-nodistr": {"updates_per_cycle": 80}, "distractors": {"epochs": 10}},
        # the occlusion-calibrated simulated detector of `make detector` where it exists (README, "training
        # with the calibrated simulated detector"); a run that has trained keeps the one it began with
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


def apply_settings(preset: RLPreset, settings: list[str]) -> RLPreset:
    """``SECTION.FIELD=VALUE`` overrides of a preset (``--set``): sections agent, ddpg, her, loop,
    state_agent, state_ddpg, state_loop, stage_loop (``stage_loop.STAGE.FIELD=VALUE``, one stage's LoopConfig
    field; ``stage_epochs.STAGE=N`` is short for ``stage_loop.STAGE.epochs=N``), or finetune_epochs alone.
    VALUE is JSON (numbers, true, null, [a, b]) or a bare string."""
    sections = {f.name for f in fields(RLPreset)}
    for item in settings:
        key, sep, raw = item.partition("=")
        if not sep:
            raise AgentConfigError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. agent.critic=privileged")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        value = tuple(value) if isinstance(value, list) else value
        section, _, name = key.partition(".")
        if section == "stage_epochs" and name:
            section, name = "stage_loop", f"{name}.epochs"
        if section not in sections:
            raise AgentConfigError(f"--set {item!r}: unknown section {section!r}; choose one of {sorted(sections)}")
        if not name:
            preset = replace(preset, **{section: value})
            continue
        cfg = getattr(preset, section)
        if isinstance(cfg, dict):  # stage_loop.<stage>.<field>=VALUE
            stage, _, field_ = name.rpartition(".")
            if not stage:
                raise AgentConfigError(f"--set {item!r}: expected stage_loop.STAGE.FIELD=VALUE, "
                                       f"e.g. stage_loop.distractors.epochs=10")
            preset = replace(preset, **{section: {**cfg, stage: {**cfg.get(stage, {}), field_: value}}})
            continue
        names = {f.name for f in fields(cfg)}
        if name not in names:
            raise AgentConfigError(f"--set {item!r}: {section} has no field {name!r}; fields: {sorted(names)}")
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
    finetune epochs for a later stage, then the stage's ``stage_loop`` entry, then ``overrides``."""
    loop_cfg = preset.state_loop if is_state else preset.loop
    if stage.finetune:
        loop_cfg = replace(loop_cfg, epochs=preset.finetune_epochs)
    return replace(loop_cfg, **{**preset.stage_loop.get(stage.name, {}), **(overrides or {})})

