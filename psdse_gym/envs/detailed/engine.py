"""`DetailedEpisodeEngine`: B episode slots whose truth is a detailed (PSS/E-data) simulation.

Resetting a set of slots draws, per slot from its generator and in this order: the
disturbance (the sampler, at the case's operating point), the plant's parameters where the
config has a `ModelError` (`psdse_gym.cases.perturb_parameters`: H, D and the reactances of
every machine record and every load; a draw whose power flow or initialization fails is drawn
again), the truth's process noise (a mechanical-power error held over each report, as in the
classical engine), the measurement errors and the prior. The truths of the slots reset
together are simulated in one batched RK4 run
(`psdse_gym.dynamics.detailed.integrate.DetailedIntegrator`) and measured through the plant's
network (`psdse_gym.dynamics.detailed.measurement`). With a `ModelError` every episode's plant
has parameters of its own and is simulated on its own, one run per slot: a reset of B slots
costs B single-slot resets. The estimator's model keeps the case's nominal data.

What is scored is the estimator model's state (`DetailedSystemModel`): each of its states is
matched by kind, unit and state name (`StateLayout.shared_keys`) to the plant's, and ``x_true``
holds the plant's states in the estimator's layout. A state that is not the plant's quantity of
that name (`NOT_THE_PLANTS`: the classical model's angle, of E' behind x'_d rather than the
rotor's; the two-axis E'_d once ``x'_q = x'_d``; the unknown-input P_m, not a state of the
plant) is not scored: its ``x_true`` and errors are NaN, the reward averages the others
(`scored_index`) and the harness's NEES is that of their block.

The observation, step info, scoring and the truth told at the episode's end are
`ReportEngine`'s, the same as on the classical envs; the end-of-episode info adds the RMSE of
each kind of state (``rmse_angle_rad``, ``rmse_speed_pu``, ``rmse_machine_pu``, ...).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.detailed_model import NOT_THE_PLANTS, DetailedSystemModel, estimator_records
from psdse_gym.dynamics.detailed.inputs import EFDIN, PMIN
from psdse_gym.dynamics.detailed.integrate import DetailedIntegrator
from psdse_gym.dynamics.detailed.measurement import detailed_measurement_matrices, measure_frequency
from psdse_gym.dynamics.detailed.system import STATE_KINDS, DetailedSystem, build_detailed_system
from psdse_gym.dynamics.events import Scenario
from psdse_gym.dynamics.simulate import out_of_step
from psdse_gym.envs.candidates import sampler_candidates
from psdse_gym.envs.detailed.candidates import detailed_candidates
from psdse_gym.envs.detailed.config import DetailedEnvConfig
from psdse_gym.envs.report_engine import Z_BOUND, ReportEngine
from psdse_gym.errors import CaseError, ConfigError, PowerFlowError, ScenarioError, SimulationError
from psdse_gym.grid.powerflow import PowerFlowResult, solve_power_flow
from psdse_gym.measurements.config import FREQUENCY_KINDS
from psdse_gym.measurements.layout import build_layout
from psdse_gym.measurements.noise import draw_episode_errors
from psdse_gym.measurements.phasors import MeasurementMatrices, measure_sources

logger = logging.getLogger(__name__)

#: Redraws allowed per slot before a reset gives up on finding a stable episode.
MAX_DRAWS = 200
#: Unit of each kind of state (`STATE_KINDS`), for the per-kind RMSE keys of the episode's end.
KIND_UNITS = {"angle": "rad", "speed": "pu", "machine": "pu", "stabilizer": "pu", "exciter": "pu", "governor": "pu"}


@dataclass(frozen=True, eq=False)
class _Draw:
    scenario: Scenario
    power_noise_pu: NDArray[np.float64]  # (T, n) system base, generator order
    plant: DetailedSystem | None = None  # one row, its own parameters: a ModelError draw's
    case: Case | None = None  # ... and its case and operating point
    power_flow: PowerFlowResult | None = None


class DetailedEpisodeEngine(ReportEngine):
    """B detailed episode slots stepped together (see the module docstring)."""

    def __init__(self, config: DetailedEnvConfig, batch_size: int):
        if not isinstance(config, DetailedEnvConfig):
            raise ConfigError(f"DetailedEpisodeEngine needs a DetailedEnvConfig, got {type(config).__name__}")
        self.config = config
        self.batch_size = int(batch_size)
        case = config.case
        self.layout = build_layout(case, config.pmu, config.frequency)
        self.n_channels = self.layout.n_channels
        self.n_reports = config.n_reports
        self.t_s = np.arange(self.n_reports + 1) / config.pmu.rate_hz
        self._power_flow = solve_power_flow(case)
        self._model_records = estimator_records(case.dynamics, config.estimator_model)
        quiet = [Scenario(())]
        plant = build_detailed_system(case, quiet, self._power_flow)
        model = build_detailed_system(case, quiet, self._power_flow, records=self._model_records)
        self.n_machines = plant.n_machines
        self.omega_s_rad_s = plant.omega_s_rad_s
        self._plant_h_s = np.empty(self.n_machines)  # generator order, for the centre of inertia
        self._plant_h_s[plant.machine_order] = plant.h_s
        self.truth_index = _shared_states(plant, model, NOT_THE_PLANTS[config.estimator_model])
        self.scored_index = np.flatnonzero(self.truth_index >= 0)
        states = model.layout
        self.state_names, self.state_kinds = states.names, states.kinds
        self.n_states = len(states.names)
        self.angle_index, self.speed_index = states.angle_index, states.speed_index
        self.reward_scale_per_state = self._per_kind(config.reward_scale, config.state_reward_scale_pu)
        self._prior_std = self._per_kind(config.prior_std, config.state_prior_std_pu)
        self.model = self._new_model(model)
        self._model_stages = self._new_model(model)
        self._candidates = None
        if not config.stage_telemetry:
            events = sampler_candidates(config.sampler, case)
            self._candidates = detailed_candidates(case, self._power_flow, self._model_records, events, self.layout)
            self.model.candidates = self._new_model(model, self._candidates.n_slots)
            self.model.candidate_labels = self._candidates.labels
        self._allocate_slots()

    def _new_model(self, system: DetailedSystem, n_stages: int | None = None) -> DetailedSystemModel:
        cfg = self.config
        return DetailedSystemModel(
            system, self.layout, n_stages or cfg.max_stages, self.batch_size, cfg.pmu.report_interval_s,
            cfg.substeps_per_report,
            cfg.process_noise_pu, noise_distribution=cfg.pmu.noise_distribution, student_t_dof=cfg.pmu.student_t_dof,
        )

    def _per_kind(self, shaft: tuple[float, float], other_pu: float) -> NDArray[np.float64]:
        """``(N,)`` a scale per state: angles rad, speeds rad/s converted to pu, the others ``other_pu``."""
        value = {"angle": shaft[0], "speed": shaft[1] / self.omega_s_rad_s}
        return np.array([value.get(kind, other_pu) for kind in self.state_kinds])

    # ------------------------------------------------------------------ the state
    def state_label(self, j: int) -> str:
        return f"{self.state_names[j]} ({self.state_kinds[j]})"

    @property
    def action_description(self) -> str:
        return f"the {self.n_states} states of the {self.config.estimator_model!r} estimator model (model.state_names)"

    def to_angle_speed(self, errors: NDArray) -> NDArray:
        """Errors ``(..., N)`` as rotor angles (rad) and speed deviations (rad/s), ``(..., 2n)``."""
        return np.concatenate([errors[..., self.angle_index], errors[..., self.speed_index] * self.omega_s_rad_s], -1)

    # ------------------------------------------------------------------ draws
    def _draw(self, rng: np.random.Generator, scenario: Scenario | None) -> _Draw:
        cfg = self.config
        if scenario is None:
            scenario, scale = cfg.sampler.sample(rng, cfg.case, cfg.pmu.report_interval_s)
            if scale != 1.0:
                raise ConfigError(f"the sampler drew load scale {scale}; the detailed envs run at 1.0")
        plant = case = power_flow = None
        if cfg.model_error is not None:
            plant, case, power_flow = self._perturbed_plant(rng, scenario)
        noise = rng.standard_normal((self.n_reports, self.n_machines)) * cfg.process_noise_pu
        return _Draw(scenario, noise, plant, case, power_flow)

    def _perturbed_plant(
        self, rng: np.random.Generator, scenario: Scenario
    ) -> tuple[DetailedSystem, Case, PowerFlowResult]:
        """A plant of ``scenario`` with parameters drawn by the config's `ModelError`."""
        last: Exception | None = None
        for _ in range(MAX_DRAWS):
            case = self.config.model_error.perturb(self.config.case, rng)
            try:
                power_flow = solve_power_flow(case)
                return self._plant([scenario], case, power_flow), case, power_flow
            except (PowerFlowError, SimulationError) as exc:  # no operating point, a limit hit: draw again
                last = exc
        raise SimulationError(
            f"no valid perturbed plant after {MAX_DRAWS} draws of {self.config.model_error!r}; the last failed with "
            f"{type(last).__name__}: {last}"
        ) from last

    def _plant(
        self, scenarios: Sequence[Scenario], case: Case | None = None, power_flow: PowerFlowResult | None = None
    ) -> DetailedSystem:
        """The plant of ``scenarios`` on ``case`` (default the config's, at its own operating point)."""
        if case is None:
            case, power_flow = self.config.case, self._power_flow
        system = build_detailed_system(case, list(scenarios), power_flow)
        if system.n_stages > self.config.max_stages:
            raise ScenarioError(
                f"a scenario has {system.n_stages} network stages; this env allows {self.config.max_stages} "
                "(raise max_stages)"
            )
        return system

    def _simulate(self, draws: Sequence[_Draw]) -> tuple[list[DetailedSystem], NDArray, NDArray[np.bool_]]:
        """The plant of each draw (one row each), their truth ``(b, T+1, N_plant)`` and which lost synchronism.

        Draws of the case's own parameters run together in one batched run; a `ModelError`
        draw's plant has parameters of its own and runs alone.
        """
        if self.config.model_error is None:
            plant = self._plant([d.scenario for d in draws])
            x, lost = self._run(plant, draws)
            return [plant.take(np.array([i])) for i in range(len(draws))], x, lost
        runs = [self._run(d.plant, [d]) for d in draws]
        x, lost = (np.concatenate(parts) for parts in zip(*runs))
        return [d.plant for d in draws], x, lost

    def _run(self, plant: DetailedSystem, draws: Sequence[_Draw]) -> tuple[NDArray, NDArray[np.bool_]]:
        """The truth ``(b, T+1, N_plant)`` of ``plant``'s b rows under the draws' noise, and which lost synchronism."""
        cfg = self.config
        integrator = DetailedIntegrator(plant, cfg.dt_s)
        # System-base noise per generator -> the machines' own base, internal order.
        noise = np.stack([d.power_noise_pu for d in draws])[:, :, plant.machine_order] / plant.mbase_ratio
        x = np.full((len(draws), self.n_reports + 1, plant.x0.shape[1]), np.nan)
        x[:, 0] = integrator.x
        lost = np.zeros(len(draws), dtype=bool)
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(self.n_reports):
                integrator.p_mech_offset_pu = noise[:, k]
                x[:, k + 1] = integrator.step(cfg.substeps_per_report)
                lost |= out_of_step(x[:, k + 1], plant.layout.angle_index, self._plant_h_s)
                if lost.all():
                    break
        return x, lost

    def reset(
        self,
        rows: Sequence[int],
        rngs: Sequence[np.random.Generator],
        scenarios: Sequence[Scenario | None] | None = None,
        load_scales: Sequence[float | None] | None = None,
    ) -> None:
        """Start new episodes in slots ``rows``, drawing from ``rngs`` (one per row)."""
        rows = list(rows)
        scenarios = [None] * len(rows) if scenarios is None else list(scenarios)
        for scale in load_scales or ():
            if scale is not None and scale != 1.0:
                raise ConfigError(f"reset option load_scale must be 1.0 (or None) on the detailed envs, got {scale}")
        draws = [self._draw(rng, s) for rng, s in zip(rngs, scenarios)]
        redrawable = np.array([s is None and self.config.sampler.rejects_unstable for s in scenarios])
        for _ in range(MAX_DRAWS):
            plants, x, lost = self._simulate(draws)
            redraw = [i for i in range(len(draws)) if lost[i] and redrawable[i]]
            for i in range(len(draws)):
                if i not in redraw and not np.all(np.isfinite(x[i])):
                    raise SimulationError(f"episode {draws[i].scenario.name!r} produced non-finite states")
            if not redraw:
                break
            for i in redraw:
                draws[i] = self._draw(rngs[i], None)
        else:
            raise SimulationError(f"no stable episode after {MAX_DRAWS} batches of draws from {self.config.sampler!r}")
        self._finish_reset(rows, rngs, draws, plants, x)

    def _finish_reset(
        self, rows: list[int], rngs: Sequence[np.random.Generator], draws: list[_Draw], plants: list[DetailedSystem],
        x_plant: NDArray,
    ) -> None:
        """Per slot: the estimator's model of the episode, measurements, prior, observations."""
        cfg, case, pf = self.config, self.config.case, self._power_flow
        # The estimator's model is the plant itself only when it has the plant's models and parameters.
        the_plant = cfg.estimator_model == "exact" and cfg.model_error is None
        model_system = None if the_plant else build_detailed_system(
            case, [d.scenario for d in draws], pf, records=self._model_records
        )
        kinds = tuple(kind for kind, _ in self.layout.blocks)
        s_max = cfg.max_stages
        for i, (row, rng, draw) in enumerate(zip(rows, rngs, draws)):
            plant = plants[i]
            truth_mats, truth_available = detailed_measurement_matrices(
                draw.case or case, plant, draw.scenario, draw.power_flow or pf, self.layout
            )
            model_i = plant if the_plant else model_system.take(np.array([i]))
            if the_plant:
                mats, available = truth_mats, truth_available
            else:
                mats, available = detailed_measurement_matrices(case, model_i, draw.scenario, pf, self.layout)
            factors = tuple(_pad(f[0], s_max) for f in (model_i.network.gu, model_i.network.gw))
            mats = MeasurementMatrices(*(_pad(getattr(mats, name), s_max) for name in _MATS))
            available = _pad(available, s_max)
            errors = draw_episode_errors(rng, cfg.pmu, self.layout.sigma, self.n_reports + 1)
            prior_mean = self.model.system.x0[0] + self._prior_std * rng.standard_normal(self.n_states)
            prior_cov = np.diag(self._prior_std**2)
            self._model_stages.set_episode(row, factors, mats, available, prior_mean, prior_cov, revealed=s_max - 1)
            self.model.set_episode(row, factors, mats, available, prior_mean, prior_cov, revealed=0)
            if self._candidates is not None:
                c = self._candidates
                self.model.candidates.set_episode(
                    row, c.factors, c.mats, c.available, prior_mean, prior_cov, revealed=c.n_slots - 1
                )
            stage = plant.stages_at(self.t_s)[0]
            offset = draw.power_noise_pu[:, plant.machine_order] / plant.mbase_ratio  # as the truth ran
            z_true = _measure_episode(plant, x_plant[i], truth_mats, stage, kinds, self.layout.n_channels, offset)
            # Without stage telemetry no channel is flagged missing by the topology (that would
            # tell the switch): a bolted-fault bus reports the values of a zero phasor, plus noise.
            delivered = errors.delivered & (truth_available[stage] if cfg.stage_telemetry else True)
            z = np.clip(z_true + errors.additive, -Z_BOUND, Z_BOUND)
            self.z_obs[row] = np.where(delivered, z, 0.0)
            self.mask[row] = delivered
            self.x_true[row] = np.where(self.truth_index >= 0, x_plant[i][:, self.truth_index], np.nan)
            self.errors[row] = np.nan
            self.true_stage[row] = stage
            self.stage[row] = stage if cfg.stage_telemetry else 0
            self.phase[row] = plant.phase[0, stage]
            self.k[row] = 0
            self.scenarios[row] = draw.scenario
            self.load_scales[row] = 1.0

    def episode_info(self, rows: NDArray[np.int64]) -> dict[str, object]:
        """`ReportEngine.episode_info` plus ``rmse_<kind>_<unit> (rows,)`` per kind of scored state."""
        info = super().episode_info(rows)
        errors = info["errors"]
        kinds = np.array(self.state_kinds)
        scored = self.truth_index >= 0
        for kind in STATE_KINDS:
            if np.any((kinds == kind) & scored):
                sel = (kinds == kind) & scored
                info[f"rmse_{kind}_{KIND_UNITS[kind]}"] = np.sqrt(np.mean(errors[..., sel] ** 2, axis=(1, 2)))
        return info


