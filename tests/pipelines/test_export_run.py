"""`python -m pipelines.export_run STAGE DEST` and the policies that `make paper --export` writes: they load
through load_policy and act as the checkpoint; a folder that is no stage is refused."""

from pathlib import Path

import gymnasium as gym
import numpy as np

from control.experiments.export import export_results
from control.experiments.runs import stage_dir
from pipelines import export_run, rl

REPO = Path(__file__).resolve().parents[2]


def test_an_exported_policy_loads_through_load_policy_and_acts_as_the_checkpoint(tmp_path, monkeypatch):
    """paper --export writes policy.pt without optimiser state or RNG streams; load_policy takes it and
    the policy acts exactly as the stage's checkpoint does. The policy committed in results/cpu/rl/, whose record
    predates the image_merge field (read as LEGACY_AGENT_CONFIG's 'after_first'), loads too."""
    import torch

    from control.experiments.curriculum import load_policy

    monkeypatch.setattr(rl, "artifacts_dir", lambda preset: tmp_path / preset)
    assert rl.main(["--variant", "cam-static", "--preset", "smoke"]) == 0
    written = export_results(tmp_path / "smoke", ["cam-static"], [0], tmp_path / "export")
    policy = tmp_path / "export/rl/cam-static/seed0/policy.pt"
    assert policy in written
    saved = torch.load(policy, weights_only=True)
    assert not any(k.endswith("_opt") for k in saved["agent"]) and "rng" not in saved
    env = gym.make("control.envs:OccludedPushDistractors-v0")
    obs, _ = env.reset(seed=3)
    args = (obs["observation"][None], obs["desired_goal"][None], obs["image"][None])
    exported, record = load_policy(policy, env)
    original, _ = load_policy(stage_dir(tmp_path / "smoke", "cam-static", 0, "distractors") / "checkpoint.pt", env)
    assert record["variant"] == "cam-static"
    np.testing.assert_array_equal(exported.act(*args, explore=False), original.act(*args, explore=False))
    # one stage on its own (`python -m pipelines.export_run STAGE DEST`): the same three files, the same policy
    stage = stage_dir(tmp_path / "smoke", "cam-static", 0, "distractors")
    assert export_run.main([str(stage), str(tmp_path / "one")]) == 0
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["config.json", "policy.pt", "progress.csv"]
    alone, _ = load_policy(tmp_path / "one" / "policy.pt", env)
    np.testing.assert_array_equal(alone.act(*args, explore=False), original.act(*args, explore=False))
    # a full export compacted in place (`export_run --compact`): smaller, actor-only, the same actions
    full = tmp_path / "full"
    assert export_run.main([str(stage), str(full), "--full"]) == 0
    size = (full / "policy.pt").stat().st_size
    assert export_run.main(["--compact", str(full / "policy.pt")]) == 0
    assert (full / "policy.pt").stat().st_size < size / 2
    assert torch.load(full / "policy.pt", weights_only=True)["format"] == "actor-only"
    compacted, _ = load_policy(full / "policy.pt", env)
    np.testing.assert_array_equal(compacted.act(*args, explore=False), original.act(*args, explore=False))
    assert export_run.main(["--compact", str(full / "policy.pt")]) == 0  # already compact: left as it is
    assert export_run.main(["--compact", str(tmp_path / "none.pt")]) == 2
    older, rec = load_policy(REPO / "results/cpu/rl/cam-static/seed0/policy.pt", env)
    assert older.cfg.image_merge == "after_first" and rec["variant"] == "cam-static"
    assert np.all(np.abs(older.act(*args, explore=False)) <= 1)


def test_export_run_refuses_a_folder_that_is_no_stage_and_says_what_to_give(tmp_path, capsys):
    assert export_run.main([str(tmp_path), str(tmp_path / "out")]) == 2
    assert "no progress.csv" in capsys.readouterr().err and not (tmp_path / "out").exists()
