"""The detector stage as a library call (perception.detector_stage): the configuration its init weights give (a
command line's overrides: tests/control/experiments/test_registry.py), the errors a user can fix, and
train_and_calibrate end to end on a hand-made toy dataset (the smoke preset's ResNet-18, one epoch of 3 iterations)
with an injected progress factory."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image

from perception.detector_stage import (
    DETECTOR_PRESETS, DetectorStageError, evaluate_snapshots, headline_metrics, schedule_differences, table_top_z,
    train_and_calibrate, with_init_weights,
)
from perception.frcnn import DetectorModelConfig

MANIFEST = {"config": {"world": {"table_center_m": [0.0, 0.0, 0.4], "table_half_size_m": [0.5, 0.5, 0.02]}},
            "info": {"toy": True}}


def test_init_weights_make_the_model_pretrained(tmp_path):
    base = DETECTOR_PRESETS["cpu"]
    assert with_init_weights(base) == base  # no init weights: the cpu preset as it is (it trains from scratch)
    pth = with_init_weights(base, weights=tmp_path / "w.pth")
    assert pth.model.pretrained and pth.model.box_head_dim == 1024 and not pth.model.stride_in_1x1
    assert pth.model.fpn_channels == 256  # torchvision's, whatever the preset's FPN width
    pkl = with_init_weights(base, weights=tmp_path / "w.pkl")
    assert pkl.model.pretrained and pkl.model.stride_in_1x1
    coco = with_init_weights(replace(base, model=replace(base.model, backbone="resnet50")), torchvision_coco=True)
    assert coco.model.backbone == "resnet50" and coco.model.pretrained


def test_the_paper_preset_without_weights_trains_from_scratch_and_says_so():
    lines = []
    cfg = with_init_weights(DETECTOR_PRESETS["paper"], warn=lines.append)
    assert not cfg.model.pretrained and cfg.train.heads_only_epochs == 0
    assert len(lines) == 1 and "trains from scratch" in lines[0]
    lines.clear()
    coco_init = with_init_weights(DETECTOR_PRESETS["paper"], weights="r101.pkl", warn=lines.append)
    assert coco_init.train.heads_only_epochs == 5
    assert not lines


def test_table_top_z():
    assert table_top_z(MANIFEST) == pytest.approx(0.42)


def _toy_split(root, split, n, rng):
    images, anns = [], []
    for i in range(n):
        img = rng.integers(0, 60, (64, 64, 3), dtype=np.uint8)
        x, y = (int(v) for v in rng.integers(4, 44, 2))
        img[y:y + 14, x:x + 14] = (220, 40, 40)
        name = f"{split}/{i}.png"
        Image.fromarray(img).save(root / "images" / name)
        v = float(rng.uniform(0.2, 1.0))
        images.append({"id": 100 + i, "file_name": name, "width": 64, "height": 64, "amodal_bbox": [x, y, 14, 14],
                       "visible_fraction": v, "camera_position": [0.0, 0.0, 1.5], "camera_fovy_deg": 45.0,
                       "camera_rotation": np.eye(3).ravel().tolist(), "cube_xyz": [0.0, 0.0, 0.44]})
        anns.append({"id": i, "image_id": 100 + i, "category_id": 1, "bbox": [x, y, 14, 14], "area": 196,
                     "iscrowd": 0, "visible_fraction": v})
    coco = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "cube"}]}
    (root / "annotations" / f"instances_{split}.json").write_text(json.dumps(coco))


@pytest.fixture(scope="module")
def toy_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    for d in ("images/train", "images/val", "annotations"):
        (root / d).mkdir(parents=True)
    rng = np.random.default_rng(0)
    _toy_split(root, "train", 8, rng)
    _toy_split(root, "val", 2, rng)
    return root


def _smoke(epochs=1, **train):
    """The smoke preset's model at 3 iterations an epoch (the toy dataset's 8 images)."""
    base = DETECTOR_PRESETS["smoke"]
    return replace(base, train=replace(base.train, epochs=epochs, **{"iters_per_epoch": 3, "warmup_iters": 2, **train}))


class _Bars:
    """A progress factory that records what it was asked for and every update."""

    def __init__(self):
        self.opened, self.updates = [], {}

    def __call__(self, total, desc, initial=0, unit="img"):
        self.opened.append((desc, total, initial, unit))
        self.updates[desc] = 0
        bars = self

        class Bar:
            def update(self, k=1):
                bars.updates[desc] += k

            def set_postfix(self, *a, **k):
                pass

            def close(self):
                pass

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                pass

        return Bar()


def test_train_and_calibrate_trains_evaluates_and_writes_its_products(toy_dataset, tmp_path):
    torch.set_num_threads(2)
    cfg, out, bars, said = _smoke(), tmp_path / "det", _Bars(), []
    result = train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                                 preset_name="smoke", log=said.append, warn=said.append, progress=bars)
    assert bars.opened == [("training", 3, 0, "it"), ("evaluating", 2, 0, "img")]
    assert bars.updates == {"training": 3, "evaluating": 2} and not said
    for f in ("last.pt", "train_log.csv", "metrics.json", "calibration.json", "detection_rate_vs_v.png",
              "predictions.png"):
        assert (out / f).stat().st_size > 0, f
    assert any((out / "tb").iterdir())
    written = json.loads((out / "metrics.json").read_text())
    assert DetectorModelConfig.from_dict(written["model_config"]) == cfg.model
    assert written["run_info"]["preset"] == "smoke"
    assert (written["train_images"], written["val_images"], result["train_images"]) == (8, 2, 8)
    assert set(headline_metrics(result)) >= {"AP", "AP_v>=0.3", "inference_ms_per_image"}
    # finished: a second call only evaluates (no training bar), and says it resumed
    bars = _Bars()
    train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                        preset_name="smoke", log=said.append, progress=bars)
    assert [b[0] for b in bars.opened] == ["evaluating"]
    assert said == [f"resuming {out / 'last.pt'}: 1 of 1 epochs done"]
    # a checkpoint of another model configuration is refused, naming the fix
    other = replace(cfg.model, box_head_dim=64)
    with pytest.raises(DetectorStageError, match="another model configuration; use another --out"):
        train_and_calibrate(other, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0, preset_name="smoke")
    # ... and so is one of another schedule (another learning rate, warm-up, ...), unless evaluated as it is
    other_lr = replace(cfg.train, lr=cfg.train.lr * 2)
    with pytest.raises(DetectorStageError, match=r"another schedule \(lr .* \(now .*\)\).*another --out"):
        train_and_calibrate(cfg.model, other_lr, cfg.score_threshold, toy_dataset, MANIFEST, out, 0, preset_name="smoke")
    again = train_and_calibrate(cfg.model, other_lr, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                                preset_name="smoke", eval_only=True)
    assert again["train_config"]["lr"] == cfg.train.lr  # the record is the run's own schedule
    assert not schedule_differences(cfg.train.to_dict(), replace(cfg.train, epochs=2))  # more epochs extend it
    assert schedule_differences(replace(cfg.train, epochs=3).to_dict(), cfg.train) == ["epochs 3 (now 1)"]
    snap = replace(cfg.train, snapshot_every_iters=5, checkpoint_every_s=1.0)  # these do not change the run
    train_and_calibrate(cfg.model, snap, cfg.score_threshold, toy_dataset, MANIFEST, out, 0, preset_name="smoke")


def test_a_run_records_the_precision_it_trained_in_and_is_not_finished_in_another(toy_dataset, tmp_path,
                                                                                     monkeypatch):
    import perception.devices

    cfg, out = _smoke(precision="auto"), tmp_path / "det"
    monkeypatch.setattr(perception.devices, "native_bf16", lambda device: True)  # 'auto' resolves to bf16
    first = train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                                preset_name="smoke")
    assert first["precision_resolved"] == "bf16" and first["train_config"]["precision"] == "auto"
    # the same setting on a machine without native bf16 would finish the run in fp32: refused, naming the fix
    monkeypatch.setattr(perception.devices, "native_bf16", lambda device: False)
    longer = replace(cfg.train, epochs=2)
    with pytest.raises(DetectorStageError, match=r"trained in bf16 and this run would go on in fp32 .*"
                                                 r"--set detector.precision=bf16"):
        train_and_calibrate(cfg.model, longer, cfg.score_threshold, toy_dataset, MANIFEST, out, 0, preset_name="smoke")
    # evaluating it there is fine, and the record keeps the dtype it trained in
    again = train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                                preset_name="smoke", eval_only=True)
    assert again["precision_resolved"] == "bf16"
    assert json.loads((out / "metrics.json").read_text())["precision_resolved"] == "bf16"


def test_a_finished_fp32_run_is_reused_under_auto_and_an_unfinished_one_is_not_resumed_in_bf16(toy_dataset, tmp_path,
                                                                                                monkeypatch):
    import perception.devices

    fp32, out = _smoke(precision="fp32"), tmp_path / "det"
    train_and_calibrate(fp32.model, fp32.train, fp32.score_threshold, toy_dataset, MANIFEST, out, 0, preset_name="smoke")
    trained = (out / "last.pt").stat().st_mtime_ns
    monkeypatch.setattr(perception.devices, "native_bf16", lambda device: True)  # 'auto' resolves to bf16
    auto = replace(fp32.train, precision="auto")
    assert not schedule_differences(fp32.train.to_dict(), auto)  # the setting alone is no other schedule
    # finished: reused as it is (a preset that moved to 'auto' keeps the detector it has), nothing trained again
    again = train_and_calibrate(fp32.model, auto, fp32.score_threshold, toy_dataset, MANIFEST, out, 0,
                                preset_name="smoke")
    assert again["precision_resolved"] == "fp32" and (out / "last.pt").stat().st_mtime_ns == trained
    # unfinished (more epochs): going on in bf16 would mix two dtypes, refused with the setting that finishes it
    with pytest.raises(DetectorStageError, match=r"trained in fp32 and this run would go on in bf16 .*"
                                                 r"--set detector.precision=fp32"):
        train_and_calibrate(fp32.model, replace(auto, epochs=2), fp32.score_threshold, toy_dataset, MANIFEST, out, 0,
                            preset_name="smoke")


def test_eval_only_without_a_checkpoint_names_the_make_target(toy_dataset, tmp_path):
    cfg = _smoke()
    with pytest.raises(DetectorStageError, match="train first with `make detector`"):
        train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, tmp_path / "det", 0,
                            preset_name="smoke", eval_only=True)


def test_an_empty_training_split_writes_nothing(toy_dataset, tmp_path):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(toy_dataset, root)
    path = root / "annotations" / "instances_train.json"
    coco = json.loads(path.read_text())
    coco["images"], coco["annotations"] = [], []
    path.write_text(json.dumps(coco))
    cfg = _smoke()
    with pytest.raises(DetectorStageError, match="empty training split"):
        train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, root, MANIFEST, tmp_path / "det", 0,
                            preset_name="smoke")
    assert not (tmp_path / "det").exists()


def test_snapshots_are_measured_against_iterations_and_the_last_row_is_the_stages_own_evaluation(toy_dataset,
                                                                                                tmp_path):
    from perception.coco_data import CocoCubeDataset

    torch.set_num_threads(2)
    cfg, out = _smoke(1, snapshot_every_iters=1), tmp_path / "det"
    assert cfg.train.snapshot_every_iters == 1
    result = train_and_calibrate(cfg.model, cfg.train, cfg.score_threshold, toy_dataset, MANIFEST, out, 0,
                                 preset_name="smoke")
    rows = evaluate_snapshots(out, CocoCubeDataset(toy_dataset, "val"), cfg.score_threshold,
                              table_top_z(MANIFEST) + 0.03)
    assert [(r["checkpoint"], r["iteration"]) for r in rows] == [
        ("iter000001.pt", 1), ("iter000002.pt", 2), ("iter000003.pt", 3), ("last.pt", 3)]
    assert [r["iteration_ratio"] for r in rows] == pytest.approx([1 / 3, 2 / 3, 1, 1])
    # the last snapshot holds the final weights, and the final row is what the stage measured itself
    assert {k: v for k, v in rows[2].items() if k not in ("checkpoint", "eval_s", "train_min")} == \
        {k: v for k, v in rows[3].items() if k not in ("checkpoint", "eval_s", "train_min")}
    assert rows[3]["AP50_v>=0.3"] == result["coco"]["v_at_least_0.3"]["AP50"]
    assert rows[3]["AP"] == result["coco"]["overall"]["AP"]
    in_view = [r for r in result["detection_vs_visibility"] if r["n"]]
    assert rows[3]["detection_rate_in_view"] == pytest.approx(
        sum(r["detection_rate"] * r["n"] for r in in_view) / sum(r["n"] for r in in_view))
    assert rows[3]["AP50_v>=0.3_minus_final"] == 0
