"""Running observation normalisation in the style of ARS (Mania et al. 2018): ``(s - mean) / std``.

Statistics are frozen while a generation is evaluated (so every candidate sees the same normalisation) and
merged afterwards from the observations that the generation visited.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["ObsNormalizer"]


class _Moments:
    """Running mean and variance with Chan et al.'s parallel merge."""

    def __init__(self, shape: tuple[int, ...]):
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 0.0
        self._sum = np.zeros(shape, dtype=np.float64)
        self._sumsq = np.zeros(shape, dtype=np.float64)
        self._n = 0.0

    def accumulate(self, batch: np.ndarray) -> None:
        self._sum += batch.sum(axis=0)
        self._sumsq += np.square(batch, dtype=np.float64).sum(axis=0)
        self._n += batch.shape[0]

    def commit(self) -> None:
        if self._n == 0:
            return
        b_mean = self._sum / self._n
        b_var = np.maximum(self._sumsq / self._n - b_mean**2, 0.0)
        total = self.count + self._n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * self._n + delta**2 * self.count * self._n / total
        self.mean = self.mean + delta * self._n / total
        self.var = m2 / total
        self.count = total
        self._sum[...] = 0.0
        self._sumsq[...] = 0.0
        self._n = 0.0


class ObsNormalizer:
    """Normalises Box observations, or every Box entry of a Dict observation.

    :param observation_space: the observation space.
    :param clip: clip normalised observations to ``[-clip, clip]``.
    :param epsilon: added to the variance.
    """

    def __init__(self, observation_space: spaces.Space, clip: float = 10.0, epsilon: float = 1e-8):
        shapes: dict[str | None, tuple[int, ...]]
        if isinstance(observation_space, spaces.Box):
            self.keys: list[str | None] = [None]
            shapes = {None: observation_space.shape}
        elif isinstance(observation_space, spaces.Dict):
            shapes = {k: s.shape for k, s in observation_space.spaces.items() if isinstance(s, spaces.Box)}
            self.keys = list(shapes)
        else:
            raise ValueError(f"normalize_obs needs a Box or Dict observation space, got {observation_space}")
        self.moments = {k: _Moments(tuple(shapes[k])) for k in self.keys}
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self._refresh()

    def _refresh(self) -> None:
        self._scale = {k: (1.0 / np.sqrt(m.var + self.epsilon)).astype(np.float32) for k, m in self.moments.items()}
        self._shift = {k: m.mean.astype(np.float32) for k, m in self.moments.items()}
        self._pending: list[tuple[Any, np.ndarray | None]] = []

    def _normalize_array(self, x: np.ndarray, key: str | None) -> np.ndarray:
        out = np.subtract(x, self._shift[key], dtype=np.float32)
        np.multiply(out, self._scale[key], out=out)
        np.maximum(out, -self.clip, out=out)
        np.minimum(out, self.clip, out=out)
        return out

    def normalize(self, obs: Any) -> Any:
        """Normalise a batch of observations with the frozen statistics (the input is not modified).

        :param obs: array or dict of arrays, batch first.
        :return: normalised float32 observations of the same structure.
        """
        if self.keys == [None]:
            return self._normalize_array(obs, None)
        out = dict(obs)
        for k in self.keys:
            out[k] = self._normalize_array(obs[k], k)
        return out

    def accumulate(self, obs: Any, mask: np.ndarray | None = None) -> None:
        """Remember a batch of raw observations for the next :meth:`commit` (kept by reference: the caller must
        not modify ``obs`` in place afterwards).

        :param obs: array or dict of arrays, batch first.
        :param mask: which rows to use (default all); copied.
        """
        self._pending.append((obs, None if mask is None else mask.copy()))

    def commit(self) -> None:
        """Merge the remembered observations into the statistics."""
        for k in self.keys:
            rows = [(o if k is None else o[k]) for o, _ in self._pending]
            if not rows:
                continue
            masks = [
                np.ones(len(r), dtype=bool) if m is None else m for r, (_, m) in zip(rows, self._pending, strict=True)
            ]
            self.moments[k].accumulate(np.concatenate(rows)[np.concatenate(masks)])
            self.moments[k].commit()
        self._refresh()

    @property
    def count(self) -> float:
        """Number of observations merged so far."""
        return self.moments[self.keys[0]].count
