"""Bounded resources on load (issue 12, section 3): each test crafts a small file that blew up memory or time, or
raised a raw error, on the loader before the caps, and shows it refused with a ValueError that names the entry."""

from __future__ import annotations

import io
import json
import sys
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.utils import LinearSchedule

from sb3_policysearch import CEM, TRPO
from sb3_policysearch.common import checkpoint
from sb3_policysearch.common.checkpoint import CheckpointTooLargeError, load_checkpoint
from sb3_policysearch.common.safe_state import STATE_ENTRY, decode, encode
from tests.helpers import rewrite as _rewrite

MiB = 2**20


@pytest.fixture(scope="module")
def zips(tmp_path_factory) -> dict[str, Path]:
    """A TRPO zip (an optimizer entry, an MLP), a CEM zip (small, episodic) and a PPO zip written by SB3 itself."""
    folder = tmp_path_factory.mktemp("zips")
    TRPO("MlpPolicy", "CartPole-v1", n_steps=64, seed=0).save(folder / "trpo.zip")
    CEM("LinearPolicy", "Pendulum-v1", seed=0, n_envs=2).save(folder / "cem.zip")
    PPO("MlpPolicy", "CartPole-v1", n_steps=64, seed=0).save(folder / "ppo.zip")
    A2C("MlpPolicy", "CartPole-v1", n_steps=8, seed=0).save(folder / "a2c.zip")
    return {p.stem: p for p in folder.iterdir()}


def _json(path: Path, entry: str) -> dict:
    with zipfile.ZipFile(path) as archive:
        return json.loads(archive.read(entry))


def _with_entry(source: Path, target: Path, entry: str, document: dict | bytes) -> Path:
    raw = document if isinstance(document, bytes) else json.dumps(document).encode()
    _rewrite(source, target, {entry: raw})
    return target


