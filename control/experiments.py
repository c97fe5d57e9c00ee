"""What an experiment of the paper is, as a library: a variant (architecture + curriculum of
stages), the presets of the learner (smoke / cpu / paper), overrides of their numbers, building one
stage's trainer (env, agent, HER replay), the run folders of a preset's artifacts
(``<root>/rl/<variant>[+<tag>]/seed<k>/<stage>``), training a variant through its curriculum and
loading a trained policy for acting.

``pipelines/rl.py`` wires `train_curriculum` to the command line; ``control.evaluation``,
``control.paper`` and ``pipelines/camera_switch.py`` use the rest.
"""

from __future__ import annotations

import csv
import functools
import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym

from control.agents import (
    AgentConfig, AgentConfigError, DDPGAgent, DDPGConfig, EpisodeReplay, HERConfig, LoopConfig, ObservationLayout,
    PrivilegedLayout, Trainer,
)
from control.agents.config import LEGACY_AGENT_CONFIG, to_dict
from control.camera import CameraPolicy
from perception.detector import SimulatedDetector, SimulatedDetectorParams


@dataclass(frozen=True)
class Stage:
    name: str
    env_id: str
    env_kwargs: dict = field(default_factory=dict)
    camera_override: CameraPolicy | None = None
    """The stage's AgentConfig.camera_override (None: the architecture's camera policy)."""
    finetune: bool = False
    """A stage that starts from the previous stage's weights; it trains RLPreset.finetune_epochs."""


def _chain(active: bool, distractor_kwargs: dict | None = None) -> tuple[Stage, ...]:
    """Paper curriculum: without distractors first (active cameras: static-camera pretraining
    first), then with distractors from those weights."""
    d = distractor_kwargs or {}
    stages = [Stage("static-nodistr", "control.envs:OccludedPush-v0",
                    camera_override=CameraPolicy.STATIC if active else None)]
    if active:
        stages.append(Stage("active-nodistr", "control.envs:OccludedPush-v0", finetune=True))
    stages.append(Stage("distractors", "control.envs:OccludedPushDistractors-v0", d, finetune=True))
    return tuple(stages)


#: variant -> (architecture, curriculum). docs/spec.md "Variants to run".
VARIANTS: dict[str, tuple[str, tuple[Stage, ...]]] = {
    "cam-static": ("cam-static", _chain(False)),
    # Fig. 2a only: the paper trains these two without distractors (nothing reads a distractor stage of them)
    "cam-static-absolute": ("cam-static-absolute", _chain(False)[:1]),
    "cam-static-image": ("cam-static-image", _chain(False)[:1]),
    "cam-active-abstr": ("cam-active-abstr", _chain(True)),
    "cam-active-full": ("cam-active-full", _chain(True)),
    "cam-random": ("cam-random", _chain(False)),
    "cam-active-abstr-vis": ("cam-active-abstr", _chain(True, {"visibility_reward": 0.25})),
    # ours: pretraining with a randomly moving camera instead of a still one (see README, camera switch)
    "cam-active-abstr-randpre": ("cam-active-abstr", (
        Stage("random-nodistr", "control.envs:OccludedPush-v0", camera_override=CameraPolicy.RANDOM),
        Stage("active-nodistr", "control.envs:OccludedPush-v0", finetune=True),
        Stage("distractors", "control.envs:OccludedPushDistractors-v0", finetune=True))),
    # Fig. 2a: the active camera without distractors from scratch (no static-camera pretraining), beside
    # cam-active-abstr's pretrained curve; like the two above, nothing reads a distractor stage of it
    "cam-active-abstr-nopretrain": ("cam-active-abstr", (Stage("active-nodistr", "control.envs:OccludedPush-v0"),)),
    "cam-active-abstr-scratch": ("cam-active-abstr", (Stage("distractors", "control.envs:OccludedPushDistractors-v0"),)),
    # the learner's proof: true cube xy observed, no image (beyond the paper)
    "state": ("state", (Stage("state", "control.envs:OccludedPushState-v0"),)),
}


