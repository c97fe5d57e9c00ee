"""Registered gymnasium ids of the paper's settings. The camera mode (a control.camera.CameraPolicy
or its value: 'static', 'active', 'random'), the detector and every number are keyword arguments of
``gymnasium.make``:

    gymnasium.make("OccludedPushDistractors-v0", camera_mode="static", detector=my_detector)
"""

from gymnasium.envs.registration import register, registry

from control.envs.push_env import (
    CAMERA_MODES, MEMORY_CHOICES, OBSERVATION_FIELDS, OccludedPushEnv, PushEnvConfig, observation_fields, privileged_fields,
)

ENV_IDS = {
    "OccludedPush-v0": dict(with_distractors=False),
    "OccludedPushDistractors-v0": dict(with_distractors=True),
    # the learner's proof setting: true cube xy observed, no image
    "OccludedPushState-v0": dict(with_distractors=False, state_only=True),
}

for _id, _kwargs in ENV_IDS.items():
    if _id not in registry:
        # The env truncates itself at max_episode_steps (config), so no TimeLimit wrapper.
        register(id=_id, entry_point="control.envs.push_env:OccludedPushEnv", kwargs=_kwargs)

__all__ = ["CAMERA_MODES", "ENV_IDS", "MEMORY_CHOICES", "OBSERVATION_FIELDS", "OccludedPushEnv", "PushEnvConfig",
           "observation_fields", "privileged_fields"]