def _bomb(source: Path, target: Path, entry: str, padding: int) -> Path:
    """``entry`` followed by ``padding`` bytes of JSON whitespace, deflated (about 1000:1)."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as out:
        for info in src.infolist():
            with out.open(info.filename, "w", force_zip64=True) as file:
                file.write(src.read(info.filename))
                if info.filename == entry:
                    for _ in range(padding // MiB):
                        file.write(b" " * MiB)
    return target


# ------------------------------------------------------------------------------------------------ entry sizes
@pytest.mark.parametrize("name, entry, algo", [("trpo", STATE_ENTRY, None), ("ppo", "data", "ppo")])
def test_zip_bomb_in_a_json_entry_is_refused_before_it_is_read(zips, tmp_path, name, entry, algo):
    # the current loader read the whole entry: a 530 KB file became 1.3 GB resident
    bomb = _bomb(zips[name], tmp_path / "bomb.zip", entry, 16 * MiB)
    assert bomb.stat().st_size < MiB
    with pytest.raises(CheckpointTooLargeError, match=rf"'{entry}' is \d+ bytes uncompressed.*max_entry_bytes="):
        load_checkpoint(bomb, algo=algo, max_entry_bytes=4 * MiB)
    # the override: the same (harmless) padding loads when the caller allows its size
    model = load_checkpoint(bomb, algo=algo, max_entry_bytes=64 * MiB)
    assert model.policy is not None


def test_a_lying_size_header_does_not_make_the_reader_read_more(zips, tmp_path):
    document = json.dumps(_json(zips["cem"], STATE_ENTRY)).encode() + b" " * (8 * MiB)
    with zipfile.ZipFile(zips["cem"]) as source, zipfile.ZipFile(tmp_path / "padded.zip", "w") as out:
        for info in source.infolist():
            if info.filename == STATE_ENTRY:
                out.writestr(STATE_ENTRY, document, compress_type=zipfile.ZIP_DEFLATED)
            else:
                out.writestr(info.filename, source.read(info.filename))
    raw = (tmp_path / "padded.zip").read_bytes()
    true_size = len(document).to_bytes(4, "little")
    assert raw.count(true_size) == 2  # the local header and the central directory
    (tmp_path / "lying.zip").write_bytes(raw.replace(true_size, (1024).to_bytes(4, "little")))
    with pytest.raises(ValueError, match=rf"entry '{STATE_ENTRY}' (cannot be read|is corrupted)"):
        load_checkpoint(tmp_path / "lying.zip", max_entry_bytes=MiB)


def test_weights_over_the_cap_are_refused_with_the_override_named(zips, monkeypatch):
    monkeypatch.setattr(checkpoint, "MAX_WEIGHTS_BYTES", 10_000)  # the module constant is the documented default
    with pytest.raises(CheckpointTooLargeError, match=r"'policy.pth' is \d+ bytes.*weights.*max_entry_bytes="):
        load_checkpoint(zips["trpo"])


# ----------------------------------------------------------------------------------- declared shapes vs weights
@pytest.fixture
def no_real_init(monkeypatch):
    """Count orthogonal initialisations of real (non-meta) tensors: SB3 runs one per layer it builds."""
    calls = []
    original = th.nn.init.orthogonal_

    def spy(tensor, *args, **kwargs):
        if not tensor.is_meta:
            calls.append(tuple(tensor.shape))
        return original(tensor, *args, **kwargs)

    monkeypatch.setattr(th.nn.init, "orthogonal_", spy)
    return calls


def test_declared_net_arch_is_compared_with_the_weights_before_building(zips, tmp_path, no_real_init):
    # the current loader built 2 x 8000 x 8000 layers (48 s, 1.5 GB) before comparing them with the weights
    document = _json(zips["trpo"], STATE_ENTRY)
    document["attributes"]["policy_kwargs"] = {"net_arch": [8000, 8000]}
    crafted = _with_entry(zips["trpo"], tmp_path / "net_arch.zip", STATE_ENTRY, document)
    with pytest.raises(
        ValueError, match=r"'action_net.weight' is \(2, 64\) in the weights entry 'policy.pth' and \(2, 8000\)"
    ):
        load_checkpoint(crafted)
    assert no_real_init == []
    document["attributes"]["policy_kwargs"] = {"net_arch": [1] * 100_000}  # a module per layer: not even on meta
    crafted = _with_entry(zips["trpo"], tmp_path / "layers.zip", STATE_ENTRY, document)
    with pytest.raises(ValueError, match=r"declare 100000 layers.*'policy.pth' holds only \d+ tensors"):
        load_checkpoint(crafted)


def test_declared_space_size_is_compared_with_the_weights_before_building(zips, tmp_path, no_real_init):
    # Discrete(1e10): the current loader asked the allocator for a 64 x 1e10 layer (a raw RuntimeError)
    document = _json(zips["trpo"], STATE_ENTRY)
    document["attributes"]["action_space"]["n"] = 10**10
    crafted = _with_entry(zips["trpo"], tmp_path / "discrete.zip", STATE_ENTRY, document)
    with pytest.raises(ValueError, match=r"'action_net\.(weight|bias)' is \(2.*in the weights entry 'policy.pth'"):
        load_checkpoint(crafted)
    data = _json(zips["ppo"], "data")  # the same in SB3's readable fields
    data["action_space"]["n"] = str(10**10)
    crafted = _with_entry(zips["ppo"], tmp_path / "sb3_discrete.zip", "data", data)
    with pytest.raises(ValueError, match=r"'action_net\.(weight|bias)' is \(2.*in the weights entry 'policy.pth'"):
        load_checkpoint(crafted, algo="ppo")
    data = _json(zips["ppo"], "data")
    data["observation_space"]["_shape"] = [10**6, 10**6]
    crafted = _with_entry(zips["ppo"], tmp_path / "sb3_box.zip", "data", data)
    with pytest.raises(ValueError, match=r"'observation_space' declares a space of 1000000000000 elements"):
        load_checkpoint(crafted, algo="ppo")
    assert no_real_init == []


def test_optimizer_state_with_shared_references_is_bounded(zips, tmp_path):
    # pickle's memo lets one list appear twice at every level; torch's Optimizer.load_state_dict copies it
    # recursively: 2**22 copies (16 s, 1.3 GB) on the current loader
    with zipfile.ZipFile(zips["trpo"]) as archive:
        state = th.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
    nested: list = [0.0]
    for _ in range(22):
        nested = [nested, nested]
    state["state"] = {0: {"step": th.tensor(1.0), "x": nested}}
    buffer = io.BytesIO()
    th.save(state, buffer)
    crafted = _with_entry(zips["trpo"], tmp_path / "shared.zip", "policy.optimizer.pth", buffer.getvalue())
    with pytest.raises(ValueError, match=r"'policy.optimizer.pth' holds containers nested deeper"):
        load_checkpoint(crafted)


def test_expanded_tensor_views_are_refused(zips, tmp_path):
    with zipfile.ZipFile(zips["trpo"]) as archive:
        weights = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    weights["log_std"] = th.zeros(1).expand(10**6)  # a million elements over one stored value
    buffer = io.BytesIO()
    th.save(weights, buffer)
    crafted = _with_entry(zips["trpo"], tmp_path / "expanded.zip", "policy.pth", buffer.getvalue())
    with pytest.raises(ValueError, match=r"'policy.pth' holds a tensor of shape \(1000000,\) whose data is not stored"):
        load_checkpoint(crafted)


# ------------------------------------------------------------------------------------------- nesting, resolver
@pytest.mark.parametrize("depth", [100_000, 700])
def test_json_nested_deeper_than_the_recursion_limit_is_a_value_error(zips, tmp_path, depth):
    # json.loads (100000 levels) and the decoder (700 levels) raised RecursionError on the current loader
    text = json.dumps(_json(zips["cem"], STATE_ENTRY))
    text = text.replace('"n_envs": 2', '"n_envs": ' + "[" * depth + "]" * depth, 1)
    crafted = _with_entry(zips["cem"], tmp_path / "deep.zip", STATE_ENTRY, text.encode())
    with pytest.raises(ValueError, match=rf"{STATE_ENTRY}.*nested"):
        load_checkpoint(crafted)


def test_the_class_resolver_imports_nothing(monkeypatch):
    """torch's module ``__getattr__`` imports submodules (``_dynamo``, ``onnx``...) when they are named: the resolver
    looks names up in the module's ``vars`` only."""
    lazy = types.ModuleType("torch.fake_lazy")
    imported = []

    def module_getattr(name: str):  # what torch/__init__.py does for its lazy submodules
        submodule = types.ModuleType(f"torch.fake_lazy.{name}")
        sys.modules[submodule.__name__] = submodule
        imported.append(name)
        return submodule

    lazy.__getattr__ = module_getattr  # type: ignore[method-assign]
    monkeypatch.setitem(sys.modules, "torch.fake_lazy", lazy)
    before = set(sys.modules)
    with pytest.raises(ValueError, match=r"not a class of torch\.fake_lazy"):
        decode({"__t__": "class", "name": "torch.fake_lazy:some_lazy_submodule.Class"})
    assert imported == [] and set(sys.modules) == before
    with pytest.raises(ValueError, match="not a class of torch"):
        decode({"__t__": "class", "name": "torch:_dynamo.OptimizedModule"})  # through torch's real __getattr__
    assert set(sys.modules) == before


