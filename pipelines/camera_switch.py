"""What happens to a static-camera-pretrained active agent when its camera starts to move.

    python -m pipelines.camera_switch artifacts/cpu/rl/cam-active-abstr/seed0/static-nodistr/checkpoint.pt

Runs the same deterministic no-distractor episodes (seeds 10,000 + i, the training runs' evaluation
scenes) with the checkpoint's camera (1) held still, as it was trained, (2) moved by its own camera head,
(3) moved uniformly at random, and prints success, visible fraction, detection rate and how far the camera
ended from its start. The simulated detector of the paper is in the loop.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np

from control.agents import AgentConfigError
from control.camera import CameraPolicy
from control.experiments.evaluation import RecordingDetector, run_episode
from perception.detector import SimulatedDetector

#: label -> (the env's camera_mode, the agent's camera_override). The env executes what the agent gives
#: (ACTIVE) or moves the camera at random itself (RANDOM, the agent's camera held still: STATIC).
MODES = {"still (as trained)": (CameraPolicy.ACTIVE, CameraPolicy.STATIC),
         "own camera head": (CameraPolicy.ACTIVE, None),
         "uniform random camera": (CameraPolicy.RANDOM, CameraPolicy.STATIC)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=40)
    args = p.parse_args(argv)
    import torch

    from control.experiments.curriculum import load_policy

    torch.set_num_threads(2)
    for ck in args.checkpoints:
        print(ck)
        for label, (env_mode, override) in MODES.items():
            recorder = RecordingDetector(SimulatedDetector())
            env = gym.make("control.envs:OccludedPush-v0", detector=recorder, camera_mode=env_mode)
            try:
                agent, _ = load_policy(ck, env)
            except (AgentConfigError, FileNotFoundError) as e:
                print(f"error: {e}", file=sys.stderr)
                return 2
            agent.cfg = replace(agent.cfg, camera_override=override)
            episodes, moved = [], []
            for i in range(args.episodes):
                episodes.append(run_episode(env, agent, 10_000 + i, recorder))
                world = env.unwrapped.world
                moved.append(float(np.linalg.norm(world.camera_xy - np.asarray(world.scene.camera_xy))))
            env.close()
            mean = lambda k: np.mean([e[k] for e in episodes])
            print(f"  {label:22s} success {mean('success'):.2f}  visible {mean('visible_fraction'):.2f}  "
                  f"detected {mean('detection_rate'):.2f}  camera moved {100 * np.mean(moved):.1f} cm "
                  f"(max {100 * np.max(moved):.1f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
