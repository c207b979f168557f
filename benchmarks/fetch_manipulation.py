"""FetchPush, FetchSlide and FetchPickAndPlace (dense reward) with our CMA-ES and TRPO: does anything learn?

Per task: the do-nothing policy (zero actions), CMA-ES with a linear policy on the full Dict observation (8 env
slots, library defaults), and TRPO with ``MultiInputPolicy`` and VecNormalize (2048-step rollouts, gamma 0.98),
each for 100k env steps, seed 0, evaluated (deterministic policy, 30 episodes on an env seeded 10000) after every
quarter of the budget. Each run appends one JSON line to ``results/fetch_manipulation.jsonl``; ``--render`` writes
``results/fetch_manipulation.md``.

    OMP_NUM_THREADS=1 python benchmarks/fetch_manipulation.py --task FetchPushDense-v4 --algo cmaes
    OMP_NUM_THREADS=1 python benchmarks/fetch_manipulation.py --render
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
LINES = RESULTS / "fetch_manipulation.jsonl"


def evaluate(model: Any, task: str) -> tuple[float, float]:
    """Mean return and success rate of the deterministic policy (``model=None``: zero actions), 30 episodes."""
    from manipulation import ZeroAction, evaluate_episodes  # (benchmarks/ is on sys.path when a script of it runs)

    return evaluate_episodes(ZeroAction((4,)) if model is None else model, task, 10_000, 30)


def run(task: str, algo: str, steps: int) -> dict[str, Any]:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    import sb3_policysearch as ps
    from sb3_policysearch.envs import ensure_registered

    ensure_registered(task)
    start = time.time()
    if algo == "zero":
        return {"task": task, "algo": algo, "eval": evaluate(None, task)}
    if algo == "cmaes":
        model: Any = ps.CMAES("LinearPolicy", make_vec_env(task, n_envs=8, seed=0), seed=0)
    else:
        env = VecNormalize(make_vec_env(task, n_envs=1, seed=0))
        model = ps.TRPO("MultiInputPolicy", env, seed=0, n_steps=2048, batch_size=128, gamma=0.98, n_critic_updates=20)
    curve = []
    for _ in range(4):
        model.learn(steps // 4, reset_num_timesteps=False)
        curve.append((model.num_timesteps, *evaluate(model, task)))
    return {"task": task, "algo": algo, "curve": curve, "s": time.time() - start}


def _curve(cells: dict[str, Any], algo: str) -> str:
    if algo not in cells:
        return "not run"
    return " / ".join(f"{ret:.1f} ({succ:.2f})" for _, ret, succ in cells[algo]["curve"])


def render() -> None:
    rows = [json.loads(line) for line in LINES.read_text().splitlines() if line.strip()]
    lines = [
        "| task | do nothing | CMA-ES, linear (25k / 50k / 75k / 100k) | TRPO, MLP (25k / 50k / 75k / 100k) |",
        "| --- | --- | --- | --- |",
    ]
    for task in dict.fromkeys(r["task"] for r in rows):
        cells = {r["algo"]: r for r in rows if r["task"] == task}

        zero = cells.get("zero", {}).get("eval")
        lines.append(
            f"| {task} | {f'{zero[0]:.1f} ({zero[1]:.2f})' if zero else 'not run'} | {_curve(cells, 'cmaes')} | "
            f"{_curve(cells, 'trpo')} |"
        )
    lines += [
        "",
        "Eval return (success rate) of the deterministic policy, 30 episodes, seed 0: "
        "`OMP_NUM_THREADS=1 python benchmarks/fetch_manipulation.py --task T --algo A`.",
    ]
    (RESULTS / "fetch_manipulation.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="FetchPushDense-v4")
    parser.add_argument("--algo", choices=["zero", "cmaes", "trpo"], default="cmaes")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--render", action="store_true")
    args = parser.parse_args()
    if not args.render:
        row = run(args.task, args.algo, args.steps)
        with LINES.open("a") as out:
            out.write(json.dumps(row) + "\n")
    render()


if __name__ == "__main__":
    main()
