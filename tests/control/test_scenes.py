"""The scene ranges keep training, the learning curves, validation and test apart: they never overlap, training
episodes never land in an evaluation range, and a configuration that would leave its range is refused."""

import itertools

import numpy as np
import pytest

from control import scenes
from control.agents.config import AgentConfigError
from control.agents.train import LoopConfig, training_episode_seed
from control.experiments.evaluation import EVAL_PRESETS, EvalConfig


def test_the_ranges_never_overlap():
    for (a, ra), (b, rb) in itertools.combinations(scenes.RANGES.items(), 2):
        assert ra.stop <= rb.start or rb.stop <= ra.start, (a, b)


def test_training_episodes_play_training_scenes_only(monkeypatch):
    seeds = [training_episode_seed(s, k) for s in range(5) for k in range(2000)]
    assert all(x in scenes.TRAINING for x in seeds)
    # a hash that falls into the evaluation scenes is moved out of them, deterministically
    class LowHash:
        def __init__(self, entropy):
            pass

        def generate_state(self, n, dtype):
            return np.array([50_123], np.uint32)

    monkeypatch.setattr(np.random, "SeedSequence", LowHash)
    assert training_episode_seed(0, 0) == 50_123 + scenes.TRAINING.start == training_episode_seed(0, 0)


def test_the_default_evaluations_play_their_own_ranges():
    loop = LoopConfig()
    assert range(loop.eval_seed, loop.eval_seed + loop.eval_episodes) == range(10_000, 10_000 + loop.eval_episodes)
    scenes.check_scenes(loop.eval_seed, loop.eval_episodes, scenes.PER_EPOCH_EVAL, "loop")
    for cfg in EVAL_PRESETS.values():
        scenes.check_scenes(cfg.eval_seed, cfg.episodes, scenes.VALIDATION, "eval")


def test_a_curve_that_would_play_validation_scenes_is_refused():
    with pytest.raises(AgentConfigError, match="per-epoch evaluation scenes"):
        LoopConfig(eval_seed=19_950, eval_episodes=100)
    with pytest.raises(ValueError, match="test scenes"):
        scenes.check_scenes(999_990, 20, scenes.TEST, "eval")


def test_an_evaluation_plays_validation_or_test_scenes_only():
    EvalConfig(eval_seed=50_000, episodes=300)  # the test scenes
    for bad in (dict(eval_seed=10_000), dict(eval_seed=49_950, episodes=100), dict(eval_seed=5)):
        with pytest.raises(ValueError, match="validation 20,000"):
            EvalConfig(**bad)
