"""A user's mistakes at the command line: one line naming the file or value, the fix, exit status 2,
never a traceback."""

import pytest

from data.generate import DatasetConfig, finalize, generate
from pipelines import camera_switch
from pipelines import dataset as dataset_stage
from pipelines import detector as detector_stage


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    err = [line for line in err if not line.startswith("warning")]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    cfg = DatasetConfig(n_train=2, n_val=1)
    generate(cfg, root, workers=1)
    finalize(cfg, root, {})
    return root


def test_unknown_backbone(tmp_path, capsys, tiny_dataset):
    rc = detector_stage.main(["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "d"),
                              "--backbone", "resnet9000"])
    line = _one_error_line(capsys)
    assert rc == 2 and "resnet9000" in line and "choose one of" in line


def test_negative_number_of_training_images(tmp_path, capsys):
    rc = dataset_stage.main(["--preset", "smoke", "--out", str(tmp_path / "ds"), "--n-train", "-3"])
    line = _one_error_line(capsys)
    assert rc == 2 and "n_train >= 1" in line and "--n-train" in line


@pytest.mark.parametrize("content", [b"", b"garbage bytes", b"\x80\x04K\x01."])
@pytest.mark.parametrize("suffix", [".pth", ".pkl"])
def test_garbage_or_truncated_weights_file(tmp_path, capsys, tiny_dataset, content, suffix):
    w = tmp_path / f"weights{suffix}"
    w.write_bytes(content)
    rc = detector_stage.main(["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "d"),
                              "--weights", str(w)])
    line = _one_error_line(capsys)
    assert rc == 2 and str(w) in line


