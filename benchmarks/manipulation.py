"""robosuite manipulation benchmark: Lift and Door with a Panda arm in robosuite's own benchmark setting.

OSC_POSE controller, horizon 500, control_freq 20, shaped reward (the defaults of ``robosuite/<Task>-Panda-v0``).
Each cell (algorithm, task, seed) trains with the shipped ``zoo_configs/<algo>.yml`` entry (SB3's PPO: the same
rollout settings as our TRPO entry, SB3's defaults otherwise) and stops every ``--chunk`` env steps to evaluate
the deterministic (mean) policy for 5 episodes on a separately seeded env and to save a checkpoint. A cell that
finds its checkpoint continues from it, so one 500k run (2.5-3 h on one core at robosuite's ~14.5 ms per step)
can be split across sessions. The DMP cells (``dmp-creps``: REPS's zoo entry, contextual REPS over a Cartesian DMP
started from a scripted demonstration; ``dmp-reps``: the same without the context) evaluate on 10 episodes and
start their curve with the demonstration's own score.

    OMP_NUM_THREADS=1 python benchmarks/manipulation.py --algo trpo --task Lift --seed 0      # one cell
    OMP_NUM_THREADS=1 python benchmarks/manipulation.py --render                           # tables and curves

Results: ``results/manipulation/<algo>_<task>_s<seed>.json`` (the curve; kept in git with the checkpoint of an
unfinished cell), ``results/manipulation.md`` and ``results/manipulation.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time
from typing import Any

import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
CELLS = RESULTS / "manipulation"
CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs"
#: SAC's published numbers (robosuite v1.5 benchmark, Panda, OSC_POSE): return at 0.5M steps and final
PUBLISHED_SAC = {"Lift": (304.0, 398.0), "Door": (432.0, 362.0)}
EVAL_EPISODES = 5
#: the DMP cells evaluate on more episodes: their success rate over cube placements is the quantity of interest
DMP_EVAL_EPISODES = 10

#: the DMP cells: algorithm (its zoo entry: a Cartesian DMP started from a scripted demonstration, searched with
#: the object's offset as context) and whether the context is kept (dmp-reps: the same entry without it)
DMP_CELLS = {"dmp-creps": ("reps", True), "dmp-reps": ("reps", False)}


def algo_name(algo: str) -> str:
    """The zoo key and ``ALGORITHMS`` name of a cell's algorithm (PPO reads TRPO's entry; the DMP cells REPS's)."""
    return "trpo" if algo == "ppo" else DMP_CELLS[algo][0] if algo in DMP_CELLS else algo


def env_id(task: str) -> str:
    return f"robosuite/{task}-Panda-v0"


def config(algo: str, task: str) -> dict[str, Any]:
    """The hyperparameters of a cell: the shipped zoo entry (PPO: TRPO's rollout settings, SB3's defaults; the
    DMP cells: REPS's entry, without its context for dmp-reps)."""
    from sb3_policysearch import hub

    name = algo_name(algo)
    entry = hub.read_plain_yaml(CONFIGS / f"{name}.yml")[env_id(task)]
    params = hub.sanitize_config(dict(entry), f"zoo_configs/{name}.yml")
    if algo in DMP_CELLS and not DMP_CELLS[algo][1]:
        params.pop("context")
    if algo == "ppo":
        keep = ("n_envs", "n_timesteps", "policy", "normalize", "n_steps", "gamma", "gae_lambda")
        params = {key: value for key, value in params.items() if key in keep}
        params["batch_size"] = 64  # SB3's PPO default
    return params


