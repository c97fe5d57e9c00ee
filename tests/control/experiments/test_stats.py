"""The two-level test holds its level where there is no effect, finds a known effect as often as its power
says, and splits its error into what seeds and what scenes would shrink."""

import math

import numpy as np
import pytest
from scipy import stats

from control.experiments.stats import same_policies_test, scene_matrix, seeds_needed, two_level_test


def _runs(rng, delta, seeds, scenes=100, seed_sd=0.06, scene_sd=1.5, interaction_sd=0.8):
    """Two runs' (seeds, scenes) successes: a scene difficulty both runs share (logit), a run-by-scene effect, a
    per-policy shift of the success probability, and ``delta`` added to the first run's logit."""
    difficulty = rng.normal(0, scene_sd, scenes)

    def run(mu):
        logit = mu + difficulty + rng.normal(0, interaction_sd, scenes)
        p = np.clip(1 / (1 + np.exp(-logit))[None, :] + rng.normal(0, seed_sd, (seeds, 1)), 0, 1)
        return (rng.uniform(size=(seeds, scenes)) < p).astype(float)

    return run(0.8 + delta), run(0.8)


@pytest.mark.parametrize("seeds", [2, 3, 5])
def test_without_an_effect_it_says_supported_at_most_its_nominal_rate(seeds):
    rng = np.random.default_rng(seeds)
    supported = np.mean([two_level_test(*_runs(rng, 0.0, seeds))["ci"][0] > 0 for _ in range(800)])
    assert supported <= 0.025 + 3 * math.sqrt(0.025 * 0.975 / 800)  # 2.5 % and its Monte Carlo error


def test_a_known_effect_is_found_as_often_as_the_estimators_spread_predicts():
    rng = np.random.default_rng(7)
    tests = [two_level_test(*_runs(rng, 0.6, 5, scenes=300)) for _ in range(500)]
    diffs = np.array([t["diff"] for t in tests])
    q = stats.t.ppf(0.975, np.median([t["df"] for t in tests]))
    predicted = stats.norm.sf(q - diffs.mean() / diffs.std(ddof=1))
    observed = np.mean([t["ci"][0] > 0 for t in tests])
    assert 0.2 < predicted < 0.95  # an effect the test can miss: a rate to compare
    assert observed == pytest.approx(predicted, abs=0.08)


def test_its_standard_error_matches_the_spread_of_the_difference():
    rng = np.random.default_rng(3)
    tests = [two_level_test(*_runs(rng, 0.0, 5)) for _ in range(400)]
    spread = np.std([t["diff"] for t in tests], ddof=1)
    assert np.median([t["se"] for t in tests]) == pytest.approx(spread, rel=0.2)


def test_seeds_shrink_the_seed_part_and_scenes_the_scene_part():
    rng = np.random.default_rng(11)

    def median(key, **kw):
        return np.median([two_level_test(*_runs(rng, 0.0, **kw))[key] for _ in range(100)])

    assert median("se_seeds", seeds=12, seed_sd=0.1) < 0.6 * median("se_seeds", seeds=3, seed_sd=0.1)
    assert median("se_scenes", seeds=3, scenes=400) < 0.6 * median("se_scenes", seeds=3, scenes=100)
    assert median("se_scenes", seeds=3, interaction_sd=0.0) < 0.5 * median("se_scenes", seeds=3, interaction_sd=1.5)


def test_pairing_by_scene_removes_what_both_runs_share():
    """Scenes that are hard for both runs move both means alike: the paired test's error is smaller than that of
    the same episodes taken as unpaired (a two-proportion error over all episodes)."""
    rng = np.random.default_rng(5)
    a, b = _runs(rng, 0.0, 5, scenes=300, scene_sd=3.0, interaction_sd=0.0, seed_sd=0.0)
    t = two_level_test(a, b)
    unpaired = math.sqrt(a.mean() * (1 - a.mean()) / a.size + b.mean() * (1 - b.mean()) / b.size)
    assert t["se_scenes"] < 0.5 * unpaired