def shared_stages(variant: str, other: str) -> int:
    """How many stages, from the first on, ``variant``'s curriculum has in common with ``other``'s: the same
    architecture and the same stages (name, env and its settings, camera, finetune) up to and including each,
    so that at one preset, seed and simulated detector they are the same training run (e.g. cam-active-abstr-vis
    and cam-active-abstr up to the distractor stage, where only the first has the visibility reward)."""
    (arch, stages), (other_arch, other_stages) = VARIANTS[variant], VARIANTS[other]
    if variant == other or arch != other_arch:
        return 0
    n = 0
    while n < min(len(stages), len(other_stages)) and stages[n] == other_stages[n]:
        n += 1
    return n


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


def layout_of(env) -> ObservationLayout:
    from control.envs import OBSERVATION_FIELDS

    f = list(OBSERVATION_FIELDS)
    return ObservationLayout(gripper=(f.index("gripper_x"), f.index("gripper_y") + 1),
                             estimate=(f.index("cube_est_x"), f.index("cube_est_y") + 1),
                             camera=(f.index("camera_x"), f.index("camera_y") + 1))


def privileged_layout_of(env) -> PrivilegedLayout:
    """Where the privileged critic finds each part of the env's ``privileged`` observation."""
    f = list(env.unwrapped.privileged_fields)
    slots = [i for i, name in enumerate(f) if name.startswith("distractor")]
    rest = f.index("visible_fraction")
    return PrivilegedLayout(gripper=(f.index("gripper_x"), f.index("gripper_y") + 1),
                            cube=(f.index("cube_x"), f.index("cube_y") + 1),
                            estimate=(f.index("cube_est_x"), f.index("cube_est_y") + 1),
                            camera=(f.index("camera_x"), f.index("camera_y") + 1),
                            distractors=(slots[0], slots[-1] + 1) if slots else (rest, rest),
                            rest=(rest, len(f)))


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def agent_config_of(record: dict) -> AgentConfig:
    """The AgentConfig of a checkpoint's record; fields it predates take the values they had then, and
    the first wave's camera names ('zero') read as today's CameraPolicy (control.camera.LEGACY_NAMES)."""
    fields_ = {**LEGACY_AGENT_CONFIG, **_tuples(record)}
    fields_["camera_override"] = CameraPolicy.parse(fields_.get("camera_override"), name="camera_override",
                                                    optional=True, legacy=True, error=AgentConfigError)
    return AgentConfig(**fields_)


def make_agent(agent_cfg: AgentConfig, ddpg_cfg: DDPGConfig, env, seed: int = 0, device: str = "cpu") -> DDPGAgent:
    """A DDPGAgent shaped for ``env`` (a privileged critic reads the env's ``privileged`` vector), its networks
    on ``device`` ('auto', 'cpu', 'cuda')."""
    env = env.unwrapped
    space = env.observation_space
    image_shape = tuple(space["image"].shape) if "image" in space.spaces else None
    priv = agent_cfg.critic == "privileged"
    if priv and "privileged" not in space.spaces:
        raise AgentConfigError("critic='privileged' needs an env made with privileged_state=True")
    return DDPGAgent(agent_cfg, ddpg_cfg, space["observation"].shape[0], space["desired_goal"].shape[0],
                     env.action_space.shape[0], layout_of(env), image_shape, seed=seed,
                     privileged_layout=privileged_layout_of(env) if priv else None,
                     privileged_dim=space["privileged"].shape[0] if priv else 0, device=device)


def load_policy(checkpoint: Path, env, device: str = "cpu") -> tuple[DDPGAgent, dict]:
    """The trained agent of a `make rl` checkpoint (written on any device), for acting in ``env`` on
    ``device`` (its config record too). A checkpoint whose observation or image size differs from the
    env's is refused."""
    from control.agents.train import load_checkpoint

    ck = load_checkpoint(checkpoint)
    state = ck["agent"]
    agent_cfg, ddpg_cfg = agent_config_of(state["agent_config"]), DDPGConfig(**_tuples(state["ddpg_config"]))
    if agent_cfg.critic == "privileged" and "privileged" not in env.unwrapped.observation_space.spaces:
        # acting needs the actor only; the critic's shape comes from the training env's fields
        env = gym.make(env.unwrapped.spec.id if env.unwrapped.spec else "control.envs:OccludedPush-v0",
                       config=env.unwrapped.config, privileged_state=True)
    agent = make_agent(agent_cfg, ddpg_cfg, env, device=device)
    try:
        agent.load_state_dict(state, optimizers=False)
    except AgentConfigError as e:
        raise AgentConfigError(f"{checkpoint} does not fit this env: {e}") from None
    return agent, {**ck["config"], "epoch": ck["epoch"], "env_steps": ck["env_steps"], "wall_s": ck["wall_s"]}


