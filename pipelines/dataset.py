"""`make dataset`: render the detector's amodal COCO dataset, resumably, on both cores.

    python -m pipelines.dataset --preset cpu [--seed 0] [--out DIR] [--workers 2] [--set dataset.FIELD=VALUE]

Every number of the dataset is ``--set dataset.FIELD=VALUE`` (``dataset.world.FIELD`` for the scenes; `make
show-preset` lists them); --seed, --n-train and --n-val are short for dataset.seed, .n_train and .n_val (the --set
ones apply after them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.registry import Flag, SettingError, preset
from data.generate import DatasetError, build_dataset
from pipelines.common import PRESETS, add_settings_argument, artifacts_dir, progress


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="dataset folder (default artifacts/<preset>/dataset)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--n-train", type=int, default=None)
    p.add_argument("--n-val", type=int, default=None)
    p.add_argument("--gallery", type=Path, default=None, help="gallery PNG (default <out>/gallery.png)")
    add_settings_argument(p, "dataset.FIELD, dataset.world.FIELD")
    args = p.parse_args(argv)
    flags = [Flag(flag, f"dataset.{name}", value) for flag, name, value in (
        ("--seed", "seed", args.seed), ("--n-train", "n_train", args.n_train), ("--n-val", "n_val", args.n_val))
        if value is not None]
    try:
        cfg = preset(args.preset, args.settings, flags=flags, stages=("dataset",)).dataset
    except SettingError as e:
        print(f"error: {e}", file=sys.stderr)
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
