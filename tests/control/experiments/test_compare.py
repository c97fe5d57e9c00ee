"""Two sets of evaluations of the same policies compared: the paired bootstrap, pairing episodes by scene,
the refusal of evaluations of other scenes, and the reports over evaluation folders and over two runs."""

import json

import numpy as np
import pytest

from control.experiments.claims import welch
from control.experiments.compare import (
    PairingError, compare_eval_roots, compare_runs, first_detections, paired_bootstrap, paired_outcomes, paired_report,
    runs_report,
)


def _episodes(successes, first_scene=20_000):
    return [{"seed": first_scene + i, "success": bool(s), "camera_displacement_m": 0.05} for i, s in enumerate(successes)]


def _eye_episodes(first_steps, start_visible):
    """Episodes with the eye's record: the first detection's step (None: never) and the start's visible fraction."""
    return [{"seed": 20_000 + i, "success": step is not None, "camera_displacement_m": 0.05, "camera_travel_m": 0.2,
             "first_detection_step": step, "start_visible_fraction": v}
            for i, (step, v) in enumerate(zip(first_steps, start_visible))]


def _write_eval(eval_root, run, seed, successes, first_scene=20_000, env_steps=1000, trained_with="paper",
                episodes=None):
    episodes = episodes if episodes is not None else _episodes(successes, first_scene)
    summary = {"episodes": len(episodes), "success_rate": float(np.mean([e["success"] for e in episodes])), "detection_rate": 0.7,
               "estimate_error_m": 0.03}
    path = eval_root / run / f"seed{seed}" / "eval.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "policy": {"seed": seed, "env_steps": env_steps, "trained_with_sim_detector": {"choice": trained_with}},
        "results": {"real": {"summary": summary, "episodes": episodes},
                    "simulated": {"summary": {**summary, "success_rate": 0.9}, "episodes": []}}}))


def test_the_paired_bootstrap_interval_covers_a_known_effect_about_as_often_as_its_level():
    """Synthetic pairs whose differences have mean 0.1: the 95 % interval holds 0.1 in about 95 of 100 samples
    (a binomial 95 % band for 200 samples: 0.91-0.98), and on a large sample it holds 0.1 and not 0."""
    rng = np.random.default_rng(1)
    effect, covered = 0.1, 0
    for _ in range(200):
        lo, hi = paired_bootstrap(rng.normal(effect, 0.5, 60), resamples=1000, seed=int(rng.integers(1 << 30)))
        covered += lo <= effect <= hi
    assert 0.90 <= covered / 200 <= 0.99, covered
    lo, hi = paired_bootstrap(rng.normal(effect, 0.5, 2000))
    assert lo < effect < hi and lo > 0 and hi - lo < 0.06


def test_the_paired_bootstrap_is_the_same_interval_for_the_same_differences():
    """Seeded: a committed comparison regenerates to the digit."""
    d = np.random.default_rng(0).normal(0.0, 1.0, 300)
    assert paired_bootstrap(d) == paired_bootstrap(list(d))
    assert paired_bootstrap(d, seed=1) != paired_bootstrap(d)  # the resamples, not the data, differ
    with pytest.raises(ValueError, match="at least one difference"):
        paired_bootstrap([])
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap(d, level=95)


def test_episodes_pair_by_scene_not_by_position():
    """The other evaluation lists its scenes in another order: each scene's outcome meets its own scene's."""
    base = _episodes([1, 0, 0, 1])
    other = list(reversed(_episodes([1, 1, 0, 1])))  # scene 20,001 succeeds there, the others as in base
    b, o = paired_outcomes(base, other)
    assert b.tolist() == [1, 0, 0, 1] and o.tolist() == [1, 1, 0, 1]
    assert (o - b).tolist() == [0, 1, 0, 0]


