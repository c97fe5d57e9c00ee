"""run_paper: a grid exported cell by cell, put back from its export, cells that take another variant's stages."""

import csv
import json

from control.experiments import paper
from control.experiments.grid import Cell
from control.experiments.export import borrow_stages, export_cell
from control.experiments.grid import record_cell
from control.experiments.runs import RESTORED_POLICY, read_stage_record, restored_policy, stage_dir
from control.experiments.variants import VARIANTS
from tests.control.experiments.run_folders import checkpoint, exported_cell, progress, stage_files


def test_a_grid_exports_each_cell_as_it_finishes_and_its_record_grows_across_runs(tmp_path, monkeypatch):
    """`make paper --export DIR`: a cell's curves are in DIR before the next cell starts (a grid stopped
    midway keeps what finished), and grid.json keeps the cells of an earlier run of the grid."""
    root, export = tmp_path / "smoke", tmp_path / "export"
    seen_before = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, log=print, **_):
        seen_before[seed] = sorted(str(p.relative_to(export)) for p in export.rglob("progress.csv")) if export.exists() else []
        out = []
        for i, st in enumerate(VARIANTS[variant][1]):
            progress(stage_dir(root, variant, seed, st.name, tag), [100 * (i + 1)], [0.5])
            (stage_dir(root, variant, seed, st.name, tag) / "config.json").write_text('{"loop": {"eval_episodes": 10, "epochs": 1}}')
            out.append({"stage": st.name, "epochs": 1, "env_steps": 100, "wall_s": 60.0 + seed, "dir": "x"})
        return out

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-static"], [0, 1], evaluate=False, engine="local", log=lambda _: None,
                    export=export)
    assert seen_before[0] == []
    assert seen_before[1] == ["rl/cam-static/seed0/distractors/progress.csv", "rl/cam-static/seed0/static-nodistr/progress.csv"]
    assert (export / "rl/cam-static/seed1/distractors/progress.csv").exists()
    paper.run_paper("smoke", root, ["cam-static"], [2], evaluate=False, engine="local", log=lambda _: None)

    record = json.loads((root / "paper" / "grid.json").read_text())
    assert [(c["variant"], c["seed"]) for c in record["cells"]] == [("cam-static", 0), ("cam-static", 1), ("cam-static", 2)]
    assert [c["stages_wall_s"] for c in record["cells"]] == [120.0, 122.0, 124.0]  # both stages' clocks
    assert json.loads((export / "grid.json").read_text())["cells"][1]["seed"] == 1  # the export's copy, first run


