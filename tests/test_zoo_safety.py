"""Issue 12: no command line of the package, nor a Hub function, runs code from (or blows up memory on) a file
unless the user passes the trust flag. Every test crafts the attack file, shows what it does where it is trusted,
and that the untrusted path refuses it with an error that names the file."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import pathlib
import pickle
import re
import shutil
import zipfile
from collections import OrderedDict

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import sb3_policysearch.hub as hub
from sb3_policysearch import CEM
from sb3_policysearch.common.safe_state import STATE_ENTRY
from sb3_policysearch.load_from_hub import download

ENV = "InvertedPendulum-v5"


class _Touch:
    """A pickle whose loading creates ``marker`` (stands for any code a file runs)."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def _payload_blob(marker: pathlib.Path) -> str:
    return base64.b64encode(pickle.dumps(_Touch(marker))).decode()


def _rewrite(source: pathlib.Path, target: pathlib.Path, replace: dict, drop: tuple = ()) -> None:
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for info in old.infolist():
            if info.filename not in drop:
                new.writestr(info.filename, replace.get(info.filename, old.read(info.filename)))


def _with_payload_in_data(source: pathlib.Path, target: pathlib.Path, marker: pathlib.Path, strip: bool) -> None:
    """``source`` with every pickled value of its ``data`` entry replaced by the payload (``strip``: with nothing
    else beside it, so that no pickle-free reader can rebuild it)."""
    with zipfile.ZipFile(source) as archive:
        data = json.loads(archive.read("data"))
    for key, value in list(data.items()):
        if isinstance(value, dict) and ":serialized:" in value:
            blob = {":serialized:": _payload_blob(marker)}
            data[key] = {":type:": value[":type:"], **blob} if strip else {**value, **blob}
    _rewrite(source, target, {"data": json.dumps(data).encode()})


