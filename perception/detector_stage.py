"""The detector stage of the paper's chain as one typed call: the presets, the configuration its init weights
give (`with_init_weights`; a command line's ``--set detector.FIELD=VALUE`` overrides are applied by
`control.experiments.registry`), then `train_and_calibrate` (build, resume or init, fit, evaluate with
pycocotools overall and by visibility, calibrate the simulated detector, plot, metrics.json).

The caller opens the dataset (`data.generate.open_dataset`, which checks the image size against
``model_cfg.image_size_px``) and passes its manifest in; progress bars are injected (``progress``), so this
module imports nothing from control/ or pipelines/, and of data/ only data.io.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from data.io import replace_atomically, repo_relative, run_info, write_bytes, write_json
from perception.coco_data import CocoCubeDataset
from perception.devices import keep_freed_host_memory, resolve_device, resolve_precision
from perception.detector_train import (
    CHECKPOINT_NAME, SNAPSHOT_DIR, VISIBILITY_BINS, TrainConfig, calibrate, coco_ap, detection_by_size, fit,
    iterations_per_epoch, latest_checkpoint, per_image_outcomes, predict, rate_by_visibility, threshold_sweep,
)
from perception.frcnn import (
    DetectorModelConfig, WeightsError, build_model, detectron2_model_config, is_detectron2_file, load_checkpoint,
    load_pretrained, read_weights_file, torchvision_coco_resnet50_state,
)

#: Lifting plane: the env's default (cube mid-height above the table top), see control.envs.
LIFT_PLANE_ABOVE_TABLE_M = 0.03

#: progress(total, desc, initial=..., unit=...) -> a bar with update(k), set_postfix(**kw), close() and
#: the context-manager protocol (tqdm's surface; pipelines.common.progress is one).
ProgressFactory = Callable[..., object]


class DetectorStageError(ValueError):
    """Something the user can fix before the detector stage can run: an empty training split, a checkpoint
    of another model configuration, --eval-only without a checkpoint. The message names the fix."""


@dataclass(frozen=True)
class DetectorPreset:
    model: DetectorModelConfig
    train: TrainConfig
    score_threshold: float
    dataset_preset: str
    """The dataset preset it trains on (artifacts/<dataset_preset>/dataset)."""


#: one small object per image: few ROIs, and a 64-wide FPN (the FPN and RPN convs at torchvision's 256 cost
#: more than the ResNet-18 under them at 128 px; docs/experiments.md, "Detector, cpu preset": 64 wide trains 2.8x faster and
#: localises as well)
LEAN = dict(box_batch_size_per_image=32, rpn_post_nms_top_n_train=100, fpn_channels=64)
DETECTOR_PRESETS = {
    # 120 iterations (~1 min on 2 cores), enough for this detector to fire on the smoke scenes (120 iterations
    # of 20 passes over the 48 images: detection rate 0.36 on the 16 validation images at 0.5, 6 iterations: 0),
    # so that the smoke chain's real-detector evaluation runs with a detector that detects (`make smoke --check`)
    "smoke": DetectorPreset(
        DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=128, **LEAN),
        TrainConfig(epochs=2, batch_size=8, iters_per_epoch=60, warmup_iters=10),
        score_threshold=0.5, dataset_preset="smoke"),
    # ResNet-18 FPN from scratch at 2x (128 px), a narrow FPN and box head, AdamW + cosine, 3 epochs (1,500
    # iterations; 0.8 s each on 2 cores): 2 epochs cost the policies in the loop 2.2 points of success with the
    # 256-wide FPN (docs/experiments.md, "Detector, cpu preset"). The training forward in bf16 where the CPU
    # (AVX-512 BF16, AMX) or GPU has it, fp32 elsewhere: x1.36 per iteration on a Zen 5 VM, -0.8 points
    # [-2.4, +0.8] in the loop over 1,500 paired test episodes (docs/experiments.md, "Cheaper cells").
    "cpu": DetectorPreset(
        DetectorModelConfig(backbone="resnet18", input_scale=2, box_head_dim=256, **LEAN),
        TrainConfig(epochs=3, batch_size=16, lr=1e-3, warmup_iters=200, precision="auto"),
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


#: TrainConfig fields that do not change what a run trains: a run may resume under other values of them
RESUMABLE_UNDER_ANY = ("checkpoint_every_s", "snapshot_every_iters")
#: compared as the dtype it resolves to, not as the setting (`train_and_calibrate`): a run trained in fp32 is the
#: same run under ``auto`` on a machine where that resolves to fp32, and a finished run is reused under any
COMPARED_RESOLVED = ("precision",)


def schedule_differences(saved: dict | None, cfg: TrainConfig) -> list[str]:
    """How the training config a checkpoint was saved with (its ``train_config``) differs from ``cfg``, one
    'field saved (now value)' per field that changes the run (not `RESUMABLE_UNDER_ANY`); [] for none. More
    epochs than saved extend the run (`make detector ARGS="--epochs N"` trains on); fewer are a difference."""
    now = cfg.to_dict()
    return [f"{k} {saved[k]!r} (now {now[k]!r})" for k in now
            if saved and k in saved and k not in RESUMABLE_UNDER_ANY + COMPARED_RESOLVED and saved[k] != now[k]
            and not (k == "epochs" and now[k] > saved[k])]


def _warn_to_stderr(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr)


def with_init_weights(base: DetectorPreset, *, weights: Path | None = None, torchvision_coco: bool = False,
                      warn: Callable[[str], None] | None = None) -> DetectorPreset:
    """``base`` as `make detector` trains it from its init: init weights (``weights``, a local torchvision .pth or
    detectron2 .pkl, or ``torchvision_coco``) make the model pretrained with torchvision's 1024-wide box head and
    256-wide FPN (and a .pkl the detectron2 stem and pixel normalisation), so that a COCO detection file fills
    them; none make it train from scratch with no heads-only epochs. A preset whose init is pretrained (paper)
    without init weights trains from scratch: one line to ``warn``. A command line's ``--set detector.FIELD``
    overrides apply after this (`control.experiments.registry.preset`), so an explicit FPN width wins."""
    model_cfg, train_cfg = base.model, base.train
    pretrained = bool(weights or torchvision_coco)
    if pretrained:
        model_cfg = replace(model_cfg, box_head_dim=1024, fpn_channels=256)
    if pretrained != model_cfg.pretrained:
        if not pretrained and warn:
            warn(f"the preset's init is a COCO-pretrained {model_cfg.backbone} FPN; without --weights it trains "
                 "from scratch (see docs/usage.md, 'Detector weights')")
        model_cfg = replace(model_cfg, pretrained=pretrained)
        if not pretrained:
            train_cfg = replace(train_cfg, heads_only_epochs=0)
    if weights and is_detectron2_file(weights):
        model_cfg = detectron2_model_config(model_cfg)
    return replace(base, model=model_cfg, train=train_cfg)


def init_weights(model, model_cfg: DetectorModelConfig, weights: Path | None = None,
                 torchvision_coco: bool = False) -> dict | None:
    """Load the init weights into ``model``: a local file (``weights``) or torchvision's COCO ResNet-50 FPN
    (downloads). Returns what load_pretrained reports (None: trained from scratch). Raises WeightsError."""
    if weights:
        return load_pretrained(model, read_weights_file(weights), source=str(weights))
    if torchvision_coco:
        if model_cfg.backbone != "resnet50":
            raise WeightsError("--torchvision-coco gives ResNet-50 FPN weights: use it with --backbone resnet50")
        return load_pretrained(model, torchvision_coco_resnet50_state(), source="torchvision COCO_V1")
    return None


def table_top_z(manifest: dict) -> float:
    """The table top's height in the world of a dataset (its dataset.json manifest)."""
    w = manifest["config"]["world"]
    return float(w["table_center_m"][2] + w["table_half_size_m"][2])


