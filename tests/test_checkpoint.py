"""Pickle-free checkpoints: the JSON codec, load_checkpoint against SB3's load, and crafted zips."""

from __future__ import annotations

import collections
import io
import json
import zipfile

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_policysearch import ALGORITHMS, MORE, REPS, EpisodicAlgorithm
from sb3_policysearch.common.safe_state import STATE_ENTRY, decode, encode
from sb3_policysearch.hub import UnsafeCheckpointError, load_checkpoint
from tests.helpers import Payload as _Payload
from tests.helpers import crafted_data as _crafted_data
from tests.helpers import fetch_env
from tests.helpers import rewrite as _rewrite

ACTION_BASED_KWARGS = {"trpo": {"n_steps": 64}, "nac": {"n_steps": 64}, "moto": {"n_episodes": 4}}


def _train(name: str, seed: int = 0):
    cls = ALGORITHMS[name]
    episodic = issubclass(cls, EpisodicAlgorithm)
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=seed)
    policy = "LinearPolicy" if episodic else "TimeVaryingLinearGaussianPolicy" if name == "moto" else "MlpPolicy"
    model = cls(policy, env, seed=seed, **ACTION_BASED_KWARGS.get(name, {}))
    return model.learn(300)


def _flat(model) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_algorithm_loads_pickle_free_and_continues_as_sb3_load(name, tmp_path):
    model = _train(name)
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    assert document["algorithm"] == name and document["unencoded"] == {}
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    loaded = load_checkpoint(path, env=make_vec_env("Pendulum-v1", n_envs=2, seed=1))
    assert type(loaded) is type(model) and loaded.num_timesteps == model.num_timesteps
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    th.testing.assert_close(_flat(loaded), _flat(model), rtol=0, atol=0)
    # training continues exactly as after SB3's own (unpickling) load
    loaded.learn(300, reset_num_timesteps=False)
    after_ours = _flat(loaded)
    reference = type(model).load(path, env=make_vec_env("Pendulum-v1", n_envs=2, seed=1))
    reference.learn(300, reset_num_timesteps=False)
    th.testing.assert_close(after_ours, _flat(reference), rtol=0, atol=0)
    assert not th.equal(after_ours, _flat(model))  # the continuation did update


def test_contextual_search_round_trip(tmp_path):
    model = REPS("GoalErrorPolicy", fetch_env(2), seed=0, context="desired_goal", population_size=6, sigma=0.5)
    model.learn(600)
    model.save(tmp_path / "creps")
    loaded = load_checkpoint(tmp_path / "creps.zip")
    assert isinstance(loaded, REPS) and loaded.context == "desired_goal"
    obs = model.env.reset()
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    for key, value in model.search.state_dict().items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(loaded.search.state_dict()[key], value)


@pytest.mark.parametrize(
    "value",
    [
        np.array([[1.5, np.nan], [np.inf, -0.0]]),
        np.arange(6, dtype=np.int16).reshape(3, 2),
        np.array([True, False]),
        np.float32(2.5),
        (1, "a", None, (2.0,)),
        {None: np.zeros(2), 3: "x", "__t__": 1},
        collections.deque([{"r": 1.0, "l": 3}], maxlen=5),
        spaces.Dict({"a": spaces.Box(-1, np.array([1.0, 2.0]), dtype=np.float64), "b": spaces.Discrete(4, start=1)}),
        spaces.Tuple((spaces.MultiDiscrete([3, 2]), spaces.MultiBinary(3))),
        th.nn.Tanh,
    ],
)
def test_codec_round_trips_exactly(value):
    back = decode(json.loads(json.dumps(encode(value))))
    assert type(back) is type(value)
    if isinstance(value, np.ndarray):
        assert back.dtype == value.dtype
        np.testing.assert_array_equal(back, value)
    elif isinstance(value, dict):
        assert back.keys() == value.keys()
        np.testing.assert_array_equal(back[None], value[None])
    elif isinstance(value, collections.deque):
        assert back == value and back.maxlen == 5
    else:
        assert back == value


def test_codec_generator_continues_the_same_stream():
    rng = np.random.default_rng(3)
    rng.normal(size=5)
    copy = decode(json.loads(json.dumps(encode(rng))))
    np.testing.assert_array_equal(copy.normal(size=10), rng.normal(size=10))


