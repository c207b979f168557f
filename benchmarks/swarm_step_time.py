"""Step time of the swarm tasks against the agent count, and the physics against Box2D and pymunk.

Part 1 (``env``): one PettingZoo ``step`` of each swarm task (kinematics, collisions, sensors, observations and the
reward of every agent) for 4, 10, 20, 50 and 100 agents, with random actions, in ms per step and us per agent step.

Part 2 (``physics``): the motion and collision part alone, the same scene (discs of radius 0.25 at the tasks'
density, driven at full speed along random headings inside walls) in our vectorised projection
(:func:`~sb3_policysearch.multiagent.envs.physics.resolve_collisions`), in Box2D (``Box2D``, the lecture's engine:
dynamic circles, static edges, velocities set each step, 8 velocity and 3 position iterations) and in pymunk
(dynamic circles, static segments): ms per step and the largest overlap left between two discs after a step (a
penetration, in units of the radius).

Part 3 (``training``): the share of a TRPO run's time (ours, ``MlpPolicy``, Edge with 10 agents, 4 copies,
``n_steps=128``, 25,600 agent steps) spent in the env's ``step`` and in the collisions.

    OMP_NUM_THREADS=1 python benchmarks/swarm_step_time.py [--steps 200]

Writes ``results/swarm_step_time.{json,md}``. Box2D and pymunk are optional (``pip install Box2D pymunk``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pathlib
import time
from typing import Any

import numpy as np

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
COUNTS = (4, 10, 20, 50, 100)
TASKS = ("edge_v0", "chain_v0", "push_v0", "rendezvous_v0", "pursuit_evasion_v0")
RADIUS, SPEED, DT = 0.25, 0.2, 0.1  # distance per step, and the engines' time step (velocity = SPEED / DT)


def env_step_time(task: str, n: int, steps: int, observation: str) -> float:
    mod = importlib.import_module(f"sb3_policysearch.multiagent.envs.{task}")
    env = mod.parallel_env(n_agents=n, max_cycles=10**9, observation=observation)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [dict(zip(env.possible_agents, rng.uniform(-1, 1, (n, 2)), strict=True)) for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        if not env.agents:
            env.reset()
        env.step(a)
    return (time.perf_counter() - start) / steps


def scene(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    from sb3_policysearch.multiagent.envs import physics

    size = 2.5 * np.sqrt(n)
    rng = np.random.default_rng(seed)
    position = physics.resolve_collisions(rng.uniform(0, size, (n, 2)), RADIUS, size)
    return position, rng.uniform(-np.pi, np.pi, n), size


def max_overlap(position: np.ndarray) -> float:
    d = np.linalg.norm(position[:, None] - position[None], axis=-1) + np.eye(len(position)) * 1e9
    return float(max(2 * RADIUS - d.min(), 0.0) / RADIUS)


def ours(n: int, steps: int) -> tuple[float, float]:
    from sb3_policysearch.multiagent.envs import physics

    position, heading, size = scene(n)
    rng = np.random.default_rng(1)
    worst, elapsed = 0.0, 0.0
    for _ in range(steps):
        actions = np.stack([np.ones(n), rng.uniform(-1, 1, n)], axis=1)
        start = time.perf_counter()
        position, heading = physics.unicycle_step(position, heading, actions, SPEED, 0.6)
        position = physics.resolve_collisions(position, RADIUS, size)
        elapsed += time.perf_counter() - start
        worst = max(worst, max_overlap(position))
    return elapsed / steps, worst


def drive_engine(
    bodies: list[Any], heading: np.ndarray, steps: int, drive: Any, step: Any, substeps: int
) -> tuple[float, float]:
    """Time an engine's steps: each step, new random headings, every body's velocity set, ``substeps`` substeps.

    :return: seconds per step and the largest overlap after a step (radii).
    """
    rng = np.random.default_rng(1)
    worst, elapsed = 0.0, 0.0
    for _ in range(steps):
        heading = heading + 0.6 * rng.uniform(-1, 1, len(bodies))
        start = time.perf_counter()
        for body, h in zip(bodies, heading, strict=True):
            drive(body, (SPEED / DT * np.cos(h), SPEED / DT * np.sin(h)))
        for _ in range(substeps):
            step()
        elapsed += time.perf_counter() - start
        worst = max(worst, max_overlap(np.array([tuple(b.position) for b in bodies])))
    return elapsed / steps, worst


def box2d(n: int, steps: int, substeps: int = 1) -> tuple[float, float] | None:
    try:
        import Box2D
    except ImportError:
        return None
    position, heading, size = scene(n)
    world = Box2D.b2World(gravity=(0, 0))
    walls = world.CreateStaticBody()
    corners = [(0, 0), (size, 0), (size, size), (0, size)]
    for k in range(4):
        walls.CreateEdgeFixture(vertices=[corners[k], corners[(k + 1) % 4]])
    bodies = [
        world.CreateDynamicBody(
            position=tuple(p), fixtures=Box2D.b2FixtureDef(shape=Box2D.b2CircleShape(radius=RADIUS))
        )
        for p in position
    ]

    def drive(body: Any, velocity: tuple[float, float]) -> None:
        body.linearVelocity = velocity

    return drive_engine(bodies, heading, steps, drive, lambda: world.Step(DT / substeps, 8, 3), substeps)


def pymunk_engine(n: int, steps: int, substeps: int = 1) -> tuple[float, float] | None:
    try:
        import pymunk
    except ImportError:
        return None
    position, heading, size = scene(n)
    space = pymunk.Space()
    corners = [(0, 0), (size, 0), (size, size), (0, size)]
    for k in range(4):
        space.add(pymunk.Segment(space.static_body, corners[k], corners[(k + 1) % 4], 0.0))
    bodies = []
    for p in position:
        body = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0, RADIUS))
        body.position = tuple(p)
        space.add(body, pymunk.Circle(body, RADIUS))
        bodies.append(body)

    def drive(body: Any, velocity: tuple[float, float]) -> None:
        body.velocity = velocity

    return drive_engine(bodies, heading, steps, drive, lambda: space.step(DT / substeps), substeps)


def training_share() -> dict[str, float]:
    from sb3_policysearch import TRPO
    from sb3_policysearch.multiagent import ActiveVecMonitor, ParameterSharingVecEnv
    from sb3_policysearch.multiagent.envs import edge_v0, swarm

    spent = {"env": 0.0, "physics": 0.0}
    step, resolve = swarm.SwarmEnv.step, swarm.physics.resolve_collisions

    def timed_step(self: Any, actions: Any) -> Any:
        start = time.perf_counter()
        out = step(self, actions)
        spent["env"] += time.perf_counter() - start
        return out

    def timed_resolve(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        out = resolve(*args, **kwargs)
        spent["physics"] += time.perf_counter() - start
        return out

    swarm.SwarmEnv.step, swarm.physics.resolve_collisions = timed_step, timed_resolve  # type: ignore[method-assign]
    try:
        venv = ActiveVecMonitor(ParameterSharingVecEnv(lambda: edge_v0.parallel_env(n_agents=10), n_envs=4))
        model = TRPO("MlpPolicy", venv, n_steps=128, seed=0)
        start = time.perf_counter()
        model.learn(40 * 128 * 5)
        total = time.perf_counter() - start
    finally:
        swarm.SwarmEnv.step, swarm.physics.resolve_collisions = step, resolve  # type: ignore[method-assign]
    return {
        "total_s": total,
        "env_share": spent["env"] / total,
        "physics_share": spent["physics"] / total,
        "agent_steps_per_s": model.num_timesteps / total,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    out: dict[str, Any] = {"steps": args.steps, "env": {}, "physics": {}}
    for observation in ("histogram", "embedding"):
        for task in TASKS:
            out["env"][f"{task}/{observation}"] = {n: env_step_time(task, n, args.steps, observation) for n in COUNTS}
            print(task, observation, {n: round(t * 1e3, 2) for n, t in out["env"][f"{task}/{observation}"].items()})
    engines: list[tuple[str, Any]] = [
        ("ours (numpy projection)", ours),
        ("Box2D 2.3.10", box2d),
        ("Box2D 2.3.10, 10 substeps", lambda n, steps: box2d(n, steps, 10)),
        ("pymunk 7.4", pymunk_engine),
        ("pymunk 7.4, 10 substeps", lambda n, steps: pymunk_engine(n, steps, 10)),
    ]
    for name, fn in engines:
        results = {n: fn(n, args.steps) for n in COUNTS}
        if all(r is not None for r in results.values()):
            out["physics"][name] = results
            print(name, results)
    out["training"] = training_share()
    print(out["training"])
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "swarm_step_time.json").write_text(json.dumps(out, indent=1))
    render(out)


def render(out: dict[str, Any]) -> None:
    counts = " | ".join(str(n) for n in COUNTS)
    lines = [
        "# Swarm tasks: step time against the agent count",
        "",
        f"`OMP_NUM_THREADS=1 python benchmarks/swarm_step_time.py --steps {out['steps']}` on one CPU core, with "
        "other benchmarks running beside it on the 2 cores (times are inflated; ratios within the run compare); "
        "random actions.",
        "",
        "## One env step (ms), all agents: physics, sensors, observations, reward",
        "",
        f"| task / observation | {counts} | us per agent step at 100 |",
        "|---|" + "---|" * (len(COUNTS) + 1),
    ]
    for key, row in out["env"].items():
        values = [float(row[str(n)] if str(n) in row else row[n]) for n in COUNTS]
        lines.append(
            f"| {key} | " + " | ".join(f"{v * 1e3:.2f}" for v in values) + f" | {values[-1] / 100 * 1e6:.0f} |"
        )
    lines += [
        "",
        "## Motion and collisions alone: ms per step (largest overlap after a step, in radii)",
        "",
        f"| engine | {counts} |",
        "|---|" + "---|" * len(COUNTS),
    ]
    ref = out["physics"].get("ours (numpy projection)")
    for name, row in out["physics"].items():
        cells = []
        for n in COUNTS:
            t, overlap = row[str(n)] if str(n) in row else row[n]
            cells.append(f"{t * 1e3:.2f} ({overlap:.1e})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if ref is not None:
        lines += ["", "Time relative to ours (> 1: slower than ours):", "", f"| engine | {counts} |"]
        lines.append("|---|" + "---|" * len(COUNTS))
        for name, row in out["physics"].items():

            def t_of(r: Any, n: int) -> float:
                return float((r[str(n)] if str(n) in r else r[n])[0])

            lines.append(f"| {name} | " + " | ".join(f"{t_of(row, n) / t_of(ref, n):.2f}" for n in COUNTS) + " |")
    tr = out.get("training")
    if tr is not None:
        lines += [
            "",
            "## Share of a TRPO run",
            "",
            "TRPO (ours, `MlpPolicy`) on Edge with 10 agents, 4 copies, `n_steps=128`, 25,600 agent steps: "
            f"{tr['agent_steps_per_s']:.0f} agent steps per second; the env's `step` took "
            f"{100 * tr['env_share']:.0f} % of the run, the collisions {100 * tr['physics_share']:.1f} %.",
        ]
    (RESULTS / "swarm_step_time.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
