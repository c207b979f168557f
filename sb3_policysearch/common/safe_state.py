"""Pickle-free checkpoints: the state of an algorithm as JSON, beside SB3's zip entries.

SB3's ``save`` writes a zip whose ``data`` entry stores every attribute that is not plain JSON (the spaces, the
policy class, numpy arrays, RNGs, the search state) as a cloudpickle blob, and ``load`` unpickles them: a crafted
zip runs arbitrary code under ``PPO.load``. The algorithms of this package write one more entry,
:data:`STATE_ENTRY`, holding the same attributes in a typed JSON encoding (:func:`encode`) that is decoded
(:func:`decode`) without importing or calling anything a file names, except

- classes from the modules of torch, Stable-Baselines3, Gymnasium's spaces and this package (policy classes,
  activation functions, optimizers, features extractors): a class, never called at decode time;
- the fixed list :data:`SAFE_OBJECT_TYPES` (schedules, running statistics), rebuilt from their attributes;
- numpy arrays of numeric dtypes, numpy bit generators, Gymnasium spaces.

Nothing is imported to decode: classes are looked up in modules already imported, by their own module and
qualified name, and must be torch modules, optimizers or spaces; attribute names may not shadow what a class
defines. Types are kept exactly (a ``defaultdict`` or a named tuple is not silently made a dict or a tuple: it
has no encoding). What cannot be encoded (a user's function or class) is listed in the entry's ``"unencoded"``
field, so that :func:`sb3_policysearch.common.checkpoint.load_checkpoint` can name it instead of guessing. The
weights stay in SB3's ``.pth`` entries, which SB3 itself reads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import base64
import collections
import importlib
import inspect
import sys
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SAFE_CLASS_MODULES",
    "STATE_ENTRY",
    "UnencodableError",
    "decode",
    "encode",
    "shadows_class_member",
]

#: name of the zip entry holding the JSON state
STATE_ENTRY = "sb3_policysearch.json"
FORMAT = "sb3_policysearch.checkpoint"
FORMAT_VERSION = 1
#: modules whose classes a checkpoint may name (as a value, e.g. ``policy_class`` or ``activation_fn``)
SAFE_CLASS_MODULES = ("torch", "stable_baselines3", "sb3_policysearch", "gymnasium.spaces")
#: objects rebuilt from their attribute dict (``cls.__new__`` + ``__dict__.update``): nothing is called
SAFE_OBJECT_TYPES = (
    "sb3_policysearch.common.normalization:ObsNormalizer",
    "sb3_policysearch.common.normalization:_Moments",
    "stable_baselines3.common.running_mean_std:RunningMeanStd",
    "stable_baselines3.common.utils:ConstantSchedule",
    "stable_baselines3.common.utils:FloatSchedule",
    "stable_baselines3.common.utils:LinearSchedule",
    "rl_zoo3.utils:SimpleLinearSchedule",
)
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
_TAG = "__t__"


class UnencodableError(TypeError):
    """A value has no pickle-free encoding (a function, an object of a user's class)."""


def _qualified(obj: type) -> str:
    return f"{obj.__module__}:{obj.__qualname__}"


def _safe_module(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in SAFE_CLASS_MODULES)


def _resolve(name: str) -> type:
    """The class ``module:qualname`` from an already imported module, by its own module and qualified name.

    Nothing is imported (importing a module runs it) and no re-export is followed: the class found must report
    exactly this module and qualified name, reached through classes only.
    """
    module_name, _, qualname = name.partition(":")
    module = sys.modules.get(module_name)
    if module is None:
        raise ValueError(
            f"the checkpoint names {name!r} from the module {module_name!r}, which is not imported; import it "
            "yourself if you trust it, or pass the value with custom_objects={...}"
        )
    obj: Any = module
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
        if not isinstance(obj, type):
            raise ValueError(f"the checkpoint names {name!r}, which is not a class of {module_name}")
    if obj.__module__ != module_name or obj.__qualname__ != qualname:
        raise ValueError(f"the checkpoint names {name!r}, which is a re-export of {_qualified(obj)}")
    return obj


def _import_class(name: str) -> type:
    """A class a checkpoint may hold as a value: from :data:`SAFE_CLASS_MODULES`, and a torch module (policies,
    activations, features extractors) or optimizer, so that what SB3 later instantiates is one of those."""
    import torch as th

    module = name.partition(":")[0]
    if not _safe_module(module):
        raise ValueError(
            f"the checkpoint names the class {name!r} from outside {', '.join(SAFE_CLASS_MODULES)}; "
            "pass it with custom_objects={...} if you trust it"
        )
    cls = _resolve(name)
    if not issubclass(cls, (th.nn.Module, th.optim.Optimizer, spaces.Space)):
        raise ValueError(f"the checkpoint names {name!r}, which is not a torch module, optimizer or space class")
    return cls


def _object_type(name: str) -> type:
    """One of :data:`SAFE_OBJECT_TYPES` (its module imported: the list is fixed, not read from the file)."""
    if name not in SAFE_OBJECT_TYPES:
        raise ValueError(f"the checkpoint names {name!r}, which is not one of the objects it may hold")
    importlib.import_module(name.partition(":")[0])
    return _resolve(name)


def shadows_class_member(owner: type, name: Any) -> bool:
    """Whether setting the instance attribute ``name`` would hide a method, property or class of ``owner`` (plain
    class-level defaults, e.g. a ``bool``, may be shadowed).

    :param owner: the class.
    :param name: the attribute name read from a file.
    :return: True when it is not a plain identifier or names a callable or descriptor of the class.
    """
    if not (isinstance(name, str) and name.isidentifier()) or name.startswith("__"):
        return True
    try:
        member = inspect.getattr_static(owner, name)
    except AttributeError:
        return False
    return callable(member) or hasattr(member, "__get__")


def _check_attribute_names(owner: type, names: Any, where: str) -> None:
    """Attribute names read from a file may not shadow what the class defines (methods, properties)."""
    for attribute in names:
        if shadows_class_member(owner, attribute):
            raise ValueError(f"the checkpoint sets {attribute!r} on {where}, which is not a plain instance attribute")


def _encode_array(value: np.ndarray) -> dict[str, Any]:
    if value.dtype.kind not in "biufc":
        raise UnencodableError(f"numpy array of dtype {value.dtype}")
    data = np.array(value, order="C", copy=True)  # (ascontiguousarray would make 0-d arrays 1-d)
    return {
        _TAG: "ndarray",
        "dtype": data.dtype.str,
        "shape": list(value.shape),
        "data": base64.b64encode(data.tobytes()).decode("ascii"),
    }


def _encode_space(space: spaces.Space) -> dict[str, Any]:
    if type(space) is spaces.Box:
        return {_TAG: "Box", "low": _encode_array(space.low), "high": _encode_array(space.high)}
    if type(space) is spaces.Discrete:
        return {_TAG: "Discrete", "n": int(space.n), "start": int(space.start)}
    if type(space) is spaces.MultiDiscrete:
        return {_TAG: "MultiDiscrete", "nvec": _encode_array(space.nvec), "start": _encode_array(space.start)}
    if type(space) is spaces.MultiBinary:
        return {_TAG: "MultiBinary", "n": encode(space.n)}
    if type(space) is spaces.Dict:
        if not all(isinstance(k, str) for k in space.spaces):
            raise UnencodableError(f"Dict space with non-str keys {list(space.spaces)}")
        return {_TAG: "Dict", "spaces": [[k, _encode_space(s)] for k, s in space.spaces.items()]}
    if type(space) is spaces.Tuple:
        return {_TAG: "Tuple", "spaces": [_encode_space(s) for s in space.spaces]}
    raise UnencodableError(f"space {type(space).__name__}")


def encode(value: Any) -> Any:
    """A JSON-serialisable form of ``value`` that :func:`decode` turns back into an equal value.

    :param value: plain Python values, containers (dict, list, tuple, deque), numpy arrays and scalars, numpy
        Generators, Gymnasium spaces, classes from :data:`SAFE_CLASS_MODULES`, objects of
        :data:`SAFE_OBJECT_TYPES`.
    :return: the encoding.
    :raises UnencodableError: for anything else.
    """
    if value is None or type(value) in (bool, str, int):
        return value
    if type(value) is float:
        return value if np.isfinite(value) else {_TAG: "float", "value": repr(value)}  # strict JSON: no Infinity
    if type(value) is np.ndarray:
        return _encode_array(value)
    if isinstance(value, np.generic) and type(value).__module__ == "numpy":
        return {_TAG: "scalar", "array": _encode_array(np.asarray(value))}
    if type(value) is list:
        return [encode(v) for v in value]
    if type(value) is tuple:
        return {_TAG: "tuple", "items": [encode(v) for v in value]}
    if type(value) is collections.deque:
        return {_TAG: "deque", "items": [encode(v) for v in value], "maxlen": value.maxlen}
    if type(value) is collections.OrderedDict:  # VecEnvs return Dict observations as OrderedDicts
        return {_TAG: "odict", "items": [[encode(k), encode(v)] for k, v in value.items()]}
    if type(value) is dict:
        if all(isinstance(k, str) for k in value) and _TAG not in value:
            return {k: encode(v) for k, v in value.items()}
        return {_TAG: "dict", "items": [[encode(k), encode(v)] for k, v in value.items()]}
    if type(value) is np.random.Generator:
        bit_generator = value.bit_generator
        name = type(bit_generator).__name__
        if name not in _BIT_GENERATORS:
            raise UnencodableError(f"bit generator {name}")
        return {_TAG: "generator", "bit_generator": name, "state": encode(bit_generator.state)}
    if isinstance(value, spaces.Space):
        return _encode_space(value)  # (a space's sampling RNG is not kept: SB3 reseeds spaces from ``seed``)
    if isinstance(value, type):
        import torch as th

        safe_kind = issubclass(value, (th.nn.Module, th.optim.Optimizer, spaces.Space))
        if not (_safe_module(value.__module__) and safe_kind):
            raise UnencodableError(f"class {_qualified(value)}")
        return {_TAG: "class", "name": _qualified(value)}
    name = _qualified(type(value))
    if name in SAFE_OBJECT_TYPES:
        return {_TAG: "object", "type": name, "attributes": encode(vars(value))}
    raise UnencodableError(f"{type(value).__module__}.{type(value).__qualname__} object")


def _decode_array(blob: dict[str, Any]) -> np.ndarray:
    dtype = np.dtype(blob["dtype"])
    if dtype.kind not in "biufc":
        raise ValueError(f"the checkpoint holds an array of dtype {dtype}; only numeric arrays are read")
    raw = base64.b64decode(blob["data"], validate=True)
    return np.frombuffer(raw, dtype=dtype).reshape(tuple(blob["shape"])).copy()


def _decode_space(blob: dict[str, Any]) -> spaces.Space:
    kind = blob[_TAG]
    if kind == "Box":
        low, high = _decode_array(blob["low"]), _decode_array(blob["high"])
        return spaces.Box(low=low, high=high, dtype=low.dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(blob["n"]), start=int(blob["start"]))
    if kind == "MultiDiscrete":
        nvec = _decode_array(blob["nvec"])
        return spaces.MultiDiscrete(nvec, dtype=nvec.dtype, start=_decode_array(blob["start"]))
    if kind == "MultiBinary":
        return spaces.MultiBinary(decode(blob["n"]))
    if kind == "Dict":
        return spaces.Dict({str(k): _decode_space(s) for k, s in blob["spaces"]})
    return spaces.Tuple([_decode_space(s) for s in blob["spaces"]])


_SPACE_TAGS = ("Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict", "Tuple")


def decode(blob: Any) -> Any:
    """Invert :func:`encode`.

    :param blob: an encoding read from JSON.
    :return: the value.
    :raises ValueError: for a tag or a class that a checkpoint may not hold.
    """
    if isinstance(blob, list):
        return [decode(v) for v in blob]
    if not isinstance(blob, dict):
        return blob
    kind = blob.get(_TAG)
    if kind is None:
        return {k: decode(v) for k, v in blob.items()}
    if kind == "float":
        if blob["value"] not in ("inf", "-inf", "nan"):
            raise ValueError(f"bad float {blob['value']!r} in the checkpoint")
        return float(blob["value"])
    if kind == "ndarray":
        return _decode_array(blob)
    if kind == "scalar":
        return _decode_array(blob["array"])[()]
    if kind == "tuple":
        return tuple(decode(v) for v in blob["items"])
    if kind == "deque":
        return collections.deque((decode(v) for v in blob["items"]), maxlen=blob["maxlen"])
    if kind == "dict":
        return {decode(k): decode(v) for k, v in blob["items"]}
    if kind == "odict":
        return collections.OrderedDict((decode(k), decode(v)) for k, v in blob["items"])
    if kind == "generator":
        name = blob["bit_generator"]
        if name not in _BIT_GENERATORS:
            raise ValueError(f"unknown bit generator {name!r} in the checkpoint")
        bit_generator = getattr(np.random, name)()
        bit_generator.state = decode(blob["state"])
        return np.random.Generator(bit_generator)
    if kind in _SPACE_TAGS:
        return _decode_space(blob)
    if kind == "class":
        return _import_class(str(blob["name"]))
    if kind == "object":
        cls = _object_type(str(blob["type"]))
        attributes = decode(blob["attributes"])
        if not isinstance(attributes, dict):
            raise ValueError(f"the checkpoint's {cls.__name__} has no attribute dict")
        _check_attribute_names(cls, attributes, cls.__name__)
        obj: Any = object.__new__(cls)
        obj.__dict__.update(attributes)
        return obj
    raise ValueError(f"unknown tag {kind!r} in the checkpoint")