@pytest.mark.parametrize(
    "blob, message",
    [
        ({"__t__": "class", "name": "os:system"}, "outside"),
        ({"__t__": "class", "name": "torch:load"}, "not a class"),
        ({"__t__": "object", "type": "collections:OrderedDict", "attributes": {}}, "not one of the objects"),
        ({"__t__": "ndarray", "dtype": "|O", "shape": [1], "data": ""}, "only numeric"),
        ({"__t__": "generator", "bit_generator": "Evil", "state": {}}, "bit generator"),
        ({"__t__": "pickle"}, "unknown tag"),
    ],
)
def test_decode_refuses_what_a_checkpoint_may_not_hold(blob, message):
    with pytest.raises(ValueError, match=message):
        decode(blob)


def test_crafted_zip_runs_code_under_sb3_load_and_none_under_load_checkpoint(tmp_path):
    model = _train("cem")
    model.save(tmp_path / "honest.zip")
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.zip"
    _rewrite(tmp_path / "honest.zip", crafted, {"data": _crafted_data(tmp_path / "honest.zip", marker)})

    with pytest.raises(Exception):  # noqa: B017  (whatever fails after the payload ran)
        PPO.load(crafted)
    assert marker.exists(), "SB3's load unpickles the data entry"
    marker.unlink()

    loaded = load_checkpoint(crafted)  # the pickled entry is never read
    assert not marker.exists()
    obs = np.zeros((2, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])

    stripped = tmp_path / "stripped.zip"
    _rewrite(crafted, stripped, {}, drop=(STATE_ENTRY,))
    with pytest.raises(UnsafeCheckpointError, match=r"trust_remote_code=True.*") as info:
        load_checkpoint(stripped, algo="cem")
    assert "policy_class" in str(info.value) and not marker.exists()


def test_crafted_weights_are_refused(tmp_path):
    model = _train("pgpe")
    model.save(tmp_path / "honest.zip")
    marker = tmp_path / "pwned"
    buffer = io.BytesIO()
    th.save({"weight": _Payload(marker)}, buffer)
    _rewrite(tmp_path / "honest.zip", tmp_path / "crafted.zip", {"policy.pth": buffer.getvalue()})
    with pytest.raises(ValueError, match="not plain tensor files"):
        load_checkpoint(tmp_path / "crafted.zip")
    assert not marker.exists()


def test_state_entry_with_a_foreign_class_is_refused(tmp_path):
    model = _train("cem")
    model.save(tmp_path / "honest.zip")
    with zipfile.ZipFile(tmp_path / "honest.zip") as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    document["attributes"]["policy_class"] = {"__t__": "class", "name": "subprocess:Popen"}
    _rewrite(tmp_path / "honest.zip", tmp_path / "bad.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match="outside torch"):
        load_checkpoint(tmp_path / "bad.zip")


def test_bad_checkpoints_get_clear_errors(tmp_path):
    model = _train("cem")
    model.save(tmp_path / "cem.zip")
    with pytest.raises(ValueError, match=r"holds a CEM model.*cannot be loaded as MORE"):
        load_checkpoint(tmp_path / "cem.zip", algo=MORE)
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a zip file"):
        load_checkpoint(tmp_path / "junk.zip")
    _rewrite(tmp_path / "cem.zip", tmp_path / "corrupt.zip", {STATE_ENTRY: b"{truncated"})
    with pytest.raises(ValueError, match="corrupted"):
        load_checkpoint(tmp_path / "corrupt.zip")
    with pytest.raises(ValueError, match=r"[Ss]paces do not match"):
        load_checkpoint(tmp_path / "cem.zip", env=make_vec_env("MountainCarContinuous-v0", n_envs=2))


def test_unencodable_values_are_named_and_can_be_supplied(tmp_path):
    def goal(obs):
        return obs["desired_goal"]

    model = REPS("GoalErrorPolicy", fetch_env(2), seed=0, context=goal, population_size=4)
    model.save(tmp_path / "fn.zip")
    with pytest.raises(UnsafeCheckpointError, match=r"\['context'\].*custom_objects"):
        load_checkpoint(tmp_path / "fn.zip")
    loaded = load_checkpoint(tmp_path / "fn.zip", custom_objects={"context": goal})
    obs = model.env.reset()
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])


