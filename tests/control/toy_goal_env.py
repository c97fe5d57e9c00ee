"""A tiny goal env for the learner's tests: a point on a plane moves towards a goal (no MuJoCo)."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointGoalEnv(gym.Env):
    def __init__(self, max_steps: int = 10, step: float = 0.2, radius: float = 0.05):
        self.max_steps, self.step_size, self.radius = max_steps, step, radius
        box = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.5, 0.5, 2)
        self.goal = self.np_random.uniform(-0.5, 0.5, 2)
        self.t = 0
        return self._obs(), {"is_success": False}

    def _obs(self):
        p = self.pos.astype(np.float32)
        return {"observation": p.copy(), "achieved_goal": p.copy(), "desired_goal": self.goal.astype(np.float32)}

    def compute_reward(self, achieved_goal, desired_goal, info):
        d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return -(d >= self.radius).astype(np.float64)

    def compute_terminated(self, achieved_goal, desired_goal, info):
        return np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1) < self.radius

    def step(self, action):
        self.pos = np.clip(self.pos + self.step_size * np.clip(action, -1, 1), -1, 1)
        self.t += 1
        o = self._obs()
        success = bool(self.compute_terminated(o["achieved_goal"], o["desired_goal"], {}))
        return o, float(self.compute_reward(o["achieved_goal"], o["desired_goal"], {})), success, \
            (not success) and self.t >= self.max_steps, {"is_success": success}
