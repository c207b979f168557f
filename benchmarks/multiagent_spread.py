"""Parameter sharing on MPE simple_spread (mpe2, continuous actions): our TRPO against SB3's PPO.

Three agents share one ``MlpPolicy`` through :class:`sb3_policysearch.multiagent.ParameterSharingVecEnv` (4 env
copies = 12 slots). Per-agent episode return of the deterministic policy over 10 episodes (seeded eval copy),
before and after training, 3 seeds. Writes ``results/multiagent_spread.{json,md}``.

    OMP_NUM_THREADS=1 python benchmarks/multiagent_spread.py [--steps 100000] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import pathlib
import time
from typing import Any

import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
SETTINGS: dict[str, dict[str, Any]] = {
    "TRPO (ours)": {"n_steps": 256, "gamma": 0.95},
    "PPO (SB3)": {"n_steps": 256, "gamma": 0.95},
}


def make() -> Any:
    from mpe2 import simple_spread_v4

    return simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=25)


def evaluate(model: Any, episodes: int = 10) -> float:
    from sb3_policysearch.multiagent import ParameterSharingVecEnv

    env = ParameterSharingVecEnv(make, n_envs=1)
    env.seed(100)
    obs, total = env.reset(), 0.0
    for _ in range(25 * episodes):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, _, _ = env.step(action)
        total += float(reward.sum())
    return total / episodes / len(env.agents)


def run(job: tuple[str, int, int]) -> dict[str, Any]:
    name, seed, steps = job
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_policysearch import TRPO
    from sb3_policysearch.multiagent import ParameterSharingVecEnv

    cls = TRPO if name.startswith("TRPO") else PPO
    model = cls("MlpPolicy", VecMonitor(ParameterSharingVecEnv(make, n_envs=4)), seed=seed, **SETTINGS[name])
    before = evaluate(model)
    start = time.perf_counter()
    model.learn(steps)
    row = {"algo": name, "seed": seed, "before": before, "after": evaluate(model)}
    row["s"] = time.perf_counter() - start
    print(row, flush=True)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    jobs = [(name, seed, args.steps) for name in SETTINGS for seed in range(args.seeds)]
    with mp.get_context("spawn").Pool(2, maxtasksperchild=1) as pool:
        rows = pool.map(run, jobs, chunksize=1)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "multiagent_spread.json").write_text(json.dumps(rows, indent=1))
    lines = [
        "| algo | per-agent return before | after, median [min, max] | train s (median) |",
        "| --- | --- | --- | --- |",
    ]
    for name in SETTINGS:
        sel = [r for r in rows if r["algo"] == name]
        after = np.array([r["after"] for r in sel])
        lines.append(
            f"| {name} | {np.median([r['before'] for r in sel]):.1f} | {np.median(after):.1f} "
            f"[{after.min():.1f}, {after.max():.1f}] | {np.median([r['s'] for r in sel]):.0f} |"
        )
    lines += [
        "",
        f"`OMP_NUM_THREADS=1 python benchmarks/multiagent_spread.py --steps {args.steps} --seeds {args.seeds}` on 2 "
        "CPU cores: MPE simple_spread_v4 (mpe2, continuous actions, 25 steps), 3 agents sharing one MlpPolicy "
        "through ParameterSharingVecEnv (4 copies, 12 slots), both with n_steps=256, gamma=0.95 (SB3 defaults "
        "otherwise); per-agent episode return of the deterministic policy, 10 episodes.",
    ]
    (RESULTS / "multiagent_spread.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
