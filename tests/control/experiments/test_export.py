"""Export of a grid's small results and putting them back: what a cell keeps, what trains again."""

import gymnasium as gym
import torch

from control.experiments import curriculum
from control.experiments.curriculum import load_policy, train_curriculum
from control.experiments.export import borrow_stages, export_cell, export_results, restore_cell
from control.experiments.figures import figure2
from control.experiments.runs import RESTORED_POLICY, last_stage_checkpoint, read_stage_record, run_name, stage_dir
from tests.control.experiments.run_folders import checkpoint, exported_cell, progress, stage_files


def test_a_tagged_run_is_drawn_and_exported_from_its_own_folders(tmp_path):
    """`make paper ARGS="--tag T"` reads rl/<variant>+T/ for Fig. 2 and exports it under that name; the
    untagged run of the same variant is not mixed in."""
    for tag, ys in (("t", [0.5, 0.6]), ("", [0.0, 0.0])):
        base = tmp_path / "rl" / run_name("cam-static", tag) / "seed0"
        progress(base / "static-nodistr", [100, 200], ys)
        progress(base / "distractors", [50, 120], ys)
    rows = figure2("smoke", tmp_path, [0], tmp_path / "paper", tag="t")
    assert rows and {r["variant"] for r in rows} == {"cam-static"}
    assert max(r["success_mean"] for r in rows) == 0.6
    written = export_results(tmp_path, ["cam-static"], [0], tmp_path / "out", tag="t")
    exported = tmp_path / "out" / "rl" / "cam-static+t" / "seed0" / "distractors" / "progress.csv"
    assert exported in written and exported.read_text() == (
        tmp_path / "rl" / "cam-static+t" / "seed0" / "distractors" / "progress.csv").read_text()


def test_a_finished_cell_of_an_export_is_put_back_and_its_stages_are_not_trained_again(tmp_path, monkeypatch):
    """A new checkout keeps only results/: `make paper --export results/...` puts the cells that finished
    there back, `train_curriculum` skips their stages and evaluation takes the exported policy."""
    root, export = tmp_path / "root", tmp_path / "export"
    ck = checkpoint(tmp_path)
    exported_cell(export, "cam-static", 0, 2, ck)
    assert restore_cell(export, root, "cam-static", 0) == ["static-nodistr", "distractors"]
    assert restore_cell(export, root, "cam-static", 0) == []  # root's run is never overwritten

    def no_training(*a, **k):
        raise AssertionError("a restored stage was built for training")

    monkeypatch.setattr(curriculum, "build_stage", no_training)
    summary = train_curriculum("cam-static", "smoke", 0, root, progress=None, log=lambda _: None)
    assert [(s["stage"], s["epochs"], s["env_steps"], s["wall_s"], s["restored"]) for s in summary] == [
        ("static-nodistr", 2, 200, 60.0, True), ("distractors", 2, 200, 61.0, True)]
    last = last_stage_checkpoint(root, "cam-static", 0)
    assert last.name == RESTORED_POLICY and last.read_bytes() == (export / "rl/cam-static/seed0/policy.pt").read_bytes()
    agent, record = load_policy(last, gym.make("control.envs:OccludedPush-v0"))
    assert record["variant"] == "cam-static"


def test_a_cell_exported_mid_curriculum_goes_on_from_its_last_finished_stage(tmp_path, capsys):
    root, export = tmp_path / "root", tmp_path / "export"
    exported_cell(export, "cam-static", 1, 1, checkpoint(tmp_path))  # distractors stopped after 1 of 2 epochs
    assert restore_cell(export, root, "cam-static", 1) == ["static-nodistr"]
    assert not stage_dir(root, "cam-static", 1, "distractors").exists()  # its epoch is not kept
    summary = train_curriculum("cam-static", "smoke", 1, root, progress=None, log=lambda _: None)
    assert [s["stage"] for s in summary] == ["static-nodistr", "distractors"] and summary[0]["restored"]
    trained = stage_dir(root, "cam-static", 1, "distractors")
    assert "restored" not in summary[1] and summary[1]["epochs"] == read_stage_record(trained)["loop"]["epochs"]
    restored = stage_dir(root, "cam-static", 1, "static-nodistr") / RESTORED_POLICY
    assert f"initialised from {restored} (weights + normaliser" in capsys.readouterr().out  # the trainer's log


