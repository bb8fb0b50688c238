"""`DSEEnv`: one episode of dynamic state estimation as a Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from psdse_gym.dynamics.events import Scenario
from psdse_gym.envs.config import EnvConfig
from psdse_gym.envs.engine import EpisodeEngine
from psdse_gym.envs.report_engine import ACTION_BOUND, Z_BOUND, ReportEngine
from psdse_gym.errors import ConfigError
from psdse_gym.validation import describe, real


def observation_space_of(engine: ReportEngine) -> spaces.Dict:
    """The observation space of one episode slot."""
    cfg = engine.config
    return spaces.Dict(
        {
            "z": spaces.Box(-Z_BOUND, Z_BOUND, shape=(engine.n_channels,), dtype=cfg.dtype),
            "mask": spaces.MultiBinary(engine.n_channels),
            "stage": spaces.Discrete(cfg.max_stages),
            "t_s": spaces.Box(0.0, cfg.episode_length_s, shape=(1,), dtype=cfg.dtype),
        }
    )


def action_space_of(engine: ReportEngine) -> spaces.Box:
    """The action space of one episode slot: the engine's scored state (classical: [delta (rad), omega (rad/s)])."""
    return spaces.Box(-ACTION_BOUND, ACTION_BOUND, shape=(engine.n_states,), dtype=np.float64)


def reset_options(options: dict | None, batch: int) -> tuple[list, list]:
    """Per-slot fixed scenarios and load scales from ``options`` (``scenario``, ``load_scale``).

    Each option is one value for every slot or a list of ``batch`` (one per slot); None
    leaves the slot to the sampler. A load scale without a scenario keeps the sampler's
    scenario draw (the same draws from the generator) at the given loading.
    `ConfigError` names a bad option.
    """
    if options is None:
        return [None] * batch, [None] * batch
    if not isinstance(options, dict):
        raise ConfigError(
            f"reset options must be a dict with keys 'scenario' and/or 'load_scale', got {describe(options)}"
        )
    unknown = [key for key in options if key not in RESET_OPTIONS]
    if unknown:
        raise ConfigError(f"unknown reset options {unknown}; use 'scenario' and/or 'load_scale'")
    scenarios = _per_slot("scenario", options.get("scenario"), batch, "scenarios", "Scenario")
    for i, scenario in enumerate(scenarios):
        if scenario is not None and not isinstance(scenario, Scenario):
            where = "" if batch == 1 else f" (entry {i})"
            raise ConfigError(
                f"reset option scenario{where} must be a Scenario or None (or a list of {batch}, one per env), "
                f"got {describe(scenario)}"
            )
    scales = _per_slot("load_scale", options.get("load_scale"), batch, "load scales", "number")
    for i, scale in enumerate(scales):
        if scale is not None:
            where = "" if batch == 1 else f" (entry {i})"
            scales[i] = real(f"reset option load_scale{where}", scale, ConfigError, low=0.0, low_open=True)
    return scenarios, scales


#: The keys ``reset(options=...)`` takes.
RESET_OPTIONS = ("scenario", "load_scale")


def _per_slot(name: str, value: Any, batch: int, plural: str, singular: str) -> list:
    """One value per slot: a list / tuple / 1-d array of ``batch``, or one value for all."""
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        return [value] * batch
    if len(value) != batch:
        raise ConfigError(
            f"reset option {name} gives {len(value)} {plural} for {batch} envs; give one {singular} "
            f"or a list of {batch}"
        )
    return list(value)


