"""Throughput of episodic search against the number of Ray workers (issue 19).

**Waiting env.** ``WaitEnv`` spends a fixed 5 ms per step asleep (8-dim observations, 100-step episodes), the way a
slow simulator costs wall time, so that a 2-core machine can show the scheduling overhead of 16 workers beyond its
cores. CMA-ES with ``LinearPolicy``, a population of 64, one episode per candidate (6,400 steps a generation), on
``RayPopulationEvaluator(num_workers=W)`` for W in 1, 2, 4, 8, 16 (on ``ray.init(num_cpus=16)``: logical CPUs), and
beside it the local evaluator on ``SubsetSubprocVecEnv(n_envs=W)`` (one process per env, the SB3 way). Per W: the
median over generations 2-4 of a generation's wall time (from ``on_rollout_start`` to ``on_rollout_end``: dispatch,
play, replay), the throughput in env steps per second, the efficiency ``E(W) = thr(W) / (W * thr(1))``, and the
per-generation overhead, wall time minus the ideal ``ceil(64 / W) * 100 * 5 ms`` (and Ray's own ``overhead_ms``:
wall time minus the busiest worker's time in its tasks). Target: E(16) >= 0.8.

**MuJoCo.** InvertedPendulum-v5 and Swimmer-v5 with as many workers as cores (``os.cpu_count()``), against the local
evaluator on one process (``DummyVecEnv``, 8 copies) and on ``SubsetSubprocVecEnv`` with as many processes.

Ray nices its workers (15); this benchmark sets ``RAY_worker_niceness=0`` so that a busy machine does not starve
them. Run it on an otherwise idle machine::

    python benchmarks/scaling.py            # about 10 minutes on 2 cores
    python benchmarks/scaling.py --quick    # W in 1, 4, 16 and no MuJoCo

Writes ``results/scaling.md``, ``.json`` and ``.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_worker_niceness", "0")

import gymnasium as gym
import numpy as np
import ray
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_policysearch import CMAES
from sb3_policysearch.common.vec_env import SubsetSubprocVecEnv
from sb3_policysearch.distributed import RayPopulationEvaluator

th.set_num_threads(1)

RESULTS = Path(__file__).parent / "results"
STEP_S = 0.005
HORIZON = 100
POPULATION = 64
GENERATIONS = 4  # the first is a warm-up


class WaitEnv(gym.Env):
    """A slow simulator's cost without its work: each step sleeps ``STEP_S``; episodes of ``HORIZON`` steps."""

    observation_space = spaces.Box(-1.0, 1.0, (8,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 8).astype(np.float32), {}

    def step(self, action):
        time.sleep(STEP_S)
        self.t += 1
        obs = self.np_random.uniform(-1, 1, 8).astype(np.float32)
        return obs, -float(np.square(action).sum()), False, self.t >= HORIZON, {}


class GenerationTimer(BaseCallback):
    """The wall time of each generation's evaluation (rollout start to end)."""

    def __init__(self) -> None:
        super().__init__()
        self.times: list[float] = []
        self._start = 0.0

    def _on_rollout_start(self) -> None:
        self._start = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.times.append(time.perf_counter() - self._start)

    def _on_step(self) -> bool:
        return True


class RecordingEvaluator(RayPopulationEvaluator):
    """Keeps each generation's ``stats``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.history: list[dict[str, float]] = []

    def evaluate(self, generation: Any, hooks: Any) -> Any:
        out = super().evaluate(generation, hooks)
        self.history.append(dict(self.stats))
        return out


def _train(env: Any, evaluator: Any, population: int, steps_per_generation: int, generations: int) -> GenerationTimer:
    timer = GenerationTimer()
    model = CMAES("LinearPolicy", env, seed=0, population_size=population, population_evaluator=evaluator)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(steps_per_generation * generations, callback=timer)
    return timer


def waiting_env(workers: list[int]) -> list[dict[str, Any]]:
    rows = []
    steps = POPULATION * HORIZON
    for w in workers:
        with RecordingEvaluator(num_workers=w, env_fn=WaitEnv) as ev:
            start = time.perf_counter()
            timer = _train(make_vec_env(WaitEnv, n_envs=8), ev, POPULATION, steps, GENERATIONS)
            total = time.perf_counter() - start
        ray_s = float(np.median(timer.times[1:]))
        ray_overhead = float(np.median([h["overhead_ms"] for h in ev.history[1:]]))
        venv = make_vec_env(WaitEnv, n_envs=w, vec_env_cls=SubsetSubprocVecEnv)
        local = _train(venv, None, POPULATION, steps, GENERATIONS)
        venv.close()
        local_s = float(np.median(local.times[1:]))
        ideal = -(-POPULATION // w) * HORIZON * STEP_S
        rows.append(
            {
                "workers": w,
                "ray_generation_s": ray_s,
                "ray_steps_per_s": steps / ray_s,
                "ray_overhead_ms": 1e3 * (ray_s - ideal),
                "ray_own_overhead_ms": ray_overhead,
                "ray_startup_and_run_s": total,
                "subproc_generation_s": local_s,
                "subproc_steps_per_s": steps / local_s,
                "subproc_overhead_ms": 1e3 * (local_s - ideal),
                "ideal_generation_s": ideal,
            }
        )
        print(rows[-1], flush=True)
    one_ray, one_sub = rows[0]["ray_steps_per_s"], rows[0]["subproc_steps_per_s"]
    for row in rows:
        row["ray_efficiency"] = row["ray_steps_per_s"] / (row["workers"] * one_ray)
        row["subproc_efficiency"] = row["subproc_steps_per_s"] / (row["workers"] * one_sub)
    return rows


def mujoco(tasks: list[str], workers: int) -> list[dict[str, Any]]:
    rows = []
    for task in tasks:
        horizon = 1000
        population = 16
        steps = population * horizon  # (InvertedPendulum's episodes are shorter: its throughput is what counts)
        measured = {}
        with RecordingEvaluator(num_workers=workers) as ev:
            timer = _train(task, ev, population, steps, 3)
            measured["ray"] = timer
        measured["dummy"] = _train(make_vec_env(task, n_envs=8), None, population, steps, 3)
        venv = make_vec_env(task, n_envs=workers, vec_env_cls=SubsetSubprocVecEnv)
        measured["subproc"] = _train(venv, None, population, steps, 3)
        venv.close()
        row: dict[str, Any] = {"task": task, "workers": workers}
        for name, timer in measured.items():
            row[f"{name}_generation_s"] = float(np.median(timer.times[1:]))
            row[f"{name}_steps_per_s"] = float(timer.model.num_timesteps / sum(timer.times))
        rows.append(row)
        print(row, flush=True)
    return rows


def write(results: dict[str, Any]) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "scaling.json").write_text(json.dumps(results, indent=1) + "\n")
    lines = [
        "# Population evaluation on Ray: throughput against workers",
        "",
        f"`python benchmarks/scaling.py`; {results['machine']}. Medians over generations 2-4.",
        "",
        f"## Waiting env ({STEP_S * 1e3:.0f} ms per step asleep, {HORIZON}-step episodes, population {POPULATION})",
        "",
        "| workers | Ray: generation s | steps/s | efficiency | overhead ms (vs ideal) | Ray overhead_ms "
        "| SubprocVecEnv: generation s | steps/s | efficiency | overhead ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["waiting_env"]:
        lines.append(
            f"| {r['workers']} | {r['ray_generation_s']:.2f} | {r['ray_steps_per_s']:.0f} | {r['ray_efficiency']:.2f} "
            f"| {r['ray_overhead_ms']:.0f} | {r['ray_own_overhead_ms']:.0f} | {r['subproc_generation_s']:.2f} "
            f"| {r['subproc_steps_per_s']:.0f} | {r['subproc_efficiency']:.2f} | {r['subproc_overhead_ms']:.0f} |"
        )
    if results.get("mujoco"):
        lines += [
            "",
            f"## MuJoCo, {results['mujoco'][0]['workers']} workers (as many as cores), population 16",
            "",
            "| task | Ray steps/s | local DummyVecEnv (8 copies, one process) steps/s | SubprocVecEnv steps/s "
            "| Ray / DummyVecEnv |",
            "|---|---|---|---|---|",
        ]
        for r in results["mujoco"]:
            lines.append(
                f"| {r['task']} | {r['ray_steps_per_s']:.0f} | {r['dummy_steps_per_s']:.0f} "
                f"| {r['subproc_steps_per_s']:.0f} | {r['ray_steps_per_s'] / r['dummy_steps_per_s']:.2f} |"
            )
    (RESULTS / "scaling.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    rows = results["waiting_env"]
    w = [r["workers"] for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(w, [r["ray_efficiency"] for r in rows], "o-", label="RayPopulationEvaluator")
    ax.plot(w, [r["subproc_efficiency"] for r in rows], "s--", label="SubsetSubprocVecEnv")
    ax.axhline(0.8, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("workers")
    ax.set_ylabel("efficiency thr(W) / (W thr(1))")
    ax.set_ylim(0, 1.1)
    ax.set_title(f"{STEP_S * 1e3:.0f} ms per step, population {POPULATION}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "scaling.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    paths = [p for p in sys.path if p and os.path.isdir(p)]
    ray.init(
        address="local",
        num_cpus=16,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(paths)}},
    )
    load = os.getloadavg()[0]
    machine = f"{platform.machine()}, {os.cpu_count()} cores, load {load:.1f} at the start, Ray {ray.__version__}"
    results: dict[str, Any] = {
        "machine": machine,
        "waiting_env": waiting_env([1, 4, 16] if args.quick else [1, 2, 4, 8, 16]),
    }
    if not args.quick:
        results["mujoco"] = mujoco(["InvertedPendulum-v5", "Swimmer-v5"], os.cpu_count() or 1)
    ray.shutdown()
    write(results)


if __name__ == "__main__":
    main()
