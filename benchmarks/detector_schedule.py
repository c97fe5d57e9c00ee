"""AP and the in-loop detection rate of the detector against training iterations: every snapshot of a
`make detector` run (``--snapshot-every ITERS``, kept in <run>/snapshots/) and its final last.pt, on the same
val images, with the iteration, the training minutes it had reached and the ratios to the final checkpoint
(`perception.detector_stage.evaluate_snapshots`). What the detector's schedule can be cut to while AP50
(v >= 0.3) stays >= 0.99.

    make detector PRESET=cpu ARGS="--snapshot-every 250"
    make bench-detector-schedule ARGS="--run artifacts/cpu/detector [--val-images 2000] [--csv FILE]"

An early snapshot of a cosine schedule still had a high learning rate, so a run that ends there (with its
own cosine) should do about as well or better; the schedule chosen from the table is confirmed by training it.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path

import torch

from data.generate import open_dataset
from data.io import REPO, write_text
from perception.coco_data import CocoCubeDataset
from perception.detector_stage import LIFT_PLANE_ABOVE_TABLE_M, evaluate_snapshots, table_top_z
from perception.detector_train import CHECKPOINT_NAME, SNAPSHOT_DIR
from perception.frcnn import DetectorModelConfig, load_checkpoint


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, default=Path("artifacts/cpu/detector"), help="a `make detector` run folder")
    p.add_argument("--dataset", type=Path, default=None, help="its dataset (default: the one its last.pt names)")
    p.add_argument("--val-images", type=int, default=None, help="the first N val images (default all)")
    p.add_argument("--score-threshold", type=float, default=None, help="default: the run's (metrics.json), else 0.9")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--csv", type=Path, default=None, help="also write the table here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)

    final = args.run / CHECKPOINT_NAME
    if not final.exists():
        raise SystemExit(f"error: no {final}; train it with `make detector ARGS=\"--snapshot-every 250\"`")
    snaps = sorted((args.run / SNAPSHOT_DIR).glob("iter*.pt"))
    if not snaps:
        print(f"warning: {args.run / SNAPSHOT_DIR} holds no snapshots (train with --snapshot-every ITERS); "
              "only the final checkpoint is measured")
    ck = load_checkpoint(final)
    dataset = args.dataset or REPO / ck["run_info"]["dataset"]
    manifest = open_dataset(dataset, image_size_px=DetectorModelConfig.from_dict(ck["model_config"]).image_size_px)
    metrics = args.run / "metrics.json"
    threshold = (args.score_threshold if args.score_threshold is not None else
                 json.loads(metrics.read_text())["score_threshold"] if metrics.exists() else 0.9)
    n_val = len(CocoCubeDataset(dataset, "val"))
    val = CocoCubeDataset(dataset, "val", indices=list(range(min(args.val_images or n_val, n_val))))
    print(f"{args.run}: {len(snaps)} snapshots + {final.name}, {len(val)} val images, score threshold {threshold}")
    rows = evaluate_snapshots(args.run, val, threshold, table_top_z(manifest) + LIFT_PLANE_ABOVE_TABLE_M)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()} for r in rows)
    print(buf.getvalue(), end="")
    if args.csv:
        write_text(args.csv, buf.getvalue())


if __name__ == "__main__":
    main()
