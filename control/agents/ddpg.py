"""DDPG (Lillicrap et al.) with the original's choices: target networks updated softly after
every gradient step, TD targets clipped, an L2 penalty on the actor's pre-tanh outputs,
epsilon-random + Gaussian exploration, running normalisation of the vector features."""

from __future__ import annotations

import copy

import numpy as np
import torch

from control.agents.architectures import ARCHITECTURES
from control.agents.config import (
    AgentConfig, AgentConfigError, DDPGConfig, ObservationLayout, PrivilegedLayout, to_dict,
)
from control.agents.networks import Actor, Critic, feature_dim, privileged_features, vector_features
from control.agents.replay import Batch, Normalizer
from control.camera import CameraPolicy


#: What a checkpoint written before these identity fields existed was (this project's first wave).
LEGACY_IDENTITY = {"critic": "symmetric", "image_merge": "after_first", "camera_in_features": True}


class NonFiniteLossError(RuntimeError):
    """An update produced NaN/inf: training stops with the values."""


class DDPGAgent:
    def __init__(self, agent_cfg: AgentConfig, ddpg_cfg: DDPGConfig, obs_dim: int, goal_dim: int, action_dim: int,
                 layout: ObservationLayout | None, image_shape: tuple[int, ...] | None, seed: int = 0,
                 privileged_layout: PrivilegedLayout | None = None, privileged_dim: int = 0):
        """``privileged_layout`` / ``privileged_dim``: the env's simulator-truth vector, needed by
        ``AgentConfig.critic='privileged'`` (the critic reads it instead of the actor's inputs)."""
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
            self.critic = Critic(self.spec, agent_cfg, in_dim, action_dim)
            self.critic_normalizer = None
        else:
            critic_dim = int(privileged_features(torch.zeros(1, privileged_dim), torch.zeros(1, goal_dim),
                                                 self.privileged_layout).shape[-1])
            self.critic = Critic(self.spec, agent_cfg, critic_dim, action_dim, image=False)
            self.critic_normalizer = Normalizer(critic_dim, ddpg_cfg.norm_std_floor, ddpg_cfg.norm_clip)
        self.actor_target, self.critic_target = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=ddpg_cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=ddpg_cfg.critic_lr)
        self.normalizer = Normalizer(in_dim, ddpg_cfg.norm_std_floor, ddpg_cfg.norm_clip)
        self.rng = np.random.default_rng(seed)
        self.updates = 0

    # ------------------------------------------------------------------ features and actions
    def _features(self, obs, goal) -> torch.Tensor:
        return vector_features(self.spec.features, torch.as_tensor(obs, dtype=torch.float32),
                               torch.as_tensor(goal, dtype=torch.float32), self.layout, self.cfg.camera_in_features)

    def _critic_features(self, privileged, goal) -> torch.Tensor:
        return privileged_features(torch.as_tensor(privileged, dtype=torch.float32),
                                   torch.as_tensor(goal, dtype=torch.float32), self.privileged_layout)

    def update_normalizers(self, obs: np.ndarray, goal: np.ndarray, privileged: np.ndarray | None) -> None:
        """Feed the running statistics with one episode's (relabelled) inputs."""
        with torch.no_grad():
            self.normalizer.update(self._features(obs, goal).numpy())
            if self.critic_normalizer is not None:
                self.critic_normalizer.update(self._critic_features(privileged, goal).numpy())

    def _normalise(self, x: torch.Tensor, normalizer: Normalizer) -> torch.Tensor:
        mean = torch.as_tensor(normalizer.mean, dtype=torch.float32)
        std = torch.as_tensor(normalizer.std, dtype=torch.float32)
        c = self.ddpg.norm_clip
        return ((x - mean) / std).clamp(-c, c)

    def _vec(self, obs, goal) -> torch.Tensor:
        return self._normalise(self._features(obs, goal), self.normalizer)

    def _critic_vec(self, privileged, goal) -> torch.Tensor:
        return self._normalise(self._critic_features(privileged, goal), self.critic_normalizer)

    def _image(self, image) -> torch.Tensor | None:
        if not self.spec.image or image is None:
            return None
        return torch.as_tensor(image)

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
        parts = torch.zeros(B, A)
        parts = parts.index_copy(1, torch.arange(g0, g1), torch.tanh(grip_pre))
        if self.camera_policy is CameraPolicy.ACTIVE and cam_pre is not None:
            cam = torch.tanh(cam_pre)
        elif self.camera_policy is CameraPolicy.RANDOM and camera_fill is not None:
            cam = camera_fill
        else:
            cam = torch.zeros(B, c1 - c0)
        return parts.index_copy(1, torch.arange(c0, c1), cam)

    def _pretanh_l2(self, grip_pre, cam_pre) -> torch.Tensor:
        """On every head the actor has: an unused camera head (static or random pretraining) is held
        near zero, so that it keeps the camera still when the curriculum hands the camera over."""
        sq = [grip_pre.pow(2)] + ([cam_pre.pow(2)] if cam_pre is not None else [])
        return torch.cat(sq, dim=-1).mean()

    def _random_camera(self, n: int) -> torch.Tensor | None:
        if self.camera_policy is not CameraPolicy.RANDOM:
            return None
        c0, c1 = self.layout.camera_action
        return torch.as_tensor(self.rng.uniform(-1, 1, (n, c1 - c0)), dtype=torch.float32)

    def _noise_scale(self, action_dim: int) -> np.ndarray:
        scale = np.full(action_dim, self.ddpg.noise_std)
        if self.ddpg.camera_noise_std is not None and self.layout is not None and self.spec.actor != "plain":
            scale[self.layout.camera_action[0] : self.layout.camera_action[1]] = self.ddpg.camera_noise_std
        return scale

    @torch.no_grad()
    def act(self, obs: np.ndarray, goal: np.ndarray, image: np.ndarray | None, explore: bool) -> np.ndarray:
        """Actions for a batch of observations (deterministic when explore is False)."""
        self.actor.train(self.cfg.batch_norm == "always_batch")
        grip, cam = self.actor(self._vec(obs, goal), self._image(image))
        a = self._assemble(grip, cam, self._random_camera(len(obs))).numpy().astype(np.float64)
        if explore:
            a = np.clip(a + self._noise_scale(a.shape[1]) * self.rng.normal(size=a.shape), -1, 1)
            rand = self.rng.uniform(size=len(a)) < self.ddpg.random_eps
            a[rand] = self.rng.uniform(-1, 1, size=(int(rand.sum()), a.shape[1]))
            # A static-camera architecture never moves its camera. Static-camera pretraining of an active
            # agent (camera_override=STATIC) zeroes the camera inside the actor and explores after
            # that, as the original did: exploration moves the camera and the critic learns camera actions.
            if self.spec.camera is CameraPolicy.STATIC and self.layout is not None:
                a[:, self.layout.camera_action[0] : self.layout.camera_action[1]] = 0.0
        return a

    # ------------------------------------------------------------------ learning
    def update(self, batch: Batch) -> dict[str, float]:
        d = self.ddpg
        vec, next_vec = self._vec(batch.obs, batch.goal), self._vec(batch.next_obs, batch.goal)
        img, next_img = self._image(batch.image), self._image(batch.next_image)
        action = torch.as_tensor(batch.action, dtype=torch.float32)
        reward = torch.as_tensor(batch.reward, dtype=torch.float32)
        terminal = torch.as_tensor(batch.terminal, dtype=torch.float32)
        if self.critic_normalizer is None:
            c_vec, c_next_vec, c_img, c_next_img = vec, next_vec, img, next_img
        else:
            if batch.privileged is None:
                raise AgentConfigError("the privileged critic needs the replay's privileged states "
                                       "(EpisodeReplay(..., privileged_dim=...))")
            c_vec, c_next_vec = self._critic_vec(batch.privileged, batch.goal), self._critic_vec(batch.next_privileged, batch.goal)
            c_img = c_next_img = None
        targets_train = self.cfg.batch_norm == "always_batch"
        with torch.no_grad():
            self.actor_target.train(targets_train)
            self.critic_target.train(targets_train)
            g, c = self.actor_target(next_vec, next_img)
            next_action = self._assemble(g, c, self._random_camera(len(reward)))
            y = reward + d.gamma * (1.0 - terminal) * self.critic_target(c_next_vec, c_next_img, next_action)
            if d.target_clip is not None:
                y = y.clamp(*d.target_clip)
        self.critic.train()
        embedding = self.critic.embed(c_img)
        q = self.critic(c_vec, c_img, action, embedding=embedding)
        critic_loss = (q - y).pow(2).mean()

        self.actor.train()
        g, c = self.actor(vec, img)
        camera_fill = None
        if self.camera_policy is CameraPolicy.RANDOM and self.layout is not None:
            camera_fill = action[:, self.layout.camera_action[0] : self.layout.camera_action[1]]  # what was executed
        pi = self._assemble(g, c, camera_fill)
        actor_loss = -self.critic(c_vec, c_img, pi, embedding=self._actor_loss_embedding(embedding)).mean() \
            + d.action_l2 * self._pretanh_l2(g, c)
        values = {"critic_loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach()),
                  "q_mean": float(q.detach().mean())}
        if not all(np.isfinite(v) for v in values.values()):
            raise NonFiniteLossError(f"non-finite DDPG losses after {self.updates} updates: {values}; "
                                     f"lower the learning rates or check rewards/observations")
        # both gradients from the same critic (before either step), each into its own network only
        self.critic_opt.zero_grad(set_to_none=True)
        self.actor_opt.zero_grad(set_to_none=True)
        critic_loss.backward(inputs=list(self.critic.parameters()))
        actor_loss.backward(inputs=list(self.actor.parameters()))
        self.critic_opt.step()
        self.actor_opt.step()
        self._soft_update()
        self.updates += 1
        return values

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
        for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            for p, tp in zip(net.parameters(), target.parameters()):
                tp.mul_(1 - tau).add_(p, alpha=tau)
            for b, tb in zip(net.buffers(), target.buffers()):
                tb.copy_(b)  # batch-norm running statistics follow the online network

    # ------------------------------------------------------------------ checkpoints
    def identity(self) -> dict:
        """What a checkpoint must match to load into this agent."""
        return {"architecture": self.cfg.architecture, "dims": self.dims, "hidden": self.cfg.hidden,
                "n_layers": self.cfg.n_layers, "features": self.spec.features, "critic": self.cfg.critic,
                "image_merge": self.cfg.image_merge, "camera_in_features": self.cfg.camera_in_features}

    def state_dict(self, optimizers: bool = True) -> dict:
        s = {"identity": self.identity(), "agent_config": to_dict(self.cfg), "ddpg_config": to_dict(self.ddpg),
             "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
             "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
             "normalizer": self.normalizer.state(), "updates": self.updates}
        if self.critic_normalizer is not None:
            s["critic_normalizer"] = self.critic_normalizer.state()
        if optimizers:
            s["actor_opt"], s["critic_opt"] = self.actor_opt.state_dict(), self.critic_opt.state_dict()
        return s

    def load_state_dict(self, s: dict, optimizers: bool = True) -> None:
        mine, theirs = self.identity(), {**LEGACY_IDENTITY, **s.get("identity", {})}
        # the camera policy may change along the curriculum (static-camera pretraining of an active
        # agent): architecture and shapes must match
        if mine != theirs:
            diff = {k: (theirs.get(k), mine[k]) for k in mine if theirs.get(k) != mine[k]}
            raise AgentConfigError(
                f"checkpoint is of another agent: {diff} (checkpoint, this run). Use a checkpoint of the same "
                f"architecture and observation size, or start without one"
            )
        self.actor.load_state_dict(s["actor"])
        self.critic.load_state_dict(s["critic"])
        self.actor_target.load_state_dict(s["actor_target"])
        self.critic_target.load_state_dict(s["critic_target"])
        self.normalizer.load_state(s["normalizer"])
        if self.critic_normalizer is not None:
            self.critic_normalizer.load_state(s["critic_normalizer"])
        if optimizers and "actor_opt" in s:
            self.actor_opt.load_state_dict(s["actor_opt"])
            self.critic_opt.load_state_dict(s["critic_opt"])
            self.updates = int(s.get("updates", 0))
