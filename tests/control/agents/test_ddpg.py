import csv
import os
import signal
import subprocess
import sys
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


def test_td_targets_are_clipped_and_terminal_steps_do_not_bootstrap():
    """Targets y = clip(r + gamma (1 - terminal) Q'(s', pi'(s'))): a Q' far outside the range is cut
    to its bounds, and a terminal transition's target is its reward whatever Q' says."""
    agent = _agent(target_clip=(-50.0, 0.0), gamma=0.98)
    n = 64
    batch = _batch(n)._replace(reward=np.where(np.arange(n) < 32, -1.0, 0.0).astype(np.float32),
                               terminal=(np.arange(n) % 2).astype(np.float32))
    seen = {}

    def fake_target(vec, image, action, embedding=None):
        return torch.where(torch.arange(len(vec)) % 4 < 2, torch.tensor(1e4), torch.tensor(-1e4))

    agent.critic_target.forward = fake_target
    real = agent.critic.forward

    def spy(vec, image, action, embedding=None):
        q = real(vec, image, action, embedding=embedding)
        if "q" not in seen:
            seen["q"] = q.detach()
        return q

    agent.critic.forward = spy
    agent.ddpg = DDPGConfig(target_clip=(-50.0, 0.0), gamma=0.98, tau=0.05)
    loss = agent.update(batch)["critic_loss"]
    i = np.arange(n)
    reward, terminal = batch.reward, batch.terminal
    q_next = np.where(i % 4 < 2, 1e4, -1e4)
    y = np.clip(reward + 0.98 * (1 - terminal) * q_next, -50.0, 0.0)
    assert set(np.unique(y[terminal == 0])) == {-50.0, 0.0}  # both bounds reached
    np.testing.assert_array_equal(y[terminal == 1], reward[terminal == 1])  # no bootstrap
    assert loss == pytest.approx(float(((seen["q"].numpy() - y) ** 2).mean()), rel=1e-5)


def test_privileged_critic_reads_simulator_truth_and_no_image():
    from control.agents import PrivilegedLayout

    layout = PrivilegedLayout(gripper=(0, 2), cube=(2, 4), estimate=(4, 6), camera=(6, 8), distractors=(8, 14),
                              rest=(14, 17))
    agent = DDPGAgent(AgentConfig(architecture="cam-active-abstr", critic="privileged"), DDPGConfig(), 7, 2, 4,
                      ObservationLayout(), (64, 64, 3), seed=0, privileged_layout=layout, privileged_dim=17)
    assert agent.critic.encoder is None and agent.actor.encoder is not None
    rng = np.random.default_rng(0)
    priv = rng.uniform(-1, 1, (64, 17)).astype(np.float32)
    priv[:, 8] = 1.0; priv[:, 11] = 0.0  # distractor slot 0 present, slot 1 absent
    batch = _batch()._replace(privileged=priv, next_privileged=priv)
    agent.update_normalizers(batch.obs, batch.goal, priv)
    before = [p.clone() for p in agent.actor.parameters()]
    agent.update(batch)
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.actor.parameters()))  # the actor learns through Q
    from control.agents.networks import privileged_features

    f = privileged_features(torch.as_tensor(priv), torch.as_tensor(batch.goal), layout).numpy()
    cube = priv[:, 2:4]
    np.testing.assert_allclose(f[:, 0:2], priv[:, 0:2] - cube, atol=1e-6)  # gripper - cube
    np.testing.assert_allclose(f[:, 2:4], batch.goal - cube, atol=1e-6)  # goal - cube, after relabelling
    np.testing.assert_allclose(f[:, 8:11], np.c_[np.ones(64), priv[:, 9:11] - cube], atol=1e-6)
    np.testing.assert_array_equal(f[:, 11:14], 0.0)  # an absent slot is zeros
    np.testing.assert_array_equal(f[:, 14:], priv[:, 14:])
    with pytest.raises(AgentConfigError, match="privileged"):
        agent.update(_batch())  # a replay without privileged states
    with pytest.raises(AgentConfigError, match="privileged_state=True"):
        DDPGAgent(AgentConfig(critic="privileged"), DDPGConfig(), 7, 2, 4, ObservationLayout(), (64, 64, 3))


