"""The claims table: the tests (the two-level one for the real-detector success, Welch's for the first-stage
measures), the verdict rules, the seeds that would decide, and judging from a runs folder."""

import json

import numpy as np
import pytest

from control.experiments import claims
from control.experiments.claims import Claim, judge_claims, verdict, welch


def test_welch_matches_scipys_unequal_variance_t_test():
    from scipy import stats

    a, b = np.array([0.70, 0.74, 0.79]), np.array([0.50, 0.58, 0.61])
    t = welch(a, b, 300, 300)
    ref = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    assert t["diff"] == pytest.approx(a.mean() - b.mean())
    assert t["p_greater"] == pytest.approx(ref.pvalue)
    lo, hi = t["ci"]
    assert lo < t["diff"] < hi and (hi - lo) / 2 == pytest.approx(stats.t.ppf(0.975, t["df"]) * t["se"])


def test_seeds_that_agree_keep_the_episodes_sampling_error():
    t = welch(np.array([0.8, 0.8]), np.array([0.7, 0.7]), 200, 200)
    assert t["se"] == pytest.approx(np.sqrt(0.8 * 0.2 / 200 + 0.7 * 0.3 / 200))
    assert t["ci"][0] > 0 and t["ci"][1] < 0.2
    with pytest.raises(ValueError, match=">= 2 seeds"):
        welch(np.array([0.8]), np.array([0.7, 0.6]), 100, 200)


@pytest.mark.parametrize("kind,ci,expected", [
    ("greater", [0.01, 0.2], "supported"), ("greater", [-0.1, 0.04], "not supported"),
    ("greater", [-0.05, 0.12], "inconclusive"), ("no-gain", [-0.1, 0.04], "supported"),
    ("no-gain", [0.01, 0.2], "not supported"), ("no-gain", [-0.05, 0.12], "inconclusive")])
def test_verdict_rules(kind, ci, expected):
    assert verdict(kind, ci, margin=0.05) == expected


def _eval(root, run, seed, rate, episodes=100):
    """An eval.json whose policy succeeds on the first round(rate * episodes) of the same scenes 20,000 + i."""
    path = root / "eval" / run / f"seed{seed}" / "eval.json"
    path.parent.mkdir(parents=True)
    eps = [{"seed": 20_000 + i, "success": i < round(rate * episodes)} for i in range(episodes)]
    path.write_text(json.dumps({"results": {"real": {"summary": {"success_rate": rate, "episodes": episodes},
                                                     "episodes": eps}}}))


def _first_stage(root, variant, seed, rates, episodes=100, epochs=None):
    run = root / "rl" / variant / f"seed{seed}" / "static-nodistr"
    run.mkdir(parents=True)
    (run / "progress.csv").write_text("epoch,eval_success_rate\n" + "".join(f"{i + 1},{r}\n" for i, r in enumerate(rates)))
    (run / "config.json").write_text(json.dumps({"loop": {"eval_episodes": episodes, "epochs": epochs or len(rates)}}))


def test_claims_are_judged_from_the_runs_and_missing_runs_are_named(tmp_path):
    for seed, (hi, lo) in enumerate([(0.72, 0.50), (0.75, 0.55), (0.70, 0.52)]):
        _eval(tmp_path, "cam-active-abstr", seed, hi)
        _eval(tmp_path, "cam-static", seed, lo)
        _eval(tmp_path, "cam-active-abstr-vis", seed, hi - 0.04)
        _first_stage(tmp_path, "cam-static", seed, [0.2, 0.9])
        _first_stage(tmp_path, "cam-static-absolute", seed, [0.25, 0.92 - 0.01 * seed])
        _first_stage(tmp_path, "cam-static-image", seed, [0.0, 0.91 - 0.01 * seed])
    _eval(tmp_path, "cam-random", 0, 0.4)  # one seed only
    rows = {r["text"]: r for r in judge_claims(tmp_path, [0, 1, 2])}
    assert rows[claims.CLAIMS[0].text]["verdict"] == "supported"  # active 72 vs static 52
    assert rows[claims.CLAIMS[2].text]["verdict"] == "not measured"
    assert rows[claims.CLAIMS[2].text]["missing"] == ["cam-random"]
    vis = rows["the visibility reward does not help"]
    assert vis["kind"] == "no-gain" and vis["verdict"] == "supported" and vis["ci"][1] < 0.05
    frame = rows["the frame alone (no detector estimate) fails"]  # the end of the stage: 0.90 vs 0.90 on average
    assert frame["measure"] == "first-stage" and frame["per_seed"]["cam-static"] == [0.9, 0.9, 0.9]
    assert frame["verdict"] == "not supported"
    absolute = rows["object-centric hand input learns faster than absolute"]  # absolute as fast or faster
    assert absolute["per_seed"]["cam-static"] == pytest.approx([0.55] * 3) and absolute["verdict"] == "not supported"
    assert rows[claims.CLAIMS[0].text]["test"] == "two-level" and frame["test"] == "welch"
    assert all(r.get("seeds_needed", 2) is None or r.get("seeds_needed", 2) >= 2 for r in rows.values())
    table = claims.claims_markdown(list(rows.values()))
    assert "**supported**" in table and "fewer than 2 seeds (cam-random: 1)" in table
    assert "seeds per run to decide" in table.splitlines()[0]


