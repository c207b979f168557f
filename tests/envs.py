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


class Box2x2ActionEnv(gym.Env):
    """SB3's DummyMultidimensionalAction with a reward: a (2, 2) Box action, reward -|a[0] - obs|^2; ``horizon``
    steps per episode (terminated when ``terminate``, else truncated). The env checks it gets the (2, 2) shape."""

    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.Box(-1, 1, (2, 2), np.float32)

    def __init__(self, horizon: int = 5, terminate: bool = True):
        self.horizon, self.terminate = horizon, terminate

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        self.obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.obs, {}

    def step(self, action):
        action = np.asarray(action)
        assert action.shape == (2, 2), action.shape  # the env sees the action in its own shape
        reward = -float(np.sum((action[0] - self.obs) ** 2))
        self.t += 1
        self.obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        end = self.t >= self.horizon
        return self.obs, reward, end and self.terminate, end and not self.terminate, {}


class ContextPointEnv(gym.Env):
    """A 1-D reaching task with a goal drawn at reset (the context, observation entry 1) and episodes of 8 to 19
    steps (drawn at reset)."""

    observation_space = spaces.Box(-5.0, 5.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.goal = float(self.np_random.uniform(-2, 2))
        self.x, self.t, self.length = 0.0, 0, int(self.np_random.integers(8, 20))
        return self._obs(), {}

    def _obs(self):
        return np.array([self.x, self.goal], np.float32)

    def step(self, action):
        self.x += 0.3 * float(np.asarray(action)[0])
        self.t += 1
        done = self.t >= self.length
        return self._obs(), -abs(self.x - self.goal), False, done, {"is_success": abs(self.x - self.goal) < 0.3}


class CrashingPointEnv(PointEnv):
    """A PointEnv whose process dies (``os._exit``) at step 3 of an episode: once (when ``marker`` does not exist
    yet; it is created then), or every time (``marker`` None)."""

    def __init__(self, marker: str | None = None):
        super().__init__()
        self.marker = marker

    def step(self, action):
        import os

        if self.t == 2 and (self.marker is None or not os.path.exists(self.marker)):
            if self.marker is not None:
                open(self.marker, "w").close()
            os._exit(1)
        return super().step(action)


class VariedLengthEnv(gym.Env):
    """Episodes of 1 to 12 steps (drawn at reset); reward 1 + [action > 0] (exact in float32), success when
    the last action was positive. Counts its ``step`` calls."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.n_steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.length, self.t = int(self.np_random.integers(1, 13)), 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        self.n_steps += 1
        self.t += 1
        positive = bool(np.asarray(action)[0] > 0)
        obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        done = self.t >= self.length
        return obs, 1.0 + positive, done, False, {"is_success": positive} if done else {}
