import numpy as np
import pytest
import torch

from control.agents import ARCHITECTURES, AgentConfig, AgentConfigError, DDPGAgent, DDPGConfig, ObservationLayout
from control.agents.networks import vector_features
from control.camera import CameraPolicy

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
    zero = _agent("cam-active-abstr", camera_override=CameraPolicy.STATIC)
    assert np.all(zero.act(obs, goal, img, explore=False)[:, 2:] == 0)  # the camera is still when acting


def test_static_pretraining_explores_the_camera_as_the_original():
    """camera_override=STATIC zeroes the camera inside the actor; exploration comes after, so the
    random steps move the camera (the critic learns camera actions) and the rest carry only noise."""
    obs, goal, img = _inputs(2000)
    agent = _agent("cam-active-abstr", camera_override=CameraPolicy.STATIC)
    cam = agent.act(obs, goal, img, explore=True)[:, 2:]
    moved = np.abs(cam).max(axis=1) > 5 * agent.ddpg.noise_std
    assert 0.15 < moved.mean() < 0.25  # the random_eps = 0.2 uniform steps
    assert cam[moved].std() > 0.4  # uniform in [-1, 1]
    assert np.abs(cam[~moved]).max() <= 5 * agent.ddpg.noise_std  # elsewhere zero + N(0, noise_std)
    static = _agent("cam-static").act(obs, goal, img, explore=True)
    assert np.all(static[:, 2:] == 0)  # a static architecture's camera never moves


@pytest.mark.parametrize("arch", ["cam-active-abstr", "cam-active-full", "cam-static", "state"])
def test_untrained_actor_outputs_near_zero_actions(arch):
    """Output layers uniform in +-3e-3 (the original): no drift of the camera before training."""
    agent = _agent(arch)
    obs, goal, img = _inputs(64)
    a = agent.act(obs * 3, goal * 3, None if arch == "state" else img, explore=False)
    assert np.abs(a).max() < 0.05
    torch_init = _agent(arch, weight_init="torch")
    assert np.abs(torch_init.act(obs * 3, goal * 3, None if arch == "state" else img, explore=False)).max() > 0.05


def test_image_embedding_enters_after_the_trunk():
    obs, goal, img = _inputs()
    for arch in ("cam-active-abstr", "cam-active-full", "cam-static"):
        agent = _agent(arch)
        actor = agent.actor.eval()
        vec, image = agent._vec(obs, goal), torch.as_tensor(img)
        with torch.no_grad():
            grip, cam = actor(vec, image)
            trunk, emb = actor.trunk(actor.first(vec)), actor.encoder(image)
            want_grip = actor.gripper_head(trunk if arch == "cam-active-abstr" else trunk + emb)
            torch.testing.assert_close(grip, want_grip)
            if arch != "cam-static":
                torch.testing.assert_close(cam, actor.camera_head(trunk + emb))  # one linear layer on trunk + image
        assert not hasattr(actor, "camera_branch")
        n_fc = sum(isinstance(m, torch.nn.LayerNorm) for m in actor.modules())
        assert n_fc == 3  # the 3-layer trunk, no extra FC layer in any head
    legacy = _agent("cam-active-abstr", image_merge="after_first")
    assert hasattr(legacy.actor, "camera_branch")


def test_camera_xy_in_the_features_is_a_setting():
    obs = torch.tensor([[1.0, 2.0, 0.5, 0.5, 9.0, 8.0, 1.0]])
    g = torch.tensor([[3.0, 1.0]])
    np.testing.assert_allclose(vector_features("object_centric", obs, g, LAYOUT, camera=False), [[0.5, 1.5, 2.5, 0.5]])
    with_cam, without = _agent("cam-static"), _agent("cam-static", camera_in_features=False)
    assert with_cam.normalizer.sum.size == 6 and without.normalizer.sum.size == 4
    o, goal, img = _inputs()
    moved = o.copy()
    moved[:, 4:6] += 0.5  # another camera xy
    np.testing.assert_array_equal(without.act(o, goal, img, False), without.act(moved, goal, img, False))


def test_random_camera_override_moves_the_camera_at_random_and_holds_the_head_near_zero():
    obs, goal, img = _inputs(200)
    agent = _agent("cam-active-abstr", camera_override=CameraPolicy.RANDOM)
    a = agent.act(obs, goal, img, explore=False)
    assert a[:, 2:].std() > 0.4  # executed camera: uniform in [-1, 1]
    grip, cam = torch.zeros(3, 2), torch.full((3, 2), 2.0)
    assert float(agent._pretanh_l2(grip, cam)) == pytest.approx(2.0)  # the unused head is penalised
    learned = _agent("cam-active-abstr")
    assert float(learned._pretanh_l2(grip, cam)) == pytest.approx(2.0)
    # the unused head of static pretraining is held near zero too (it keeps the camera still at the switch)
    static_pretraining = _agent("cam-active-abstr", camera_override=CameraPolicy.STATIC)
    assert float(static_pretraining._pretanh_l2(grip, cam)) == pytest.approx(2.0)
    with pytest.raises(AgentConfigError, match="camera_override"):
        AgentConfig(camera_override="wiggle")


