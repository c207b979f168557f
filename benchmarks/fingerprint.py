"""Fingerprints of every algorithm after a fixed seeded run, to show that a refactor changes no behaviour.

Each registered algorithm (and the contextual forms of REPS and MORE) trains for a few generations or rollouts
with a fixed seed; the fingerprint is a SHA-256 of the policy's parameters (and of the search mean), with the
counted timesteps, the returns of the episodes played and the env steps the VecEnv executed (which may fall when
idle slots stop stepping: the counted steps, returns and parameters must not change)::

    python benchmarks/fingerprint.py --out before.json          # about a minute on one core
    python benchmarks/fingerprint.py --out after.json --compare before.json

``--compare`` prints, per algorithm, whether parameters, search mean, counted steps and returns are identical,
and the executed env steps before and after; it exits 1 when anything but the executed steps differs.
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

th.set_num_threads(1)


class StepCounter:
    """Counts the per-slot steps a DummyVecEnv executes (every slot steps on every VecEnv step unless told)."""

    def __init__(self, env: DummyVecEnv):
        self.n = 0
        for e in env.envs:
            original = e.step

            def step(action: Any, _original: Any = original) -> Any:
                self.n += 1
                return _original(action)

            e.step = step  # type: ignore[method-assign]


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()[:16]


def run(name: str) -> dict[str, Any]:
    import sb3_policysearch as ps
    from sb3_policysearch.envs import ensure_registered

    contextual = name.startswith("contextual_")
    algo_name = name.removeprefix("contextual_")
    cls = ps.ALGORITHMS[algo_name]
    episodic = issubclass(cls, ps.EpisodicAlgorithm)
    if contextual:
        ensure_registered("FetchReachDense-v4")
        env = make_vec_env("FetchReachDense-v4", n_envs=4, seed=0)
        model = cls("GoalErrorPolicy", env, seed=0, context="desired_goal", population_size=8, sigma=0.5)
        budget = 8 * 50 * 3
    elif episodic:
        # episodes that end at different times (falls), so that slots wait and the job queue is exercised
        env = make_vec_env("InvertedPendulum-v5", n_envs=4, seed=0)
        model = cls("LinearPolicy", env, seed=0, population_size=8, sigma=0.3)
        budget = 1500
    else:
        env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
        rollout = {"n_episodes": 2} if "n_episodes" in inspect.signature(cls).parameters else {"n_steps": 128}
        if "MlpPolicy" in cls.policy_aliases:
            model = cls("MlpPolicy", env, seed=0, policy_kwargs={"net_arch": [16]}, device="cpu", **rollout)
        else:  # MOTO: its own time-varying policy
            model = cls(next(iter(cls.policy_aliases)), env, seed=0, device="cpu", n_episodes=4)
        budget = 2 * 200 * 3
    counter = StepCounter(env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(budget)
    params = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().numpy()
    out: dict[str, Any] = {
        "params": digest(params),
        "num_timesteps": int(model.num_timesteps),
        "returns": digest(np.array([ep["r"] for ep in model.ep_info_buffer])),
        "executed_steps": counter.n,
    }
    if episodic:
        mean = getattr(model.search, "mean", None)
        if mean is None:
            mean = model.search.mean_for(np.zeros((1, model.search.context_dim)))
        out["search_mean"] = digest(np.asarray(mean))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--compare", type=Path)
    parser.add_argument("--only", nargs="*")
    args = parser.parse_args()
    import sb3_policysearch as ps

    names = [*sorted(ps.ALGORITHMS), "contextual_more", "contextual_reps"]
    if args.only:
        names = [n for n in names if n in args.only]
    results = {}
    for name in names:
        results[name] = run(name)
        print(name, results[name], flush=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    if args.compare:
        before = json.loads(args.compare.read_text())
        ok = True
        print("\n| algorithm | parameters | search mean | counted steps | returns | executed before | after |")
        print("|---|---|---|---|---|---|---|")
        for name, now in results.items():
            old = before.get(name)
            if old is None:
                print(f"| {name} | (new) | | | | | {now['executed_steps']} |")
                continue
            same = {k: old.get(k) == now.get(k) for k in ("params", "search_mean", "num_timesteps", "returns")}
            ok &= all(same.values())
            mark = {k: "identical" if v else "**DIFFERS**" for k, v in same.items()}
            print(
                f"| {name} | {mark['params']} | {mark['search_mean']} | {mark['num_timesteps']} | {mark['returns']} "
                f"| {old['executed_steps']} | {now['executed_steps']} |"
            )
        sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
