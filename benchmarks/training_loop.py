"""Training throughput of the whole loop (collect a cycle's episodes, then its updates) at the cpu preset's
settings, the lockstep AsyncVectorEnv loop with eager updates against episode workers with compiled updates,
side by side in one run: env steps trained per second of collection + updates, evaluation left out.

    python benchmarks/training_loop.py [--rounds 2] [--cycles 2] [--sides lockstep-eager workers-compiled ...]

The run: cam-active-abstr's first curriculum stage (static camera, no distractors) at the cpu preset, its 20
episodes and 80 updates per cycle at batch 256, seed 0, on 2 cores. Each side is a fresh process that trains
two epochs of ``--cycles`` cycles with the preset's Trainer and reports the second (the first holds the
processes' start, compilation and the replay's first fill). Sides, in each round:

- ``lockstep-eager``: lockstep collection (a gymnasium AsyncVectorEnv of 2 envs, every step one round trip to
  both and one batched actor forward in the trainer; a round waits for its slowest episode), eager updates,
  glibc's allocator defaults;
- ``workers-compiled``: episode workers (`control.agents.collect.Collector`) and compiled updates
  (``ddpg.compile_updates``, the preset's), glibc's defaults;
- ``workers-compiled-kept-memory``: the same with freed memory kept (`perception.devices.keep_freed_host_memory`,
  what `make rl` runs).

Both loops run the same episodes' seeds and the same number of updates; the episodes differ only where the
policies do. Each ratio to the first side is printed beside the target of 3x the lockstep-eager loop.
(results/training_loop_benchmark.txt was run at 4ff69c3, whose SIDES had other labels; its rows carry these.)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SIDES = {"lockstep-eager": "lockstep, eager updates, glibc defaults",
         "workers-compiled": "episode workers + compiled updates",
         "workers-compiled-kept-memory": "episode workers + compiled updates + freed memory kept"}


class LockstepCollector:
    """Lockstep collection behind the Collector's interface: rounds of n envs stepped in lockstep
    (gymnasium AsyncVectorEnv), the actor batched over them in this process, a round as long as its
    longest episode."""

    def __init__(self, make_env, agent, n_workers: int, mode: str = "async", info_keys=(), worker_threads: int = 1):
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode

        self.agent, self.info_keys = agent, tuple(info_keys)
        self.envs = AsyncVectorEnv([make_env] * n_workers, autoreset_mode=AutoresetMode.SAME_STEP, context="spawn")

    def run(self, tasks):
        from control.agents.collect import EpisodeResult, episode_from_rows

        n, results = self.envs.num_envs, []
        for start in range(0, len(tasks), n):
            group = tasks[start:start + n]
            obs, _ = self.envs.reset(seed=[t.scene_seed for t in group] + [0] * (n - len(group)))
            rngs = [np.random.default_rng(t.noise_seed) for t in group]
            rows = [{k: [] for k in ("obs", "ag", "goal", "action", "img", "priv")} for _ in group]
            info_rows = [{k: [] for k in self.info_keys} for _ in group]
            for i, r in enumerate(rows):
                r["obs"].append(obs["observation"][i]); r["ag"].append(obs["achieved_goal"][i])
                r["img"].append(obs["image"][i]); r["priv"].append(obs["privileged"][i])
            done, succ, ret = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n)
            done[len(group):] = True
            while not done.all():  # one batched forward for the group (a group is all training or all evaluation)
                actions = self.agent.act(obs["observation"], obs["desired_goal"], obs["image"], group[0].explore,
                                         rng=rngs[0])
                for i, t in enumerate(group):  # warm-up episodes act at random, as the Collector's do
                    if t.random_actions:
                        actions[i] = rngs[i].uniform(-1, 1, actions.shape[1])
                goals = obs["desired_goal"]
                obs, reward, term, trunc, info = self.envs.step(actions)
                for i, r in enumerate(rows):
                    if done[i]:
                        continue
                    ended = bool(term[i] or trunc[i])  # then obs is the next episode's start (same-step reset)
                    o = info["final_obs"][i] if ended else {k: obs[k][i] for k in obs}
                    inf = info["final_info"] if ended else info
                    r["goal"].append(goals[i]); r["action"].append(actions[i])
                    r["obs"].append(o["observation"]); r["ag"].append(o["achieved_goal"])
                    r["img"].append(o["image"]); r["priv"].append(o["privileged"])
                    for k in self.info_keys:
                        info_rows[i][k].append(float(inf[k][i]))
                    ret[i] += reward[i]
                    succ[i] |= bool(inf["is_success"][i])
                done |= term | trunc
            results += [EpisodeResult(episode_from_rows(r, info_rows[i]), bool(succ[i]), float(ret[i]))
                        for i, r in enumerate(rows)]
        return results

    def close(self):
        self.envs.close()


def child(side: str, cycles: int) -> None:
    from dataclasses import replace

    import control.agents.train as train_mod
    from control.experiments.curriculum import build_stage
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS

    preset = PRESET_CONFIGS["cpu"]
    if side == "lockstep-eager":
        train_mod.Collector = LockstepCollector
        preset = replace(preset, ddpg=replace(preset.ddpg, compile_updates=False))
    if side != "workers-compiled-kept-memory":
        train_mod.keep_freed_host_memory = lambda: False  # glibc's defaults
    stage = VARIANTS["cam-active-abstr"][1][0]  # static camera, no distractors: 80 updates per cycle
    with tempfile.TemporaryDirectory() as d:
        trainer, record = build_stage("cam-active-abstr", stage, preset, 0, Path(d),
                                      {"epochs": 2, "cycles_per_epoch": cycles, "eval_episodes": 2})
        trainer.log = lambda line: None
        row = trainer.train()[-1]
        loop = record["loop"]
    steps = row["env_steps"] - trainer.history[0]["env_steps"]
    print(json.dumps({"env_steps": steps, "collect_s": row["collect_s"], "update_s": row["update_s"],
                      "updates": row["updates"] - trainer.history[0]["updates"],
                      "episodes_per_cycle": loop["episodes_per_cycle"], "updates_per_cycle": loop["updates_per_cycle"]}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--cycles", type=int, default=2, help="cycles per epoch (the second epoch is timed)")
    p.add_argument("--sides", nargs="+", default=list(SIDES), choices=list(SIDES))
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.child, args.cycles)
        return
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    rows = {s: [] for s in args.sides}
    for _ in range(args.rounds):
        for side in args.sides:
            out = subprocess.run([sys.executable, __file__, "--child", side, "--cycles", str(args.cycles)],
                                 env=env, capture_output=True, text=True)
            if out.returncode:
                raise SystemExit(f"{side} failed:\n{out.stderr[-3000:]}")
            rows[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
    first = rows[args.sides[0]][0]
    print(f"training throughput, cam-active-abstr first stage, cpu preset ({first['episodes_per_cycle']} episodes + "
          f"{first['updates_per_cycle']} updates per cycle), {args.rounds} rounds x {args.cycles} timed cycles:")
    med = {}
    for side, runs in rows.items():
        rates = [r["env_steps"] / (r["collect_s"] + r["update_s"]) for r in runs]
        med[side] = statistics.median(rates)
        cells = "; ".join(f"{r['env_steps']} steps: collect {r['collect_s']:.1f} s ({r['env_steps'] / r['collect_s']:.0f}/s)"
                          f" + {r['updates']} updates {r['update_s']:.1f} s ({r['updates'] / r['update_s']:.1f}/s)"
                          for r in runs)
        print(f"  {SIDES[side]:54s} {' '.join(f'{x:6.1f}' for x in rates)} env steps/s trained  [{cells}]")
    base = med[args.sides[0]]
    for side in args.sides[1:]:
        print(f"  {SIDES[side]} / {SIDES[args.sides[0]]}: x{med[side] / base:.2f} (medians; target x3.00)")


if __name__ == "__main__":
    main()
