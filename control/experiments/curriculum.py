"""Training a variant through its curriculum: building one stage's trainer (env, agent, HER replay), the agent
shaped for an env (observation layouts), loading a trained policy for acting, and `train_curriculum` (skip
finished stages, resume, init from the previous stage). ``pipelines/rl.py`` wires `train_curriculum`."""

from __future__ import annotations

import csv
import functools
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym

from control.agents import (
    AgentConfig, AgentConfigError, DDPGAgent, DDPGConfig, EpisodeReplay, ObservationLayout, PrivilegedLayout, Trainer,
)
from control.agents.config import LEGACY_AGENT_CONFIG, to_dict
from control.camera import CameraPolicy
from control.experiments.presets import PRESET_CONFIGS, RLPreset, apply_settings, stage_loop_config
from control.experiments.runs import (
    ExperimentError, check_same_detector, read_stage_record, restored_policy, run_sim_detector, sim_detector_params,
    stage_dir, stage_policy,
)
from control.experiments.variants import VARIANTS, Stage
from perception.detector import SimulatedDetector, SimulatedDetectorParams


def layout_of(env) -> ObservationLayout:
    from control.envs import OBSERVATION_FIELDS

    f = list(getattr(env.unwrapped, "observation_fields", OBSERVATION_FIELDS))
    memory = (f.index("estimate_age"), f.index("estimate_age") + 1) if "estimate_age" in f else None
    return ObservationLayout(gripper=(f.index("gripper_x"), f.index("gripper_y") + 1),
                             estimate=(f.index("cube_est_x"), f.index("cube_est_y") + 1),
                             camera=(f.index("camera_x"), f.index("camera_y") + 1), memory=memory)


def privileged_layout_of(env) -> PrivilegedLayout:
    """Where the privileged critic finds each part of the env's ``privileged`` observation."""
    f = list(env.unwrapped.privileged_fields)
    slots = [i for i, name in enumerate(f) if name.startswith("distractor")]
    rest, held = f.index("visible_fraction"), f.index("steps_since_detection")
    return PrivilegedLayout(gripper=(f.index("gripper_x"), f.index("gripper_y") + 1),
                            cube=(f.index("cube_x"), f.index("cube_y") + 1),
                            estimate=(f.index("cube_est_x"), f.index("cube_est_y") + 1),
                            camera=(f.index("camera_x"), f.index("camera_y") + 1),
                            distractors=(slots[0], slots[-1] + 1) if slots else (rest, rest),
                            rest=(rest, held), memory=(held, len(f)))


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def agent_config_of(record: dict) -> AgentConfig:
    """The AgentConfig of a checkpoint's record; fields it predates take the values they had then, and
    the camera names of older files ('zero') read as the CameraPolicy they meant
    (control.camera.LEGACY_NAMES)."""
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
    """The trained agent of a `make rl` checkpoint (written on any device), or of an exported policy.pt (the full
    one of a stage another starts from, or the actor-only one of a final policy: the agent then acts but refuses
    to update or be saved), for acting in ``env`` on ``device`` (its config record too). A checkpoint whose
    observation or image size differs from the env's is refused."""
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
        agent.load_state_dict(state, optimizers=False, need_critic=False)
    except AgentConfigError as e:
        raise AgentConfigError(f"{checkpoint} does not fit this env: {e}") from None
    return agent, {**ck["config"], "epoch": ck["epoch"], "env_steps": ck["env_steps"], "wall_s": ck["wall_s"]}


#: The env settings of a policy's stage that shape what it observes, which its evaluation env must share.
OBSERVATION_ENV_KWARGS = ("memory", "memory_contact_m", "memory_push_gain")


def policy_observation_kwargs(checkpoint: Path) -> dict:
    """The env settings (OBSERVATION_ENV_KWARGS) of the stage that trained ``checkpoint``, for an evaluation env that
    observes as that stage did (e.g. PushEnvConfig.memory); {} for the paper's observation."""
    from control.agents.train import load_checkpoint

    env_kwargs = load_checkpoint(checkpoint)["config"].get("stage", {}).get("env_kwargs", {})
    return {k: env_kwargs[k] for k in OBSERVATION_ENV_KWARGS if k in env_kwargs}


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
    ddpg_cfg = replace(preset.state_ddpg if is_state else preset.ddpg, **stage.ddpg)
    loop_cfg = stage_loop_config(preset, stage, is_state, overrides)
    env_kwargs = {**stage.env_kwargs, "detector": SimulatedDetector(detector or SimulatedDetectorParams())}
    if agent_cfg.critic == "privileged":
        env_kwargs["privileged_state"] = True
    make_env = functools.partial(gym.make, stage.env_id, **env_kwargs)
    reward_env = make_env().unwrapped
    # TD targets clipped to what the stage's rewards can return; HER stores the info fields its rewards read
    vis, (low, high) = reward_env.config.visibility_reward, reward_env.reward_range_per_episode()
    ddpg_cfg = replace(ddpg_cfg, target_clip=(-1.0 / (1 - ddpg_cfg.gamma) + low, vis / (1 - ddpg_cfg.gamma) + high))
    her_cfg = replace(preset.her, info_keys=reward_env.reward_info_keys)
    space = reward_env.observation_space
    image_shape = tuple(space["image"].shape) if "image" in space.spaces else None
    agent = make_agent(agent_cfg, ddpg_cfg, reward_env, seed=seed, device=device)
    render = not (agent.encoder_idle and agent.critic.encoder is None)
    if not render:  # nothing of the agent reads the image in this stage, the simulated detector neither: none rendered
        make_env = functools.partial(gym.make, stage.env_id, **env_kwargs, render_images=False)
    replay = EpisodeReplay(her_cfg, reward_env.config.max_episode_steps, space["observation"].shape[0],
                           space["desired_goal"].shape[0], reward_env.action_space.shape[0], image_shape,
                           ddpg_cfg.batch_size, privileged_dim=agent.dims.get("privileged", 0))
    record = {"variant": variant, "stage": to_dict(stage), "agent": to_dict(agent_cfg), "ddpg": to_dict(ddpg_cfg),
              "her": to_dict(her_cfg), "loop": to_dict(loop_cfg), "seed": seed, "device": str(agent.device),
              "precision_resolved": agent.precision, "render_images": render, **(record_extra or {})}
    trainer = Trainer(make_env, (reward_env.compute_reward, reward_env.compute_terminated), agent, replay, loop_cfg,
                      run_dir, record, seed=seed)
    return trainer, record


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
    """The summary `train_curriculum` returns for a stage put back from an export (or taken from another
    variant, `control.experiments.export.borrow_stages`): its progress.csv's last row, and ``trained_by`` where
    the variant that trained it (its config.json's) is another than ``variant``, so that a grid's time counts it
    once."""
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


