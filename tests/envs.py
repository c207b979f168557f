"""Small envs for tests of bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointEnv(gym.Env):
    """A 2-D point pushed by its action; reward -|x|^2; episodes of ``horizon`` steps."""

    def __init__(self, horizon: int = 20, low: float = -1.0, high: float = 1.0, nan_reward: bool = False):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = spaces.Box(low, high, (2,), np.float32)
        self.horizon, self.nan_reward = horizon, nan_reward

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.t = 0
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + 0.1 * np.asarray(action, dtype=np.float32)).astype(np.float32)
        self.t += 1
        reward = float("nan") if self.nan_reward and self.t == 3 else -float(self.x @ self.x)
        return self.x.copy(), reward, False, self.t >= self.horizon, {}


class TupleObsEnv(PointEnv):
    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3)))
