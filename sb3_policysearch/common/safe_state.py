"""Pickle-free checkpoints: the state of an algorithm as JSON, beside SB3's zip entries.

SB3's ``save`` writes a zip whose ``data`` entry stores every attribute that is not plain JSON (the spaces, the
policy class, numpy arrays, RNGs, the search state) as a cloudpickle blob, and ``load`` unpickles them: a crafted
zip runs arbitrary code under ``PPO.load``. The algorithms of this package write one more entry,
:data:`STATE_ENTRY`, holding the same attributes in a typed JSON encoding (:func:`encode`) that is decoded
(:func:`decode`) without importing or calling anything a file names, except

- classes from the modules of torch, Stable-Baselines3, Gymnasium's spaces and this package (policy classes,
  activation functions, optimizers, features extractors): a class, never called at decode time;
- the fixed list :data:`SAFE_OBJECT_TYPES` (schedules, running statistics), rebuilt from their attributes, and only
  when their module is already imported (rl_zoo3's ``SimpleLinearSchedule`` is otherwise rebuilt as SB3's
  ``LinearSchedule(initial_value, 0.0, 1.0)``, the same schedule); running statistics must be finite, their
  variances and counts non-negative;
- numpy arrays of numeric dtypes, numpy bit generators, Gymnasium spaces.

Nothing is imported to decode: classes are looked up in the namespaces (``vars``) of modules already imported, by
their own module and qualified name (never through a module's ``__getattr__``, which in torch imports submodules
lazily), and must be torch modules, optimizers or spaces; attribute names may not shadow what a class defines.
Documents nested deeper than :data:`MAX_NESTING_DEPTH` and malformed values (wrong types, bad base64, shapes that do
not fit their data) are refused with a ``ValueError`` that names the value's path (built only when it is
raised: decoding costs time linear in the document, whatever the length of its keys).

Types are kept exactly (a ``defaultdict`` or a named tuple is not silently made a dict or a tuple: it has no
encoding). What cannot be encoded (a user's function or class) is listed in the entry's ``"unencoded"``
field, so that :func:`sb3_policysearch.common.checkpoint.load_checkpoint` can name it instead of guessing. The
weights stay in SB3's ``.pth`` entries, which SB3 itself reads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import base64
import collections
import inspect
import sys
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_NESTING_DEPTH",
    "SAFE_CLASS_MODULES",
    "STATE_ENTRY",
    "UnencodableError",
    "check_nesting",
    "decode",
    "encode",
    "resolve_class",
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
#: deepest nesting of containers a document may have (the encodings of this package nest a few levels)
MAX_NESTING_DEPTH = 100
#: most dimensions an encoded array may have
_MAX_NDIM = 32


class UnencodableError(TypeError):
    """A value has no pickle-free encoding (a function, an object of a user's class)."""


def _qualified(obj: type) -> str:
    return f"{obj.__module__}:{obj.__qualname__}"


def _safe_module(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in SAFE_CLASS_MODULES)


def _resolve(name: str) -> type:
    """The class ``module:qualname`` from an already imported module, by its own module and qualified name.

    Nothing is imported (importing a module runs it): names are looked up in ``vars()`` of the module and of the
    enclosing classes only, so that no module-level ``__getattr__`` (torch imports submodules lazily through one)
    and no descriptor runs. No re-export is followed: the class found must report exactly this module and
    qualified name, reached through classes only.
    """
    module_name, _, qualname = name.partition(":")
    module = sys.modules.get(module_name)
    if module is None:
        raise ValueError(
            f"the checkpoint names {name!r} from the module {module_name!r}, which is not imported; import it "
            "yourself if you trust it, or pass the value with custom_objects={...}"
        )
    namespace: dict[str, Any] = vars(module)
    obj: Any = None
    for part in qualname.split("."):
        obj = namespace.get(part)
        if not isinstance(obj, type):
            raise ValueError(f"the checkpoint names {name!r}, which is not a class of {module_name}")
        namespace = dict(vars(obj))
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


def resolve_class(name: str) -> type:
    """A class that a checkpoint may name as a value (``module:qualname``), resolved without importing anything.

    :param name: ``"module:qualname"``.
    :return: a torch module, optimizer or space class from :data:`SAFE_CLASS_MODULES`.
    :raises ValueError: for any other name.
    """
    return _import_class(name)


def _object_type(name: str) -> type | None:
    """One of :data:`SAFE_OBJECT_TYPES` from its module if that is already imported, else None (nothing is
    imported because of a file: importing rl_zoo3 runs hundreds of modules)."""
    if name not in SAFE_OBJECT_TYPES:
        raise ValueError(f"the checkpoint names {name!r}, which is not one of the objects it may hold")
    if name.partition(":")[0] not in sys.modules:
        return None
    return _resolve(name)


#: running statistics: the attributes that must be finite, and those that must also be non-negative
_STATISTICS = {
    "sb3_policysearch.common.normalization:_Moments": (("mean",), ("var", "count")),
    "stable_baselines3.common.running_mean_std:RunningMeanStd": (("mean",), ("var", "count")),
    "sb3_policysearch.common.normalization:ObsNormalizer": (("_shift", "_scale"), ("clip", "epsilon")),
}


def _real_values(value: Any, what: str, where: Where) -> list[np.ndarray]:
    """The arrays in ``value`` (a number, an array, or a dict of them, as ``ObsNormalizer`` keeps per key), which
    must be real numbers."""
    values = list(value.values()) if isinstance(value, dict) else [value]
    arrays = []
    for item in values:
        array = np.asarray(item) if isinstance(item, (int, float, np.ndarray, np.generic)) else None
        if array is None or isinstance(item, bool) or array.dtype.kind not in "iuf":
            kind = array.dtype if array is not None and not isinstance(item, bool) else type(item).__name__
            raise ValueError(f"{where}: {what} is {kind} {str(item)[:40]!r}, not a real number or array")
        arrays.append(array)
    return arrays


def _check_statistics(name: str, attributes: dict[str, Any], where: Where) -> None:
    """Refuse running statistics that are NaN, infinite or negative where they cannot be (a NaN variance makes
    every normalized observation, and so every action, NaN)."""
    finite, non_negative = _STATISTICS.get(name, ((), ()))
    for key in (*finite, *non_negative):
        if key not in attributes:
            continue
        for array in _real_values(attributes[key], f"the {name.rpartition(':')[2]}'s {key!r}", where):
            if not np.isfinite(array).all() or (key in non_negative and (array < 0).any()):
                kind = "finite and non-negative" if key in non_negative else "finite"
                raise ValueError(
                    f"{where}: the {name.rpartition(':')[2]}'s {key!r} holds {str(array.ravel()[:4])[:60]}; "
                    f"running statistics are {kind} (the checkpoint is corrupted)"
                )


def _simple_linear_schedule(attributes: Any, where: Where) -> Any:
    """rl_zoo3's ``SimpleLinearSchedule(initial_value)`` (``progress_remaining * initial_value``) as SB3's
    ``LinearSchedule(initial_value, 0.0, 1.0)``, the same schedule (up to rounding), when rl_zoo3 is not imported."""
    from stable_baselines3.common.utils import LinearSchedule

    value = attributes.get("initial_value") if isinstance(attributes, dict) else None
    if set(attributes) != {"initial_value"} or not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(
            f"{where}: a SimpleLinearSchedule holds one number 'initial_value', not {str(attributes)[:80]}"
        )
    return LinearSchedule(float(value), 0.0, 1.0)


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


def _check_attribute_names(owner: type, names: Any, where: Where) -> None:
    """Attribute names read from a file may not shadow what the class defines (methods, properties)."""
    for attribute in names:
        if shadows_class_member(owner, attribute):
            raise ValueError(
                f"the checkpoint sets {str(attribute)[:80]!r} on {where}, which is not a plain instance attribute"
            )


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


def check_nesting(document: Any, where: str, limit: int = MAX_NESTING_DEPTH) -> None:
    """Refuse a JSON document nested deeper than ``limit`` (iteratively: no recursion on the document).

    :param document: a value read from JSON (dicts, lists, scalars).
    :param where: the document's name, for the error.
    :param limit: the deepest nesting allowed.
    :raises ValueError: naming ``where`` when a container lies deeper than ``limit``.
    """
    stack: list[tuple[Any, int]] = [(document, 0)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, (dict, list)):
            if depth >= limit:
                raise ValueError(f"{where} is nested deeper than {limit} levels; a checkpoint nests a few")
            stack.extend((v, depth + 1) for v in (value.values() if isinstance(value, dict) else value))


class _Path:
    """A value's path in a document, formatted only when an error names it (formatting it for every element would
    cost the length of the path, which a file chooses, per element: quadratic time)."""

    __slots__ = ("parent", "part")

    def __init__(self, parent: Where, part: Any) -> None:
        self.parent = parent
        self.part = part

    def __str__(self) -> str:
        parts: list[str] = []
        node: Where = self
        while isinstance(node, _Path):
            part = node.part
            parts.append(part if isinstance(part, str) else f"[{part[0]!r}]")
            node = node.parent
        return node + "".join(reversed(parts))

    def __format__(self, spec: str) -> str:
        return format(str(self), spec)


#: a path: a plain name, or a :class:`_Path` below one
Where = str | _Path


def _at(where: Where, key: Any) -> _Path:
    """The path of ``where[key]`` (formatted later)."""
    return _Path(where, (key,))


def _dot(where: Where, name: str) -> _Path:
    """The path of ``where.name`` (formatted later)."""
    return _Path(where, "." + name)


def _field(blob: dict[str, Any], key: str, kind: type | tuple[type, ...], where: Where) -> Any:
    """``blob[key]``, which must be of type ``kind`` (bool is not an int here)."""
    if key not in blob:
        raise ValueError(f"{where} has no {key!r} field")
    value = blob[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (type(value) is bool and bool not in kinds):
        raise ValueError(f"{where}: the field {key!r} is {type(value).__name__} {str(value)[:40]!r}, not {kind}")
    return value


def _is_int(value: Any) -> bool:
    return type(value) is int or (isinstance(value, np.integer) and not isinstance(value, np.bool_))


def _items(blob: dict[str, Any], where: Where, pairs: bool = False) -> list[Any]:
    items = _field(blob, "items", list, where)
    if pairs and not all(isinstance(p, list) and len(p) == 2 for p in items):
        raise ValueError(f"{where}: 'items' must be a list of [key, value] pairs")
    return items


def _decode_array(blob: Any, where: Where) -> np.ndarray:
    if not isinstance(blob, dict):
        raise ValueError(f"{where} is not an encoded array")
    dtype_name = _field(blob, "dtype", str, where)
    try:
        dtype = np.dtype(dtype_name)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {dtype_name!r} is not a numpy dtype") from exc
    if dtype.kind not in "biufc" or dtype.shape != () or dtype.names is not None:
        raise ValueError(f"{where}: the checkpoint holds an array of dtype {dtype}; only numeric arrays are read")
    shape = _field(blob, "shape", list, where)
    if len(shape) > _MAX_NDIM or not all(type(n) is int and n >= 0 for n in shape):
        raise ValueError(f"{where}: the shape {str(shape)[:80]} is not a list of non-negative ints")
    count = 1
    for n in shape:
        count *= n
    data = _field(blob, "data", str, where)
    # the data's length bounds the allocation: compare before decoding (4 base64 characters per 3 bytes)
    if len(data) != 4 * ((count * dtype.itemsize + 2) // 3):
        raise ValueError(
            f"{where}: {len(data)} base64 characters cannot hold the {count} x {dtype.itemsize} bytes that its shape "
            f"{tuple(shape)} and dtype {dtype} declare"
        )
    try:
        raw = base64.b64decode(data, validate=True)
    except ValueError as exc:
        raise ValueError(f"{where}: the array data is not valid base64 ({exc})") from exc
    if len(raw) != count * dtype.itemsize:
        raise ValueError(f"{where}: the array data holds {len(raw)} bytes, its shape and dtype declare more or fewer")
    return np.frombuffer(raw, dtype=dtype).reshape(tuple(shape)).copy()


def _decode_space(blob: dict[str, Any], where: Where) -> spaces.Space:
    kind = blob[_TAG]
    try:
        if kind == "Box":
            low = _decode_array(_field(blob, "low", dict, where), _dot(where, "low"))
            high = _decode_array(_field(blob, "high", dict, where), _dot(where, "high"))
            if low.shape != high.shape or low.dtype != high.dtype:
                raise ValueError(f"{where}: low {low.shape} {low.dtype} and high {high.shape} {high.dtype} differ")
            return spaces.Box(low=low, high=high, dtype=low.dtype)
        if kind == "Discrete":
            return spaces.Discrete(_field(blob, "n", int, where), start=_field(blob, "start", int, where))
        if kind == "MultiDiscrete":
            nvec = _decode_array(_field(blob, "nvec", dict, where), _dot(where, "nvec"))
            start = _decode_array(_field(blob, "start", dict, where), _dot(where, "start"))
            return spaces.MultiDiscrete(nvec, dtype=nvec.dtype, start=start)
        if kind == "MultiBinary":
            n = _decode(blob.get("n"), _dot(where, "n"))
            if not (type(n) is int or (isinstance(n, (list, tuple, np.ndarray)) and all(_is_int(k) for k in n))):
                raise ValueError(f"{where}: 'n' must be an int or a sequence of ints")
            return spaces.MultiBinary(n)
        if kind == "Dict":
            pairs = _field(blob, "spaces", list, where)
            if not all(isinstance(p, list) and len(p) == 2 and isinstance(p[0], str) for p in pairs):
                raise ValueError(f"{where}: 'spaces' must be a list of [name, space] pairs")
            return spaces.Dict({k: _decode_space_value(s, _at(where, k)) for k, s in pairs})
        items = _field(blob, "spaces", list, where)
        return spaces.Tuple([_decode_space_value(s, _at(where, i)) for i, s in enumerate(items)])
    except (TypeError, AssertionError, OverflowError, ValueError) as exc:  # gymnasium's own checks of the values
        if str(exc).startswith(str(where)):
            raise
        raise ValueError(f"{where}: not a valid {kind} space ({exc})") from exc


def _decode_space_value(blob: Any, where: Where) -> spaces.Space:
    if not (isinstance(blob, dict) and blob.get(_TAG) in _SPACE_TAGS):
        raise ValueError(f"{where} is not an encoded space")
    return _decode_space(blob, where)


_SPACE_TAGS = ("Box", "Discrete", "MultiDiscrete", "MultiBinary", "Dict", "Tuple")


def decode(blob: Any, where: str = "the checkpoint") -> Any:
    """Invert :func:`encode`.

    :param blob: an encoding read from JSON.
    :param where: the value's name (a path such as ``"attributes['search']"``), for errors.
    :return: the value.
    :raises ValueError: for a tag or a class that a checkpoint may not hold, a document nested deeper than
        :data:`MAX_NESTING_DEPTH`, or a malformed value; the message names the value's path.
    """
    check_nesting(blob, where)
    return _decode(blob, where)


def _decode(blob: Any, where: Where) -> Any:
    if isinstance(blob, list):
        return [_decode(v, _at(where, i)) for i, v in enumerate(blob)]
    if not isinstance(blob, dict):
        return blob
    kind = blob.get(_TAG)
    if kind is None:
        return {k: _decode(v, _at(where, k)) for k, v in blob.items()}
    if kind == "float":
        value = blob.get("value")
        if value not in ("inf", "-inf", "nan"):
            raise ValueError(f"{where}: bad float {str(value)[:40]!r} in the checkpoint")
        return float(value)
    if kind == "ndarray":
        return _decode_array(blob, where)
    if kind == "scalar":
        array = _decode_array(_field(blob, "array", dict, where), where)
        if array.ndim != 0:
            raise ValueError(f"{where}: a scalar must have shape []")
        return array[()]
    if kind == "tuple":
        return tuple(_decode(v, _at(where, i)) for i, v in enumerate(_items(blob, where)))
    if kind == "deque":
        maxlen = blob.get("maxlen")
        if maxlen is not None and not (type(maxlen) is int and maxlen >= 0):
            raise ValueError(f"{where}: 'maxlen' must be None or a non-negative int")
        items = (_decode(v, _at(where, i)) for i, v in enumerate(_items(blob, where)))
        return collections.deque(items, maxlen=maxlen)
    if kind in ("dict", "odict"):
        pairs = [(_decode(k, _dot(where, "key")), _decode(v, _at(where, k))) for k, v in _items(blob, where, True)]
        try:
            return dict(pairs) if kind == "dict" else collections.OrderedDict(pairs)
        except TypeError as exc:  # an unhashable key
            raise ValueError(f"{where}: a key is not hashable ({exc})") from exc
    if kind == "generator":
        name = blob.get("bit_generator")
        if name not in _BIT_GENERATORS:
            raise ValueError(f"{where}: unknown bit generator {str(name)[:40]!r} in the checkpoint")
        bit_generator = getattr(np.random, str(name))()
        try:
            bit_generator.state = _decode(_field(blob, "state", dict, where), _dot(where, "state"))
        except (TypeError, KeyError, OverflowError, ValueError) as exc:
            raise ValueError(f"{where}: not a {name} state ({exc!r})") from exc
        return np.random.Generator(bit_generator)
    if kind in _SPACE_TAGS:
        return _decode_space(blob, where)
    if kind == "class":
        return _import_class(_field(blob, "name", str, where))
    if kind == "object":
        name = _field(blob, "type", str, where)
        cls = _object_type(name)
        attributes = _decode(_field(blob, "attributes", dict, where), _dot(where, "attributes"))
        if cls is None and name == "rl_zoo3.utils:SimpleLinearSchedule":
            return _simple_linear_schedule(attributes, where)
        if cls is None:
            raise ValueError(f"{where}: the checkpoint holds a {name}, whose module is not imported; import it first")
        if not isinstance(attributes, dict):
            raise ValueError(f"{where}: the checkpoint's {cls.__name__} has no attribute dict")
        _check_attribute_names(cls, attributes, cls.__name__)
        _check_statistics(name, attributes, where)
        obj: Any = object.__new__(cls)
        obj.__dict__.update(attributes)
        return obj
    raise ValueError(f"{where}: unknown tag {str(kind)[:40]!r} in the checkpoint")
