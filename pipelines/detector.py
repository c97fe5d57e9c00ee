"""`make detector`: finetune / train the Faster R-CNN cube detector, evaluate it with
pycocotools (overall and by visibility), and calibrate the simulated detector against it.

    python -m pipelines.detector --preset cpu [--weights FILE | --torchvision-coco] [--seed 0]

Writes to artifacts/<preset>/detector/: last.pt (resumable: written at every epoch end and every
--checkpoint-every-s seconds inside an epoch, 300 by default), last.prev.pt (the one it replaced),
train_log.csv, tb/ (TensorBoard), metrics.json, calibration.json (loadable by
SimulatedDetectorParams.from_json), detection_rate_vs_v.png, predictions.png. An interrupted run resumes
from last.pt where it stopped, mid-epoch included, and trains on to the same weights as an uninterrupted
one; a damaged last.pt is reported in one line and the run resumes from last.prev.pt. The loop itself is
perception.detector_train.fit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from data.generate import DatasetError, open_dataset
from data.io import replace_atomically, repo_relative, run_info, save_torch, write_bytes, write_json
from perception.coco_data import CocoCubeDataset
from perception.detector_train import (
    VISIBILITY_BINS, NonFiniteLossError, TrainConfig, calibrate, coco_ap, fit, iterations_per_epoch, latest_checkpoint,
    per_image_outcomes, predict, rate_by_visibility,
)
from perception.frcnn import (
    DetectorModelConfig, WeightsError, build_model, detectron2_model_config, is_detectron2_file, load_pretrained,
    read_weights_file, torchvision_coco_resnet50_state,
)
from pipelines.common import PRESETS, artifacts_dir, progress

#: Lifting plane: the env's default (cube mid-height above the table top), see control.envs.
LIFT_PLANE_ABOVE_TABLE_M = 0.03


@dataclass(frozen=True)
class DetectorPreset:
    model: DetectorModelConfig
    train: TrainConfig
    score_threshold: float
    dataset_preset: str


LEAN = dict(box_batch_size_per_image=32, rpn_post_nms_top_n_train=100)
PRESET_CONFIGS = {
    "smoke": DetectorPreset(
        DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=128, **LEAN),
        TrainConfig(epochs=2, batch_size=8, iters_per_epoch=3, warmup_iters=2),
        score_threshold=0.5, dataset_preset="smoke"),
    # The strongest this 2-core machine trains in under an hour: ResNet-18 FPN from scratch at
    # 2x (128 px), a narrow box head, AdamW + cosine (9 images/s measured here).
    "cpu": DetectorPreset(
        DetectorModelConfig(backbone="resnet18", input_scale=2, box_head_dim=256, **LEAN),
        TrainConfig(epochs=3, batch_size=16, lr=1e-3, warmup_iters=200),
        score_threshold=0.9, dataset_preset="cpu"),
    # The paper: ResNet-101 FPN, COCO init, 64 px upscaled x4, anchors 4/8/16 px at 64 px (and two
    # larger levels for the FPN's 5 maps), 5 epochs heads-only at 1e-3 then all layers to epoch 10
    # at 1e-4, 100 steps of 16 images per epoch, flips; detection threshold 0.98.
    "paper": DetectorPreset(
        DetectorModelConfig(backbone="resnet101", input_scale=4, pretrained=True, trainable_backbone_layers=5),
        TrainConfig(epochs=10, batch_size=16, optimizer="sgd", lr=1e-3, schedule="step", heads_only_epochs=5,
                    lr_after_heads=1e-4, iters_per_epoch=100, warmup_iters=100),
        score_threshold=0.98, dataset_preset="paper"),
}


def save_checkpoint(path: Path, state: dict) -> None:
    save_torch(path, state)


def init_weights(model, args, model_cfg: DetectorModelConfig) -> dict | None:
    if args.weights:
        return load_pretrained(model, read_weights_file(args.weights), source=str(args.weights))
    if args.torchvision_coco:
        if model_cfg.backbone != "resnet50":
            raise WeightsError("--torchvision-coco gives ResNet-50 FPN weights: use it with --backbone resnet50")
        return load_pretrained(model, torchvision_coco_resnet50_state(), source="torchvision COCO_V1")
    return None


def evaluate_and_calibrate(model, model_cfg, val: CocoCubeDataset, coco_val: dict, threshold: float,
                           lift_plane_z: float, out: Path) -> dict:
    t0 = time.perf_counter()
    with progress(len(val), "evaluating", unit="img") as bar:
        preds = predict(model, val, on_batch=bar.update)
    ms_per_image = 1e3 * (time.perf_counter() - t0) / max(len(val), 1)
    ann_v = {a["image_id"]: a["visible_fraction"] for a in coco_val["annotations"]}
    metrics = {"overall": coco_ap(coco_val, preds)}
    for lo, hi in VISIBILITY_BINS:
        ids = [i for i, v in ann_v.items() if lo <= v < hi]
        metrics[f"v_{lo:.1f}_{min(hi, 1.0):.1f}"] = coco_ap(coco_val, preds, ids) if ids else None
    ids = [i for i, v in ann_v.items() if v >= 0.3]
    metrics["v_at_least_0.3"] = coco_ap(coco_val, preds, ids) if ids else None
    outcomes = per_image_outcomes(coco_val, preds, threshold, lift_plane_z)
    table = rate_by_visibility(outcomes)
    negatives = [p for p in preds if p["image_id"] not in ann_v]
    fp_neg = float(np.mean([len(p["scores"]) > 0 and p["scores"][0] >= threshold for p in negatives])) if negatives else None
    lifts = [o["lift_error_m"] for o in outcomes if o["detected"] and o["lift_error_m"] is not None]
    params = calibrate(outcomes, threshold, min_per_bin=min(5, max(1, len(outcomes) // 50)), source=f"calibrated on {len(outcomes)} val images with the cube in view")
    params.to_json(out / "calibration.json")
    result = {
        "coco": metrics, "score_threshold": threshold, "detection_vs_visibility": table,
        "fires_on_negatives_rate": fp_neg, "inference_ms_per_image": round(ms_per_image, 1),
        "lift_error_m_detected": {"median": float(np.median(lifts)) if lifts else None, "n": len(lifts)},
        "calibration": {"p_v": params.detection_probability.v, "p": params.detection_probability.y,
                        "sigma_v": params.box_sigma_px.v, "sigma_px": params.box_sigma_px.y},
    }
    plot_detection_rate(table, params, out / "detection_rate_vs_v.png")
    plot_predictions(val, preds, coco_val, threshold, out / "predictions.png")
    return result


def plot_detection_rate(table: list[dict], params, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from perception.detector import paper_detection_curve

    v = np.linspace(0, 1, 201)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    xs = [(r["v_low"] + r["v_high"]) / 2 for r in table if r["detection_rate"] is not None]
    ys = [r["detection_rate"] for r in table if r["detection_rate"] is not None]
    ns = [r["n"] for r in table if r["detection_rate"] is not None]
    ax.plot(v, paper_detection_curve()(v), "k--", label="paper p(v) = min(4.6v, 0.1v+0.9)")
    ax.plot(v, params.detection_probability(v), "C1-", label="fitted p(v)")
    ax.scatter(xs, ys, s=[max(8, n / 4) for n in ns], c="C0", label="measured (val), size ~ n", zorder=3)
    ax.set_xlabel("visible fraction v")
    ax.set_ylabel("detection rate")
    ax.set_ylim(-0.02, 1.05)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def plot_predictions(val: CocoCubeDataset, preds: list[dict], coco_val: dict, threshold: float, path: Path,
                     n_per_row: int = 8) -> None:
    """Like the paper's Fig. 3: ground-truth amodal boxes (top) and predictions with scores
    (bottom) on val images ordered by visibility, heavily occluded ones included."""
    import cv2

    ann = {a["image_id"]: a for a in coco_val["annotations"]}
    by_id = {p["image_id"]: p for p in preds}
    index = {im["id"]: k for k, im in enumerate(val.images)}
    chosen = []
    for lo, hi in ((0.1, 0.3), (0.3, 0.6), (0.6, 0.9), (0.9, 1.01)):
        ids = sorted(i for i, a in ann.items() if lo <= a["visible_fraction"] < hi)
        chosen += ids[:2]
    s = 3
    top, bottom = [], []
    for i in chosen[:n_per_row]:
        img = cv2.cvtColor(val.load_image(index[i]), cv2.COLOR_RGB2BGR)
        big = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
        gt, pr = big.copy(), big.copy()
        x, y, w, h = (np.array(ann[i]["bbox"]) * s).astype(int)
        cv2.rectangle(gt, (x, y), (x + w - 1, y + h - 1), (0, 255, 0), 1)
        cv2.putText(gt, f"v={ann[i]['visible_fraction']:.2f}", (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        p = by_id[i]
        if len(p["scores"]):
            b = (p["boxes"][0] * s).astype(int)
            color = (255, 255, 0) if p["scores"][0] >= threshold else (128, 128, 128)
            cv2.rectangle(pr, (b[0], b[1]), (b[2] - 1, b[3] - 1), color, 1)
            cv2.putText(pr, f"{p['scores'][0]:.2f}", (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        top.append(gt)
        bottom.append(pr)
    sheet = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    ok, buf = cv2.imencode(".png", sheet)
    write_bytes(path, buf.tobytes())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dataset", type=Path, default=None, help="dataset folder (default artifacts/<preset>/dataset)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default artifacts/<preset>/detector)")
    p.add_argument("--backbone", default=None, help="override the preset's backbone")
    p.add_argument("--weights", type=Path, default=None,
                   help="local init weights: torchvision .pth (COCO detection or ImageNet) or detectron2 .pkl")
    p.add_argument("--torchvision-coco", action="store_true",
                   help="init from torchvision's COCO Faster R-CNN ResNet-50 FPN (downloads; needs internet)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--checkpoint-every-s", type=float, default=None,
                   help="seconds between mid-epoch checkpoints (default: the preset's, 300); 0: every iteration")
    p.add_argument("--score-threshold", type=float, default=None)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval-only", action="store_true", help="skip training: evaluate last.pt")
    args = p.parse_args(argv)

    preset = PRESET_CONFIGS[args.preset]
    model_cfg, train_cfg = preset.model, replace(preset.train, seed=args.seed)
    if args.backbone:
        try:
            model_cfg = replace(model_cfg, backbone=args.backbone)
        except ValueError as e:
            print(f"error: --backbone: {e}", file=sys.stderr)
            return 2
    pretrained = bool(args.weights or args.torchvision_coco)
    if pretrained:
        # torchvision's 1024-wide box head, so a COCO detection file fills it too
        model_cfg = replace(model_cfg, box_head_dim=1024)
    if pretrained != model_cfg.pretrained:
        model_cfg = replace(model_cfg, pretrained=pretrained)
        if not pretrained:
            train_cfg = replace(train_cfg, heads_only_epochs=0)
    if args.preset == "paper" and not pretrained:
        print("warning: the paper preset's init is a COCO-pretrained ResNet-101 FPN; without --weights it trains "
              "from scratch (see README, 'Detector weights')", file=sys.stderr)
    if args.weights and is_detectron2_file(args.weights):
        model_cfg = detectron2_model_config(model_cfg)
    for flag, field, value in (("--epochs", "epochs", args.epochs),
                               ("--checkpoint-every-s", "checkpoint_every_s", args.checkpoint_every_s)):
        if value is not None:
            try:
                train_cfg = replace(train_cfg, **{field: value})
            except ValueError as e:
                print(f"error: {flag} {value}: {e}", file=sys.stderr)
                return 2
    threshold = args.score_threshold if args.score_threshold is not None else preset.score_threshold
    torch.set_num_threads(args.threads)
    # denormal floats appear as the weights train and slow CPU kernels (measured ~25% here)
    torch.set_flush_denormal(True)
    torch.manual_seed(args.seed)

    dataset_root = args.dataset or artifacts_dir(preset.dataset_preset) / "dataset"
    out = args.out or artifacts_dir(args.preset) / "detector"
    try:
        manifest = open_dataset(dataset_root, image_size_px=model_cfg.image_size_px)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    train = CocoCubeDataset(dataset_root, "train")  # fit() draws the flips from (seed, epoch)
    val = CocoCubeDataset(dataset_root, "val")
    if len(train) == 0:
        print(f"error: {dataset_root} has an empty training split; run `make dataset` with n_train > 0", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)

    model = build_model(model_cfg)
    try:
        found = latest_checkpoint(out, warn=lambda line: print(f"warning: {line}", file=sys.stderr))
    except WeightsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    init_info = None
    if found:
        if found.state["model_config"] != model_cfg.to_dict():
            print(f"error: {found.path} was trained with another model configuration; use another --out or delete it",
                  file=sys.stderr)
            return 2
        init_info = found.state.get("init")
        into = found.state.get("epoch_iteration", 0)
        print(f"resuming {found.path}: {found.state['epoch']} of {train_cfg.epochs} epochs done"
              + (f", {into} iterations into the next" if into else ""))
    elif args.eval_only:
        print(f"error: --eval-only needs {out / 'last.pt'}; train first with `make detector`", file=sys.stderr)
        return 2
    else:
        try:
            init_info = init_weights(model, args, model_cfg)
        except WeightsError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    info = run_info(dataset=repo_relative(dataset_root), dataset_info=manifest.get("info", {}), preset=args.preset, seed=args.seed)
    if args.eval_only or (found and found.state["epoch"] >= train_cfg.epochs):
        model.load_state_dict(found.state["model"])
    else:
        rc = _train(model, model_cfg, train_cfg, train, out, args.seed, found, {"init": init_info, "run_info": info})
        if rc:
            return rc

    plane_z = _table_top_z(manifest) + LIFT_PLANE_ABOVE_TABLE_M
    coco_val = val.coco
    result = evaluate_and_calibrate(model, model_cfg, val, coco_val, threshold, plane_z, out)
    result.update({"model_config": model_cfg.to_dict(), "train_config": train_cfg.to_dict(), "init": init_info,
                   "run_info": info, "train_images": len(train), "val_images": len(val)})
    write_json(out / "metrics.json", result)
    o = result["coco"]
    print(json.dumps({"AP": o["overall"], "AP_v>=0.3": o["v_at_least_0.3"],
                      **{k: v for k, v in o.items() if k.startswith("v_0")},
                      "inference_ms_per_image": result["inference_ms_per_image"]}, indent=1))
    print(f"done: {out}/metrics.json, calibration.json, detection_rate_vs_v.png, predictions.png")
    return 0


def _train(model, model_cfg: DetectorModelConfig, train_cfg: TrainConfig, train: CocoCubeDataset, out: Path,
           seed: int, resume, extra: dict) -> int:
    """fit() with a progress bar and TensorBoard scalars; 3 when the loss turns non-finite."""
    from torch.utils.tensorboard import SummaryWriter

    total = train_cfg.epochs * iterations_per_epoch(train_cfg, len(train))
    bar = progress(total, "training", initial=int(resume.state["iteration"]) if resume else 0, unit="it")
    writer = SummaryWriter(str(out / "tb"))

    def log(row: dict) -> None:
        bar.update(1)
        bar.set_postfix(epoch=f"{row['epoch'] + 1}/{train_cfg.epochs}", loss=f"{row['loss']:.3f}", lr=f"{row['lr']:.1e}")
        writer.add_scalar("train/loss", row["loss"], row["iteration"])
        writer.add_scalar("train/lr", row["lr"], row["iteration"])

    try:
        fit(model, train_cfg, train, out, seed, log=log, resume=resume,
            checkpoint_extra={"model_config": model_cfg.to_dict(), **extra})
    except NonFiniteLossError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    finally:
        bar.close()
        writer.close()
    return 0


def _table_top_z(manifest: dict) -> float:
    w = manifest["config"]["world"]
    return float(w["table_center_m"][2] + w["table_half_size_m"][2])


if __name__ == "__main__":
    sys.exit(main())
