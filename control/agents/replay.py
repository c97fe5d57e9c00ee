"""Hindsight Experience Replay over whole episodes.

Each episode is stored once: observations, achieved goals and images at steps 0..T (the next
observation of step t is index t + 1, never a copy), actions, desired goals and the info fields
the reward needs at steps 0..T-1. Goals are relabelled at sampling time ('future' or 'final');
rewards and terminals of relabelled goals come from the env's own vectorised
``compute_reward`` / ``compute_terminated``. A transition that reaches its goal is terminal; a
time-out bootstraps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from control.agents.config import HERConfig


class Batch(NamedTuple):
    obs: np.ndarray
    next_obs: np.ndarray
    image: np.ndarray | None
    next_image: np.ndarray | None
    goal: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    privileged: np.ndarray | None = None
    next_privileged: np.ndarray | None = None
    """Simulator truth at t and t + 1 for a privileged critic (None when not stored)."""
    discount: np.ndarray | None = None
    """n-step returns: the factor of the bootstrapped value, gamma^m for the m steps summed in ``reward``
    (0 where the goal was reached within them); ``next_*`` are then the state m steps on. None: one step
    (the TD target is reward + gamma (1 - terminal) Q')."""


def her_goal_index(t: np.ndarray, n: np.ndarray, strategy: str, rng: np.random.Generator) -> np.ndarray:
    """Index into an episode's achieved goals (0..n) of the goal that relabels step t:
    'future' uniform in [t + 1, n] (the achieved goals after the step), 'final' n."""
    t, n = np.asarray(t, np.int64), np.broadcast_to(np.asarray(n, np.int64), np.shape(t))
    if strategy == "future":
        return t + 1 + (rng.uniform(size=t.shape) * (n - t)).astype(np.int64)
    if strategy == "final":
        return n.copy()
    raise ValueError(f"no relabelling for HER strategy {strategy!r}")


@dataclass
class Episode:
    """One episode as collected: obs/achieved/images have length + 1 entries."""

    obs: np.ndarray
    achieved_goal: np.ndarray
    desired_goal: np.ndarray
    action: np.ndarray
    info: dict[str, np.ndarray]
    image: np.ndarray | None = None
    privileged: np.ndarray | None = None
    """Simulator truth per step (length + 1 entries) for a privileged critic."""

    @property
    def length(self) -> int:
        return len(self.action)


class EpisodeReplay:
    def __init__(self, cfg: HERConfig, max_episode_steps: int, obs_dim: int, goal_dim: int, action_dim: int,
                 image_shape: tuple[int, ...] | None, batch_size: int, privileged_dim: int = 0):
        self.cfg, self.T = cfg, max_episode_steps
        self.capacity = max(1, cfg.capacity_transitions // max_episode_steps)
        if self.capacity * max_episode_steps < batch_size:
            from control.agents.config import AgentConfigError

            raise AgentConfigError(
                f"replay capacity {cfg.capacity_transitions} transitions is smaller than one batch ({batch_size}); "
                f"raise capacity_transitions"
            )
        E, T = self.capacity, max_episode_steps
        self.obs = np.zeros((E, T + 1, obs_dim), np.float32)
        self.ag = np.zeros((E, T + 1, goal_dim), np.float32)
        self.goal = np.zeros((E, T, goal_dim), np.float32)
        self.action = np.zeros((E, T, action_dim), np.float32)
        self.info = {k: np.zeros((E, T), np.float32) for k in cfg.info_keys}
        self.image = np.zeros((E, T + 1, *image_shape), np.uint8) if image_shape else None
        self.privileged = np.zeros((E, T + 1, privileged_dim), np.float32) if privileged_dim else None
        self.length = np.zeros(E, np.int64)
        self.n_episodes = 0  # stored now
        self.next = 0
        self.total_episodes = 0

    def memory_bytes(self) -> int:
        arrays = [self.obs, self.ag, self.goal, self.action, self.length, *self.info.values()]
        arrays += [a for a in (self.image, self.privileged) if a is not None]
        return int(sum(a.nbytes for a in arrays))

    def describe(self) -> str:
        return (f"HER replay: {self.capacity} episodes x {self.T} steps = {self.capacity * self.T} transitions, "
                f"{self.memory_bytes() / 2**20:.0f} MiB" + (" (images stored once per step, uint8)" if self.image is not None else ""))

    @property
    def n_transitions(self) -> int:
        return int(self.length[: self.n_episodes].sum())

    def add(self, ep: Episode) -> None:
        i, n = self.next, ep.length
        if not 1 <= n <= self.T:
            raise ValueError(f"episode of length {n}; expected 1..{self.T}")
        self.obs[i, : n + 1] = ep.obs
        self.ag[i, : n + 1] = ep.achieved_goal
        self.goal[i, :n] = ep.desired_goal
        self.action[i, :n] = ep.action
        for k in self.info:
            if k not in ep.info:
                raise KeyError(f"episode lacks info['{k}'] that the reward needs")
            self.info[k][i, :n] = ep.info[k]
        if self.image is not None:
            self.image[i, : n + 1] = ep.image
        if self.privileged is not None:
            if ep.privileged is None:
                raise KeyError("episode lacks the 'privileged' observation that the privileged critic reads; "
                               "make the env with privileged_state=True")
            self.privileged[i, : n + 1] = ep.privileged
        self.length[i] = n
        self.next = (i + 1) % self.capacity
        self.n_episodes = min(self.n_episodes + 1, self.capacity)
        self.total_episodes += 1

    def sample(self, batch_size: int, rng: np.random.Generator, compute_reward: Callable, compute_terminated: Callable,
               n_step: int = 1, gamma: float = 0.98) -> Batch:
        """``batch_size`` transitions, goals relabelled. ``n_step`` > 1: each transition's reward is the
        discounted sum of the rewards of up to n_step steps under its (relabelled) goal, stopping where the
        goal is reached or the episode ends, with ``Batch.discount`` and the state to bootstrap from."""
        if n_step > 1:
            return self._sample_n_step(batch_size, rng, compute_reward, compute_terminated, n_step, gamma)
        e, n, t, goal = self._draw(batch_size, rng)
        next_ag = self.ag[e, t + 1]
        info = {k: v[e, t] for k, v in self.info.items()}
        reward = np.asarray(compute_reward(next_ag, goal, info), np.float32)
        terminal = np.asarray(compute_terminated(next_ag, goal, info), np.float32)
        return Batch(
            obs=self.obs[e, t], next_obs=self.obs[e, t + 1],
            image=None if self.image is None else self.image[e, t],
            next_image=None if self.image is None else self.image[e, t + 1],
            goal=goal, action=self.action[e, t], reward=reward, terminal=terminal,
            privileged=None if self.privileged is None else self.privileged[e, t],
            next_privileged=None if self.privileged is None else self.privileged[e, t + 1],
        )

    def _draw(self, batch_size: int, rng: np.random.Generator):
        """Episodes, their lengths, steps and (relabelled) goals of a batch: transitions uniformly (episodes
        weighted by length, then a step uniformly), a fraction of the goals relabelled."""
        if self.n_episodes == 0:
            raise RuntimeError("replay is empty: collect episodes before sampling")
        lengths = self.length[: self.n_episodes]
        e = rng.choice(self.n_episodes, size=batch_size, p=lengths / lengths.sum())
        n = lengths[e]
        t = (rng.uniform(size=batch_size) * n).astype(np.int64)
        goal = self.goal[e, t].copy()
        relabel = rng.uniform(size=batch_size) < self.cfg.relabel_fraction
        if relabel.any():
            future = her_goal_index(t, n, self.cfg.strategy, rng)
            goal[relabel] = self.ag[e[relabel], future[relabel]]
        return e, n, t, goal

    def _sample_n_step(self, batch_size, rng, compute_reward, compute_terminated, n_step: int, gamma: float) -> Batch:
        e, n, t, goal = self._draw(batch_size, rng)
        k = np.arange(n_step)
        step = t[:, None] + k[None]                       # (B, n): the steps t .. t + n - 1
        inside = step < n[:, None]                        # steps that exist in the episode
        s = np.minimum(step, (n - 1)[:, None])            # a valid index everywhere (masked below)
        ee = np.broadcast_to(e[:, None], s.shape)
        gg = np.broadcast_to(goal[:, None], (*s.shape, goal.shape[-1])).reshape(-1, goal.shape[-1])
        next_ag = self.ag[ee, s + 1].reshape(-1, goal.shape[-1])
        info = {name: v[ee, s].reshape(-1) for name, v in self.info.items()}
        r = np.asarray(compute_reward(next_ag, gg, info), np.float32).reshape(s.shape)
        done = np.asarray(compute_terminated(next_ag, gg, info), bool).reshape(s.shape) & inside
        # a step counts while it exists and no earlier step reached the goal
        before_done = np.concatenate([np.zeros((batch_size, 1), bool), np.cumsum(done, axis=1)[:, :-1] > 0], axis=1)
        alive = inside & ~before_done
        m = alive.sum(axis=1)                             # steps summed, >= 1
        reward = (r * alive * gamma ** k[None]).sum(axis=1).astype(np.float32)
        terminal = (done & alive).any(axis=1)
        discount = np.where(terminal, 0.0, gamma ** m).astype(np.float32)
        end = t + m
        return Batch(
            obs=self.obs[e, t], next_obs=self.obs[e, end],
            image=None if self.image is None else self.image[e, t],
            next_image=None if self.image is None else self.image[e, end],
            goal=goal, action=self.action[e, t], reward=reward, terminal=terminal.astype(np.float32),
            privileged=None if self.privileged is None else self.privileged[e, t],
            next_privileged=None if self.privileged is None else self.privileged[e, end],
            discount=discount,
        )

    # ------------------------------------------------------------------ persistence
    def slot_arrays(self) -> dict[str, np.ndarray]:
        """Every array indexed by slot (episode) first: what a saved replay holds besides its counters."""
        s = {"obs": self.obs, "ag": self.ag, "goal": self.goal, "action": self.action, "length": self.length}
        s.update({f"info_{k}": v for k, v in self.info.items()})
        if self.image is not None:
            s["image"] = self.image
        if self.privileged is not None:
            s["privileged"] = self.privileged
        return s

    @property
    def counters(self) -> tuple[int, int, int]:
        """(episodes stored, ring-buffer position of the next one, episodes added ever)."""
        return self.n_episodes, self.next, self.total_episodes

    def clear(self) -> None:
        """Empty, as constructed."""
        for a in self.slot_arrays().values():
            a[...] = 0
        self.n_episodes = self.next = self.total_episodes = 0

    def state(self) -> dict[str, np.ndarray]:
        return {**self.slot_arrays(), "counters": np.array(self.counters)}

    def load_state(self, s: dict[str, np.ndarray]) -> None:
        names = ("obs", "ag", "goal", "action", "length") + (("privileged",) if self.privileged is not None else ())
        for name in names:
            if name not in s:
                raise ValueError(f"saved replay has no {name!r}: it was saved by another configuration")
            if s[name].shape != getattr(self, name).shape:
                raise ValueError(f"saved replay has {name} of shape {s[name].shape}, expected {getattr(self, name).shape}")
            getattr(self, name)[...] = s[name]
        for k in self.info:
            self.info[k][...] = s[f"info_{k}"]
        if self.image is not None:
            self.image[...] = s["image"]
        self.n_episodes, self.next, self.total_episodes = (int(x) for x in s["counters"])


class Normalizer:
    """Running mean / std of vector features (float64 sums), std floored, output clipped."""

    def __init__(self, dim: int, std_floor: float, clip: float):
        self.sum = np.zeros(dim)
        self.sumsq = np.zeros(dim)
        self.count = 0
        self.std_floor, self.clip = std_floor, clip

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(-1, self.sum.size)
        self.sum += x.sum(0)
        self.sumsq += (x**2).sum(0)
        self.count += len(x)

    @property
    def mean(self) -> np.ndarray:
        return self.sum / max(self.count, 1)

    @property
    def std(self) -> np.ndarray:
        var = self.sumsq / max(self.count, 1) - self.mean**2
        return np.maximum(np.sqrt(np.maximum(var, 0)), self.std_floor)

    def state(self) -> dict:
        return {"sum": self.sum.tolist(), "sumsq": self.sumsq.tolist(), "count": self.count}

    def load_state(self, s: dict) -> None:
        if len(s["sum"]) != self.sum.size:
            raise ValueError(f"normaliser of dimension {len(s['sum'])} cannot load into {self.sum.size}")
        self.sum, self.sumsq, self.count = np.array(s["sum"]), np.array(s["sumsq"]), int(s["count"])