def test_evaluations_of_other_scenes_are_refused_naming_the_scenes():
    refused = (r"not of the same scenes \(3 and 3 episodes; scenes only in the first: 20000, 20002, only in the second: "
               r"30001, 30002\)")
    with pytest.raises(PairingError, match=refused):
        paired_outcomes(_episodes([1, 0, 1]), _episodes([1, 0, 1], first_scene=20_001)[:1] + _episodes([1, 1], 30_001))
    with pytest.raises(PairingError, match="scene 20000 twice"):
        paired_outcomes(_episodes([1, 0]) + _episodes([1]), _episodes([1, 0]))


def test_the_line_over_a_runs_policies_gives_the_claims_verdict_on_the_base_beating_the_other(tmp_path):
    """Five policies, each about 30 points better with its own eye on 40 scenes: 'own beats random' is supported; the same
    policies against themselves: inconclusive (an interval around 0 reaches above the margin)."""
    rng = np.random.default_rng(0)
    own, rand, same = tmp_path / "own", tmp_path / "random", tmp_path / "same"
    for seed in range(5):
        wins = rng.random(40) < 0.8
        _write_eval(own, "cam-active-abstr", seed, wins)
        _write_eval(same, "cam-active-abstr", seed, wins)
        _write_eval(rand, "cam-active-abstr", seed, wins & (rng.random(40) < 0.6))
    assert "'own beats random': supported" in paired_report(compare_eval_roots(own, rand), "own", "random")
    assert "'own beats same': not supported" in paired_report(compare_eval_roots(own, same), "own", "same")


def test_first_detections_pair_the_hidden_start_scenes_by_scene_and_count_never_as_later_than_any_step():
    base = _eye_episodes([1, None, 4, 0], [0.1, 0.0, 0.15, 0.9])  # scene 20,003 starts visible: not a hidden start
    other = list(reversed(_eye_episodes([3, 2, None, 5], [0.1, 0.0, 0.15, 0.9])))
    fb, fo = first_detections(base, other)
    assert fb.tolist() == [1, np.inf, 4] and fo.tolist() == [3, 2, np.inf]
    assert first_detections(_episodes([1, 0]), _episodes([1, 1])) is None  # no eye record: nothing to say
    with pytest.raises(PairingError, match="not of the same scenes"):
        first_detections(base, other[:2])


def test_the_eye_that_finds_hidden_cubes_first_on_most_scenes_is_judged_sooner_and_one_against_itself_is_not(tmp_path):
    """Five policies on 40 hidden starts: with its own eye each finds the cube at step 1 on 3 scenes in 4 and at
    step 3 otherwise, the random eye at step 2, or never on 1 scene in 4. Own-first minus random-first is about
    +0.75 - 0.25 = +0.5: supported; the same evaluations against themselves tie on every scene: not supported. The
    per-policy lines give the median steps and the shares."""
    rng = np.random.default_rng(0)
    own, rand = tmp_path / "own", tmp_path / "random"
    hidden = [0.05] * 40
    for seed in range(5):
        mine = [1 if rng.random() < 0.75 else 3 for _ in range(40)]
        theirs = [None if rng.random() < 0.25 else 2 for _ in range(40)]
        _write_eval(own, "cam-active-abstr", seed, None, episodes=_eye_episodes(mine, hidden))
        _write_eval(rand, "cam-active-abstr", seed, None, episodes=_eye_episodes(theirs, hidden))
    text = paired_report(compare_eval_roots(own, rand), "own", "random")
    assert "'own finds the cube sooner than random': supported" in text
    assert "hidden starts over its 5 policies (40 scenes each): median step of first detection 1 vs 2 pooled" in text
    assert "seed 0: " in text and "hidden starts (40): median step of first detection 1 vs 2, found first by the own on 0." in text
    same = paired_report(compare_eval_roots(own, own), "own", "same")
    assert "scenes found first by the own 0.000, by the same 0.000" in same
    assert "'own finds the cube sooner than same': not supported" in same


