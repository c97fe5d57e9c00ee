"""Seconds per detector training step (16 images, forward, backward, optimiser step) for the cpu preset's model,
side by side in one process, alternating rounds, with the ratios between them:

- FPN 256, torchvision's ROI pooler, NCHW: the cpu preset before its 64-wide FPN (d20553d);
- FPN 64, torchvision's ROI pooler, NCHW: the cpu preset from d20553d until `perception.roi_align` (312a896);
- FPN 64 as `build_model` makes it now: `perception.roi_align`'s pooler (the same values, its CPU gradient
  a few matrix products instead of torchvision's one-threaded loop) and channels-last convolutions;
- and each extra FPN width of `--widths`, and each ResNet width of `--backbone-widths` (`backbone_width`: the
  stem's and first stage's channels, 64 in torchvision's ResNets), as `build_model` makes them;
- `--precision`: the preset's model as now, its forward autocast to bf16 (`detector.precision=bf16`: what the
  detector stage trains in with 'auto' on a CPU with AVX-512 BF16 or AMX), beside the same model in fp32.

    python benchmarks/detector_training.py [--widths 128] [--backbone-widths 32] [--precision] [--steps 3] [--rounds 3] [--threads 2]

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


def step_fn(model_cfg, train_cfg, device: torch.device, legacy: bool = False, precision: str = "fp32"):
    """One training step of a fresh model of ``model_cfg`` on a fixed random batch of train_cfg.batch_size;
    ``legacy``: with torchvision's ROI pooler and NCHW convolutions, as `build_model` made it before;
    ``precision``: the forward's dtype (`perception.detector_train.training_losses`, as training computes them)."""
    from torchvision.ops import MultiScaleRoIAlign

    from perception.detector_train import make_optimizer, training_losses
    from perception.frcnn import build_model

    model = build_model(replace(model_cfg, pretrained=False))
    if legacy:
        pool = model.roi_heads.box_roi_pool
        model.roi_heads.box_roi_pool = MultiScaleRoIAlign(pool.featmap_names, pool.output_size, pool.sampling_ratio)
        model = model.to(memory_format=torch.contiguous_format)
    model = model.to(device).train()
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
        loss = sum(training_losses(model, images, targets, device, precision).values())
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
    p.add_argument("--widths", type=int, nargs="*", default=[], help="more FPN widths, built as now")
    p.add_argument("--backbone-widths", type=int, nargs="*", default=[],
                   help="ResNet widths (stem and first stage; torchvision's: 64) at the preset's FPN width")
    p.add_argument("--precision", action="store_true", help="the preset's model with its forward in bf16 too")
    p.add_argument("--steps", type=int, default=3, help="timed steps per model and round")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as the detector stage trains
    cpu = torch.device("cpu")
    preset = DETECTOR_PRESETS["cpu"]
    width = preset.model.fpn_channels
    print(f"cpu preset: {preset.model.backbone} x{preset.model.input_scale} ({preset.model.internal_size_px} px), "
          f"FPN {width} wide, batch {preset.train.batch_size}, {args.threads} threads")
    variants = {"FPN 256, torchvision pooler, NCHW": (256, True),
                f"FPN {width}, torchvision pooler, NCHW": (width, True),
                f"FPN {width}, now": (width, False)}
    variants |= {f"FPN {w}, now": (w, False) for w in args.widths}
    models = {name: (replace(preset.model, fpn_channels=w), legacy, "fp32") for name, (w, legacy) in variants.items()}
    models |= {f"FPN {width}, ResNet width {b}": (replace(preset.model, backbone_width=b), False, "fp32")
               for b in args.backbone_widths}
    if args.precision:
        from perception.devices import native_bf16

        print(f"native bf16 on this CPU: {native_bf16(cpu)}")
        models[f"FPN {width}, now, bf16"] = (preset.model, False, "bf16")
    steps = {name: step_fn(model, preset.train, cpu, legacy=legacy, precision=prec)
             for name, (model, legacy, prec) in models.items()}
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, step in steps.items():
            times[name].append(time_steps(step, cpu, args.steps))
    med = {name: statistics.median(t) for name, t in times.items()}
    first, second = list(med)[:2]
    for name, t in med.items():
        runs = " ".join(f"{x:.2f}" for x in times[name])
        print(f"{name:38s} {t:.3f} s per step (rounds: {runs}); x{med[first] / t:.2f} against the first, "
              f"x{med[second] / t:.2f} against the second; 1,500 iterations: {1500 * t / 60:.1f} min")


if __name__ == "__main__":
    main()
