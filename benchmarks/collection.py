"""Env steps/s while collecting with the policy in the loop: the lockstep loop (a gymnasium AsyncVectorEnv,
the trainer's collection before 91c7d03: every step one round trip to every env process and one batched actor
forward here, envs that finish early waiting for the slowest) against `control.agents.collect.Collector`
(workers that run whole episodes with a CPU copy of the actor), side by side in one run, on the same episodes;
the workers once with Mesa's llvmpipe at its default of one render thread per core and once at the
Collector's one per worker. (results/collection_benchmark.txt was run at ac22cc0, whose lockstep row had
another label; it carries this one.)

    python benchmarks/collection.py [--episodes 60] [--workers 2]

The last row of each block is the ceiling of any collector on this machine: the same workers and episodes with
uniformly random actions (no policy forward at all), i.e. what the env alone costs on the cores; the targets of
350 env steps/s (images) and 1,000 (no render) are printed beside it.

Rows: cam-active-abstr at the cpu preset's sizes on the no-distractor env with images (what the curriculum's
first stages collect), and the pixel-free state agent (`OccludedPushState-v0`: no RGB render; the visible
fraction by the default exact path). Exploration as in training (epsilon-random + Gaussian noise).
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import gymnasium as gym
import numpy as np
import torch

from control.agents.collect import Collector, EpisodeTask


def lockstep_collect(envs, agent, seeds: list[int], rng) -> int:
    """The lockstep `run_episodes` (the trainer's collection before 91c7d03): rounds of n envs in lockstep;
    returns the env steps taken."""
    n, steps = envs.num_envs, 0
    for start in range(0, len(seeds), n):
        obs, _ = envs.reset(seed=seeds[start:start + n])
        done = np.zeros(n, bool)
        while not done.all():
            actions = agent.act(obs["observation"], obs["desired_goal"], obs.get("image"), True, rng=rng)
            obs, _, term, trunc, _ = envs.step(actions)
            steps += int((~done).sum())
            done |= term | trunc
    return steps


def bench(env_id: str, variant: str, episodes: int, workers: int) -> dict:
    from dataclasses import replace

    from control.experiments.curriculum import make_agent
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS
    from gymnasium.vector import AsyncVectorEnv, AutoresetMode

    preset = PRESET_CONFIGS["cpu"]
    arch = VARIANTS[variant][0]
    is_state = arch == "state"
    agent_cfg = replace(preset.state_agent if is_state else preset.agent, architecture=arch)
    priv = agent_cfg.critic == "privileged"
    make_env = functools.partial(gym.make, env_id, **({"privileged_state": True} if priv else {}))
    agent = make_agent(agent_cfg, preset.state_ddpg if is_state else preset.ddpg, make_env(), seed=0)
    seeds = list(range(1000, 1000 + episodes))
    out = {}

    envs = AsyncVectorEnv([make_env] * workers, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")
    lockstep_collect(envs, agent, seeds[:workers], np.random.default_rng(0))  # warm-up: processes, GL, caches
    t = time.perf_counter()
    steps = lockstep_collect(envs, agent, seeds, np.random.default_rng(0))
    out["lockstep (AsyncVectorEnv)"] = (steps, time.perf_counter() - t)
    envs.close()

    tasks = [EpisodeTask(s, s, explore=True) for s in seeds]
    for name, render_threads in (("episode workers, llvmpipe 2 threads", "2"),
                                 ("episode workers (Collector)", None)):
        before = os.environ.get("LP_NUM_THREADS")
        if render_threads:
            os.environ["LP_NUM_THREADS"] = render_threads  # inherited by the workers, kept by them
        try:
            with Collector(make_env, agent, workers, "async") as c:
                c.run(tasks[:workers])
                t = time.perf_counter()
                results = c.run(tasks)
                out[name] = (sum(r.length for r in results), time.perf_counter() - t)
                if render_threads is None:  # the ceiling: the same envs and episodes, no policy forward
                    ceiling = [EpisodeTask(s, s, explore=True, random_actions=True) for s in seeds]
                    t = time.perf_counter()
                    results = c.run(ceiling)
                    out["env alone, random actions"] = (sum(r.length for r in results), time.perf_counter() - t)
        finally:
            if render_threads and before is None:
                del os.environ["LP_NUM_THREADS"]
            elif render_threads:
                os.environ["LP_NUM_THREADS"] = before
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=60)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)  # this process only acts (lockstep); the workers use one thread each
    for label, env_id, variant, target in (("images, cam-active-abstr (cpu preset)", "control.envs:OccludedPush-v0",
                                            "cam-active-abstr", 350),
                                           ("no render, state agent", "control.envs:OccludedPushState-v0", "state",
                                            1000)):
        rows = bench(env_id, variant, args.episodes, args.workers)
        base = None
        print(f"{label}, {args.workers} workers, {args.episodes} episodes:")
        for name, (steps, s) in rows.items():
            rate = steps / s
            base = base or rate
            print(f"  {name:36s} {steps:5d} env steps in {s:6.2f} s = {rate:7.1f} env steps/s  x{rate / base:.2f}")
        steps, s = rows["episode workers (Collector)"]
        ceil_steps, ceil_s = rows["env alone, random actions"]
        print(f"  Collector / ceiling {steps / s / (ceil_steps / ceil_s):.2f}; target {target} env steps/s = "
              f"{target / (ceil_steps / ceil_s):.2f} x the ceiling")


if __name__ == "__main__":
    main()
