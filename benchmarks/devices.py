"""CPU vs GPU, side by side in one run: a detector training step and an RL update at the paper preset
(and the cpu preset), an RL update in fp32 and bf16 (`ddpg.precision`), each timed on the CPU and, where torch
sees one, on CUDA, with the ratios; then a learning check of the learner on each device (the `state` variant
for --learning-check-s seconds: success by epoch, env steps/s, updates/s). One short script for a GPU machine.

    python benchmarks/devices.py [--steps 5] [--updates 30] [--threads N] [--learning-check-s 120]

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
from pathlib import Path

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
    return _update_s(agent, batch(p.ddpg.batch_size, np.random.default_rng(0)), device, updates)


def _update_s(agent, b, device: torch.device, updates: int, warmup: int = 3) -> float:
    """Seconds per update of ``agent`` on batch ``b`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        agent.update(b)
    sync(device)
    t = time.perf_counter()
    for _ in range(updates):
        agent.update(b)
    sync(device)
    return (time.perf_counter() - t) / updates


def rl_update_precision_s(device: torch.device, updates: int) -> dict[str, float]:
    """An update at the cpu preset (cam-active-abstr, eager) in fp32 and in bf16 on ``device``, alternating."""
    from control.agents import DDPGAgent, ObservationLayout
    from control.experiments.presets import PRESET_CONFIGS

    p = PRESET_CONFIGS["cpu"]
    b = batch(p.ddpg.batch_size, np.random.default_rng(0))
    agents = {prec: DDPGAgent(replace(p.agent, architecture="cam-active-abstr"),
                              replace(p.ddpg, precision=prec, compile_updates=False), 7, 2, 4, ObservationLayout(),
                              (64, 64, 3), seed=0, privileged_layout=PRIV_LAYOUT, privileged_dim=20, device=device)
              for prec in ("fp32", "bf16")}
    out = {prec: float("inf") for prec in agents}
    for _ in range(2):
        for prec, agent in agents.items():
            out[prec] = min(out[prec], _update_s(agent, b, device, updates, warmup=2))
    return out


class _CheckDone(Exception):
    pass


def learning_check(device: torch.device, seconds: float) -> list[dict]:
    """The learner's check on ``device``: the `state` variant (true cube xy, no image) at the cpu preset, in epochs
    of 2 cycles, until ``seconds`` have passed or its deterministic evaluation succeeds in >= 90 % of episodes.
    On the 2-core CPU it first reaches 90 % after ~20k env steps (results/rl_state_cpu/)."""
    import tempfile

    from control.experiments.curriculum import build_stage
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS

    stage = VARIANTS["state"][1][0]
    t0 = time.perf_counter()

    def stop_when_done(event: str, epoch: int) -> None:
        if event == "row_logged" and (time.perf_counter() - t0 > seconds or rows[-1]["eval_success_rate"] >= 0.9):
            raise _CheckDone

    with tempfile.TemporaryDirectory() as d:
        trainer, _ = build_stage("state", stage, PRESET_CONFIGS["cpu"], 0, Path(d),
                                 {"epochs": 1000, "cycles_per_epoch": 2, "eval_episodes": 20}, device=str(device))
        rows = trainer.history
        trainer.on_event = stop_when_done
        trainer.log = lambda line: None
        try:
            trainer.train()
        except _CheckDone:
            pass
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5, help="detector training steps per measurement")
    ap.add_argument("--updates", type=int, default=30, help="RL updates per measurement")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    ap.add_argument("--skip-detector", action="store_true")
    ap.add_argument("--learning-check-s", type=float, default=120,
                    help="seconds of the state variant's learning check on each device (0: skip)")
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
    precision = [rl_update_precision_s(d, args.updates) for d in devices]
    for prec in ("fp32", "bf16"):
        rows.append((f"RL update, cpu preset, eager, {prec}", [p[prec] for p in precision]))
    for name, times in rows:
        cells = "  ".join(f"{d.type} {1e3 * t:8.1f} ms ({1 / t:6.1f}/s)" for d, t in zip(devices, times))
        ratio = f"  cpu/cuda x{times[0] / times[1]:.1f}" if len(times) > 1 else ""
        print(f"{name:48s} {cells}{ratio}")
    for d, p in zip(devices, precision):
        print(f"bf16 / fp32 on {d.type}: x{p['fp32'] / p['bf16']:.2f} faster")
    if args.learning_check_s > 0:
        for d in devices:
            rows = learning_check(d, args.learning_check_s)
            last = rows[-1] if rows else {}
            curve = " ".join(f"{r['eval_success_rate']:.2f}" for r in rows)
            print(f"learning check on {d.type} (state variant, cpu preset): success by epoch {curve}; "
                  f"{last.get('env_steps', 0)} env steps in {last.get('wall_s', 0):.0f} s, "
                  f"{last.get('collect_steps_per_s', 0):.0f} env steps/s collecting, "
                  f"{last.get('updates_per_s', 0):.1f} updates/s")


if __name__ == "__main__":
    main()
