"""The host allocator setting of the training processes (`perception.devices.keep_freed_host_memory`) against
glibc's defaults, side by side in one run: for each workload, rounds that alternate a fresh process with
glibc's defaults and one with freed memory kept, each timing the same steps after a warm-up.

    python benchmarks/allocator.py [--rounds 3] [--steps 10] [--workloads rl-update detector-step]

Workloads (cpu preset, 2 threads): ``rl-update`` one DDPG update of cam-active-abstr with the privileged
critic, batch 256, compiled as the preset compiles it (the first process compiles, the next find the
inductor cache); ``detector-step`` one training step of the detector, 16 random images;
``detector-inference`` the detector on one 64x64 image (as the real-detector evaluation runs it each env
step; random weights); ``collect-episode`` one exploring episode of cam-active-abstr on the no-distractor
env, one thread (a collection worker's work; the episodes' seeds are the same on both sides). A fresh process
per timing, because glibc's defaults cannot be restored inside a process once changed (its mmap
threshold is adaptive until set). Prints seconds per step of every round, the median of each side, the
ratio, and the page faults per step.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))  # rl_updates, detector_training: their batch and step builders
WORKLOADS = ("rl-update", "detector-step", "detector-inference", "collect-episode")


def make_step(workload: str):
    import numpy as np
    import torch

    if workload == "rl-update":
        from rl_updates import PRIV_LAYOUT, batch

        from control.agents import DDPGAgent, ObservationLayout
        from control.experiments.presets import PRESET_CONFIGS

        p = PRESET_CONFIGS["cpu"]
        agent = DDPGAgent(replace(p.agent, architecture="cam-active-abstr"), p.ddpg, 7, 2, 4, ObservationLayout(),
                          (64, 64, 3), seed=0, privileged_layout=PRIV_LAYOUT, privileged_dim=20)
        b = batch(p.ddpg.batch_size, np.random.default_rng(0))
        return lambda: agent.update(b)
    if workload == "detector-step":
        from detector_training import step_fn

        from control.experiments.registry import preset

        cfg = preset("cpu").detector
        return step_fn(cfg.model, cfg.train, torch.device("cpu"))
    if workload == "detector-inference":  # what the real-detector evaluation runs at every env step
        from control.experiments.registry import preset
        from perception.frcnn import FasterRCNNDetector, build_model

        cfg = preset("cpu").detector.model
        torch.manual_seed(0)
        det = FasterRCNNDetector(build_model(replace(cfg, pretrained=False)).eval(), cfg, 0.0)
        image = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
        return lambda: det.predict([image])
    if workload == "collect-episode":  # what a collection worker runs (one thread, cam-active-abstr acting)
        import functools

        import gymnasium as gym

        from control.agents.collect import EpisodeTask, run_episode
        from control.experiments.curriculum import make_agent
        from control.experiments.presets import PRESET_CONFIGS

        p = PRESET_CONFIGS["cpu"]
        make_env = functools.partial(gym.make, "control.envs:OccludedPush-v0", privileged_state=True)
        env = make_env()
        agent = make_agent(replace(p.agent, architecture="cam-active-abstr"), p.ddpg, env, seed=0)
        seeds = iter(range(1000, 10**6))
        return lambda: run_episode(env, agent, EpisodeTask(next(seeds), 0, explore=True))
    raise ValueError(f"unknown workload {workload!r}; choose from {', '.join(WORKLOADS)}")


def child(workload: str, keep: bool, steps: int, warmup: int, threads: int) -> None:
    if workload == "collect-episode":
        os.environ.setdefault("LP_NUM_THREADS", "1")  # as the Collector's workers render
        threads = 1
    import torch

    from perception.devices import keep_freed_host_memory

    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    applied = keep_freed_host_memory() if keep else False
    if keep and not applied:
        raise SystemExit("keep_freed_host_memory did not apply here (not glibc, or MALLOC_*_ set): nothing to compare")
    step = make_step(workload)
    for _ in range(warmup):
        step()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    t = time.perf_counter()
    for _ in range(steps):
        step()
    s = (time.perf_counter() - t) / steps
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / steps
    print(json.dumps({"s_per_step": s, "faults_per_step": faults}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=WORKLOADS)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=10, help="timed steps per process")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps per process first (compilation, caches)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--child", nargs=2, metavar=("WORKLOAD", "MODE"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.child[0], args.child[1] == "kept", args.steps, args.warmup, args.threads)
        return
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}  # glibc's own defaults
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    for workload in args.workloads:
        rows = {"glibc defaults": [], "freed memory kept": []}
        for r in range(args.rounds):
            for name, mode in (("glibc defaults", "default"), ("freed memory kept", "kept")):
                out = subprocess.run([sys.executable, __file__, "--child", workload, mode, "--steps", str(args.steps),
                                      "--warmup", str(args.warmup), "--threads", str(args.threads)],
                                     env=env, capture_output=True, text=True)
                if out.returncode:
                    raise SystemExit(f"{workload} ({mode}) failed:\n{out.stderr[-2000:]}")
                rows[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
        threads = 1 if workload == "collect-episode" else args.threads
        print(f"{workload}, {threads} thread(s), {args.rounds} rounds x {args.steps} steps (fresh process each):")
        med = {}
        for name, runs in rows.items():
            med[name] = statistics.median(x["s_per_step"] for x in runs)
            print(f"  {name:18s} " + " ".join(f"{1e3 * x['s_per_step']:7.1f}" for x in runs)
                  + f" ms per step; median {1e3 * med[name]:7.1f}; page faults per step "
                  + " ".join(f"{x['faults_per_step']:.0f}" for x in runs))
        print(f"  kept / defaults: x{med['glibc defaults'] / med['freed memory kept']:.2f} faster (medians)")


if __name__ == "__main__":
    main()
