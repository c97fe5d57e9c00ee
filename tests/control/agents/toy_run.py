"""Train DDPG + HER on the toy goal env (used by the resume and it-learns tests).

    python -m tests.control.agents.toy_run RUN_DIR EPOCHS [SEED [CYCLES]]

TOY_KILL_AT=EVENT:EPOCH (e.g. checkpoint_saved:2) makes the process SIGKILL itself at that point
of the loop (Trainer.on_event): a deterministic kill point for the resume tests.
"""

import os
import signal
import sys
from pathlib import Path

from control.agents import AgentConfig, DDPGAgent, DDPGConfig, EpisodeReplay, HERConfig, LoopConfig, Trainer
from tests.control.toy_goal_env import PointGoalEnv


def build(run_dir: Path, epochs: int, seed: int = 0, cycles: int = 10, on_event=None, eval_episodes: int = 20,
          strategy: str = "future", k: int = 4, curve_eval_episodes: int | None = None) -> Trainer:
    env = PointGoalEnv()
    ddpg = DDPGConfig(batch_size=128, random_eps=0.3, noise_std=0.2, target_clip=(-1 / (1 - 0.98), 0.0))
    agent = DDPGAgent(AgentConfig(architecture="state-plain", hidden=64), ddpg, 2, 2, 2, None, None, seed=seed)
    replay = EpisodeReplay(HERConfig(strategy=strategy, k=k, capacity_transitions=20_000), env.max_steps, 2, 2, 2,
                           None, ddpg.batch_size)
    loop = LoopConfig(epochs=epochs, cycles_per_epoch=cycles, episodes_per_cycle=4, updates_per_cycle=20, n_envs=2,
                      vectorization="sync", eval_episodes=eval_episodes, torch_threads=1,
                      curve_eval_episodes=curve_eval_episodes)
    return Trainer(PointGoalEnv, (env.compute_reward, env.compute_terminated), agent, replay, loop, run_dir,
                   {"toy": True}, seed=seed, log=lambda s: print(s, flush=True), on_event=on_event)


def _kill_hook():
    spec = os.environ.get("TOY_KILL_AT")
    if not spec:
        return None
    event, epoch = spec.split(":")

    def hook(name: str, e: int) -> None:
        if name == event and e == int(epoch):
            os.kill(os.getpid(), signal.SIGKILL)

    return hook


if __name__ == "__main__":
    trainer = build(Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0,
                    cycles=int(sys.argv[4]) if len(sys.argv) > 4 else 10, on_event=_kill_hook())
    trainer.resume()
    trainer.train()