def test_evaluation_folders_pair_every_policy_of_the_other_and_name_those_the_base_lacks(tmp_path):
    base, other = tmp_path / "base", tmp_path / "other"
    for seed in (0, 1):
        _write_eval(base, "cam-static", seed, [1, 0, 0, 0])
        _write_eval(other, "cam-static", seed, [1, 1, 0, 0])
    _write_eval(base, "cam-active-abstr-scratch", 0, [0, 0, 0, 0])
    _write_eval(other, "cam-active-abstr-scratch", 0, [0, 0, 0, 1])
    _write_eval(other, "cam-static", 2, [1, 1, 1, 1])  # the base folder has not evaluated it
    study = compare_eval_roots(base, other)
    assert [(p.run, p.seed) for p in study.pairs] == [("cam-active-abstr-scratch", 0), ("cam-static", 0), ("cam-static", 1)]
    assert study.unpaired == [("cam-static", 2)]
    text = paired_report(study, "before", "after")
    assert f"cam-static seed 2: not in {base}, left out of the pairs" in text
    assert "cam-static seed 0: success before 0.25 after 0.50;" in text and "won/lost by the after 1/0" in text
    assert "cam-static, all 8 episodes: before 0.250 after 0.500; paired difference +0.250" in text
    # over the two policies: both +0.25, so the episodes' noise (Var_j 0.25 / 4 scenes) is the floor: se 0.177, 1 df
    assert ("cam-static, over its 2 policies (seeds): after - before +0.250 [-1.996, +2.496] (95 % paired t over the "
            "policies, 1 df, floored at the episodes' noise); per policy +0.25 +0.25; 'before beats after': "
            "inconclusive (the claims' rule, margin 0.05)") in text
    assert "cam-active-abstr-scratch, over its" not in text  # one policy: nothing to generalise over
    assert "Table-1 variants, all 8 episodes" in text  # cam-static alone: the from-scratch run is not in Table 1
    assert text.splitlines()[-1].startswith("all 12 episodes: before 0.167 after 0.417; paired difference +0.250")
    _write_eval(other, "cam-static", 1, [1, 1, 0, 0], first_scene=30_000)  # evaluated on other scenes
    with pytest.raises(PairingError, match="cam-static seed 1 of .* are not of the same scenes"):
        compare_eval_roots(base, other)
    with pytest.raises(PairingError, match="no policy is evaluated in both"):
        compare_eval_roots(tmp_path / "nothing", other)


def test_two_runs_are_compared_over_seeds_and_episode_by_episode_on_the_seeds_both_have(tmp_path):
    first, second = tmp_path / "eval" / "cam-active-abstr", tmp_path / "eval-calib" / "cam-active-abstr+calib"
    outcomes = {0: ([1, 0, 1, 0], [1, 1, 1, 0]), 1: ([0, 0, 1, 1], [0, 1, 1, 1])}
    for seed, (a, b) in outcomes.items():
        _write_eval(first.parent, first.name, seed, a)
        _write_eval(second.parent, second.name, seed, b, trained_with="calibrated")
    _write_eval(first.parent, first.name, 2, [1, 1, 1, 1])  # one seed more for the Welch interval only
    cmp = compare_runs({"paper": first, "calibrated": second})
    assert cmp.paired_seeds == [0, 1] and cmp.diffs.tolist() == [0, 1, 0, 0, 0, 1, 0, 0]
    expected = welch(np.array([0.75, 0.75]), np.array([0.5, 0.5, 1.0]), 8, 12)
    assert cmp.welch["ci"] == pytest.approx(expected["ci"]) and cmp.welch["diff"] == pytest.approx(expected["diff"])
    text = runs_report(cmp)
    assert "| calibrated (calibrated) | 1 | 0.75 | 0.90 | - | 0.700 | 3.00 | 5.0 | 1000 |" in text
    assert "paper: seeds [0, 1, 2], real-detector success 66.7" in text
    assert "calibrated - paper, over seeds: +8.3 points" in text and "one-sided p (calibrated better)" in text
    assert "seeds [0, 1], episode by episode on the same scenes (8 pairs): +25.0 points" in text
    assert "won / lost 2 / 0" in text
    with pytest.raises(ValueError, match="compare two runs, got 1"):
        compare_runs({"paper": first})
    with pytest.raises(FileNotFoundError, match="no seed"):
        compare_runs({"paper": first, "none": tmp_path / "nowhere"})