def _run(main, argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        main(argv)
    return out.getvalue()


@pytest.fixture(scope="module")
def cem_run(tmp_path_factory):
    """A short CEM run trained by ``python -m sb3_policysearch.train -f logs/`` (trailing slash), its output."""
    from sb3_policysearch.train import main as train

    logs = tmp_path_factory.mktemp("zoo") / "logs"
    output = _run(
        train,
        [
            *("--algo", "cem", "--env", ENV, "-n", "1600", "--seed", "0", "-f", f"{logs}/", "--verbose", "0"),
            *("--eval-freq", "800", "--eval-episodes", "2"),
        ],
    )
    return logs, output


def _copy_run(cem_run, tmp_path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    logs = tmp_path / "logs"
    shutil.copytree(cem_run[0], logs)
    return logs, logs / "cem" / f"{ENV}_1" / ENV


def _enjoy(logs: pathlib.Path, algo: str = "cem", *extra: str) -> str:
    from sb3_policysearch.enjoy import main as enjoy

    return _run(enjoy, ["--algo", algo, "--env", ENV, "-f", str(logs), "--no-render", "-n", "50", *extra])


# ------------------------------------------------------------------ 2. models: enjoy / record_video / train -i
@pytest.fixture(scope="module")
def ppo_logs(tmp_path_factory):
    """An rl-zoo log folder with a PPO model written by SB3 itself (rl_zoo3's layout and config files)."""
    logs = tmp_path_factory.mktemp("ppo") / "logs"
    run = logs / "ppo" / f"{ENV}_1"
    (run / ENV).mkdir(parents=True)
    PPO("MlpPolicy", make_vec_env(ENV, n_envs=1), n_steps=64, seed=0).save(run / f"{ENV}.zip")
    (run / ENV / "config.yml").write_text(yaml.dump(OrderedDict([("policy", "MlpPolicy"), ("n_envs", 1)])))
    (run / ENV / "args.yml").write_text(yaml.dump(OrderedDict([("env", ENV), ("env_kwargs", None)])))
    return logs


@pytest.mark.parametrize("command", ["enjoy", "record_video"])
def test_rl_zoo_algorithm_zip_with_a_payload_is_refused_without_the_flag(command, ppo_logs, tmp_path):
    from sb3_policysearch.record_video import main as record

    logs = tmp_path / "logs"
    shutil.copytree(ppo_logs, logs)
    model = logs / "ppo" / f"{ENV}_1" / f"{ENV}.zip"
    honest = tmp_path / "honest.zip"
    shutil.copy(model, honest)
    marker = tmp_path / "pwned"
    _with_payload_in_data(honest, model, marker, strip=True)

    def play(*extra: str) -> None:
        if command == "enjoy":
            _enjoy(logs, "ppo", *extra)
        else:
            _run(record, ["--algo", "ppo", "--env", ENV, "-f", str(logs), "-n", "5", "-o", str(tmp_path / "v"), *extra])

    with pytest.raises(ValueError, match=r"trust.remote.code") as info:
        play()
    assert str(model) in str(info.value) and not marker.exists()
    with pytest.raises(Exception):  # noqa: B017  (SB3's load runs the payload, then fails on what it returned)
        play("--trust-remote-code")
    assert marker.exists(), "the crafted zip does carry a payload that SB3's load runs"

    if command == "enjoy":  # trusted, an honest SB3 checkpoint plays as before
        shutil.copy(honest, model)
        assert "Episode Reward" in _enjoy(logs, "ppo", "--trust-remote-code")


def test_train_continue_loads_pickle_free_and_refuses_pickles(cem_run, tmp_path):
    from sb3_policysearch.train import main as train

    logs, params = _copy_run(cem_run, tmp_path)
    honest = params.parent / f"{ENV}.zip"
    marker = tmp_path / "pwned"
    crafted = params.parent / "crafted.zip"  # the pickle-free state is there; data's pickles carry the payload
    _with_payload_in_data(honest, crafted, marker, strip=False)
    argv = ["--algo", "cem", "--env", ENV, "-n", "800", "-f", str(logs), "--eval-freq", "-1", "--verbose", "0"]
    output = _run(train, [*argv, "-i", str(crafted)])
    assert not marker.exists()
    continued = logs / "cem" / f"{ENV}_2" / f"{ENV}.zip"
    assert f"Saved the model to {continued}" in output and hub.load_checkpoint(continued).num_timesteps > 800

    stripped = params.parent / "stripped.zip"  # no pickle-free state: only SB3's (unpickling) load could read it
    _rewrite(crafted, stripped, {}, drop=(STATE_ENTRY,))
    with pytest.raises(hub.UnsafeCheckpointError, match="--trust-remote-code"):
        _run(train, [*argv, "-i", str(stripped)])
    assert not marker.exists()

    (params / "vecnormalize.pkl").write_bytes(pickle.dumps(_Touch(marker)))  # statistics beside -i, pickled
    with pytest.raises(hub.UnsafeCheckpointError, match=r"vecnormalize\.pkl"):
        _run(train, [*argv, "-i", str(honest)])
    (params / "vecnormalize.pkl").unlink()
    (params.parent / "replay_buffer.pkl").write_bytes(pickle.dumps(_Touch(marker)))
    with pytest.raises(hub.UnsafeCheckpointError, match=r"replay_buffer\.pkl"):
        _run(train, [*argv, "-i", str(honest)])
    assert not marker.exists()


# ----------------------------------------------------------------------- 2. a log folder's config and stats
@pytest.mark.parametrize(
    "file, text, error",
    [
        ("config.yml", "!!python/object/apply:os.system ['touch {marker}']\n", "python object"),
        ("args.yml", "env_kwargs: !!python/object/apply:os.system ['touch {marker}']\n", "python object"),
        (
            "config.yml",
            "policy: LinearPolicy\nnormalize: \"__import__('pathlib').Path('{marker}').touch()\"\n",
            "literals",
        ),
        (
            "config.yml",
            "policy: LinearPolicy\nnormalize: 'dict(norm_obs=True, **__import__(\"os\").environ)'\n",
            "literals",
        ),
        ("config.yml", "policy: LinearPolicy\nnormalize: true\n", "vecnormalize.pkl"),
        ("config.yml", "policy: LinearPolicy\nenv_wrapper: [{{os.system: null}}]\n", "not one of the wrappers"),
    ],
    ids=["yaml-tag", "args-yaml-tag", "normalize-string", "normalize-kwargs-splat", "pickled-stats", "wrapper"],
)
def test_enjoy_reads_a_log_folder_as_plain_data(file, text, error, cem_run, tmp_path):
    logs, params = _copy_run(cem_run, tmp_path)
    marker = tmp_path / "pwned"
    (params / file).write_text(text.format(marker=marker))
    (params / "vecnormalize.pkl").write_bytes(pickle.dumps(_Touch(marker)))
    with pytest.raises(ValueError, match=error) as info:
        _enjoy(logs)
    assert str(params) in str(info.value) and not marker.exists()


def test_enjoy_applies_the_json_statistics_and_refuses_garbage(cem_run, tmp_path):
    logs, params = _copy_run(cem_run, tmp_path)
    (params / "config.yml").write_text("policy: LinearPolicy\nnormalize: 'dict(norm_obs=True, norm_reward=False)'\n")
    stats = VecNormalize(make_vec_env(ENV, n_envs=1))
    hub.save_vec_normalize(stats, params / "vec_normalize.json")
    marker = tmp_path / "pwned"
    (params / "vecnormalize.pkl").write_bytes(pickle.dumps(_Touch(marker)))  # beside it, never read
    output = _enjoy(logs, "cem", "-n", "1000")
    assert not marker.exists()
    assert f"Loading running average from {params / 'vec_normalize.json'}" in output and "Episode Reward" in output
    stats.obs_rms.var = np.full(2, 1.0)  # a shape of another env
    hub.save_vec_normalize(stats, params / "vec_normalize.json")
    with pytest.raises(ValueError, match=r"vec_normalize.json: state.obs_rms.var has shape \(2,\)"):
        _enjoy(logs)


# ------------------------------------------------------------------------------ 5. vec_normalize.json checks
@pytest.mark.parametrize(
    "field, value, error",
    [
        ("mean", np.zeros(1), r"state.obs_rms.mean has shape \(1,\); the env's observations have shape \(4,\)"),
        ("var", np.full(4, -1.0), r"obs_rms.*var.* holds (variances <= 0|\[-1)"),
        ("var", np.full(4, np.nan), r"obs_rms.*var.* holds (non-finite values|\[nan)"),
        ("clip_obs", -5.0, r"state.clip_obs=-5.0 must be a finite number > 0"),
        ("epsilon", float("inf"), r"state.epsilon=inf must be a finite number > 0"),
        ("mean", np.array([1e6j, 0, 0, 0]), r"obs_rms.*mean.*complex128"),
        ("var", np.ones(4, dtype=np.uint64), r"state.obs_rms.var is not an array of real floats \(uint64\)"),
        ("norm_reward", "yes", r"state.norm_reward='yes' is not true/false"),
        ("epsilon", 1e308, r"state.epsilon=1e\+308 must be in \(0, 0.01\]"),  # would flatten every observation
    ],
)
def test_vec_normalize_json_is_checked_against_the_env(field, value, error, tmp_path):
    stats = VecNormalize(make_vec_env(ENV, n_envs=1))
    if field in ("mean", "var"):
        setattr(stats.obs_rms, field, value)
    else:
        setattr(stats, field, value)
    path = tmp_path / "vec_normalize.json"
    path.write_text(json.dumps(hub._vec_normalize_state(stats)))  # as a crafted file would hold it
    with pytest.raises(ValueError, match=error) as info:
        hub.load_vec_normalize(path, make_vec_env(ENV, n_envs=1))
    assert str(path) in str(info.value)


@pytest.fixture(scope="module")
def normalized_trpo():
    from sb3_policysearch import TRPO

    env = VecNormalize(make_vec_env(ENV, n_envs=1, seed=0))
    return TRPO("MlpPolicy", env, n_steps=64, seed=0).learn(64)


def test_package_to_hub_without_log_path_keeps_the_normalisation(normalized_trpo, tmp_path):
    model = normalized_trpo
    folder = hub.package_to_hub(model, ENV, tmp_path / "org" / f"trpo-{ENV}", n_eval_episodes=1)
    config = hub.read_plain_yaml(folder / "config.yml")
    assert config["normalize"] == {"norm_obs": True, "norm_reward": True}
    run = download("trpo", ENV, str(tmp_path / "org"), str(tmp_path / "logs"))
    assert hub.sanitize_config(hub.read_plain_yaml(run / ENV / "config.yml"))["normalize"]
    saved = hub.load_vec_normalize(run / ENV / "vec_normalize.json", make_vec_env(ENV, n_envs=1))
    np.testing.assert_array_equal(saved.obs_rms.mean, model.get_vec_normalize_env().obs_rms.mean)


# ---------------------------------------------------------------------------------------- 3. size bombs
@pytest.fixture(scope="module")
def honest_repo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("repo")
    CEM("LinearPolicy", make_vec_env(ENV, n_envs=2, seed=0), seed=0).save(folder / "model.zip")
    return folder / "model.zip"


def _repo(tmp_path: pathlib.Path, model: pathlib.Path, **files: bytes | str) -> str:
    repo = tmp_path / "org" / f"cem-{ENV}"
    repo.mkdir(parents=True)
    shutil.copy(model, repo / f"cem-{ENV}.zip")
    files.setdefault("config.yml", "policy: LinearPolicy\n")
    for name, content in files.items():
        path = repo / name.replace("_zip", ".zip")
        path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
    return str(tmp_path / "org")


BILLION_LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 10)}]\n" for i in range(8)
)


