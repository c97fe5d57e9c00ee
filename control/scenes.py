"""Which scenes each use of the environment plays, by scene seed (the seed of `env.reset`), in ranges that never
overlap, so that nothing chosen on one set of scenes is reported on another:

- training episodes: hashed from (run seed, episode) (`control.agents.train.training_episode_seed`) into
  ``TRAINING`` (1,000,000 and up);
- the per-epoch evaluation of a training run (the learning curves): ``PER_EPOCH_EVAL``, 10,000 + i;
- validation scenes, on which studies compare settings (presets, thresholds, detectors): ``VALIDATION``,
  20,000 + i;
- test scenes, which nothing is tuned on, for the numbers a table reports: ``TEST``, 50,000 + i.

A leaf: imports nothing of the project, so the learner (control/agents) and the experiments share it.
"""

from __future__ import annotations

PER_EPOCH_EVAL = range(10_000, 20_000)
VALIDATION = range(20_000, 50_000)
TEST = range(50_000, 1_000_000)
TRAINING = range(1_000_000, 2 ** 32)
RANGES = {"per-epoch evaluation": PER_EPOCH_EVAL, "validation": VALIDATION, "test": TEST, "training": TRAINING}
#: The evaluation sets a table can be made on, by name (`make eval-real-detector ARGS="--scenes test"`).
EVAL_SETS = {"validation": VALIDATION, "test": TEST}


def check_scenes(first: int, count: int, allowed: range, what: str) -> None:
    """Refuse scene seeds first .. first + count - 1 unless all lie in ``allowed`` (a range of `RANGES`)."""
    name = next((n for n, r in RANGES.items() if r == allowed), "its range")
    if count < 1 or first < allowed.start or first + count > allowed.stop:
        raise ValueError(f"{what}: scene seeds {first} .. {first + count - 1} leave the {name} scenes "
                         f"({allowed.start:,} .. {allowed.stop - 1:,}); the ranges of control/scenes.py keep "
                         f"training, curves, validation and test apart")