def test_seeds_needed_is_the_fewest_that_would_decide():
    rng = np.random.default_rng(2)
    t = two_level_test(*_runs(rng, 0.6, 3, scenes=300, seed_sd=0.05))
    n = seeds_needed(t)
    assert n is not None and n >= 2

    def decided(k):  # the interval at k seeds per run: seed part / k, the same scene part, Satterthwaite's df
        va, vb, scene = t["var_seed_a"] / k, t["var_seed_b"] / k, t["se_scenes"] ** 2
        df = (va + vb + scene) ** 2 / ((va ** 2 + vb ** 2) / (k - 1))
        return stats.t.ppf(0.975, df) * math.sqrt(va + vb + scene) < abs(t["diff"])

    assert decided(n + 1) and (n == 2 or not decided(n - 1))
    assert seeds_needed({**t, "diff": 0.0}) is None  # no difference: no number of seeds decides it


def test_two_seeds_that_agree_do_not_make_a_certain_difference():
    a = np.tile((np.arange(100) < 80).astype(float), (2, 1))  # both seeds: the same 80 successes
    b = np.tile((np.arange(100) < 70).astype(float), (2, 1))
    b[:, 75:80] = 1.0
    b[:, 65:70] = 0.0
    t = two_level_test(a, b)
    assert t["se_seeds"] > 0 and t["ci"][1] - t["ci"][0] > 0.02


def test_runs_on_other_scenes_are_refused():
    with pytest.raises(ValueError, match="same scenes"):
        two_level_test(np.zeros((3, 10)), np.zeros((3, 12)))
    recs = [{"results": {"real": {"episodes": [{"seed": s, "success": True} for s in scenes]}}}
            for scenes in ([1, 2, 3], [1, 2, 4])]
    with pytest.raises(ValueError, match="different scenes"):
        scene_matrix(recs)
    m, scenes = scene_matrix([{"results": {"real": {"episodes": [{"seed": 2, "success": False}, {"seed": 1, "success": True}]}}}])
    assert scenes == [1, 2] and m.tolist() == [[1.0, 0.0]]


def _one_run_two_ways(rng, delta, policies, scenes=100, effect_sd=0.0, seed_sd=0.06, scene_sd=1.5):
    """The same policies under two conditions: each policy's own success shift (seed_sd, shared by both), a scene
    difficulty, and the condition's effect ``delta`` on the first one's logit, varying by ``effect_sd`` from one
    policy to the next."""
    difficulty = rng.normal(0, scene_sd, scenes)
    shift = rng.normal(0, seed_sd, (policies, 1))
    effect = delta + rng.normal(0, effect_sd, (policies, 1))

    def condition(e):
        p = np.clip(1 / (1 + np.exp(-(0.8 + e + difficulty[None, :]))) + shift, 0, 1)
        return (rng.uniform(size=(policies, scenes)) < p).astype(float)

    return condition(effect), condition(0.0)


@pytest.mark.parametrize("policies", [2, 3, 5])
def test_same_policies_without_an_effect_it_says_supported_at_most_its_nominal_rate(policies):
    rng = np.random.default_rng(10 + policies)
    for effect_sd in (0.0, 0.5):  # the effect nil for every policy, or nil on average and varying between them
        supported = np.mean([same_policies_test(*_one_run_two_ways(rng, 0.0, policies, effect_sd=effect_sd))["ci"][0] > 0
                             for _ in range(800)])
        assert supported <= 0.025 + 3 * math.sqrt(0.025 * 0.975 / 800), effect_sd


def test_same_policies_a_known_effect_is_found_and_pairing_the_policies_is_what_finds_it():
    rng = np.random.default_rng(5)
    # a +0.6 logit effect (~+10 points), the same for every policy, whose own success spreads by 10 points
    runs = [_one_run_two_ways(rng, 0.6, 5, scenes=300, seed_sd=0.10) for _ in range(300)]
    paired = np.mean([same_policies_test(a, b)["ci"][0] > 0 for a, b in runs])
    unpaired = np.mean([two_level_test(a, b)["ci"][0] > 0 for a, b in runs])
    assert paired > 0.5 and paired > unpaired + 0.2


def test_same_policies_refuses_other_policies_or_scenes():
    with pytest.raises(ValueError, match="same policies and scenes"):
        same_policies_test(np.zeros((3, 10)), np.zeros((2, 10)))
    with pytest.raises(ValueError, match=">= 2 policies"):
        same_policies_test(np.zeros((1, 10)), np.zeros((1, 10)))