class DSEEnv(gym.Env):
    """Dynamic state estimation of a multi-machine power system from noisy PMU reports.

    ## Description

    The truth is a classical-machine swing simulation of ``case`` (Kron-reduced network,
    constant-impedance loads) through a disturbance: a fault, cleared after some cycles,
    usually by tripping a line, with a small mechanical-power noise held over each report.
    Each step is one PMU report; the agent answers with its estimate of every generator's
    rotor angle and speed at the time of that report.

    ## Action Space

    ``Box(-1e3, 1e3, (2n,), float64)``: ``[delta_1..delta_n (rad), dw_1..dw_n (rad/s)]``,
    rotor angles in the synchronous frame (any branch: errors are wrapped) and speed
    deviations from synchronous speed. Non-finite or mis-shaped actions raise `ActionError`
    (naming the env of a batch and the state). A finite entry beyond the Box is clipped to
    ``+-1e3`` before scoring (Gymnasium's ``ClipAction``): the reward and the ``errors`` of
    the episode's truth are those of the clipped action, so a diverging estimate scores a
    bounded, finite reward, never ``-inf``. The action does not change the future: this is
    estimation, not control.

    ## Observation Space

    ``Dict``:

    =======  ========================  ======================================================
    key      space                     meaning
    =======  ========================  ======================================================
    z        Box(m,) dtype             measurements (layout: ``model.layout.names``): terminal
                                       P, Q (pu), bus Vm (pu), Va (rad), [branch I (pu, rad)];
                                       0 where the channel did not arrive
    mask     MultiBinary(m)            1 where the channel arrived and exists in this stage
    stage    Discrete(max_stages)      telemetered network stage (index into the model's stages)
    t_s      Box(0, length, (1,))      time of this report, s
    =======  ========================  ======================================================

    ## Rewards

    ``-mean_i [(wrap(delta_hat_i - delta_i) / s_delta)^2, ((dw_hat_i - dw_i) / s_dw)^2]``
    over the 2n states, with scales ``reward_scale = (0.01 rad, 0.01 rad/s)``. A perfect
    estimate scores 0; the worst is bounded, as the angle error is wrapped into ``[-pi, pi]``
    and the speed error of the clipped action is at most ``1e3 + |dw_i|``:
    ``reward >= -((pi / s_delta)^2 + ((1e3 + max_i |dw_i|) / s_dw)^2) / 2``. The reward is
    the training signal of learners that want one; the evaluation harness scores from the
    episode's truth and never shows an estimator rewards.

    ## Step info

    While the episode runs: ``t_s``, ``report`` (index) and ``stage`` (telemetered), nothing
    that depends on the truth. The step that ends the episode adds the truth: ``true_states
    (T, 2n)``, ``errors (T, 2n)`` (each action minus the truth, angles wrapped),
    ``phases (T,)`` (indices into `psdse_gym.dynamics.stages.PHASES`), ``true_stages (T,)``
    and the ``scenario``. With ``reveal_truth=True`` every step's info also holds the
    ``true_state`` of the report just scored (supervised learning; the harness refuses it).

    ## Starting State

    The pre-disturbance equilibrium of the drawn operating point. ``reset``'s ``info`` has
    ``prior_mean`` (the truth plus N(0, prior_cov) noise), ``prior_cov`` and the
    ``load_scale``; the model (``env.unwrapped.model``) holds the prior too.

    ## Episode End

    1. Termination: never (estimation does not fail the episode).
    2. Truncation: after ``episode_length_s * rate_hz`` scored reports.

    ## Arguments

    ``case`` (name, path or `Case`), ``pmu`` (`PMUConfig` or dict), ``sampler``
    (`ScenarioSampler`), ``scenario`` (a fixed `Scenario` instead of a sampler),
    ``episode_length_s``, ``substeps_per_report`` (RK4 steps per report, default 8),
    ``process_noise_pu`` (std of the truth's mechanical-power noise, pu, default 1e-3),
    ``prior_std`` ((rad, rad/s)), ``model_error`` (`ModelError`, dict or True: the truth's
    H, x'_d, D and loads differ per episode from the nominal ones the model holds),
    ``dtype`` ("float64" or "float32" for ``z`` and ``t_s``), ``reward_scale``,
    ``max_stages``, ``stage_telemetry`` (False: the observed stage is always 0, the model
    holds the pre-disturbance network and offers the sampler's ``candidates``),
    ``reveal_truth`` (see Step info), ``render_mode`` ("rgb_array"). Benchmark task
    variants: `psdse_gym.envs.tasks`. ``reset(options={"scenario": Scenario,
    "load_scale": float})`` fixes one episode: ``scenario`` fixes the disturbance (loading
    1.0 unless ``load_scale`` is given), ``load_scale`` alone keeps the sampler's disturbance
    draw at that loading (the generator's draws are the same as without it); a vector env
    takes one value for all sub-envs or a list of ``num_envs``. A bad argument or option
    raises `ConfigError` naming it (a bad ``pmu`` field: `MeasurementError`).

    ## Version History

    * v1: no truth in step info until the episode ends; the model reveals stages as they are
      telemetered and offers candidate networks without telemetry; model error perturbs the
      truth (H, x'_d, D, loads) instead of the model; the process noise is a held
      mechanical-power noise with its exact Q; IEEE 14 machine data from Kodsi & Canizares on
      the system base; WSCC 9 damping as printed in the paper's Table I; observation key
      ``t`` renamed ``t_s``; ``reset``'s ``load_scale`` holds without a ``scenario`` too;
      actions beyond the Box are scored as the bound (a finite reward, not ``-inf``); bad
      arguments raise `ConfigError` at ``gym.make``, and so does a case whose operating point
      is not a stable equilibrium (`CaseError`).
    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    #: What builds the validated arguments and the episodes (a subclass brings another truth).
    config_class: type[EnvConfig] = EnvConfig
    engine_class: type[ReportEngine] = EpisodeEngine

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {describe(render_mode)}"
            )
        self.render_mode = render_mode
        self.config = self.config_class.build(**kwargs)
        self.engine = self.engine_class(self.config, batch_size=1)
        self.observation_space = observation_space_of(self.engine)
        self.action_space = action_space_of(self.engine)
        self._rows = np.array([0])
        self._estimates: list[NDArray[np.float64]] = []
        self._started = False

    @property
    def model(self):
        """The `SystemModel` an estimator may use (a batch of one, refreshed at every reset)."""
        return self.engine.model

    @property
    def n_reports(self) -> int:
        """Scored reports (steps) per episode."""
        return self.config.n_reports

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scenarios, scales = reset_options(options, 1)
        self.engine.reset([0], [self.np_random], scenarios, scales)
        self._estimates = []
        self._started = True
        info = {key: value[0] for key, value in self.engine.reset_info([0]).items()}
        return self._observe(), info

    def _observe(self) -> dict[str, Any]:
        obs = self.engine.observation(self._rows)
        return {"z": obs["z"][0], "mask": obs["mask"][0], "stage": int(obs["stage"][0]), "t_s": obs["t_s"][0]}

    def step(self, action: NDArray):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.engine.k[0] >= self.engine.n_reports:
            raise RuntimeError("the episode is over (truncated); call reset()")
        a = self.engine.check_actions(action, self._rows)
        reward, info = self.engine.score(a, self._rows)
        truncated = bool(self.engine.advance(self._rows)[0])
        if self.render_mode is not None:
            self._estimates.append(a[0].copy())
        info = {key: value[0] for key, value in info.items()}
        if truncated:  # the truth is told only once the episode is over
            info.update({key: value[0] for key, value in self.engine.episode_info(self._rows).items()})
        return self._observe(), float(reward[0]), False, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        """Angles relative to the centre of inertia and speeds so far, estimated and (once the
        episode is over) actual, one colour per machine, as an RGB array (`psdse_gym.envs.render`).

        The truth is drawn only after the episode's last step, as the step info tells it: a
        frame during an episode must not show what the agent is estimating.
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        from psdse_gym.envs.render import frame_figure, frame_rgb

        engine = self.engine
        k = int(engine.k[0])
        truths = engine.x_true[0, : k + 1] if k >= engine.n_reports else None
        estimates = np.array(self._estimates) if self._estimates else np.empty((0, 2 * engine.n_machines))
        fig = frame_figure(self.config.case.name, engine.t_s[: k + 1], estimates, truths,
                           self.model.system.m_inertia[0])
        return frame_rgb(fig)
