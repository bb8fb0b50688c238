"""Per-episode random streams for the sampling estimators (EnKF, PF).

A sampling filter's estimate of an episode must not depend on which other episodes share
its batch, or on the batch size: otherwise a score changes with ``batch_size``, and a sweep
could not split a batch into chunks. So each batch row draws from a generator of its own,
re-keyed whenever the row starts an episode from the filter's seed and the episode's prior
mean. The prior mean is the env's draw from the episode's own seed (truth plus prior
noise), so it identifies the episode without the estimator being told its seed; the same
filter seed on the same episode gives the same draws in any batch, at any row.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class EpisodeStreams:
    """One ``numpy.random.Generator`` per batch row, keyed per episode (see module docstring).

    Parameters
    ----------
    seed
        The filter's seed; None draws fresh entropy once (kept in ``entropy``, so a run can
        be repeated).
    batch_size
        Rows B.

    Notes
    -----
    The draw methods loop over the rows asked for, one vectorized call per row (``N x d``
    numbers each): the loop is over generators, not arithmetic, and costs microseconds per
    row against the filter's milliseconds.
    """

    def __init__(self, seed: int | None, batch_size: int):
        self.entropy = np.random.SeedSequence(seed).entropy
        self.generators = [np.random.default_rng(np.random.SeedSequence(self.entropy, spawn_key=(row,)))
                           for row in range(int(batch_size))]

    def start(self, rows: NDArray[np.bool_], episode_keys: NDArray) -> None:
        """Re-key the ``rows (B,)`` from each row's ``episode_keys (B, d)`` (the prior mean)."""
        keys = np.ascontiguousarray(episode_keys, dtype=np.float64)
        for b in np.flatnonzero(rows):
            words = tuple(int(w) for w in keys[b].view(np.uint32))
            self.generators[b] = np.random.default_rng(np.random.SeedSequence(self.entropy, spawn_key=words))

    def _rows(self, rows: NDArray[np.bool_] | None) -> NDArray[np.int64]:
        return np.arange(len(self.generators)) if rows is None else np.flatnonzero(rows)

    def standard_normal(self, rows: NDArray[np.bool_] | None, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """Standard normals ``(R, *shape)`` for the rows in the mask ``rows (B,)`` (None: all)."""
        idx = self._rows(rows)
        out = np.empty((idx.size, *shape))
        for j, b in enumerate(idx):
            out[j] = self.generators[b].standard_normal(shape)
        return out

    def random(self, rows: NDArray[np.bool_] | None, shape: tuple[int, ...] = ()) -> NDArray[np.float64]:
        """Uniforms on [0, 1), ``(R, *shape)``, for the rows in the mask ``rows (B,)`` (None: all)."""
        idx = self._rows(rows)
        out = np.empty((idx.size, *shape))
        for j, b in enumerate(idx):
            out[j] = self.generators[b].random(shape)
        return out
