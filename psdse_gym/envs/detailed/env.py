"""`DetailedDSEEnv` and its native vector env: DSE of machines with exciters and governors."""

from __future__ import annotations

from psdse_gym.envs.detailed.config import DetailedEnvConfig
from psdse_gym.envs.detailed.engine import DetailedEpisodeEngine
from psdse_gym.envs.dse_env import DSEEnv
from psdse_gym.envs.vector_env import DSEVectorEnv


class DetailedDSEEnv(DSEEnv):
    """Dynamic state estimation of a power system with detailed machines, exciters and governors.

    ## Description

    The truth is the case's PSS/E dynamic data simulated in full
    (`psdse_gym.dynamics.detailed`: GENROU / GENSAL machines with their exciters, governors and
    stabilizers, the algebraic network solved at every RK4 stage) through a random fault, its
    clearing and a line trip, at the case's operating point, with a small mechanical-power
    noise held over each report. Each step is one PMU report; the agent answers with its
    estimate of the state of the *estimator model* the task names (``estimator_model``):
    ``"exact"`` (the plant's own models), ``"two-axis"``, ``"classical"`` or ``"unknown-input"``
    (`psdse_gym.detailed_model`).

    ## Action Space

    ``Box(-1e3, 1e3, (N,), float64)``: the estimator model's state, in the order of
    ``env.unwrapped.model.state_names`` (``"<MODEL>@<bus>:<id>.<state>"``), units as each model
    states them: rotor angles rad (synchronous frame, errors wrapped), speeds pu (1.0 =
    synchronous), EMFs, fluxes and control states pu on the machine base. ``model.state_kinds``
    says which is which; ``model.angle_index`` / ``model.speed_index`` give each machine's
    angle and speed in generator order.

    ## Observation Space

    As `DSEEnv`: ``z`` (the PMU channels of ``model.layout.names``: terminal P, Q, bus voltage
    phasors, [branch currents], [each PMU bus's frequency deviation (Hz) and ROCOF (Hz/s) with
    ``frequency``]), ``mask``, the telemetered ``stage`` (0 throughout without stage
    telemetry) and ``t_s``.

    ## Rewards

    ``-mean_i ((x_hat_i - x_i) / s_i)^2`` over the N states (angles wrapped), with the scale
    ``s_i`` of the state's kind: ``reward_scale = (0.01 rad, 0.01 rad/s)`` for the angles and
    speeds (a speed's scale in pu is ``0.01 / omega_s``), ``state_reward_scale_pu = 0.01`` for
    every other state. The estimator model's states are matched to the plant's by kind, unit and
    state name; those that are not the plant's quantity (`NOT_THE_PLANTS`: the classical angle,
    of E' behind x'_d; the two-axis E'_d; the unknown-input P_m) are not scored (NaN truth).

    ## Step info

    As `DSEEnv`: ``t_s``, ``report``, ``stage`` while the episode runs; the truth
    (``true_states (T, N)``, ``errors (T, N)``, ``phases``, ``true_stages``, ``scenario``) and
    the RMSE of each kind of state (``rmse_angle_rad``, ``rmse_speed_pu``, ``rmse_machine_pu``,
    ``rmse_exciter_pu``, ``rmse_governor_pu``, ``rmse_stabilizer_pu``, those the model has) with
    the last step.

    ## Starting State

    The pre-disturbance equilibrium. ``reset``'s ``info`` has ``prior_mean`` (the estimator
    model's own equilibrium plus N(0, prior_cov) noise: ``prior_std`` for angles and speeds,
    ``state_prior_std_pu = 0.01`` for the others) and ``prior_cov``.

    ## Episode End

    Truncation after ``episode_length_s * rate_hz`` reports; no termination.

    ## Arguments

    ``case`` (a case with dynamic records: ``"kundur"``, ``"ieee39_detailed"``),
    ``estimator_model``, ``state_prior_std_pu``, ``state_reward_scale_pu``, and `DSEEnv`'s
    ``pmu``, ``sampler`` (its ``load_scale_range`` must be (1, 1):
    `psdse_gym.envs.detailed.config.nominal_sampler`), ``scenario``, ``episode_length_s``,
    ``substeps_per_report``, ``process_noise_pu``, ``prior_std``, ``dtype``, ``reward_scale``,
    ``max_stages``, ``reveal_truth``, ``model_error`` (the plant's H, D, machine reactances and
    loads drawn per episode, `psdse_gym.cases.perturb_parameters`; the estimator model keeps the
    case's data), ``stage_telemetry`` (False: `model.candidates` holds the candidate networks,
    `psdse_gym.envs.detailed.candidates`), ``frequency`` (each PMU's frequency and ROCOF,
    `psdse_gym.measurements.config.FrequencyChannels`). Not available here: rendering.

    ## Version History

    * v1: initial release.
    """

    metadata = {"render_modes": [], "render_fps": 4}
    config_class = DetailedEnvConfig
    engine_class = DetailedEpisodeEngine


class DetailedDSEVectorEnv(DSEVectorEnv):
    """Batched `DetailedDSEEnv` (same arguments, plus ``num_envs``); sub-env i seeded ``seed + i``
    is the `DetailedDSEEnv` episode of that seed: the same draws, the same truth to rounding (a
    batch pads its episodes' stage factors to the widest, which changes the order of some sums)."""

    config_class = DetailedEnvConfig
    engine_class = DetailedEpisodeEngine