# ------------------------------------------------------------------------------------------- malformed values
@pytest.mark.parametrize(
    "blob, message",
    [
        ({"__t__": "ndarray", "dtype": "<f8", "shape": [3], "data": "!!!!" * 8}, "not valid base64"),
        ({"__t__": "ndarray", "dtype": "<f8", "shape": [-1], "data": ""}, "non-negative ints"),
        ({"__t__": "ndarray", "dtype": "<f8", "shape": [10**9, 10**9], "data": "AAAA"}, "cannot hold"),
        ({"__t__": "ndarray", "dtype": "(1000000,)f8", "shape": [1], "data": ""}, "only numeric"),
        ({"__t__": "ndarray", "dtype": 3, "shape": [1], "data": ""}, "'dtype' is int"),
        ({"__t__": "ndarray", "shape": [1], "data": ""}, "no 'dtype' field"),
        ({"__t__": "ndarray", "dtype": "<f8", "shape": "12", "data": ""}, "'shape' is str"),
        ({"__t__": "Discrete", "n": "5", "start": 0}, "'n' is str"),
        ({"__t__": "Discrete", "n": -3, "start": 0}, "not a valid Discrete"),
        ({"__t__": "tuple", "items": 5}, "'items' is int"),
        ({"__t__": "dict", "items": [[1]]}, r"\[key, value\] pairs"),
        ({"__t__": "deque", "items": [], "maxlen": -1}, "maxlen"),
        ({"__t__": "generator", "bit_generator": "PCG64", "state": {"state": 1}}, "not a PCG64 state"),
        ({"__t__": "Dict", "spaces": [["a", 1]]}, "not an encoded space"),
    ],
)
def test_malformed_values_are_value_errors_that_name_the_value(blob, message):
    with pytest.raises(ValueError, match=message) as info:
        decode({"search": [blob]}, "state")
    assert "state['search'][0]" in str(info.value)


