"""Configuration of the learner (docs/spec.md "Agents" and "DDPG + HER"). Every number is a field.

The learner knows nothing about the pushing env: which slices of the observation vector are the
gripper, the object estimate and the camera is told by an ``ObservationLayout`` (the pipeline
builds it from the env's field list); without one, the vector is used as it is.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from control.agents.architectures import ARCHITECTURES
from control.camera import CameraPolicy, to_plain


class AgentConfigError(ValueError):
    """A learner configuration value is unknown, out of range or inconsistent."""


@dataclass(frozen=True)
class ObservationLayout:
    """Index ranges [start, stop) of the observation vector's parts, and the action's."""

    gripper: tuple[int, int] = (0, 2)
    estimate: tuple[int, int] = (2, 4)
    camera: tuple[int, int] = (4, 6)
    memory: tuple[int, int] | None = None
    """The estimate's memory fields (the env's PushEnvConfig.memory: its age), appended to the vector features
    where present; None: the observation has none (the paper)."""
    gripper_action: tuple[int, int] = (0, 2)
    camera_action: tuple[int, int] = (2, 4)


@dataclass(frozen=True)
class PrivilegedLayout:
    """Index ranges [start, stop) of the simulator-truth vector that a privileged critic reads
    (the env's ``privileged`` observation). Positions are made relative to the TRUE object inside
    the agent; ``distractors`` holds (present, x, y) per slot; ``rest`` is passed as it is."""

    gripper: tuple[int, int]
    cube: tuple[int, int]
    estimate: tuple[int, int]
    camera: tuple[int, int]
    distractors: tuple[int, int]
    rest: tuple[int, int]
    memory: tuple[int, int] | None = None
    """What the actor's memory holds besides ô (the steps since the last detection, this step's flag): read after
    ``rest``, or dropped with ``estimate`` where AgentConfig.critic_memory is False. None: part of ``rest``."""


#: The camera policies that AgentConfig.camera_override may force (None: the architecture's).
CAMERA_OVERRIDES = (CameraPolicy.STATIC, CameraPolicy.RANDOM)


@dataclass(frozen=True)
class AgentConfig:
    architecture: str = "cam-active-abstr"
    """One of control.agents.architectures.ARCHITECTURES."""
    hidden: int = 64
    """Width of every fully connected layer (paper: 64)."""
    n_layers: int = 3
    """Fully connected layers of the actor trunk (paper: 3)."""
    cnn_channels: tuple[int, int, int] = (16, 32, 64)
    cnn_kernels: tuple[int, int, int] = (4, 4, 4)
    cnn_strides: tuple[int, int, int] = (2, 2, 4)
    image_embedding: int = 64
    batch_norm: str = "train_eval"
    """'train_eval': batch statistics in updates, running statistics when acting and in targets;
    'always_batch': batch statistics everywhere (the original TF code)."""
    image_merge: str = "after_trunk"
    """Where the image embedding is added in the actor. 'after_trunk' (the original): heads read
    trunk(vector) + image (abstr: the camera head only; one linear layer, no extra FC layer);
    'after_first': added after the first FC layer, the abstr camera head behind an extra FC layer
    (this project before the learner issue; checkpoints without this field load as it)."""
    camera_in_features: bool = True
    """Does the vector feature include the camera xy? The paper's object-centric vector
    ([h - ô, g - ô]) omits it (False)."""
    weight_init: str = "original"
    """'original': glorot-uniform weights and zero biases for conv and dense layers, every output
    layer (actor heads, Q) uniform in +-final_init, so an untrained actor outputs near-zero actions;
    'torch': PyTorch's default initialisation."""
    final_init: float = 3e-3
    embedding_init: str = "glorot"
    """The image encoder's output layer (the embedding added to the vector trunk): 'glorot' (with
    weight_init='original', as every other layer); 'zeros' (ours): weights and bias start at zero, so the
    untrained network is the vector-only one and the image enters as its gradient makes it useful (the
    zero-initialised residual branch of ReZero / Fixup)."""
    critic: str = "symmetric"
    """'symmetric' (the paper: the critic sees what the actor sees, image included); 'privileged'
    (asymmetric: the critic sees simulator truth, no image, see PrivilegedLayout)."""
    critic_memory: bool = True
    """With critic='privileged': does the critic also read what the actor's memory holds (its estimate ô and the
    estimate's age, i.e. the steps since the last detection and this step's flag)? True: state and memory, so the
    value of a look depends on what the actor already knows (Baisero & Amato, AAMAS 2022, condition on history
    and state). False: simulator truth alone (gripper, goal, camera, distractors, visible fraction), the
    ablation of the critic's inputs."""
    augment_shift_px: int = 0
    """Image augmentation in the updates: every image of a batch shifted by up to this many pixels per axis,
    borders repeated (DrQ's random shift; 0: none, the paper). Acting sees the images as rendered."""
    aux_weight: float = 0.0
    """With critic='privileged': weight of an auxiliary loss on the actor's image encoder, a linear head that
    predicts the cube's xy relative to the camera and its visible fraction (simulator truth) from the
    image embedding (0: none)."""
    skip_idle_encoder: bool = False
    """Run the actor without its image where the image can change nothing the agent does: an 'abstr' actor
    (the image feeds its camera head only) in a stage that does not hand it the camera (camera_override
    static or random), with no auxiliary loss. There the encoder's output reaches no executed action, no
    TD target and no loss but the unused camera head's action L2, so the updates and acting skip the CNN
    (the camera head is then held near zero on the trunk alone) and the encoder keeps its weights until the
    camera is handed over. False: the original, which runs (and L2-shapes) it anyway. The cpu preset's
    first stage of cam-active-abstr takes less than half the time with it (docs/experiments.md, "Cheaper cells")."""
    camera_override: CameraPolicy | None = None
    """None: the architecture decides (ArchSpec.camera); CameraPolicy.STATIC ('static'): camera action
    forced to zero (the curriculum's static-camera pretraining of an active agent); RANDOM ('random'):
    the executed camera action is uniform random while the (unused) camera head is held near zero by the
    action L2 (ours: pretraining that shows the hand and the critic a moving camera, and hands over a
    camera head that keeps still). With STATIC the camera head's output is zeroed inside the actor and
    exploration is added after it, as in the original: random exploration steps do move the camera, so
    the critic learns what camera actions do, and the action L2 keeps the unused head near zero for the
    switch. A string value is taken and stored as the enum; checkpoints written before 81b3c5d say
    'zero' (control.experiments.curriculum.agent_config_of maps it when reading)."""

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise AgentConfigError(f"unknown architecture {self.architecture!r}; choose one of {sorted(ARCHITECTURES)}")
        if self.hidden < 1 or self.n_layers < 1:
            raise AgentConfigError("hidden and n_layers must be >= 1")
        if self.batch_norm not in ("train_eval", "always_batch"):
            raise AgentConfigError(f"batch_norm must be 'train_eval' or 'always_batch', got {self.batch_norm!r}")
        if self.image_merge not in ("after_trunk", "after_first"):
            raise AgentConfigError(f"image_merge must be 'after_trunk' or 'after_first', got {self.image_merge!r}")
        if self.weight_init not in ("original", "torch"):
            raise AgentConfigError(f"weight_init must be 'original' or 'torch', got {self.weight_init!r}")
        if self.embedding_init not in ("glorot", "zeros"):
            raise AgentConfigError(f"embedding_init must be 'glorot' or 'zeros', got {self.embedding_init!r}")
        if self.critic not in ("symmetric", "privileged"):
            raise AgentConfigError(f"critic must be 'symmetric' or 'privileged', got {self.critic!r}")
        if self.augment_shift_px < 0 or self.aux_weight < 0:
            raise AgentConfigError("augment_shift_px and aux_weight must be >= 0")
        if not self.critic_memory and self.critic != "privileged":
            raise AgentConfigError("critic_memory=False needs critic='privileged' (a symmetric critic reads what the "
                                   "actor reads)")
        if self.aux_weight > 0 and self.critic != "privileged":
            raise AgentConfigError("aux_weight > 0 needs critic='privileged' (its targets are simulator truth)")
        override = CameraPolicy.parse(self.camera_override, name="camera_override", allowed=CAMERA_OVERRIDES,
                                      optional=True, error=AgentConfigError)
        object.__setattr__(self, "camera_override", override)