def test_a_grid_puts_back_the_finished_cells_of_its_export_before_it_trains(tmp_path, monkeypatch):
    root, export = tmp_path / "root", tmp_path / "export"
    exported_cell(export, "cam-static", 0, 2, checkpoint(tmp_path))
    put_back = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, settings=(),
                  log=print):
        put_back[seed] = restored_policy(stage_dir(root, variant, seed, "distractors")) is not None
        return [{"stage": "distractors", "epochs": 1, "env_steps": 100, "wall_s": 1.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-static"], [0, 1], evaluate=False, engine="local", log=lambda _: None, export=export)
    assert put_back == {0: True, 1: False}


def test_a_grid_puts_back_from_its_export_the_cells_that_lend_stages_to_its_own(tmp_path, monkeypatch):
    earlier, root, export = tmp_path / "earlier", tmp_path / "root", tmp_path / "export"
    policy = checkpoint(tmp_path, "cam-active-abstr")
    for st in ("static-nodistr", "active-nodistr", "distractors"):  # a checkout that trained cam-active-abstr, seed 0
        stage_files(stage_dir(earlier, "cam-active-abstr", 0, st), 2, 2)
        (stage_dir(earlier, "cam-active-abstr", 0, st) / "checkpoint.pt").write_bytes(policy.read_bytes())
    export_cell(earlier, "cam-active-abstr", 0, export)
    run = export / "rl" / "cam-active-abstr" / "seed0"
    assert sorted(p.relative_to(run).as_posix() for p in run.rglob("policy.pt")) == ["active-nodistr/policy.pt", "policy.pt"]
    lent = {}

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, settings=(),
                  log=print):
        lent[seed] = borrow_stages(root, variant, seed, tag)
        return [{"stage": "distractors", "epochs": 1, "env_steps": 100, "wall_s": 1.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", root, ["cam-active-abstr-vis"], [0, 1], evaluate=False, engine="local", log=lambda _: None,
                    export=export)
    assert lent == {0: ("cam-active-abstr", ["static-nodistr", "active-nodistr"]), 1: None}


def test_a_cell_takes_the_stages_another_variant_trained_and_trains_only_the_rest(tmp_path, capsys):
    root = tmp_path / "root"
    lender = [stage_dir(root, "cam-active-abstr", 0, st) for st in ("static-nodistr", "active-nodistr")]
    for d in lender:
        stage_files(d, 2, 2)
        (d / "config.json").write_text(json.dumps({"variant": "cam-active-abstr", "loop": {"epochs": 2}}))
        (d / "checkpoint.pt").write_bytes(checkpoint(tmp_path / d.name, "cam-active-abstr").read_bytes())
    summary = paper.train_cell("cam-active-abstr-vis", 0, preset="smoke", root=root)
    assert [s["stage"] for s in summary] == ["static-nodistr", "active-nodistr", "distractors"]
    assert summary[0]["restored"] and summary[1]["restored"] and "restored" not in summary[2]
    assert summary[1]["trained_by"] == "cam-active-abstr" and "trained_by" not in summary[2]
    record_cell(tmp_path / "grid.json", Cell("cam-active-abstr-vis", 0), {"wall_s": 1.0, "result": summary}, "local", 2)
    cell = json.loads((tmp_path / "grid.json").read_text())["cells"][0]
    assert cell["stages_wall_s"] == round(summary[2]["wall_s"], 1)  # the lender's stages count in its own cell
    taken = stage_dir(root, "cam-active-abstr-vis", 0, "active-nodistr")
    assert (taken / "progress.csv").read_bytes() == (lender[1] / "progress.csv").read_bytes()
    out = capsys.readouterr().out
    assert "stages ['static-nodistr', 'active-nodistr'] are cam-active-abstr's of seed 0" in out
    assert "stage active-nodistr is cam-active-abstr's (the same run, taken from it); skipping" in out
    assert f"initialised from {taken / RESTORED_POLICY} (weights + normaliser" in out
    trained = stage_dir(root, "cam-active-abstr-vis", 0, "distractors")
    assert read_stage_record(trained)["stage"]["env_kwargs"] == {"visibility_reward": 0.25}


def test_a_grid_run_in_pieces_draws_fig_2_the_claims_and_grid_json_from_its_whole_export(tmp_path, monkeypatch):
    """A later piece of the grid (other variants or seeds, a new checkout) must not draw Fig. 2 and the claims
    from its own cells alone, nor replace the export's grid.json with a record of only its cells."""
    root, export = tmp_path / "root", tmp_path / "export"
    ck = checkpoint(tmp_path)
    for seed in (0, 1):  # an earlier piece: cam-static seeds 0 and 1, finished, with their grid.json and evaluation
        exported_cell(export, "cam-static", seed, 2, ck)
        (export / "eval" / "cam-static" / f"seed{seed}").mkdir(parents=True)
        (export / "eval" / "cam-static" / f"seed{seed}" / "eval.json").write_text(json.dumps(
            {"results": {"real": {"summary": {"success_rate": 0.6 + 0.1 * seed, "episodes": 10}}}}))
    earlier = [{"variant": "cam-static", "seed": s, "wall_s": 60.0, "stages_wall_s": 60.0, "stages": []} for s in (0, 1)]
    (export / "grid.json").write_text(json.dumps({"cells": earlier}))

    def fake_cell(variant, seed, *, preset, root, tag="", device="auto", sim_detector=None, export=None, settings=(),
                  log=print):
        stage_files(stage_dir(root, variant, seed, "static-nodistr"), 2, 2)
        return [{"stage": "static-nodistr", "epochs": 2, "env_steps": 200, "wall_s": 60.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    out = paper.run_paper("smoke", root, ["cam-static-absolute"], [0], evaluate=False, engine="local",
                          log=lambda _: None, export=export)
    with (out / "fig2_curves.csv").open() as f:
        drawn = {(r["variant"], r["seeds"]) for r in csv.DictReader(f)}
    assert ("cam-static", "2") in drawn and ("cam-static-absolute", "1") in drawn
    claim = next(c for c in json.loads((out / "claims.json").read_text()) if c["b"] == "cam-static-absolute")
    assert claim["per_seed"] == {"cam-static": [0.5, 0.5], "cam-static-absolute": [0.5]}
    cells = {(c["variant"], c["seed"]) for c in json.loads((export / "grid.json").read_text())["cells"]}
    assert cells == {("cam-static", 0), ("cam-static", 1), ("cam-static-absolute", 0)}
    static = next(c for c in json.loads((out / "claims.json").read_text()) if c["b"] == "cam-static")
    assert static["per_seed"]["cam-static"] == [0.6, 0.7]  # the exported evaluations, put back


def test_the_learners_settings_reach_every_cell(tmp_path, monkeypatch):
    given = {}

    def fake_cell(variant, seed, *, preset, root, settings=(), **_):
        given[seed] = settings
        return [{"stage": "distractors", "epochs": 1, "env_steps": 100, "wall_s": 1.0, "dir": "x"}]

    monkeypatch.setattr(paper, "train_cell", fake_cell)
    paper.run_paper("smoke", tmp_path / "root", ["cam-static"], [0, 1], evaluate=False, engine="local",
                    log=lambda _: None, settings=["agent.hidden=8"])
    assert given == {0: ["agent.hidden=8"], 1: ["agent.hidden=8"]}
