"""The detector's training loop, fit(): a run killed mid-epoch resumes to the very weights and batches of an
uninterrupted one, a damaged last.pt falls back to the previous checkpoint, last.pt is written at the
configured wall-clock interval. The smoke preset's ResNet-18 on eight synthetic 64 px images."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image

from perception.coco_data import CocoCubeDataset
from perception.detector_train import (
    PREVIOUS_CHECKPOINT_NAME, TrainConfig, epoch_order, fit, latest_checkpoint,
)
from perception.frcnn import DetectorModelConfig, build_model, load_checkpoint

SMOKE_MODEL = DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=128, box_batch_size_per_image=32,
                                  rpn_post_nms_top_n_train=100)
# 8 images in batches of 2: 4 per pass, so an epoch of 5 iterations starts a second shuffled pass
CFG = TrainConfig(epochs=2, batch_size=2, iters_per_epoch=5, warmup_iters=2, checkpoint_every_s=0)
SEED = 3
EXTRA = {"model_config": SMOKE_MODEL.to_dict()}


class Killed(Exception):
    pass


@pytest.fixture(scope="module")
def toy_train(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    (root / "images").mkdir()
    (root / "annotations").mkdir()
    rng = np.random.default_rng(0)
    images, anns = [], []
    for i in range(8):
        img = rng.integers(0, 60, (64, 64, 3), dtype=np.uint8)
        x, y = (int(v) for v in rng.integers(4, 44, 2))
        img[y:y + 14, x:x + 14] = (220, 40, 40)
        Image.fromarray(img).save(root / "images" / f"{i}.png")
        images.append({"id": 100 + i, "file_name": f"{i}.png", "width": 64, "height": 64})
        anns.append({"id": i, "image_id": 100 + i, "category_id": 1, "bbox": [x, y, 14, 14], "area": 196, "iscrowd": 0})
    coco = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "cube"}]}
    (root / "annotations" / "instances_train.json").write_text(json.dumps(coco))
    return CocoCubeDataset(root, "train")


def _model():
    torch.manual_seed(SEED)
    return build_model(SMOKE_MODEL)


def _recorder(rows, kill_at=None):
    def log(row):
        rows.append(row)
        if kill_at is not None and row["iteration"] == kill_at:
            raise Killed
    return log


def _losses(history):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in history]


@pytest.fixture(scope="module")
def uninterrupted(toy_train, tmp_path_factory):
    torch.set_flush_denormal(True)
    rows = []
    model = _model()
    result = fit(model, CFG, toy_train, tmp_path_factory.mktemp("run_a"), SEED, checkpoint_extra=EXTRA,
                 log=_recorder(rows))
    return model, rows, result


def _assert_same_weights(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    differ = [k for k in sa if not torch.equal(sa[k], sb[k])]
    assert not differ, f"{len(differ)} tensors differ, e.g. {differ[:3]}"


def test_epoch_order_is_a_pure_function_of_seed_and_epoch():
    assert epoch_order(0, 1, 8, 2, 5, True) == epoch_order(0, 1, 8, 2, 5, True)
    assert epoch_order(0, 1, 8, 2, 5, True) != epoch_order(0, 2, 8, 2, 5, True)
    assert epoch_order(0, 1, 8, 2, 5, True) != epoch_order(1, 1, 8, 2, 5, True)
    first_pass = [i for b in epoch_order(0, 1, 8, 2, 5, False)[:4] for i, _ in b]
    assert sorted(first_pass) == list(range(8))


def test_run_killed_mid_epoch_resumes_to_the_weights_and_batches_of_an_uninterrupted_run(
        toy_train, uninterrupted, tmp_path):
    model_a, rows_a, result_a = uninterrupted
    assert result_a.iteration == 10
    rows_b = []
    with pytest.raises(Killed):  # killed in iteration 7 = the 2nd of epoch 2, before its checkpoint
        fit(_model(), CFG, toy_train, tmp_path, SEED, checkpoint_extra=EXTRA, log=_recorder(rows_b, kill_at=7))
    found = latest_checkpoint(tmp_path)
    assert (found.state["epoch"], found.state["epoch_iteration"], found.state["iteration"]) == (1, 1, 6)

    torch.manual_seed(12345)  # another process: other global RNG state, other initial weights
    model_c, rows_c = build_model(SMOKE_MODEL), []
    result_c = fit(model_c, CFG, toy_train, tmp_path, SEED, checkpoint_extra=EXTRA, log=_recorder(rows_c), resume=found)

    seen = [r["image_ids"] for r in rows_b[:6] + rows_c]
    assert seen == [r["image_ids"] for r in rows_a]  # the same batches, none skipped, none repeated
    assert [r["lr"] for r in rows_c] == [r["lr"] for r in rows_a[6:]]  # the schedule goes on by global iteration
    assert [r["iteration"] for r in rows_c] == list(range(7, 11))
    _assert_same_weights(model_a, model_c)
    assert _losses(result_c.history) == _losses(result_a.history)  # epoch means include the pre-kill iterations
    assert (tmp_path / "train_log.csv").read_text().count("\n") == 3


def test_truncated_last_checkpoint_resumes_from_the_previous_one_with_a_warning(toy_train, uninterrupted, tmp_path):
    model_a, rows_a, _ = uninterrupted
    with pytest.raises(Killed):
        fit(_model(), CFG, toy_train, tmp_path, SEED, checkpoint_extra=EXTRA, log=_recorder([], kill_at=4))
    last, prev = tmp_path / "last.pt", tmp_path / PREVIOUS_CHECKPOINT_NAME
    good = last.read_bytes()
    last.write_bytes(good[: len(good) // 2])  # e.g. a disk filling up under a non-atomic copy

    warnings = []
    found = latest_checkpoint(tmp_path, warn=warnings.append)
    assert found.path == prev and found.state["iteration"] == 2  # last.pt held 3, the previous one 2
    assert len(warnings) == 1 and str(last) in warnings[0] and str(prev) in warnings[0] and "\n" not in warnings[0]

    def previous_stays_readable(info):
        load_checkpoint(prev)  # the damaged last.pt never replaces the good previous checkpoint

    model_c, rows_c = _model(), []
    fit(model_c, CFG, toy_train, tmp_path, SEED, checkpoint_extra=EXTRA, log=_recorder(rows_c), resume=found,
        on_checkpoint=previous_stays_readable)
    assert [r["image_ids"] for r in rows_c] == [r["image_ids"] for r in rows_a[2:]]
    _assert_same_weights(model_a, model_c)


def test_truncated_last_checkpoint_without_a_previous_one_is_an_error(tmp_path):
    from perception.frcnn import WeightsError

    (tmp_path / "last.pt").write_bytes(b"PK\x03\x04 cut here")
    with pytest.raises(WeightsError, match="last.pt is not a readable detector checkpoint"):
        latest_checkpoint(tmp_path, warn=pytest.fail)


def test_checkpoints_follow_the_wall_clock_interval_inside_epochs(toy_train, tmp_path):
    now = [0.0]
    saved = []

    def ten_seconds_an_iteration(row):
        now[0] = 10.0 * row["iteration"]

    cfg = TrainConfig(epochs=2, batch_size=2, iters_per_epoch=5, warmup_iters=2, checkpoint_every_s=25)
    fit(_model(), cfg, toy_train, tmp_path, SEED, checkpoint_extra=EXTRA, log=ten_seconds_an_iteration,
        clock=lambda: now[0],
        on_checkpoint=lambda info: saved.append((info["iteration"], info["epoch_iteration"], info["time"])))
    # 25 s after the start (t=0) -> after iteration 3; epoch end at 5; 25 s after that -> 8; epoch end at 10
    assert saved == [(3, 3, 30.0), (5, 0, 50.0), (8, 3, 80.0), (10, 0, 100.0)]
    assert load_checkpoint(tmp_path / "last.pt")["train_config"]["checkpoint_every_s"] == 25


def test_checkpoint_interval_default_and_validation():
    assert TrainConfig().checkpoint_every_s == 300
    with pytest.raises(ValueError, match="checkpoint_every_s"):
        TrainConfig(checkpoint_every_s=-1)


def test_snapshots_keep_the_weights_at_every_nth_iteration_and_do_not_change_training(toy_train, uninterrupted,
                                                                                     tmp_path):
    from dataclasses import replace

    from perception.detector_train import SNAPSHOT_DIR
    from perception.frcnn import FasterRCNNDetector

    model_a, _, _ = uninterrupted
    now = [0.0]
    model = _model()
    fit(model, replace(CFG, snapshot_every_iters=4), toy_train, tmp_path, SEED, checkpoint_extra=EXTRA,
        log=lambda row: now.__setitem__(0, 10.0 * row["iteration"]), clock=lambda: now[0])
    _assert_same_weights(model_a, model)  # the same run as without snapshots
    snaps = sorted((tmp_path / SNAPSHOT_DIR).glob("*.pt"))
    assert [p.name for p in snaps] == ["iter000004.pt", "iter000008.pt"]
    s4, s8 = (torch.load(p, weights_only=True) for p in snaps)
    assert (s4["iteration"], s4["epoch"], s4["train_wall_s"]) == (4, 0, 40.0)
    assert (s8["iteration"], s8["epoch"], s8["train_wall_s"]) == (8, 1, 80.0)
    assert not all(torch.equal(s4["model"][k], s8["model"][k]) for k in s4["model"])
    det = FasterRCNNDetector.from_checkpoint(snaps[1])  # a snapshot loads as a detector
    assert det.model.state_dict().keys() == model.state_dict().keys()
    with pytest.raises(ValueError, match="snapshot_every_iters"):
        TrainConfig(snapshot_every_iters=-1)


def _conv1_dtypes(model):
    """The dtypes of the backbone's first convolution's outputs, one per forward pass."""
    seen = []
    model.backbone.body.conv1.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    return seen


def test_bf16_precision_autocasts_the_training_forward_and_keeps_fp32_weights(toy_train, tmp_path):
    torch.set_flush_denormal(True)
    cfg = replace(CFG, epochs=1, iters_per_epoch=2)
    runs = {}
    for precision in ("fp32", "bf16"):
        model = _model()
        seen = _conv1_dtypes(model)
        result = fit(model, replace(cfg, precision=precision), toy_train, tmp_path / precision, SEED,
                     checkpoint_extra=EXTRA)
        runs[precision] = (model, seen, result)
    (m32, seen32, r32), (m16, seen16, r16) = runs["fp32"], runs["bf16"]
    assert seen32 == [torch.float32] * 2 and seen16 == [torch.bfloat16] * 2
    assert all(p.dtype == torch.float32 for p in m16.parameters())  # the optimiser steps fp32 weights
    assert all(math.isfinite(r["loss"]) for r in r16.history) and r16.iteration == 2
    assert not torch.equal(m32.backbone.body.conv1.weight, m16.backbone.body.conv1.weight)
    assert latest_checkpoint(tmp_path / "bf16").state["train_config"]["precision"] == "bf16"


def test_precision_must_be_one_of_the_choices():
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16, got 'fp16'"):
        TrainConfig(precision="fp16")
