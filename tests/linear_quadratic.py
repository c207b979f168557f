"""A linear-Gaussian policy on a linear-quadratic system, with its exact policy gradient (shared by the
policy-gradient test modules)."""

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.5], [1.0]])
Q, R = np.eye(2), 0.1 * np.eye(1)
MU0, SIGMA0 = np.array([1.0, 0.0]), 0.1 * np.eye(2)
HORIZON, GAMMA = 5, 0.95


class LinearQuadratic(gym.Env):
    """s' = A s + B a, r = -(s'Qs + a'Ra), s_0 ~ N(MU0, SIGMA0), terminated after HORIZON steps."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = spaces.Box(-1e6, 1e6, (1,), np.float64)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.s = self.np_random.multivariate_normal(MU0, SIGMA0)
        return self.s.copy(), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(1)
        reward = -(self.s @ Q @ self.s + a @ R @ a)
        self.s = A @ self.s + B @ a
        self.t += 1
        return self.s.copy(), float(reward), self.t >= HORIZON, False, {}


def exact_gradient(model):
    """grad J of J = sum_t gamma^t E[r_t], propagating the state's mean and covariance in closed form."""
    policy = model.policy
    w = policy.action_net.weight.detach().double().clone().requires_grad_(True)
    b = policy.action_net.bias.detach().double().clone().requires_grad_(True)
    log_std = policy.log_std.detach().double().clone().requires_grad_(True)
    a_, b_, q_, r_ = (th.as_tensor(x) for x in (A, B, Q, R))
    m, s = th.as_tensor(MU0), th.as_tensor(SIGMA0)
    var_a = th.diag(th.exp(2 * log_std))
    j = th.zeros((), dtype=th.float64)
    for t in range(HORIZON):
        mean_a = w @ m + b
        cov_a = w @ s @ w.T + var_a
        j = j - GAMMA**t * (th.trace(q_ @ s) + m @ q_ @ m + th.trace(r_ @ cov_a) + mean_a @ r_ @ mean_a)
        closed = a_ + b_ @ w
        m = a_ @ m + b_ @ mean_a
        s = closed @ s @ closed.T + b_ @ var_a @ b_.T
    j.backward()
    by_id = {id(policy.action_net.weight): w.grad, id(policy.action_net.bias): b.grad, id(policy.log_std): log_std.grad}
    return th.cat([by_id[id(p)].reshape(-1) for p in model.actor_params]).numpy()
