"""Training, evaluation and calibration of the Faster R-CNN cube detector, in the shape of
torchvision's detection references (train_one_epoch / evaluate)."""

from __future__ import annotations

import contextlib
import io
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from data.io import save_torch, write_text
from perception.boxes import box_centre, iou_xyxy, xywh_to_xyxy
from perception.camera import CameraPose, Intrinsics, lift_to_plane
from perception.detector import PiecewiseLinear, SimulatedDetectorParams, paper_detection_curve
from perception.devices import PRECISION_CHOICES, autocast, resolve_precision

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
    checkpoint_every_s: float = 300.0
    """Wall-clock seconds between mid-epoch checkpoints (last.pt is also written at every epoch end);
    0 writes one after every iteration. Bounds the training lost to a kill."""
    precision: str = "fp32"
    """The dtype of the training forward pass (perception.devices.PRECISION_CHOICES): 'bf16' autocasts the
    convolutions and matrix products to bfloat16 (the losses and the optimiser stay fp32), 'auto' does so where
    the device computes bf16 natively (AVX-512 BF16 / AMX CPUs, recent GPUs), 'fp32' never. The resolved dtype
    is recorded in metrics.json (``precision_resolved``). Evaluation always runs in fp32."""
    snapshot_every_iters: int = 0
    """Keep the weights every this many iterations (snapshots/iter<N>.pt: model, iteration, training seconds),
    so that AP and the detection rate can be measured against iterations (benchmarks/detector_schedule.py);
    0: none. The schedule is the run's own (a cosine's learning rate is still high in an early snapshot)."""

    def __post_init__(self) -> None:
        if self.optimizer not in ("adamw", "sgd"):
            raise ValueError(f"optimizer must be 'adamw' or 'sgd', got {self.optimizer!r}")
        if self.schedule not in ("cosine", "step"):
            raise ValueError(f"schedule must be 'cosine' or 'step', got {self.schedule!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if not self.checkpoint_every_s >= 0:
            raise ValueError(f"checkpoint_every_s must be >= 0 seconds, got {self.checkpoint_every_s}")
        if self.precision not in PRECISION_CHOICES:
            raise ValueError(f"precision must be one of {', '.join(PRECISION_CHOICES)}, got {self.precision!r}")
        if self.snapshot_every_iters < 0:
            raise ValueError(f"snapshot_every_iters must be >= 0 iterations (0: none), got {self.snapshot_every_iters}")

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


def training_losses(model, images, targets, device: torch.device, precision: str) -> dict[str, torch.Tensor]:
    """The detector's training losses for one batch, its forward under `perception.devices.autocast` of the
    resolved ``precision`` ('fp32' | 'bf16'); each loss fp32 (a no-op in fp32) for the sum and its backward."""
    with autocast(device, precision):
        losses = model(images, targets)
    return {k: v.float() for k, v in losses.items()}


def train_one_epoch(model, optimizer, loader, cfg: TrainConfig, epoch: int, start_iteration: int,
                    iters_per_epoch: int, on_iteration: Callable[[dict], None] | None = None,
                    max_iterations: int | None = None) -> dict:
    """At most ``max_iterations`` (default ``iters_per_epoch``) steps over ``loader``; the learning rate
    follows the global iteration, ``start_iteration`` onwards, for epochs of ``iters_per_epoch``."""
    model.train()
    device = next(model.parameters()).device
    precision = resolve_precision(cfg.precision, device)
    sums: dict[str, float] = {}
    n = 0
    iteration = start_iteration
    limit = iters_per_epoch if max_iterations is None else max_iterations
    for images, targets in loader:
        if n >= limit:
            break
        lr = lr_at(cfg, iteration, iters_per_epoch)
        for g in optimizer.param_groups:
            g["lr"] = lr
        losses = training_losses(model, [im.to(device) for im in images],
                                 [{k: v.to(device) if torch.is_tensor(v) else v for k, v in t.items()} for t in targets],
                                 device, precision)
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
            on_iteration({"epoch": epoch, "iteration": iteration, "lr": lr, "loss": float(loss.detach()), **values,
                          "image_ids": [t.get("image_id") for t in targets]})
    return {k: v / max(n, 1) for k, v in sums.items()} | {"iterations": n}


def iterations_per_epoch(cfg: TrainConfig, n_images: int) -> int:
    """``cfg.iters_per_epoch``, or enough batches to cover ``n_images`` once."""
    return cfg.iters_per_epoch or -(-n_images // cfg.batch_size)


def epoch_order(seed: int, epoch: int, n_images: int, batch_size: int, iters: int,
                flip: bool) -> list[list[tuple[int, bool]]]:
    """The ``iters`` batches of epoch ``epoch``: (image index, mirrored) pairs, a pure function of
    (seed, epoch), so a run resumed mid-epoch sees exactly the batches an uninterrupted one would.
    Shuffled passes over the images, as often as ``iters`` needs, a last partial batch dropped (all the
    images in one batch when there are fewer than ``batch_size``)."""
    order_seq, flip_seq = np.random.SeedSequence([seed, epoch]).spawn(2)
    order_rng, flip_rng = np.random.default_rng(order_seq), np.random.default_rng(flip_seq)
    size = min(batch_size, n_images)
    per_pass = max(n_images // size, 1)
    batches: list[np.ndarray] = []
    while len(batches) < iters:
        perm = order_rng.permutation(n_images)
        batches += [perm[k * size:(k + 1) * size] for k in range(per_pass)]
    flips = flip_rng.uniform(size=(iters, size)) < 0.5 if flip else np.zeros((iters, size), bool)
    return [[(int(i), bool(f)) for i, f in zip(b, fl)] for b, fl in zip(batches[:iters], flips)]


CHECKPOINT_NAME = "last.pt"
PREVIOUS_CHECKPOINT_NAME = "last.prev.pt"
"""The checkpoint ``last.pt`` replaced, kept until the next one: a damaged ``last.pt`` costs one interval."""
#: where TrainConfig.snapshot_every_iters keeps the weights, in the run folder
SNAPSHOT_DIR = "snapshots"


@dataclass(frozen=True)
class Checkpoint:
    state: dict
    path: Path


def latest_checkpoint(run_dir: str | Path, warn: Callable[[str], None] | None = None) -> Checkpoint | None:
    """The run's newest readable checkpoint: ``last.pt``, or when that cannot be read (or a kill left
    none between two renames) ``last.prev.pt``, with one line to ``warn``. None when there is neither;
    a WeightsError (naming ``last.pt``) when no readable one is left."""
    from perception.frcnn import WeightsError, load_checkpoint

    last, prev = Path(run_dir) / CHECKPOINT_NAME, Path(run_dir) / PREVIOUS_CHECKPOINT_NAME
    if not last.exists() and not prev.exists():
        return None
    problem = f"{last} is missing"
    if last.exists():
        try:
            return Checkpoint(load_checkpoint(last), last)
        except WeightsError as e:
            if not prev.exists():
                raise
            problem, error = f"{last} cannot be read", e
    try:
        state = load_checkpoint(prev)
    except WeightsError:
        if last.exists():
            raise error from None
        raise
    if warn:
        warn(f"{problem}; resuming from the previous checkpoint {prev} (at most one save interval older)")
    return Checkpoint(state, prev)


@dataclass(frozen=True)
class FitResult:
    epochs_done: int
    iteration: int
    """Global iterations trained, the resumed ones included."""
    history: list[dict]
    """One row per finished epoch (train_log.csv): epoch, iteration, wall_s and the mean losses."""
    resumed_from: Path | None


_ROW_META = ("epoch", "iteration", "lr", "loss", "image_ids")


def fit(model, cfg: TrainConfig, train, run_dir: str | Path, seed: int | None = None, *,
        log: Callable[[dict], None] | None = None, resume: Checkpoint | None = None,
        checkpoint_extra: dict | None = None, clock: Callable[[], float] = time.monotonic,
        on_checkpoint: Callable[[dict], None] | None = None) -> FitResult:
    """Train ``model`` in place for ``cfg.epochs`` epochs over ``train`` (a CocoCubeDataset: ``len`` and
    ``get(i, flip)``), writing ``run_dir``/last.pt every ``cfg.checkpoint_every_s`` seconds of ``clock``
    and at each epoch end (the one it replaces kept as last.prev.pt), and train_log.csv at each epoch end.

    ``resume`` (from ``latest_checkpoint``) continues a run exactly: weights, optimiser, the iteration
    inside the epoch (the batches already trained are skipped, the order being a pure function of
    (seed, epoch), see ``epoch_order``), the learning rate by global iteration, the loss sums of the
    epoch, and torch's global RNG (the detector's proposal samplers draw from it). ``log(row)`` is called
    after every iteration (epoch, iteration, lr, losses, image_ids); ``on_checkpoint(info)`` after every
    write of last.pt. ``checkpoint_extra`` (model config, init, run info) is stored in each checkpoint.
    A pretrained model's backbone is frozen for the first ``cfg.heads_only_epochs`` epochs (give 0 for a
    model trained from scratch); the optimiser is rebuilt when that set of trainable parameters changes."""
    from perception.coco_data import collate

    run_dir = Path(run_dir)  # created by the first write (data.io)
    seed = cfg.seed if seed is None else seed
    ckpt_path, prev_path = run_dir / CHECKPOINT_NAME, run_dir / PREVIOUS_CHECKPOINT_NAME
    ipe = iterations_per_epoch(cfg, len(train))
    state = resume.state if resume else {}
    start_epoch, iteration = int(state.get("epoch", 0)), int(state.get("iteration", 0))
    epoch_iteration = int(state.get("epoch_iteration", 0))
    sums: dict[str, float] = dict(state.get("epoch_sums", {}))
    history: list[dict] = list(state["history"] if "history" in state else
                               _read_csv(run_dir / "train_log.csv") if resume else [])
    wall_before = float(state.get("train_wall_s", 0.0))
    if resume:
        model.load_state_dict(state["model"])
        if "torch_rng_state" in state:
            torch.set_rng_state(state["torch_rng_state"])
    # resumed from last.prev.pt: last.pt is damaged, and must not replace the good previous one
    keep_previous = resume is None or resume.path.name != PREVIOUS_CHECKPOINT_NAME
    t0 = clock()
    last_save = t0
    optimizer, optimizer_heads_only = None, None

    def save(epochs_done: int) -> None:
        nonlocal keep_previous, last_save
        save_torch(ckpt_path, {
            "model": model.state_dict(), "optimizer": optimizer.state_dict(), "heads_only": optimizer_heads_only,
            "epoch": epochs_done, "iteration": iteration, "epoch_iteration": epoch_iteration,
            "epoch_sums": dict(sums), "history": list(history), "train_wall_s": wall_before + clock() - t0,
            "torch_rng_state": torch.get_rng_state(), "train_config": cfg.to_dict(), **(checkpoint_extra or {}),
        }, keep_previous=prev_path if keep_previous else None)
        keep_previous = True
        last_save = clock()
        if on_checkpoint:
            on_checkpoint({"path": ckpt_path, "epoch": epochs_done, "epoch_iteration": epoch_iteration,
                           "iteration": iteration, "time": last_save})

    for epoch in range(start_epoch, cfg.epochs):
        heads_only = epoch < cfg.heads_only_epochs
        set_backbone_trainable(model, not heads_only)
        if optimizer is None or heads_only != optimizer_heads_only:
            optimizer, optimizer_heads_only = make_optimizer(model, cfg), heads_only
            if "optimizer" in state and epoch == start_epoch and state.get("heads_only", heads_only) == heads_only:
                try:
                    optimizer.load_state_dict(state["optimizer"])
                except ValueError:
                    pass  # an older checkpoint saved before heads-only -> all layers: fresh optimiser
        batches = epoch_order(seed, epoch, len(train), cfg.batch_size, ipe, cfg.flip)[epoch_iteration:]
        loader = (collate([train.get(i, flip=f) for i, f in b]) for b in batches)

        def after_step(row: dict) -> None:
            nonlocal iteration, epoch_iteration
            iteration, epoch_iteration = row["iteration"], epoch_iteration + 1
            for k, v in row.items():
                if k not in _ROW_META:
                    sums[k] = sums.get(k, 0.0) + v
            sums["loss"] = sums.get("loss", 0.0) + row["loss"]
            if log:
                log(row)
            if cfg.snapshot_every_iters and iteration % cfg.snapshot_every_iters == 0:
                save_torch(run_dir / SNAPSHOT_DIR / f"iter{iteration:06d}.pt", {
                    "model": model.state_dict(), "epoch": epoch, "iteration": iteration,
                    "train_wall_s": wall_before + clock() - t0, "train_config": cfg.to_dict(),
                    **(checkpoint_extra or {})})
            if epoch_iteration < ipe and clock() - last_save >= cfg.checkpoint_every_s:
                save(epoch)

        train_one_epoch(model, optimizer, loader, cfg, epoch, iteration, ipe, after_step, max_iterations=len(batches))
        history.append({"epoch": epoch + 1, "iteration": iteration, "wall_s": round(wall_before + clock() - t0, 1),
                        **{k: round(v / max(epoch_iteration, 1), 5) for k, v in sums.items()}})
        sums, epoch_iteration = {}, 0
        save(epoch + 1)
        _write_csv(run_dir / "train_log.csv", history)
    return FitResult(max(start_epoch, cfg.epochs), iteration, history, resume.path if resume else None)


def _write_csv(path: Path, rows: list[dict]) -> None:
    import csv

    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader()
    w.writerows(rows)
    write_text(path, buf.getvalue())


def _read_csv(path: Path) -> list[dict]:
    """The rows of a train_log.csv written before checkpoints carried their history."""
    import csv

    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@torch.no_grad()
def predict(model, dataset, batch_size: int = 32, on_batch: Callable[[int], None] | None = None) -> list[dict]:
    """Predictions for every image of ``dataset``: image_id, boxes (xyxy), scores."""
    model.eval()
    device = next(model.parameters()).device
    out = []
    for start in range(0, len(dataset), batch_size):
        items = [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]
        preds = model([im.to(device) for im, _ in items])
        for (_, target), p in zip(items, preds):
            out.append({"image_id": target["image_id"], "boxes": p["boxes"].cpu().numpy(),
                        "scores": p["scores"].cpu().numpy()})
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


#: score thresholds of the validation sweep (metrics.json "threshold_sweep")
SWEEP_THRESHOLDS = (0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98)


def threshold_sweep(coco_gt_dict: dict, predictions: list[dict], lift_plane_z: float,
                    thresholds: tuple[float, ...] = SWEEP_THRESHOLDS) -> list[dict]:
    """What each score threshold would hand the loop, on the val images: the detection rate with the cube in
    view (all, and v >= 0.3), the rate of wrong fires there (top box misses the cube), the rate of fires with
    the cube out of view, the median lifting error of the detections, and the precision of all fires. In the
    loop a detection replaces the cube estimate and a miss keeps the last one: wrong fires move the estimate
    away from the cube, misses only leave it stale."""
    images = {im["id"]: im for im in coco_gt_dict["images"]}
    out_of_view = [p for p in predictions if images[p["image_id"]].get("amodal_bbox") is None]
    rows = []
    for t in thresholds:
        outcomes = per_image_outcomes(coco_gt_dict, predictions, t, lift_plane_z)
        det = [o for o in outcomes if o["detected"]]
        wrong = sum(o["fired"] and not o["detected"] for o in outcomes)
        fires_out = sum(len(p["scores"]) > 0 and p["scores"][0] >= t for p in out_of_view)
        v03 = [o for o in outcomes if o["visible_fraction"] >= 0.3]
        lifts = [o["lift_error_m"] for o in det if o["lift_error_m"] is not None]
        fires = len(det) + wrong + fires_out
        rows.append({
            "threshold": t, "in_view": len(outcomes), "out_of_view": len(out_of_view),
            "detection_rate": len(det) / len(outcomes) if outcomes else None,
            "detection_rate_v_at_least_0.3": sum(o["detected"] for o in v03) / len(v03) if v03 else None,
            "wrong_fire_rate": wrong / len(outcomes) if outcomes else None,
            "fire_out_of_view_rate": fires_out / len(out_of_view) if out_of_view else None,
            "precision": len(det) / fires if fires else None,
            "lift_error_m_median": float(np.median(lifts)) if lifts else None,
        })
    return rows


def detection_by_size(coco_gt_dict: dict, outcomes: list[dict], min_visible: float = 0.9,
                      edges: tuple[float, ...] = (0, 25, 50, 100, 200, float("inf"))) -> list[dict]:
    """Detection rate of the (nearly) fully visible cubes (v >= ``min_visible``) by their amodal box area in
    pixels: where the dataset's negative rule (no annotation below ``min_amodal_area_px``) teaches the
    detector to ignore small cubes that are in plain view (the paper's 50 px misses ~12 % of the cubes at v >= 0.3 of
    the cpu preset's scenes)."""
    images = {im["id"]: im for im in coco_gt_dict["images"]}
    area = {o["image_id"]: float(np.prod(images[o["image_id"]]["amodal_bbox"][2:])) for o in outcomes}
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [o for o in outcomes if o["visible_fraction"] >= min_visible and lo <= area[o["image_id"]] < hi]
        rows.append({"area_px_low": lo, "area_px_high": hi if np.isfinite(hi) else None, "n": len(sel),
                     "detection_rate": sum(o["detected"] for o in sel) / len(sel) if sel else None})
    return rows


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
    """Fit p(v) (monotone non-decreasing, every in-view image included, negatives too),
    sigma(v) (monotone non-increasing std of the box coordinates of correct detections), and the false fires:
    f(v), the rate per bin of fires on a wrong box (IoU < 0.5 with the cube), at most 1 - p(v), with the wrong boxes'
    errors as measured (the simulated detector draws one of them)."""
    edges = np.linspace(0, 1, n_bins + 1)
    centres, rates, weights, sig_c, sig, sig_w, wrong_rates = [], [], [], [], [], [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [o for o in outcomes if lo <= o["visible_fraction"] < hi or (hi == 1.0 and o["visible_fraction"] == 1.0)]
        if len(sel) < min_per_bin:
            continue
        c = float(np.mean([o["visible_fraction"] for o in sel]))
        centres.append(c)
        rates.append(np.mean([o["detected"] for o in sel]))
        wrong_rates.append(np.mean([o["fired"] and not o["detected"] for o in sel]))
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
    wrong_errors = tuple(tuple(float(x) for x in o["box_error_px"]) for o in outcomes if o["fired"] and not o["detected"])
    false_fires = None
    if wrong_errors:
        f = np.minimum(np.array(wrong_rates), 1 - p)
        false_fires = PiecewiseLinear(tuple(centres), tuple(float(x) for x in f))
    return SimulatedDetectorParams(
        detection_probability=PiecewiseLinear(tuple(float(x) for x in v_knots), tuple(float(x) for x in p_knots)),
        box_sigma_px=sigma,
        always_detect_first_frame=False,
        source=f"{source} (score threshold {score_threshold})",
        false_fire_probability=false_fires,
        false_fire_box_error_px=wrong_errors,
    )
