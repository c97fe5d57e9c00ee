import numpy as np
import pytest
import torch

from control.agents import ARCHITECTURES, AgentConfig, AgentConfigError, DDPGAgent, DDPGConfig, ObservationLayout
from control.agents.networks import vector_features

LAYOUT = ObservationLayout()


def _agent(arch, **kw):
    image = None if arch.startswith("state") else (64, 64, 3)
    return DDPGAgent(AgentConfig(architecture=arch, **kw), DDPGConfig(), obs_dim=7, goal_dim=2, action_dim=4,
                     layout=LAYOUT, image_shape=image, seed=0)


def _inputs(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-1, 1, (n, 7)).astype(np.float32), rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8))


@pytest.mark.parametrize("arch", sorted(ARCHITECTURES))
def test_every_architecture_acts_in_range(arch):
    agent = _agent(arch)
    obs, goal, img = _inputs()
    a = agent.act(obs, goal, None if arch.startswith("state") else img, explore=False)
    assert a.shape == (5, 4) and np.all(np.abs(a) <= 1)


def test_unknown_architecture_is_refused_with_the_choices():
    with pytest.raises(AgentConfigError, match="unknown architecture 'cam-magic'.*cam-active-abstr"):
        AgentConfig(architecture="cam-magic")


def test_object_centric_and_absolute_features():
    obs = torch.tensor([[1.0, 2.0, 0.5, 0.5, 9.0, 8.0, 1.0]])
    g = torch.tensor([[3.0, 1.0]])
    np.testing.assert_allclose(vector_features("object_centric", obs, g, LAYOUT), [[0.5, 1.5, 2.5, 0.5, 9, 8]])
    np.testing.assert_allclose(vector_features("absolute", obs, g, LAYOUT), [[1, 2, 0.5, 0.5, 3, 1, 9, 8]])
    np.testing.assert_allclose(vector_features("no_estimate", obs, g, LAYOUT), [[1, 2, 3, 1, 9, 8]])


def test_abstr_gripper_head_ignores_the_image_but_camera_head_sees_it():
    agent = _agent("cam-active-abstr")
    obs, goal, img = _inputs()
    _, _, other = _inputs(seed=1)
    a, b = agent.act(obs, goal, img, explore=False), agent.act(obs, goal, other, explore=False)
    np.testing.assert_array_equal(a[:, :2], b[:, :2])
    assert not np.allclose(a[:, 2:], b[:, 2:])
    full = _agent("cam-active-full")
    a, b = full.act(obs, goal, img, explore=False), full.act(obs, goal, other, explore=False)
    assert not np.allclose(a[:, :2], b[:, :2])


def test_static_image_agent_never_sees_the_estimate():
    agent = _agent("cam-static-image")
    obs, goal, img = _inputs()
    moved = obs.copy()
    moved[:, 2:4] += 0.3  # a different ô
    np.testing.assert_array_equal(agent.act(obs, goal, img, False), agent.act(moved, goal, img, False))


def test_camera_policies_static_random_and_override():
    obs, goal, img = _inputs(200)
    static = _agent("cam-static").act(obs, goal, img, explore=True)
    assert np.all(static[:, 2:] == 0)
    rand = _agent("cam-random").act(obs, goal, img, explore=False)
    assert rand[:, 2:].std() > 0.4  # uniform in [-1, 1]: std 0.577
    override = _agent("cam-active-abstr", camera_override="zero").act(obs, goal, img, explore=True)
    assert np.all(override[:, 2:] == 0)


def test_random_camera_override_moves_the_eye_at_random_and_holds_the_head_near_zero():
    obs, goal, img = _inputs(200)
    agent = _agent("cam-active-abstr", camera_override="random")
    a = agent.act(obs, goal, img, explore=False)
    assert a[:, 2:].std() > 0.4  # executed camera: uniform in [-1, 1]
    grip, cam = torch.zeros(3, 2), torch.full((3, 2), 2.0)
    assert float(agent._pretanh_l2(grip, cam)) == pytest.approx(2.0)  # the unused head is penalised
    learned = _agent("cam-active-abstr")
    assert float(learned._pretanh_l2(grip, cam)) == pytest.approx(2.0)
    assert float(_agent("cam-active-abstr", camera_override="zero")._pretanh_l2(grip, cam)) == 0.0
    with pytest.raises(AgentConfigError, match="camera_override"):
        AgentConfig(camera_override="wiggle")


def test_architecture_needing_images_refuses_a_state_env():
    with pytest.raises(AgentConfigError, match="needs images"):
        DDPGAgent(AgentConfig(architecture="cam-static"), DDPGConfig(), 7, 2, 4, LAYOUT, None)


def test_cnn_matches_the_paper_shape():
    agent = _agent("cam-static")
    enc = agent.actor.encoder
    convs = [m for m in enc.conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [16, 32, 64] and [c.stride[0] for c in convs] == [2, 2, 4]
    x = torch.zeros(2, 64, 64, 3, dtype=torch.uint8)
    assert enc.conv(x.permute(0, 3, 1, 2).float()).shape == (2, 64, 4, 4)  # 'same': 64 -> 32 -> 16 -> 4
    assert enc(x).shape == (2, 64)
