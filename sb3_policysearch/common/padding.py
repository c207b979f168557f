"""Padded steps out of SB3's own on-policy batches (PPO, A2C) on a ParameterSharingVecEnv.

A dead agent's slot pads until its copy resets (``infos[i]["active"] == False``); the package's algorithms leave
those steps out of their batch, SB3's cannot see them. :class:`ActiveRolloutBuffer` is SB3's ``RolloutBuffer``
that samples only the steps marked live, and :class:`PaddingMaskCallback` marks them (it reads the step's infos
in ``on_step``, which SB3 calls before it adds the step to the buffer)::

    PPO("MlpPolicy", env, rollout_buffer_class=ActiveRolloutBuffer).learn(n, callback=PaddingMaskCallback())

Returns and advantages are SB3's, computed over every row: a padded row never feeds a live one, since the step at
which an agent died is a ``done`` (GAE stops there) and the padding ends with one.
"""

from __future__ import annotations

from collections.abc import Generator

import numpy as np
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import RolloutBufferSamples

__all__ = ["ActiveRolloutBuffer", "PaddingMaskCallback"]


class ActiveRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` whose ``get`` yields only the rows :class:`PaddingMaskCallback` marked live.

    Arguments as ``RolloutBuffer``'s.
    """

    def reset(self) -> None:
        """Empty the buffer and its marks."""
        super().reset()
        self.live = np.ones((self.buffer_size, self.n_envs), dtype=bool)
        self.marked = np.zeros(self.buffer_size, dtype=bool)

    def get(self, batch_size: int | None = None) -> Generator[RolloutBufferSamples, None, None]:
        """Minibatches of the live rows, in a random order.

        :param batch_size: rows per minibatch (None: all live rows at once).
        :return: the minibatches.
        :raises ValueError: when rows were added without a mark (the callback is missing).
        """
        assert self.full, "the buffer is not full"
        if not self.marked.all():
            raise ValueError(
                "ActiveRolloutBuffer's rows were not marked: pass callback=PaddingMaskCallback() to learn() (it reads "
                "which slots are padding from the step's infos)"
            )
        if not self.generator_ready:  # one (n_envs * T, ...) array per field, as SB3's get makes them
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        live = np.flatnonzero(self.live.swapaxes(0, 1).reshape(-1))  # in swap_and_flatten's order
        indices = np.random.permutation(live)  # noqa: NPY002 - SB3's global generator (seeded by SB3), as its get
        size = max(len(indices), 1) if batch_size is None else int(batch_size)
        for start in range(0, len(indices), size):
            yield self._get_samples(indices[start : start + size])


class PaddingMaskCallback(BaseCallback):
    """Marks each step's live slots (``infos[i].get("active", True)``) in an :class:`ActiveRolloutBuffer`.

    :param verbose: verbosity.
    """

    def _on_step(self) -> bool:
        buffer = self.locals.get("rollout_buffer")
        if isinstance(buffer, ActiveRolloutBuffer):
            infos = self.locals["infos"]
            buffer.live[buffer.pos] = [info.get("active", True) for info in infos]
            buffer.marked[buffer.pos] = True
        return True
