"""Running observation normalisation in the style of ARS (Mania et al. 2018): ``(s - mean) / std``.

Statistics are frozen while a generation is evaluated (so every candidate sees the same normalisation) and
merged afterwards from the observations that the generation visited. A generation that fails is dropped
(:meth:`ObsNormalizer.discard`), and statistics that would become NaN or infinite are refused at
:meth:`ObsNormalizer.commit`, so that one bad observation cannot poison every later ``predict``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["ObsNormalizer"]

_NON_FINITE = (
    "the pending observations hold NaN or inf entries (or values whose squares overflow float64): they were "
    "dropped and the statistics are unchanged. Check observations before accumulate(), as the algorithms do "
    "(sb3_policysearch.common.episode_buffer.check_observations)"
)


class _Moments:
    """Running mean and variance with Chan et al.'s parallel merge.

    Pending observations are summed per batch row (per VecEnv slot) without reductions, which keeps the
    per-step cost to three ufunc calls; rows are reduced once, at :meth:`commit`.
    """

    def __init__(self, shape: tuple[int, ...]):
        self.shape = shape
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 0.0
        self._sum: np.ndarray | None = None  # (rows, *shape)
        self._sumsq: np.ndarray | None = None
        self._n: np.ndarray | None = None  # (rows,)
        self._where_shape: tuple[int, ...] = ()  # a row mask's shape against the pending sums

    def accumulate(self, batch: np.ndarray, mask: np.ndarray | None) -> None:
        rows = batch.shape[0]
        if self._sum is None or self._sum.shape[0] != rows:
            self.commit()
            self._sum = np.zeros((rows, *self.shape))
            self._sumsq = np.zeros((rows, *self.shape))
            self._n = np.zeros(rows)
            self._where_shape = (rows, *([1] * len(self.shape)))
        assert self._sumsq is not None and self._n is not None
        if mask is None:
            np.add(self._sum, batch, out=self._sum)
            np.add(self._sumsq, np.square(batch, dtype=np.float64), out=self._sumsq)
            self._n += 1.0
        else:
            where = mask.reshape(self._where_shape)
            np.add(self._sum, batch, out=self._sum, where=where)
            np.add(self._sumsq, np.square(batch, dtype=np.float64), out=self._sumsq, where=where)
            self._n += mask

    def discard(self) -> None:
        self._sum = self._sumsq = self._n = None

    def pending_finite(self) -> bool:
        return all(p is None or bool(np.isfinite(p).all()) for p in (self._sum, self._sumsq))

    def commit(self) -> None:
        if self._sum is None or self._sumsq is None or self._n is None:
            return
        n = float(self._n.sum())
        if n == 0:
            return
        if not self.pending_finite():
            self.discard()
            raise ValueError(_NON_FINITE)
        b_mean = self._sum.sum(axis=0) / n
        b_var = np.maximum(self._sumsq.sum(axis=0) / n - b_mean**2, 0.0)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.var = m2 / total
        self.count = total
        self._sum = self._sumsq = self._n = None


class ObsNormalizer:
    """Normalises Box observations, or every Box entry of a Dict observation; what is not a Box (Discrete,
    MultiDiscrete and MultiBinary observations or entries, which the policy one-hot encodes itself) passes
    through unchanged.

    :param observation_space: the observation space.
    :param clip: clip normalised observations to ``[-clip, clip]``.
    :param epsilon: added to the variance.
    :param shared: groups of Dict keys of one shape that share their statistics, so that differences between
        them keep their meaning (``("achieved_goal", "desired_goal")``: the normalised goal error is the raw
        error divided by the goals' std).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        clip: float = 10.0,
        epsilon: float = 1e-8,
        shared: tuple[tuple[str, ...], ...] = (),
    ):
        shapes: dict[str | None, tuple[int, ...]]
        if isinstance(observation_space, spaces.Box):
            self.keys: list[str | None] = [None]
            shapes = {None: observation_space.shape}
        elif isinstance(observation_space, spaces.Dict):
            shapes = {k: s.shape for k, s in observation_space.spaces.items() if isinstance(s, spaces.Box)}
            self.keys = list(shapes)
        elif isinstance(observation_space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
            self.keys, shapes = [], {}  # categorical: nothing to normalise
        else:
            raise ValueError(
                f"normalize_obs cannot normalise the observation space {observation_space}: use a Box, Discrete, "
                "MultiDiscrete, MultiBinary or Dict observation space, or normalize_obs=False"
            )
        self.moments = {k: _Moments(tuple(shapes[k])) for k in self.keys}
        for group in shared:
            missing = [k for k in group if k not in self.moments]
            if missing or len({shapes[k] for k in group}) != 1:
                raise ValueError(f"shared normalisation keys {group} must be Box entries of one shape")
            for k in group[1:]:
                self.moments[k] = self.moments[group[0]]
        self._single = self.keys == [None]  # one Box: normalize() needs no dict
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self._refresh()

    def _refresh(self) -> None:
        self._scale = {k: (1.0 / np.sqrt(m.var + self.epsilon)).astype(np.float32) for k, m in self.moments.items()}
        self._shift = {k: m.mean.astype(np.float32) for k, m in self.moments.items()}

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
        if self._single:
            return self._normalize_array(obs, None)
        if not self.keys:
            return obs
        out = dict(obs)
        for k in self.keys:
            out[k] = self._normalize_array(obs[k], k)
        return out

    def accumulate(self, obs: Any, mask: np.ndarray | None = None) -> None:
        """Add a batch of raw observations to the pending statistics (merged at :meth:`commit`).

        :param obs: array or dict of arrays, batch first.
        :param mask: which rows to use (default all).
        """
        for k in self.keys:
            self.moments[k].accumulate(obs if k is None else obs[k], mask)

    def commit(self) -> None:
        """Merge the pending observations into the statistics (``Chan et al.``'s parallel mean/variance merge).

        :raises ValueError: when the pending observations are not finite (they are dropped first, for every key,
            and the statistics stay as they were).
        """
        unique = list({id(m): m for m in self.moments.values()}.values())
        if not all(m.pending_finite() for m in unique):
            self.discard()
            raise ValueError(_NON_FINITE)
        for m in unique:
            m.commit()
        self._refresh()

    def discard(self) -> None:
        """Drop the pending observations (of a generation that failed): the statistics stay as they were."""
        for m in self.moments.values():
            m.discard()

    @property
    def count(self) -> float:
        """Number of observations merged so far (0 when there is nothing to normalise)."""
        return self.moments[self.keys[0]].count if self.keys else 0.0
