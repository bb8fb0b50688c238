"""The batched core both environments are thin shells over.

`EpisodeEngine` holds B episode slots. Resetting a set of slots draws each one's episode
from that slot's generator, in this order: the operating point and the disturbance (the
sampler), the truth's parameter errors (model-error tasks), the truth's process noise, the
measurement errors and the prior. All the truths are simulated in one batched RK4 run and
measured in one batched call per stage. Stepping scores a batch of actions against the true
states of the reports just observed and moves every slot on by one report. A scalar env is a
batch of one.

What leaves the engine while an episode runs is what a real estimator could know: the
observation (measurements, their mask, the telemetered stage, the time), the `SystemModel`
(nominal parameters; a network stage only once the telemetry shows it), and step info with
the report's time, index and telemetered stage. The truth (states, per-report errors of the
actions given, phases, the scenario) comes in the info of the step that ends the episode
(`episode_info`). ``reveal_truth=True`` adds each report's true state to its step's info: the
one path for supervised learning online; the evaluation harness refuses such envs.

Truth process noise: a mechanical-power error ``w ~ N(0, process_noise_pu^2)`` per machine,
drawn for each report interval and held over it (load and prime-mover fluctuation);
`psdse_gym.model.held_power_noise_cov` states its Q.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case, scale_loading
from psdse_gym.dynamics.events import Scenario
from psdse_gym.dynamics.integrators import RK4Integrator
from psdse_gym.dynamics.simulate import out_of_step
from psdse_gym.dynamics.stability import check_operating_point
from psdse_gym.dynamics.stages import StageSchedule
from psdse_gym.dynamics.state import angle_slice
from psdse_gym.dynamics.system import SwingSystem, pad_stages, prepare_scenario, stack_systems
from psdse_gym.envs.candidates import empty_candidate_model, fill_candidates, sampler_candidates
from psdse_gym.envs.config import EnvConfig
from psdse_gym.envs.report_engine import Z_BOUND, ReportEngine
from psdse_gym.envs.sampler import FixedScenario
from psdse_gym.errors import PowerFlowError, ScenarioError, SimulationError
from psdse_gym.grid.powerflow import PowerFlowResult, solve_power_flow
from psdse_gym.measurements.layout import build_layout
from psdse_gym.measurements.matrices import measurement_matrices
from psdse_gym.measurements.noise import draw_episode_errors
from psdse_gym.measurements.phasors import MeasurementMatrices, measure
from psdse_gym.model import SystemModel

logger = logging.getLogger(__name__)

#: Redraws allowed per slot before a reset gives up on finding a stable episode.
MAX_DRAWS = 200
#: Reports between the tests of a batch of redrawable draws for an early stop (all of them lost):
#: a test per report costs more than the sub-steps it might save.
LOST_CHECK_REPORTS = 10


@dataclass(frozen=True, eq=False)
class _Draw:
    """One slot's accepted episode before the batched simulation."""

    scenario: Scenario
    load_scale: float
    case: Case
    """The truth's case: the loading drawn, and on model-error tasks its perturbed parameters."""
    power_flow: PowerFlowResult
    """The truth's operating point."""
    system: SwingSystem
    truth_mats: MeasurementMatrices
    available: NDArray[np.bool_]
    power_noise_pu: NDArray[np.float64]


