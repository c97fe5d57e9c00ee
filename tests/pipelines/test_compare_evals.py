"""`python -m pipelines.compare_evals`: it regenerates the comparisons committed under results/ from the committed
evaluations, and refuses evaluations of other scenes in one line."""

import json
import shutil
from pathlib import Path

from pipelines import compare_evals

REPO = Path(__file__).resolve().parents[2]
GRID = REPO / "results/cpu/grid"
SCHEDULE = REPO / "results/detector_cpu/schedule_study"


def test_paired_regenerates_the_committed_comparison_of_two_detectors(tmp_path, capsys):
    out = tmp_path / "paired.txt"
    assert compare_evals.main(["paired", str(GRID / "eval"), str(SCHEDULE / "policies_iter500"), "--out", str(out)]) == 0
    committed = (SCHEDULE / "policies_iter500" / "paired_vs_iter1500.txt").read_text()
    assert out.read_text() == committed and capsys.readouterr().out == committed


def test_runs_regenerates_the_committed_comparison_of_two_simulated_detectors_in_training(tmp_path):
    out = tmp_path / "compare.txt"
    calibrated = next((GRID / "calibrated" / "eval").glob("cam-active-abstr+*"))
    assert compare_evals.main(["runs", f"paper p(v)={GRID / 'eval-detector-amd' / 'cam-active-abstr'}",
                               f"calibrated={calibrated}", "--out", str(out)]) == 0
    assert out.read_text() == (GRID / "calibrated" / "compare.txt").read_text()


def test_claims_regenerates_the_committed_claims_of_another_detector(tmp_path):
    out, records = tmp_path / "claims.md", tmp_path / "claims.json"
    assert compare_evals.main(["claims", str(GRID / "eval-detector-amd"), "--runs", str(GRID), "--seeds", "0", "1", "2",
                               "--out", str(out), "--json", str(records)]) == 0
    assert out.read_text() == (GRID / "eval-detector-amd" / "claims.md").read_text()
    assert json.loads(records.read_text()) == json.loads((GRID / "eval-detector-amd" / "claims.json").read_text())


def test_evaluations_of_other_scenes_are_one_line_and_exit_2(tmp_path, capsys):
    other = tmp_path / "other" / "cam-active-abstr" / "seed0"
    other.mkdir(parents=True)
    shutil.copy(SCHEDULE / "policies_iter500" / "cam-active-abstr" / "seed0" / "eval.json", other)
    record = json.loads((other / "eval.json").read_text())
    for e in record["results"]["real"]["episodes"]:
        e["seed"] += 1000
    (other / "eval.json").write_text(json.dumps(record))
    assert compare_evals.main(["paired", str(GRID / "eval"), str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cam-active-abstr seed 0" in err[0] and "are not of the same scenes" in err[0]