def test_camera_action_l2_weighs_only_a_camera_head_that_moves_the_camera():
    from dataclasses import replace

    grip, cam = torch.full((3, 2), 1.0), torch.full((3, 2), 2.0)  # squares: 1 per gripper dim, 4 per camera dim
    for override, expected in ((None, (2 * 1.0 + 0.25 * 2 * 4.0) / 4),  # learned camera: its head at 0.25
                               (CameraPolicy.STATIC, 2.5), (CameraPolicy.RANDOM, 2.5)):  # unused head: action_l2
        agent = _agent("cam-active-abstr", camera_override=override)
        agent.ddpg = replace(agent.ddpg, action_l2=1.0, camera_action_l2=0.25)
        assert float(agent._pretanh_l2(grip, cam)) == pytest.approx(expected), override
    free = _agent("cam-active-abstr")
    free.ddpg = replace(free.ddpg, camera_action_l2=0.0)
    cam_pre = cam.clone().requires_grad_(True)
    free._pretanh_l2(grip, cam_pre).backward()
    assert cam_pre.grad is not None and float(cam_pre.grad.abs().max()) == 0.0  # no pull on the camera's steps
    with pytest.raises(AgentConfigError, match="camera_action_l2"):
        DDPGConfig(camera_action_l2=-1.0)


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


def test_camera_noise_is_its_own_setting():
    obs, goal, img = _inputs(2000)
    from dataclasses import replace

    agent = _agent("cam-active-abstr")
    agent.ddpg = replace(agent.ddpg, noise_std=0.2, camera_noise_std=0.01, random_eps=0.0)
    a = agent.act(obs, goal, img, explore=True)
    assert 0.15 < a[:, :2].std() < 0.25 and a[:, 2:].std() < 0.02


def test_random_shift_moves_each_image_by_at_most_pad_pixels_with_repeated_borders():
    from control.agents.networks import random_shift

    g = torch.Generator().manual_seed(0)
    img = torch.randint(0, 255, (64, 16, 16, 3), dtype=torch.uint8, generator=g)
    out = random_shift(img, 2, generator=torch.Generator().manual_seed(1))
    assert out.shape == img.shape and out.dtype == torch.uint8
    padded = torch.nn.functional.pad(img.permute(0, 3, 1, 2).float(), (2, 2, 2, 2), mode="replicate").permute(0, 2, 3, 1)
    offsets = set()
    for b in range(len(img)):
        hits = [(dy, dx) for dy in range(5) for dx in range(5)
                if torch.equal(padded[b, dy:dy + 16, dx:dx + 16].to(torch.uint8), out[b])]
        assert hits, "every output is a window of the padded image"
        offsets.add(hits[0])
    assert len(offsets) > 10  # offsets differ between the images of a batch
    assert torch.equal(random_shift(img, 0), img)


def test_the_auxiliary_head_learns_cube_and_visibility_from_the_image_and_needs_a_privileged_critic():
    from control.agents import AgentConfigError, Batch
    from control.agents.config import PrivilegedLayout

    lay = PrivilegedLayout(gripper=(0, 2), cube=(2, 4), estimate=(4, 6), camera=(6, 8), distractors=(8, 8), rest=(8, 9))
    torch.manual_seed(0)
    cfg = AgentConfig(architecture="cam-static", critic="privileged", hidden=16, aux_weight=10.0)
    agent = DDPGAgent(cfg, DDPGConfig(batch_size=32), 7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0,
                      privileged_layout=lay, privileged_dim=9)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (32, 64, 64, 3), dtype=np.uint8)
    priv = np.zeros((32, 9), np.float32)
    priv[:, 2] = img[:, :32, :, 0].mean(axis=(1, 2)) / 255.0  # a target the image determines
    priv[:, 8] = img[:, 32:, :, 1].mean(axis=(1, 2)) / 255.0
    b = Batch(obs=np.zeros((32, 7), np.float32), next_obs=np.zeros((32, 7), np.float32), image=img, next_image=img,
              goal=np.zeros((32, 2), np.float32), action=np.zeros((32, 4), np.float32), reward=-np.ones(32, np.float32),
              terminal=np.zeros(32, np.float32), privileged=priv, next_privileged=priv)
    emb = lambda: agent.actor.encoder(torch.as_tensor(img))  # noqa: E731
    agent.actor.train()
    with torch.no_grad():
        before = float(agent._aux_loss(emb(), priv))
    for _ in range(60):
        agent.update(b)
    with torch.no_grad():
        after = float(agent._aux_loss(emb(), priv))
    assert after < 0.5 * before, (before, after)
    with pytest.raises(AgentConfigError, match="privileged"):
        AgentConfig(architecture="cam-static", aux_weight=1.0)


def test_zero_embedding_init_starts_as_the_vector_agent_and_the_image_enters_after_an_update():
    from control.agents import Batch

    obs, goal, img = _inputs(64)
    _, _, other = _inputs(64, seed=1)
    glorot = _agent("cam-static")
    assert not np.array_equal(glorot.act(obs, goal, img, False), glorot.act(obs, goal, other, False))
    agent = DDPGAgent(AgentConfig(architecture="cam-static", embedding_init="zeros"), DDPGConfig(), obs_dim=7, goal_dim=2,
                      action_dim=4, layout=LAYOUT, image_shape=(64, 64, 3), seed=0)
    np.testing.assert_array_equal(agent.act(obs, goal, img, False), agent.act(obs, goal, other, False))
    for net in (agent.actor, agent.critic):
        assert not net.encoder.out.weight.any() and net.encoder.conv[0].weight.any()  # only the output layer
    rng = np.random.default_rng(0)
    batch = Batch(obs=obs, next_obs=obs, image=img, next_image=other, goal=goal,
                  action=rng.uniform(-1, 1, (64, 4)).astype(np.float32), reward=-np.ones(64, np.float32),
                  terminal=np.zeros(64, np.float32))
    for _ in range(3):
        agent.update(batch)
    assert agent.actor.encoder.out.weight.abs().sum() > 0  # the image's path learns
    assert not np.array_equal(agent.act(obs, goal, img, False), agent.act(obs, goal, other, False))
    with pytest.raises(AgentConfigError, match="embedding_init must be 'glorot' or 'zeros'"):
        AgentConfig(embedding_init="ones")
