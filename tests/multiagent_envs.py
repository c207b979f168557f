"""Small PettingZoo envs for the multi-agent tests."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class DyingAgents(ParallelEnv):
    """Agent "b" terminates at step 2; the episode is truncated at step 4; reward = the action."""

    metadata = {"name": "dying_agents"}
    possible_agents = ["a", "b"]

    def observation_space(self, agent):
        return spaces.Box(-100, 100, (1,), np.float32)

    def action_space(self, agent):
        return spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, seed=None, options=None):
        self.t, self.agents = 0, list(self.possible_agents)
        return {a: np.array([-1.0], np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        obs = {a: np.array([self.t], np.float32) for a in actions}
        rewards = {a: float(actions[a][0]) for a in actions}
        term = {a: a == "b" and self.t == 2 for a in actions}
        trunc = {a: self.t == 4 and not term[a] for a in actions}
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        return obs, rewards, term, trunc, {a: {} for a in actions}
