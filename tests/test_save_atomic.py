"""Saves never destroy the previous checkpoint (SIGINT mid-save, a full disk), and the loader needs only the core
install (no pyyaml, no huggingface_hub)."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_policysearch import CEM, TRPO, hub, load_checkpoint
from sb3_policysearch.common.checkpoint import atomic_write
from sb3_policysearch.common.safe_state import STATE_ENTRY

ROOT = Path(__file__).parent.parent


def _model(cls=CEM, seed: int = 0):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=seed)
    return cls("LinearPolicy" if cls is CEM else "MlpPolicy", env, seed=seed, **({} if cls is CEM else {"n_steps": 64}))


def _intact(path: Path, reference) -> None:
    """The file at ``path`` is a complete checkpoint that predicts as ``reference``."""
    with zipfile.ZipFile(path) as archive:
        assert STATE_ENTRY in archive.namelist() and "data" in archive.namelist()
        assert archive.testzip() is None
    loaded = load_checkpoint(path)
    obs = np.linspace(-1, 1, 6, dtype=np.float32).reshape(2, 3)
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
    )


@pytest.mark.parametrize("cls", [CEM, TRPO])
def test_a_failing_save_keeps_the_previous_checkpoint(cls, tmp_path, monkeypatch):
    model = _model(cls)
    path = tmp_path / "model.zip"
    model.save(path)
    before = path.read_bytes()
    model.learn(400)

    def broken(*args, **kwargs):  # a write that fails halfway, as a full disk or an interrupt does
        raise KeyboardInterrupt

    monkeypatch.setattr(zipfile.ZipFile, "writestr", broken)
    with pytest.raises(KeyboardInterrupt):
        model.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temporary file left behind


def test_save_adds_the_suffix_and_keeps_the_file_mode(tmp_path):
    model = _model()
    model.save(tmp_path / "sub" / "model")
    assert (tmp_path / "sub" / "model.zip").is_file()
    os.chmod(tmp_path / "sub" / "model.zip", 0o640)
    model.save(tmp_path / "sub" / "model.zip")
    assert (tmp_path / "sub" / "model.zip").stat().st_mode & 0o777 == 0o640
    _intact(tmp_path / "sub" / "model.zip", model)


def test_atomic_write_refuses_a_folder(tmp_path):
    (tmp_path / "x.zip").mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder"):
        atomic_write(tmp_path / "x.zip", lambda file: file.write(b"1"))


_CHILD = """
import sys, resource, signal
# a process started from an xdist worker inherits SIGINT ignored (Python then installs no KeyboardInterrupt
# handler): restore the default, as in a process started from a shell
signal.signal(signal.SIGINT, signal.default_int_handler)
# SB3's save tries `import gym` every time (get_system_info); gym is not installed, so each save walks the import
# machinery, and a KeyboardInterrupt inside importlib can leave a module lock held that deadlocks the
# interpreter's shutdown (CPython, not the checkpoint writer): make that import fail at once
sys.modules.setdefault("gym", None)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize
from sb3_policysearch import CEM
model = CEM("LinearPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), seed=0)
model.learn(400)
mode = sys.argv[2]
if mode == "fsize":
    resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
print("ready", flush=True)
while True:
    model.save(sys.argv[1])
    if mode == "fsize":
        break
"""


def test_sigint_during_repeated_saves_never_leaves_a_broken_checkpoint(tmp_path):
    path = tmp_path / "model.zip"
    reference = _model()
    reference.learn(400)
    reference.save(path)
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(_CHILD.format(limit=0)))
    rng = np.random.default_rng(0)
    for _ in range(6):
        child = subprocess.Popen(
            [sys.executable, str(script), str(path), "loop"], stdout=subprocess.PIPE, text=True, cwd=ROOT
        )
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        time.sleep(float(rng.uniform(0.0, 0.3)))  # lands in a save (they take a few ms each)
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:  # a hung shutdown says nothing about the file: kill it, check the file
            child.kill()
            child.wait()
        assert child.returncode != 0
        _intact(path, reference)  # the child's model equals the reference (same seed, same steps)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_a_full_disk_keeps_the_previous_checkpoint(tmp_path):
    path = tmp_path / "model.zip"
    reference = _model()
    reference.learn(400)
    reference.save(path)
    before = path.read_bytes()
    script = tmp_path / "child.py"
    script.write_text(textwrap.dedent(_CHILD.format(limit=len(before) // 2)))
    result = subprocess.run(
        [sys.executable, str(script), str(path), "fsize"], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert result.returncode != 0 and "File too large" in result.stderr
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
    assert resource.getrlimit(resource.RLIMIT_FSIZE)[0] != len(before) // 2  # (the limit was the child's only)


def test_the_loader_needs_neither_pyyaml_nor_huggingface_hub(tmp_path):
    path = tmp_path / "model.zip"
    _model().save(path)
    code = f"""
import sys
sys.modules["yaml"] = None  # importing it now raises ImportError, as on the core install
sys.modules["huggingface_hub"] = None
from sb3_policysearch import load_checkpoint
from sb3_policysearch.hub import load_checkpoint as from_hub
assert from_hub is load_checkpoint
model = load_checkpoint({str(path)!r})
print(type(model).__name__)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("CEM")


def test_an_interrupt_right_after_the_temporary_file_is_created_leaves_nothing(tmp_path, monkeypatch):
    """The window that SIGINT hit at random in the test above: the temporary file exists, the call that made it has
    not returned yet. The previous file stays, and no temporary file is left behind."""
    target = tmp_path / "model.zip"
    target.write_bytes(b"previous")
    real_open = os.open

    def interrupted(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if str(path).endswith(".tmp"):
            os.close(fd)
            raise KeyboardInterrupt
        return fd

    monkeypatch.setattr(os, "open", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, lambda file: file.write(b"new"))
    monkeypatch.undo()
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]


def test_an_interrupted_vec_normalize_save_keeps_the_previous_statistics(tmp_path, monkeypatch):
    venv = make_vec_env("Pendulum-v1", n_envs=1, seed=0)
    stats = VecNormalize(venv)
    path = hub.save_vec_normalize(stats, tmp_path / "vec_normalize.json")
    before = path.read_bytes()
    stats.obs_rms.mean = np.array([0.5, -0.5, 2.0])

    def interrupted(fd):  # the moment the new bytes are flushed: a kill or a full disk
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        hub.save_vec_normalize(stats, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["vec_normalize.json"]
    hub.save_vec_normalize(stats, path)
    loaded = hub.load_vec_normalize(path, venv)
    np.testing.assert_array_equal(loaded.obs_rms.mean, [0.5, -0.5, 2.0])
