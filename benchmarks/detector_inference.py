"""Detector inference time per 64x64 image (batch 1, as in the env loop) for the preset
models side by side: the default (cpu) detector and the paper's ResNet-101 FPN.

    python benchmarks/detector_inference.py [--checkpoint artifacts/cpu/detector/last.pt] [--images 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from perception.detector_stage import DETECTOR_PRESETS
from perception.frcnn import FasterRCNNDetector, build_model


def time_model(det: FasterRCNNDetector, images: np.ndarray) -> float:
    det.predict(images[0])  # warm-up
    t = time.perf_counter()
    for im in images:
        det.predict(im)
    return 1e3 * (time.perf_counter() - t) / len(images)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="a trained cpu-preset detector (else random weights)")
    p.add_argument("--images", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    images = np.random.default_rng(0).integers(0, 255, (args.images, 64, 64, 3), dtype=np.uint8)
    results = {}
    for name in ("cpu", "paper"):
        cfg = DETECTOR_PRESETS[name].model
        if name == "cpu" and args.checkpoint:
            det = FasterRCNNDetector.from_checkpoint(args.checkpoint)
        else:
            det = FasterRCNNDetector(build_model(cfg), cfg)
        results[name] = time_model(det, images)
        print(f"{name:6s} {cfg.backbone:10s} x{cfg.input_scale} ({cfg.internal_size_px} px): {results[name]:7.1f} ms/image")
    print(f"paper / cpu: {results['paper'] / results['cpu']:.2f}x")


if __name__ == "__main__":
    main()
