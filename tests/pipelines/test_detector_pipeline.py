"""The detector stage's bad-input handling, and (slow) the smoke run end to end."""

import json

import pytest

from data.generate import DatasetConfig, finalize, generate
from pipelines import detector as stage


def test_missing_dataset_names_the_make_target(tmp_path, capsys):
    assert stage.main(["--preset", "smoke", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "det")]) == 2
    assert "run `make dataset`" in capsys.readouterr().err


def test_dataset_of_another_image_size_is_refused(tmp_path, capsys):
    from control.sim import WorldConfig

    cfg = DatasetConfig(n_train=2, n_val=1, world=WorldConfig(image_size_px=32))
    generate(cfg, tmp_path, workers=1)
    finalize(cfg, tmp_path, {})
    assert stage.main(["--preset", "smoke", "--dataset", str(tmp_path), "--out", str(tmp_path / "det")]) == 2
    assert "32x32 images but 64x64 are needed" in capsys.readouterr().err


def test_weights_of_another_backbone_are_refused(tmp_path, capsys):
    import torch
    import torchvision

    cfg = DatasetConfig(n_train=2, n_val=1)
    generate(cfg, tmp_path / "ds", workers=1)
    finalize(cfg, tmp_path / "ds", {})
    w = tmp_path / "r34.pth"
    torch.save(torchvision.models.resnet34(weights=None).state_dict(), w)
    rc = stage.main(["--preset", "smoke", "--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "det"), "--weights", str(w)])
    assert rc == 2 and "does not match this backbone" in capsys.readouterr().err
    assert not (tmp_path / "det" / "last.pt").exists()


@pytest.mark.slow
def test_smoke_detector_run_trains_resumes_and_writes_its_products(tmp_path):
    cfg = DatasetConfig(n_train=24, n_val=8)
    generate(cfg, tmp_path / "ds", workers=1)
    finalize(cfg, tmp_path / "ds", {})
    args = ["--preset", "smoke", "--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "det"), "--epochs", "1"]
    assert stage.main(args) == 0
    assert stage.main(args[:-1] + ["2"]) == 0  # resumes from epoch 1
    log = (tmp_path / "det" / "train_log.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in log[1:]] == ["1", "2"]
    metrics = json.loads((tmp_path / "det" / "metrics.json").read_text())
    assert {"overall", "v_at_least_0.3"} <= set(metrics["coco"])
    from perception.detector import SimulatedDetectorParams

    SimulatedDetectorParams.from_json(tmp_path / "det" / "calibration.json")
    for f in ("detection_rate_vs_v.png", "predictions.png", "last.pt"):
        assert (tmp_path / "det" / f).stat().st_size > 0


def test_empty_training_split_is_refused(tmp_path, capsys):
    cfg = DatasetConfig(n_train=2, n_val=1)
    generate(cfg, tmp_path, workers=1)
    finalize(cfg, tmp_path, {})
    path = tmp_path / "annotations" / "instances_train.json"
    coco = json.loads(path.read_text())
    coco["images"], coco["annotations"] = [], []
    path.write_text(json.dumps(coco))
    assert stage.main(["--preset", "smoke", "--dataset", str(tmp_path), "--out", str(tmp_path / "det")]) == 2
    assert "empty training split" in capsys.readouterr().err