class _NoProgress:
    def update(self, k: int = 1) -> None:
        pass

    def set_postfix(self, *a, **k) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def _bar(progress: ProgressFactory | None, total: int, desc: str, initial: int, unit: str):
    return progress(total, desc, initial=initial, unit=unit) if progress else _NoProgress()


def train_and_calibrate(model_cfg: DetectorModelConfig, train_cfg: TrainConfig, score_threshold: float,
                        dataset_root: Path, manifest: dict, out: Path, seed: int, *, preset_name: str,
                        weights: Path | None = None, torchvision_coco: bool = False, eval_only: bool = False,
                        log: Callable[[str], None] = print, warn: Callable[[str], None] = _warn_to_stderr,
                        progress: ProgressFactory | None = None, device: str = "cpu") -> dict:
    """`make detector` after its arguments: train the detector of ``model_cfg`` with ``train_cfg`` on the
    dataset at ``dataset_root`` (already opened: ``manifest`` is its dataset.json, which gives the table
    top for the lifting errors) into ``out``, resuming from its last.pt (or last.prev.pt, one line to
    ``warn``) or, when there is none, from the init ``weights`` / ``torchvision_coco`` (see `init_weights`);
    a finished run, or ``eval_only``, only evaluates the checkpoint. Then evaluate on the val split at
    ``score_threshold``, calibrate the simulated detector (calibration.json), plot
    (detection_rate_vs_v.png, predictions.png) and write metrics.json, which it returns.

    ``device``: 'auto', 'cpu' or 'cuda' (perception.devices.resolve_device) for training and evaluation.
    Seeds torch's global RNG with ``seed`` (the model's initial weights and the proposal samplers draw from
    it) and turns on flushing of denormal floats (they appear as the weights train and slow CPU kernels,
    ~25 % measured here); the number of threads is the caller's. ``log``: the resume line; ``progress``:
    bars for training and evaluation (None: none); TensorBoard scalars go to ``out``/tb.

    Raises DetectorStageError (an empty training split, a checkpoint of another model configuration,
    ``eval_only`` without a checkpoint), WeightsError (an unreadable checkpoint or init file, init weights of
    another backbone), NonFiniteLossError (training diverged)."""
    dataset_root, out = Path(dataset_root), Path(out)
    device = resolve_device(device)
    torch.set_flush_denormal(True)
    keep_freed_host_memory()
    torch.manual_seed(seed)
    train = CocoCubeDataset(dataset_root, "train")  # fit() draws the flips from (seed, epoch)
    val = CocoCubeDataset(dataset_root, "val")
    if len(train) == 0:
        raise DetectorStageError(f"{dataset_root} has an empty training split; run `make dataset` with n_train > 0")
    out.mkdir(parents=True, exist_ok=True)

    model = build_model(model_cfg)
    found = latest_checkpoint(out, warn=warn)
    init_info = None
    if found:
        if not model_cfg.same_model(found.state["model_config"]):
            raise DetectorStageError(
                f"{found.path} was trained with another model configuration; use another --out or delete it")
        changed = schedule_differences(found.state.get("train_config"), train_cfg)
        if changed and not eval_only:
            raise DetectorStageError(
                f"{found.path} was trained with another schedule ({'; '.join(changed)}): resuming it would mix two "
                f"schedules. Give the run's own settings to finish or reuse it, or use another --out (or delete it) "
                f"to train this one (more --epochs alone extend a run)")
        init_info = found.state.get("init")
        into = found.state.get("epoch_iteration", 0)
        log(f"resuming {found.path}: {found.state['epoch']} of {train_cfg.epochs} epochs done"
            + (f", {into} iterations into the next" if into else ""))
    elif eval_only:
        raise DetectorStageError(f"--eval-only needs {out / 'last.pt'}; train first with `make detector`")
    else:
        init_info = init_weights(model, model_cfg, weights, torchvision_coco)

    info = run_info(dataset=repo_relative(dataset_root), dataset_info=manifest.get("info", {}), preset=preset_name,
                    seed=seed)
    model.to(device)  # weights were read onto the CPU; fit() loads its checkpoint into the moved model
    if eval_only or (found and found.state["epoch"] >= train_cfg.epochs):
        model.load_state_dict(found.state["model"])
        # a checkpoint from before TrainConfig.precision trained in fp32
        precision = found.state.get("precision_resolved", "fp32")
    else:
        precision = resolve_precision(train_cfg.precision, device)
        saved = found.state.get("precision_resolved") if found else None
        if saved and saved != precision:
            raise DetectorStageError(
                f"{found.path} trained in {saved} and this run would go on in {precision} (precision "
                f"{train_cfg.precision!r} on {device}): give --set detector.precision={saved} to finish it, or use "
                f"another --out")
        _train(model, model_cfg, train_cfg, train, out, seed, found,
               {"init": init_info, "run_info": info, "precision_resolved": precision}, progress)

    plane_z = table_top_z(manifest) + LIFT_PLANE_ABOVE_TABLE_M
    result = evaluate_and_calibrate(model, model_cfg, val, val.coco, score_threshold, plane_z, out,
                                    progress=progress)
    # --eval-only of a run of another schedule: the record is the run's own
    trained_with = found.state.get("train_config") if (found and eval_only) else None
    result.update({"model_config": model_cfg.to_dict(), "train_config": trained_with or train_cfg.to_dict(), "init": init_info,
                   "precision_resolved": precision, "run_info": info, "train_images": len(train), "val_images": len(val)})
    write_json(out / "metrics.json", result)
    return result