@pytest.mark.parametrize(
    "config, error",
    [
        (BILLION_LAUGHS, "expands to more than 100000 YAML nodes"),
        ("a: &a [*a]\npolicy: LinearPolicy\n", "recursive YAML alias"),
        ("policy: LinearPolicy\nframe_stack: 1000000000\n", r"frame_stack=1000000000 must be an integer in \[0, 64\]"),
        ("policy: LinearPolicy\nframe_stack: 1.0e+9\n", r"frame_stack=1000000000.0 must be an integer"),
        ("policy: LinearPolicy\nn_envs: -3\n", r"n_envs=-3 must be an integer in \[1, 4096\]"),
        ("policy: LinearPolicy\nn_timesteps: .nan\n", "n_timesteps=nan must be a finite number > 0"),
        ("policy: LinearPolicy\n# padding\n" + "#" * (1 << 20), "bytes; an rl-zoo YAML file is read up to"),
        ("[" * 5000 + "]" * 5000, "nested deeper than 64 levels"),
    ],
    ids=["billion-laughs", "recursive-alias", "frame-stack", "frame-stack-float", "n-envs", "nan", "size", "depth"],
)
def test_load_from_hub_refuses_yaml_bombs(config, error, honest_repo, tmp_path):
    organization = _repo(tmp_path, honest_repo, **{"config.yml": config})
    with pytest.raises(ValueError, match=error) as info:
        download("cem", ENV, organization, str(tmp_path / "logs"))
    assert "config.yml" in str(info.value)
    assert not (tmp_path / "logs" / "cem").exists() or not any((tmp_path / "logs" / "cem").iterdir())


