"""Export of a grid's small results and putting them back: what a cell keeps, what trains again."""

import json

import gymnasium as gym
import pytest
import torch

from control.experiments import curriculum
from control.experiments.curriculum import load_policy, train_curriculum
from control.experiments.export import borrow_stages, export_cell, export_results, restore_cell
from control.experiments.figures import figure2
from control.experiments.runs import (
    RESTORED_POLICY, ExperimentError, last_stage_checkpoint, read_stage_record, recorded_sim_detector, run_name, stage_dir,
)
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


def test_a_put_back_stage_with_fewer_epochs_than_the_preset_trains_is_refused_not_counted_finished(tmp_path):
    """An export of a preset that trained a stage fewer epochs (2 here) than the command's (3) cannot go on (it
    has no checkpoint), and must not stand in Table 1 as the preset's cell: refused with the two ways out."""
    root, export = tmp_path / "root", tmp_path / "export"
    exported_cell(export, "cam-static", 0, 2, checkpoint(tmp_path))
    assert restore_cell(export, root, "cam-static", 0) == ["static-nodistr", "distractors"]
    with pytest.raises(ExperimentError, match=r"stage distractors was put back .* with 2 epochs, and the smoke "
                                              r"preset now trains 3.*--export NEW_FOLDER.*stage_epochs.distractors=2"):
        train_curriculum("cam-static", "smoke", 0, root, settings=["stage_epochs.distractors=3"], progress=None,
                         log=lambda _: None)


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


def test_the_evaluations_of_both_scene_sets_go_to_the_export_and_come_back(tmp_path):
    """A cell's evaluations on the validation scenes (eval/) and on the test scenes (eval-test/), with its own eye
    and with a random one (eval-test-random-camera/), are all exported, each into its own folder, with every summary and the real detector's episodes (the simulated detectors' left
    out, which the file says), and all are put back in a new checkout."""
    from control.experiments.export import restore_export

    root, export, again = tmp_path / "root", tmp_path / "export", tmp_path / "again"
    for st in ("static-nodistr", "distractors"):
        stage_files(stage_dir(root, "cam-static", 0, st), 2, 2)
    records = {folder: {"results": {"real": {"summary": {"success_rate": rate}, "episodes": [{"success": True}]},
                                    "simulated": {"summary": {"success_rate": 1.0}, "episodes": [{"success": True}]}}}
               for folder, rate in (("eval", 0.5), ("eval-test", 0.25), ("eval-test-random-camera", 0.125))}
    for folder, record in records.items():
        (root / folder / "cam-static" / "seed0").mkdir(parents=True)
        (root / folder / "cam-static" / "seed0" / "eval.json").write_text(json.dumps(record))
    written = export_cell(root, "cam-static", 0, export)
    assert {export / folder / "cam-static" / "seed0" / "eval.json" for folder in records} <= set(written)
    exported_cell(export, "cam-static", 0, 2, checkpoint(tmp_path))  # its finished stages and policy
    restore_export(export, again, log=lambda _: None)
    for folder, record in records.items():  # the real detector's episodes and every summary, no other episodes
        back = json.loads((again / folder / "cam-static" / "seed0" / "eval.json").read_text())
        assert back["results"]["real"] == record["results"]["real"] and back["episodes_kept"] == ["real"]
        assert back["results"]["simulated"] == {"summary": {"success_rate": 1.0}}


def test_a_corrupt_json_file_of_an_export_is_refused_naming_it_and_the_fix(tmp_path):
    """A truncated grid.json, eval.json or stage config.json of an export (`make paper --export DIR`) names the file
    and says to restore it from git or delete it, before anything is put back."""
    import pytest

    from control.experiments.export import restore_export
    from control.experiments.runs import ExperimentError

    export = tmp_path / "export"
    exported_cell(export, "cam-static", 0, 2, checkpoint(tmp_path))
    ev = export / "eval" / "cam-static" / "seed0" / "eval.json"
    ev.parent.mkdir(parents=True)
    for bad in (export / "grid.json", ev, export / "rl/cam-static/seed0/distractors/config.json"):
        good = bad.read_text() if bad.exists() else '{"cells": []}'
        bad.write_text('{"cells": [')  # cut off mid-file
        with pytest.raises(ExperimentError) as e:
            restore_export(export, tmp_path / "root", log=lambda _: None)
        line = str(e.value)
        assert "\n" not in line and str(bad) in line and "not valid JSON" in line, line
        assert "restore it from git" in line and "delete it" in line
        assert not (tmp_path / "root").exists()  # nothing put back
        bad.write_text(good)
    (export / "grid.json").write_text("[1]")  # JSON, but not the record
    with pytest.raises(ExperimentError, match="grid.json is not a JSON object"):
        restore_export(export, tmp_path / "root", log=lambda _: None)


