"""DDPG (Lillicrap et al.) with the original's choices: target networks updated softly after
every gradient step, TD targets clipped, an L2 penalty on the actor's pre-tanh outputs,
epsilon-random + Gaussian exploration, running normalisation of the vector features."""

from __future__ import annotations

import copy
import functools
import shutil

import numpy as np
import torch

from control.agents.architectures import ARCHITECTURES
from control.agents.config import (
    AgentConfig, AgentConfigError, DDPGConfig, ObservationLayout, PrivilegedLayout, to_dict,
)
from control.agents.networks import (
    Actor, Critic, feature_dim, privileged_features, random_shift, vector_features,
)
from control.agents.replay import Batch, Normalizer
from control.camera import CameraPolicy
from perception.devices import autocast, resolve_device, resolve_precision


#: What a checkpoint written before these identity fields (34ae1dd, 2026-12-14; twin_critics and aux_head 91c7d03)
#: was, e.g. the cpu-preset learner of ecde715, whose policies are results/cpu/rl/ (docs/changelog.md).
LEGACY_IDENTITY = {"critic": "symmetric", "image_merge": "after_first", "camera_in_features": True,
                   "twin_critics": False, "aux_head": False}


#: The keys of `DDPGAgent.state_dict` that acting reads: what an actor-only policy keeps (the compact export of a
#: final policy, control.experiments.export.export_policy), loaded with ``load_state_dict(s, need_critic=False)``.
ACTING_KEYS = ("identity", "agent_config", "ddpg_config", "actor", "normalizer", "updates")

ACTOR_ONLY_MESSAGE = ("holds the actor only (the compact export of a final policy, for evaluation): nothing trains "
                      "from it; start from the stage's checkpoint.pt, or a full export (a stage another stage or "
                      "variant starts from)")


def _as_float(out):
    """A network's outputs (a tensor, a tuple of them, None) as fp32 tensors."""
    if isinstance(out, torch.Tensor):
        return out.float()
    if isinstance(out, tuple):
        return tuple(_as_float(o) for o in out)
    return out


class NonFiniteLossError(RuntimeError):
    """An update produced NaN/inf: training stops with the values."""


