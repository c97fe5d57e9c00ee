"""AgentConfig.skip_idle_encoder: an 'abstr' actor whose camera head the stage does not execute runs without its
image (no CNN pass in acting or in the updates, the encoder's weights untouched), does the same actions as with
the CNN, and runs it again as soon as the camera is its own."""

import copy

import numpy as np
import pytest
import torch

from control.agents import AgentConfig, DDPGAgent, DDPGConfig, ObservationLayout
from control.camera import CameraPolicy
from tests.control.agents.image_batch import image_batch


def _batch(n=16, seed=0):
    return image_batch(n, seed)


def _agent(architecture="cam-active-abstr", camera="static", skip=True, **agent):
    cfg = AgentConfig(architecture=architecture, camera_override=camera, skip_idle_encoder=skip, hidden=32, **agent)
    return DDPGAgent(cfg, DDPGConfig(batch_size=16), 7, 2, 4, ObservationLayout(), (64, 64, 3), seed=0)


def _actor_conv_calls(agent, fn):
    calls = []
    hooks = [m.register_forward_hook(lambda *_: calls.append(1))
             for net in (agent.actor, agent.actor_target) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        fn()
    finally:
        for h in hooks:
            h.remove()
    return len(calls)


@pytest.mark.parametrize("camera", ["static", "random"])
def test_an_abstr_actor_without_the_camera_runs_no_cnn_and_keeps_its_encoder(camera):
    agent = _agent(camera=camera)
    assert agent.encoder_idle
    before = copy.deepcopy(agent.actor.state_dict())
    batch = _batch()
    obs, goal, img = batch.obs[:3], batch.goal[:3], batch.image[:3]
    assert _actor_conv_calls(agent, lambda: [agent.update(batch) for _ in range(3)]) == 0
    assert _actor_conv_calls(agent, lambda: agent.act(obs, goal, img, explore=True)) == 0
    after = agent.actor.state_dict()
    encoder = [k for k in before if k.startswith("encoder.")]
    assert encoder and all(torch.equal(before[k], after[k]) for k in encoder)
    assert not torch.equal(before["gripper_head.weight"], after["gripper_head.weight"])  # the hand still learns


def test_the_idle_encoder_changes_no_action():
    """The same weights act the same with and without the CNN while the camera is not the actor's."""
    batch = _batch()
    skip, run = _agent(skip=True), _agent(skip=False)
    run.actor.load_state_dict(skip.actor.state_dict())
    a = skip.act(batch.obs, batch.goal, batch.image, explore=False)
    b = run.act(batch.obs, batch.goal, batch.image, explore=False)
    np.testing.assert_array_equal(a, b)
    assert np.all(a[:, 2:] == 0)  # the static camera


@pytest.mark.parametrize("kwargs", [
    {"camera": None},                                   # the camera is the actor's: its image matters
    {"skip": False},                                    # the original: the CNN runs anyway
    {"architecture": "cam-active-full"},                # the gripper head reads the image too
    {"critic": "symmetric", "aux_weight": 0.0, "camera": None},
])
def test_the_cnn_runs_where_its_output_is_used_or_skipping_is_off(kwargs):
    agent = _agent(**kwargs)
    assert not agent.encoder_idle
    assert _actor_conv_calls(agent, lambda: agent.update(_batch())) > 0


def test_handing_the_camera_over_runs_the_encoder_again():
    """The next curriculum stage's agent (camera the actor's) starts from the idle stage's weights and runs the CNN."""
    first = _agent(camera="static")
    first.update(_batch())
    second = _agent(camera=None)
    second.load_state_dict(first.state_dict())
    assert second.camera_policy is CameraPolicy.ACTIVE and not second.encoder_idle
    assert _actor_conv_calls(second, lambda: second.update(_batch())) > 0
