import numpy as np
import pytest

from control.agents import AgentConfigError, Episode, EpisodeReplay, HERConfig

T = 5


def _episode(i, n=T, image=True):
    ag = np.stack([np.full(2, 10 * i + t, np.float32) for t in range(n + 1)])
    return Episode(obs=np.concatenate([ag, np.full((n + 1, 1), i, np.float32)], axis=1), achieved_goal=ag,
                   desired_goal=np.full((n, 2), -1.0, np.float32), action=np.full((n, 4), 0.1 * i, np.float32),
                   info={"detected": np.arange(n, dtype=np.float32) % 2},
                   image=np.full((n + 1, 8, 8, 3), i, np.uint8) if image else None)


def reward(ag, g, info):
    return -(np.linalg.norm(ag - g, axis=-1) > 0.5).astype(np.float32) + 0.25 * info["detected"]


def terminated(ag, g, info):
    return np.linalg.norm(ag - g, axis=-1) <= 0.5


def _replay(strategy="future", k=4, capacity=100, image=True):
    return EpisodeReplay(HERConfig(strategy=strategy, k=k, capacity_transitions=capacity, info_keys=("detected",)),
                         T, obs_dim=3, goal_dim=2, action_dim=4, image_shape=(8, 8, 3) if image else None, batch_size=8)


def test_images_are_stored_once_per_step_and_next_obs_is_by_index():
    r = _replay()
    assert r.image.shape == (r.capacity, T + 1, 8, 8, 3)  # T + 1 frames per episode, no next-frame copy
    for i in range(3):
        r.add(_episode(i))
    b = r.sample(500, np.random.default_rng(0), reward, terminated)
    # obs[:, 0] is 10 i + t; the next observation is step t + 1 of the same episode
    np.testing.assert_allclose(b.next_obs[:, 0] - b.obs[:, 0], 1.0)
    np.testing.assert_array_equal(b.image[:, 0, 0, 0], b.obs[:, 2])
    np.testing.assert_array_equal(b.next_image[:, 0, 0, 0], b.obs[:, 2])


def test_future_goals_come_from_later_in_the_same_episode():
    r = _replay("future", k=4)
    for i in range(4):
        r.add(_episode(i))
    b = r.sample(4000, np.random.default_rng(1), reward, terminated)
    relabelled = b.goal[:, 0] >= 0
    assert abs(relabelled.mean() - 0.8) < 0.03  # k / (k + 1)
    g, o = b.goal[relabelled, 0], b.obs[relabelled, 0]
    assert np.all(g // 10 == o // 10) and np.all(g > o) and np.all(g - o <= T)


def test_final_strategy_uses_the_last_achieved_goal():
    r = _replay("final", k=1)
    r.add(_episode(2, n=3))
    b = r.sample(400, np.random.default_rng(2), reward, terminated)
    relabelled = b.goal[:, 0] >= 0
    assert abs(relabelled.mean() - 0.5) < 0.1
    np.testing.assert_array_equal(b.goal[relabelled, 0], 23.0)


def test_relabelled_rewards_and_terminals_come_from_the_env_functions():
    r = _replay()
    for i in range(3):
        r.add(_episode(i))
    b = r.sample(2000, np.random.default_rng(3), reward, terminated)
    next_ag = b.next_obs[:, :2]
    # 'detected' of step t: the episode stores t % 2
    t = (b.obs[:, 0] % 10).astype(int)
    np.testing.assert_allclose(b.reward, reward(next_ag, b.goal, {"detected": t % 2}))
    np.testing.assert_array_equal(b.terminal, terminated(next_ag, b.goal, {}))
    # reaching the relabelled goal is terminal; a step that does not (incl. the time-out step) bootstraps
    reached = np.linalg.norm(next_ag - b.goal, axis=1) <= 0.5
    assert b.terminal[reached].all() and not b.terminal[~reached].any()
    assert reached.any() and (~reached).any()


def test_ring_buffer_overwrites_oldest_and_refuses_tiny_capacity():
    r = _replay(capacity=2 * T)  # two episodes
    for i in range(5):
        r.add(_episode(i))
    assert r.n_episodes == 2 and sorted(r.obs[:, 0, 2].tolist()) == [3.0, 4.0]
    with pytest.raises(AgentConfigError, match="smaller than one batch"):
        EpisodeReplay(HERConfig(capacity_transitions=4), T, 3, 2, 4, None, batch_size=128)


def test_replay_state_round_trips():
    r = _replay()
    for i in range(3):
        r.add(_episode(i))
    s = _replay()
    s.load_state(r.state())
    rng = np.random.default_rng(4)
    a = r.sample(16, np.random.default_rng(4), reward, terminated)
    b = s.sample(16, rng, reward, terminated)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_memory_estimate_counts_the_images():
    assert "MiB" in _replay().describe() and _replay().memory_bytes() > _replay(image=False).memory_bytes()