def sim_detector_params(choice: str, root: Path) -> tuple[SimulatedDetectorParams, dict]:
    """The simulated detector's parameters for ``choice`` ('paper', 'calibrated', 'auto' or a JSON path; see
    RLPreset.sim_detector) and the record config.json keeps of it (choice, file, params). ``root``: the
    preset's artifacts folder, where `make detector` wrote detector/calibration.json."""
    calib = Path(root) / "detector" / "calibration.json"
    if choice == "auto":
        choice = "calibrated" if calib.exists() else "paper"
    if choice == "paper":
        params, source = SimulatedDetectorParams(), None
    else:
        path = calib if choice == "calibrated" else Path(choice)
        if not path.exists():
            raise FileNotFoundError(
                f"--sim-detector {choice}: no calibration at {path}; run `make detector` first (it writes "
                f"{calib}), name a calibration JSON, or train with --sim-detector paper")
        from data.io import repo_relative

        params, source = SimulatedDetectorParams.from_json(path), repo_relative(path)
    return params, {"choice": "paper" if source is None else ("calibrated" if choice == "calibrated" else "file"),
                    "file": source, "params": asdict(params)}


def stage_loop_config(preset: RLPreset, stage: Stage, is_state: bool = False, overrides: dict | None = None) -> LoopConfig:
    """The LoopConfig one stage trains with: the preset's loop (state_loop for the state learner), the
    finetune epochs for a later stage, then the stage's ``stage_loop`` entry, then ``overrides``."""
    loop_cfg = preset.state_loop if is_state else preset.loop
    if stage.finetune:
        loop_cfg = replace(loop_cfg, epochs=preset.finetune_epochs)
    return replace(loop_cfg, **{**preset.stage_loop.get(stage.name, {}), **(overrides or {})})


def build_stage(variant: str, stage: Stage, preset: RLPreset, seed: int, run_dir: Path, overrides: dict,
                record_extra: dict | None = None, device: str = "cpu",
                detector: SimulatedDetectorParams | None = None) -> tuple[Trainer, dict]:
    """The trainer of one curriculum stage and the record that its config.json and checkpoints carry
    (``record_extra``: what the caller adds, e.g. git sha and versions). ``overrides``: LoopConfig fields.
    ``device``: where the updates run (collection workers act on the CPU). ``detector``: the simulated
    detector of the training and evaluation envs (None: the paper's p(v))."""
    arch, _ = VARIANTS[variant]
    is_state = arch == "state"
    agent_cfg = replace(preset.state_agent if is_state else preset.agent, architecture=arch,
                        camera_override=stage.camera_override)
    ddpg_cfg = preset.state_ddpg if is_state else preset.ddpg
    loop_cfg = stage_loop_config(preset, stage, is_state, overrides)
    vis = stage.env_kwargs.get("visibility_reward", 0.0)
    ddpg_cfg = replace(ddpg_cfg, target_clip=(-1.0 / (1 - ddpg_cfg.gamma), vis / (1 - ddpg_cfg.gamma)))
    her_cfg = replace(preset.her, info_keys=("detected",) if vis else ())
    env_kwargs = {**stage.env_kwargs, "detector": SimulatedDetector(detector or SimulatedDetectorParams())}
    if agent_cfg.critic == "privileged":
        env_kwargs["privileged_state"] = True
    make_env = functools.partial(gym.make, stage.env_id, **env_kwargs)
    reward_env = make_env().unwrapped
    space = reward_env.observation_space
    image_shape = tuple(space["image"].shape) if "image" in space.spaces else None
    agent = make_agent(agent_cfg, ddpg_cfg, reward_env, seed=seed, device=device)
    replay = EpisodeReplay(her_cfg, reward_env.config.max_episode_steps, space["observation"].shape[0],
                           space["desired_goal"].shape[0], reward_env.action_space.shape[0], image_shape,
                           ddpg_cfg.batch_size, privileged_dim=agent.dims.get("privileged", 0))
    record = {"variant": variant, "stage": to_dict(stage), "agent": to_dict(agent_cfg), "ddpg": to_dict(ddpg_cfg),
              "her": to_dict(her_cfg), "loop": to_dict(loop_cfg), "seed": seed, "device": str(agent.device),
              **(record_extra or {})}
    trainer = Trainer(make_env, (reward_env.compute_reward, reward_env.compute_terminated), agent, replay, loop_cfg,
                      run_dir, record, seed=seed)
    return trainer, record


