"""Running observation normalisation in the style of ARS (Mania et al. 2018): ``(s - mean) / std``.

Statistics are frozen while a generation is evaluated (so every candidate sees the same normalisation) and
merged afterwards from the observations that the generation visited. A generation that fails is dropped
(:meth:`ObsNormalizer.discard`), and statistics that would become NaN or infinite are refused at
:meth:`ObsNormalizer.commit`, so that one bad observation cannot poison every later ``predict``.
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["JobMoments", "ObsNormalizer"]

_NON_FINITE = (
    "the pending observations hold NaN or inf entries (or values whose squares overflow float64): they were "
    "dropped and the statistics are unchanged. Check observations before accumulate(), as the algorithms do "
    "(sb3_policysearch.common.episode_buffer.check_observations)"
)


@dataclass
class JobMoments:
    """The pending observation sums of finished jobs (episodes), one row per job, of one statistics group.

    :param jobs: the job ids ``(m,)``.
    :param n: observations per job ``(m,)``.
    :param sums: their sums ``(m, *shape)`` (float64).
    :param sumsqs: the sums of their squares ``(m, *shape)``.
    """

    jobs: np.ndarray
    n: np.ndarray
    sums: np.ndarray
    sumsqs: np.ndarray


class _Moments:
    """Running mean and variance with Chan et al.'s parallel merge.

    Pending observations are summed per batch row (per VecEnv slot) without reductions, which keeps the
    per-step cost to three ufunc calls. When a row's job ends, :meth:`close_rows` moves the row's sums to a
    per-job table and zeroes the row; :meth:`commit` reduces the jobs' rows sorted by job id (then any open rows).
    A job's sums are elementwise float64 sums from zero, whatever slot it played in, and the reduction runs over
    the same array, so the statistics do not depend on how the jobs were laid out over slots or machines.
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
        self._closed: list[JobMoments] = []  # finished jobs' rows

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

    def close_rows(self, rows: list[int], jobs: list[int]) -> None:
        if self._sum is None or self._sumsq is None or self._n is None:
            return
        index = np.asarray(rows, dtype=np.int64)
        self._closed.append(
            JobMoments(
                np.asarray(jobs, dtype=np.int64), self._n[index], self._sum[index], self._sumsq[index]
            )  # fancy indexing copies
        )
        self._sum[index] = 0.0
        self._sumsq[index] = 0.0
        self._n[index] = 0.0

    def _closed_jobs(self) -> JobMoments:
        """The finished jobs' rows, as one table (in the order they were closed or added)."""
        if not self._closed:
            empty = np.zeros((0, *self.shape))
            return JobMoments(np.zeros(0, dtype=np.int64), np.zeros(0), empty, empty.copy())
        closed = self._closed
        return JobMoments(*(np.concatenate([getattr(c, f) for c in closed]) for f in ("jobs", "n", "sums", "sumsqs")))

    def take_jobs(self) -> JobMoments:
        jobs = self._closed_jobs()
        self._closed = []
        return jobs

    def add_jobs(self, jobs: JobMoments) -> None:
        self._closed.append(jobs)

    def discard(self) -> None:
        self._sum = self._sumsq = self._n = None
        self._closed = []

    def merged(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The statistics with the pending sums merged (Chan et al.), without changing anything yet.

        :return: mean, variance and count, or None when nothing is pending.
        :raises ValueError: when the pending sums or their totals are not finite.
        """
        jobs = self._closed_jobs()
        order = np.argsort(jobs.jobs, kind="stable")
        sums, sumsqs, counts = [jobs.sums[order]], [jobs.sumsqs[order]], [jobs.n[order]]
        if self._sum is not None and self._sumsq is not None and self._n is not None:
            open_rows = self._n > 0
            sums.append(self._sum[open_rows])
            sumsqs.append(self._sumsq[open_rows])
            counts.append(self._n[open_rows])
        n = float(np.concatenate(counts).sum())
        if n == 0:
            return None
        total, total_sq = np.concatenate(sums).sum(axis=0), np.concatenate(sumsqs).sum(axis=0)
        if not (np.isfinite(total).all() and np.isfinite(total_sq).all()):
            raise ValueError(_NON_FINITE)
        b_mean = total / n
        b_var = np.maximum(total_sq / n - b_mean**2, 0.0)
        count = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / count
        return self.mean + delta * n / count, m2 / count, count

    def commit(self) -> None:
        try:
            merged = self.merged()
        finally:
            self.discard()
        if merged is not None:
            self.mean, self.var, self.count = merged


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

    def _unique(self) -> list[_Moments]:
        """One entry per statistics group (shared keys are one group), in a fixed order."""
        return list({id(m): m for m in self.moments.values()}.values())

    def close_rows(self, rows: list[int], jobs: list[int]) -> None:
        """The jobs playing in ``rows`` have ended: set their pending sums aside, per job, and zero the rows for
        the next jobs (the merge at :meth:`commit` then follows job order, not slots).

        :param rows: batch rows (VecEnv slots).
        :param jobs: the job id of each row.
        """
        for m in self._unique():
            m.close_rows(rows, jobs)

    def pending_jobs(self) -> list[JobMoments]:
        """Take the finished jobs' pending sums out (one entry per statistics group), to merge them into another
        normaliser with :meth:`add_pending_jobs` (a remote worker's, into the driver's).

        :return: the per-job sums of each statistics group.
        """
        return [m.take_jobs() for m in self._unique()]

    def add_pending_jobs(self, pending: list[JobMoments]) -> None:
        """Add finished jobs' sums taken from a normaliser of the same space (:meth:`pending_jobs`); they merge at
        :meth:`commit` in job order, whatever the order they were added in.

        :param pending: one entry per statistics group.
        :raises ValueError: when the groups or shapes do not match this normaliser's.
        """
        unique = self._unique()
        if len(pending) != len(unique) or any(
            p.sums.shape[1:] != m.shape or p.sumsqs.shape != p.sums.shape or p.n.shape != p.jobs.shape
            for p, m in zip(pending, unique, strict=True)
        ):
            raise ValueError(
                f"pending observation sums of {len(pending)} groups with shapes "
                f"{[p.sums.shape[1:] for p in pending]} do not fit this normaliser's {[m.shape for m in unique]}"
            )
        for p, m in zip(pending, unique, strict=True):
            m.add_jobs(p)

    def frozen(self) -> ObsNormalizer:
        """A copy with the same statistics and nothing pending (what a remote worker normalises with).

        :return: the copy.
        """
        copy = deepcopy(self)
        copy.discard()
        return copy

    def commit(self) -> None:
        """Merge the pending observations into the statistics (``Chan et al.``'s parallel mean/variance merge).

        :raises ValueError: when the pending observations are not finite (they are dropped first, for every key,
            and the statistics stay as they were).
        """
        unique = self._unique()
        try:  # every group's merge is checked before any is applied
            merged = [m.merged() for m in unique]
        finally:
            self.discard()
        for m, stats in zip(unique, merged, strict=True):
            if stats is not None:
                m.mean, m.var, m.count = stats
        self._refresh()

    def discard(self) -> None:
        """Drop the pending observations (of a generation that failed): the statistics stay as they were."""
        for m in self.moments.values():
            m.discard()

    @property
    def count(self) -> float:
        """Number of observations merged so far (0 when there is nothing to normalise)."""
        return self.moments[self.keys[0]].count if self.keys else 0.0