def _valid_document() -> dict:
    rng = np.random.default_rng(0)
    rng.normal()
    from collections import OrderedDict, deque

    from gymnasium import spaces

    value = {
        "mean": np.arange(6.0).reshape(2, 3),
        "count": np.int64(3),
        "rng": rng,
        "space": spaces.Dict({"a": spaces.Box(-1.0, 1.0, (2,)), "b": spaces.MultiDiscrete([2, 3])}),
        "history": deque([(1, 2.5), {"r": -1.0}], maxlen=4),
        "ordered": OrderedDict([(3, "x")]),
        "activation": th.nn.Tanh,
    }
    return json.loads(json.dumps(encode(value)))


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=6,
)


def _paths(node, prefix=()):
    yield prefix
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield from _paths(child, (*prefix, key))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_documents_give_value_errors_only(data):
    document = _valid_document()
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(list(_paths(document))[1:]))
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        if data.draw(st.booleans()) and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = data.draw(_JSON | st.sampled_from(["ndarray", "Box", "tuple", "<f8", "PCG64", -1]))
    try:
        decode(document, "fuzzed")
    except ValueError:
        pass


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_fuzzed_sb3_data_entries_give_value_errors_only(zips, tmp_path, data):
    document = _json(zips["ppo"], "data")
    key = data.draw(
        st.sampled_from(["observation_space", "action_space", "policy_class", "clip_range", "policy_kwargs"])
    )
    blob = document[key]
    field = data.draw(st.sampled_from(sorted(k for k in blob if k != ":serialized:") or [":type:"]))
    blob[field] = data.draw(_JSON | st.sampled_from(["[1 2]", "[-inf inf]", "10000000000", "[[0 0]]", "<class 'x.Y'>"]))
    crafted = _with_entry(zips["ppo"], tmp_path / "fuzzed.zip", "data", document)
    try:
        load_checkpoint(crafted, algo="ppo")
    except ValueError:
        pass


# ------------------------------------------------------------------------------- issue 12: second review's findings
class _CountingName(str):
    """A value's name that counts how often it is formatted into a path."""

    formatted = 0

    def __format__(self, spec: str) -> str:
        type(self).formatted += 1
        return super().__format__(spec)


def test_decoding_does_not_format_a_path_per_element():
    # the decoder built f"{where}[{i}]" for every list element: with an attribute named "A" * 2M and 2M zeros,
    # O(len(name) * len(list)) time (> 120 s from a 17 KB zip); now the path is formatted only to name an error
    _CountingName.formatted = 0
    assert decode({"A" * 1000: [0] * 1000}, _CountingName("attributes")) == {"A" * 1000: [0] * 1000}
    assert _CountingName.formatted == 0
    with pytest.raises(ValueError, match=r"^attributes\['ab'\]\[1\]\[0\]\.low has no 'dtype' field"):
        decode({"ab": [0, {"__t__": "tuple", "items": [{"__t__": "Box", "low": {}}]}]}, "attributes")


def _optimizer_state(path: Path) -> dict:
    """The Adam state of the zip's policy, with the state of parameter 0 as after a training step."""
    with zipfile.ZipFile(path) as archive:
        state = th.load(io.BytesIO(archive.read("policy.optimizer.pth")), weights_only=True)
        first = next(iter(th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True).values()))
    state["state"][0] = {"step": th.tensor(1.0), "exp_avg": th.zeros_like(first), "exp_avg_sq": th.zeros_like(first)}
    return state


