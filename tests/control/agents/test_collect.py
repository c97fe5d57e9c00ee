"""Collection workers: an episode is a function of its task and the actor's weights alone."""

import numpy as np
import pytest
import torch

from control.agents import AgentConfig, DDPGAgent, DDPGConfig
from control.agents.collect import Collector, CollectorError, EpisodeTask, run_episode
from tests.control.toy_goal_env import PointGoalEnv


def _agent(seed=0):
    ddpg = DDPGConfig(random_eps=0.3, noise_std=0.2)
    return DDPGAgent(AgentConfig(architecture="state-plain", hidden=16), ddpg, 2, 2, 2, None, None, seed=seed)


def _tasks(n, explore=True, first=0):
    return [EpisodeTask(scene_seed=100 + i, noise_seed=500 + i, explore=explore) for i in range(first, first + n)]


def _arrays(results):
    return [(r.episode.obs, r.episode.action, r.episode.achieved_goal, r.episode.desired_goal, r.success, r.ret)
            for r in results]


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(_arrays(a), _arrays(b)):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # as the workers compute
    yield
    torch.set_num_threads(before)


def test_the_same_tasks_give_the_same_episodes_with_one_or_two_workers_or_in_process():
    agent = _agent()
    tasks = _tasks(9)  # an odd number: one worker ends with more episodes than the other
    with Collector(PointGoalEnv, agent, 1, "async") as one, Collector(PointGoalEnv, agent, 2, "async") as two:
        a, b = one.run(tasks), two.run(tasks)
    with Collector(PointGoalEnv, agent, 2, "sync") as here:
        c = here.run(tasks)
    _assert_same(a, b)
    _assert_same(a, c)
    lengths = {r.length for r in a}
    assert len(lengths) > 1 or a[0].length == PointGoalEnv().max_steps  # episodes of different lengths exist


def test_an_episode_does_not_depend_on_which_tasks_run_beside_it():
    agent = _agent()
    with Collector(PointGoalEnv, agent, 2, "async") as c:
        alone = c.run(_tasks(1, first=3))
        among = c.run(_tasks(6)[::-1])  # task 3 in another position, after other episodes on the same env
    _assert_same(alone, [among[2]])  # results come back in the order of the tasks: [5, 4, 3, ...]


def test_workers_act_with_the_weights_the_agent_has_when_run_is_called():
    agent = _agent()
    env = PointGoalEnv()
    task = _tasks(1, explore=False)
    with Collector(PointGoalEnv, agent, 2, "async") as c:
        before = c.run(task)
        with torch.no_grad():
            for p in agent.actor.parameters():
                p.add_(0.5)
        agent.update_normalizers(np.ones((4, 2)), np.zeros((4, 2)), None)
        after = c.run(task)
    _assert_same(before, [run_episode(env, _agent(), task[0])])  # the untouched agent (same seed, same init)
    _assert_same(after, [run_episode(env, agent, task[0])])
    assert not np.array_equal(before[0].episode.action, after[0].episode.action)


def test_exploring_episodes_differ_by_their_noise_seed_and_a_deterministic_one_does_not():
    agent = _agent()
    env = PointGoalEnv()
    a = run_episode(env, agent, EpisodeTask(7, 1, explore=True))
    b = run_episode(env, agent, EpisodeTask(7, 2, explore=True))
    assert not np.array_equal(a.episode.action, b.episode.action)
    c = run_episode(env, agent, EpisodeTask(7, 1, explore=False))
    d = run_episode(env, agent, EpisodeTask(7, 2, explore=False))
    np.testing.assert_array_equal(c.episode.action, d.episode.action)


class BrokenEnv(PointGoalEnv):
    def step(self, action):
        raise RuntimeError("the simulator exploded")


def test_a_failing_worker_raises_with_its_traceback():
    with Collector(BrokenEnv, _agent(), 2, "async") as c:
        with pytest.raises(CollectorError, match="the simulator exploded"):
            c.run(_tasks(2))


def _dying_env():
    import os

    os._exit(3)  # the worker's process ends at once (as when killed, or out of memory), its messages unread


def test_a_worker_that_dies_is_reported_as_dead_with_what_to_do():
    with Collector(_dying_env, _agent(), 2, "async") as c:
        with pytest.raises(CollectorError, match="died .*rerun to resume"):
            c.run(_tasks(4))


def test_an_acting_copy_acts_as_the_agent():
    agent = _agent()
    agent.update_normalizers(np.random.default_rng(0).normal(size=(20, 2)), np.zeros((20, 2)), None)
    copy_ = agent.acting_copy()
    obs, goal = np.random.default_rng(1).normal(size=(5, 2)), np.zeros((5, 2))
    np.testing.assert_array_equal(agent.act(obs, goal, None, False), copy_.act(obs, goal, None, False))
