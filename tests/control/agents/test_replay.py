import numpy as np
import pytest

from control.agents import AgentConfigError, Episode, EpisodeReplay, HERConfig
from control.agents.replay import her_goal_index

T = 5


def _episode(i, n=T, image=True):
    ag = np.stack([np.full(2, 10 * i + t, np.float32) for t in range(n + 1)])
    return Episode(obs=np.concatenate([ag, np.full((n + 1, 1), i, np.float32)], axis=1), achieved_goal=ag,
                   desired_goal=np.full((n, 2), -1.0, np.float32), action=np.full((n, 4), 0.1 * i, np.float32),
                   info={"detected": np.arange(n, dtype=np.float32) % 2},
                   image=np.stack([np.full((8, 8, 3), 10 * i + t, np.uint8) for t in range(n + 1)]) if image else None)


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
    # obs[:, 0] and frame t are 10 i + t; the next observation and frame are step t + 1 of the same episode
    np.testing.assert_allclose(b.next_obs[:, 0] - b.obs[:, 0], 1.0)
    np.testing.assert_array_equal(b.image[:, 0, 0, 0], b.obs[:, 0])
    np.testing.assert_array_equal(b.next_image[:, 0, 0, 0], b.next_obs[:, 0])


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
    r, plain = _replay(capacity=1000), _replay(capacity=1000, image=False)
    E = r.capacity
    # obs 3 + ag 2 floats at T + 1 steps, goal 2 + action 4 + info 1 floats at T steps, length int64, images uint8
    vectors = E * ((T + 1) * (3 + 2) * 4 + T * (2 + 4 + 1) * 4 + 8)
    assert plain.memory_bytes() == vectors
    assert r.memory_bytes() == vectors + E * (T + 1) * 8 * 8 * 3
    big = EpisodeReplay(HERConfig(capacity_transitions=100_000), 20, 7, 2, 4, (64, 64, 3), 128)
    mib = big.memory_bytes() / 2**20
    assert f"{mib:.0f} MiB" in big.describe() and 1200 < mib < 1300  # 5000 x 21 frames of 64x64x3


def test_her_goal_index_by_hand():
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(her_goal_index(np.array([0, 1, 2]), 3, "final", rng), [3, 3, 3])
    t = np.repeat(np.arange(3), 2000)
    f = her_goal_index(t, 3, "future", rng)
    for step in range(3):  # step t relabels with the achieved goals after it: t + 1 .. n, uniformly
        got = f[t == step]
        assert set(got.tolist()) == set(range(step + 1, 4))
        counts = np.bincount(got, minlength=4)[step + 1 :]
        assert counts.min() > 0.8 * counts.mean()


