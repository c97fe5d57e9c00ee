"""The whole chain at one preset: dataset -> detector -> rl -> eval-real-detector (+ Fig. 2, Table 1).

    python -m pipelines.pipeline --preset cpu [--variant cam-active-abstr] [--seed 0]   # `make pipeline`
    python -m pipelines.pipeline --preset smoke --check                                  # `make smoke`

Every stage resumes or skips what is done, so rerunning after an interruption continues. ``--check``
then verifies that each stage's products exist and are well-formed (CI runs it on the smoke preset).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from pipelines.common import PRESETS, artifacts_dir


class ProductError(RuntimeError):
    """A stage's product is missing or malformed."""


def check_products(preset: str, variant: str, seed: int) -> list[str]:
    """What each stage must have left, loaded the way the next stage loads it. Returns the checked paths."""
    from PIL import Image
    from pycocotools.coco import COCO

    from control.agents.train import load_checkpoint as load_rl_checkpoint
    from data.generate import open_dataset
    from perception.detector import SimulatedDetectorParams
    from perception.frcnn import FasterRCNNDetector
    from pipelines.detector import PRESET_CONFIGS as DETECTOR_PRESETS
    from pipelines.rl import VARIANTS, stage_dir

    root = artifacts_dir(preset)
    checked = []

    def need(path: Path) -> Path:
        if not path.exists() or path.stat().st_size == 0:
            raise ProductError(f"missing or empty: {path}")
        checked.append(str(path))
        return path

    ds = artifacts_dir(DETECTOR_PRESETS[preset].dataset_preset) / "dataset"
    manifest = open_dataset(ds)
    for split in ("train", "val"):
        coco = COCO(str(need(ds / "annotations" / f"instances_{split}.json")))
        n = manifest["splits"][split]["images"]
        if len(coco.imgs) != n or n == 0:
            raise ProductError(f"{split}.json lists {len(coco.imgs)} images, the manifest {n}")
        first = coco.imgs[min(coco.imgs)]
        if Image.open(need(ds / "images" / first["file_name"])).size != (first["width"], first["height"]):
            raise ProductError(f"{first['file_name']}: size differs from its COCO record")
    det = root / "detector"
    FasterRCNNDetector.from_checkpoint(need(det / "last.pt"))
    metrics = json.loads(need(det / "metrics.json").read_text())
    if not 0 <= metrics["coco"]["overall"]["AP"] <= 1:
        raise ProductError(f"detector AP out of range: {metrics['coco']['overall']}")
    SimulatedDetectorParams.from_json(need(det / "calibration.json"))
    for stage in VARIANTS[variant][1]:
        d = stage_dir(preset, variant, seed, stage.name)
        ck = load_rl_checkpoint(need(d / "checkpoint.pt"))
        rows = list(csv.DictReader(need(d / "progress.csv").open()))
        if len(rows) != ck["epoch"] or not rows or not 0 <= float(rows[-1]["eval_success_rate"]) <= 1:
            raise ProductError(f"{d}/progress.csv has {len(rows)} rows for {ck['epoch']} checkpointed epochs")
        json.loads(need(d / "config.json").read_text())
    ev = root / "eval" / variant / f"seed{seed}"
    result = json.loads(need(ev / "eval.json").read_text())
    for mode in ("real", "simulated"):
        r = result["results"][mode]
        if len(r["episodes"]) != r["summary"]["episodes"] or not 0 <= r["summary"]["success_rate"] <= 1:
            raise ProductError(f"{ev}/eval.json: malformed {mode} results")
    gif = Image.open(need(ev / "episode000_real.gif"))
    if getattr(gif, "n_frames", 1) < 2:
        raise ProductError(f"{ev}/episode000_real.gif has one frame")
    table = need(root / "paper" / "table1.md").read_text()
    if table.count("\n|") < 3:
        raise ProductError(f"{root / 'paper' / 'table1.md'} has no rows")
    if Image.open(need(root / "paper" / "fig2.png")).size[0] < 100:
        raise ProductError("fig2.png is not a figure")
    need(root / "paper" / "fig2_curves.csv")
    return checked


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--variant", default="cam-active-abstr")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--check", action="store_true", help="verify every stage's products at the end")
    args = p.parse_args(argv)
    from pipelines import dataset, detector, paper
    from pipelines.detector import PRESET_CONFIGS as DETECTOR_PRESETS

    t0 = time.time()
    stamp = lambda name: print(f"\n########## {name} ({args.preset} preset, {(time.time() - t0) / 60:.1f} min)", flush=True)
    stamp("1/4 dataset")
    rc = dataset.main(["--preset", DETECTOR_PRESETS[args.preset].dataset_preset])
    if rc:
        return rc
    stamp("2/4 detector")
    det = artifacts_dir(args.preset) / "detector"
    if (det / "metrics.json").exists() and (det / "metrics.json").stat().st_mtime >= (det / "last.pt").stat().st_mtime:
        print(f"detector already trained and evaluated ({det}); skipping")
    else:
        rc = detector.main(["--preset", args.preset])
        if rc:
            return rc
    stamp("3/4 rl + 4/4 eval-real-detector")
    rc = paper.run(args.preset, [args.variant], [args.seed])
    if rc:
        return rc
    stamp("done")
    if args.check:
        try:
            checked = check_products(args.preset, args.variant, args.seed)
        except Exception as e:  # any failure to load a product is a failed check
            print(f"error: product check failed: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        print(f"checked {len(checked)} products of the {args.preset} pipeline: all present and well-formed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
