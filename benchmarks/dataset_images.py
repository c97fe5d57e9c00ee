"""Dataset rendering speed: images/s with 1 and 2 worker processes, side by side in one run,
and the projected time for the 10k-image dataset (target: at most 5 minutes here).

    python benchmarks/dataset_images.py [--images 400]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from data.generate import DatasetConfig, generate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--images", type=int, default=400)
    args = p.parse_args()
    cfg = replace(DatasetConfig(), n_train=args.images, n_val=0)
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            generate(cfg, Path(d), workers=workers)
            rates[workers] = args.images / (time.perf_counter() - t)
        print(f"{workers} worker(s): {rates[workers]:6.1f} images/s (process start-up included)")
    print(f"ratio 2 / 1 workers: {rates[2] / rates[1]:.2f}")
    print(f"projected 10,000 images with 2 workers: {10_000 / rates[2] / 60:.1f} min (target <= 5 min)")


if __name__ == "__main__":
    main()
