"""Goal-conditioned search on FetchReachDense-v4 with the shipped ``GoalErrorPolicy`` (a = K (g - x) + b), and
with a Cartesian DMP (``DMPPolicy``: 3 basis functions and a goal per axis, 12 parameters) whose goal the
contextual search adapts to the target.

For each configuration and seed: the success rate of the *mean* policy (``predict``: for contextual search,
``M phi(c)`` at each evaluation goal) on 30 evaluation episodes, every 6k env steps up to 30k. The
configurations are library defaults (no tuning for Fetch: with ``GoalErrorPolicy``, which reads the goal
itself, the contextual search mean is context-free and a generation shares one goal); one forces the classic
linear mean ``M [1, c]`` with one candidate per goal. The DMP rows (``sigma=0.05`` m) compare contextual REPS
and MORE, whose mean ``M [1, c]`` moves the DMP's goal with the target, with REPS searching one DMP for all
targets. ``--only LABEL ...`` reruns some rows and keeps the others. Writes
``results/fetch_reach.md``, ``results/fetch_reach.png`` and ``results/fetch_reach.json``.

Run by hand (about 10 minutes on 2 cores)::

    OMP_NUM_THREADS=1 python benchmarks/fetch_reach.py
"""

from __future__ import annotations

import argparse
import json
import os
import warnings
from multiprocessing import get_context
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

RESULTS = Path(__file__).parent / "results"
ENV_ID = "FetchReachDense-v4"
BUDGET, EVAL_EVERY, REPORT_EVERY, N_EVAL = 30_000, 3_000, 6_000, 30
#: a Cartesian DMP on the gripper position (observation[0:3]) in Fetch's 0.05 m action units, gripper action 0
DMP = {
    "policy": "DMPPolicy",
    "sigma": 0.05,
    "policy_kwargs": {"position_indices": [0, 1, 2], "tracking": "delta", "action_scale": 0.05, "n_basis": 3},
}
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "CEM (plain, CRN)": ("CEM", {}),
    "REPS (plain, CRN)": ("REPS", {}),
    "MORE (plain, CRN)": ("MORE", {}),
    "contextual REPS": ("REPS", {"context": "desired_goal"}),
    "contextual MORE": ("MORE", {"context": "desired_goal"}),
    "contextual REPS, linear mean M [1, c], 1 per context": (
        "REPS",
        {"context": "desired_goal", "context_features": "linear"},
    ),
    "DMP: contextual REPS, M [1, c]": ("REPS", {**DMP, "context": "desired_goal"}),
    "DMP: contextual MORE, M [1, c]": ("MORE", {**DMP, "context": "desired_goal"}),
    "DMP: REPS without context": ("REPS", DMP),
}


def run(job: tuple[str, int]) -> dict[str, Any]:
    warnings.filterwarnings("ignore")
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_policysearch
    from sb3_policysearch.envs import ensure_registered

    label, seed = job
    algo, kwargs = CONFIGS[label]
    ensure_registered(ENV_ID)
    env = make_vec_env(ENV_ID, n_envs=8, seed=seed)
    kwargs = dict(kwargs)
    model = getattr(sb3_policysearch, algo)(kwargs.pop("policy", "GoalErrorPolicy"), env, seed=seed, **kwargs)
    evaluation = make_vec_env(ENV_ID, n_envs=10, seed=1000 + seed)

    def success() -> float:
        obs, done_flags = evaluation.reset(), []
        state, starts = None, np.ones(evaluation.num_envs, dtype=bool)
        while len(done_flags) < N_EVAL:  # (the state: a DMP acts on the step within the episode)
            action, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
            obs, _, dones, infos = evaluation.step(action)
            starts = dones
            done_flags += [float(i["is_success"]) for i, d in zip(infos, dones, strict=True) if d]
        return float(np.mean(done_flags[:N_EVAL]))

    curve = []
    while True:  # whole generations: evaluation points land at the first generation end past each 3k
        model.learn(EVAL_EVERY, reset_num_timesteps=False)
        if model.num_timesteps > BUDGET:
            break
        curve.append((int(model.num_timesteps), success()))
    return {"label": label, "seed": seed, "curve": curve}


def success_at(curve: list[list[float]], steps: int) -> float:
    """Success at the last evaluation at or before ``steps`` (0 before the first)."""
    before = [p[1] for p in curve if p[0] <= steps]
    return before[-1] if before else 0.0


def first_at(curve: list[list[float]], level: float) -> float:
    """The first evaluated step count with success ``>= level`` (inf: never)."""
    hits = [p[0] for p in curve if p[1] >= level]
    return hits[0] if hits else float("inf")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=None, help="run these labels, keep the others' results")
    args = parser.parse_args()
    labels = args.only or list(CONFIGS)
    jobs = [(label, seed) for label in labels for seed in range(args.seeds)]
    with get_context("spawn").Pool(args.workers) as pool:
        runs = pool.map(run, jobs, chunksize=1)
    if args.only:
        kept = [r for r in json.loads((RESULTS / "fetch_reach.json").read_text()) if r["label"] not in labels]
        runs = sorted(kept + runs, key=lambda r: (list(CONFIGS).index(r["label"]), r["seed"]))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fetch_reach.json").write_text(json.dumps(runs, indent=1))
    checkpoints = list(range(REPORT_EVERY, BUDGET + 1, REPORT_EVERY))
    lines = [
        f"# {ENV_ID}: success of the mean policy ({N_EVAL} episodes), GoalErrorPolicy unless a DMP is named",
        "",
        f"`OMP_NUM_THREADS=1 python benchmarks/fetch_reach.py`: median [min, max] over {args.seeds} seeds of the "
        "success at the last evaluation at or before each step count (evaluations every ~3k steps, at generation "
        "ends), and the median of the first step count with success >= 0.95 (n/r: not reached by the median run).",
        "",
        "| configuration | " + " | ".join(f"{s // 1000}k" for s in checkpoints) + " | steps to 0.95 |",
        "|---|" + "---|" * (len(checkpoints) + 1),
    ]
    for label in CONFIGS:
        curves = [r["curve"] for r in runs if r["label"] == label]
        cells = []
        for steps in checkpoints:
            values = np.array([success_at(c, steps) for c in curves])
            cells.append(f"{np.median(values):.2f} [{values.min():.2f}, {values.max():.2f}]")
        hit = float(np.median([first_at(c, 0.95) for c in curves]))
        cells.append(f"{hit:,.0f}" if np.isfinite(hit) else "n/r")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    (RESULTS / "fetch_reach.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label in CONFIGS:
        curves = [r["curve"] for r in runs if r["label"] == label]
        grid = list(range(EVAL_EVERY, BUDGET + 1, EVAL_EVERY))
        ax.plot(grid, np.median([[success_at(c, s) for s in grid] for c in curves], axis=0), marker="o", label=label)
    ax.axhline(0.95, color="grey", ls=":")
    ax.set_xlabel("env steps")
    ax.set_ylabel("success (median of seeds)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "fetch_reach.png", dpi=120)


if __name__ == "__main__":
    main()
