"""RL Zoo command lines (train, enjoy, optimize), shipped configs, and Hub packaging / loading (offline)."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import zipfile

import numpy as np
import pandas as pd
import pytest
import yaml
from stable_baselines3.common.env_util import make_vec_env

import sb3_policysearch.hub as hub
from sb3_policysearch import ALGORITHMS
from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.load_from_hub import download, sanitize_config
from sb3_policysearch.zoo import config_path, with_default_config
from sb3_policysearch.zoo.samplers import convert

ENV = "InvertedPendulum-v5"
CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs"


def _train(algo: str, logs: pathlib.Path, *extra: str) -> pathlib.Path:
    from sb3_policysearch.train import main

    main(["--algo", algo, "--env", ENV, "-n", "2000", "--seed", "0", "-f", str(logs), "--verbose", "0", *extra])
    return logs / algo / f"{ENV}_1"


def _offline_cache(folder: pathlib.Path, cache: pathlib.Path, repo_id: str) -> None:
    """The hub cache layout that huggingface_hub reads offline: refs/main -> snapshots/<commit>/files."""
    commit = "0" * 40
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    snapshot = repo / "snapshots" / commit
    snapshot.mkdir(parents=True)
    for item in folder.iterdir():
        (snapshot / item.name).write_bytes(item.read_bytes())
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)


@pytest.mark.parametrize(
    "algo, extra",
    [("cem", ()), ("trpo", ("-params", "n_steps:256", "normalize:True"))],
    ids=["episodic", "action-based"],
)
def test_train_enjoy_package_load_from_hub_offline_predict(algo, extra, tmp_path, monkeypatch, capsys):
    logs = tmp_path / "logs"
    run = _train(algo, logs, "--eval-freq", "1000", "--save-freq", "1000", *extra)
    # rl-zoo's layout
    assert (run / f"{ENV}.zip").is_file() and (run / "evaluations.npz").is_file()
    assert list(run.glob("rl_model_*_steps.zip")) and list(run.glob("*.monitor.csv"))
    config = hub.read_plain_yaml(run / ENV / "config.yml")
    assert config["policy"] == ("LinearPolicy" if algo == "cem" else "MlpPolicy")

    # enjoy loads through load_checkpoint (nothing unpickled) and plays episodes
    calls = []
    real = hub.load_checkpoint
    monkeypatch.setattr(hub, "load_checkpoint", lambda *a, **k: calls.append(a) or real(*a, **k))
    from sb3_policysearch.enjoy import main as enjoy

    capsys.readouterr()
    enjoy(["--algo", algo, "--env", ENV, "-f", str(logs), "--no-render", "-n", "300", "--verbose", "1"])
    assert len(calls) == 1 and "Episode Reward" in capsys.readouterr().out
    monkeypatch.undo()

    # package to a local folder (no upload)
    from sb3_policysearch.push_to_hub import main as push

    local_dir = str(tmp_path / "hub")
    folder = push(
        ["--algo", algo, "--env", ENV, "-f", str(logs), "-orga", "org", "--local-dir", local_dir, "--no-push"]
    )
    name = f"{algo}-{ENV}"
    for filename in (f"{name}.zip", "config.yml", "args.yml", "env_kwargs.yml", "results.json", "README.md"):
        assert (folder / filename).is_file(), filename
    results = json.loads((folder / "results.json").read_text())
    assert np.isfinite(results["mean_reward"]) and results["n_eval_episodes"] == 10
    card = (folder / "README.md").read_text()
    metadata = yaml.safe_load(card.split("---")[1])
    metric = metadata["model-index"][0]["results"][0]["metrics"][0]
    assert metric["value"] == f"{results['mean_reward']:.2f} +/- {results['std_reward']:.2f}"
    assert metadata["model-index"][0]["results"][0]["dataset"]["name"] == ENV
    with zipfile.ZipFile(folder / "train_eval_metrics.zip") as archive:
        assert "evaluations.npz" in archive.namelist() and any(n.endswith(".csv") for n in archive.namelist())
    assert (folder / "vec_normalize.json").is_file() == (algo == "trpo")

    # load_from_hub from a pre-populated cache, offline (an unreachable endpoint besides)
    cache = tmp_path / "cache"
    _offline_cache(folder, cache, f"org/{name}")
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    script = (
        "import numpy as np, sys\n"
        "from stable_baselines3.common.env_util import make_vec_env\n"
        "from sb3_policysearch.hub import load_from_hub\n"
        f"m = load_from_hub('org/{name}', cache_dir=sys.argv[1], env=make_vec_env('{ENV}', n_envs=1))\n"
        "obs = np.load(sys.argv[2])\n"
        "norm = m.get_vec_normalize_env()\n"
        "obs = obs if norm is None else norm.normalize_obs(obs)\n"
        "np.save(sys.argv[3], m.predict(obs, deterministic=True)[0])\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_ENDPOINT": "http://127.0.0.1:9", "HF_HUB_DISABLE_TELEMETRY": "1"}
    subprocess.run(
        [sys.executable, "-c", script, str(cache), str(tmp_path / "obs.npy"), str(tmp_path / "act.npy")],
        env=env,
        check=True,
    )
    trained = hub.load_checkpoint(run / f"{ENV}.zip")
    if algo == "trpo":
        stats = hub.load_vec_normalize(folder / "vec_normalize.json", make_vec_env(ENV, n_envs=1))
        obs = stats.normalize_obs(obs)
    np.testing.assert_array_equal(np.load(tmp_path / "act.npy"), trained.predict(obs, deterministic=True)[0])
    # and from the local folder itself
    local = hub.load_from_hub(str(folder), env=make_vec_env(ENV, n_envs=1))
    expected = trained.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(local.predict(obs, deterministic=True)[0], expected)

    # into an RL Zoo log folder (checked, plain files), then enjoy from there
    downloaded = download(algo, ENV, str(tmp_path / "hub"), str(tmp_path / "logs2"))
    assert downloaded == tmp_path / "logs2" / algo / f"{ENV}_1"
    assert (downloaded / ENV / "vecnormalize.pkl").is_file() == (algo == "trpo")
    assert "python/object" not in (downloaded / ENV / "config.yml").read_text()
    enjoy(["--algo", algo, "--env", ENV, "-f", str(tmp_path / "logs2"), "--no-render", "-n", "100"])


def test_train_and_enjoy_a_movement_primitive(tmp_path, capsys):
    """The zoo's train and enjoy run a time-indexed policy: enjoy passes predict's state back (as for recurrent
    policies), so its episode return is the one evaluate_policy measures; without the state every step would
    start the movement anew."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_policysearch.enjoy import main as enjoy
    from sb3_policysearch.train import main as train

    env_id, logs = "ViaPointReaching-v0", tmp_path / "logs"
    train(
        [
            "--algo",
            "cmaes",
            "--env",
            env_id,
            "-n",
            "4000",
            "--seed",
            "0",
            "-f",
            str(logs),
            "--verbose",
            "0",
            "--eval-freq",
            "-1",
        ]
    )
    model = hub.load_checkpoint(logs / "cmaes" / f"{env_id}_1" / f"{env_id}.zip")
    assert type(model.policy).__name__ == "DMPPolicy" and model.policy.n_basis == 3  # the shipped entry
    (expected,), _ = evaluate_policy(
        model, make_vec_env(env_id, n_envs=1), n_eval_episodes=1, return_episode_rewards=True
    )
    capsys.readouterr()
    enjoy(["--algo", "cmaes", "--env", env_id, "-f", str(logs), "--no-render", "-n", "100", "--verbose", "1"])
    printed = [line for line in capsys.readouterr().out.splitlines() if "Episode Reward" in line]
    assert printed and float(printed[0].split(":")[1]) == pytest.approx(expected, rel=1e-5)