HISTORY = "rl_zoo3.wrappers.HistoryWrapper"


@pytest.mark.parametrize(
    "config, error",
    [
        (
            f"env_wrapper:\n  - {HISTORY}:\n      horizon: 20000000\n",
            "horizon=20000000 must be an integer in \\[1, 64\\]",
        ),
        (
            "env_wrapper: [{gymnasium.wrappers.FrameStackObservation: {stack_size: 1000000000}}]\n",
            r"stack_size=1000000000 must be an integer in \[1, 64\]",
        ),
        (
            "vec_env_wrapper: [{stable_baselines3.common.vec_env.VecFrameStack: {n_stack: 1.0e+9}}]\n",
            r"n_stack=1000000000.0 must be an integer",
        ),
        (f"env_wrapper: [{{{HISTORY}: {{horizon: 2, env: 1}}}}]\n", "takes no argument 'env'"),
        (f"env_wrapper: [{{{HISTORY}: null, rl_zoo3.wrappers.FrameSkip: null}}]\n", "must map one wrapper name"),
        (f"env_wrapper: [[{HISTORY}]]\n", "nested list"),
        ("policy_kwargs: \"dict(net_arch=__import__('os').getpid())\"\n", "policy_kwargs .* is not a dict of literals"),
        ("replay_buffer_kwargs: \"__import__('os')\"\n", "replay_buffer_kwargs .* is not a dict of literals"),
        ("monitor_kwargs: [1]\n", r"monitor_kwargs=\[1\] must be a mapping"),
        ("n_timesteps: 1" + ":1" * 1000 + "\n", "holds a value that cannot be read at line 2 .*sexagesimal"),
    ],
    ids=[
        "history-horizon",
        "frame-stack-observation",
        "vec-frame-stack-float",
        "unknown-argument",
        "two-wrappers-one-item",
        "nested-list",
        "policy-kwargs-code",
        "replay-buffer-kwargs-code",
        "monitor-kwargs-list",
        "base-60",
    ],
)
def test_load_from_hub_checks_wrapper_arguments_and_evaluated_strings(config, error, honest_repo, tmp_path):
    organization = _repo(tmp_path, honest_repo, **{"config.yml": "policy: LinearPolicy\n" + config})
    with pytest.raises(ValueError, match=error) as info:
        download("cem", ENV, organization, str(tmp_path / "logs"))
    assert "config.yml" in str(info.value) and "python object" not in str(info.value)
    assert not (tmp_path / "logs" / "cem").exists() or not any((tmp_path / "logs" / "cem").iterdir())