def test_a_critic_without_the_actors_memory_reads_truth_alone():
    """AgentConfig.critic_memory=False: the critic's value does not move with the actor's estimate, its age or this
    step's flag, and does move with them under the default (state and memory); the env's layout puts them last."""
    import gymnasium as gym

    from control.agents import PrivilegedLayout
    from control.agents.networks import privileged_features
    from control.experiments.curriculum import privileged_layout_of

    layout = PrivilegedLayout(gripper=(0, 2), cube=(2, 4), estimate=(4, 6), camera=(6, 8), distractors=(8, 14),
                              rest=(14, 15), memory=(15, 17))
    rng = np.random.default_rng(0)
    priv = rng.uniform(-1, 1, (64, 17)).astype(np.float32)
    goal = torch.as_tensor(rng.uniform(-1, 1, (64, 2)).astype(np.float32))
    other = priv.copy()
    other[:, 4:6] += 0.3  # another estimate
    other[:, 15:17] = 1.0 - other[:, 15:17]  # another age and flag
    truth = lambda p: privileged_features(torch.as_tensor(p), goal, layout, memory=False)  # noqa: E731
    both = lambda p: privileged_features(torch.as_tensor(p), goal, layout)  # noqa: E731
    assert torch.equal(truth(priv), truth(other)) and not torch.equal(both(priv), both(other))
    assert both(priv).shape[-1] - truth(priv).shape[-1] == 4
    # the default's order is the one before the memory range existed (checkpoints keep their critic's inputs)
    whole = PrivilegedLayout(gripper=(0, 2), cube=(2, 4), estimate=(4, 6), camera=(6, 8), distractors=(8, 14),
                             rest=(14, 17))
    assert torch.equal(both(priv), privileged_features(torch.as_tensor(priv), goal, whole))
    cfg = AgentConfig(architecture="cam-active-abstr", critic="privileged", critic_memory=False)
    agent = DDPGAgent(cfg, DDPGConfig(), 7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0,
                      privileged_layout=layout, privileged_dim=17)
    agent.update_normalizers(np.zeros((64, 7), np.float32), goal.numpy(), priv)
    act = torch.as_tensor(rng.uniform(-1, 1, (64, 4)).astype(np.float32))
    with torch.no_grad():
        q = lambda p: agent.critic(agent._critic_vec(p, goal.numpy()), None, act)  # noqa: E731
        assert torch.equal(q(priv), q(other))
    with pytest.raises(AgentConfigError, match="critic_memory"):
        AgentConfig(critic_memory=False)
    env = gym.make("control.envs:OccludedPushDistractors-v0", privileged_state=True, render_images=False)
    f = env.unwrapped.privileged_fields
    lay = privileged_layout_of(env)
    assert [f[i] for i in range(*lay.memory)] == ["steps_since_detection", "detected"]
    assert [f[i] for i in range(*lay.estimate)] == ["cube_est_x", "cube_est_y"]
    env.close()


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


_TOY_CMD = ["-m", "tests.control.agents.toy_run", "RUN", "3", "0", "4"]


def _toy(run, **env):
    cmd = [sys.executable, *[str(run) if a == "RUN" else a for a in _TOY_CMD]]
    return subprocess.run(cmd, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO), **env), capture_output=True,
                          text=True, timeout=300)


def _final_state(run):
    """Replay and actor weights of the run's last checkpoint, as a resuming run loads them."""
    from tests.control.agents.toy_run import build

    t = build(run, 3, 0, cycles=4)
    assert t.resume() and t.epoch == 3
    return t.replay.state(), t.agent.actor.state_dict()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = tmp_path_factory.mktemp("uninterrupted") / "run"
    out = _toy(run)
    assert out.returncode == 0, out.stdout + out.stderr
    return _final_state(run)


@pytest.mark.parametrize("kill_at", ["epoch_end", "replay_saved", "checkpoint_rotated", "checkpoint_saved", "row_logged"])
def test_kill_9_at_any_point_of_an_epoch_resumes_without_duplicate_or_missing_rows(tmp_path, kill_at, uninterrupted):
    """SIGKILL before the checkpoint, between the replay's chunks and the checkpoint that names them,
    between keeping the previous checkpoint and writing the new one, between checkpoint and progress
    row, and after the row: the checkpoint left behind loads, the resumed run logs each epoch exactly
    once and ends with the replay and weights of a run never killed."""
    from control.agents import load_checkpoint

    run = tmp_path / "run"
    killed = _toy(run, TOY_KILL_AT=f"{kill_at}:2")
    assert killed.returncode == -signal.SIGKILL, killed.stdout + killed.stderr
    ck = load_checkpoint(run / "checkpoint.pt")  # intact and loadable
    assert ck["epoch"] == (2 if kill_at in ("checkpoint_saved", "row_logged") else 1)
    out = _toy(run)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"resumed {run / 'checkpoint.pt'}: epoch {ck['epoch']}" in out.stdout
    rows = _rows(run / "progress.csv")
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    # 4 cycles x 4 episodes of the toy env's 10 steps per epoch (success ends some early)
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] <= 3 * 4 * 4 * 10 and steps[0] >= 4 * 4
    replay, actor = _final_state(run)
    for k in uninterrupted[0]:
        np.testing.assert_array_equal(replay[k], uninterrupted[0][k], err_msg=k)
    for k, v in uninterrupted[1].items():
        torch.testing.assert_close(actor[k], v, rtol=0, atol=0)