def _with_optimizer_state(source: Path, target: Path, state: dict) -> Path:
    buffer = io.BytesIO()
    th.save(state, buffer)
    return _with_entry(source, target, "policy.optimizer.pth", buffer.getvalue())


def test_optimizer_state_that_is_not_one_is_refused(zips, tmp_path):
    # one uint8 tensor referenced N times in Adam's state: torch's load_state_dict cast each reference (116 KB zip,
    # 1.9 GiB, no error); a list, or a tensor shaped unlike its parameter, is not an optimizer's state
    state = _optimizer_state(zips["ppo"])
    state["state"][0]["junk"] = [th.zeros(1024, dtype=th.uint8)] * 10
    crafted = _with_optimizer_state(zips["ppo"], tmp_path / "junk.zip", state)
    with pytest.raises(ValueError, match=r"'policy.optimizer.pth': parameter 0's 'junk' is a list, not a tensor"):
        load_checkpoint(crafted, algo="ppo")
    state = _optimizer_state(zips["ppo"])
    state["state"][0]["exp_avg"] = th.zeros(1024, dtype=th.uint8)
    crafted = _with_optimizer_state(zips["ppo"], tmp_path / "shape.zip", state)
    with pytest.raises(ValueError, match=r"parameter 0's 'exp_avg' has shape \(1024,\)"):
        load_checkpoint(crafted, algo="ppo")


def test_optimizer_state_shared_references_count_against_the_weights_cap(zips, tmp_path):
    state = _optimizer_state(zips["ppo"])
    shared = state["state"][0]["exp_avg"]  # parameter-shaped: 2000 references are 2000 casts
    state["state"][0].update({f"x{i}": shared for i in range(2000)})
    crafted = _with_optimizer_state(zips["ppo"], tmp_path / "shared.zip", state)
    assert 2000 * shared.numel() * 4 > MiB > crafted.stat().st_size
    with pytest.raises(CheckpointTooLargeError, match=r"'policy.optimizer.pth' expands to \d+ bytes"):
        load_checkpoint(crafted, algo="ppo", max_entry_bytes=MiB)
    load_checkpoint(zips["ppo"], algo="ppo", max_entry_bytes=MiB)  # the honest file fits the same cap


