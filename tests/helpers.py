"""Helpers shared by several test modules (test modules import this, never each other)."""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path

from stable_baselines3.common.env_util import make_vec_env

from sb3_policysearch.envs import ensure_registered


def fetch_env(n_envs):
    """FetchReachDense-v4 in ``n_envs`` slots, seeded."""
    ensure_registered("FetchReachDense-v4")
    return make_vec_env("FetchReachDense-v4", n_envs=n_envs, seed=0)


class Payload:
    """Unpickling this creates ``marker``: a stand-in for any code a crafted file could run."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def rewrite(path: Path, target: Path, replace: dict[str, bytes], drop: tuple[str, ...] = ()) -> None:
    """Copy a zip with some entries replaced (``replace``) or left out (``drop``)."""
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(target, "w") as out:
        for info in source.infolist():
            if info.filename in drop:
                continue
            out.writestr(info.filename, replace.get(info.filename, source.read(info.filename)))


def crafted_data(path: Path, marker: Path) -> bytes:
    """The zip's ``data`` entry with a policy class whose unpickling creates ``marker``."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    blob = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data["policy_class"] = {":type:": "<class 'type'>", ":serialized:": blob}
    return json.dumps(data).encode()


def refused_before_memory_is_spent(
    model_zip: Path, tmp_path: Path, field: str, value, match: str, where: str | None = "policy_kwargs"
) -> None:
    """A copy of ``model_zip`` whose saved ``policy_kwargs[field]`` (``where=None``: the attribute ``field``) is
    ``value`` is refused by ``load_checkpoint`` with an error matching ``match``, and the refusal allocates under
    200 MB (nothing sized by the field)."""
    import resource

    import pytest

    from sb3_policysearch.common.safe_state import STATE_ENTRY
    from sb3_policysearch.hub import load_checkpoint

    with zipfile.ZipFile(model_zip) as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    attributes = document["attributes"]
    (attributes if where is None else attributes[where])[field] = value
    crafted = tmp_path / "crafted.zip"
    rewrite(model_zip, crafted, {STATE_ENTRY: json.dumps(document).encode()})
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ValueError, match=match):
        load_checkpoint(crafted)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000  # KiB
