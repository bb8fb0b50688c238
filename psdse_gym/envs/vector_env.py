"""`DSEVectorEnv`: N episodes stepped in one batched call (native Gymnasium VectorEnv).

Sub-env i seeded with ``seed + i`` produces bit for bit the episode of a `DSEEnv` seeded
with ``seed + i``: each slot draws from its own generator, in the same order, and the
physics is the same batched code. Autoreset follows Gymnasium 1.x's next-step mode: the
step after a truncation resets that sub-env (its action is ignored, reward 0).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from psdse_gym.envs.config import EnvConfig
from psdse_gym.envs.dse_env import action_space_of, observation_space_of, reset_options
from psdse_gym.envs.engine import EpisodeEngine
from psdse_gym.envs.report_engine import ReportEngine
from psdse_gym.errors import ConfigError
from psdse_gym.validation import describe, integer


class DSEVectorEnv(VectorEnv):
    """Batched `DSEEnv` (same arguments, plus ``num_envs``); see `DSEEnv` for the spaces."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}
    #: What builds the validated arguments and the episodes (a subclass brings another truth).
    config_class: type[EnvConfig] = EnvConfig
    engine_class: type[ReportEngine] = EpisodeEngine

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs: Any):
        num_envs = integer("num_envs", num_envs, ConfigError, low=1)
        if render_mode is not None:
            raise ConfigError(
                f"{type(self).__name__} does not render (render_mode={render_mode!r}); use a scalar env "
                "(DSEEnv(render_mode='rgb_array'))"
            )
        # gym.make_vec passes a TimeLimit-style max_episode_steps; it shortens the episode here.
        max_steps = kwargs.pop("max_episode_steps", None)
        self.num_envs = num_envs
        self.render_mode = None
        self.config = self.config_class.build(**kwargs)
        if max_steps is not None:
            max_steps = integer("max_episode_steps", max_steps, ConfigError, low=1)
            reports = min(self.config.n_reports, max_steps)
            self.config = dataclasses.replace(self.config, episode_length_s=reports / self.config.pmu.rate_hz)
        self.engine = self.engine_class(self.config, batch_size=self.num_envs)
        self.single_observation_space = observation_space_of(self.engine)
        self.single_action_space = action_space_of(self.engine)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._all = np.arange(self.num_envs)
        self._started = False

    @property
    def model(self):
        """The batched `SystemModel` (B = num_envs), refreshed in place at every (auto)reset."""
        return self.engine.model

    @property
    def n_reports(self) -> int:
        """Scored reports (steps) per episode of every sub-env."""
        return self.config.n_reports

    @property
    def np_randoms(self) -> list[np.random.Generator]:
        """One generator per sub-env."""
        if self._rngs is None:
            self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        return self._rngs

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if seed is None:
            self._rngs = self.np_randoms  # continue each sub-env's stream (fresh if never seeded)
        else:
            self._rngs = [seeding.np_random(s)[0] for s in self._seeds(seed)]
        scenarios, scales = reset_options(options, self.num_envs)
        self.engine.reset(self._all, self._rngs, scenarios, scales)
        self._autoreset[:] = False
        self._started = True
        return self.engine.observation(), self._reset_infos(self._all)

    def _seeds(self, seed: Any) -> list[int | None]:
        """One seed per sub-env: ``seed + i`` for an integer, or a list of ``num_envs`` (ints or None).

        Gymnasium's rule for a seed (an integer >= 0, not a bool or a float), checked here so
        that the error names the argument and the sub-env.
        """
        wanted = f"seed must be None, an integer >= 0 or a list of {self.num_envs} of them (one per env)"
        if _is_seed(seed):
            return [int(seed) + i for i in range(self.num_envs)]
        if not isinstance(seed, (list, tuple)):
            raise ConfigError(f"{wanted}, got {describe(seed)}")
        if len(seed) != self.num_envs:
            raise ConfigError(f"{len(seed)} seeds for {self.num_envs} envs: {wanted}")
        for i, s in enumerate(seed):
            if s is not None and not _is_seed(s):
                raise ConfigError(f"{wanted}; entry {i} is {describe(s)}")
        return [None if s is None else int(s) for s in seed]

    def _reset_infos(self, rows: NDArray[np.int64]) -> dict[str, Any]:
        return self._batched_infos(self.engine.reset_info(rows), rows)

    def _batched_infos(self, values: dict[str, Any], rows: NDArray[np.int64]) -> dict[str, Any]:
        """Gymnasium's vector info: each key ``(num_envs, ...)`` filled at ``rows``, with its
        ``_key`` mask (lists become object arrays)."""
        infos: dict[str, Any] = {}
        present = np.isin(self._all, rows)
        for key, value in values.items():
            if isinstance(value, list):
                full = np.full(self.num_envs, None, dtype=object)
                for j, r in enumerate(np.asarray(rows).tolist()):
                    full[r] = value[j]
            else:
                value = np.asarray(value)
                full = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
                full[rows] = value
            infos[key] = full
            infos[f"_{key}"] = present
        return infos

    def step(self, actions: NDArray):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        resetting = np.flatnonzero(self._autoreset)
        stepping = np.flatnonzero(~self._autoreset)
        rewards = np.zeros(self.num_envs)
        truncations = np.zeros(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        if stepping.size:
            a = self.engine.check_actions(actions, self._all, finite=False)  # shape of the whole batch
            a = self.engine.check_actions(a[stepping], stepping)  # finiteness of the rows scored
            reward, info = self.engine.score(a, stepping)
            rewards[stepping] = reward
            truncations[stepping] = self.engine.advance(stepping)
            infos.update(self._batched_infos(info, stepping))
        ended = np.flatnonzero(truncations)
        if ended.size:  # the truth is told only once the episode is over
            infos.update(self._batched_infos(self.engine.episode_info(ended), ended))
        if resetting.size:
            self.engine.reset(resetting, [self.np_randoms[r] for r in resetting])
            infos.update(self._reset_infos(resetting))
        self._autoreset = truncations.copy()
        observations = self.engine.observation()
        return observations, rewards, np.zeros(self.num_envs, dtype=bool), truncations, infos


def _is_seed(value: Any) -> bool:
    """An integer >= 0 (numpy integers too), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= 0
