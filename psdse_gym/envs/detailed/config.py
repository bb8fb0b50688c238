"""`DetailedEnvConfig`: the validated arguments of the detailed-dynamics envs.

The classical `EnvConfig`'s arguments (case, PMUs, sampler, length, sub-steps, process noise,
prior and reward scales of the rotor angles and speeds, ...) plus the estimator-model choice
and the scales of the other states. See `psdse_gym.envs.detailed.env.DetailedDSEEnv`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

from psdse_gym.cases import Case
from psdse_gym.detailed_model import ESTIMATOR_MODELS
from psdse_gym.envs.config import EnvConfig
from psdse_gym.envs.sampler import FixedScenario, ScenarioSampler
from psdse_gym.errors import ConfigError
from psdse_gym.measurements.config import FrequencyChannels
from psdse_gym.validation import describe, real

#: The detailed envs run at the case's operating point: the sampler draws the disturbance only.
NOMINAL_LOADING = (1.0, 1.0)


def nominal_sampler(sampler: ScenarioSampler | None = None) -> ScenarioSampler:
    """``sampler`` (default `ScenarioSampler`) drawing at the case's own loading."""
    return dataclasses.replace(ScenarioSampler() if sampler is None else sampler, load_scale_range=NOMINAL_LOADING)


@dataclass(frozen=True)
class DetailedEnvConfig(EnvConfig):
    """`EnvConfig` plus the estimator model and the scales of the states other than angle and speed.

    Attributes
    ----------
    estimator_model
        One of `ESTIMATOR_MODELS`: the models the estimators' `DetailedSystemModel` holds.
    state_prior_std_pu, state_reward_scale_pu
        Prior standard deviation and reward scale of every state that is not a rotor angle or
        speed (EMFs, fluxes, exciter and governor states; pu on the machine base). The angles'
        and speeds' are ``prior_std`` and ``reward_scale`` as in the classical envs (rad, rad/s;
        the speeds, held in pu, are scaled by ``1 / omega_s``).
    frequency
        Each PMU's frequency and ROCOF channels after the phasor channels
        (`psdse_gym.measurements.config.FrequencyChannels`), or None (default) for none.
    """

    estimator_model: str = "exact"
    state_prior_std_pu: float = 0.01
    state_reward_scale_pu: float = 0.01
    frequency: FrequencyChannels | None = None

    @classmethod
    def build(
        cls,
        case: str | os.PathLike | Case = "kundur",
        estimator_model: str = "exact",
        state_prior_std_pu: float = 0.01,
        state_reward_scale_pu: float = 0.01,
        sampler: ScenarioSampler | FixedScenario | None = None,
        frequency: FrequencyChannels | dict | bool | None = None,
        **kwargs: Any,
    ) -> DetailedEnvConfig:
        """Check the arguments; `ConfigError` names a bad one (see `EnvConfig.build` for the shared ones)."""
        if sampler is None and kwargs.get("scenario") is None:
            sampler = nominal_sampler()
        if isinstance(sampler, ScenarioSampler) and tuple(sampler.load_scale_range) != NOMINAL_LOADING:
            raise ConfigError(
                f"sampler.load_scale_range must be {NOMINAL_LOADING} on the detailed envs (they run at the case's "
                f"operating point), got {sampler.load_scale_range}; use nominal_sampler(sampler)"
            )
        if isinstance(sampler, FixedScenario) and sampler.load_scale != 1.0:
            raise ConfigError(
                f"a fixed scenario's load_scale must be 1.0 on the detailed envs, got {sampler.load_scale}"
            )
        if estimator_model not in ESTIMATOR_MODELS:
            raise ConfigError(f"estimator_model must be one of {ESTIMATOR_MODELS}, got {describe(estimator_model)}")
        base = EnvConfig.build(case=case, sampler=sampler, **kwargs)
        if not base.case.dynamics:
            raise ConfigError(
                f"case {base.case.name!r} has no dynamic records; the detailed envs need PSS/E dynamic data "
                "(psdse_gym.cases.detailed_cases())"
            )
        return cls(
            **{f.name: getattr(base, f.name) for f in dataclasses.fields(EnvConfig)},
            estimator_model=estimator_model,
            state_prior_std_pu=real("state_prior_std_pu", state_prior_std_pu, ConfigError, low=0.0, low_open=True),
            state_reward_scale_pu=real(
                "state_reward_scale_pu", state_reward_scale_pu, ConfigError, low=0.0, low_open=True
            ),
            frequency=FrequencyChannels.parse(frequency),
        )
