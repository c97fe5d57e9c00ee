"""Training, evaluation and calibration of the Faster R-CNN cube detector, in the shape of
torchvision's detection references (train_one_epoch / evaluate)."""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch

from perception.boxes import box_centre, xywh_to_xyxy
from perception.camera import CameraPose, Intrinsics, lift_to_plane
from perception.detector import PiecewiseLinear, SimulatedDetectorParams, paper_detection_curve

VISIBILITY_BINS = ((0.1, 0.3), (0.3, 0.6), (0.6, 1.0001))


class NonFiniteLossError(RuntimeError):
    """Training produced NaN/inf: the run stops with the loss values."""


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 3
    batch_size: int = 16
    optimizer: str = "adamw"
    """'adamw' (from scratch) or 'sgd' (momentum 0.9; torchvision's references, for finetuning)."""
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_iters: int = 200
    """Linear LR warm-up from lr / 1000 over this many iterations."""
    schedule: str = "cosine"
    """'cosine' decay to 0 over the run, or 'step' (lr_after_heads after heads_only_epochs)."""
    heads_only_epochs: int = 0
    """Pretrained init: train RPN + box head only for this many epochs, then all layers (paper)."""
    lr_after_heads: float = 1e-4
    iters_per_epoch: int | None = None
    """None: one pass over the training split; the paper: 100 steps of 16 images."""
    flip: bool = True
    seed: int = 0
    grad_clip_norm: float = 10.0

    def __post_init__(self) -> None:
        if self.optimizer not in ("adamw", "sgd"):
            raise ValueError(f"optimizer must be 'adamw' or 'sgd', got {self.optimizer!r}")
        if self.schedule not in ("cosine", "step"):
            raise ValueError(f"schedule must be 'cosine' or 'step', got {self.schedule!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")

    def to_dict(self) -> dict:
        return asdict(self)


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=0.9, weight_decay=cfg.weight_decay)
    return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)


def lr_at(cfg: TrainConfig, iteration: int, iters_per_epoch: int) -> float:
    total = cfg.epochs * iters_per_epoch
    if cfg.schedule == "step":
        base = cfg.lr if iteration < cfg.heads_only_epochs * iters_per_epoch else cfg.lr_after_heads
    else:
        base = 0.5 * cfg.lr * (1 + math.cos(math.pi * min(iteration, total) / max(total, 1)))
    if iteration < cfg.warmup_iters:
        alpha = iteration / cfg.warmup_iters
        base *= 1e-3 * (1 - alpha) + alpha
    return base


def set_backbone_trainable(model, trainable: bool) -> None:
    """Heads-only phase: freeze the backbone body and FPN (RPN and box head keep learning)."""
    for p in model.backbone.parameters():
        p.requires_grad_(trainable)


def train_one_epoch(model, optimizer, loader, cfg: TrainConfig, epoch: int, start_iteration: int,
                    iters_per_epoch: int, on_iteration: Callable[[dict], None] | None = None) -> dict:
    model.train()
    sums: dict[str, float] = {}
    n = 0
    iteration = start_iteration
    for images, targets in loader:
        if n >= iters_per_epoch:
            break
        lr = lr_at(cfg, iteration, iters_per_epoch)
        for g in optimizer.param_groups:
            g["lr"] = lr
        losses = model(list(images), list(targets))
        loss = sum(losses.values())
        values = {k: float(v.detach()) for k, v in losses.items()}
        if not math.isfinite(float(loss.detach())):
            raise NonFiniteLossError(
                f"non-finite loss at epoch {epoch}, iteration {iteration}: "
                + ", ".join(f"{k}={v}" for k, v in values.items())
                + f" (lr {lr:.2e}); lower the learning rate or check the data"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm:
            torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], cfg.grad_clip_norm)
        optimizer.step()
        for k, v in values.items():
            sums[k] = sums.get(k, 0.0) + v
        sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
        n += 1
        iteration += 1
        if on_iteration:
            on_iteration({"epoch": epoch, "iteration": iteration, "lr": lr, "loss": float(loss.detach()), **values})
    return {k: v / max(n, 1) for k, v in sums.items()} | {"iterations": n}


