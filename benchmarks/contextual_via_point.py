"""Contextual episodic search over a DMP on ``ContextualViaPointReaching-v0``: the goal, drawn per episode from
[-0.2, 0.2] x [0.6, 0.8] m, is the context; the via-point (0.5, 0.5) m at step 50 stays. Contextual REPS and
contextual MORE search the mean ``M phi(c)`` over the parameters of a 3-basis joint-space DMP (20 parameters)
with quadratic context features (the shipped ``zoo_configs`` entries); the same methods without a context
search one DMP for every goal.

Every ``--budget / 10`` episodes the mean policy is played on 50 fixed test goals (env seeds 10000-10049; these
episodes are not counted). Success on a goal: the hand passes the via-point and ends at the goal within 1 cm
(the env's ``is_success``). Writes ``results/contextual_via_point.{md,png,json}``.

Run by hand (about 40 minutes on 2 cores)::

    OMP_NUM_THREADS=1 python benchmarks/contextual_via_point.py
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
from via_point import zoo_entry  # (the shipped entries, read as the zoo reads them)

RESULTS = Path(__file__).parent / "results"
ENV_ID = "ContextualViaPointReaching-v0"
N_TEST = 50
#: label -> (algorithm, whether it reads the context, the zoo entry it takes); the rows without context take the
#: contextual entry less its context, and MORE also its tuned entry for the fixed task (a diagonal model with a
#: cross-validated ridge: its default full model fails there)
CONFIGS: dict[str, tuple[str, bool, str]] = {
    "contextual REPS": ("REPS", True, ENV_ID),
    "contextual MORE": ("MORE", True, ENV_ID),
    "REPS without context": ("REPS", False, ENV_ID),
    "MORE without context": ("MORE", False, ENV_ID),
    "MORE without context, the fixed task's entry": ("MORE", False, "ViaPointReaching-v0"),
}


def score_goals(model: Any, env: Any) -> dict[str, float]:
    """The mean policy on the :data:`N_TEST` test goals: success rate and median / worst distance (m)."""
    distances = []
    for i in range(N_TEST):
        obs, _ = env.reset(seed=10_000 + i)
        state, start = None, np.ones(1, dtype=bool)
        while True:
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            start[:] = False
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                distances.append(max(info["via_point_distance"], info["goal_distance"]))
                break
    d = np.asarray(distances)
    return {"success": float(np.mean(d < 0.01)), "median": float(np.median(d)), "worst": float(d.max())}


def run(job: tuple[str, int, int]) -> dict[str, Any]:
    warnings.filterwarnings("ignore")
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_vec_env

    import sb3_policysearch

    label, seed, budget = job
    algo, contextual, entry_id = CONFIGS[label]
    entry = zoo_entry(algo, entry_id)
    kwargs = {k: v for k, v in entry.items() if k not in ("policy", "n_timesteps", "n_envs")}
    if not contextual:
        kwargs.pop("context", None)
        kwargs.pop("context_features", None)
    env = make_vec_env(ENV_ID, n_envs=int(entry["n_envs"]), seed=seed)
    model = getattr(sb3_policysearch, algo)(entry["policy"], env, seed=seed, **kwargs)
    test_env = gym.make(ENV_ID)
    horizon = model.policy.horizon
    curve: list[dict[str, float]] = []
    start = time.perf_counter()
    chunk = budget * horizon // 10
    while model.num_timesteps < budget * horizon:
        model.learn(chunk, reset_num_timesteps=False)
        curve.append({"episodes": model.num_timesteps // horizon, **score_goals(model, test_env)})
        print(f"{label} s{seed}: {curve[-1]}", flush=True)
    return {
        "label": label,
        "seed": seed,
        "dim": int(model.actor.dim),
        "curve": curve,
        "reached_95": next((c["episodes"] for c in curve if c["success"] >= 0.95), None),
        "seconds": time.perf_counter() - start,
    }


def render(results: list[dict[str, Any]], budget: int) -> None:
    lines = [
        f"# {ENV_ID}: success of the mean policy over {N_TEST} test goals (via-point and goal within 1 cm)",
        "",
        "| method | seeds | success at the end, mean [min, max] | median distance at the end (cm) | "
        "episodes to >= 95% success (per seed) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label in CONFIGS:
        rows = [r for r in results if r["label"] == label]
        if not rows:
            continue
        final = [r["curve"][-1] for r in rows]
        succ = [f["success"] for f in final]
        reached = ", ".join("-" if r["reached_95"] is None else f"{r['reached_95']:,}" for r in rows)
        lines.append(
            f"| {label} | {len(rows)} | {np.mean(succ):.2f} [{min(succ):.2f}, {max(succ):.2f}] | "
            f"{100 * np.median([f['median'] for f in final]):.2f} | {reached} |"
        )
    lines += [
        "",
        f"Budget {budget:,} episodes per run (the zoo entries' n_timesteps); the shipped zoo_configs entries "
        "(`reps.yml`, `more.yml`), without `context` for the rows without context (the last row: MORE's entry "
        "for the fixed `ViaPointReaching-v0`, a diagonal model with a cross-validated ridge). "
        "`OMP_NUM_THREADS=1 python benchmarks/contextual_via_point.py`.",
    ]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "contextual_via_point.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, label in enumerate(CONFIGS):
        for r in (r for r in results if r["label"] == label):
            x = [c["episodes"] for c in r["curve"]]
            ax.plot(x, [c["success"] for c in r["curve"]], color=f"C{i}", label=label if r["seed"] == 0 else None)
    ax.axhline(0.95, color="k", ls="--", lw=0.8)
    ax.set_xlabel("episodes")
    ax.set_ylabel(f"success over {N_TEST} test goals (1 cm)")
    ax.set_title(ENV_ID)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "contextual_via_point.png", dpi=80)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--only", nargs="*", default=None, help="labels to run")
    parser.add_argument("--render", action="store_true", help="redraw from results/contextual_via_point.json")
    args = parser.parse_args()
    budget = int(float(zoo_entry("REPS", ENV_ID)["n_timesteps"])) // 100  # episodes (100 steps each)
    path = RESULTS / "contextual_via_point.json"
    if args.render:
        render(json.loads(path.read_text()), budget)
        return
    labels = args.only or list(CONFIGS)
    jobs = [(label, seed, budget) for label in labels for seed in range(args.seeds)]
    with get_context("spawn").Pool(2) as pool:
        results = pool.map(run, jobs)
    if args.only and path.is_file():  # keep the other rows
        kept = [r for r in json.loads(path.read_text()) if r["label"] not in labels]
        results = sorted(kept + results, key=lambda r: (list(CONFIGS).index(r["label"]), r["seed"]))
    path.write_text(json.dumps(results))
    render(results, budget)
    print((RESULTS / "contextual_via_point.md").read_text())


if __name__ == "__main__":
    main()
