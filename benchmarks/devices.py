"""CPU vs GPU, side by side in one run: a detector training step and an RL update at the paper preset
(and the cpu preset), each timed on the CPU and, where torch sees one, on CUDA, with the ratio.

    python benchmarks/devices.py [--steps 5] [--updates 30] [--threads N]

Runs anywhere; without a GPU it prints the CPU rows and says that CUDA is absent. The models are the
presets' (`perception.detector_stage.DETECTOR_PRESETS`, `control.experiments.presets.PRESET_CONFIGS`), randomly
initialised (no download: the weights do not change the time); the inputs are random 64x64 images with one
box each (detector) and a random replay batch (RL).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from detector_training import step_fn, sync, time_steps  # noqa: E402  (the detector benchmark's training step)
from rl_updates import PRIV_LAYOUT, batch  # noqa: E402  (the RL benchmark's random batch)


def detector_step_s(preset: str, device: torch.device, steps: int) -> float:
    from perception.detector_stage import DETECTOR_PRESETS

    cfg = DETECTOR_PRESETS[preset]
    return time_steps(step_fn(cfg.model, cfg.train, device), device, steps)


def rl_update_s(preset: str, device: torch.device, updates: int) -> float:
    from control.agents import DDPGAgent, ObservationLayout
    from control.experiments.presets import PRESET_CONFIGS

    p = PRESET_CONFIGS[preset]
    agent = DDPGAgent(replace(p.agent, architecture="cam-active-abstr"), p.ddpg, 7, 2, 4, ObservationLayout(),
                      (64, 64, 3), seed=0, privileged_layout=PRIV_LAYOUT, privileged_dim=20, device=device)
    b = batch(p.ddpg.batch_size, np.random.default_rng(0))
    for _ in range(3):
        agent.update(b)
    sync(device)
    t = time.perf_counter()
    for _ in range(updates):
        agent.update(b)
    sync(device)
    return (time.perf_counter() - t) / updates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5, help="detector training steps per measurement")
    ap.add_argument("--updates", type=int, default=30, help="RL updates per measurement")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    ap.add_argument("--skip-detector", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    torch.set_flush_denormal(True)
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads; "
          + (f"CUDA: {torch.cuda.get_device_name(0)}" if len(devices) > 1 else "CUDA: none visible (CPU rows only)"))
    rows = []
    for preset in ("paper", "cpu"):
        if not args.skip_detector:
            rows.append((f"detector training step, {preset} preset", [detector_step_s(preset, d, args.steps) for d in devices]))
        rows.append((f"RL update (cam-active-abstr), {preset} preset", [rl_update_s(preset, d, args.updates) for d in devices]))
    for name, times in rows:
        cells = "  ".join(f"{d.type} {1e3 * t:8.1f} ms" for d, t in zip(devices, times))
        ratio = f"  cpu/cuda x{times[0] / times[1]:.1f}" if len(times) > 1 else ""
        print(f"{name:48s} {cells}{ratio}")


if __name__ == "__main__":
    main()
