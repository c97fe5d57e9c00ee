"""The training loop: which scenes it collects, what the normaliser sees, and exact resumption."""

import numpy as np
import pytest
import torch

from control.agents import AgentConfigError, LoopConfig
from control.agents.train import cpu_counters, training_episode_seed
from tests.control.agents.toy_run import build


def _start_positions(trainer) -> np.ndarray:
    """The first observation of every stored episode, in collection order."""
    r = trainer.replay
    return r.obs[: r.n_episodes, 0].copy()


def _one_epoch(tmp_path, name, **kw):
    t = build(tmp_path / name, epochs=2, cycles=2, **kw)
    t.train()
    return t


def test_evaluation_does_not_change_the_training_scenes(tmp_path):
    """Evaluations of different length in between: the second epoch collects the same scenes."""
    a = _one_epoch(tmp_path, "a", eval_episodes=2)
    b = _one_epoch(tmp_path, "b", eval_episodes=6)
    np.testing.assert_array_equal(_start_positions(a), _start_positions(b))


def test_the_curve_evaluates_fewer_episodes_and_the_stages_last_epoch_all(tmp_path):
    t = build(tmp_path / "c", epochs=3, cycles=1, eval_episodes=6, curve_eval_episodes=2)
    asked = []
    evaluate = t.evaluate
    t.evaluate = lambda collector, episodes=None: asked.append(episodes) or evaluate(collector, episodes)
    t.train()
    assert asked == [2, 2, None]
    assert [row["eval_episodes"] for row in t.history] == [2, 2, 6]
    with pytest.raises(AgentConfigError, match="curve_eval_episodes"):
        LoopConfig(eval_episodes=6, curve_eval_episodes=7)


def test_training_seeds_see_different_scenes_in_every_epoch(tmp_path):
    a = _one_epoch(tmp_path, "a", seed=0)
    b = _one_epoch(tmp_path, "b", seed=1)
    sa, sb = _start_positions(a), _start_positions(b)
    per_epoch = len(sa) // 2
    for e in range(2):
        part = slice(e * per_epoch, (e + 1) * per_epoch)
        assert not np.isclose(sa[part][:, None], sb[part][None]).all(axis=2).any()  # no scene shared
    assert len({training_episode_seed(s, i) for s in range(3) for i in range(1000)}) == 3000


def test_normaliser_relabels_with_the_replays_strategy(tmp_path):
    """HER 'final': every goal the normaliser sees is the desired goal or the episode's last achieved one."""
    from control.agents import Episode

    t = build(tmp_path / "n", epochs=1, strategy="final", k=1)
    seen = []
    t.agent.update_normalizers = lambda obs, goal, priv: seen.append(goal.copy())
    n = 6
    ag = np.arange(2 * (n + 1), dtype=np.float32).reshape(n + 1, 2)
    ep = Episode(obs=ag.copy(), achieved_goal=ag, desired_goal=np.full((n, 2), -5.0, np.float32),
                 action=np.zeros((n, 2), np.float32), info={})
    for _ in range(50):
        t._update_normalizer([ep])
    goals = np.concatenate(seen)
    relabelled = goals[:, 0] != -5.0
    assert 0.35 < relabelled.mean() < 0.65  # k = 1: half
    np.testing.assert_array_equal(goals[relabelled], np.broadcast_to(ag[n], goals[relabelled].shape))


def _state(trainer):
    return ({k: v.clone() for k, v in trainer.agent.actor.state_dict().items()},
            {k: v.clone() for k, v in trainer.agent.critic.state_dict().items()},
            {k: np.array(v, copy=True) for k, v in trainer.replay.state().items()},
            trainer.agent.normalizer.state(), trainer.env_steps)


def test_a_resumed_run_continues_exactly_as_an_uninterrupted_one(tmp_path):
    """Same replay, weights, normaliser, RNG streams and scenes after the resumed epoch."""
    whole = build(tmp_path / "whole", epochs=2, cycles=4)
    whole.train()
    first = build(tmp_path / "parts", epochs=1, cycles=4)
    first.train()
    assert first.agent.updates > 0  # both epochs update
    second = build(tmp_path / "parts", epochs=2, cycles=4)
    assert second.resume()
    second.train()
    a, b = _state(whole), _state(second)
    for x, y in zip(a[0].values(), b[0].values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    for x, y in zip(a[1].values(), b[1].values()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    for k in a[2]:
        np.testing.assert_array_equal(a[2][k], b[2][k], err_msg=k)
    assert a[3] == b[3] and a[4] == b[4]
    cols = ("epoch", "env_steps", "eval_success_rate", "eval_return", "train_success_rate", "updates", "critic_loss")
    assert [[str(r[c]) for c in cols] for r in whole.history] == [[str(r[c]) for c in cols] for r in second.history]
    if cpu_counters() is not None:  # Linux: every row says how much CPU time the machine lost to other guests
        assert all(0 <= r["cpu_steal"] <= 1 for r in whole.history + second.history)


def test_cpu_steal_is_the_stolen_share_of_cpu_time_between_two_readings(tmp_path):
    from control.agents.train import steal_fraction

    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 0 50 800 0 0 0 50 7 0\ncpu0 1 2 3\n")
    before = cpu_counters(str(stat))
    assert before == (50, 1000)  # guest time is already inside user
    stat.write_text("cpu  400 0 150 1100 0 0 0 350 9 0\n")
    assert steal_fraction(before, cpu_counters(str(stat))) == 0.3  # 300 of 1000 jiffies
    assert cpu_counters(str(tmp_path / "missing")) is None and np.isnan(steal_fraction(None, before))
