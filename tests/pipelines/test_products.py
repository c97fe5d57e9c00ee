"""The smoke check (`python -m pipelines.pipeline --check`): it passes on the products the stages
write and fails, naming the product, on a corrupt one.

The products are made once per pytest run (one fixture for the whole run) at toy sizes, by the stages' own
code where that is fast (the RL curriculum of cam-static trained for one smoke epoch per stage, the
real-detector evaluation, Table 1 and Fig. 2) and by hand where training would be slow (a tiny dataset, an
untrained detector checkpoint in `make detector`'s format with its metrics and calibration, at score threshold 0 so
that it fires on every frame, as the check requires of a real detector)."""

import json
import shutil

import pytest
import torch

from control.experiments.evaluation import EVAL_PRESETS
from control.experiments.paper import run_paper
from control.experiments.runs import stage_dir
from control.experiments.variants import VARIANTS
from pipelines import dataset as dataset_stage
from perception.detector_stage import DETECTOR_PRESETS
from pipelines import eval_real_detector, paper, pipeline, rl

PRESET, VARIANT, SEED = "smoke", "cam-static", 0
MODULES = (pipeline, rl, eval_real_detector, paper, dataset_stage)


def _point_artifacts_at(mp, root):
    for m in MODULES:
        mp.setattr(m, "artifacts_dir", lambda preset, root=root: root / preset)


def _save_detector(path, cfg):
    from data.io import save_torch
    from perception.frcnn import build_model

    torch.manual_seed(0)
    save_torch(path, {"model": build_model(cfg).state_dict(), "epoch": 1, "iteration": 1,
                      "model_config": cfg.to_dict(), "train_config": {}, "init": None})


@pytest.fixture(scope="session")
def products(tmp_path_factory):
    from data.generate import DatasetConfig, finalize, generate
    from perception.detector import SimulatedDetectorParams

    root = tmp_path_factory.mktemp("artifacts")
    torch.set_num_threads(2)
    with pytest.MonkeyPatch.context() as mp:
        _point_artifacts_at(mp, root)
        # dataset (by hand: a few images)
        ds_cfg = DatasetConfig(n_train=2, n_val=2)
        ds = root / DETECTOR_PRESETS[PRESET].dataset_preset / "dataset"
        generate(ds_cfg, ds, workers=1)
        finalize(ds_cfg, ds, {})
        # detector (by hand: untrained, in `make detector`'s format; its top box scores above 0 on every frame)
        det = root / PRESET / "detector"
        _save_detector(det / "last.pt", DETECTOR_PRESETS[PRESET].model)
        (det / "metrics.json").write_text(json.dumps({
            "coco": {"overall": {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "n_images": 2}}, "score_threshold": 0.0}))
        SimulatedDetectorParams().to_json(det / "calibration.json")
        # rl, eval-real-detector, Table 1 and Fig. 2: the stages themselves
        assert rl.main(["--preset", PRESET, "--variant", VARIANT, "--seed", str(SEED), "--epochs", "1"]) == 0
        from dataclasses import replace

        run_paper(PRESET, root / PRESET, [VARIANT], [SEED], train=False,
                  eval_cfg=replace(EVAL_PRESETS[PRESET], episodes=1, videos=1))
    return root


@pytest.fixture
def artifacts(products, tmp_path, monkeypatch):
    """A private copy of the products, where the pipeline's stages are no-ops (all is done)."""
    root = tmp_path / "artifacts"
    shutil.copytree(products, root)
    _point_artifacts_at(monkeypatch, root)
    monkeypatch.setattr(pipeline, "build_dataset", lambda *a, **k: {})
    monkeypatch.setattr(pipeline, "_detector_stage", lambda preset, out, device="auto", settings=None: 0)
    monkeypatch.setattr(pipeline, "run_paper", lambda *a, **k: root / PRESET / "paper")
    return root / PRESET


