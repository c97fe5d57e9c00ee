"""`make dataset`: render the detector's amodal COCO dataset, resumably, on both cores.

    python -m pipelines.dataset --preset cpu [--seed 0] [--out DIR] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from data.generate import DatasetConfig, DatasetError, check_existing, finalize, generate, is_done, load_records
from data.io import run_info, write_bytes
from pipelines.common import PRESETS, artifacts_dir, progress

PRESET_CONFIGS = {
    "smoke": DatasetConfig(n_train=48, n_val=16),
    "cpu": DatasetConfig(n_train=8000, n_val=2000),
    "paper": DatasetConfig(n_train=8000, n_val=2000),
}


def validate_with_pycocotools(root: Path) -> dict:
    """Load both splits with pycocotools; check every file is there and every box is sane."""
    from pycocotools.coco import COCO
    import contextlib
    import io

    out = {}
    for split in ("train", "val"):
        with contextlib.redirect_stdout(io.StringIO()):
            coco = COCO(str(root / "annotations" / f"instances_{split}.json"))
        for img in coco.dataset["images"]:
            if not (root / "images" / img["file_name"]).exists():
                raise DatasetError(f"{root}: image {img['file_name']} is listed but missing; rerun `make dataset`")
        for ann in coco.dataset["annotations"]:
            x, y, w, h = ann["bbox"]
            if w <= 0 or h <= 0:
                raise DatasetError(f"{root}: annotation {ann['id']} has an empty box")
        out[split] = {"images": len(coco.getImgIds()), "annotations": len(coco.getAnnIds())}
    return out


def gallery(root: Path, out: Path, n: int = 24, seed: int = 0) -> None:
    """Sample val images (positives and negatives) with their amodal box and v."""
    import cv2

    coco = json.loads((root / "annotations" / "instances_val.json").read_text())
    by_image = {a["image_id"]: a for a in coco["annotations"]}
    images = coco["images"]
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(images), size=min(n, len(images)), replace=False)
    tiles = []
    for k in sorted(pick, key=lambda k: images[k]["visible_fraction"]):
        info = images[k]
        img = cv2.imread(str(root / "images" / info["file_name"]))
        big = cv2.resize(img, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
        ann = by_image.get(info["id"])
        if ann is not None:
            x, y, w, h = (np.array(ann["bbox"]) * 3).astype(int)
            cv2.rectangle(big, (x, y), (x + w - 1, y + h - 1), (0, 255, 0), 1)
        label = f"v={info['visible_fraction']:.2f}" + ("" if ann else " neg")
        strip = np.zeros((16, big.shape[1], 3), np.uint8)
        cv2.putText(strip, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([strip, big], axis=0))
    cols = 8
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.concatenate(tiles[i : i + cols], axis=1) for i in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", sheet)
    write_bytes(out, buf.tobytes())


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
    cfg = replace(PRESET_CONFIGS[args.preset], seed=args.seed)
    if args.n_train is not None or args.n_val is not None:
        try:
            cfg = replace(cfg, n_train=args.n_train if args.n_train is not None else cfg.n_train,
                          n_val=args.n_val if args.n_val is not None else cfg.n_val)
        except DatasetError as e:
            print(f"error: {e} (--n-train / --n-val)", file=sys.stderr)
            return 2
    root = args.out or artifacts_dir(args.preset) / "dataset"
    root.mkdir(parents=True, exist_ok=True)
    try:
        check_existing(cfg, root)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    done_before = sum(is_done(root, i) for i in range(cfg.n_images))
    print(f"dataset: {cfg.n_train} train + {cfg.n_val} val images, seed {cfg.seed} -> {root}"
          + (f" (resuming: {done_before} already done)" if done_before else ""))
    t0 = time.perf_counter()
    with progress(cfg.n_images, "rendering", initial=done_before) as bar:
        rendered = generate(cfg, root, workers=args.workers, progress=bar.update)
    seconds = time.perf_counter() - t0
    info = run_info(description="occluded-push amodal cube dataset", seed=cfg.seed, preset=args.preset,
                    command="python -m pipelines.dataset " + " ".join(sys.argv[1:] if argv is None else argv))
    info.pop("command")  # bytes must not depend on how the command was spelled
    finalize(cfg, root, info)
    counts = validate_with_pycocotools(root)
    gallery(root, args.gallery or root / "gallery.png", seed=cfg.seed)
    stats = {"rendered_now": len(rendered), "seconds": round(seconds, 1),
             "images_per_s": round(len(rendered) / seconds, 1) if rendered else None, "splits": counts}
    records = load_records(root, range(cfg.n_train, cfg.n_images))
    negatives = sum(r["annotation"] is None for r in records)
    print(json.dumps({**stats, "val_negatives": negatives}, indent=1))
    print(f"done: {root}/annotations/instances_{{train,val}}.json, gallery {args.gallery or root / 'gallery.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