#: AgentConfig fields that checkpoints written before they existed were trained with.
LEGACY_AGENT_CONFIG = {"image_merge": "after_first", "weight_init": "torch", "skip_idle_encoder": False}


@dataclass(frozen=True)
class DDPGConfig:
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    batch_size: int = 128
    gamma: float = 0.98
    tau: float = 0.05
    """Soft target update after every gradient step: target <- (1 - tau) target + tau online."""
    target_clip: tuple[float, float] | None = (-50.0, 0.0)
    """TD targets clipped to this range; (-1/(1-gamma), 0) for rewards -1/0 (the pipeline sets it)."""
    action_l2: float = 1.0
    """Actor loss: -Q + action_l2 * mean(pre-tanh^2)."""
    camera_action_l2: float | None = None
    """The action L2's weight on the camera head where the head moves the camera (CameraPolicy.ACTIVE; None:
    action_l2): the penalty that keeps a learned camera's steps short (ours; the L2 sums each head's pre-tanh
    squares at its weight over the same mean). An unused camera head (static or random pretraining) keeps
    action_l2, which holds it near zero for the handover."""
    random_eps: float = 0.2
    """Probability of a uniformly random action while collecting."""
    noise_std: float = 0.01
    """Gaussian exploration noise on the policy's action (original: 0.01; baselines 0.2)."""
    camera_noise_std: float | None = None
    """The Gaussian noise of the camera part of the action; None: noise_std. A small value keeps the
    camera from a random walk on every step while the hand explores with more noise."""
    norm_std_floor: float = 0.1
    norm_clip: float = 5.0
    twin_critics: bool = False
    """TD3 (Fujimoto et al. 2018): two critics, the TD target from the smaller of their targets' values;
    the actor follows the first. False: DDPG's one critic (the paper)."""
    target_noise: float = 0.0
    """TD3's target policy smoothing: N(0, target_noise) on the target actor's action, clipped to
    +-target_noise_clip, on the action parts the actor moves (0: none, the paper; TD3: 0.2)."""
    target_noise_clip: float = 0.5
    policy_delay: int = 1
    """The actor (and the targets) step once per ``policy_delay`` critic steps (1: every step, the paper; TD3: 2)."""
    n_step: int = 1
    """TD targets from n-step returns inside the episode, under the relabelled goal (1: one step, the paper)."""
    compile_updates: bool = False
    """torch.compile (inductor) the networks as the update calls them: same weights and the same
    state dicts, the first updates of a process pay the compilation (~1 min on 2 cores, less with
    inductor's cache), later ones run faster (benchmarks/rl_updates.py --compile). Acting (collection
    workers, evaluation) stays eager and never compiles. Needs a C++ compiler (g++) on the CPU."""
    precision: str = "fp32"
    """The dtype of the networks' forward and backward passes in the updates: 'fp32', 'bf16' (torch.autocast;
    the losses, targets, optimiser and weights stay fp32) or 'auto' (bf16 where the device computes it
    natively: a CPU with AVX-512 BF16 / AMX, a GPU that supports it; fp32 elsewhere). Acting stays fp32.
    config.json records the choice and the dtype it resolved to (``precision_resolved``)."""

    def __post_init__(self) -> None:
        if self.target_noise < 0 or self.target_noise_clip < 0 or self.policy_delay < 1 or self.n_step < 1:
            raise AgentConfigError("target_noise and target_noise_clip must be >= 0, policy_delay and n_step >= 1")
        if not 0 < self.gamma < 1:
            raise AgentConfigError(f"gamma must be in (0, 1), got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise AgentConfigError(f"tau must be in (0, 1], got {self.tau}")
        if self.batch_size < 1:
            raise AgentConfigError("batch_size must be >= 1")
        if not 0 <= self.random_eps <= 1 or self.noise_std < 0 or (self.camera_noise_std or 0) < 0:
            raise AgentConfigError("random_eps must be in [0, 1] and noise_std >= 0")
        if self.action_l2 < 0 or (self.camera_action_l2 or 0) < 0:
            raise AgentConfigError("action_l2 and camera_action_l2 must be >= 0 (0: no penalty on those actions)")
        if self.precision not in ("auto", "fp32", "bf16"):  # perception.devices.PRECISION_CHOICES (no torch here)
            raise AgentConfigError(f"ddpg.precision must be 'auto', 'fp32' or 'bf16', got {self.precision!r}")


@dataclass(frozen=True)
class HERConfig:
    strategy: str = "future"
    """'future' (relabel with an achieved goal later in the episode), 'final' (the episode's last),
    or 'none'."""
    k: int = 4
    """Relabelled goals per real one: a fraction k / (k + 1) of sampled transitions is relabelled."""
    capacity_transitions: int = 100_000
    info_keys: tuple[str, ...] = ()
    """Info fields stored per step that compute_reward needs (e.g. 'detected' for the visibility reward)."""

    def __post_init__(self) -> None:
        if self.strategy not in ("future", "final", "none"):
            raise AgentConfigError(f"HER strategy must be 'future', 'final' or 'none', got {self.strategy!r}")
        if self.k < 0:
            raise AgentConfigError("HER k must be >= 0")
        if self.capacity_transitions < 1:
            raise AgentConfigError("capacity_transitions must be >= 1")

    @property
    def relabel_fraction(self) -> float:
        return 0.0 if self.strategy == "none" else self.k / (self.k + 1)


def to_dict(cfg) -> dict:
    """A config as plain data (a CameraPolicy as its string): for JSON and for checkpoints, which torch
    loads weights-only."""
    return to_plain(asdict(cfg))