def _check(capsys):
    rc = pipeline.main(["--preset", PRESET, "--variant", VARIANT, "--seed", str(SEED), "--check"])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_check_passes_on_the_products_the_stages_write(artifacts, capsys):
    rc, out, err = _check(capsys)
    assert rc == 0, err
    assert "all present and well-formed" in out
    checked = pipeline.check_products(PRESET, VARIANT, SEED)
    for stage in VARIANTS[VARIANT][1]:
        assert str(stage_dir(artifacts, VARIANT, SEED, stage.name) / "checkpoint.pt") in checked
    for rel in ("detector/last.pt", "detector/metrics.json", "detector/calibration.json",
                f"eval/{VARIANT}/seed{SEED}/eval.json", "paper/table1.md", "paper/fig2.png"):
        assert str(artifacts / rel) in checked


def test_the_pipeline_trains_with_the_simulated_detector_it_is_given(artifacts, monkeypatch):
    seen = []
    monkeypatch.setattr(pipeline, "run_paper", lambda *a, **k: seen.append(k.get("sim_detector")) or artifacts / "paper")
    argv = ["--preset", PRESET, "--variant", VARIANT, "--seed", str(SEED)]
    assert pipeline.main(argv) == 0 and pipeline.main(argv + ["--sim-detector", "calibrated"]) == 0
    assert seen == [None, "calibrated"]  # None: the preset's own choice


def _rl_checkpoint(root, stage="distractors"):
    return stage_dir(root, VARIANT, SEED, stage) / "checkpoint.pt"


def _policy_of_another_agent(root):
    """Readable as an RL checkpoint, but load_policy refuses it (another architecture)."""
    path = _rl_checkpoint(root)
    ck = torch.load(path, map_location="cpu", weights_only=True)
    ck["agent"]["identity"]["architecture"] = "cam-active-full"
    torch.save(ck, path)
    return path


def _detector_for_32px(root):
    """Loads (the weights do not depend on the image size), but cannot run on the 64 px images."""
    from dataclasses import replace

    path = root / "detector" / "last.pt"
    _save_detector(path, replace(DETECTOR_PRESETS[PRESET].model, image_size_px=32))
    return path


def _edit_metrics(root, **changes):
    path = root / "detector" / "metrics.json"
    m = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            del m[k]
        else:
            m[k] = v
    path.write_text(json.dumps(m))
    return path


def _detector_that_never_fired(root):
    """An evaluation whose real detector fired on no step (as a detector that detects nothing)."""
    path = root / "eval" / VARIANT / f"seed{SEED}" / "eval.json"
    result = json.loads(path.read_text())
    result["results"]["real"]["summary"]["detection_rate"] = 0.0
    path.write_text(json.dumps(result))
    return path


def _truncated(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _overwritten(path, data: bytes):
    path.write_bytes(data)
    return path


CORRUPTIONS = {
    "rl checkpoint truncated": lambda root: _truncated(_rl_checkpoint(root, "static-nodistr")),
    "rl checkpoint load_policy refuses": _policy_of_another_agent,
    "detector checkpoint truncated": lambda root: _truncated(root / "detector" / "last.pt"),
    "detector cannot run on the images": _detector_for_32px,
    "score threshold missing": lambda root: _edit_metrics(root, score_threshold=None),
    "score threshold in percent": lambda root: _edit_metrics(root, score_threshold=98.0),
    "calibration corrupt": lambda root: _overwritten(root / "detector" / "calibration.json", b"{}"),
    "real detector never fired": _detector_that_never_fired,
    "eval.json corrupt": lambda root: _overwritten(root / "eval" / VARIANT / f"seed{SEED}" / "eval.json", b"{"),
    "figure corrupt": lambda root: _overwritten(root / "paper" / "fig2.png", b"not a png"),
}


@pytest.mark.parametrize("corruption", list(CORRUPTIONS))
def test_check_fails_naming_the_corrupt_product(artifacts, capsys, corruption):
    path = CORRUPTIONS[corruption](artifacts)
    rc, out, err = _check(capsys)
    assert rc == 1, f"the check passed on: {corruption}"
    assert "product check failed" in err
    assert str(path) in err, err


def test_product_check_names_what_is_missing(tmp_path, monkeypatch):
    from data.generate import DatasetError
    from pipelines import pipeline

    monkeypatch.setattr(pipeline, "artifacts_dir", lambda preset: tmp_path / preset)
    with pytest.raises(DatasetError, match="make dataset"):
        pipeline.check_products("smoke", "cam-static", 0)