# ---------------------------------------------------------------------------------------- run folders
class ExperimentError(ValueError):
    """An experiment that does not exist: an unknown variant, a stage not in the variant's curriculum."""


def user_errors() -> tuple[type[BaseException], ...]:
    """What a user can fix, for a command line to say in one line (exit 2) rather than a traceback: an
    unknown variant or stage, a bad setting, a missing, unreadable or mismatched artifact (ExperimentError,
    AgentConfigError, DatasetError, WeightsError are ValueErrors), a diverged training run."""
    from control.agents.ddpg import NonFiniteLossError

    return (ValueError, FileNotFoundError, NonFiniteLossError)


def run_name(variant: str, tag: str = "") -> str:
    """``<variant>+<tag>``: a tag keeps an ablation's runs (and its evaluation row) apart."""
    return f"{variant}+{tag}" if tag else variant


def split_run_name(run: str) -> tuple[str, str]:
    """(variant, tag) of a `run_name` (tag '' for an untagged run)."""
    variant, _, tag = run.partition("+")
    return variant, tag


def stage_dir(root: Path, variant: str, seed: int, stage: str, tag: str = "") -> Path:
    """<root>/rl/<variant>[+<tag>]/seed<k>/<stage>, ``root`` a preset's artifacts folder (artifacts/<preset>)."""
    return Path(root) / "rl" / run_name(variant, tag) / f"seed{seed}" / stage


#: the policy of a finished stage whose folder holds no checkpoint: put back from an export of an earlier
#: checkout (`control.paper.restore_cell`); such a stage counts as finished and cannot train further
RESTORED_POLICY = "policy.pt"


def restored_policy(run_dir: Path) -> Path | None:
    """``run_dir``'s RESTORED_POLICY where the folder has no checkpoint of its own, else None."""
    run_dir = Path(run_dir)
    if any((run_dir / n).exists() for n in ("checkpoint.pt", "checkpoint.prev.pt")):
        return None
    return run_dir / RESTORED_POLICY if (run_dir / RESTORED_POLICY).exists() else None


def stage_policy(run_dir: Path) -> Path:
    """The policy a stage folder holds: its checkpoint.pt, or its restored policy (`restored_policy`)."""
    return restored_policy(run_dir) or Path(run_dir) / "checkpoint.pt"


def stage_finished(run_dir: Path) -> bool:
    """Whether the stage folder's progress.csv reached the epochs its config.json asks for."""
    run_dir = Path(run_dir)
    if not ((run_dir / "progress.csv").exists() and (run_dir / "config.json").exists()):
        return False
    rows = list(csv.DictReader((run_dir / "progress.csv").open()))
    return bool(rows) and int(rows[-1]["epoch"]) >= int(read_stage_record(run_dir)["loop"]["epochs"])


def last_stage_checkpoint(root: Path, variant: str, seed: int, tag: str = "") -> Path:
    """The checkpoint of the last stage of ``variant``'s curriculum: the policy that evaluation takes (its
    restored policy where the stage was put back from an export, `restored_policy`)."""
    return stage_policy(stage_dir(root, variant, seed, VARIANTS[variant][1][-1].name, tag))


def read_stage_record(run_dir: Path) -> dict:
    """The config.json of a stage folder that `train_curriculum` wrote (variant, seed, stage, settings, tag)."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} is not a stage folder of `make rl` (no config.json)")
    return json.loads(path.read_text())


def recorded_sim_detector(record: dict) -> dict:
    """The ``sim_detector`` entry of a stage's record (config.json, a checkpoint's config); a record from
    before the option means the paper's p(v), the only one there was."""
    return record.get("sim_detector") or {"choice": "paper", "file": None, "params": asdict(SimulatedDetectorParams())}