class DDPGAgent:
    def __init__(self, agent_cfg: AgentConfig, ddpg_cfg: DDPGConfig, obs_dim: int, goal_dim: int, action_dim: int,
                 layout: ObservationLayout | None, image_shape: tuple[int, ...] | None, seed: int = 0,
                 privileged_layout: PrivilegedLayout | None = None, privileged_dim: int = 0,
                 device: str | torch.device = "cpu"):
        """``privileged_layout`` / ``privileged_dim``: the env's simulator-truth vector, needed by
        ``AgentConfig.critic='privileged'`` (the critic reads it instead of the actor's inputs).
        ``device``: where the networks live and compute ('auto', 'cpu', 'cuda'); inputs are numpy arrays
        and actions come back as numpy arrays whatever the device."""
        self.init_args = {"agent_cfg": agent_cfg, "ddpg_cfg": ddpg_cfg, "obs_dim": obs_dim, "goal_dim": goal_dim,
                          "action_dim": action_dim, "layout": layout, "image_shape": image_shape, "seed": seed,
                          "privileged_layout": privileged_layout, "privileged_dim": privileged_dim}
        """What builds a copy of this agent (`acting_copy`; collection workers)."""
        self.device = resolve_device(device)
        if ddpg_cfg.compile_updates and self.device.type == "cpu" and not any(map(shutil.which, ("g++", "c++"))):
            raise AgentConfigError("ddpg.compile_updates=true needs a C++ compiler for torch.compile on the CPU, "
                                   "and none is on PATH: install one (Debian: apt-get install g++) or pass "
                                   "--set ddpg.compile_updates=false (the same learning, ~1.3x slower updates)")
        self.cfg, self.ddpg, self.layout = agent_cfg, ddpg_cfg, layout
        self.privileged_layout = privileged_layout if agent_cfg.critic == "privileged" else None
        self.spec = ARCHITECTURES[agent_cfg.architecture]
        if self.spec.image and image_shape is None:
            raise AgentConfigError(f"architecture {agent_cfg.architecture} needs images; the env gives none "
                                   f"(use 'state' on a state-only env)")
        if self.spec.features != "plain" and layout is None:
            raise AgentConfigError(f"architecture {agent_cfg.architecture} needs an ObservationLayout")
        if agent_cfg.critic == "privileged" and (privileged_layout is None or privileged_dim < 1):
            raise AgentConfigError("critic='privileged' needs the env's privileged state (privileged_state=True) "
                                   "and its PrivilegedLayout")
        self.dims = {"obs": obs_dim, "goal": goal_dim, "action": action_dim, "image": list(image_shape or [])}
        if self.privileged_layout is not None:
            self.dims["privileged"] = privileged_dim
        torch.manual_seed(seed)
        in_dim = feature_dim(self.spec.features, obs_dim, goal_dim, layout, agent_cfg.camera_in_features)
        self.actor = Actor(self.spec, agent_cfg, in_dim, action_dim, layout)
        if self.privileged_layout is None:
            critic_args = (self.spec, agent_cfg, in_dim, action_dim)
            self.critic_normalizer = None
        else:
            critic_dim = int(privileged_features(torch.zeros(1, privileged_dim), torch.zeros(1, goal_dim),
                                                 self.privileged_layout, agent_cfg.critic_memory).shape[-1])
            critic_args = (self.spec, agent_cfg, critic_dim, action_dim, False)
            self.critic_normalizer = Normalizer(critic_dim, ddpg_cfg.norm_std_floor, ddpg_cfg.norm_clip)
        self.critic = Critic(*critic_args)
        # TD3's second critic: the same network with its own initial weights (drawn after the first's)
        self.critic2 = Critic(*critic_args) if ddpg_cfg.twin_critics else None
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.actor_target, self.critic_target = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        self.critic2_target = None
        if self.critic2 is not None:
            self.critic2.to(self.device)
            self.critic2_target = copy.deepcopy(self.critic2)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters(),
                  *(self.critic2_target.parameters() if self.critic2_target is not None else ())):
            p.requires_grad_(False)
        # the auxiliary head on the actor's image embedding: cube xy relative to the camera, visible fraction
        self.aux_head = None
        if agent_cfg.aux_weight > 0 and self.spec.image:
            self.aux_head = torch.nn.Linear(agent_cfg.hidden, 3).to(self.device)
        self.actor_opt = torch.optim.Adam(list(self.actor.parameters())
                                          + (list(self.aux_head.parameters()) if self.aux_head is not None else []),
                                          lr=ddpg_cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self._critic_parameters(), lr=ddpg_cfg.critic_lr)
        self.normalizer = Normalizer(in_dim, ddpg_cfg.norm_std_floor, ddpg_cfg.norm_clip)
        self.rng = np.random.default_rng(seed)
        self.updates = 0
        self.actor_only = False
        """Loaded from an actor-only policy (`load_state_dict`, need_critic=False): acts, never updates or saves."""
        self._compiled: dict[str, torch.nn.Module] = {}
        self.precision = resolve_precision(ddpg_cfg.precision, self.device)
        """'fp32' or 'bf16': what the update's network passes compute in (DDPGConfig.precision resolved here)."""

    def _in_update(self, name: str) -> torch.nn.Module:
        """The network ``name`` ('actor', 'critic_target', ...) as the update calls it: compiled
        (DDPGConfig.compile_updates; the wrapper shares the module's parameters and buffers, so state
        dicts, soft updates and train/eval switches are the module's own) or the module itself."""
        net = getattr(self, name)
        if self.ddpg.compile_updates:
            if name not in self._compiled:
                self._compiled[name] = torch.compile(net)
            net = self._compiled[name]
        return self._in_precision(net)

    def _in_precision(self, fn):
        """``fn`` run in the update's precision, its tensor outputs handed back as fp32 (so targets, losses
        and the gradients' accumulation stay fp32); ``fn`` itself at fp32."""
        if self.precision == "fp32":
            return fn

        def run(*args, **kwargs):
            with autocast(self.device, self.precision):
                out = fn(*args, **kwargs)
            return _as_float(out)

        return run

    def _critic_parameters(self) -> list:
        return list(self.critic.parameters()) + (list(self.critic2.parameters()) if self.critic2 is not None else [])

    # ------------------------------------------------------------------ features and actions
    def _tensor(self, x) -> torch.Tensor:
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def _features(self, obs, goal) -> torch.Tensor:
        return vector_features(self.spec.features, self._tensor(obs), self._tensor(goal), self.layout,
                               self.cfg.camera_in_features)

    def _critic_features(self, privileged, goal) -> torch.Tensor:
        return privileged_features(self._tensor(privileged), self._tensor(goal), self.privileged_layout,
                                   self.cfg.critic_memory)

    def update_normalizers(self, obs: np.ndarray, goal: np.ndarray, privileged: np.ndarray | None) -> None:
        """Feed the running statistics with one episode's (relabelled) inputs."""
        with torch.no_grad():
            self.normalizer.update(self._features(obs, goal).cpu().numpy())
            if self.critic_normalizer is not None:
                self.critic_normalizer.update(self._critic_features(privileged, goal).cpu().numpy())

    def _normalise(self, x: torch.Tensor, normalizer: Normalizer) -> torch.Tensor:
        mean, std = self._tensor(normalizer.mean), self._tensor(normalizer.std)
        c = self.ddpg.norm_clip
        return ((x - mean) / std).clamp(-c, c)

    def _vec(self, obs, goal) -> torch.Tensor:
        return self._normalise(self._features(obs, goal), self.normalizer)

    def _critic_vec(self, privileged, goal) -> torch.Tensor:
        return self._normalise(self._critic_features(privileged, goal), self.critic_normalizer)

    def _image(self, image) -> torch.Tensor | None:
        if not self.spec.image or image is None:
            return None
        return torch.as_tensor(image, device=self.device)

    @property
    def encoder_idle(self) -> bool:
        """The actor runs without its image now (AgentConfig.skip_idle_encoder): an 'abstr' actor whose camera
        head this stage does not execute (static or random camera) and no auxiliary loss on the encoder."""
        return (self.cfg.skip_idle_encoder and self.spec.actor == "abstr" and self.aux_head is None
                and self.camera_policy is not CameraPolicy.ACTIVE)

    def _actor_image(self, image: torch.Tensor | None) -> torch.Tensor | None:
        return None if self.encoder_idle else image

    @property
    def camera_policy(self) -> CameraPolicy:
        """Who moves the camera: the config's override, else the architecture's."""
        return self.spec.camera if self.cfg.camera_override is None else self.cfg.camera_override

    def _assemble(self, grip_pre: torch.Tensor, cam_pre: torch.Tensor | None, camera_fill: torch.Tensor | None) -> torch.Tensor:
        """The env's action from the heads' pre-tanh outputs and the camera policy."""
        if self.spec.actor == "plain":
            return torch.tanh(grip_pre)
        B, A = grip_pre.shape[0], self.dims["action"]
        g0, g1 = self.layout.gripper_action
        c0, c1 = self.layout.camera_action
        parts = torch.zeros(B, A, device=grip_pre.device)
        parts = parts.index_copy(1, torch.arange(g0, g1, device=grip_pre.device), torch.tanh(grip_pre))
        if self.camera_policy is CameraPolicy.ACTIVE and cam_pre is not None:
            cam = torch.tanh(cam_pre)
        elif self.camera_policy is CameraPolicy.RANDOM and camera_fill is not None:
            cam = camera_fill
        else:
            cam = torch.zeros(B, c1 - c0, device=grip_pre.device)
        return parts.index_copy(1, torch.arange(c0, c1, device=grip_pre.device), cam)

    def _pretanh_l2(self, grip_pre, cam_pre) -> torch.Tensor:
        """The action L2 of the actor loss, on every head the actor has, mean(pre-tanh^2) at action_l2: an
        unused camera head (static or random pretraining) is held near zero, so that it keeps the camera still
        when the curriculum hands the camera over; a camera head that moves the camera (ACTIVE) at
        DDPGConfig.camera_action_l2 where set."""
        d = self.ddpg
        cam_w = d.action_l2 if d.camera_action_l2 is None or self.camera_policy is not CameraPolicy.ACTIVE \
            else d.camera_action_l2
        if cam_pre is None or cam_w == d.action_l2:  # one weight: the original's expression, bit for bit
            sq = [grip_pre.pow(2)] + ([cam_pre.pow(2)] if cam_pre is not None else [])
            return d.action_l2 * torch.cat(sq, dim=-1).mean()
        n = grip_pre.shape[-1] + cam_pre.shape[-1]
        return (d.action_l2 * grip_pre.pow(2).sum(-1) + cam_w * cam_pre.pow(2).sum(-1)).mean() / n

    def _random_camera(self, n: int, rng: np.random.Generator | None = None) -> torch.Tensor | None:
        if self.camera_policy is not CameraPolicy.RANDOM:
            return None
        c0, c1 = self.layout.camera_action
        return self._tensor((self.rng if rng is None else rng).uniform(-1, 1, (n, c1 - c0)))

    def _noise_scale(self, action_dim: int) -> np.ndarray:
        scale = np.full(action_dim, self.ddpg.noise_std)
        if self.ddpg.camera_noise_std is not None and self.layout is not None and self.spec.actor != "plain":
            scale[self.layout.camera_action[0] : self.layout.camera_action[1]] = self.ddpg.camera_noise_std
        return scale

    @torch.no_grad()
    def act(self, obs: np.ndarray, goal: np.ndarray, image: np.ndarray | None, explore: bool,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """Actions for a batch of observations (deterministic when explore is False). ``rng``: where the
        exploration and a random camera draw from (default: the agent's own generator); the collection
        workers give each episode its own, so an episode does not depend on which worker ran it."""
        rng = self.rng if rng is None else rng
        acting_mode = self.cfg.batch_norm == "always_batch"
        if self.actor.training != acting_mode:  # Module.train walks every submodule: only when it changes
            self.actor.train(acting_mode)
        grip, cam = self.actor(self._vec(obs, goal), self._actor_image(self._image(image)))
        a = self._assemble(grip, cam, self._random_camera(len(obs), rng)).cpu().numpy().astype(np.float64)
        if explore:
            a = np.clip(a + self._noise_scale(a.shape[1]) * rng.normal(size=a.shape), -1, 1)
            rand = rng.uniform(size=len(a)) < self.ddpg.random_eps
            a[rand] = rng.uniform(-1, 1, size=(int(rand.sum()), a.shape[1]))
            # A static-camera architecture never moves its camera. Static-camera pretraining of an active
            # agent (camera_override=STATIC) zeroes the camera inside the actor and explores after
            # that, as the original did: exploration moves the camera and the critic learns camera actions.
            if self.spec.camera is CameraPolicy.STATIC and self.layout is not None:
                a[:, self.layout.camera_action[0] : self.layout.camera_action[1]] = 0.0
        return a

    # ------------------------------------------------------------------ learning
    def _inputs(self, batch: Batch):
        """The actor's and the critic's (normalised) inputs at t and t + 1."""
        vec, next_vec = self._vec(batch.obs, batch.goal), self._vec(batch.next_obs, batch.goal)
        img, next_img = self._image(batch.image), self._image(batch.next_image)
        if self.critic_normalizer is None:  # a symmetric critic sees the images whatever the actor does
            return (vec, next_vec, self._actor_image(img), self._actor_image(next_img),
                    vec, next_vec, img, next_img)
        img, next_img = self._actor_image(img), self._actor_image(next_img)
        if batch.privileged is None:
            raise AgentConfigError("the privileged critic needs the replay's privileged states "
                                   "(EpisodeReplay(..., privileged_dim=...))")
        c_vec, c_next_vec = self._critic_vec(batch.privileged, batch.goal), self._critic_vec(batch.next_privileged, batch.goal)
        return vec, next_vec, img, next_img, c_vec, c_next_vec, None, None

    @torch.no_grad()
    def _td_target(self, next_vec, next_img, c_next_vec, c_next_img, reward, terminal, discount=None) -> torch.Tensor:
        """r + gamma (1 - terminal) Q'(s', pi'(s')) (TD3: the smaller of the two target critics, the target
        action smoothed), clipped to target_clip; n-step batches: R + discount Q'(s_{t+m}, ...)."""
        d = self.ddpg
        targets_train = self.cfg.batch_norm == "always_batch"
        self.actor_target.train(targets_train)
        self.critic_target.train(targets_train)
        g, c = self._in_update("actor_target")(next_vec, next_img)
        next_action = self._smooth(self._assemble(g, c, self._random_camera(len(reward))))
        next_q = self._in_update("critic_target")(c_next_vec, c_next_img, next_action)
        if self.critic2_target is not None:
            self.critic2_target.train(targets_train)
            next_q = torch.minimum(next_q, self._in_update("critic2_target")(c_next_vec, c_next_img, next_action))
        y = reward + (d.gamma * (1.0 - terminal) if discount is None else discount) * next_q
        return y.clamp(*d.target_clip) if d.target_clip is not None else y

    def td_targets(self, batch: Batch) -> torch.Tensor:
        """The TD targets that `update` regresses the critic(s) on for ``batch``."""
        _, next_vec, _, next_img, _, c_next_vec, _, c_next_img = self._inputs(batch)
        return self._td_target(next_vec, next_img, c_next_vec, c_next_img, self._tensor(batch.reward),
                               self._tensor(batch.terminal), self._discount(batch))

    def _discount(self, batch: Batch) -> torch.Tensor | None:
        return None if batch.discount is None else self._tensor(batch.discount)

    def update(self, batch: Batch) -> dict[str, float]:
        if self.actor_only:
            raise AgentConfigError(f"this agent was loaded from a policy that {ACTOR_ONLY_MESSAGE}")
        d = self.ddpg
        vec, next_vec, img, next_img, c_vec, c_next_vec, c_img, c_next_img = self._inputs(batch)
        if self.cfg.augment_shift_px and (img is not None or c_img is not None):
            pad = self.cfg.augment_shift_px
            if c_img is not None:  # a symmetric critic sees the actor's shifted images (when the actor reads them)
                c_img, c_next_img = random_shift(c_img, pad), random_shift(c_next_img, pad)
                if img is not None:
                    img, next_img = c_img, c_next_img
            else:
                img, next_img = random_shift(img, pad), random_shift(next_img, pad)
        action = self._tensor(batch.action)
        y = self._td_target(next_vec, next_img, c_next_vec, c_next_img, self._tensor(batch.reward),
                            self._tensor(batch.terminal), self._discount(batch))
        self.critic.train()
        embedding = self._in_precision(self.critic.embed)(c_img)
        q = self._in_update("critic")(c_vec, c_img, action, embedding=embedding)
        critic_loss = (q - y).pow(2).mean()
        if self.critic2 is not None:
            self.critic2.train()
            critic_loss = critic_loss + (self._in_update("critic2")(c_vec, c_img, action) - y).pow(2).mean()
        step_actor = (self.updates + 1) % d.policy_delay == 0
        logged = [critic_loss, q.mean()]
        if step_actor:  # TD3's delayed steps run no actor pass at all (the actor's CNN is most of an update)
            actor_loss = self._actor_loss(vec, img, c_vec, c_img, action, embedding, batch.privileged)
            logged.append(actor_loss)
        values = dict(zip(("critic_loss", "q_mean", "actor_loss"),  # one device-to-host copy
                          torch.stack([x.detach() for x in logged]).tolist()))
        if not all(np.isfinite(v) for v in values.values()):
            raise NonFiniteLossError(f"non-finite DDPG losses after {self.updates} updates: {values}; "
                                     f"lower the learning rates or check rewards/observations")
        # both gradients from the same critic (before either step), each into its own network only
        self.critic_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        critic_loss.backward(inputs=self._critic_parameters())
        if step_actor:
            actor_loss.backward(inputs=list(self.actor.parameters()))
        self.critic_opt.step()
        if step_actor:
            self.actor_opt.step()
            self._soft_update()
        self.updates += 1
        return values

    def _actor_loss(self, vec, img, c_vec, c_img, action, critic_embedding, privileged) -> torch.Tensor:
        """-Q(s, pi(s)) + action L2 on the pre-tanh outputs (+ the auxiliary loss on the actor's encoder)."""
        self.actor.train()
        actor_emb = self._in_precision(self.actor.encoder)(img) if (self.aux_head is not None and img is not None) else None
        g, c = self._in_update("actor")(vec, img, embedding=actor_emb)
        camera_fill = None
        if self.camera_policy is CameraPolicy.RANDOM and self.layout is not None:
            camera_fill = action[:, self.layout.camera_action[0] : self.layout.camera_action[1]]  # what was executed
        pi = self._assemble(g, c, camera_fill)
        loss = -self._in_update("critic")(c_vec, c_img, pi, embedding=self._actor_loss_embedding(critic_embedding)).mean() \
            + self._pretanh_l2(g, c)
        if actor_emb is not None:
            loss = loss + self.cfg.aux_weight * self._aux_loss(actor_emb, privileged)
        return loss

    def _aux_loss(self, embedding: torch.Tensor, privileged) -> torch.Tensor:
        """MSE of the auxiliary head against (cube xy - camera xy, visible fraction) from simulator truth."""
        lay, p = self.privileged_layout, self._tensor(privileged)
        target = torch.cat([p[:, lay.cube[0]:lay.cube[1]] - p[:, lay.camera[0]:lay.camera[1]],
                            p[:, lay.rest[0]:lay.rest[0] + 1]], dim=-1)
        return (self.aux_head(embedding) - target).pow(2).mean()

    def _smooth(self, action: torch.Tensor) -> torch.Tensor:
        """TD3's target policy smoothing on the action parts the actor moves (DDPGConfig.target_noise)."""
        d = self.ddpg
        if d.target_noise <= 0:
            return action
        noise = (torch.randn_like(action) * d.target_noise).clamp(-d.target_noise_clip, d.target_noise_clip)
        return (action + noise * self._moved_parts).clamp(-1.0, 1.0)

    @functools.cached_property
    def _moved_parts(self) -> torch.Tensor:
        """1 on the action parts the actor moves (the gripper; the camera when ACTIVE), else 0."""
        moved = torch.zeros(self.dims["action"], device=self.device)
        if self.spec.actor == "plain" or self.layout is None:
            moved[:] = 1.0
        else:
            moved[self.layout.gripper_action[0]:self.layout.gripper_action[1]] = 1.0
            if self.camera_policy is CameraPolicy.ACTIVE:
                moved[self.layout.camera_action[0]:self.layout.camera_action[1]] = 1.0
        return moved

    @staticmethod
    def _actor_loss_embedding(critic_embedding: torch.Tensor | None) -> torch.Tensor | None:
        """The critic's image embedding, reused (detached) by the actor loss: one CNN pass per update for
        both losses, and the same gradients as a second pass, since the actor loss only steps the actor
        (a second pass would also move batch-norm running statistics twice; benchmarks/rl_updates.py
        times both)."""
        return None if critic_embedding is None else critic_embedding.detach()

    @torch.no_grad()
    def _soft_update(self) -> None:
        tau = self.ddpg.tau
        pairs = [(self.actor, self.actor_target), (self.critic, self.critic_target)]
        if self.critic2 is not None:
            pairs.append((self.critic2, self.critic2_target))
        for net, target in pairs:
            for p, tp in zip(net.parameters(), target.parameters()):
                tp.mul_(1 - tau).add_(p, alpha=tau)
            for b, tb in zip(net.buffers(), target.buffers()):
                tb.copy_(b)  # batch-norm running statistics follow the online network

    # ------------------------------------------------------------------ acting copies
    def acting_state(self) -> dict:
        """What acting reads: the actor's weights and buffers and the observation normaliser, on the CPU."""
        return {"actor": {k: v.detach().cpu() for k, v in self.actor.state_dict().items()},
                "normalizer": self.normalizer.state()}

    def load_acting_state(self, s: dict) -> None:
        self.actor.load_state_dict(s["actor"])
        self.normalizer.load_state(s["normalizer"])

    def acting_copy(self, device: str = "cpu") -> "DDPGAgent":
        """A new agent of the same shape on ``device`` that acts exactly as this one does now."""
        with torch.random.fork_rng(devices=[]):  # building an agent seeds torch: leave this process's RNG as it was
            copy_ = DDPGAgent(**self.init_args, device=device)
        copy_.load_acting_state(self.acting_state())
        return copy_

    # ------------------------------------------------------------------ checkpoints
    def identity(self) -> dict:
        """What a checkpoint must match to load into this agent."""
        return {"architecture": self.cfg.architecture, "dims": self.dims, "hidden": self.cfg.hidden,
                "n_layers": self.cfg.n_layers, "features": self.spec.features, "critic": self.cfg.critic,
                "image_merge": self.cfg.image_merge, "camera_in_features": self.cfg.camera_in_features,
                "twin_critics": self.ddpg.twin_critics, "aux_head": self.aux_head is not None}

    def state_dict(self, optimizers: bool = True) -> dict:
        if self.actor_only:  # its critic is the untrained one it was built with
            raise AgentConfigError(f"this agent was loaded from a policy that {ACTOR_ONLY_MESSAGE}")
        s = {"identity": self.identity(), "agent_config": to_dict(self.cfg), "ddpg_config": to_dict(self.ddpg),
             "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
             "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
             "normalizer": self.normalizer.state(), "updates": self.updates}
        if self.critic_normalizer is not None:
            s["critic_normalizer"] = self.critic_normalizer.state()
        if self.critic2 is not None:
            s["critic2"], s["critic2_target"] = self.critic2.state_dict(), self.critic2_target.state_dict()
        if self.aux_head is not None:
            s["aux_head"] = self.aux_head.state_dict()
        if optimizers:
            s["actor_opt"], s["critic_opt"] = self.actor_opt.state_dict(), self.critic_opt.state_dict()
        return s

    def load_state_dict(self, s: dict, optimizers: bool = True, need_critic: bool = True) -> None:
        """The weights and normalisers of ``s`` (`state_dict`). ``need_critic=False``: for acting, where ``s`` may
        hold only ACTING_KEYS (an actor-only policy); the agent then refuses to update or be saved. A state without
        a critic where ``need_critic`` is refused (AgentConfigError)."""
        mine, theirs = self.identity(), {**LEGACY_IDENTITY, **s.get("identity", {})}
        # the camera policy may change along the curriculum (static-camera pretraining of an active
        # agent): architecture and shapes must match
        if mine != theirs:
            diff = {k: (theirs.get(k), mine[k]) for k in mine if theirs.get(k) != mine[k]}
            raise AgentConfigError(
                f"checkpoint is of another agent: {diff} (checkpoint, this run). Use a checkpoint of the same "
                f"architecture and observation size, or start without one"
            )
        if "critic" not in s:
            if need_critic:
                raise AgentConfigError(f"the policy {ACTOR_ONLY_MESSAGE}")
            self.load_acting_state(s)
            self.actor_only = True
            return
        self.actor_only = False
        self.actor.load_state_dict(s["actor"])
        self.critic.load_state_dict(s["critic"])
        self.actor_target.load_state_dict(s["actor_target"])
        self.critic_target.load_state_dict(s["critic_target"])
        self.normalizer.load_state(s["normalizer"])
        if self.critic_normalizer is not None:
            self.critic_normalizer.load_state(s["critic_normalizer"])
        if self.critic2 is not None:
            self.critic2.load_state_dict(s["critic2"])
            self.critic2_target.load_state_dict(s["critic2_target"])
        if self.aux_head is not None:
            self.aux_head.load_state_dict(s["aux_head"])
        if optimizers and "actor_opt" in s:
            self.actor_opt.load_state_dict(s["actor_opt"])
            self.critic_opt.load_state_dict(s["critic_opt"])
            self.updates = int(s.get("updates", 0))