@pytest.mark.slow
def test_ddpg_her_learns_the_toy_goal_env(tmp_path):
    """The one opt-in 'it learns' test: >= 90% deterministic success on the point goal env."""
    from tests.control.agents.toy_run import build

    trainer = build(tmp_path, epochs=10)
    history = trainer.train()
    assert max(h["eval_success_rate"] for h in history) >= 0.9, history


def test_reusing_the_critic_embedding_in_the_actor_loss_gives_the_same_update_as_a_second_pass():
    """The actor loss reuses the critic's (detached) image embedding: the same actor and critic steps as
    running the critic's CNN again, since the actor loss only steps the actor. (The second pass would also
    move batch-norm running statistics a second time, so only one update is compared.)"""

    class TwoPasses(DDPGAgent):
        @staticmethod
        def _actor_loss_embedding(critic_embedding):
            return None

    reused = _agent()
    twice = TwoPasses(AgentConfig(architecture="cam-active-abstr"), DDPGConfig(), 7, 2, 4, ObservationLayout(),
                      (64, 64, 3), seed=0)
    twice.load_state_dict(reused.state_dict())
    batch = _batch(16)
    assert reused.update(batch) == pytest.approx(twice.update(batch), rel=1e-5)
    for net in ("actor", "critic"):
        for p, q in zip(getattr(reused, net).parameters(), getattr(twice, net).parameters()):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


class _ConstantQ(torch.nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = value

    def forward(self, vec, image, action, embedding=None):
        return torch.full((len(vec),), self.value)


def test_twin_critics_bootstrap_from_the_smaller_target_value():
    agent = _agent(twin_critics=True, target_clip=(-50.0, 0.0), gamma=0.5)
    agent.critic_target, agent.critic2_target = _ConstantQ(-2.0), _ConstantQ(-6.0)
    b = _batch(8)._replace(terminal=np.array([0, 0, 0, 0, 1, 1, 1, 1], np.float32))
    y = agent.td_targets(b)
    torch.testing.assert_close(y, torch.tensor([-4.0] * 4 + [-1.0] * 4))  # -1 + 0.5 * min(-2, -6); terminal: -1
    agent.critic_target, agent.critic2_target = _ConstantQ(-9.0), _ConstantQ(-3.0)
    torch.testing.assert_close(agent.td_targets(b)[:4], torch.full((4,), -5.5))


def test_policy_delay_steps_the_actor_and_the_targets_every_second_update_and_the_critics_every_update():
    agent = _agent(twin_critics=True, policy_delay=2)
    snap = lambda net: [p.detach().clone() for p in net.parameters()]  # noqa: E731
    actor, critic, critic2, target = snap(agent.actor), snap(agent.critic), snap(agent.critic2), snap(agent.actor_target)
    agent.update(_batch())
    assert all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(target, agent.actor_target.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic, agent.critic.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic2, agent.critic2.parameters()))
    agent.update(_batch(seed=1))
    assert not all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(target, agent.actor_target.parameters()))


def test_delayed_updates_run_no_actor_pass_and_report_no_actor_loss():
    agent = _agent(twin_critics=True, policy_delay=2)
    calls = []
    forward = agent.actor.forward
    agent.actor.forward = lambda *a, **k: calls.append(1) or forward(*a, **k)
    first = agent.update(_batch())
    assert calls == [] and set(first) == {"critic_loss", "q_mean"}  # the critics' step only
    second = agent.update(_batch(seed=1))
    assert calls == [1] and set(second) == {"critic_loss", "q_mean", "actor_loss"}
    assert set(_agent().update(_batch())) == {"critic_loss", "q_mean", "actor_loss"}  # DDPG: every update