def _has_trained(run_dir: Path) -> bool:
    """Whether a stage folder has a record and a policy (a checkpoint, or a policy put back from an export)."""
    run_dir = Path(run_dir)
    has_policy = restored_policy(run_dir) or any((run_dir / f).exists() for f in ("checkpoint.pt", "checkpoint.prev.pt"))
    return bool(has_policy) and (run_dir / "config.json").exists()


def run_sim_detector(root: Path, variant: str, seed: int, tag: str = "", resume: Path | None = None) -> dict | None:
    """The ``sim_detector`` record (`recorded_sim_detector`) of the run ``variant`` / ``seed`` / ``tag``: that of
    the stage folder ``resume`` where it has trained (it may lie outside ``root``), else that of the run's first
    stage under ``root`` that has trained; None where none has."""
    candidates = ([Path(resume)] if resume else []) + [stage_dir(root, variant, seed, st.name, tag)
                                                       for st in VARIANTS[variant][1]]
    for run_dir in candidates:
        if _has_trained(run_dir):
            return recorded_sim_detector(read_stage_record(run_dir))
    return None


def _check_same_detector(run_dir: Path, det_record: dict) -> None:
    """A stage that has a checkpoint (or a restored policy) continues, or counts as finished, only with the
    simulated detector it trained with."""
    run_dir = Path(run_dir)
    if not _has_trained(run_dir):
        return
    before = recorded_sim_detector(read_stage_record(run_dir))
    if json.dumps(before["params"], sort_keys=True) != json.dumps(det_record["params"], sort_keys=True):
        raise AgentConfigError(
            f"{run_dir} trained with the {before['choice']} simulated detector ({before.get('file') or 'paper p(v)'}); "
            f"continuing it with the {det_record['choice']} one ({det_record.get('file') or 'paper p(v)'}) would mix "
            f"two detectors in one run: pass --sim-detector {before.get('file') or before['choice']}, or --tag a new run")


def cycle_progress():
    """A progress bar over each epoch's cycles on a terminal; none in a log, where the trainer's one line
    per epoch says enough."""
    import sys

    from tqdm import tqdm

    if not sys.stderr.isatty():
        return None

    state = {"bar": None}

    def update(cycle: int, cycles: int, epoch: int) -> None:
        if state["bar"] is None or cycle == 1:
            if state["bar"] is not None:
                state["bar"].close()
            state["bar"] = tqdm(total=cycles, desc=f"epoch {epoch + 1} cycles", unit="cycle", leave=False,
                                dynamic_ncols=True)
        state["bar"].update(1)
        if cycle == cycles:
            state["bar"].close()
            state["bar"] = None

    return update


def _restored_summary(run_dir: Path, name: str, variant: str) -> dict:
    """The summary `train_curriculum` returns for a stage put back from an export (or taken from another variant,
    `control.paper.borrow_stages`): its progress.csv's last row, and ``trained_by`` where the variant that
    trained it (its config.json's) is another than ``variant``, so that a grid's time counts it once."""
    from data.io import repo_relative

    path = Path(run_dir) / "progress.csv"
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    if not rows:
        raise ExperimentError(f"{run_dir} belongs to a run put back from an export but has no progress.csv rows; "
                              f"delete the run's folder to train it again")
    last = rows[-1]
    trained_by = read_stage_record(run_dir).get("variant", variant)
    return {"stage": name, "epochs": int(last["epoch"]), "env_steps": int(last["env_steps"]),
            "wall_s": float(last["wall_s"]), "dir": repo_relative(run_dir), "restored": True,
            **({"trained_by": trained_by} if trained_by != variant else {})}