def test_sb3_checkpoints_of_other_algorithms_need_trust(tmp_path):
    """SB3's own PPO/A2C/SAC/TD3/DQN zips load pickle-free (tests/test_sb3_zips.py); any other SB3 algorithm's zip
    has no pickle-free form and needs trust."""
    from sb3_contrib import ARS

    ars = ARS("LinearPolicy", "Pendulum-v1", n_delta=2, seed=0)
    ars.save(tmp_path / "ars.zip")
    with pytest.raises(UnsafeCheckpointError, match="not saved by sb3_policysearch"):
        load_checkpoint(tmp_path / "ars.zip", algo=ARS)
    loaded = load_checkpoint(tmp_path / "ars.zip", algo=ARS, trust_remote_code=True)
    obs = np.zeros((1, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], ars.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    "blob, message",
    [
        ({"__t__": "class", "name": "sb3_policysearch.hub:shutil.rmtree"}, "not a class"),  # through a module
        ({"__t__": "class", "name": "torch.nn:ReLU"}, "re-export"),
        ({"__t__": "class", "name": "stable_baselines3.common.buffers:RolloutBuffer"}, "not a torch module"),
        ({"__t__": "class", "name": "torch.utils.model_dump.__main__:X"}, "not imported"),
        (
            {
                "__t__": "object",
                "type": "sb3_policysearch.common.normalization:ObsNormalizer",
                "attributes": {"normalize": 1},
            },
            "not a plain instance attribute",
        ),
    ],
)
def test_decode_imports_nothing_and_shadows_no_method(blob, message):
    import sys

    with pytest.raises(ValueError, match=message):
        decode(blob)
    assert "torch.utils.model_dump.__main__" not in sys.modules


def test_state_entry_cannot_replace_a_method(tmp_path):
    model = _train("cem")
    model.save(tmp_path / "honest.zip")
    with zipfile.ZipFile(tmp_path / "honest.zip") as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    document["attributes"]["set_random_seed"] = 1
    _rewrite(tmp_path / "honest.zip", tmp_path / "bad.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match="'set_random_seed', which is not an attribute"):
        load_checkpoint(tmp_path / "bad.zip", env=make_vec_env("Pendulum-v1", n_envs=2))


def test_types_are_kept_or_refused_never_converted():
    from collections import OrderedDict, defaultdict, namedtuple

    from sb3_policysearch.common.safe_state import UnencodableError

    ordered = OrderedDict([("b", np.ones(2)), ("a", 1)])
    back = decode(json.loads(json.dumps(encode(ordered))))
    assert type(back) is OrderedDict and list(back) == ["b", "a"]
    for value in (defaultdict(list), namedtuple("P", "x")(1), np.ma.masked_array([1.0], mask=[True])):
        with pytest.raises(UnencodableError):
            encode(value)
    assert decode(json.loads(json.dumps(encode([float("inf"), -float("inf")]), allow_nan=False))) == [
        float("inf"),
        -float("inf"),
    ]


@pytest.mark.parametrize(
    ("context", "message"),
    [
        ([10**9], r"must be indices in \[0, 3\)"),
        ({"a": 1}, "non-empty list of indices"),
        ("os.system", "not a key"),
        ({"__t__": "class", "name": "torch.nn.modules.container:ParameterList"}, "not a class"),
    ],
)
def test_crafted_context_entries_are_refused_at_load(tmp_path, context, message):
    env = make_vec_env("Pendulum-v1", n_envs=2)
    REPS("LinearPolicy", env, seed=0, context=[0, 2], population_size=4).save(tmp_path / "honest.zip")
    with zipfile.ZipFile(tmp_path / "honest.zip") as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    assert document["attributes"]["context"] == [0, 2]
    document["attributes"]["context"] = context
    _rewrite(tmp_path / "honest.zip", tmp_path / "bad.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match=message):
        load_checkpoint(tmp_path / "bad.zip", algo=REPS, env=env)
