"""Env steps/s of the distractor env with the active camera and the simulated detector
(physics, the 64x64 render, ray-cast visibility, detection and lifting: every step's work),
next to stepping the physics alone, in the same run. Resets are timed separately.

    python benchmarks/env_steps.py [--steps 2000] [--all-cores]

By default the process is pinned to one core (Mesa's software rasteriser threads included).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--all-cores", action="store_true", help="do not pin to one core")
    args = p.parse_args()
    if not args.all_cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        os.environ.setdefault("LP_NUM_THREADS", "1")  # before the GL library loads

    import gymnasium as gym

    import control.envs  # noqa: F401

    env = gym.make("OccludedPushDistractors-v0", camera_mode="active").unwrapped
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (args.steps, 4))
    env.reset(seed=0)
    for a in actions[:50]:  # warm-up (GL context, caches)
        env.step(a)

    # 1. full env steps (resets excluded from the timing, counted separately)
    env.reset(seed=1)
    step_time = reset_time = 0.0
    resets = 0
    for a in actions:
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        step_time += time.perf_counter() - t
        if term or trunc:
            t = time.perf_counter()
            env.reset()
            reset_time += time.perf_counter() - t
            resets += 1

    # 2. physics alone: the same substeps per env step, no render, no perception
    world = env.world
    substeps = env.config.world.substeps
    t = time.perf_counter()
    for _ in range(args.steps):
        world.step_physics_only(substeps)
    physics_time = time.perf_counter() - t

    # 3. where an env step's time goes
    parts = {}
    for name, fn in [
        ("render 64x64 rgb", world.render_rgb),
        ("visibility (rays)", world.cube_view),
        ("visibility (segmentation render)", world.cube_view_from_segmentation),
    ]:
        t = time.perf_counter()
        for _ in range(500):
            fn()
        parts[name] = (time.perf_counter() - t) / 500

    env_sps = args.steps / step_time
    phys_sps = args.steps / physics_time
    print(f"cores: {'all' if args.all_cores else 1}, steps: {args.steps}, substeps/step: {substeps}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print(f"env steps/s (full step):            {env_sps:8.1f}")
    print(f"env steps/s incl. resets:           {(args.steps) / (step_time + reset_time):8.1f}  ({resets} resets, {1e3 * reset_time / max(resets, 1):.1f} ms each)")
    print(f"physics-only steps/s:               {phys_sps:8.1f}")
    print(f"ratio env / physics-only:           {env_sps / phys_sps:8.3f}")
    for name, sec in parts.items():
        print(f"  {name:34s} {1e3 * sec:6.2f} ms")
    print(f"  ray visibility vs segmentation:   {parts['visibility (segmentation render)'] / parts['visibility (rays)']:6.1f}x faster")
    env.close()


if __name__ == "__main__":
    main()