def _trained_looking_checkpoint(tmp_path, variant):
    """An agent saved as `make rl` saves it, its normaliser moved off the identity so that it matters in acting."""
    import numpy as np

    from control.experiments.curriculum import build_stage
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS

    trainer, _ = build_stage(variant, VARIANTS[variant][1][-1], PRESET_CONFIGS["smoke"], 0, tmp_path / variant, {})
    rng = np.random.default_rng(0)
    dims = trainer.agent.dims
    trainer.agent.update_normalizers(rng.normal(3, 2, (50, dims["obs"])), rng.normal(-1, 1, (50, dims["goal"])),
                                     rng.normal(0, 1, (50, dims["privileged"])) if dims.get("privileged") else None)
    trainer.save()
    return trainer.checkpoint_path


def test_an_actor_only_export_acts_as_the_checkpoint_it_came_from_and_refuses_to_train(tmp_path):
    import numpy as np
    import pytest

    from control.agents import AgentConfigError
    from control.experiments.export import ACTOR_ONLY, export_policy

    ck = _trained_looking_checkpoint(tmp_path, "cam-active-abstr")
    full, compact = export_policy(ck, tmp_path / "full.pt"), export_policy(ck, tmp_path / "c.pt", actor_only=True)
    saved = torch.load(compact, weights_only=True)
    assert saved["format"] == ACTOR_ONLY and sorted(saved["agent"]) == sorted(
        ["identity", "agent_config", "ddpg_config", "actor", "normalizer", "updates"])
    assert {"rng", "agent_rng", "torch_rng", "history", "replay_index"}.isdisjoint(saved)
    assert compact.stat().st_size < 0.6 * full.stat().st_size
    env = gym.make("control.envs:OccludedPushDistractors-v0")
    agents = [load_policy(p, env)[0] for p in (ck, full, compact)]
    assert [a.actor_only for a in agents] == [False, False, True]
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        args = (obs["observation"][None], obs["desired_goal"][None], obs["image"][None])
        actions = [a.act(*args, explore=False) for a in agents]
        np.testing.assert_array_equal(actions[2], actions[0])
        np.testing.assert_array_equal(actions[1], actions[0])
    assert load_policy(compact, env)[1]["variant"] == "cam-active-abstr"
    env.close()
    with pytest.raises(AgentConfigError, match="actor only"):
        agents[2].state_dict()  # its critic is an untrained one: never saved as if trained
    with pytest.raises(AgentConfigError, match="actor only"):
        agents[2].update(None)
    from control.experiments.curriculum import build_stage
    from control.experiments.presets import PRESET_CONFIGS
    from control.experiments.variants import VARIANTS

    trainer, _ = build_stage("cam-active-abstr", VARIANTS["cam-active-abstr"][1][-1], PRESET_CONFIGS["smoke"], 0,
                             tmp_path / "next", {})
    trainer.init_from(full)  # a next stage starts from a full export
    with pytest.raises(AgentConfigError, match=f"{compact}: the policy holds the actor only"):
        trainer.init_from(compact)