def use_compile_cache(root: Path) -> Path:
    """torch.compile's (inductor's) cache in ``root``/inductor-cache unless TORCHINDUCTOR_CACHE_DIR names another:
    the artifacts folder keeps it, so a second run of the preset compiles its updates from it (seconds instead
    of ~1 min on 2 cores) wherever /tmp is wiped. Returns the folder in use."""
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(Path(root).resolve() / "inductor-cache"))
    return Path(os.environ["TORCHINDUCTOR_CACHE_DIR"])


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
    ``on_stage``: called with each stage's summary as soon as that stage has trained
    (`control.experiments.paper` exports it then). Returns one summary per stage trained (stage, epochs,
    env_steps, wall_s, dir; ``finished_before`` where the stage had finished before this call and trained
    nothing, its config.json left as that run wrote it), which it also logs.
    Raises ExperimentError (unknown variant or stage), AgentConfigError (a bad setting or checkpoint),
    FileNotFoundError, NonFiniteLossError."""
    from data.io import repo_relative, run_info, write_json

    from perception.devices import resolve_device

    if variant not in VARIANTS:
        raise ExperimentError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
    device = resolve_device(device)  # before any env is made
    use_compile_cache(root)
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
        check_same_detector(run_dir, det_record)
        if i <= restored_upto:
            summary.append(_restored_summary(run_dir, st.name, variant))
            want = stage_loop_config(preset_cfg, st, VARIANTS[variant][0] == "state", overrides).epochs
            if summary[-1]["epochs"] < want:  # a put-back stage has no checkpoint to go on from
                n = summary[-1]["epochs"]
                raise ExperimentError(
                    f"{run_dir}: stage {st.name} was put back from an export (or taken from another variant) with "
                    f"{n} epochs, and the {preset} preset now trains {want}; a stage without its checkpoint cannot "
                    f"train further. Export this grid into a new folder (make paper ARGS='--export NEW_FOLDER'), "
                    f"or train at the export's epochs (--set stage_epochs.{st.name}={n})")
            log(f"stage {st.name} finished in an earlier checkout (put back from its export); skipping"
                if "trained_by" not in summary[-1] else
                f"stage {st.name} is {summary[-1]['trained_by']}'s (the same run, taken from it); skipping")
            previous = restored_policy(run_dir)
            continue
        trainer, record = build_stage(variant, st, preset_cfg, seed, run_dir, dict(overrides or {}), run_info(),
                                      device=device, detector=det_params)
        record["settings"], record["tag"], record["sim_detector"] = list(settings), tag, det_record
        log(f"== {variant} / {st.name} (seed {seed}, simulated detector: {det_record['choice']}"
            f"{', as the run began' if own is not None else ''}) -> {run_dir}")
        log(trainer.replay.describe())
        try:
            earlier = read_stage_record(run_dir)
        except (OSError, ValueError):  # none yet, or an unreadable one, which training rewrites
            earlier = None
        resumed = trainer.resume()
        finished_before = trainer.epoch >= trainer.loop.epochs and earlier is not None
        if finished_before:
            # its config.json says which commit, machine and settings trained it: a rerun that trains nothing
            # leaves that record as it is
            log(f"stage {st.name} already finished ({trainer.epoch} epochs); skipping")
        else:
            if resumed and earlier is not None:  # the epochs before this one were trained by the earlier record's run
                record["trained_before"] = earlier.get("trained_before", []) + [
                    {"upto_epoch": trainer.epoch, **{k: earlier.get(k) for k in ("git_sha", "settings")}}]
            write_json(run_dir / "config.json", record, default=str)
            if not resumed and previous is not None:
                trainer.init_from(previous)
            trainer.train(progress=progress() if progress else None)
        summary.append({"stage": st.name, "epochs": trainer.epoch, "env_steps": trainer.env_steps,
                        "wall_s": round(trainer.wall_s, 1), "dir": repo_relative(run_dir),
                        **({"finished_before": True} if finished_before else {})})
        if on_stage is not None:
            on_stage(summary[-1])
        previous = run_dir / "checkpoint.pt"
    log(json.dumps(summary, indent=1))
    return summary