def test_an_object_type_does_not_make_the_loader_import_its_module(monkeypatch):
    # "rl_zoo3.utils:SimpleLinearSchedule" in a file imported rl_zoo3 (240 modules); it is now rebuilt as SB3's
    # LinearSchedule, the same schedule, unless rl_zoo3 is already imported
    for name in [m for m in sys.modules if m == "rl_zoo3" or m.startswith("rl_zoo3.")]:
        monkeypatch.delitem(sys.modules, name)
    before = set(sys.modules)
    blob = {"__t__": "object", "type": "rl_zoo3.utils:SimpleLinearSchedule", "attributes": {"initial_value": 0.5}}
    schedule = decode(blob)
    assert set(sys.modules) == before
    assert isinstance(schedule, LinearSchedule)
    assert [schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([0.5, 0.25, 0.0], abs=1e-15)
    with pytest.raises(ValueError, match="one number 'initial_value'"):
        decode({**blob, "attributes": {"initial_value": "x"}})


@pytest.mark.parametrize("saved, algo", [("a2c", "ppo"), ("ppo", "a2c")])
def test_another_algorithms_sb3_zip_is_refused(zips, saved, algo):
    # an A2C zip loaded as PPO without a warning (A2C's RMSprop kept, PPO's clip_range invented)
    with pytest.raises(ValueError, match=rf"cannot be loaded as {algo.upper()}"):
        load_checkpoint(zips[saved], algo=algo)


def _moments(document: dict) -> dict:
    return document["attributes"]["obs_normalizer"]["attributes"]["moments"]["items"][0][1]["attributes"]


@pytest.mark.parametrize(
    "key, value", [("var", [-1.0, 1.0, 1.0]), ("var", [np.nan] * 3), ("mean", [np.nan] * 3), ("count", -1.0)]
)
def test_corrupted_running_statistics_are_refused(zips, tmp_path, key, value):
    # a NaN or negative variance loaded silently and made every action NaN
    document = _json(zips["cem"], STATE_ENTRY)
    _moments(document)[key] = encode(np.array(value))
    crafted = _with_entry(zips["cem"], tmp_path / "stats.zip", STATE_ENTRY, document)
    with pytest.raises(ValueError, match=rf"obs_normalizer.*_Moments's '{key}' holds .*running statistics are finite"):
        load_checkpoint(crafted)


def test_running_statistics_of_another_type_are_refused(zips, tmp_path):
    # a str clip loaded and raised TypeError in predict
    document = _json(zips["cem"], STATE_ENTRY)
    document["attributes"]["obs_normalizer"]["attributes"]["clip"] = "x"
    crafted = _with_entry(zips["cem"], tmp_path / "clip.zip", STATE_ENTRY, document)
    with pytest.raises(ValueError, match=r"obs_normalizer.*ObsNormalizer's 'clip' is str 'x', not a real number"):
        load_checkpoint(crafted)


def _with_weights(source: Path, target: Path, change) -> Path:
    with zipfile.ZipFile(source) as archive:
        weights = th.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    change(weights)
    buffer = io.BytesIO()
    th.save(weights, buffer)
    return _with_entry(source, target, "policy.pth", buffer.getvalue())


def test_non_finite_and_sparse_weights_are_refused(zips, tmp_path):
    name = next(iter(th.load(io.BytesIO(zipfile.ZipFile(zips["cem"]).read("policy.pth")), weights_only=True)))

    def nan(weights: dict) -> None:
        weights[name] = th.full_like(weights[name], float("nan"))

    def sparse(weights: dict) -> None:  # raised NotImplementedError (a sparse tensor has no strides)
        weights[name] = weights[name].to_sparse()

    with pytest.raises(ValueError, match=rf"'policy.pth': '{name}' holds non-finite values"):
        load_checkpoint(_with_weights(zips["cem"], tmp_path / "nan.zip", nan))
    with pytest.raises(ValueError, match=r"'policy.pth' holds a torch.sparse_coo tensor"):
        load_checkpoint(_with_weights(zips["cem"], tmp_path / "sparse.zip", sparse))


def test_log_paths_are_not_taken_from_the_file(zips, tmp_path):
    # tensorboard_log from the file made learn() write where the file said
    document = _json(zips["cem"], STATE_ENTRY)
    document["attributes"]["tensorboard_log"] = str(tmp_path / "chosen_by_the_file")
    crafted = _with_entry(zips["cem"], tmp_path / "tb.zip", STATE_ENTRY, document)
    assert load_checkpoint(crafted).tensorboard_log is None
    assert load_checkpoint(crafted, tensorboard_log=str(tmp_path / "mine")).tensorboard_log == str(tmp_path / "mine")


@pytest.mark.parametrize("dtype, count", [("float128", 4), ("float64", 1000)])
def test_space_fields_are_capped_in_bytes(zips, tmp_path, monkeypatch, dtype, count):
    # a 2**24-element float128 Box from SB3's printed fields cost 1.1 GB before the meta check
    monkeypatch.setattr(checkpoint, "MAX_SPACE_BYTES", 4000)  # 1000 float32 fit, 1000 float64 do not
    space = spaces.Box(-1.0, 1.0, shape=(count,), dtype=dtype)
    repr(space)
    document = _json(zips["ppo"], "data")
    document["observation_space"].update(
        {"dtype": dtype, "_shape": [count], "low": str(space.low), "high": str(space.high)}
    )
    document["observation_space"].update({"low_repr": space.low_repr, "high_repr": space.high_repr})
    crafted = _with_entry(zips["ppo"], tmp_path / "space.zip", "data", document)
    with pytest.raises(ValueError, match=rf"'observation_space'.*{'dtype float128' if count == 4 else '8 bytes'}"):
        load_checkpoint(crafted, algo="ppo")
