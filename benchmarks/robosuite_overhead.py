"""What ``RobosuiteEnv`` costs on top of robosuite's own step: random actions, the same config, interleaved.

Both sides run robosuite's benchmark setting (Panda, OSC_POSE, control_freq 20, shaped reward, no renderer,
soft resets): the raw side calls ``robosuite_env.step`` on a float64 action; the wrapped side
``gym.make("robosuite/<Task>-Panda-v0").step`` on a float32 one (float32 observation, ``is_success``, the episode
end). Blocks of one 500-step episode alternate between the two, so that load on the machine hits both alike;
the ratio is the median over blocks. Writes ``results/robosuite_overhead.{json,md}``.

    OMP_NUM_THREADS=1 python benchmarks/robosuite_overhead.py
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import time

import gymnasium as gym
import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def measure(task: str, blocks: int, steps: int) -> dict[str, float]:
    import robosuite

    import sb3_policysearch  # noqa: F401  (registers the ids)
    from sb3_policysearch.envs.robosuite_tasks import _controller_config

    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    wrapped = gym.make(f"robosuite/{task}-Panda-v0", horizon=steps)
    raw = robosuite.make(
        task,
        robots="Panda",
        controller_configs=_controller_config(robosuite, None, "Panda"),
        horizon=steps,
        ignore_done=True,
        control_freq=20,
        reward_shaping=True,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        hard_reset=False,
    )
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *wrapped.action_space.shape)).astype(np.float32)
    raw_s, wrapped_s = [], []
    for block in range(blocks + 1):  # block 0 warms both up
        raw.reset()
        start = time.perf_counter()
        for action in actions:
            raw.step(action.astype(np.float64))
        t_raw = time.perf_counter() - start
        wrapped.reset(seed=block)
        start = time.perf_counter()
        for action in actions:
            wrapped.step(action)
        t_wrapped = time.perf_counter() - start
        if block:
            raw_s.append(t_raw / steps)
            wrapped_s.append(t_wrapped / steps)
    ratios = np.asarray(wrapped_s) / np.asarray(raw_s)
    # the wrapper's own work per step, alone (no simulation): observation, success check, episode end, checks
    env, inner = wrapped.unwrapped, raw
    observation = inner._get_observations()
    n = 20_000
    start = time.perf_counter()
    for _ in range(n):
        np.isfinite(np.asarray(actions[0], dtype=np.float64)).all()
        env._observation(observation)
        bool(env.robosuite_env._check_success())
    own_us = 1e6 * (time.perf_counter() - start) / n
    return {
        "task": task,
        "raw_ms": 1e3 * float(np.median(raw_s)),
        "wrapped_ms": 1e3 * float(np.median(wrapped_s)),
        "ratio": float(np.median(ratios)),
        "own_us": own_us,
        "blocks": blocks,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="Lift,Door")
    parser.add_argument("--blocks", type=int, default=8)
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()
    rows = [measure(task, args.blocks, args.steps) for task in args.tasks.split(",")]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "robosuite_overhead.json").write_text(json.dumps(rows, indent=1))
    lines = [
        "| task | robosuite step (ms) | RobosuiteEnv step (ms) | ratio (median of blocks) | wrapper's own work (µs) |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    lines += [
        f"| {r['task']} | {r['raw_ms']:.2f} | {r['wrapped_ms']:.2f} | {r['ratio']:.3f} | {r['own_us']:.0f} |"
        for r in rows
    ]
    lines += [
        "",
        f"`OMP_NUM_THREADS=1 python benchmarks/robosuite_overhead.py`: {args.blocks} alternating blocks of "
        f"{args.steps} random-action steps per side, Panda, OSC_POSE, control_freq 20, shaped reward. "
        "The last column times the wrapper's per-step work alone (observation, success check, action checks) on "
        "a fixed robosuite observation: the part of the ratio that is not noise.",
    ]
    (RESULTS / "robosuite_overhead.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