class EpisodeEngine(ReportEngine):
    """B episode slots stepped together (see the module docstring)."""

    def __init__(self, config: EnvConfig, batch_size: int):
        self.config = config
        self.batch_size = int(batch_size)
        case = config.case
        self.layout = build_layout(case, config.pmu)
        self.n_machines = case.n_machines
        self.n_states = 2 * self.n_machines
        self.angle_index = np.arange(self.n_machines)
        self.scored_index = np.arange(self.n_states)
        self.reward_scale_per_state = np.repeat(np.asarray(config.reward_scale, dtype=float), self.n_machines)
        self.n_channels = self.layout.n_channels
        self.n_reports = config.n_reports
        # k / rate, not k * (1 / rate): the product can land one ulp above the episode length
        # (e.g. 3 * 0.1 > 0.3), putting the last observation's t outside its Box.
        self.t_s = np.arange(self.n_reports + 1) / config.pmu.rate_hz
        self._nominal_pf = solve_power_flow(case)
        # A pre-disturbance state that is no equilibrium, or not small-signal stable, would make
        # every episode drift or diverge without a fault: refuse the case, naming the cause.
        check_operating_point(case, self._nominal_pf)
        if isinstance(config.sampler, FixedScenario):  # a fixed scenario that cannot run fails here, not at reset
            fixed = config.sampler
            nominal = fixed.load_scale == 1.0
            fixed_case = case if nominal else scale_loading(case, fixed.load_scale)
            self._schedule_of(fixed_case, fixed.scenario, self._power_flow(fixed_case, nominal=nominal))
        self.model = self._new_model()
        # Every stage of every episode's model; `model` shows them as the telemetry does.
        self._model_stages = self._new_model()
        self._candidate_events = None if config.stage_telemetry else sampler_candidates(config.sampler, case)
        if self._candidate_events is not None:
            self.model.candidates = empty_candidate_model(self.model, len(self._candidate_events))
            self.model.candidate_labels = ("pre-disturbance",) + tuple(label for label, _ in self._candidate_events)
        self._allocate_slots()

    def _new_model(self) -> SystemModel:
        cfg = self.config
        return SystemModel(
            self.layout, self.n_machines, cfg.max_stages, self.batch_size, cfg.pmu.report_interval_s,
            cfg.substeps_per_report, cfg.process_noise_pu,
            noise_distribution=cfg.pmu.noise_distribution, student_t_dof=cfg.pmu.student_t_dof,
        )

    # ------------------------------------------------------------------ draws
    def _power_flow(self, case: Case, nominal: bool) -> PowerFlowResult:
        return self._nominal_pf if nominal else solve_power_flow(case)

    def _schedule_of(
        self, case: Case, scenario: Scenario, power_flow: PowerFlowResult
    ) -> tuple[SwingSystem, StageSchedule, MeasurementMatrices, NDArray[np.bool_]]:
        """The padded system (no voltage reconstruction), schedule, measurement matrices and
        channel availability of ``scenario`` on ``case``."""
        system, schedule = prepare_scenario(case, scenario, power_flow)
        if system.n_stages > self.config.max_stages:
            raise ScenarioError(
                f"scenario has {system.n_stages} network stages; this env allows {self.config.max_stages} "
                "(raise max_stages)"
            )
        mats, available = measurement_matrices(case, schedule, self.layout)
        # The engine measures through the matrices: the system it keeps, pads and stacks needs
        # no (n_bus, n) reconstruction per stage.
        padded = pad_stages(system.without_voltages(), self.config.max_stages)
        return padded, schedule, _pad_mats(mats, self.config.max_stages), _pad_rows(available, self.config.max_stages)

    def _draw_one(self, rng: np.random.Generator, scenario: Scenario | None, load_scale: float | None) -> _Draw:
        """Draw (or take) one episode's disturbance, truth parameters and process noise.

        A ``load_scale`` without a ``scenario`` replaces the sampler's loading; the sampler is
        still called, so the generator makes the same draws as without it.
        """
        cfg = self.config
        last: tuple[Scenario, Exception] | None = None
        for _ in range(MAX_DRAWS):
            if scenario is None:
                drawn, scale = cfg.sampler.sample(rng, cfg.case, cfg.pmu.report_interval_s)
                scale = scale if load_scale is None else float(load_scale)
            else:
                drawn, scale = scenario, (1.0 if load_scale is None else float(load_scale))
            case = scale_loading(cfg.case, scale)
            if cfg.model_error is not None:
                case = cfg.model_error.perturb(case, rng)
            try:
                pf = self._power_flow(case, nominal=scale == 1.0 and cfg.model_error is None)
                system, _, mats, available = self._schedule_of(case, drawn, pf)
            except (ScenarioError, PowerFlowError, SimulationError) as exc:
                if scenario is not None:
                    raise
                last = (drawn, exc)
                continue  # a sampled draw that does not make a valid episode: draw again
            noise = rng.standard_normal((self.n_reports, self.n_machines)) * cfg.process_noise_pu
            return _Draw(drawn, scale, case, pf, system, mats, available, noise)
        drawn, exc = last
        raise SimulationError(
            f"no valid episode after {MAX_DRAWS} draws from {cfg.sampler!r}; the last draw ({drawn.name}) "
            f"failed with {type(exc).__name__}: {exc}"
        ) from exc

    def _simulate(
        self, draws: Sequence[_Draw], redrawable: NDArray[np.bool_] | None = None
    ) -> tuple[NDArray, NDArray[np.bool_]]:
        """Truth states ``(b, T+1, 2n)`` of the draws, in one batched run, and which lost synchronism.

        ``redrawable (b,)`` marks draws that are redrawn if they lose synchronism: once every
        draw of the batch is lost and redrawable, the run stops early (the states after that
        report are NaN; nobody uses them). On big grids a rejected draw is the dominant cost
        of a reset, and it is usually lost within a second or two of the fault.
        """
        system = stack_systems([d.system for d in draws])
        noise = np.stack([d.power_noise_pu for d in draws])
        integrator = RK4Integrator(system, self.config.dt_s)
        x = np.full((len(draws), self.n_reports + 1, 2 * self.n_machines), np.nan)
        x[:, 0] = integrator.x
        delta = angle_slice(self.n_machines)
        m = system.m_inertia[:, None, :]
        can_stop = redrawable is not None and bool(np.all(redrawable))
        lost = np.zeros(len(draws), dtype=bool)
        checked = recorded = 0  # reports whose states were tested, and were recorded
        # A draw that blows up overflows on its way to inf/NaN: it is rejected below, not warned about.
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(self.n_reports):
                integrator.step(self.config.substeps_per_report, p_mech_pu=system.p_mech_pu + noise[:, k])
                x[:, k + 1] = integrator.x
                recorded = k + 1
                if can_stop and recorded % LOST_CHECK_REPORTS == 0:
                    lost |= out_of_step(x[:, checked : recorded + 1], delta, m).any(axis=1)
                    checked = recorded + 1
                    if lost.all():
                        break
            lost |= out_of_step(x[:, checked : recorded + 1], delta, m).any(axis=1)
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
        load_scales = [None] * len(rows) if load_scales is None else list(load_scales)
        draws = [self._draw_one(rng, s, scale) for rng, s, scale in zip(rngs, scenarios, load_scales)]
        x_true = np.empty((len(rows), self.n_reports + 1, 2 * self.n_machines))
        pending = list(range(len(rows)))
        redrawable = np.array([s is None and self.config.sampler.rejects_unstable for s in scenarios])
        for _ in range(MAX_DRAWS):
            x, lost = self._simulate([draws[i] for i in pending], redrawable[pending])
            for j, i in enumerate(pending):
                x_true[i] = x[j]
            redraw = [i for j, i in enumerate(pending) if lost[j] and redrawable[i]]
            for i in pending:
                if i not in redraw and not np.all(np.isfinite(x_true[i])):
                    raise SimulationError(f"episode {draws[i].scenario.name!r} produced non-finite states")
            if not redraw:
                break
            lost_names = [draws[i].scenario.name for i in redraw]
            for i in redraw:
                draws[i] = self._draw_one(rngs[i], None, load_scales[i])  # the loading asked for stays
            pending = redraw
        else:
            raise SimulationError(
                f"no stable episode after {MAX_DRAWS} batches of draws from {self.config.sampler!r}; the last "
                f"draws that lost synchronism: {'; '.join(lost_names[:3])}"
            )
        self._finish_reset(rows, rngs, draws, x_true)

    def _finish_reset(
        self, rows: list[int], rngs: Sequence[np.random.Generator], draws: list[_Draw], x_true: NDArray
    ) -> None:
        """Per slot: the nominal model, measurement errors, prior, observations."""
        cfg = self.config
        n = self.n_machines
        prior_var = np.concatenate([np.full(n, cfg.prior_std[0] ** 2), np.full(n, cfg.prior_std[1] ** 2)])
        models = [self._model_of(draw) for draw in draws]
        # Q of every episode in one batched call, not one sensitivity run per episode and model.
        process_noise_cov = self.model.process_noise_cov_of(stack_systems([system for system, *_ in models]))
        for i, (row, rng, draw) in enumerate(zip(rows, rngs, draws)):
            model_system, model_mats, model_available, model_case, model_pf = models[i]
            errors = draw_episode_errors(rng, cfg.pmu, self.layout.sigma, self.n_reports + 1)
            prior_mean = x_true[i, 0] + np.sqrt(prior_var) * rng.standard_normal(2 * n)
            prior_cov = np.diag(prior_var)
            known = (model_system, model_mats, model_available, prior_mean, prior_cov)
            self._model_stages.set_episode(
                row, *known, revealed=cfg.max_stages - 1, process_noise_cov=process_noise_cov[i]
            )
            self.model.set_episode(row, *known, revealed=0, process_noise_cov=process_noise_cov[i])
            if self._candidate_events is not None:
                fill_candidates(
                    self.model.candidates, row, model_case, model_pf, model_system, self._candidate_events,
                    self.layout, prior_mean, prior_cov, process_noise_cov[i],
                )
            stage = draw.system.stages_at(self.t_s)[0]
            z_true = _measure_episode(
                x_true[i, :, angle_slice(n)], draw.system.e_mag_pu[0], draw.truth_mats, stage, self.layout
            )
            # Without stage telemetry no channel is flagged missing by the topology (that would
            # tell the switch): a bolted-fault bus then reports the angle of a zero phasor, plus noise.
            delivered = errors.delivered & (draw.available[stage] if cfg.stage_telemetry else True)
            z = np.clip(z_true + errors.additive, -Z_BOUND, Z_BOUND)
            self.z_obs[row] = np.where(delivered, z, 0.0)
            self.mask[row] = delivered
            self.x_true[row] = x_true[i]
            self.errors[row] = np.nan
            self.true_stage[row] = stage
            self.stage[row] = stage if cfg.stage_telemetry else 0
            self.phase[row] = draw.system.phase[0, stage]
            self.k[row] = 0
            self.scenarios[row] = draw.scenario
            self.load_scales[row] = draw.load_scale

    def _model_of(
        self, draw: _Draw
    ) -> tuple[SwingSystem, MeasurementMatrices, NDArray[np.bool_], Case, PowerFlowResult]:
        """The estimator's model of a draw: its system, measurement matrices and channels, and the
        model's case and power flow (the truth's where there is no model error)."""
        cfg = self.config
        if cfg.model_error is None:
            return draw.system, draw.truth_mats, draw.available, draw.case, draw.power_flow
        # The truth's parameters were perturbed; the model keeps the nominal ones.
        model_case = scale_loading(cfg.case, draw.load_scale)
        model_pf = self._power_flow(model_case, nominal=draw.load_scale == 1.0)
        model_system, _, model_mats, model_available = self._schedule_of(model_case, draw.scenario, model_pf)
        return model_system, model_mats, model_available, model_case, model_pf

    # ---------------------------------------------------------------- the state
    def state_label(self, j: int) -> str:
        n = self.n_machines
        return f"delta of machine {j + 1} (rad)" if j < n else f"omega of machine {j - n + 1} (rad/s)"

    @property
    def action_description(self) -> str:
        return f"[delta (rad), omega (rad/s)] of {self.n_machines} machines"

    def to_angle_speed(self, errors: NDArray) -> NDArray:
        """Errors ``(..., 2n)`` as rotor angles (rad) and speeds (rad/s): the state itself."""
        return errors


def _measure_episode(
    delta: NDArray, e_mag: NDArray, mats: MeasurementMatrices, stage: NDArray[np.int64], layout
) -> NDArray[np.float64]:
    """True measurements of one episode ``(T, m)`` with the stage of each report.

    One batched call per stage over the reports in it: gathering a matrix per report
    (``(T, rows, n)``) would cost T times the memory (gigabytes on ACTIVSg2000).
    """
    kinds = tuple(k for k, _ in layout.blocks)
    z = np.empty((len(stage), layout.n_channels))
    for s in np.unique(stage):
        at = np.flatnonzero(stage == s)
        z[at] = measure(delta[at], e_mag, mats.take((int(s),)), kinds)
    return z


def _pad_rows(a: NDArray, n_stages: int) -> NDArray:
    extra = n_stages - a.shape[0]
    return a if extra <= 0 else np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])


def _pad_mats(mats: MeasurementMatrices, n_stages: int) -> MeasurementMatrices:
    return MeasurementMatrices(*(_pad_rows(a, n_stages) for a in (mats.v_pmu, mats.v_term, mats.y_term, mats.i_branch)))