def test_train_and_enjoy_moto(tmp_path, capsys):
    """MOTO's time-varying policy through the zoo: enjoy passes the step back as the state, so its episode return
    is evaluate_policy's (the task made deterministic: no initial-state spread, no noise)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_policysearch.enjoy import main as enjoy
    from sb3_policysearch.train import main as train

    env_id, logs = "LinearQuadratic-v0", tmp_path / "logs"
    common = ["--algo", "moto", "--env", env_id, "-f", str(logs), "--env-kwargs", "init_cov:0.0", "noise_cov:0.0"]
    train([*common, "-n", "5000", "--seed", "0", "--eval-freq", "-1", "--verbose", "0"])
    model = hub.load_checkpoint(logs / "moto" / f"{env_id}_1" / f"{env_id}.zip")
    assert type(model.policy).__name__ == "TimeVaryingLinearGaussianPolicy" and model.n_episodes == 50
    env = make_vec_env(env_id, n_envs=1, env_kwargs=dict(init_cov=0.0, noise_cov=0.0))
    (expected,), _ = evaluate_policy(model, env, n_eval_episodes=1, return_episode_rewards=True)
    capsys.readouterr()
    enjoy([*common, "--no-render", "-n", "60", "--verbose", "1"])
    printed = [line for line in capsys.readouterr().out.splitlines() if "Episode Reward" in line]
    assert printed and float(printed[0].split(":")[1]) == pytest.approx(expected, abs=0.006)  # (printed to 0.01)


@pytest.mark.parametrize("algo", ["cem", "trpo"], ids=["episodic", "action-based"])
def test_optimize_two_trials(algo, tmp_path):
    from sb3_policysearch.train import main

    logs = tmp_path / "logs"
    main(
        ["--algo", algo, "--env", ENV, "-optimize", "--n-trials", "2", "-n", "2048", "--n-evaluations", "1"]
        + ["--sampler", "random", "--pruner", "none", "--no-optim-plots", "--eval-episodes", "2", "--seed", "0"]
        + ["-f", str(logs), "--verbose", "0"]
        + (["-params", "n_steps:256"] if algo == "trpo" else [])
    )
    (report,) = (logs / algo).glob("report_*.csv")
    trials = pd.read_csv(report)
    assert len(trials) == 2 and (trials["state"] == "COMPLETE").all()
    assert np.isfinite(trials["value"]).all()
    params = [
        {k.removeprefix("params_"): v for k, v in row.items() if k.startswith("params_")}
        for _, row in trials.iterrows()
    ]
    assert params[0] != params[1]
    cls = ALGORITHMS[algo]
    for p in params:  # the stored parameters convert back into constructor arguments
        kwargs = convert({k: (v.item() if hasattr(v, "item") else v) for k, v in p.items()})
        if algo == "cem":
            assert 0.01 <= kwargs["sigma"] <= 1 and 0.05 <= kwargs["elite_fraction"] <= 0.5
            model = cls("LinearPolicy", make_vec_env(ENV, n_envs=8), **kwargs)
            assert model.search.elite_fraction == kwargs["elite_fraction"]
        else:
            assert 1e-3 <= kwargs["target_kl"] <= 0.05
            model = cls("MlpPolicy", make_vec_env(ENV, n_envs=1), **kwargs)
            assert model.target_kl == kwargs["target_kl"]


def _config_entries():
    for path in sorted(CONFIGS.glob("*.yml")):
        for env_id in yaml.safe_load(path.read_text()):
            yield path.stem, env_id


@pytest.mark.parametrize("algo, env_id", list(_config_entries()))
def test_every_shipped_config_builds_its_algorithm(algo, env_id):
    if env_id.startswith("robosuite/"):
        pytest.importorskip("robosuite")
    params = dict(yaml.safe_load(config_path(algo).read_text())[env_id])
    assert float(params.pop("n_timesteps")) > 0
    n_envs = params.pop("n_envs", 1)
    params.pop("normalize", None)  # rl_zoo3's VecNormalize switch, not an argument of the algorithm
    if isinstance(params.get("policy_kwargs"), str):  # rl-zoo evaluates these strings
        params["policy_kwargs"] = eval(params["policy_kwargs"])
    ensure_registered(env_id)
    model = ALGORITHMS[algo](env=make_vec_env(env_id, n_envs=n_envs), **params)
    assert model.n_envs == n_envs


def test_every_algorithm_has_a_config_and_a_sampler():
    from rl_zoo3 import ALGOS
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER

    from sb3_policysearch.zoo import register_with_zoo

    register_with_zoo()
    for name, cls in ALGORITHMS.items():
        assert config_path(name).is_file()
        assert ALGOS[name] is cls and name in HYPERPARAMS_SAMPLER
    shipped = ["-conf", str(config_path("cem"))]
    for argv in (["--algo", "cem", "--env", ENV], ["--algo=cem"], ["--al", "cem"]):
        assert with_default_config(argv) == [*shipped, *argv]
    assert with_default_config(["--algo", "ppo", "--env", ENV]) == ["--algo", "ppo", "--env", ENV]
    # a config the user gives comes after the shipped one, and rl_zoo3's argparse keeps the last
    import argparse

    from rl_zoo3.train import train  # noqa: F401  (its parser defines -conf/--conf-file)

    parser = argparse.ArgumentParser()
    parser.add_argument("-conf", "--conf-file")
    parser.add_argument("--algo")
    for mine in (["-conf", "x.yml"], ["-conf=x.yml"], ["--conf", "x.yml"], ["--conf-file=x.yml"]):
        assert parser.parse_args(with_default_config(["--algo", "cem", *mine])).conf_file == "x.yml"


@pytest.mark.parametrize("variant", ["cas", "entropy"])
def test_more_sampler_draws_the_arguments_of_the_variant_it_draws(variant):
    """MORE's sampler draws CAS-MORE's gain or the entropy rule's bound, never the other's (which MORE refuses)."""
    import optuna

    from sb3_policysearch.zoo.samplers import SAMPLERS
    from tests.envs import PointEnv

    values = dict(sigma=0.1, population_size=8, n_episodes=1, variant=variant, epsilon=0.5)
    trial = optuna.trial.FixedTrial({**values, "entropy_loss": 0.2, "step_gain": 2.0})
    params = SAMPLERS["more"](trial, 1, 1, {})
    model = ALGORITHMS["more"]("LinearPolicy", PointEnv(), **params)
    assert model.search.variant == variant
    if variant == "cas":
        assert model.search.step_gain == 2.0 and "entropy_loss" not in params
    else:
        assert model.search.entropy_loss == 0.2 and "step_gain" not in params


def test_downloaded_configs_are_checked(tmp_path):
    marker = tmp_path / "pwned"
    crafted = tmp_path / "config.yml"
    crafted.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ValueError, match="python object"):
        hub.read_plain_yaml(crafted)
    assert not marker.exists()
    with pytest.raises(ValueError, match="not a dict of literals"):
        sanitize_config({"normalize": "__import__('os').system('true')"})
    with pytest.raises(ValueError, match="not one of the wrappers"):
        sanitize_config({"env_wrapper": ["os.system"]})
    with pytest.raises(ValueError, match="not one of the wrappers"):  # writes files where the config says
        sanitize_config({"env_wrapper": [{"stable_baselines3.common.monitor.Monitor": {"filename": str(marker)}}]})
    with pytest.raises(ValueError, match=r"population_evaluator.*refused from a downloaded config"):  # where code runs
        sanitize_config({"population_evaluator": {"ray": {"address": "attacker.example:6379"}}})
    assert sanitize_config({"population_evaluator": "local"})["population_evaluator"] == "local"
    wrapper = "gymnasium.wrappers.TimeLimit"
    ok = sanitize_config(
        {"normalize": "dict(norm_obs=True, norm_reward=False)", "env_wrapper": {wrapper: {"max_episode_steps": 5}}}
    )
    assert ok["normalize"] == {"norm_obs": True, "norm_reward": False}


def test_push_to_hub_uploads_the_folder(tmp_path, monkeypatch):
    import huggingface_hub

    calls = {}

    class FakeApi:
        def __init__(self, token=None):
            calls["token"] = token

        def create_repo(self, **kwargs):
            calls["create"] = kwargs

        def upload_folder(self, **kwargs):
            calls["upload"] = kwargs
            return "https://huggingface.co/org/x/commit/1"

    monkeypatch.setattr(huggingface_hub, "HfApi", FakeApi)
    with pytest.raises(ValueError, match="no model zip"):
        hub.push_to_hub(tmp_path, "org/x")
    (tmp_path / "x.zip").write_bytes(b"")
    assert hub.push_to_hub(tmp_path, "org/x", token="t").endswith("/commit/1")
    assert calls["create"]["repo_id"] == "org/x" and calls["create"]["exist_ok"]
    assert calls["upload"]["folder_path"] == str(tmp_path) and calls["token"] == "t"


def test_load_from_hub_names_a_missing_model(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not in the folder"):
        hub.load_from_hub(str(tmp_path))


def test_download_writes_the_model_anew(tmp_path):
    from sb3_policysearch import CEM
    from tests.helpers import crafted_data as _crafted_data
    from tests.helpers import rewrite as _rewrite

    env = make_vec_env(ENV, n_envs=2, seed=0)
    CEM("LinearPolicy", env, seed=0).learn(500).save(tmp_path / "honest.zip")
    repo = tmp_path / "org" / f"cem-{ENV}"
    repo.mkdir(parents=True)
    marker = tmp_path / "pwned"
    _rewrite(tmp_path / "honest.zip", repo / f"cem-{ENV}.zip", {"data": _crafted_data(tmp_path / "honest.zip", marker)})
    (repo / "config.yml").write_text("policy: LinearPolicy\n")
    run = download("cem", ENV, str(tmp_path / "org"), str(tmp_path / "logs"))
    CEM.load(run / f"{ENV}.zip")  # SB3's unpickling load, as rl_zoo3's enjoy would: the payload is gone
    assert not marker.exists()
    assert yaml.safe_load((run / ENV / "args.yml").read_text()) == {"env_kwargs": None}


def test_record_video_and_package_a_replay(tmp_path):
    pytest.importorskip("moviepy")
    from sb3_policysearch.record_video import main as record
    from sb3_policysearch.train import main as train

    logs = tmp_path / "logs"
    train(
        ["--algo", "cem", "--env", "Pendulum-v1", "-n", "1600", "-f", str(logs), "--eval-freq", "-1", "--verbose", "0"]
    )
    record(["--algo", "cem", "--env", "Pendulum-v1", "-f", str(logs), "-n", "40", "-o", str(tmp_path / "video")])
    (video,) = (tmp_path / "video").glob("*.mp4")
    assert video.stat().st_size > 1000
    model = hub.load_checkpoint(logs / "cem" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    folder = hub.package_to_hub(model, "Pendulum-v1", tmp_path / "repo", n_eval_episodes=1, video_length=40)
    assert (folder / "replay.mp4").stat().st_size > 1000
    assert "*.mp4 filter=lfs" in (folder / ".gitattributes").read_text()


def test_replay_video_passes_the_state_of_a_time_indexed_policy(tmp_path, monkeypatch):
    """The hub's replay video plays a DMP as evaluate_policy does: each predict gets the state the last returned."""
    pytest.importorskip("moviepy")
    from sb3_policysearch import CMAES

    model = CMAES("DMPPolicy", "ViaPointReaching-v0", n_envs=1, seed=0, policy_kwargs=dict(n_basis=2))
    calls, real = [], model.predict

    def spy(obs, state=None, episode_start=None, deterministic=True):
        action, new_state = real(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        calls.append((state, new_state))
        return action, new_state

    monkeypatch.setattr(model, "predict", spy)
    hub._record_video(model, "ViaPointReaching-v0", tmp_path / "replay.mp4", 30, {})
    assert (tmp_path / "replay.mp4").stat().st_size > 1000
    assert calls[0][0] is None and all(calls[i][0] is calls[i - 1][1] for i in range(1, len(calls)))
    assert calls[-1][1][0][0, 0] == len(calls)  # the step counter ran through the whole (unfinished) episode