def test_an_export_keeps_the_actor_only_for_a_final_policy_and_everything_where_a_stage_goes_on(tmp_path, capsys):
    """A finished cell's final policy is actor-only; the policy of a cell stopped mid-curriculum and the stages another
    variant takes keep their critics; the mid-curriculum cell put back from the export trains its next stage."""
    root, export = tmp_path / "root", tmp_path / "export"
    first, last = (stage_dir(root, "cam-static", 0, st) for st in ("static-nodistr", "distractors"))
    stage_files(first, 2, 2)
    stage_files(last, 1, 2)
    first.joinpath("checkpoint.pt").write_bytes(checkpoint(tmp_path / "a").read_bytes())
    last.joinpath("checkpoint.pt").write_bytes(checkpoint(tmp_path / "b").read_bytes())
    export_cell(root, "cam-static", 0, export)
    run = export / "rl" / "cam-static" / "seed0"
    assert "critic" in torch.load(run / "static-nodistr" / "policy.pt", weights_only=True)["agent"]
    # a new checkout: put back, the distractor stage trains from the full policy, then the finished cell is exported
    again = tmp_path / "again"
    assert restore_cell(export, again, "cam-static", 0) == ["static-nodistr"]
    summary = train_curriculum("cam-static", "smoke", 0, again, progress=None)
    assert [s["stage"] for s in summary] == ["static-nodistr", "distractors"] and "restored" not in summary[1]
    assert f"initialised from {stage_dir(again, 'cam-static', 0, 'static-nodistr') / RESTORED_POLICY}" in \
        capsys.readouterr().out
    export_cell(again, "cam-static", 0, export)
    final = torch.load(run / "policy.pt", weights_only=True)
    assert final["format"] == "actor-only" and "critic" not in final["agent"]
    assert not (run / "static-nodistr" / "policy.pt").exists()
    # the lent stage of cam-active-abstr (cam-active-abstr-vis goes on from active-nodistr) stays full
    policy = checkpoint(tmp_path, "cam-active-abstr")
    for st in ("static-nodistr", "active-nodistr", "distractors"):
        stage_files(stage_dir(root, "cam-active-abstr", 0, st), 2, 2)
        (stage_dir(root, "cam-active-abstr", 0, st) / "checkpoint.pt").write_bytes(policy.read_bytes())
    export_cell(root, "cam-active-abstr", 0, export)
    run = export / "rl" / "cam-active-abstr" / "seed0"
    assert "critic" in torch.load(run / "active-nodistr" / "policy.pt", weights_only=True)["agent"]
    assert "critic" not in torch.load(run / "policy.pt", weights_only=True)["agent"]


def test_a_borrowed_stage_is_exported_once_as_its_lenders_and_put_back_from_that_copy(tmp_path):
    """cam-active-abstr-vis takes cam-active-abstr's first two stages (`borrow_stages`): the export of both cells holds
    the lent active-nodistr policy once, the lender's, and the borrower put back in a new checkout finds it there."""
    root, export = tmp_path / "root", tmp_path / "export"
    policy = checkpoint(tmp_path, "cam-active-abstr")
    for st in ("static-nodistr", "active-nodistr", "distractors"):
        d = stage_dir(root, "cam-active-abstr", 0, st)
        stage_files(d, 2, 2)
        d.joinpath("config.json").write_text(json.dumps({**read_stage_record(d), "variant": "cam-active-abstr"}))
        (d / "checkpoint.pt").write_bytes(policy.read_bytes())
    assert borrow_stages(root, "cam-active-abstr-vis", 0) == ("cam-active-abstr", ["static-nodistr", "active-nodistr"])
    own = stage_dir(root, "cam-active-abstr-vis", 0, "distractors")
    stage_files(own, 2, 2)
    (own / "checkpoint.pt").write_bytes(policy.read_bytes())
    lender, borrower = (export / "rl" / v / "seed0" for v in ("cam-active-abstr", "cam-active-abstr-vis"))
    export_cell(root, "cam-active-abstr-vis", 0, export)  # alone: the borrower keeps the lent stage's policy
    assert (borrower / "active-nodistr" / "policy.pt").exists()
    export_results(root, ["cam-active-abstr-vis", "cam-active-abstr"], [0], export)  # both: the lender's copy only
    lent = lender / "active-nodistr" / "policy.pt"
    assert "critic" in torch.load(lent, weights_only=True)["agent"]
    assert not (borrower / "active-nodistr" / "policy.pt").exists() and (borrower / "policy.pt").exists()
    again = tmp_path / "again"
    assert restore_cell(export, again, "cam-active-abstr-vis", 0) == ["static-nodistr", "active-nodistr", "distractors"]
    put_back = stage_dir(again, "cam-active-abstr-vis", 0, "active-nodistr") / RESTORED_POLICY
    assert put_back.read_bytes() == lent.read_bytes()
    # an export whose lender holds another policy at that stage keeps the borrower's own copy
    lent.write_bytes(checkpoint(tmp_path / "other", "cam-active-abstr").read_bytes())
    export_cell(root, "cam-active-abstr-vis", 0, export)
    assert (borrower / "active-nodistr" / "policy.pt").exists()