def headline_metrics(result: dict) -> dict:
    """What `make detector` prints of metrics.json: AP overall, at v >= 0.3 and by visibility bin, the detection rate
    at v >= 0.3 and the wrong fires per in-view frame at the threshold (AP ranks low-scored hits above rare wrong fires,
    so it hides misses at the operating point), and the inference time."""
    o = result["coco"]
    return {"AP": o["overall"], "AP_v>=0.3": o["v_at_least_0.3"], **{k: v for k, v in o.items() if k.startswith("v_0")},
            "detection_rate_v>=0.3": result.get("detection_rate_v_at_least_0.3"),
            "wrong_fire_rate": result.get("wrong_fire_rate"),
            "inference_ms_per_image": result["inference_ms_per_image"]}


def _train(model, model_cfg: DetectorModelConfig, train_cfg: TrainConfig, train: CocoCubeDataset, out: Path,
           seed: int, resume, extra: dict, progress: ProgressFactory | None) -> None:
    """fit() with a progress bar and TensorBoard scalars."""
    from torch.utils.tensorboard import SummaryWriter

    total = train_cfg.epochs * iterations_per_epoch(train_cfg, len(train))
    bar = _bar(progress, total, "training", int(resume.state["iteration"]) if resume else 0, "it")
    writer = SummaryWriter(str(out / "tb"))

    def log(row: dict) -> None:
        bar.update(1)
        bar.set_postfix(epoch=f"{row['epoch'] + 1}/{train_cfg.epochs}", loss=f"{row['loss']:.3f}",
                        lr=f"{row['lr']:.1e}")
        writer.add_scalar("train/loss", row["loss"], row["iteration"])
        writer.add_scalar("train/lr", row["lr"], row["iteration"])

    try:
        fit(model, train_cfg, train, out, seed, log=log, resume=resume,
            checkpoint_extra={"model_config": model_cfg.to_dict(), **extra})
    finally:
        bar.close()
        writer.close()


