"""`make detector`: finetune / train the Faster R-CNN cube detector, evaluate it with
pycocotools (overall and by visibility), and calibrate the simulated detector against it.

    python -m pipelines.detector --preset cpu [--weights FILE | --torchvision-coco] [--seed 0]
                                 [--set detector.FIELD=VALUE]

Writes to artifacts/<preset>/detector/: last.pt (resumable: written at every epoch end and every
--checkpoint-every-s seconds inside an epoch, 300 by default), last.prev.pt (the one it replaced),
train_log.csv, tb/ (TensorBoard), metrics.json, calibration.json (loadable by
SimulatedDetectorParams.from_json), detection_rate_vs_v.png, predictions.png. An interrupted run resumes
from last.pt where it stopped, mid-epoch included, and trains on to the same weights as an uninterrupted
one; a damaged last.pt is reported in one line and the run resumes from last.prev.pt. The stage itself is
perception.detector_stage.train_and_calibrate (its loop perception.detector_train.fit).

Every number of the model and its training is ``--set detector.FIELD=VALUE`` (`make show-preset` lists them);
--seed, --backbone, --backbone-width, --input-scale, --fpn-channels, --epochs, --checkpoint-every-s, --snapshot-every
and --score-threshold are short for detector.seed, .backbone, .backbone_width, .input_scale, .fpn_channels, .epochs,
.checkpoint_every_s, .snapshot_every_iters and .score_threshold (the --set ones apply after them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from control.experiments.registry import Flag
from perception.devices import DEVICE_CHOICES
from pipelines.common import PRESETS, add_settings_argument, detector_stage

#: flag -> the detector field it is short for (--set detector.FIELD=VALUE)
FLAGS = {"--seed": "seed", "--backbone": "backbone", "--backbone-width": "backbone_width",
         "--input-scale": "input_scale", "--fpn-channels": "fpn_channels", "--epochs": "epochs",
         "--checkpoint-every-s": "checkpoint_every_s", "--snapshot-every": "snapshot_every_iters",
         "--score-threshold": "score_threshold"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dataset", type=Path, default=None, help="dataset folder (default artifacts/<preset>/dataset)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default artifacts/<preset>/detector)")
    p.add_argument("--backbone", default=None, help="override the preset's backbone")
    p.add_argument("--backbone-width", type=int, default=None,
                   help="override the ResNet's width: channels of its stem and first stage (torchvision's: 64)")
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
    add_settings_argument(p, "detector.FIELD: the model's and its training's fields, the score threshold")
    args = p.parse_args(argv)
    flags = [Flag(flag, f"detector.{name}", value) for flag, name in FLAGS.items()
             if (value := getattr(args, flag[2:].replace("-", "_"))) is not None]
    return detector_stage(args.preset, settings=args.settings, flags=flags, dataset_root=args.dataset, out=args.out,
                          threads=args.threads, weights=args.weights, torchvision_coco=args.torchvision_coco,
                          eval_only=args.eval_only, device=args.device)


if __name__ == "__main__":
    sys.exit(main())
