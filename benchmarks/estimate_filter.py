"""How well a held estimate follows a push it cannot see: the env's memory='filter' (`OccludedPushEnv._pushed`)
against holding the last estimate (memory 'none' / 'age'), for a grid of its two numbers.

    python benchmarks/estimate_filter.py [--episodes 80]

Each step of a pushing episode (the state env, a hand that heads for the cube with N(0, 0.2) noise, on the
validation scenes 20,000 + i) is taken as if the cube had been detected at the step's start and missed at its end:
the one-step error of the estimate against the true cube after the step, for the held estimate and for the
filter at each (memory_contact_m, memory_push_gain). Printed: the mean error over all steps, over the steps that
moved the cube (> 2 mm) and over those that did not (where any move of the estimate is an error). The env's
defaults are the setting with the smallest mean error over all steps.
"""

from __future__ import annotations

import argparse

import numpy as np

CONTACT_M = (0.025, 0.03, 0.035, 0.04, 0.045, 0.05)
PUSH_GAIN = (1.0, 1.5, 2.0, 2.25, 2.5, 3.0)


def pushes(episodes: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(gripper, cube) before and after every step of ``episodes`` pushing episodes."""
    import gymnasium as gym

    import control.envs  # noqa: F401  (registers the ids)
    from control.scenes import VALIDATION

    env = gym.make("OccludedPushState-v0").unwrapped
    steps = []
    for i in range(episodes):
        obs, _ = env.reset(seed=VALIDATION.start + i)
        rng = np.random.default_rng(i)
        for _ in range(env.config.max_episode_steps):
            g, c = obs["observation"][0:2].astype(float), obs["achieved_goal"].astype(float)
            obs, _, term, trunc, _ = env.step(np.r_[np.clip((c - g) * 30 + rng.normal(0, 0.2, 2), -1, 1), 0.0, 0.0])
            steps.append((g, c, obs["observation"][0:2].astype(float), obs["achieved_goal"].astype(float)))
            if term or trunc:
                break
    env.close()
    return steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=80)
    args = p.parse_args()
    from control.envs import OccludedPushEnv

    steps = pushes(args.episodes)
    moved = np.array([np.linalg.norm(c2 - c) > 0.002 for _, c, _, c2 in steps])
    hold = np.array([np.linalg.norm(c2 - c) for _, c, _, c2 in steps])
    print(f"{len(steps)} steps of {args.episodes} pushing episodes ({moved.sum()} moved the cube); one-step error of a "
          f"held estimate against the true cube, cm (all / pushed / not pushed):")
    print(f"  hold (memory none or age)            {100 * hold.mean():5.2f} / {100 * hold[moved].mean():5.2f} / "
          f"{100 * hold[~moved].mean():5.2f}")
    best = None
    for r in CONTACT_M:
        for k in PUSH_GAIN:
            env = OccludedPushEnv(memory="filter", memory_contact_m=r, memory_push_gain=k, state_only=True)
            err = []
            for g, c, g2, c2 in steps:
                env._last_gripper = g
                err.append(np.linalg.norm(env._pushed(c.copy(), g2) - c2))
            env.close()
            err = np.array(err)
            print(f"  filter contact {r:.3f} m, gain {k:.2f}     {100 * err.mean():5.2f} / {100 * err[moved].mean():5.2f} / "
                  f"{100 * err[~moved].mean():5.2f}")
            if best is None or err.mean() < best[0]:
                best = (err.mean(), r, k)
    defaults = OccludedPushEnv(memory="filter", state_only=True)
    print(f"best: contact {best[1]} m, gain {best[2]} ({100 * best[0]:.2f} cm, x{hold.mean() / best[0]:.2f} better than "
          f"holding); the env's defaults: contact {defaults.config.memory_contact_m} m, gain "
          f"{defaults.config.memory_push_gain}")
    defaults.close()


if __name__ == "__main__":
    main()