def make_model(algo: str, task: str, seed: int, params: dict[str, Any]) -> tuple[Any, Any]:
    """The model and its training env for a fresh cell."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_policysearch import ALGORITHMS

    params = dict(params)
    n_envs = int(params.pop("n_envs", 1))
    params.pop("n_timesteps")
    normalize = params.pop("normalize", False)
    policy = params.pop("policy")
    env = make_vec_env(env_id(task), n_envs=n_envs, seed=seed)
    if normalize:
        env = VecNormalize(env, **(normalize if isinstance(normalize, dict) else {}))
    cls = PPO if algo == "ppo" else ALGORITHMS[algo_name(algo)]
    return cls(policy, env, seed=seed, verbose=0, **params), env


def evaluate_episodes(model: Any, env_id_: str, seed: int, n_episodes: int) -> tuple[float, float]:
    """Mean return and success rate of ``model``'s deterministic policy over ``n_episodes`` episodes on a fresh
    env seeded ``seed`` (through the model's VecNormalize statistics, frozen, when it trains with one; the returns
    are the env's own). Shared with ``fetch_manipulation.py``.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    env = make_vec_env(env_id_, n_envs=1, seed=seed)
    train_norm = model.get_vec_normalize_env()
    if train_norm is not None:
        env = VecNormalize(env, training=False, norm_reward=False)
        env.obs_rms = train_norm.obs_rms
    returns, successes, total = [], [], 0.0
    obs = env.reset()
    state, done = None, np.ones(1, dtype=bool)  # (a time-indexed policy's state, SB3's recurrent contract)
    while len(returns) < n_episodes:
        action, state = model.predict(obs, state=state, episode_start=done, deterministic=True)
        obs, reward, done, info = env.step(action)
        total += float(env.get_original_reward()[0]) if train_norm is not None else float(reward[0])
        if done[0]:
            returns.append(total)
            successes.append(float(info[0].get("is_success", False)))
            total = 0.0
    env.close()
    return float(np.mean(returns)), float(np.mean(successes))


def evaluate(model: Any, task: str, seed: int, n_episodes: int = EVAL_EPISODES) -> tuple[float, float]:
    """Mean return and success rate of the deterministic policy over ``n_episodes`` episodes."""
    return evaluate_episodes(model, env_id(task), seed, n_episodes)


class ZeroAction:
    """The do-nothing policy (the arm holds still): the floor that learning must beat.

    :param shape: the action shape.
    """

    def __init__(self, shape: tuple[int, ...]):
        self.shape = shape

    def predict(self, obs: Any, deterministic: bool = True, **_: Any) -> tuple[np.ndarray, None]:
        return np.zeros((1, *self.shape), np.float32), None

    def get_vec_normalize_env(self) -> None:
        return None


def run_cell(algo: str, task: str, seed: int, steps: int, chunk: int) -> dict[str, Any]:
    """Train one cell to ``steps`` env steps (continuing from its checkpoint), evaluating every ``chunk``."""
    from stable_baselines3 import PPO

    from sb3_policysearch import ALGORITHMS, hub  # (and the robosuite ids)

    if algo == "zero":
        mean, success = evaluate(ZeroAction((7,)), task, 10_000 + seed)  # OSC_POSE and the gripper
        record = {"algo": algo, "task": task, "seed": seed, "budget": 0, "train_s": 1.0, "eval_steps": 2500}
        record["evals"] = [{"steps": 0, "return": mean, "success": success, "train_return": mean}]
        (CELLS / f"zero_{task}_s{seed}.json").write_text(json.dumps(record, indent=1))
        return record

    CELLS.mkdir(parents=True, exist_ok=True)
    stem = f"{algo}_{task}_s{seed}"
    record_path, model_path, stats_path = (CELLS / f"{stem}{ext}" for ext in (".json", ".zip", ".vecnorm.json"))
    n_eval = DMP_EVAL_EPISODES if algo in DMP_CELLS else EVAL_EPISODES
    params = config(algo, task)
    model, env = make_model(algo, task, seed, params)
    record: dict[str, Any] = {"algo": algo, "task": task, "seed": seed, "budget": steps, "config": params}
    record.update(evals=[], train_s=0.0, eval_steps=0)
    if algo in DMP_CELLS and not model_path.is_file():  # the demonstration's own score: the curve's start
        mean, success = evaluate(model, task, 10_000 + seed, n_eval)
        record["evals"].append({"steps": 0, "return": mean, "success": success, "train_return": float("nan")})
        record["eval_steps"] += n_eval * 500
        print(f"{stem}: the demonstration, eval {mean:.1f} success {success:.2f}", flush=True)
    if model_path.is_file() and record_path.is_file():
        record = json.loads(record_path.read_text())
        cls = PPO if algo == "ppo" else ALGORITHMS[algo_name(algo)]
        if model.get_vec_normalize_env() is not None:
            env = hub.load_vec_normalize(stats_path, env.venv, training=True)
        model = hub.load_checkpoint(model_path, algo=cls, env=env, seed=seed + len(record["evals"]))
        if record["evals"] and record["evals"][-1]["steps"] != model.num_timesteps:  # (SB3's PPO saves in place)
            raise SystemExit(
                f"{stem}: the checkpoint is at {model.num_timesteps} steps, its record at "
                f"{record['evals'][-1]['steps']}: a save was interrupted. Restore both from git to continue."
            )
        print(f"{stem}: continuing at {model.num_timesteps} steps", flush=True)
    while model.num_timesteps < steps:
        start = time.perf_counter()
        model.learn(min(chunk, steps - model.num_timesteps), reset_num_timesteps=False)
        record["train_s"] += time.perf_counter() - start
        mean, success = evaluate(model, task, 10_000 + seed, n_eval)
        record["eval_steps"] += n_eval * 500
        train = [ep["r"] for ep in model.ep_info_buffer] if model.ep_info_buffer else [float("nan")]
        record["evals"].append(
            {"steps": model.num_timesteps, "return": mean, "success": success, "train_return": float(np.mean(train))}
        )
        model.save(model_path)
        normalize = model.get_vec_normalize_env()
        if normalize is not None:
            hub.save_vec_normalize(normalize, stats_path)
        record_path.write_text(json.dumps(record, indent=1))
        print(
            f"{stem}: {model.num_timesteps} steps, eval {mean:.1f} success {success:.2f} ({record['train_s']:.0f} s)",
            flush=True,
        )
    for path in (model_path, stats_path):  # a finished cell keeps its curve only
        path.unlink(missing_ok=True)
    return record


def render() -> None:
    """``results/manipulation.md`` and ``.png`` from the finished and unfinished cells."""
    records = [json.loads(path.read_text()) for path in sorted(CELLS.glob("*.json")) if ".vecnorm" not in path.name]
    lines = [
        "| task | algorithm | seeds | budget | eval return at the budget, mean [min, max] | success at the budget | "
        "SAC published (0.5M / final) | steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for task in PUBLISHED_SAC:
        for algo in dict.fromkeys(r["algo"] for r in records):
            cell = [r for r in records if r["algo"] == algo and r["task"] == task and r["evals"]]
            done = [r for r in cell if r["evals"][-1]["steps"] >= r["budget"]]
            if not cell:
                continue
            sac = PUBLISHED_SAC[task]
            speed = "" if algo == "zero" else f"{np.mean([r['evals'][-1]['steps'] / r['train_s'] for r in cell]):.0f}"
            if done:
                rets = [r["evals"][-1]["return"] for r in done]
                succ = f"{np.mean([r['evals'][-1]['success'] for r in done]):.2f}"
                result = f"{np.mean(rets):.1f} [{min(rets):.1f}, {max(rets):.1f}]"
            else:
                result, succ = "", ""
            partial = [
                f"s{r['seed']} at {r['evals'][-1]['steps'] // 1000}k: {r['evals'][-1]['return']:.1f}"
                for r in cell
                if r not in done
            ]
            seeds = f"{len(done)} done" + (f"; unfinished {', '.join(partial)}" if partial else "")
            budget = f"{cell[0]['budget'] // 1000}k" if cell[0]["budget"] else "-"
            lines.append(
                f"| {task} | {algo} | {seeds} | {budget} | {result} | {succ} | {sac[0]:.0f} / {sac[1]:.0f} | {speed} |"
            )
    lines += [
        "",
        "`OMP_NUM_THREADS=1 python benchmarks/manipulation.py --algo A --task T --seed S` per cell (one core each, "
        f"two at a time); eval = deterministic policy, {EVAL_EPISODES} episodes ({DMP_EVAL_EPISODES} for the DMP "
        "cells) on an env seeded 10000 + seed; steps/s = training env steps per second of training (evaluations "
        "excluded). dmp-creps / dmp-reps: contextual REPS / REPS over a Cartesian DMP started from one scripted "
        "demonstration for the mean object placement (its own score is the curve's point at 0 steps).",
    ]
    (RESULTS / "manipulation.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), squeeze=False)
    # one colour per algorithm (the same in both tasks), one line style per seed
    algos = sorted({r["algo"] for r in records if r["algo"] != "zero"})
    colours = {a: f"C{i}" for i, a in enumerate(algos)}
    styles = ["-", "--", ":", "-."]
    for col, task in enumerate(PUBLISHED_SAC):
        for record in (r for r in records if r["task"] == task and r["evals"]):
            if record["algo"] == "zero":  # the do-nothing floor, a line across
                zero = record["evals"][0]
                axes[0][col].axhline(zero["return"], color="grey", ls=":", lw=1, label="do nothing")
                continue
            x = [e["steps"] for e in record["evals"]]
            label = f"{record['algo']} s{record['seed']}"
            style = dict(color=colours[record["algo"]], ls=styles[int(record["seed"]) % len(styles)], label=label)
            axes[0][col].plot(x, [e["return"] for e in record["evals"]], **style)
            axes[1][col].plot(x, [e["success"] for e in record["evals"]], **style)
        axes[0][col].axhline(PUBLISHED_SAC[task][0], color="k", ls="--", lw=0.8, label="SAC at 0.5M (published)")
        axes[0][col].set_title(f"{task} (Panda, OSC_POSE)")
        axes[0][col].set_ylabel("eval return")
        axes[1][col].set_ylabel("eval success rate")
        axes[1][col].set_xlabel("env steps")
    legend: dict[str, Any] = {}  # one legend beside the plots, where it covers no curve
    for ax in axes[0]:
        handles, labels = ax.get_legend_handles_labels()
        legend.update(zip(labels, handles, strict=True))
    fig.legend(list(legend.values()), list(legend), loc="center right", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.84, 1))
    fig.savefig(RESULTS / "manipulation.png", dpi=80)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--algo",
        choices=["trpo", "ppo", "cmaes", "zero", *DMP_CELLS],
        help="zero: the do-nothing policy; dmp-creps / dmp-reps: contextual REPS / REPS over a DMP started from a "
        "scripted demonstration",
    )
    parser.add_argument("--task", choices=list(PUBLISHED_SAC))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=None, help="env steps (default: the zoo entry's n_timesteps)")
    parser.add_argument("--chunk", type=int, default=50_000)
    parser.add_argument("--render", action="store_true", help="only rewrite the table and the plot")
    args = parser.parse_args()
    if not args.render:
        if args.algo is None or args.task is None:
            parser.error("--algo and --task are required (or --render)")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        steps = args.steps
        if steps is None:
            steps = 0 if args.algo == "zero" else int(float(config(args.algo, args.task)["n_timesteps"]))
        run_cell(args.algo, args.task, args.seed, steps, args.chunk)
    render()


if __name__ == "__main__":
    main()
