"""One camera vocabulary (control.camera.CameraPolicy) for the env's camera_mode, the architectures'
ArchSpec.camera, AgentConfig.camera_override, the curriculum's stages and the camera-switch diagnostic;
the names of before it ('learned', 'zero', LEGACY_NAMES) still read from checkpoints and config.json files
written then."""

import json
from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import control.envs  # noqa: F401 (registers the ids)
from control.agents import ARCHITECTURES, AgentConfig, AgentConfigError, ArchSpec
from control.camera import CAMERA_POLICIES, LEGACY_NAMES, CameraPolicy, to_plain
from control.envs import CAMERA_MODES, PushEnvConfig
from control.experiments.curriculum import agent_config_of, load_policy
from control.experiments.runs import read_stage_record
from control.experiments.variants import VARIANTS
from control.sim import ConfigError

REPO = Path(__file__).resolve().parents[2]
#: A curriculum trained at ecde715 (2026-12-14), before control.camera (81b3c5d): its static stage's config.json says 'zero'
PRE_VOCABULARY_RUN = REPO / "results/cpu/rl/cam-active-abstr/seed0"
VALUES = r"'static', 'active', 'random'"


@pytest.fixture(scope="module", autouse=True)
def _an_optimiser_before_any_rendering():
    """This machine's torch loads triton with its first optimiser, which crashes (SIGSEGV) a process whose
    GL renderer has already run; the pipelines make their agents first, and so does this module."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def test_the_enum_is_its_string_value():
    assert CAMERA_POLICIES == CAMERA_MODES == ("static", "active", "random")
    assert [CameraPolicy(v) for v in CAMERA_POLICIES] == [CameraPolicy.STATIC, CameraPolicy.ACTIVE, CameraPolicy.RANDOM]
    assert CameraPolicy.STATIC == "static" and str(CameraPolicy.STATIC) == f"{CameraPolicy.STATIC}" == "static"
    assert json.dumps({"m": CameraPolicy.RANDOM}) == '{"m": "random"}'
    plain = to_plain({"a": [CameraPolicy.ACTIVE, (CameraPolicy.STATIC, 1)], "b": None})
    assert plain == {"a": ["active", ("static", 1)], "b": None}
    assert type(plain["a"][0]) is str and type(plain["a"][1]) is tuple
    assert LEGACY_NAMES == {"learned": CameraPolicy.ACTIVE, "zero": CameraPolicy.STATIC}


# ------------------------------------------------------------------------------------ the env
@pytest.mark.parametrize("mode", [*CameraPolicy, *CAMERA_POLICIES])
def test_the_env_takes_the_enum_or_its_value_and_holds_the_enum(mode):
    cfg = PushEnvConfig(camera_mode=mode)
    assert cfg.camera_mode is CameraPolicy(mode)
    assert json.dumps(asdict(cfg)["camera_mode"]) == f'"{CameraPolicy(mode).value}"'


@pytest.mark.parametrize("bad", ["wobbly", "learned", "zero", "STATIC", None, 1])
def test_the_env_refuses_an_unknown_camera_mode_listing_the_enum(bad):
    with pytest.raises(ConfigError, match=f"camera_mode must be one of {VALUES}.*CameraPolicy.*got {bad!r}"):
        PushEnvConfig(camera_mode=bad)


def test_gym_make_takes_the_enum_and_acts_as_with_the_string():
    a = np.array([0.2, -0.1, 1.0, 1.0])
    runs = []
    for mode in (CameraPolicy.STATIC, "static"):
        e = gym.make("control.envs:OccludedPush-v0", camera_mode=mode).unwrapped
        assert e.config.camera_mode is CameraPolicy.STATIC
        obs0, _ = e.reset(seed=0)
        obs, *_ = e.step(a)
        np.testing.assert_array_equal(obs["observation"][4:6], obs0["observation"][4:6])  # the camera held still
        runs.append(obs["observation"])
        e.close()
    np.testing.assert_array_equal(*runs)


# ------------------------------------------------------------------------------------ the agents
def test_every_architecture_names_a_camera_policy():
    assert {name: spec.camera for name, spec in ARCHITECTURES.items()} == {
        "cam-active-full": CameraPolicy.ACTIVE, "cam-active-abstr": CameraPolicy.ACTIVE,
        "cam-static": CameraPolicy.STATIC, "cam-static-absolute": CameraPolicy.STATIC,
        "cam-static-image": CameraPolicy.STATIC, "cam-random": CameraPolicy.RANDOM,
        "state": CameraPolicy.ACTIVE, "state-plain": CameraPolicy.ACTIVE}
    assert all(type(s.camera) is CameraPolicy for s in ARCHITECTURES.values())
    assert ArchSpec("plain", False, "plain", "random").camera is CameraPolicy.RANDOM
    with pytest.raises(ValueError, match=f"ArchSpec.camera must be one of {VALUES}"):
        ArchSpec("plain", False, "plain", "learned")


def test_agent_config_takes_the_override_as_enum_or_value_and_refuses_others():
    assert AgentConfig().camera_override is None
    assert AgentConfig(camera_override="static").camera_override is CameraPolicy.STATIC
    assert AgentConfig(camera_override=CameraPolicy.RANDOM).camera_override is CameraPolicy.RANDOM
    for bad in ("wiggle", CameraPolicy.ACTIVE, "active"):
        with pytest.raises(AgentConfigError, match=r"camera_override must be None or one of 'static', 'random' "
                                                   r"\(control.camera.CameraPolicy\)"):
            AgentConfig(camera_override=bad)
    with pytest.raises(AgentConfigError, match=r"'zero' is the old name of 'static'"):
        AgentConfig(camera_override="zero")  # the old names are read from old files only (agent_config_of)


def test_the_curriculum_and_the_camera_switch_use_the_enum():
    from pipelines import camera_switch

    overrides = {s.camera_override for _, stages in VARIANTS.values() for s in stages}
    assert overrides == {None, CameraPolicy.STATIC, CameraPolicy.RANDOM}
    assert all(o is None or type(o) is CameraPolicy for o in overrides)
    for env_mode, override in camera_switch.MODES.values():
        assert type(env_mode) is CameraPolicy and (override is None or type(override) is CameraPolicy)
        PushEnvConfig(camera_mode=env_mode)
        AgentConfig(camera_override=override)


def test_no_module_spells_the_old_camera_names():
    """'learned' and 'zero' as string constants live in control/camera.py's LEGACY_NAMES only."""
    import ast

    found = []
    for path in [*sorted((REPO / "control").rglob("*.py")), REPO / "pipelines/camera_switch.py"]:
        if path == REPO / "control/camera.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in ("learned", "zero"):
                found.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not found, found


