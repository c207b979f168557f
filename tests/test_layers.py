"""Layers import one way: search <- common/policies <- episodic and the algorithms <- zoo, hub, command lines.

Every import statement of the package is read, those inside functions too, so that no cycle hides in a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).parent.parent / "sb3_policysearch"

#: layer of each top-level module or subpackage (an import may only go to the same or a lower layer)
LAYERS = {
    "version": 0,
    "registry": 0,
    "search": 1,
    "common": 2,
    "policies": 2,
    "envs": 2,
    "multiagent": 2,
    "episodic": 3,
    "reinforce": 3,
    "gpomdp": 3,
    "nac": 3,
    "trpo": 3,
    "moto": 3,
    "hub": 4,
    "distributed": 4,
    "zoo": 5,
    "train": 6,
    "enjoy": 6,
    "record_video": 6,
    "load_from_hub": 6,
    "push_to_hub": 6,
    "__main__": 6,
    "__init__": 7,
}


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "sb3_policysearch":  # "from sb3_policysearch import x": x is the part
                found += [(node.lineno, f"sb3_policysearch.{alias.name}") for alias in node.names]
            else:
                found.append((node.lineno, node.module))
    return [(line, name) for line, name in found if name.split(".")[0] == "sb3_policysearch"]


def test_every_module_has_a_layer():
    parts = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir() if p.suffix == ".py" or p.is_dir()}
    parts.discard("__pycache__")
    parts.discard("zoo_configs")
    assert parts <= set(LAYERS), sorted(parts - set(LAYERS))


def test_imports_go_down_the_layers_only():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        own = LAYERS[_part(module)]
        for line, name in _imports(path):
            target = _part(name)
            if target in LAYERS and LAYERS[target] > own:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}")
    assert upward == []


def test_test_modules_import_no_other_test_module():
    """Shared test code lives in helper modules (``tests/helpers.py``, ``tests/envs.py``,
    ``tests/linear_quadratic.py``): a test module importing another would run (and collect) it twice."""
    offenders = []
    for path in sorted((PACKAGE.parent / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[-1].startswith("test_")]
    assert not offenders, offenders
