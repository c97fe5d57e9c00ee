import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from control.agents import AgentConfig, AgentConfigError, Batch, DDPGAgent, DDPGConfig, NonFiniteLossError, ObservationLayout

REPO = Path(__file__).resolve().parents[3]


def _batch(n=64, seed=0, image=True):
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32), next_obs=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                 image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8) if image else None,
                 next_image=rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8) if image else None,
                 goal=rng.uniform(-1, 1, (n, 2)).astype(np.float32), action=rng.uniform(-1, 1, (n, 4)).astype(np.float32),
                 reward=-np.ones(n, np.float32), terminal=np.zeros(n, np.float32))


def _agent(arch="cam-active-abstr", **ddpg):
    return DDPGAgent(AgentConfig(architecture=arch), DDPGConfig(**ddpg), 7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0)


def test_soft_target_update_moves_targets_by_tau():
    agent = _agent(tau=0.05)
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.update(_batch())
    for b, t, o in zip(before, agent.critic_target.parameters(), agent.critic.parameters()):
        torch.testing.assert_close(t, 0.95 * b + 0.05 * o)


def test_critic_fits_a_constant_target_with_clipping():
    agent = _agent(target_clip=(-50.0, 0.0))
    batch = _batch(image=True)
    losses = [agent.update(batch)["critic_loss"] for _ in range(60)]
    assert losses[-1] < 0.2 * losses[0]


def test_checkpoint_of_another_architecture_is_refused():
    a, b = _agent("cam-active-abstr"), _agent("cam-active-full")
    with pytest.raises(AgentConfigError, match="another agent"):
        b.load_state_dict(a.state_dict())
    c = _agent("cam-active-abstr")
    c.load_state_dict(a.state_dict())  # same architecture: fine
    small = DDPGAgent(AgentConfig(architecture="cam-active-abstr"), DDPGConfig(), 9, 2, 4, ObservationLayout(), (64, 64, 3))
    with pytest.raises(AgentConfigError, match="another agent"):
        small.load_state_dict(a.state_dict())  # another observation size


def test_nan_in_losses_stops_with_a_message():
    bad = _batch()._replace(reward=np.full(64, np.nan, np.float32))
    with pytest.raises(NonFiniteLossError, match="non-finite DDPG losses"):
        DDPGAgent(AgentConfig(architecture="cam-static"), DDPGConfig(target_clip=None), 7, 2, 4, ObservationLayout(),
                  (64, 64, 3)).update(bad)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_kill_9_during_training_loses_at_most_one_epoch(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "tests.control.agents.toy_run", str(run), "4"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while time.time() < deadline and not (run / "progress.csv").exists():
        time.sleep(0.2)
    while time.time() < deadline and len(_rows(run / "progress.csv")) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(_rows(run / "progress.csv"))
    assert done_before >= 2, proc.stdout.read().decode()
    assert not list(run.glob(".*.tmp"))  # no half-written checkpoint left
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "resumed" in out.stdout
    epochs = [int(r["epoch"]) for r in _rows(run / "progress.csv")]
    # every epoch is logged once or, for the one interrupted before its checkpoint, redone once
    assert epochs[-1] == 4 and sorted(set(epochs)) == [1, 2, 3, 4] and len(epochs) - 4 <= 1
    steps = [int(r["env_steps"]) for r in _rows(run / "progress.csv")]
    assert steps[-1] == 4 * 10 * 4 * 10 or steps[-1] > steps[0]


@pytest.mark.slow
def test_ddpg_her_learns_the_toy_goal_env(tmp_path):
    """The one opt-in 'it learns' test: >= 90% deterministic success on the point goal env."""
    from tests.control.agents.toy_run import build

    trainer = build(tmp_path, epochs=10)
    history = trainer.train()
    assert max(h["eval_success_rate"] for h in history) >= 0.9, history