_MATS = ("v_pmu", "v_term", "y_term", "i_branch")


def _shared_states(plant: DetailedSystem, model: DetailedSystem, unshared: tuple[str, ...]) -> NDArray[np.int64]:
    """The plant's index of each of the model's states (same kind, unit and state name), -1 for
    the states named in ``unshared`` (not the plant's quantity) and for an unknown input the
    plant has no state for (an exciter without an E_fd state)."""
    index = {name: i for i, name in enumerate(plant.layout.shared_keys())}
    names = model.layout.shared_keys()
    inputs = {f"{b.model.name}@{label.split('@', 1)[1]}" for b in model.blocks if b.model in (EFDIN, PMIN)
              for label in b.labels}
    own = [name.rsplit(".", 1)[1] in unshared or (name.rsplit(".", 1)[0] in inputs and key not in index)
           for name, key in zip(model.layout.names, names)]
    missing = [model.layout.names[k] for k, name in enumerate(names) if name not in index and not own[k]]
    if missing:
        raise CaseError(f"the estimator model's states {missing[:3]} have no counterpart in the plant's states")
    return np.array([-1 if own[k] else index[name] for k, name in enumerate(names)], dtype=np.int64)


def _pad(a: NDArray, n_stages: int) -> NDArray:
    """``a (S, ...)`` to ``(n_stages, ...)``, repeating the last stage."""
    extra = n_stages - a.shape[0]
    return a if extra <= 0 else np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])


