"""Env steps executed against env steps counted, and learn() throughput against raw VecEnv stepping (issue 13).

When a candidate's episode ends and its generation has no job left, its slot has nothing to play. Before issue 13
such slots kept stepping the env (their steps are not counted); now only the playing slots step, on SB3's
``DummyVecEnv`` and the package's ``SubsetSubprocVecEnv``. This benchmark shows both in one run: "before" is the
plain path, reproduced with a ``DummyVecEnv`` subclass (the engine steps a subset of ``DummyVecEnv`` exactly, and
every slot of any other VecEnv), "after" the default ``DummyVecEnv``.

Per task (InvertedPendulum-v5, whose episodes end at different times, and Swimmer-v5, 1000 steps each) and
algorithm (CMA-ES, MORE and CEM with ``"LinearPolicy"`` at their defaults: 8 env copies; sb3-contrib's ARS at its
defaults beside them, a benchmark opponent only), on ``--steps`` env steps: the steps the envs executed (every
``env.step`` of every copy) and those counted (``num_timesteps``), their ratio, and the throughput of ``learn``
(counted steps per second) as a fraction of raw stepping (``DummyVecEnv.step`` of the same 8 copies with random
actions, for as many env steps as ``learn`` executed, timed just before it). Medians over ``--repeats`` runs.
One process, ``OMP_NUM_THREADS=1``. Writes ``results/throughput.md``, ``.json`` and ``.png``::

    python benchmarks/throughput.py                # about 5 minutes on one core
    python benchmarks/throughput.py --quick        # InvertedPendulum only, one repeat
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch as th
from fingerprint import StepCounter  # (benchmarks/ is on sys.path when a script of it runs)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

th.set_num_threads(1)

RESULTS = Path(__file__).parent / "results"
TASKS = ["InvertedPendulum-v5", "Swimmer-v5"]
ALGOS = ["CMAES", "MORE", "CEM", "ARS"]
N_ENVS = 8


class PlainDummyVecEnv(DummyVecEnv):
    """A ``DummyVecEnv`` the engine does not step by subset (it is not ``DummyVecEnv`` exactly): the plain path,
    every slot steps on every VecEnv step, as before issue 13."""


def make(task: str, plain: bool) -> DummyVecEnv:
    """The 8 seeded copies of ``task`` that the engine builds from an env id (``make_vec_env``)."""
    venv = make_vec_env(task, n_envs=N_ENVS, seed=0, vec_env_cls=PlainDummyVecEnv if plain else DummyVecEnv)
    assert isinstance(venv, DummyVecEnv)
    return venv


def raw_seconds(task: str, env_steps: int) -> tuple[float, float]:
    """Wall and CPU time of ``env_steps`` env steps (``env_steps / 8`` ``DummyVecEnv.step`` calls) with random
    actions.

    :param task: env id.
    :param env_steps: env steps over all copies.
    :return: ``(wall seconds, process CPU seconds)``.
    """
    venv = make(task, plain=False)
    venv.reset()
    n_calls = max(1, int(np.ceil(env_steps / N_ENVS)))
    space = venv.action_space
    rng = np.random.default_rng(0)
    actions = rng.uniform(space.low, space.high, size=(min(n_calls, 1000), N_ENVS, *space.shape)).astype(space.dtype)
    start, cpu = time.perf_counter(), time.process_time()
    for i in range(n_calls):
        venv.step(actions[i % len(actions)])
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    venv.close()
    return seconds, cpu


def run_learn(task: str, algo: str, steps: int, plain: bool) -> dict[str, Any]:
    """One ``learn(steps)`` at the algorithm's defaults.

    :return: ``{"executed", "counted", "seconds", "cpu_seconds", "return"}``.
    """
    import sb3_contrib

    import sb3_policysearch as ps

    venv = make(task, plain)
    counter = StepCounter(venv)
    cls = sb3_contrib.ARS if algo == "ARS" else getattr(ps, algo)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = cls("LinearPolicy", venv, seed=0)
        start, cpu = time.perf_counter(), time.process_time()
        model.learn(steps)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    episodes = [ep["r"] for ep in model.ep_info_buffer]
    venv.close()
    return {
        "executed": counter.n,
        "counted": int(model.num_timesteps),
        "seconds": seconds,
        "cpu_seconds": cpu,
        "return": float(np.mean(episodes[-20:])) if episodes else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="throughput")
    args = parser.parse_args()
    tasks = TASKS[:1] if args.quick else TASKS
    repeats = 1 if args.quick else args.repeats
    rows: list[dict[str, Any]] = []
    load_start = os.getloadavg()
    for task in tasks:
        raw_seconds(task, 2000)  # warm-up (imports, MuJoCo)
        for algo in ALGOS:
            for path in ["before", "after"] if algo != "ARS" else ["ARS"]:
                runs = []
                for _ in range(repeats):
                    res = run_learn(task, algo, args.steps, plain=path == "before")
                    res["raw_seconds"], res["raw_cpu_seconds"] = raw_seconds(task, res["executed"])
                    # learn's counted steps per second over raw stepping's env steps per second
                    res["throughput"] = (res["counted"] / res["seconds"]) / (res["executed"] / res["raw_seconds"])
                    res["cpu_throughput"] = (res["counted"] / res["cpu_seconds"]) / (
                        res["executed"] / res["raw_cpu_seconds"]
                    )
                    runs.append(res)
                row = {
                    "task": task,
                    "algo": algo,
                    "path": path,
                    "executed": runs[0]["executed"],
                    "counted": runs[0]["counted"],
                    "ratio": runs[0]["executed"] / runs[0]["counted"],
                    "seconds": float(np.median([r["seconds"] for r in runs])),
                    "raw_seconds": float(np.median([r["raw_seconds"] for r in runs])),
                    "throughput": float(np.median([r["throughput"] for r in runs])),
                    "cpu_throughput": float(np.median([r["cpu_throughput"] for r in runs])),
                    "return": runs[0]["return"],
                    "runs": runs,
                }
                rows.append(row)
                print(
                    f"{task} {algo} {path}: executed {row['executed']} counted {row['counted']} ratio "
                    f"{row['ratio']:.3f} learn {row['seconds']:.2f}s raw {row['raw_seconds']:.2f}s throughput "
                    f"{row['throughput']:.2f} (CPU time {row['cpu_throughput']:.2f})",
                    flush=True,
                )
    RESULTS.mkdir(exist_ok=True)
    payload = {
        "steps": args.steps,
        "repeats": repeats,
        "n_envs": N_ENVS,
        "machine": platform.platform(),
        "processor": platform.processor(),
        "conditions": f"load average {load_start[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
        f"({os.cpu_count()} cores)",
        "rows": rows,
    }
    (RESULTS / f"{args.out}.json").write_text(json.dumps(payload, indent=1) + "\n")
    write_markdown(payload, args.out)
    plot(payload, args.out)


def write_markdown(payload: dict[str, Any], stem: str) -> None:
    lines = [
        f"# Executed vs counted env steps, and learn() throughput vs raw stepping ({payload['steps']} steps)",
        "",
        f"`python benchmarks/throughput.py`: {payload['n_envs']} env copies (DummyVecEnv), `LinearPolicy` at each "
        f"algorithm's defaults, seed 0; wall times are medians over {payload['repeats']} runs, one process, "
        "OMP_NUM_THREADS=1. *before*: the plain path (every slot steps on every VecEnv step, reproduced with a "
        "DummyVecEnv subclass); *after*: only the playing slots step. *executed*: `env.step` calls of all "
        "copies; *counted*: `num_timesteps`. *throughput*: learn()'s counted steps per second over raw "
        "`DummyVecEnv.step` with random actions (env steps per second), for as many env steps as learn() "
        "executed (wall time, and process CPU time, which a shared machine disturbs less). sb3-contrib's ARS "
        "at its defaults on the same budget, for scale."
        + (
            f" Measured on a machine shared with other jobs: {payload['conditions']}."
            if "conditions" in payload
            else ""
        ),
        "",
        "| task | algorithm | path | executed | counted | executed / counted | learn() s | raw s | throughput "
        "| throughput (CPU time) | mean return (last 20) |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in payload["rows"]:
        lines.append(
            f"| {r['task']} | {r['algo']} | {r['path']} | {r['executed']} | {r['counted']} | {r['ratio']:.3f} "
            f"| {r['seconds']:.2f} | {r['raw_seconds']:.2f} | {r['throughput']:.2f} | {r['cpu_throughput']:.2f} "
            f"| {r['return']:.1f} |"
        )
    lines += [
        "",
        "On Swimmer-v5 every episode lasts 1000 steps, so no slot ever waits and *before* and *after* execute the "
        "same steps; *after* steps a plain DummyVecEnv through the engine's own loop over its envs (no copies of "
        "`DummyVecEnv.step`'s buffers and infos, a few percent of a Swimmer step). The "
        "spread between repeats is the timing noise of a shared machine (tens of percent), which the executed / "
        "counted column does not have.",
        "",
        f"![throughput]({stem}.png)",
        "",
    ]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines))


def plot(payload: dict[str, Any], stem: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in payload["rows"]}, key=TASKS.index)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.8), squeeze=False)
    colors = {"before": "tab:gray", "after": "tab:blue", "ARS": "tab:orange"}
    for ax, task in zip(axes[0], tasks, strict=True):
        rows = [r for r in payload["rows"] if r["task"] == task]
        labels = [f"{r['algo']}\n{r['path']}" if r["path"] != "ARS" else "ARS" for r in rows]
        ax.bar(range(len(rows)), [r["throughput"] for r in rows], color=[colors[r["path"]] for r in rows])
        for i, r in enumerate(rows):
            ax.text(i, r["throughput"] + 0.02, f"{r['ratio']:.2f}x", ha="center", fontsize=7)
        ax.axhline(0.9, color="k", lw=0.8, ls="--")
        ax.set_xticks(range(len(rows)), labels, fontsize=7)
        ax.set_ylabel("learn() / raw stepping throughput")
        ax.set_title(f"{task}, {payload['steps']} steps (labels: executed / counted)", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{stem}.png", dpi=110)


if __name__ == "__main__":
    main()