def evaluate_and_calibrate(model, model_cfg: DetectorModelConfig, val: CocoCubeDataset, coco_val: dict,
                           threshold: float, lift_plane_z: float, out: Path,
                           progress: ProgressFactory | None = None) -> dict:
    """Predict on ``val``; COCO AP overall and by visibility, detection rate against v at ``threshold``,
    the lifting error onto the plane at ``lift_plane_z``, the false-fire rate on negatives; calibrate the
    simulated detector (``out``/calibration.json) and plot both PNGs. Returns the metrics (metrics.json
    less the configs and run info)."""
    t0 = time.perf_counter()
    with _bar(progress, len(val), "evaluating", 0, "img") as bar:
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
    fp_neg = (float(np.mean([len(p["scores"]) > 0 and p["scores"][0] >= threshold for p in negatives]))
              if negatives else None)
    lifts = [o["lift_error_m"] for o in outcomes if o["detected"] and o["lift_error_m"] is not None]
    params = calibrate(outcomes, threshold, min_per_bin=min(5, max(1, len(outcomes) // 50)),
                       source=f"calibrated on {len(outcomes)} val images with the cube in view")
    params.to_json(out / "calibration.json")
    result = {
        "coco": metrics, "score_threshold": threshold, "detection_vs_visibility": table,
        "fires_on_negatives_rate": fp_neg, "inference_ms_per_image": round(ms_per_image, 1),
        "lift_error_m_detected": {"median": float(np.median(lifts)) if lifts else None, "n": len(lifts)},
        "calibration": {"p_v": params.detection_probability.v, "p": params.detection_probability.y,
                        "sigma_v": params.box_sigma_px.v, "sigma_px": params.box_sigma_px.y,
                        "false_fire_v": None if params.false_fire_probability is None else params.false_fire_probability.v,
                        "false_fire": None if params.false_fire_probability is None else params.false_fire_probability.y},
    }
    # the operating point as the loop sees it: the sweep's row at the threshold
    point = threshold_sweep(coco_val, preds, lift_plane_z, thresholds=(threshold,))[0]
    result["detection_rate_v_at_least_0.3"] = point["detection_rate_v_at_least_0.3"]
    result["wrong_fire_rate"] = point["wrong_fire_rate"]
    result["threshold_sweep"] = threshold_sweep(coco_val, preds, lift_plane_z)
    result["detection_by_size_v_at_least_0.9"] = detection_by_size(coco_val, outcomes)
    result["detection_by_size_v_at_least_0.3"] = detection_by_size(coco_val, outcomes, min_visible=0.3)
    plot_detection_rate(table, params, out / "detection_rate_vs_v.png")
    plot_predictions(val, preds, coco_val, threshold, out / "predictions.png")
    return result


def evaluate_snapshots(run_dir: Path, val: CocoCubeDataset, threshold: float, lift_plane_z: float) -> list[dict]:
    """AP and the in-loop detection rate against training iterations: each snapshot of a run trained with
    TrainConfig.snapshot_every_iters (``run_dir``/snapshots/iter<N>.pt), then its last.pt, on the images of
    ``val`` (a subset of the split is fine). A row per checkpoint: iteration, the training minutes it had
    reached, AP50 over the images with the cube at v >= 0.3 (metrics.json's v_at_least_0.3), AP over all, the
    detection rate at ``threshold`` with the cube in view (all, and v >= 0.3), the median lifting error of those
    detections, and the iteration and AP50 relative to the last.pt row."""
    run_dir = Path(run_dir)
    ids = {im["id"] for im in val.images}
    coco = {**val.coco, "images": val.images,
            "annotations": [a for a in val.coco["annotations"] if a["image_id"] in ids]}
    visible = [a["image_id"] for a in coco["annotations"] if a["visible_fraction"] >= 0.3]
    rows = []
    for path in sorted((run_dir / SNAPSHOT_DIR).glob("iter*.pt")) + [run_dir / CHECKPOINT_NAME]:
        ck = load_checkpoint(path)
        model = build_model(DetectorModelConfig.from_dict(ck["model_config"]))
        model.load_state_dict(ck["model"])
        t = time.perf_counter()
        with torch.inference_mode():
            preds = predict(model, val)
        eval_s = time.perf_counter() - t
        outcomes = per_image_outcomes(coco, preds, threshold, lift_plane_z)
        seen = [o for o in outcomes if o["visible_fraction"] >= 0.3]
        lifts = [o["lift_error_m"] for o in outcomes if o["detected"] and o["lift_error_m"] is not None]
        rows.append({
            "checkpoint": path.name, "iteration": int(ck["iteration"]), "train_min": round(ck["train_wall_s"] / 60, 2),
            "AP50_v>=0.3": coco_ap(coco, preds, visible)["AP50"] if visible else None,
            "AP": coco_ap(coco, preds)["AP"],
            "detection_rate_in_view": float(np.mean([o["detected"] for o in outcomes])) if outcomes else None,
            "detection_rate_v>=0.3": float(np.mean([o["detected"] for o in seen])) if seen else None,
            "lift_error_cm_median": 100 * float(np.median(lifts)) if lifts else None,
            "eval_s": round(eval_s, 1)})
    final = rows[-1]
    for r in rows:
        r["iteration_ratio"] = r["iteration"] / final["iteration"] if final["iteration"] else None
        r["AP50_v>=0.3_minus_final"] = (r["AP50_v>=0.3"] - final["AP50_v>=0.3"]
                                        if None not in (r["AP50_v>=0.3"], final["AP50_v>=0.3"]) else None)
    return rows


def plot_detection_rate(table: list[dict], params, path: Path) -> None:
    """Measured detection rate against v (marker size ~ n), the fitted p(v) and the paper's curve; where the
    calibration has false fires, their measured rate and f(v) too (x10)."""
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
    if params.false_fire_probability is not None:  # the wrong fires, x10 to be seen beside p(v)
        ff = [10 * r["false_fire_rate"] for r in table if r["detection_rate"] is not None]
        ax.plot(v, 10 * params.false_fire_probability(v), "C3-", lw=1, label="fitted false fires f(v), x10")
        ax.scatter(xs, ff, s=10, c="C3", marker="x", label="measured wrong fires (val), x10", zorder=3)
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
