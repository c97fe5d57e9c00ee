"""results/ keeps to the budget of results/README.md ("Budget"): the tracked files' total and each file's size, no
Python, an actor-only policy no larger than the compact export of the cpu preset's learner."""

import subprocess
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MB = 1_000_000
TOTAL_MB = 275  # measured when the budget was set: 249.8 MB in 608 tracked files
FILE_MB = 5
#: tracked before the budget and over FILE_MB; nothing joins this list
OLDER_OVER_FILE_MB = {"results/rl_state_cpu/checkpoint.pt": 5.5}
COMPACT_POLICY_MB = 1  # measured: 0.80 MB for cam-active-abstr at the cpu preset (the full export: 3.25 MB)


def tracked_results() -> list[Path]:
    """The files of results/ that git tracks (where git and the repository's .git are at hand), else every file
    under it."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "results"], cwd=REPO, capture_output=True, check=True).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):
        names = [p.relative_to(REPO).as_posix() for p in (REPO / "results").rglob("*") if p.is_file()]
    return [REPO / n for n in names if (REPO / n).is_file()]


def _name(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def test_results_stay_within_their_total_size():
    total = sum(p.stat().st_size for p in tracked_results())
    assert total <= TOTAL_MB * MB, (f"results/ holds {total / MB:.1f} MB, over its budget of {TOTAL_MB} MB "
                                    f"(results/README.md, 'Budget'): export less, or compact policies")


def test_no_file_of_results_is_over_the_per_file_size():
    over = {_name(p): round(p.stat().st_size / MB, 2) for p in tracked_results() if p.stat().st_size > FILE_MB * MB}
    new = {n: mb for n, mb in over.items() if mb > OLDER_OVER_FILE_MB.get(n, 0)}
    assert not new, f"over {FILE_MB} MB (results/README.md, 'Budget'): {new}"


def test_results_hold_no_python():
    assert not [_name(p) for p in tracked_results() if p.suffix == ".py"], "code belongs in the packages, not results/"


def test_an_actor_only_policy_is_no_larger_than_the_budget(tmp_path):
    """The compact export of the cpu preset's cam-active-abstr learner (256 wide, privileged critic) fits
    COMPACT_POLICY_MB, and so does every actor-only policy.pt results/ tracks."""
    import gymnasium as gym
    import torch

    from control.agents.train import CHECKPOINT_VERSION
    from control.experiments.curriculum import make_agent
    from control.experiments.export import ACTOR_ONLY, export_policy
    from control.experiments.presets import PRESET_CONFIGS
    from data.io import save_torch

    cpu = PRESET_CONFIGS["cpu"]
    env = gym.make("control.envs:OccludedPushDistractors-v0", privileged_state=True)
    agent = make_agent(cpu.agent, replace(cpu.ddpg, compile_updates=False), env)
    env.close()
    ck = tmp_path / "checkpoint.pt"
    save_torch(ck, {"version": CHECKPOINT_VERSION, "epoch": 1, "env_steps": 1, "wall_s": 0.0, "config": {},
                    "agent": agent.state_dict(optimizers=False)})
    full, compact = export_policy(ck, ck.with_name("full.pt")), export_policy(ck, ck.with_name("c.pt"), actor_only=True)
    assert compact.stat().st_size <= COMPACT_POLICY_MB * MB < full.stat().st_size
    for p in (p for p in tracked_results() if p.name == "policy.pt" and p.stat().st_size > COMPACT_POLICY_MB * MB):
        assert torch.load(p, map_location="cpu", weights_only=True).get("format") != ACTOR_ONLY, \
            f"{_name(p)}: an actor-only policy over {COMPACT_POLICY_MB} MB"