@torch.no_grad()
def predict(model, dataset, batch_size: int = 32, on_batch: Callable[[int], None] | None = None) -> list[dict]:
    """Predictions for every image of ``dataset``: image_id, boxes (xyxy), scores."""
    model.eval()
    out = []
    for start in range(0, len(dataset), batch_size):
        items = [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]
        preds = model([im for im, _ in items])
        for (_, target), p in zip(items, preds):
            out.append({"image_id": target["image_id"], "boxes": p["boxes"].numpy(), "scores": p["scores"].numpy()})
        if on_batch:
            on_batch(len(items))
    return out


def evaluate(model, dataset, coco_gt_dict: dict, batch_size: int = 32) -> tuple[dict, list[dict]]:
    """torchvision-references shape: predictions on ``dataset`` and their COCO AP / AP50 / AP75."""
    predictions = predict(model, dataset, batch_size)
    return coco_ap(coco_gt_dict, predictions), predictions


def coco_results(predictions: list[dict]) -> list[dict]:
    res = []
    for p in predictions:
        for b, s in zip(p["boxes"], p["scores"]):
            res.append({"image_id": p["image_id"], "category_id": 1,
                        "bbox": [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])], "score": float(s)})
    return res


def coco_ap(coco_gt_dict: dict, predictions: list[dict], image_ids: list[int] | None = None) -> dict:
    """AP, AP50, AP75 (pycocotools, bbox) over ``image_ids`` (default: all)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = coco_gt_dict
        gt.createIndex()
        results = coco_results(predictions)
        if not results:
            return {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "n_images": 0}
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        if image_ids is not None:
            ev.params.imgIds = sorted(image_ids)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {"AP": float(ev.stats[0]), "AP50": float(ev.stats[1]), "AP75": float(ev.stats[2]),
            "n_images": len(ev.params.imgIds)}


def iou_xyxy(a: np.ndarray, b: np.ndarray) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def per_image_outcomes(coco_gt_dict: dict, predictions: list[dict], score_threshold: float,
                       lift_plane_z: float, iou_match: float = 0.5) -> list[dict]:
    """For each val image whose cube is in view: v, whether the top box at the threshold is a
    (correct) detection, its box error and the lifting error of its centre."""
    images = {im["id"]: im for im in coco_gt_dict["images"]}
    out = []
    for p in predictions:
        im = images[p["image_id"]]
        if im.get("amodal_bbox") is None:
            continue  # cube out of view: no v to speak of
        gt = xywh_to_xyxy(np.array(im["amodal_bbox"], dtype=float))
        rec = {"image_id": im["id"], "visible_fraction": im["visible_fraction"], "fired": False, "detected": False,
               "iou": 0.0, "box_error_px": None, "lift_error_m": None, "score": float(p["scores"][0]) if len(p["scores"]) else 0.0}
        if len(p["scores"]) and p["scores"][0] >= score_threshold:
            box = p["boxes"][0].astype(float)
            rec["fired"] = True
            rec["iou"] = iou_xyxy(box, gt)
            rec["detected"] = rec["iou"] >= iou_match
            rec["box_error_px"] = (box - gt).tolist()
            pose = CameraPose(np.array(im["camera_position"]), np.array(im["camera_rotation"]).reshape(3, 3))
            intr = Intrinsics.from_fovy(im["camera_fovy_deg"], im["width"], im["height"])
            point = lift_to_plane(box_centre(box), pose, intr, lift_plane_z)
            if np.all(np.isfinite(point)):
                rec["lift_error_m"] = float(np.linalg.norm(point[:2] - np.array(im["cube_xyz"][:2])))
        out.append(rec)
    return out


def rate_by_visibility(outcomes: list[dict], edges=tuple(np.round(np.linspace(0, 1, 11), 2))) -> list[dict]:
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [o for o in outcomes if lo <= o["visible_fraction"] < hi or (hi == 1.0 and o["visible_fraction"] == 1.0)]
        det = [o for o in sel if o["detected"]]
        errs = np.array([o["box_error_px"] for o in det]) if det else np.zeros((0, 4))
        lifts = [o["lift_error_m"] for o in det if o["lift_error_m"] is not None]
        rows.append({
            "v_low": float(lo), "v_high": float(hi), "n": len(sel),
            "detection_rate": len(det) / len(sel) if sel else None,
            "false_fire_rate": sum(o["fired"] and not o["detected"] for o in sel) / len(sel) if sel else None,
            "paper_p": float(paper_detection_curve()((lo + hi) / 2)),
            "box_error_px_mean_abs": float(np.abs(errs).mean()) if len(errs) else None,
            "box_error_px_std": float(errs.std()) if len(errs) > 1 else None,
            "lift_error_m_median": float(np.median(lifts)) if lifts else None,
        })
    return rows


def _pav(y: np.ndarray, w: np.ndarray, increasing: bool = True) -> np.ndarray:
    """Pool-adjacent-violators: the weighted least-squares monotone fit."""
    y = np.asarray(y, float) if increasing else -np.asarray(y, float)
    blocks = [[v, wt, 1] for v, wt in zip(y, w)]
    merged: list[list[float]] = []
    for b in blocks:
        merged.append(b)
        while len(merged) > 1 and merged[-2][0] > merged[-1][0]:
            v2, w2, n2 = merged.pop()
            v1, w1, n1 = merged.pop()
            wt = w1 + w2
            merged.append([(v1 * w1 + v2 * w2) / wt if wt > 0 else (v1 + v2) / 2, wt, n1 + n2])
    fit = np.concatenate([[v] * int(n) for v, _, n in merged])
    return fit if increasing else -fit


def calibrate(outcomes: list[dict], score_threshold: float, n_bins: int = 10, min_per_bin: int = 5,
              source: str = "calibration") -> SimulatedDetectorParams:
    """Fit p(v) (monotone non-decreasing, every in-view image included, negatives too) and
    sigma(v) (monotone non-increasing std of the box coordinates of correct detections)."""
    edges = np.linspace(0, 1, n_bins + 1)
    centres, rates, weights, sig_c, sig, sig_w = [], [], [], [], [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [o for o in outcomes if lo <= o["visible_fraction"] < hi or (hi == 1.0 and o["visible_fraction"] == 1.0)]
        if len(sel) < min_per_bin:
            continue
        c = float(np.mean([o["visible_fraction"] for o in sel]))
        centres.append(c)
        rates.append(np.mean([o["detected"] for o in sel]))
        weights.append(len(sel))
        errs = np.array([o["box_error_px"] for o in sel if o["detected"]])
        if len(errs) >= min_per_bin:
            sig_c.append(c)
            sig.append(float(np.sqrt(np.mean((errs - errs.mean(axis=0)) ** 2))))
            sig_w.append(len(errs))
    if not centres:
        raise ValueError("too few validation images with the cube in view to calibrate; generate more (`make dataset`)")
    p = np.clip(_pav(np.array(rates), np.array(weights), increasing=True), 0, 1)
    v_knots = [0.0] + centres if centres[0] > 0 else centres
    p_knots = [0.0] + list(p) if centres[0] > 0 else list(p)
    if sig_c:
        s = np.maximum(_pav(np.array(sig), np.array(sig_w), increasing=False), 0)
        sigma = PiecewiseLinear(tuple(sig_c), tuple(float(x) for x in s))
    else:
        sigma = PiecewiseLinear((0.0, 1.0), (1.0, 0.0))
    return SimulatedDetectorParams(
        detection_probability=PiecewiseLinear(tuple(float(x) for x in v_knots), tuple(float(x) for x in p_knots)),
        box_sigma_px=sigma,
        always_detect_first_frame=False,
        source=f"{source} (score threshold {score_threshold})",
    )