def test_load_from_hub_writes_literal_strings_and_null_arguments_as_plain_data(honest_repo, tmp_path):
    config = (
        "policy: LinearPolicy\npolicy_kwargs: 'dict(net_arch=[], log_std_init=-1.5)'\n"
        "env_wrapper: [{gymnasium.wrappers.ClipAction: null},\n"
        "              {gymnasium.wrappers.TimeLimit: {max_episode_steps: 50}}]\n"
    )
    run = download("cem", ENV, _repo(tmp_path, honest_repo, **{"config.yml": config}), str(tmp_path / "logs"))
    written = yaml.safe_load((run / ENV / "config.yml").read_text())  # what rl_zoo3's train / enjoy read
    assert written["policy_kwargs"] == {"net_arch": [], "log_std_init": -1.5}  # a dict: nothing left to evaluate
    assert written["env_wrapper"] == [
        "gymnasium.wrappers.ClipAction",
        {"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 50}},
    ]
    assert "Episode Reward" in _enjoy(tmp_path / "logs")  # rl_zoo3 would call ClipAction(env, **None)


def test_enjoy_refuses_a_wrapper_argument_bomb_in_a_log_folder(cem_run, tmp_path):
    logs, params = _copy_run(cem_run, tmp_path)
    config = OrderedDict([("policy", "LinearPolicy"), ("env_wrapper", [{HISTORY: {"horizon": 10_000_000}}])])
    (params / "config.yml").write_text(yaml.dump(config))  # as rl_zoo3's train writes it
    with pytest.raises(ValueError, match="horizon=10000000 must be an integer") as info:
        _enjoy(logs)
    assert str(params) in str(info.value)


def test_enjoy_refuses_a_model_whose_spaces_do_not_fit_the_env(cem_run, tmp_path):
    logs, params = _copy_run(cem_run, tmp_path)
    (params / "config.yml").write_text("policy: LinearPolicy\nframe_stack: 2\n")  # 8 observations, the model takes 4
    with pytest.raises(ValueError, match=r"does not fit the env built from --env and .*observation space is Box"):
        _enjoy(logs)


def test_enjoy_refuses_a_frame_stack_bomb_in_a_log_folder(cem_run, tmp_path):
    logs, params = _copy_run(cem_run, tmp_path)
    (params / "config.yml").write_text("policy: LinearPolicy\nframe_stack: 1000000000\n")
    with pytest.raises(ValueError, match="frame_stack=1000000000"):
        _enjoy(logs)


def test_load_from_hub_refuses_a_metrics_member_that_understates_its_size(honest_repo, tmp_path):
    import struct

    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zipped:
        zipped.writestr("0.monitor.csv", b"0" * 100_000)
    raw = bytearray(archive.getvalue())
    struct.pack_into("<I", raw, 22, 10)  # the uncompressed size: in the local header and the central directory
    struct.pack_into("<I", raw, raw.rfind(b"PK\x01\x02") + 24, 10)
    organization = _repo(tmp_path, honest_repo, train_eval_metrics_zip=bytes(raw))
    with pytest.raises(ValueError, match=r"0\.monitor\.csv is corrupt or lies about its size") as info:
        download("cem", ENV, organization, str(tmp_path / "logs"))
    assert "train_eval_metrics.zip" in str(info.value)


def test_load_from_hub_checks_the_metrics_sizes_before_unpacking(honest_repo, tmp_path):
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
        with archive.open("0.monitor.csv", "w") as member:
            chunk = bytes(1 << 20)
            for _ in range(80):  # 80 MiB of zeros in a ~80 KB file
                member.write(chunk)
    assert len(bomb.getvalue()) < 1 << 20
    organization = _repo(tmp_path, honest_repo, train_eval_metrics_zip=bomb.getvalue())
    with pytest.raises(ValueError, match=r"train_eval_metrics.zip unpacks to 83886080 bytes \(0.monitor.csv"):
        download("cem", ENV, organization, str(tmp_path / "logs"))
    assert not list(tmp_path.glob("logs/**/*.csv"))


# ------------------------------------------------------------------------------------- 7. CLI rough edges
def _help(module: str, capsys) -> str:
    import importlib

    main = importlib.import_module(f"sb3_policysearch.{module}").main
    capsys.readouterr()
    with contextlib.suppress(SystemExit):
        main(["--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize("module", ["enjoy", "record_video", "train", "load_from_hub", "push_to_hub"])
def test_every_command_line_lists_the_trust_flag(module, capsys):
    output = _help(module, capsys)
    assert "--trust-remote-code" in output and "source you trust" in output.split("--trust-remote-code", 1)[1]
    if module == "train":  # rl_zoo3's own flags are all there too
        assert "--trained-agent" in output and "--log-folder" in output


def test_main_help_is_plain_text_with_help_per_flag(capsys):
    output = _help("__main__", capsys)
    assert "``" not in output and ":func:" not in output
    options = output.split("options:", 1)[1].splitlines()
    for flag in ("--algo", "--env", "--policy", "--steps", "--n-envs", "--seed", "--eval-episodes"):
        (at,) = [i for i, text in enumerate(options) if text.strip().startswith(flag)]
        described = len(options[at].split()) > 2 or options[at + 1].startswith(" " * 20)
        assert described, f"{flag} has no help"


def test_a_zoo_run_ends_with_the_model_and_its_evaluation(cem_run):
    logs, output = cem_run
    assert "//" not in output
    model = logs / "cem" / f"{ENV}_1" / f"{ENV}.zip"
    assert f"Saved the model to {model}\n" in output and model.is_file()
    assert re.search(r"Last evaluation at \d+ steps: mean return -?\d+\.\d+ \+/- \d+\.\d+ over 2 episodes", output)
    assert f"python -m sb3_policysearch.enjoy --algo cem --env {ENV} -f {logs} --exp-id 1" in output


def test_push_to_hub_no_push_writes_into_the_run_folder(cem_run, tmp_path, monkeypatch):
    from sb3_policysearch.push_to_hub import main as push

    logs, _ = _copy_run(cem_run, tmp_path)
    work = tmp_path / "checkout"
    work.mkdir()
    monkeypatch.chdir(work)
    folder = push(
        ["--algo", "cem", "--env", ENV, "-f", f"{logs}/", "-orga", "org", "--no-push", "--n-eval-episodes", "1"]
    )
    assert folder == logs / "cem" / f"{ENV}_1" / "hub" / f"cem-{ENV}" and (folder / f"cem-{ENV}.zip").is_file()
    assert not any(work.iterdir())
