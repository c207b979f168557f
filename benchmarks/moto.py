"""MOTO against the policy gradients on the linear-quadratic system (``LinearQuadratic-v0``, its defaults): episodes
until the deterministic policy's expected return is within 1% of the Riccati optimum.

- MOTO with its time-varying linear-Gaussian policy (the zoo entry's settings);
- our TRPO and GPOMDP with a ``LinearGaussianPolicy`` on the state plus a time feature ``t / T`` (a linear policy
  cannot have time-varying gains; the time feature gives it time-varying offsets), at their zoo-like settings:
  50 episodes per update.

Every policy here is linear in the state, so its expected return is computed exactly after each update
(:func:`sb3_policysearch.envs.linear_policy_return`; no evaluation episodes). Writes ``results/moto_lq.md``,
``results/moto_lq.png`` and ``results/moto_lq.json``.

Run by hand (about 15 minutes on 2 cores)::

    OMP_NUM_THREADS=1 python benchmarks/moto.py
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from multiprocessing import get_context
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

RESULTS = Path(__file__).parent / "results"
EPISODES_PER_UPDATE = 50
N_ENVS = 5
LABELS = ("MOTO", "TRPO (ours)", "GPOMDP (ours)")


def _time_feature_env(seed: int) -> Any:
    """``LinearQuadratic-v0`` with ``t / T`` appended to the observation, in ``N_ENVS`` slots."""
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    class TimeFeature(gym.ObservationWrapper):
        def __init__(self, env: gym.Env):
            super().__init__(env)
            low = np.append(env.observation_space.low, 0.0)
            high = np.append(env.observation_space.high, 1.0)
            self.observation_space = gym.spaces.Box(low, high, dtype=np.float64)
            self.t = 0

        def reset(self, **kwargs: Any) -> Any:
            self.t = 0
            return super().reset(**kwargs)

        def step(self, action: Any) -> Any:
            self.t += 1
            return super().step(action)

        def observation(self, observation: np.ndarray) -> np.ndarray:
            return np.append(observation, self.t / self.env.unwrapped.horizon)

    return make_vec_env("LinearQuadratic-v0", n_envs=N_ENVS, seed=seed, wrapper_class=TimeFeature)


def _linear_gains(model: Any, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """``K_t, k_t`` of a ``LinearGaussianPolicy`` on ``[x, t / T]``: ``u = W_x x + w_t t / T + b``."""
    weight = model.policy.action_net.weight.detach().double().numpy()
    bias = model.policy.action_net.bias.detach().double().numpy()
    gains = np.repeat(weight[None, :, :-1], horizon, axis=0)
    offsets = weight[None, :, -1] * (np.arange(horizon)[:, None] / horizon) + bias
    return gains, offsets


def run(job: tuple[str, int, int]) -> dict[str, Any]:
    warnings.filterwarnings("ignore")
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_policysearch as ps
    from sb3_policysearch.envs import LinearQuadraticEnv, linear_policy_return, riccati_gains

    label, seed, budget = job
    task = LinearQuadraticEnv()
    horizon = task.horizon
    _, optimum = riccati_gains(task)
    if label == "MOTO":
        model: Any = ps.MOTO(
            "TimeVaryingLinearGaussianPolicy",
            make_vec_env("LinearQuadratic-v0", n_envs=N_ENVS, seed=seed),
            n_episodes=EPISODES_PER_UPDATE,
            epsilon=0.2,
            entropy_loss=0.01,
            seed=seed,
        )

        def gains() -> tuple[np.ndarray, np.ndarray]:
            return (model.policy.gains.detach().numpy(), model.policy.offsets.detach().numpy())

    else:
        cls = ps.TRPO if label.startswith("TRPO") else ps.GPOMDP
        kwargs: dict[str, Any] = (
            {"n_steps": EPISODES_PER_UPDATE * horizon // N_ENVS, "gamma": 1.0, "gae_lambda": 1.0}
            if cls is ps.TRPO
            else {"n_episodes": EPISODES_PER_UPDATE, "gamma": 1.0, "learning_rate": 1e-2}
        )
        model = cls("LinearGaussianPolicy", _time_feature_env(seed), seed=seed, **kwargs)

        def gains() -> tuple[np.ndarray, np.ndarray]:
            return _linear_gains(model, horizon)

    curve: list[tuple[int, float]] = []
    start = time.perf_counter()
    episodes = 0
    while episodes < budget:
        model.learn(EPISODES_PER_UPDATE * horizon, reset_num_timesteps=episodes == 0)
        episodes = model.num_timesteps // horizon
        gap = (optimum - linear_policy_return(task, *gains())) / abs(optimum)
        curve.append((episodes, float(gap)))
    solved = next((e for e, gap in curve if gap <= 0.01), None)
    return {
        "label": label,
        "seed": seed,
        "curve": curve,
        "solved": solved,
        "final_gap": curve[-1][1],
        "seconds": time.perf_counter() - start,
    }


def linear_floor() -> float:
    """The gap of the best policy TRPO and GPOMDP can represent here (a constant gain and an offset affine in
    ``t / T``), found by Nelder-Mead on the exact return."""
    import scipy.optimize

    from sb3_policysearch.envs import LinearQuadraticEnv, linear_policy_return, riccati_gains

    task = LinearQuadraticEnv()
    horizon = task.horizon
    _, optimum = riccati_gains(task)
    ramp = np.arange(horizon)[:, None] / horizon

    def negative_return(p: np.ndarray) -> float:
        return -linear_policy_return(task, np.repeat(p[None, None, :2], horizon, axis=0), p[2] * ramp + p[3])

    best = scipy.optimize.minimize(
        negative_return,
        np.array([-1.0, -1.0, 0.0, 0.0]),
        method="Nelder-Mead",
        options={"maxiter": 20_000, "xatol": 1e-10, "fatol": 1e-12},
    )
    return float((optimum + best.fun) / abs(optimum))


def render(results: list[dict[str, Any]], budget: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = [
        "# MOTO vs policy gradients on the linear-quadratic system",
        "",
        f"`LinearQuadratic-v0` (defaults: point mass, horizon 50), {EPISODES_PER_UPDATE} episodes per update, "
        f"budget {budget} episodes, 3 seeds. Gap: `(J* - J) / |J*|` of the deterministic policy, computed exactly; "
        "`OMP_NUM_THREADS=1 python benchmarks/moto.py`. MOTO: `epsilon` 0.2, `entropy_loss` 0.01, `n_reuse` 3 (the "
        "zoo entry); TRPO: `target_kl` 0.01 (its default), `gamma` 1, `gae_lambda` 1; GPOMDP: Adam at 1e-2, "
        "`gamma` 1; both on a `LinearGaussianPolicy` of `[x, t / T]`.",
        "",
        "| algorithm | episodes to 1% (median [min, max]) | solved | final gap (median) | s per run |",
        "| --- | --- | --- | --- | --- |",
    ]
    fig, ax = plt.subplots(figsize=(7, 4))
    for color, label in zip(("C0", "C1", "C2"), LABELS, strict=False):
        runs = [r for r in results if r["label"] == label]
        solved = [r["solved"] for r in runs if r["solved"] is not None]
        med = f"{int(np.median(solved))} [{min(solved)}, {max(solved)}]" if len(solved) == len(runs) else "-"
        lines.append(
            f"| {label} | {med} | {len(solved)}/{len(runs)} | {np.median([r['final_gap'] for r in runs]):.2e} | "
            f"{np.mean([r['seconds'] for r in runs]):.0f} |"
        )
        for i, r in enumerate(runs):
            e, g = np.array(r["curve"]).T
            ax.semilogy(e, np.maximum(g, 1e-6), color=color, alpha=0.8, label=label if i == 0 else None)
    lines += [
        "",
        f"The best policy TRPO and GPOMDP can represent here (a constant gain, an offset affine in `t / T`) is within "
        f"{abs(linear_floor()):.1e} of the optimum (the Riccati gains vary only near the end, where the state is "
        "near 0), so their gaps measure learning speed, not what the policy can express.",
    ]
    ax.axhline(0.01, color="k", lw=0.8, ls="--")
    ax.set_xlabel("episodes")
    ax.set_ylabel("relative gap to the Riccati optimum")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "moto_lq.png", dpi=120)
    (RESULTS / "moto_lq.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget", type=int, default=3000, help="episodes per run")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--render", action="store_true", help="only rewrite the table and the plot")
    args = parser.parse_args()
    path = RESULTS / "moto_lq.json"
    if not args.render:
        jobs = [(label, seed, args.budget) for label in LABELS for seed in range(args.seeds)]
        with get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(run, jobs)
        path.write_text(json.dumps({"budget": args.budget, "results": results}, indent=1))
    data = json.loads(path.read_text())
    render(data["results"], data["budget"])


if __name__ == "__main__":
    main()
