"""Collecting episodes: every worker runs whole episodes with its own env and its own CPU copy of the
actor, so an episode never waits for another one to finish (no lockstep rounds) and a step costs no
inter-process round trip; only a finished episode travels back.

An episode is an `EpisodeTask`: its scene seed (the env's reset seed: scene, detector noise), its
exploration seed (the agent's noise, epsilon-random steps and a random camera draw from a generator of
that seed alone) and whether it explores. Its outcome is a function of the task and the actor's weights
only, never of which worker ran it or when: the same seed gives the same episodes with 1 or N workers,
in-process or not (tested). The weights are sent to the workers before each batch of tasks
(`Collector.run`), i.e. after every update phase.

``mode='async'``: one spawned process per worker (both cores collect), the actor on the CPU with one
torch thread each; ``'sync'``: the same episodes one after another in this process (tests, debugging).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import Callable

import numpy as np
import torch

from control.agents.replay import Episode


@dataclass(frozen=True)
class EpisodeTask:
    scene_seed: int
    """The env's reset seed: the scene and the detector's noise."""
    noise_seed: int
    """The exploration noise, epsilon-random actions and a random camera of this episode."""
    explore: bool
    random_actions: bool = False
    """Uniformly random actions (warm-up episodes), no policy."""


@dataclass
class EpisodeResult:
    episode: Episode
    success: bool
    ret: float
    visible: list = field(default_factory=list)
    """Per step: the cube's visible fraction (where the env reports it)."""
    detected: list = field(default_factory=list)

    @property
    def length(self) -> int:
        return self.episode.length


def exploration_seed(seed: int, episode: int) -> int:
    """The exploration seed of training episode ``episode`` of a run with ``seed`` (apart from its scene seed)."""
    return int(np.random.SeedSequence([int(seed), int(episode), 1]).generate_state(1, np.uint32)[0])


def run_episode(env, agent, task: EpisodeTask, info_keys: tuple[str, ...] = ()) -> EpisodeResult:
    """One episode of ``env`` (a gymnasium goal env, not vectorised) acted by ``agent`` (a DDPGAgent; or
    None with ``task.random_actions``) until it terminates or is truncated."""
    rng = np.random.default_rng(task.noise_seed)
    obs, _ = env.reset(seed=task.scene_seed)
    has_image, has_priv = "image" in obs, "privileged" in obs
    rows = {"obs": [obs["observation"]], "ag": [obs["achieved_goal"]], "goal": [], "action": [],
            "img": [obs["image"]] if has_image else None, "priv": [obs["privileged"]] if has_priv else None}
    info_rows = {k: [] for k in info_keys}
    ret, success, vis, det = 0.0, False, [], []
    space = env.action_space
    while True:
        if task.random_actions or agent is None:
            action = rng.uniform(space.low, space.high)
        else:
            action = agent.act(obs["observation"][None], obs["desired_goal"][None],
                               obs["image"][None] if has_image else None, task.explore, rng=rng)[0]
        rows["goal"].append(obs["desired_goal"])
        obs, reward, terminated, truncated, info = env.step(action)
        rows["obs"].append(obs["observation"])
        rows["ag"].append(obs["achieved_goal"])
        rows["action"].append(action)
        if has_image:
            rows["img"].append(obs["image"])
        if has_priv:
            rows["priv"].append(obs["privileged"])
        for k in info_keys:
            info_rows[k].append(float(info[k]))
        ret += float(reward)
        success |= bool(info.get("is_success", False))
        if "visible_fraction" in info:
            vis.append(float(info["visible_fraction"]))
        if "detected" in info:
            det.append(float(info["detected"]))
        if terminated or truncated:
            break
    return EpisodeResult(episode_from_rows(rows, info_rows), success, ret, vis, det)


