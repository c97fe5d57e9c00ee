"""`make dataset`: render the detector's amodal COCO dataset, resumably, on both cores.

    python -m pipelines.dataset --preset cpu [--seed 0] [--out DIR] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from data.generate import DATASET_PRESETS, DatasetError, build_dataset
from pipelines.common import PRESETS, artifacts_dir, progress


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="dataset folder (default artifacts/<preset>/dataset)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--n-train", type=int, default=None)
    p.add_argument("--n-val", type=int, default=None)
    p.add_argument("--gallery", type=Path, default=None, help="gallery PNG (default <out>/gallery.png)")
    args = p.parse_args(argv)
    cfg = replace(DATASET_PRESETS[args.preset], seed=args.seed)
    if args.n_train is not None or args.n_val is not None:
        try:
            cfg = replace(cfg, n_train=args.n_train if args.n_train is not None else cfg.n_train,
                          n_val=args.n_val if args.n_val is not None else cfg.n_val)
        except DatasetError as e:
            print(f"error: {e} (--n-train / --n-val)", file=sys.stderr)
            return 2
    root = args.out or artifacts_dir(args.preset) / "dataset"
    try:
        build_dataset(cfg, root, preset=args.preset, workers=args.workers, gallery_path=args.gallery,
                      progress=lambda total, done: progress(total, "rendering", initial=done))
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