def _measure_episode(
    plant: DetailedSystem, x: NDArray, mats: MeasurementMatrices, stage: NDArray[np.int64], kinds, m: int,
    power_offset_pu: NDArray,
) -> NDArray[np.float64]:
    """True measurements ``(T, m)`` of one episode's states ``x (T, N)`` with the stage of each report.

    The frequency channels differentiate along the plant's motion at each report with the
    mechanical-power offset in force then (``power_offset_pu (T-1, n)``, internal order, one per
    report interval; the last report keeps the last interval's).
    """
    e_re, e_im = plant.source_phasors(x)
    e = e_re + 1j * e_im
    phasor_kinds = tuple(k for k in kinds if k not in FREQUENCY_KINDS)
    frequency_kinds = tuple(k for k in kinds if k in FREQUENCY_KINDS)
    z = np.empty((len(stage), m))
    width = m - len(frequency_kinds) * mats.v_pmu.shape[1]
    interval = np.minimum(np.arange(len(stage)), len(power_offset_pu) - 1)
    for s in np.unique(stage):
        at = np.flatnonzero(stage == s)
        z[at, :width] = measure_sources(e[at], mats.take((int(s),)), phasor_kinds)
        if frequency_kinds:
            factors = tuple(np.repeat(f, len(at), axis=0) for f in plant.network.stage_factors(np.array([s])))
            v_pmu = np.repeat(mats.v_pmu[s][None], len(at), axis=0)
            z[at, width:] = measure_frequency(
                plant, x[at], factors, v_pmu, "rocof" in frequency_kinds, power_offset_pu[interval[at]]
            )
    return z