def test_target_smoothing_is_clipped_and_leaves_a_still_camera_still():
    active = _agent(target_noise=5.0, target_noise_clip=0.1)
    a = torch.zeros(1000, 4)
    smoothed = active._smooth(a)
    assert 0.09 < smoothed.abs().max() <= 0.1 and smoothed[:, 2:].abs().max() > 0  # the active camera is smoothed
    static = _agent("cam-static", target_noise=5.0, target_noise_clip=0.1)
    s = static._smooth(a)
    assert s[:, :2].abs().max() > 0 and torch.all(s[:, 2:] == 0)
    assert torch.equal(_agent()._smooth(a), a)  # the paper: no smoothing


def test_a_twin_critic_checkpoint_round_trips_and_a_single_critic_one_is_refused():
    twin = _agent(twin_critics=True)
    twin.update(_batch())
    again = _agent(twin_critics=True)
    again.load_state_dict(twin.state_dict())
    b = _batch(seed=3)
    torch.testing.assert_close(again.td_targets(b), twin.td_targets(b))
    with pytest.raises(AgentConfigError, match="twin_critics"):
        _agent().load_state_dict(twin.state_dict())


def test_acting_with_compile_updates_stays_eager():
    """Collection workers and evaluation build their agents with the same config: acting must never
    compile (each worker would pay the compilation)."""
    agent = _agent(compile_updates=True)
    b = _batch(8)
    agent.act(b.obs, b.goal, b.image, explore=True)
    agent.acting_copy().act(b.obs, b.goal, b.image, explore=False)
    assert agent._compiled == {}


@pytest.mark.slow
def test_compiled_updates_match_eager_ones_and_keep_the_state_dict():
    """compile_updates changes how an update runs, not what it computes: the same losses and weights
    as eager updates from the same start, and state dicts that load into an eager agent."""
    eager, compiled = _agent(), _agent(compile_updates=True)
    for k in range(3):
        b = _batch(32, seed=k)
        le, lc = eager.update(b), compiled.update(b)
        for key in le:
            assert lc[key] == pytest.approx(le[key], rel=1e-3, abs=1e-5), key
    assert set(compiled._compiled) >= {"actor", "actor_target", "critic", "critic_target"}
    # the policies agree (not every weight: a conv bias before batch norm gets a gradient of rounding
    # noise, which Adam scales to steps of the learning rate in either code path)
    probe = _batch(16, seed=7)
    np.testing.assert_allclose(compiled.act(probe.obs, probe.goal, probe.image, explore=False),
                               eager.act(probe.obs, probe.goal, probe.image, explore=False), atol=2e-3)
    s = compiled.state_dict()
    assert s["actor"].keys() == eager.state_dict()["actor"].keys()
    fresh = _agent()
    fresh.load_state_dict(s)
    b = _batch(8, seed=9)
    np.testing.assert_allclose(fresh.act(b.obs, b.goal, b.image, explore=False),
                               compiled.act(b.obs, b.goal, b.image, explore=False), rtol=1e-5, atol=1e-6)


_COMPILED_UPDATE = """
import sys
sys.path.insert(0, sys.argv[1])
from test_ddpg import _batch
from control.agents import AgentConfig, DDPGAgent, DDPGConfig, ObservationLayout
agent = DDPGAgent(AgentConfig(architecture="state"), DDPGConfig(compile_updates=True), 7, 2, 4, ObservationLayout(),
                  None, seed=0)
agent.update(_batch(32, image=False))
"""


@pytest.mark.skipif(torch.cuda.is_available(), reason="torch logs the message only where it sees no CUDA device")
def test_a_compiled_update_on_a_machine_without_a_gpu_prints_no_cuda_runtime_message(tmp_path):
    """torch.compile imports torch.utils.cpp_extension, which logs "No CUDA runtime is found, using CUDA_HOME=..."
    wherever a CUDA toolkit is installed and torch sees no GPU: every CPU training run printed it. The agent
    resolves its device first (perception.devices), which keeps that one message out of stderr."""
    env = {**os.environ, "CUDA_HOME": str(tmp_path)}  # a CUDA toolkit "installed": torch's condition for the message
    proc = subprocess.run([sys.executable, "-c", _COMPILED_UPDATE, str(Path(__file__).parent)], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "No CUDA runtime is found" not in proc.stderr, proc.stderr[-3000:]


def test_compile_updates_without_a_cpp_compiler_is_refused_with_the_fix(monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(AgentConfigError, match="apt-get install g\\+\\+.*compile_updates=false"):
        _agent(compile_updates=True)
    _agent()  # eager agents need no compiler