def test_a_cell_put_back_from_an_export_goes_on_with_the_detector_it_began_with(tmp_path):
    """The smoke and cpu presets train with the calibration of `make detector` where it exists; a cell of an
    export that began with the paper's p(v) (a record from before the option) still finishes with it."""
    from perception.detector import PiecewiseLinear, SimulatedDetectorParams

    root, export = tmp_path / "root", tmp_path / "export"
    exported_cell(export, "cam-static", 1, 1, checkpoint(tmp_path))
    restore_cell(export, root, "cam-static", 1)
    (root / "detector").mkdir(parents=True)
    SimulatedDetectorParams(detection_probability=PiecewiseLinear((0.0, 1.0), (0.0, 0.5)), source="test").to_json(
        root / "detector" / "calibration.json")
    train_curriculum("cam-static", "smoke", 1, root, progress=None, log=lambda _: None)
    trained = read_stage_record(stage_dir(root, "cam-static", 1, "distractors"))
    assert trained["sim_detector"]["choice"] == "paper"
    assert SimulatedDetectorParams.from_dict(trained["sim_detector"]["params"]) == SimulatedDetectorParams()
    train_curriculum("cam-static", "smoke", 2, root, progress=None, log=lambda _: None)  # a new cell
    fresh = read_stage_record(stage_dir(root, "cam-static", 2, "static-nodistr"))
    assert fresh["sim_detector"]["choice"] == "calibrated" and fresh["sim_detector"]["params"]["source"] == "test"


def test_an_exported_cell_keeps_one_policy_the_final_one_or_the_one_to_go_on_from(tmp_path):
    root, export = tmp_path / "root", tmp_path / "export"
    first, last = (stage_dir(root, "cam-static", 0, st) for st in ("static-nodistr", "distractors"))
    stage_files(first, 2, 2)
    stage_files(last, 1, 2)
    for d in (first, last):
        (d / "checkpoint.pt").write_bytes(checkpoint(tmp_path / d.name).read_bytes())
    run = export / "rl" / "cam-static" / "seed0"
    export_cell(root, "cam-static", 0, export)
    assert (run / "static-nodistr" / "policy.pt").exists() and not (run / "policy.pt").exists()
    stage_files(last, 2, 2)  # the last stage finishes
    export_cell(root, "cam-static", 0, export)
    assert (run / "policy.pt").exists() and not (run / "static-nodistr" / "policy.pt").exists()


def test_only_finished_shared_stages_are_taken_and_never_over_a_run_of_the_cells_own(tmp_path):
    root = tmp_path / "root"
    first, second = (stage_dir(root, "cam-active-abstr", 1, st) for st in ("static-nodistr", "active-nodistr"))
    stage_files(first, 2, 2)
    (first / "checkpoint.pt").write_bytes(checkpoint(tmp_path, "cam-active-abstr").read_bytes())
    stage_files(second, 1, 2)  # stopped mid-way: not the same run yet
    (second / "checkpoint.pt").write_bytes(b"not a finished stage")
    assert borrow_stages(root, "cam-active-abstr-vis", 1) == ("cam-active-abstr", ["static-nodistr"])
    taken = stage_dir(root, "cam-active-abstr-vis", 1, "static-nodistr") / RESTORED_POLICY
    assert "critic_opt" not in torch.load(taken, weights_only=True)["agent"]  # the policy, not the optimiser
    assert not stage_dir(root, "cam-active-abstr-vis", 1, "active-nodistr").exists()
    assert borrow_stages(root, "cam-active-abstr-vis", 1) is None  # it has a run of its own now
    assert borrow_stages(root, "cam-active-abstr-vis", 2) is None  # nothing trained at that seed
    assert borrow_stages(root, "cam-active-full", 1) is None  # another architecture