def test_learning_speed_is_the_mean_of_the_first_stages_epochs_not_its_end(tmp_path):
    """The paper's object-centric claim is about learning faster (Sec. 3, Fig. 2a): two runs that both end at
    0.9 but one reaching it epochs earlier differ on it; the binomial floor counts every epoch's episodes."""
    for seed in (0, 1, 2):
        _first_stage(tmp_path, "cam-static", seed, [0.3 + 0.02 * seed, 0.8, 0.9, 0.9])
        _first_stage(tmp_path, "cam-static-absolute", seed, [0.0, 0.2 + 0.02 * seed, 0.6, 0.9])
    row = next(r for r in judge_claims(tmp_path, [0, 1, 2]) if r["b"] == "cam-static-absolute")
    assert row["measure"] == "first-stage-curve"
    assert row["per_seed"]["cam-static"] == pytest.approx([0.725, 0.73, 0.735])
    assert row["diff"] == pytest.approx(0.725 - 0.425) and row["verdict"] == "supported"
    end = judge_claims(tmp_path, [0, 1, 2], claims=(Claim("end", "cam-static", "cam-static-absolute", "first-stage"),))
    assert end[0]["diff"] == pytest.approx(0.0) and end[0]["verdict"] == "not supported"
    pa, pb = row["mean_a"], row["mean_b"]  # seeds that agree: the 3 x 4 x 100 episodes per run bound the error
    assert row["se"] == pytest.approx(np.sqrt(pa * (1 - pa) / 1200 + pb * (1 - pb) / 1200))


def test_a_first_stage_that_has_not_run_all_its_epochs_is_left_out(tmp_path):
    """A stage stopped after 2 of its 12 epochs has neither an end nor a whole curve: counting its last row or
    its mean would judge a claim on a run that is still learning."""
    for seed in (0, 1):
        _first_stage(tmp_path, "cam-static", seed, [0.5, 0.9, 0.9])
        _first_stage(tmp_path, "cam-static-absolute", seed, [0.5, 0.9, 0.9])
    _first_stage(tmp_path, "cam-static-absolute", 2, [0.0, 0.1], epochs=3)
    for measure in ("first-stage", "first-stage-curve"):
        row = judge_claims(tmp_path, [0, 1, 2], claims=(Claim("x", "cam-static", "cam-static-absolute", measure),))[0]
        assert len(row["per_seed"]["cam-static-absolute"]) == 2 and row["diff"] == pytest.approx(0.0)


def test_a_claim_of_an_unknown_measure_is_refused(tmp_path):
    with pytest.raises(ValueError, match="measure must be one of"):
        judge_claims(tmp_path, [0, 1], claims=(Claim("x", "a", "b", measure="auc"),))


def test_a_claim_of_an_unknown_kind_is_refused(tmp_path):
    for seed in (0, 1):
        _eval(tmp_path, "a", seed, 0.5)
        _eval(tmp_path, "b", seed, 0.4)
    with pytest.raises(ValueError, match="kind must be"):
        judge_claims(tmp_path, [0, 1], claims=(Claim("x", "a", "b", kind="maybe"),))


def test_the_claims_read_another_detectors_evaluations_where_eval_root_names_them(tmp_path):
    """The same policies evaluated with another detector (an evaluation folder outside the preset's root) judge
    the real-detector claims with that detector; the first-stage claims still read the root's runs."""
    other = tmp_path / "other"
    for seed, (hi, lo) in enumerate([(0.72, 0.50), (0.75, 0.55), (0.70, 0.52)]):
        _eval(tmp_path, "cam-active-abstr", seed, lo - 0.1)  # the root's own detector: active worse
        _eval(tmp_path, "cam-static", seed, lo)
        _eval(other, "cam-active-abstr", seed, hi)
        _eval(other, "cam-static", seed, lo)
        _first_stage(tmp_path, "cam-static", seed, [0.2, 0.9])
        _first_stage(tmp_path, "cam-static-image", seed, [0.0, 0.01])
    active = Claim("active beats static", "cam-active-abstr", "cam-static")
    frame = Claim("the frame alone fails", "cam-static", "cam-static-image", measure="first-stage")
    own = {r["text"]: r for r in judge_claims(tmp_path, [0, 1, 2], claims=(active, frame))}
    moved = {r["text"]: r for r in judge_claims(tmp_path, [0, 1, 2], claims=(active, frame), eval_root=other / "eval")}
    assert own[active.text]["per_seed"]["cam-active-abstr"] == pytest.approx([0.40, 0.45, 0.42])
    assert moved[active.text]["per_seed"]["cam-active-abstr"] == [0.72, 0.75, 0.70]
    assert own[active.text]["verdict"] == "not supported" and moved[active.text]["verdict"] == "supported"
    assert moved[frame.text]["per_seed"] == own[frame.text]["per_seed"] == {"cam-static": [0.9] * 3,
                                                                              "cam-static-image": [0.01] * 3}