# ------------------------------------------------------------------ files written before the vocabulary
def test_a_config_record_with_the_names_before_the_enum_reads_as_the_enum():
    record = read_stage_record(PRE_VOCABULARY_RUN / "static-nodistr")
    assert record["agent"]["camera_override"] == "zero" and record["stage"]["camera_override"] == "zero"
    cfg = agent_config_of(record["agent"])
    assert cfg.camera_override is CameraPolicy.STATIC and cfg.image_merge == "after_first"
    randpre = agent_config_of({**record["agent"], "camera_override": "random"})
    assert randpre.camera_override is CameraPolicy.RANDOM
    with pytest.raises(AgentConfigError, match="camera_override"):
        agent_config_of({**record["agent"], "camera_override": "wiggle"})


def test_a_checkpoint_saying_zero_loads_and_acts_as_before(tmp_path):
    """The committed policy of results/cpu/rl/ (its distractors stage: override None) rewritten as its
    static-nodistr stage stored it (camera_override 'zero', the name before CameraPolicy): it loads, keeps its
    camera still and moves its hand exactly as the committed policy; saved again, it says 'static' in
    plain strings that torch's weights-only loading reads."""
    committed = PRE_VOCABULARY_RUN / "policy.pt"
    ck = torch.load(committed, map_location="cpu", weights_only=True)
    assert ck["agent"]["agent_config"]["camera_override"] is None
    ck["agent"]["agent_config"]["camera_override"] = "zero"
    ck["config"]["agent"]["camera_override"] = ck["config"]["stage"]["camera_override"] = "zero"
    legacy = tmp_path / "legacy.pt"
    torch.save(ck, legacy)

    env = gym.make("control.envs:OccludedPushDistractors-v0")
    agent, record = load_policy(legacy, env)
    original, _ = load_policy(committed, env)
    obs, _ = env.reset(seed=3)
    args = (obs["observation"][None], obs["desired_goal"][None], obs["image"][None])
    assert agent.cfg.camera_override is CameraPolicy.STATIC and agent.camera_policy is CameraPolicy.STATIC
    assert record["stage"]["camera_override"] == "zero"  # the record as it was written
    assert original.camera_policy is CameraPolicy.ACTIVE
    a, b = agent.act(*args, explore=False), original.act(*args, explore=False)
    np.testing.assert_array_equal(a[:, :2], b[:, :2])
    assert np.all(a[:, 2:] == 0) and np.any(b[:, 2:] != 0)

    resaved = tmp_path / "resaved.pt"
    torch.save({**ck, "agent": agent.state_dict(optimizers=False)}, resaved)
    back = torch.load(resaved, map_location="cpu", weights_only=True)
    assert type(back["agent"]["agent_config"]["camera_override"]) is str
    assert back["agent"]["agent_config"]["camera_override"] == "static"
    again, _ = load_policy(resaved, env)
    np.testing.assert_array_equal(again.act(*args, explore=False), a)
    env.close()