def test_truncated_detector_checkpoint_on_resume(tmp_path, capsys, tiny_dataset):
    out = tmp_path / "d"
    out.mkdir()
    (out / "last.pt").write_bytes(b"PK\x03\x04 cut here")
    rc = detector_stage.main(["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)])
    line = _one_error_line(capsys)
    assert rc == 2 and str(out / "last.pt") in line and "not a readable detector checkpoint" in line


def test_truncated_detector_checkpoint_with_a_good_previous_one_resumes_from_it(tmp_path, capsys, tiny_dataset,
                                                                               monkeypatch):
    from perception import detector_stage as stage_library

    monkeypatch.setattr(stage_library, "evaluate_and_calibrate", lambda *a, **k: {
        "coco": {"overall": None, "v_at_least_0.3": None}, "inference_ms_per_image": 0.0})
    out = tmp_path / "d"
    args = ["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(out), "--checkpoint-every-s", "0",
            "--set", "detector.iters_per_epoch=3", "--set", "detector.warmup_iters=2"]
    # 3 iterations: last.pt after the 3rd, last.prev.pt after the 2nd
    assert detector_stage.main(args + ["--epochs", "1"]) == 0
    good = (out / "last.pt").read_bytes()
    (out / "last.pt").write_bytes(good[: len(good) // 3])
    capsys.readouterr()
    assert detector_stage.main(args + ["--epochs", "2"]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if line.startswith("warning")]
    assert len(warnings) == 1 and str(out / "last.pt") in warnings[0] and str(out / "last.prev.pt") in warnings[0]
    assert "Traceback" not in captured.err
    assert f"resuming {out / 'last.prev.pt'}: 0 of 2 epochs done, 2 iterations into the next" in captured.out
    log = (out / "train_log.csv").read_text().splitlines()
    assert [line.split(",")[:2] for line in log[1:]] == [["1", "3"], ["2", "6"]]


@pytest.mark.parametrize("flag, value, fix", [("--checkpoint-every-s", "-5", "checkpoint_every_s must be >= 0"),
                                              ("--checkpoint-every-s", "nan", "checkpoint_every_s must be >= 0"),
                                              ("--epochs", "0", "epochs and batch_size must be >= 1")])
def test_bad_training_length_or_checkpoint_interval(tmp_path, capsys, tiny_dataset, flag, value, fix):
    rc = detector_stage.main(["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "d"),
                              flag, value])
    line = _one_error_line(capsys)
    assert rc == 2 and f"{flag} {value}" in line and fix in line
    assert not (tmp_path / "d").exists()


def test_truncated_coco_file_in_a_finished_dataset(tmp_path, capsys):
    import shutil

    root = tmp_path / "ds"
    cfg = DatasetConfig(n_train=2, n_val=1)
    generate(cfg, root, workers=1)
    finalize(cfg, root, {})
    ann = root / "annotations" / "instances_val.json"
    good = ann.read_bytes()
    ann.write_bytes(good[: len(good) // 2])
    rc = detector_stage.main(["--preset", "smoke", "--dataset", str(root), "--out", str(tmp_path / "d")])
    line = _one_error_line(capsys)
    assert rc == 2 and str(ann) in line and "rerun `make dataset`" in line
    # the fix the message names works: rerunning the dataset stage rewrites the COCO files
    finalize(cfg, root, {})
    assert ann.read_bytes() == good
    shutil.rmtree(root)


@pytest.mark.parametrize("content", [b"", b"not a checkpoint"])
def test_camera_switch_on_a_garbage_checkpoint(tmp_path, capsys, content):
    ck = tmp_path / "checkpoint.pt"
    ck.write_bytes(content)
    rc = camera_switch.main([str(ck), "--episodes", "1"])
    err = [line for line in capsys.readouterr().err.strip().splitlines()]
    assert rc == 2 and len(err) == 1 and str(ck) in err[0] and "Traceback" not in err[0]


def test_a_dataset_folder_of_another_configuration_is_one_line(tmp_path, capsys):
    """The dataset stage end to end at three images (render, COCO, pycocotools check, gallery), then a
    second run into the same folder with another size is refused."""
    out = tmp_path / "ds"
    base = ["--preset", "smoke", "--out", str(out), "--workers", "1", "--n-val", "1"]
    assert dataset_stage.main(base + ["--n-train", "2"]) == 0
    printed = capsys.readouterr().out
    assert "dataset: 2 train + 1 val images" in printed and '"val_negatives"' in printed and "done:" in printed
    assert (out / "dataset.json").exists() and (out / "gallery.png").exists()
    rc = dataset_stage.main(base + ["--n-train", "3"])
    line = _one_error_line(capsys)
    assert rc == 2 and "another configuration" in line and str(out) in line


def test_paper_and_eval_with_an_unknown_variant_are_one_line(capsys):
    from pipelines import eval_real_detector, paper

    assert paper.main(["--preset", "smoke", "--variants", "cam-magic", "--seeds", "0"]) == 2
    assert "cam-magic" in _one_error_line(capsys)
    assert eval_real_detector.main(["--preset", "smoke", "--variants", "cam-magic"]) == 2
    assert "cam-magic" in _one_error_line(capsys)


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("stage", ["rl", "detector", "eval_real_detector"])
def test_device_cuda_without_a_gpu(tmp_path, capsys, tiny_dataset, stage):
    import importlib

    main = importlib.import_module(f"pipelines.{stage}").main
    argv = {"rl": ["--preset", "smoke", "--variant", "state"],
            "detector": ["--preset", "smoke", "--dataset", str(tiny_dataset), "--out", str(tmp_path / "d")],
            "eval_real_detector": ["--preset", "smoke", "--score-threshold", "0.5"]}[stage]
    rc = main(argv + ["--device", "cuda"])
    line = _one_error_line(capsys)
    assert rc == 2 and "--device cuda" in line and "--device cpu" in line


def test_a_sim_detector_file_that_is_no_calibration_is_one_line(tmp_path, capsys, monkeypatch):
    from pipelines import paper, rl

    monkeypatch.setattr(rl, "artifacts_dir", lambda preset: tmp_path / preset)
    monkeypatch.setattr(paper, "artifacts_dir", lambda preset: tmp_path / preset)
    bad = tmp_path / "README.md"
    bad.write_text("# not a calibration\n")
    assert rl.main(["--preset", "smoke", "--variant", "state", "--sim-detector", str(bad)]) == 2
    line = _one_error_line(capsys)
    assert str(bad) in line and "not JSON" in line and "`make detector`" in line and "paper|calibrated|auto" in line
    # the grid checks it before any cell starts (a Ray task would report it as a failed cell)
    assert paper.main(["--preset", "smoke", "--variants", "state", "--seeds", "0", "--sim-detector", str(bad)]) == 2
    assert str(bad) in _one_error_line(capsys)
    assert not (tmp_path / "smoke" / "rl").exists()


def test_a_setting_of_the_wrong_type_is_one_line_naming_the_type(tmp_path, capsys, monkeypatch):
    from pipelines import rl

    monkeypatch.setattr(rl, "artifacts_dir", lambda preset: tmp_path / preset)
    assert rl.main(["--preset", "smoke", "--variant", "state", "--set", "ddpg.batch_size=abc"]) == 2
    assert "ddpg.batch_size takes an int, got 'abc'" in _one_error_line(capsys)


def test_a_corrupt_grid_json_of_an_export_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    from pipelines import paper

    monkeypatch.setattr(paper, "artifacts_dir", lambda preset: tmp_path / preset)
    export = tmp_path / "export"
    export.mkdir()
    (export / "grid.json").write_text('{"cells": [{"variant": ')
    rc = paper.main(["--preset", "smoke", "--variants", "state", "--seeds", "0", "--engine", "local", "--export",
                     str(export)])
    line = _one_error_line(capsys)
    assert rc == 2 and str(export / "grid.json") in line and "restore it from git" in line