def test_the_committed_full_policies_still_load_for_acting(tmp_path):
    from pathlib import Path

    committed = Path(__file__).resolve().parents[3] / "results/cpu/grid/rl/cam-active-abstr/seed2/active-nodistr/policy.pt"
    agent, record = load_policy(committed, gym.make("control.envs:OccludedPushDistractors-v0"))
    assert not agent.actor_only and record["variant"] == "cam-active-abstr"


def test_a_stage_trained_with_another_simulated_detector_or_settings_is_not_lent(tmp_path):
    root = tmp_path / "root"
    first = stage_dir(root, "cam-active-abstr", 1, "static-nodistr")
    stage_files(first, 2, 2)
    (first / "checkpoint.pt").write_bytes(checkpoint(tmp_path, "cam-active-abstr").read_bytes())
    record = json.loads((first / "config.json").read_text())
    calibrated = {"choice": "calibrated", "file": "c.json",
                  "params": {**recorded_sim_detector({})["params"], "p_of_v": {"x": [0.0, 1.0], "y": [0.5, 0.9]}}}
    (first / "config.json").write_text(json.dumps({**record, "sim_detector": calibrated}))
    assert borrow_stages(root, "cam-active-abstr-vis", 1) is None  # the borrower trains with the paper's p(v)
    assert borrow_stages(root, "cam-active-abstr-vis", 1, sim_detector=calibrated,
                         settings=["ddpg.batch_size=128"]) is None  # the lender had no --set
    assert borrow_stages(root, "cam-active-abstr-vis", 1, sim_detector=calibrated) == (
        "cam-active-abstr", ["static-nodistr"])


def test_an_export_holds_the_grid_entries_of_its_own_cells_not_every_cell_of_the_root(tmp_path):
    """A study's tagged cells train under the grid's root: exporting them writes their entries (and the time
    table of those) into the export's grid.json, beside the cells it held before, not the root's other cells."""
    from control.experiments.export import export_grid_entries
    from control.experiments.grid import Cell, record_cell

    root, export = tmp_path / "root", tmp_path / "export"
    stage = {"stage": "static-nodistr", "epochs": 12, "env_steps": 4000, "dir": "x"}
    for variant, seed, tag, wall in (("cam-active-abstr", 0, "", 600.0), ("cam-active-abstr", 0, "study", 500.0),
                                     ("cam-active-abstr", 1, "study", 400.0), ("cam-static", 0, "study", 300.0)):
        record_cell(root / "paper" / "grid.json", Cell(variant, seed),
                    {"wall_s": wall, "result": [{**stage, "wall_s": wall}]}, "local", 2, tag=tag)
    export_grid_entries(root, [("cam-static", 0)], export, "study")  # an earlier export of the study
    written = []
    export_grid_entries(root, [("cam-active-abstr", 1)], export, "study", written)
    cells = json.loads((export / "grid.json").read_text())["cells"]
    assert [(c["variant"], c.get("tag", ""), c["seed"]) for c in cells] == [
        ("cam-active-abstr", "study", 1), ("cam-static", "study", 0)]
    assert written == [export / "grid.json", export / "grid_time.md"]
    assert "| all | 2 | 0.2 |" in (export / "grid_time.md").read_text()  # 400 + 300 s of these two cells
    # export_results: the exported cells' entries only, whatever else the root's grid.json holds
    dest = tmp_path / "out"
    export_results(root, ["cam-active-abstr"], [0], dest, tag="study")
    cells = json.loads((dest / "grid.json").read_text())["cells"]
    assert [(c["variant"], c.get("tag", ""), c["seed"]) for c in cells] == [("cam-active-abstr", "study", 0)]
