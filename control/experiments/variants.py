"""What a variant of the paper's experiments is: an architecture and its curriculum of stages
(docs/spec.md "Variants to run"), which variants share their first stages, and the variant lists of the grid,
Table 1 and the real-detector evaluation."""

from __future__ import annotations

from dataclasses import dataclass, field

from control.camera import CameraPolicy


@dataclass(frozen=True)
class Stage:
    name: str
    env_id: str
    env_kwargs: dict = field(default_factory=dict)
    camera_override: CameraPolicy | None = None
    """The stage's AgentConfig.camera_override (None: the architecture's camera policy)."""
    finetune: bool = False
    """A stage that starts from the previous stage's weights; it trains RLPreset.finetune_epochs."""
    ddpg: dict = field(default_factory=dict)
    """DDPGConfig fields this stage sets over the preset's (and over ``--set ddpg.*``): what a variant of ours
    changes in the learner, e.g. the camera's action price."""
    budget_of: str | None = None
    """A variant whose whole curriculum's env steps this stage trains for, at whatever preset (its epochs
    computed by `control.experiments.presets.stage_loop_config`): a baseline given the same experience as the
    curriculum it is compared with. None: the preset's epochs."""


def _chain(active: bool, distractor_kwargs: dict | None = None, every: dict | None = None,
           ddpg: dict | None = None) -> tuple[Stage, ...]:
    """Paper curriculum: without distractors first (active cameras: static-camera pretraining
    first), then with distractors from those weights. ``every``: env settings of every stage (e.g. the
    observation's memory); ``ddpg``: DDPGConfig fields of every stage (`Stage.ddpg`)."""
    e, c = every or {}, ddpg or {}
    d = {**e, **(distractor_kwargs or {})}
    stages = [Stage("static-nodistr", "control.envs:OccludedPush-v0", dict(e),
                    camera_override=CameraPolicy.STATIC if active else None, ddpg=dict(c))]
    if active:
        stages.append(Stage("active-nodistr", "control.envs:OccludedPush-v0", dict(e), finetune=True, ddpg=dict(c)))
    stages.append(Stage("distractors", "control.envs:OccludedPushDistractors-v0", d, finetune=True, ddpg=dict(c)))
    return tuple(stages)


#: Ours, the eye's memory (PushEnvConfig.memory): the estimate's age in the observation, and a held estimate that
#: follows the gripper's pushes while the cube is missed; every stage, so the policy is trained as it is evaluated.
MEMORY = {"memory": "filter"}


#: Ours, an information reward (PushEnvConfig.estimate_reward, per metre the estimate comes closer to the cube) in the
#: distractor stage, where the cube hides: a re-detection of a 10 cm stale estimate earns 0.5, twice the visibility
#: reward's 0.25 per detected step.
ESTIMATE_REWARD = {"estimate_reward": 5.0}


#: Ours, a lighter price on the camera's actions (DDPGConfig.camera_action_l2; the hand's stays the preset's
#: action_l2): at 5 seeds on the test scenes its eye finds a hidden cube before cam-active-abstr's on 0.52 of the
#: hidden starts against 0.12, at the same success (docs/experiments.md, "The camera's action penalty").
CAMERA_L2 = {"camera_action_l2": 0.1}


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
    # ours: pretraining with a randomly moving camera instead of a still one
    # (docs/experiments.md, "The camera switch of the 40-updates runs")
    "cam-active-abstr-randpre": ("cam-active-abstr", (
        Stage("random-nodistr", "control.envs:OccludedPush-v0", camera_override=CameraPolicy.RANDOM),
        Stage("active-nodistr", "control.envs:OccludedPush-v0", finetune=True),
        Stage("distractors", "control.envs:OccludedPushDistractors-v0", finetune=True))),
    # Fig. 2a: the active camera without distractors from scratch (no static-camera pretraining), beside
    # cam-active-abstr's pretrained curve; like the two above, nothing reads a distractor stage of it
    "cam-active-abstr-nopretrain": ("cam-active-abstr", (Stage("active-nodistr", "control.envs:OccludedPush-v0"),)),
    # the curriculum claim's baseline: distractor scenes from the first step, as many env steps as cam-active-abstr's
    # three stages together (so that the claim does not confound the curriculum with less experience)
    "cam-active-abstr-scratch": ("cam-active-abstr", (Stage("distractors", "control.envs:OccludedPushDistractors-v0",
                                                            budget_of="cam-active-abstr"),)),
    # ours: the paper's three camera policies with the estimate's memory (MEMORY), learned vs random vs static
    "cam-active-abstr-mem": ("cam-active-abstr", _chain(True, every=MEMORY)),
    "cam-random-mem": ("cam-random", _chain(False, every=MEMORY)),
    "cam-static-mem": ("cam-static", _chain(False, every=MEMORY)),
    # ours: the memory and the information reward (ESTIMATE_REWARD); its first two stages are cam-active-abstr-mem's
    "cam-active-abstr-mem-info": ("cam-active-abstr", _chain(True, ESTIMATE_REWARD, every=MEMORY)),
    # ours: the camera's actions priced at CAMERA_L2, every stage (as `--set ddpg.camera_action_l2=0.1`; the price
    # applies where the camera acts, so its static-camera stage trains as cam-active-abstr's does, but it is not
    # lent: a lent stage's full policy would go into every export of cam-active-abstr, 3.2 MB a cell)
    "cam-active-abstr-camera-l2": ("cam-active-abstr", _chain(True, ddpg=CAMERA_L2)),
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


#: docs/spec.md "Variants to run" (+ the no-pretraining active run of Fig. 2a, + ours: moving-camera pretraining).
GRID = ("cam-static", "cam-static-absolute", "cam-static-image", "cam-active-abstr", "cam-active-full", "cam-random",
        "cam-active-abstr-vis", "cam-active-abstr-scratch", "cam-active-abstr-nopretrain", "cam-active-abstr-randpre")
TABLE1 = ("cam-active-abstr", "cam-active-abstr-vis", "cam-active-full", "cam-random", "cam-static")
#: The variants evaluated with the real detector in distractor scenes: Table 1's, and the from-scratch run of the
#: curriculum claim and ours (rows below the paper's). The others of GRID are read at their first stage (Fig. 2a).
#: (OURS are evaluated too, `control.experiments.paper`.)
EVALUATED = TABLE1 + ("cam-active-abstr-scratch", "cam-active-abstr-randpre")
#: Ours: the camera policies with memory, evaluated like Table 1's (rows below the paper's).
MEMORY_VARIANTS = ("cam-active-abstr-mem", "cam-random-mem", "cam-static-mem", "cam-active-abstr-mem-info")
#: Every variant of ours that is evaluated like Table 1's, in the order of its rows below the paper's.
OURS = ("cam-active-abstr-camera-l2",) + MEMORY_VARIANTS
