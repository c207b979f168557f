"""Generation time of every optimizer's default form against the number of parameters (issue 12).

For each of the 12 registered optimizers, built with ``search.make(name, d)`` and its defaults (contextual ones
with a 2-d context), the wall time of one ``ask`` + ``tell`` generation on the sphere for d = 100 ... 100,000
(median of up to 5 generations after one warm-up). A combination is skipped (and marked) when the extrapolation
from the two previous sizes predicts more than 60 s per generation, or when a full covariance would need more than
2 GB; each measurement runs in a worker process with a time limit. Then the wall time of
``CMAES("MlpPolicy", "Pendulum-v1").learn(20_000)`` with the defaults (and ``separable=False`` with
``--full-contrast``). Writes ``results/generation_time.md``, ``.json`` and ``.png``::

    python benchmarks/generation_time.py                  # about 10 minutes on 2 cores
    python benchmarks/generation_time.py --full-contrast  # + the full-covariance Pendulum run (minutes more)
    python benchmarks/generation_time.py --quick          # d <= 1000, no Pendulum run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from multiprocessing import get_context
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

RESULTS = Path(__file__).parent / "results"
DIMS = [100, 300, 1_000, 3_000, 10_000, 30_000, 100_000]
LIMIT_S, MEMORY_LIMIT = 60.0, 2e9
CONTEXT_DIM = 2


def time_generation(name: str, d: int) -> dict[str, Any]:
    """Median wall time of one ask + tell generation of ``search.make(name, d)``.

    :param name: registry name.
    :param d: number of parameters.
    :return: ``{"seconds", "population", "diagonal", "setup_s"}``.
    """
    from sb3_policysearch import search

    rng = np.random.default_rng(0)
    contextual = issubclass(search.REGISTRY[name], search.ContextualSearchOptimizer)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the notice of the diagonal form above FULL_COVARIANCE_MAX_DIM
        opt = search.make(name, d, sigma=0.5, seed=0, **({"context_dim": CONTEXT_DIM} if contextual else {}))
    setup = time.perf_counter() - start
    times: list[float] = []
    for i in range(6):
        t0 = time.perf_counter()
        if contextual:
            contexts = rng.uniform(-1, 1, (opt.population_size, CONTEXT_DIM))
            x = opt.ask(contexts=contexts)
            opt.tell(x, -np.sum(x**2, axis=1), contexts)
        else:
            x = opt.ask()
            opt.tell(x, -np.sum(x**2, axis=1))
        if i > 0:  # the first generation is a warm-up
            times.append(time.perf_counter() - t0)
        if sum(times) > 5.0:
            break
    diagonal = getattr(opt, "diagonal", None)
    return {
        "seconds": float(np.median(times)),
        "population": int(x.shape[0]),
        "diagonal": None if diagonal is None else bool(diagonal),
        "setup_s": setup,
    }


def predicted(points: list[tuple[int, float]], d: int) -> float:
    """Extrapolate the generation time to ``d`` from the last two measured sizes (at least linear growth).

    :param points: measured ``(d, seconds)``.
    :param d: the next size.
    :return: the predicted seconds.
    """
    if not points:
        return 0.0
    (d1, t1), (d0, t0) = points[-1], points[-2] if len(points) > 1 else (points[-1][0] / 2, points[-1][1] / 2)
    slope = max(1.0, np.log(max(t1, 1e-9) / max(t0, 1e-9)) / np.log(d1 / d0))
    return float(t1 * (d / d1) ** slope)


def pendulum_run(separable: bool | None) -> dict[str, Any]:
    """Wall time of ``CMAES("MlpPolicy", "Pendulum-v1").learn(20_000)``.

    :param separable: the ``separable`` argument (None: the default).
    :return: ``{"seconds", "dim", "separable", "population", "tell_s"}``.
    """
    import torch

    from sb3_policysearch import CMAES

    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start = time.perf_counter()
        model = CMAES("MlpPolicy", "Pendulum-v1", seed=0, **({} if separable is None else {"separable": separable}))
        tells: list[float] = []
        tell = model.search.tell

        def timed_tell(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            out = tell(*args, **kwargs)
            tells.append(time.perf_counter() - t0)
            return out

        model.search.tell = timed_tell
        model.learn(20_000)
        seconds = time.perf_counter() - start
    return {
        "seconds": seconds,
        "dim": int(model.search.dim),
        "separable": bool(model.search.separable),
        "population": int(model.search.population_size),
        "tell_s": float(np.mean(tells)) if tells else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--full-contrast", action="store_true", help="also run Pendulum with separable=False")
    args = parser.parse_args()
    from sb3_policysearch import search

    names = list(search.REGISTRY)
    dims = [d for d in DIMS if d <= 1_000] if args.quick else DIMS
    rows: dict[str, dict[int, dict[str, Any]]] = {}
    ctx = get_context("spawn")
    pool = ctx.Pool(1)
    for name in names:
        rows[name] = {}
        points: list[tuple[int, float]] = []
        for d in dims:
            last = rows[name].get(points[-1][0]) if points else None
            guess = predicted(points, d)
            if last is not None and last["diagonal"] is False and 8.0 * d * d * 6 > MEMORY_LIMIT:
                rows[name][d] = {"skipped": f"full covariance needs > {MEMORY_LIMIT / 1e9:.0f} GB"}
                continue
            if guess > LIMIT_S or (points and any("skipped" in rows[name][k] for k in rows[name])):
                rows[name][d] = {"skipped": f"predicted {guess:,.0f} s per generation"}
                continue
            job = pool.apply_async(time_generation, (name, d))
            try:
                result = job.get(timeout=10 * LIMIT_S)
            except Exception as exc:  # a timeout or an error in the worker
                pool.terminate()
                pool = ctx.Pool(1)
                rows[name][d] = {"skipped": f"{type(exc).__name__} after {10 * LIMIT_S:.0f} s limit"}
                continue
            rows[name][d] = result
            points.append((d, result["seconds"]))
            print(f"{name:>15} d={d:>7,}: {result['seconds']:.4f} s (lambda {result['population']})", flush=True)
    pool.terminate()

    pendulum: list[dict[str, Any]] = []
    if not args.quick:
        for separable in [None, False] if args.full_contrast else [None]:
            with ctx.Pool(1) as p:
                run = p.apply(pendulum_run, (separable,))
            run["setting"] = "default" if separable is None else f"separable={separable}"
            pendulum.append(run)
            print("pendulum", run, flush=True)

    stem = "generation_time" + ("_quick" if args.quick else "")
    RESULTS.mkdir(exist_ok=True)
    machine = f"{platform.machine()}, {os.cpu_count()} logical CPUs (shared), OMP_NUM_THREADS=1"
    payload = {"machine": machine, "dims": dims, "generation": rows, "pendulum": pendulum}
    (RESULTS / f"{stem}.json").write_text(json.dumps(payload, indent=1))

    command = "python benchmarks/generation_time.py" + (" --quick" if args.quick else "")
    command += " --full-contrast" if args.full_contrast else ""
    lines = [
        "# Generation time against the number of parameters",
        "",
        f"`{command}` ({machine}). Seconds per `ask` + `tell` generation of each optimizer's default form "
        f"(`search.make(name, d, sigma=0.5)`; contextual ones with a {CONTEXT_DIM}-d context), median of up to 5 "
        "generations on the sphere after one warm-up; `d` = forms with a diagonal covariance at that size "
        "(the default above `FULL_COVARIANCE_MAX_DIM` = 500 parameters), `f` = full. '-' = skipped: predicted "
        f"over {LIMIT_S:.0f} s per generation from the two previous sizes, or a full covariance over "
        f"{MEMORY_LIMIT / 1e9:.0f} GB (see the json).",
        "",
        "| optimizer | " + " | ".join(f"{d:,}" for d in dims) + " |",
        "| --- | " + " | ".join("---" for _ in dims) + " |",
    ]
    for name in names:
        cells = []
        for d in dims:
            r = rows[name][d]
            if "skipped" in r:
                cells.append("-")
            else:
                form = "" if r["diagonal"] is None else (" d" if r["diagonal"] else " f")
                cells.append(f"{r['seconds']:.3g}{form}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if pendulum:
        lines += [
            "",
            '`CMAES("MlpPolicy", "Pendulum-v1", seed=0).learn(20_000)` (8 envs, one candidate per env slot):',
            "",
            "| setting | parameters | covariance | population | wall time (s) | mean tell (s) |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for run in pendulum:
            form = "diagonal" if run["separable"] else "full"
            tell = f"{run['tell_s']:.2f}" if run["tell_s"] is not None else "-"
            lines.append(
                f"| {run['setting']} | {run['dim']:,} | {form} | {run['population']} | {run['seconds']:.1f} | {tell} |"
            )
    lines += ["", f"![generation time]({stem}.png)", ""]
    text = "\n".join(lines)
    (RESULTS / f"{stem}.md").write_text(text)
    print(text)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for name in names:
        pts = [(d, rows[name][d]["seconds"]) for d in dims if "skipped" not in rows[name][d]]
        if pts:
            ax.plot(*zip(*pts, strict=True), marker="o", label=name)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(LIMIT_S, color="k", lw=0.5, ls="--")
    ax.set_xlabel("parameters d")
    ax.set_ylabel("seconds per generation (ask + tell)")
    ax.legend(ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{stem}.png", dpi=110)


if __name__ == "__main__":
    main()