@pytest.mark.parametrize("strategy", ["future", "final"])
def test_an_early_terminated_episode_never_relabels_with_padded_slots(strategy):
    """A 3-step episode written over a 5-step one: the stale steps 4..5 of the slot hold 999; no
    sampled goal, observation or reward may come from them."""
    r = _replay(strategy, k=4, capacity=2 * T)  # two episode slots
    old = _episode(0)
    old.achieved_goal[:] = 999.0
    old.obs[:] = 999.0
    r.add(old)
    r.add(_episode(1))
    r.add(_episode(2, n=3))  # into the first slot: achieved goals 20, 21, 22, 23, then stale 999s
    b = r.sample(4000, np.random.default_rng(5), reward, terminated)
    assert not (b.goal == 999).any() and not (b.next_obs == 999).any() and not (b.obs == 999).any()
    relabelled = (b.goal[:, 0] >= 0) & (b.obs[:, 0] // 10 == 2)
    t = b.obs[relabelled, 0] - 20
    g = b.goal[relabelled, 0] - 20
    if strategy == "final":
        np.testing.assert_array_equal(g, 3)
    else:
        assert np.all(g > t) and np.all(g <= 3) and set(g.tolist()) == {1, 2, 3}


def test_replayed_rewards_equal_the_env_step_rewards_without_relabelling():
    """Recomputed rewards (HER 'none') against what env.step returned, visibility reward included."""
    import gymnasium as gym

    import control.envs  # noqa: F401

    env = gym.make("OccludedPush-v0", visibility_reward=0.25).unwrapped
    rng = np.random.default_rng(0)
    T_env = env.config.max_episode_steps
    r = EpisodeReplay(HERConfig(strategy="none", capacity_transitions=10 * T_env, info_keys=("detected",)), T_env,
                      7, 2, 4, None, batch_size=8)
    rewards = {}
    for ep_i in range(3):
        obs, _ = env.reset(seed=ep_i)
        o, ag, goal, act, det = [obs["observation"]], [obs["achieved_goal"]], [], [], []
        for t in range(T_env):
            a = rng.uniform(-1, 1, 4)
            nxt, rew, term, trunc, info = env.step(a)
            rewards[(ep_i, t)] = rew
            goal.append(obs["desired_goal"]); act.append(a); det.append(float(info["detected"]))
            o.append(nxt["observation"]); ag.append(nxt["achieved_goal"])
            obs = nxt
            if term or trunc:
                break
        r.add(Episode(obs=np.array(o, np.float32), achieved_goal=np.array(ag, np.float32),
                      desired_goal=np.array(goal, np.float32), action=np.array(act, np.float32),
                      info={"detected": np.array(det, np.float32)}))
    b = r.sample(400, np.random.default_rng(1), env.compute_reward, env.compute_terminated)
    for i in range(len(b.reward)):
        e = int(np.flatnonzero((r.action == b.action[i]).all(axis=2).any(axis=1))[0])
        t = int(np.flatnonzero((r.action[e] == b.action[i]).all(axis=1))[0])
        assert b.reward[i] == pytest.approx(rewards[(e, t)])
    assert len(set(np.round(b.reward, 3).tolist())) >= 2  # detections differ between steps: -1 and -0.75


def test_one_step_through_the_n_step_path_is_the_ordinary_sample():
    r = _replay()
    for i in range(4):
        r.add(_episode(i, n=3 + i % 3))
    a = r.sample(300, np.random.default_rng(5), reward, terminated)
    b = r._sample_n_step(300, np.random.default_rng(5), reward, terminated, n_step=1, gamma=0.9)
    for name in ("obs", "next_obs", "goal", "action", "reward", "terminal", "image", "next_image"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(b.discount, 0.9 * (1 - a.terminal), rtol=1e-6)


def test_n_step_returns_stop_at_the_goal_and_at_the_episodes_end():
    g = 0.9
    r = EpisodeReplay(HERConfig(strategy="none", capacity_transitions=100), T, obs_dim=3, goal_dim=2, action_dim=4,
                      image_shape=None, batch_size=8)
    ep = _episode(0)  # achieved goals 0, 1, ..., 5 (both coordinates)
    ep.desired_goal[:] = 3.0  # reached by the step from t = 2 (achieved goal 3 at index 3)
    r.add(ep)
    no_info = lambda ag, goal, info: -(np.linalg.norm(ag - goal, axis=-1) > 0.5).astype(np.float32)  # noqa: E731
    b = r.sample(400, np.random.default_rng(0), no_info, terminated, n_step=3, gamma=g)
    t = b.obs[:, 0].astype(int)
    for ti in range(T):
        rows = t == ti
        assert rows.any()
        if ti == 0:    # steps 0, 1, 2: -1, -1, then 0 at the goal: terminal, no bootstrap
            expect_r, expect_d, expect_next = -1 - g, 0.0, 3
        elif ti == 1:  # steps 1, 2: -1, 0 at the goal
            expect_r, expect_d, expect_next = -1.0, 0.0, 3
        elif ti == 2:  # the step that reaches the goal
            expect_r, expect_d, expect_next = 0.0, 0.0, 3
        elif ti == 3:  # steps 3, 4 move away (-1, -1), then the episode ends (time-out): bootstrap from obs[5]
            expect_r, expect_d, expect_next = -1 - g, g ** 2, 5
        else:          # step 4 alone, then the end
            expect_r, expect_d, expect_next = -1.0, g, 5
        np.testing.assert_allclose(b.reward[rows], expect_r, rtol=1e-6)
        np.testing.assert_allclose(b.discount[rows], expect_d, rtol=1e-6)
        np.testing.assert_array_equal(b.next_obs[rows, 0], expect_next)