def episode_from_rows(rows: dict, info_rows: dict) -> Episode:
    """An Episode from per-step lists: rows "obs", "ag" (T + 1 each), "goal", "action" (T each), "img" and
    "priv" (T + 1, or None where the env has none); ``info_rows``: info key -> T floats."""
    return Episode(obs=np.array(rows["obs"], np.float32), achieved_goal=np.array(rows["ag"], np.float32),
                   desired_goal=np.array(rows["goal"], np.float32), action=np.array(rows["action"], np.float32),
                   info={k: np.array(v, np.float32) for k, v in info_rows.items()},
                   image=np.array(rows["img"], np.uint8) if rows["img"] is not None else None,
                   privileged=np.array(rows["priv"], np.float32) if rows["priv"] is not None else None)


class CollectorError(RuntimeError):
    """A worker failed (its traceback is in the message) or died."""


#: Mesa's software renderer (llvmpipe) starts one thread per core in every process; with one worker per
#: core they only contend, so each worker renders on one (a user's LP_NUM_THREADS is kept). Measured in
#: benchmarks/collection.py.
WORKER_RENDER_THREADS = "1"


def _worker(conn, make_env: Callable, agent_args: dict | None, info_keys: tuple[str, ...], threads: int) -> None:
    try:
        os.environ.setdefault("LP_NUM_THREADS", WORKER_RENDER_THREADS)  # before the env makes a GL context
        torch.set_num_threads(threads)
        torch.set_flush_denormal(True)
        from control.agents.ddpg import DDPGAgent

        env = make_env()
        agent = DDPGAgent(**agent_args, device="cpu") if agent_args is not None else None
        while True:
            kind, payload = conn.recv()
            if kind == "weights":
                agent.load_acting_state(payload)
            elif kind == "run":
                index, task = payload
                conn.send(("result", (index, run_episode(env, agent, task, info_keys))))
            elif kind == "close":
                env.close()
                return
    except (EOFError, KeyboardInterrupt):
        return
    except BaseException:
        try:
            conn.send(("error", traceback.format_exc()))
        except Exception:
            pass


class Collector:
    """Runs EpisodeTasks with ``agent``'s current policy on ``n_workers`` envs made by ``make_env``."""

    def __init__(self, make_env: Callable, agent, n_workers: int, mode: str = "async",
                 info_keys: tuple[str, ...] = (), worker_threads: int = 1):
        self.agent, self.info_keys, self.mode = agent, tuple(info_keys), mode
        self._conns, self._procs, self._env = [], [], None
        if mode == "sync":
            self._env = make_env()
            return
        ctx = mp.get_context("spawn")  # no GL / MuJoCo state inherited from the parent
        agent_args = agent.init_args if agent is not None else None
        for _ in range(n_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, make_env, agent_args, self.info_keys, worker_threads),
                               daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    @property
    def n_workers(self) -> int:
        return len(self._conns) or 1

    def run(self, tasks: list[EpisodeTask]) -> list[EpisodeResult]:
        """The tasks' episodes with the agent's policy as it is now, in the order of ``tasks``."""
        if self._env is not None:
            return [run_episode(self._env, self.agent, t, self.info_keys) for t in tasks]
        try:
            return self._run_async(tasks)
        except (EOFError, OSError):  # a closed pipe (EOF), or one reset or broken by a process that is gone
            raise CollectorError("a collection worker died (out of memory, or killed); rerun to resume "
                                 "from the last checkpoint") from None

    def _run_async(self, tasks: list[EpisodeTask]) -> list[EpisodeResult]:
        if self.agent is not None:
            weights = self.agent.acting_state()
            for c in self._conns:
                c.send(("weights", weights))
        results: list[EpisodeResult | None] = [None] * len(tasks)
        pending = list(enumerate(tasks))[::-1]
        busy: dict = {}
        for c in self._conns:  # one task per worker; a worker gets the next when it hands one back
            if pending:
                c.send(("run", pending.pop()))
                busy[c] = True
        while busy:
            for c in wait(list(busy)):
                kind, payload = c.recv()
                if kind == "error":
                    raise CollectorError(f"a collection worker failed:\n{payload}")
                index, result = payload
                results[index] = result
                if pending:
                    c.send(("run", pending.pop()))
                else:
                    del busy[c]
        return results  # type: ignore[return-value]

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        for c in self._conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
        self._conns, self._procs, self._env = [], [], None

    def __enter__(self) -> "Collector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