def train_curriculum(variant: str, preset: str, seed: int, root: Path, *, overrides: dict | None = None,
                     settings: Sequence[str] = (), tag: str = "", resume: Path | None = None,
                     stage: str | None = None, init: Path | None = None,
                     progress: Callable[[], Callable | None] | None = cycle_progress,
                     log: Callable[[str], None] = print, device: str = "auto",
                     sim_detector: str | None = None, on_stage: Callable[[dict], None] | None = None) -> list[dict]:
    """Train ``variant`` at ``preset`` (a key of PRESET_CONFIGS, changed by ``settings``, SECTION.FIELD=VALUE
    as `apply_settings`) through its curriculum, each stage in its folder under ``root`` (a preset's
    artifacts folder; `stage_dir`). A stage starts from the previous stage's checkpoint (weights +
    normaliser), or from ``init`` for the first; finished stages are skipped and an interrupted one resumes
    from its last epoch; a stage put back from an export (`restored_policy`) is finished, and so are the ones
    before it. ``resume``: a stage folder to continue (its config.json names the stage; the
    stages before it are taken as done). ``stage``: train only this one. ``overrides``: LoopConfig fields
    (epochs, n_envs). ``progress``: called once per stage for the trainer's per-cycle callback. ``device``:
    where the updates run ('auto': CUDA when torch sees a GPU). ``sim_detector``: the simulated detector in
    the loop (None: the one the run has trained with, by the record of ``resume`` or of the run's first stage
    that has trained, not by rereading a calibration file that a later `make detector` may have rewritten; else
    the preset's;
    `sim_detector_params`); a stage resumes only with the one it started with.
    ``on_stage``: called with each stage's summary as soon as that stage has trained (`control.paper` exports
    it then). Returns one summary per stage trained (stage, epochs, env_steps, wall_s, dir), which it also logs.
    Raises ExperimentError (unknown variant or stage), AgentConfigError (a bad setting or checkpoint),
    FileNotFoundError, NonFiniteLossError."""
    from data.io import repo_relative, run_info, write_json

    from perception.devices import resolve_device

    if variant not in VARIANTS:
        raise ExperimentError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
    device = resolve_device(device)  # before any env is made
    preset_cfg = apply_settings(PRESET_CONFIGS[preset], list(settings))
    own = None if sim_detector else run_sim_detector(root, variant, seed, tag, resume)
    if own is not None:  # no choice made: a run that has trained goes on with its own detector, whatever the default
        det_params, det_record = SimulatedDetectorParams.from_dict(own["params"]), own
    else:
        det_params, det_record = sim_detector_params(sim_detector or preset_cfg.sim_detector, root)
    _, stages = VARIANTS[variant]
    names = [s.name for s in stages]
    if stage and stage not in names:
        raise ExperimentError(f"variant {variant} has stages {names}, not {stage!r}")
    resume_stage = read_stage_record(resume)["stage"]["name"] if resume else None
    # a stage put back from an export (restored_policy) finished in an earlier checkout, and so did the ones before it
    restored_upto = max((i for i, st in enumerate(stages)
                         if restored_policy(stage_dir(root, variant, seed, st.name, tag))), default=-1)
    previous: Path | None = init
    summary = []
    for i, st in enumerate(stages):
        run_dir = Path(resume) if st.name == resume_stage else stage_dir(root, variant, seed, st.name, tag)
        skip = (stage and st.name != stage) or (resume_stage and i < names.index(resume_stage))
        if skip:
            previous = stage_policy(run_dir)
            continue
        _check_same_detector(run_dir, det_record)
        if i <= restored_upto:
            summary.append(_restored_summary(run_dir, st.name, variant))
            log(f"stage {st.name} finished in an earlier checkout (put back from its export); skipping"
                if "trained_by" not in summary[-1] else
                f"stage {st.name} is {summary[-1]['trained_by']}'s (the same run, taken from it); skipping")
            previous = restored_policy(run_dir)
            continue
        trainer, record = build_stage(variant, st, preset_cfg, seed, run_dir, dict(overrides or {}), run_info(),
                                      device=device, detector=det_params)
        record["settings"], record["tag"], record["sim_detector"] = list(settings), tag, det_record
        write_json(run_dir / "config.json", record, default=str)
        log(f"== {variant} / {st.name} (seed {seed}, simulated detector: {det_record['choice']}"
            f"{', as the run began' if own is not None else ''}) -> {run_dir}")
        log(trainer.replay.describe())
        resumed = trainer.resume()
        if trainer.epoch >= trainer.loop.epochs:
            log(f"stage {st.name} already finished ({trainer.epoch} epochs); skipping")
        else:
            if not resumed and previous is not None:
                trainer.init_from(previous)
            trainer.train(progress=progress() if progress else None)
        summary.append({"stage": st.name, "epochs": trainer.epoch, "env_steps": trainer.env_steps,
                        "wall_s": round(trainer.wall_s, 1), "dir": repo_relative(run_dir)})
        if on_stage is not None:
            on_stage(summary[-1])
        previous = run_dir / "checkpoint.pt"
    log(json.dumps(summary, indent=1))
    return summary
