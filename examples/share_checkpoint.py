"""Share a model: train PGPE, package it as a Hub repository folder, load it back without unpickling, act.

python examples/share_checkpoint.py                # about 20k env steps
python examples/share_checkpoint.py --steps 2000

Uploading is one more call, ``push_to_hub(folder, "ORG/pgpe-InvertedPendulum-v5")`` (needs a Hub token).
"""

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from stable_baselines3.common.env_util import make_vec_env

from sb3_policysearch import PGPE
from sb3_policysearch.hub import load_from_hub, package_to_hub


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args(argv)
    model = PGPE("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=8, seed=0), seed=0).learn(args.steps)
    with tempfile.TemporaryDirectory() as tmp:
        folder = package_to_hub(model, "InvertedPendulum-v5", Path(tmp) / "pgpe-InvertedPendulum-v5", n_eval_episodes=3)
        print("repository files:", sorted(p.name for p in folder.iterdir()))
        results = json.loads((folder / "results.json").read_text())
        shared = load_from_hub(str(folder))  # a local folder here; "ORG/name" downloads (or reads the cache)
    obs = np.zeros((1, 4), dtype=np.float32)
    assert np.array_equal(shared.predict(obs)[0], model.predict(obs)[0])
    print(
        f"PGPE after {model.num_timesteps} steps: packaged return {results['mean_reward']:.1f}; reloaded, same actions"
    )
    return float(results["mean_reward"])


if __name__ == "__main__":
    main()
