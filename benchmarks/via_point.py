"""Episodic search over a DMP on the via-point task (``ViaPointReaching-v0``): episodes until the mean movement
passes the via-point and ends at the goal within 1 cm, for our CMA-ES and MORE and for pycma driving the same
DMP (same policy, same env, same initial mean and step size).

After every generation the search mean is played once (the task is deterministic; these episodes are not
counted); a run "solves" the task at the first generation whose mean is within ``--tolerance`` of both points.
Writes ``results/via_point.md``, ``results/via_point.png`` (the curves), ``results/via_point_paths.png`` (the
learned movements), ``results/primitives_basis.png`` (the basis functions) and ``results/via_point.json``.

Run by hand (about 10 minutes on 2 cores)::

    OMP_NUM_THREADS=1 python benchmarks/via_point.py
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
ENV_ID = "ViaPointReaching-v0"
N_ENVS = 4
#: label -> (algorithm, its keyword arguments); every run uses the zoo entry's policy and sigma
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "CMA-ES (ours)": ("CMAES", {}),
    "MORE (ours)": ("MORE", {}),
    "pycma": ("pycma", {}),
    # PI2-CMA's three forms, on CMA-ES's DMP and step size: per basis function (Stulp & Sigaud 2012), per time
    # step (every parameter at every step), and on the episode's total cost
    "PI2-CMA per basis": ("PI2CMA", {"per_basis": True}),
    "PI2-CMA per time step": ("PI2CMA", {"per_basis": False}),
    "PI2-CMA episodic": ("PI2CMA", {"per_time_step": False}),
}


def zoo_entry(algo: str, env_id: str = ENV_ID) -> dict[str, Any]:
    """The shipped hyperparameters of ``algo`` on ``env_id`` (pycma and PI2-CMA take CMA-ES's), read and checked
    as the zoo reads them (``policy_kwargs`` parsed from rl-zoo's ``"dict(...)"`` string, literals only). Shared
    with ``contextual_via_point.py``."""
    from sb3_policysearch import hub

    name = "cmaes" if algo in ("pycma", "PI2CMA") else algo.lower()
    path = Path(__file__).parent.parent / "zoo_configs" / f"{name}.yml"
    return hub.sanitize_config(dict(hub.read_plain_yaml(path)[env_id]), f"zoo_configs/{name}.yml")


def play(policy: Any, env: Any) -> dict[str, float]:
    """One episode of ``policy`` (its own parameters) on ``env``: the return and the two distances."""
    obs, _ = env.reset(seed=0)
    state, start, total = None, np.ones(1, dtype=bool), 0.0
    while True:
        action, state = policy.predict(obs, state=state, episode_start=start)
        start[:] = False
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if terminated or truncated:
            return {"return": total, "via": info["via_point_distance"], "goal": info["goal_distance"]}


def run(job: tuple[str, int, int, float]) -> dict[str, Any]:
    warnings.filterwarnings("ignore")
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    import sb3_policysearch

    label, seed, budget, tolerance = job
    algo, extra = CONFIGS[label]
    entry = zoo_entry(algo)
    policy_kwargs = dict(entry.get("policy_kwargs", {}))
    sigma = float(entry.get("sigma", 0.1))
    env = gym.make(ENV_ID)
    curve: list[dict[str, float]] = []
    start = time.perf_counter()
    if algo == "pycma":
        import cma

        from sb3_policysearch.episodic.actor import ActorParameters

        model = sb3_policysearch.CMAES(entry["policy"], ENV_ID, n_envs=1, seed=seed, policy_kwargs=policy_kwargs)
        actor = ActorParameters(model.policy)
        es = cma.CMAEvolutionStrategy(actor.get_vector(), sigma, {"seed": seed + 1, "verbose": -9})
        episodes = 0
        while episodes < budget:
            thetas = es.ask()
            costs = []
            for theta in thetas:
                actor.set_vector(np.asarray(theta))
                costs.append(-play(model.policy, env)["return"])
            es.tell(thetas, costs)
            episodes += len(thetas)
            actor.set_vector(np.asarray(es.mean))
            curve.append({"episodes": episodes, **play(model.policy, env)})
    else:
        kwargs = {k: v for k, v in entry.items() if k not in ("policy", "policy_kwargs", "n_timesteps", "n_envs")}
        model = getattr(sb3_policysearch, algo)(
            entry["policy"], ENV_ID, n_envs=N_ENVS, seed=seed, policy_kwargs=policy_kwargs, **{**kwargs, **extra}
        )
        horizon = model.policy.horizon

        class Record(BaseCallback):
            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                curve.append({"episodes": self.model.num_timesteps // horizon, **play(self.model.policy, env)})

        model.learn(budget * horizon, callback=Record())
    solved = next((c["episodes"] for c in curve if max(c["via"], c["goal"]) < tolerance), None)
    if algo != "pycma":
        actor = model.actor
    return {
        "mean": actor.get_vector().tolist(),
        "label": label,
        "seed": seed,
        "dim": int(model.actor.dim),
        "solved_at": solved,
        "final": curve[-1],
        "curve": curve,
        "seconds": time.perf_counter() - start,
    }


def render(results: list[dict[str, Any]], budget: int, tolerance: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(r["label"] for r in results))
    dim = results[0]["dim"]
    lines = [
        f"# Via-point reaching with a DMP ({dim} parameters): episodes to {tolerance * 100:.0f} cm",
        "",
        f"`OMP_NUM_THREADS=1 python benchmarks/via_point.py`: {ENV_ID} (5-link planar arm, via-point at step 50, "
        "goal at step 100), the zoo entries' DMP and step size, 3 seeds, at most "
        f'{budget} episodes. "Solved": the first generation whose mean passes within {tolerance * 100:.0f} cm '
        "of the via-point and ends within it of the goal.",
        "",
        "| method | solved at (episodes; per seed) | median | final via-point / goal distance (cm, median) "
        "| ratio to pycma (median episodes) |",
        "| --- | --- | ---: | --- | ---: |",
    ]

    def median_solved(label: str) -> float:
        values = [r["solved_at"] if r["solved_at"] is not None else np.inf for r in results if r["label"] == label]
        return float(np.median(values))

    reference = median_solved("pycma")
    for label in labels:
        runs = [r for r in results if r["label"] == label]
        solved = ", ".join("-" if r["solved_at"] is None else str(r["solved_at"]) for r in runs)
        med = median_solved(label)
        via = np.median([r["final"]["via"] for r in runs]) * 100
        goal = np.median([r["final"]["goal"] for r in runs]) * 100
        ratio = med / reference if np.isfinite(med) and np.isfinite(reference) else float("nan")
        med_text = "not within the budget" if not np.isfinite(med) else f"{med:.0f}"
        lines.append(f"| {label} | {solved} | {med_text} | {via:.2f} / {goal:.2f} | {ratio:.2f} |")
    (RESULTS / "via_point.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, label in enumerate(labels):
        for r in (r for r in results if r["label"] == label):
            episodes = [c["episodes"] for c in r["curve"]]
            worst = [max(c["via"], c["goal"]) for c in r["curve"]]
            ax.plot(episodes, worst, color=f"C{i}", alpha=0.8, label=label if r["seed"] == 0 else None)
    ax.axhline(tolerance, color="k", lw=0.8, ls="--")
    ax.set(xlabel="episodes", ylabel="max(via-point, goal) distance of the mean (m)", yscale="log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "via_point.png", dpi=120)
    plt.close(fig)
    paths_figure(results, labels[:3])
    basis_figure()


def paths_figure(results: list[dict[str, Any]], labels: list[str]) -> None:
    """The hand's path and the arm at the via-point step and the end, for each method's final mean (seed 0)."""
    import gymnasium as gym
    import matplotlib.pyplot as plt

    import sb3_policysearch
    from sb3_policysearch.episodic.actor import ActorParameters

    entry = zoo_entry("CMAES")
    model = sb3_policysearch.CMAES(entry["policy"], ENV_ID, n_envs=1, policy_kwargs=dict(entry["policy_kwargs"]))
    env = gym.make(ENV_ID).unwrapped
    fig, axes = plt.subplots(1, len(labels), figsize=(4 * len(labels), 4), sharey=True)
    for ax, label in zip(np.atleast_1d(axes), labels, strict=True):
        run = next(r for r in results if r["label"] == label and r["seed"] == 0)
        ActorParameters(model.policy).set_vector(np.asarray(run["mean"]))
        obs, _ = env.reset(seed=0)
        state, start, hands, arms = None, np.ones(1, dtype=bool), [env.hand()], {}
        for t in range(1, env.horizon + 1):
            action, state = model.policy.predict(obs, state=state, episode_start=start)
            start[:] = False
            obs, *_ = env.step(action)
            hands.append(env.hand())
            if t in (env.via_point_step, env.horizon):
                arms[t] = env.joint_positions()
        path = np.array(hands)
        ax.plot(path[:, 0], path[:, 1], color="C3", lw=1.5, label="hand path")
        for t, arm in arms.items():
            ax.plot(
                arm[:, 0], arm[:, 1], "o-", color="0.3" if t == env.horizon else "0.65", ms=3, label=f"arm at step {t}"
            )
        ax.plot(*env.via_point, "s", color="C0", label="via-point")
        ax.plot(*env.goal, "*", color="C2", ms=12, label="goal")
        ax.set(title=label, xlabel="x (m)", aspect="equal")
    np.atleast_1d(axes)[0].set_ylabel("y (m)")
    np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "via_point_paths.png", dpi=120)
    plt.close(fig)


def basis_figure() -> None:
    """The DMP's basis functions over the movement (in time) and its phase, and the ProMP's."""
    import matplotlib.pyplot as plt
    from gymnasium import spaces

    from sb3_policysearch.policies import DMPPolicy, ProMPPolicy
    from sb3_policysearch.policies.primitives import normalized_rbf

    box = spaces.Box(-1, 1, (2,))
    dmp, promp = DMPPolicy(box, box, horizon=100, n_basis=8), ProMPPolicy(box, box, horizon=100, n_basis=8)
    steps = np.arange(0, 101)
    phase = np.exp(-dmp.alpha_x * steps / 100)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.2))
    left.plot(steps, normalized_rbf(phase, dmp.centers, dmp.widths) * phase[:, None])
    left.plot(steps, phase, "k--", lw=1, label="phase x")
    left.set(title="DMP: normalised basis times the phase x", xlabel="step", ylim=(0, 1.05))
    left.legend()
    right.plot(steps, promp.basis(steps / 100)[0])
    right.set(title="ProMP: normalised Gaussian basis b(s)", xlabel="step", ylim=(0, 1.05))
    fig.tight_layout()
    fig.savefig(RESULTS / "primitives_basis.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=3000, help="episodes per run")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--tolerance", type=float, default=0.01, help="metres")
    parser.add_argument("--only", nargs="*", default=None, help="labels to run")
    parser.add_argument("--render", action="store_true", help="redraw from results/via_point.json")
    args = parser.parse_args()
    if args.render:
        render(json.loads((RESULTS / "via_point.json").read_text()), args.budget, args.tolerance)
        return
    labels = args.only or list(CONFIGS)
    jobs = [(label, seed, args.budget, args.tolerance) for label in labels for seed in range(args.seeds)]
    with get_context("spawn").Pool(2) as pool:
        results = pool.map(run, jobs)
    if args.only:  # keep the other rows
        kept = [r for r in json.loads((RESULTS / "via_point.json").read_text()) if r["label"] not in labels]
        results = sorted(kept + results, key=lambda r: (list(CONFIGS).index(r["label"]), r["seed"]))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "via_point.json").write_text(json.dumps(results))
    render(results, args.budget, args.tolerance)
    print((RESULTS / "via_point.md").read_text())


if __name__ == "__main__":
    main()
