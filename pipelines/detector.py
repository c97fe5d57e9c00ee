"""`make detector`: finetune / train the Faster R-CNN cube detector, evaluate it with
pycocotools (overall and by visibility), and calibrate the simulated detector against it.

    python -m pipelines.detector --preset cpu [--weights FILE | --torchvision-coco] [--seed 0]

Writes to artifacts/<preset>/detector/: last.pt (resumable: written at every epoch end and every
--checkpoint-every-s seconds inside an epoch, 300 by default), last.prev.pt (the one it replaced),
train_log.csv, tb/ (TensorBoard), metrics.json, calibration.json (loadable by
SimulatedDetectorParams.from_json), detection_rate_vs_v.png, predictions.png. An interrupted run resumes
from last.pt where it stopped, mid-epoch included, and trains on to the same weights as an uninterrupted
one; a damaged last.pt is reported in one line and the run resumes from last.prev.pt. The stage itself is
perception.detector_stage.train_and_calibrate (its loop perception.detector_train.fit).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from perception.devices import DEVICE_CHOICES
from pipelines.common import PRESETS, detector_stage


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dataset", type=Path, default=None, help="dataset folder (default artifacts/<preset>/dataset)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default artifacts/<preset>/detector)")
    p.add_argument("--backbone", default=None, help="override the preset's backbone")
    p.add_argument("--input-scale", type=int, default=None,
                   help="override the preset's internal image scale: 64 px x N inside the network (cpu preset: 2)")
    p.add_argument("--fpn-channels", type=int, default=None,
                   help="override the preset's FPN width (channels of the FPN maps, RPN head and ROI features)")
    p.add_argument("--weights", type=Path, default=None,
                   help="local init weights: torchvision .pth (COCO detection or ImageNet) or detectron2 .pkl")
    p.add_argument("--torchvision-coco", action="store_true",
                   help="init from torchvision's COCO Faster R-CNN ResNet-50 FPN (downloads; needs internet)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--checkpoint-every-s", type=float, default=None,
                   help="seconds between mid-epoch checkpoints (default: the preset's, 300); 0: every iteration")
    p.add_argument("--snapshot-every", type=int, default=None, metavar="ITERS",
                   help="keep the weights every ITERS iterations in snapshots/ (default none), for AP and the "
                        "detection rate against iterations: benchmarks/detector_schedule.py")
    p.add_argument("--score-threshold", type=float, default=None)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval-only", action="store_true", help="skip training: evaluate last.pt")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                   help="where training and evaluation compute (auto: CUDA when torch sees a GPU)")
    args = p.parse_args(argv)
    return detector_stage(args.preset, seed=args.seed, dataset_root=args.dataset, out=args.out, threads=args.threads,
                          weights=args.weights, torchvision_coco=args.torchvision_coco, backbone=args.backbone,
                          input_scale=args.input_scale, fpn_channels=args.fpn_channels, epochs=args.epochs, checkpoint_every_s=args.checkpoint_every_s,
                          snapshot_every=args.snapshot_every,
                          score_threshold=args.score_threshold, eval_only=args.eval_only,
                          device=args.device)


if __name__ == "__main__":
    sys.exit(main())
