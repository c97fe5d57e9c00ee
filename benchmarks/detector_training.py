"""Seconds per detector training step (16 images, forward, backward, optimiser step) for the cpu preset's model
at several FPN widths, side by side in one process, alternating rounds, with the ratio to torchvision's 256-wide
FPN (the preset before `fpn_channels`). The FPN, the RPN head and the ROI features the box head reads all have
this width; at 128 px their 3x3 convs on the stride-4 map cost more than the ResNet-18 under them.

    python benchmarks/detector_training.py [--widths 256 128 64] [--steps 3] [--rounds 3] [--threads 2]

The models are randomly initialised (the weights do not change the time); the inputs are random 64x64 images
with one box each, as in `benchmarks/devices.py`, which times the same step on CPU and CUDA.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np
import torch


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def step_fn(model_cfg, train_cfg, device: torch.device):
    """One training step of a fresh model of ``model_cfg`` on a fixed random batch of train_cfg.batch_size."""
    from perception.detector_train import make_optimizer
    from perception.frcnn import build_model

    model = build_model(replace(model_cfg, pretrained=False)).to(device).train()
    opt = make_optimizer(model, train_cfg)
    rng = np.random.default_rng(0)
    n = train_cfg.batch_size
    size = model_cfg.image_size_px
    images = [torch.as_tensor(rng.uniform(0, 1, (3, size, size)), dtype=torch.float32, device=device) for _ in range(n)]
    targets = []
    for _ in range(n):
        x, y = rng.uniform(8, size - 24, 2)
        targets.append({"boxes": torch.tensor([[x, y, x + 12, y + 12]], dtype=torch.float32, device=device),
                        "labels": torch.ones(1, dtype=torch.int64, device=device)})

    def step():
        loss = sum(model(images, targets).values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def time_steps(step, device: torch.device, steps: int) -> float:
    """Seconds per call of ``step``, after one warm-up call."""
    step()
    sync(device)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    sync(device)
    return (time.perf_counter() - t) / steps


def main() -> None:
    from perception.detector_stage import DETECTOR_PRESETS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--widths", type=int, nargs="+", default=[256, 128, 64], help="FPN widths; the first is the baseline")
    p.add_argument("--steps", type=int, default=3, help="timed steps per model and round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as the detector stage trains
    cpu = torch.device("cpu")
    preset = DETECTOR_PRESETS["cpu"]
    print(f"cpu preset: {preset.model.backbone} x{preset.model.input_scale} ({preset.model.internal_size_px} px), "
          f"FPN {preset.model.fpn_channels} wide, batch {preset.train.batch_size}, {args.threads} threads")
    steps = {w: step_fn(replace(preset.model, fpn_channels=w), preset.train, cpu) for w in args.widths}
    times: dict[int, list[float]] = {w: [] for w in args.widths}
    for _ in range(args.rounds):
        for w, step in steps.items():
            times[w].append(time_steps(step, cpu, args.steps))
    base = statistics.median(times[args.widths[0]])
    for w in args.widths:
        med = statistics.median(times[w])
        runs = " ".join(f"{t:.2f}" for t in times[w])
        print(f"FPN {w:4d}: {med:.2f} s per step (rounds: {runs}); x{base / med:.2f} against FPN {args.widths[0]}; "
              f"1,500 iterations: {1500 * med / 60:.1f} min")


if __name__ == "__main__":
    main()
