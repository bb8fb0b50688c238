"""Candidate networks of an episode without stage telemetry.

When the topology is not telemetered the estimator's model holds only the pre-disturbance
network; what it may know instead is the set of networks the env's sampler can produce
(`Sampler.candidate_events`): every bolted bus fault and every trippable line of the draw
space, the same set for every episode of a case at a given loading. `candidate_model` builds
them, reduced and measured as the env's own stages are, as a `SystemModel` whose stage slots
are the candidates (slot 0 is the pre-disturbance network), so a bank of filters or an IMM
estimator runs on them with the ordinary f and h.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from psdse_gym.cases import Case
from psdse_gym.dynamics.events import Event
from psdse_gym.dynamics.stages import apply_events, phase_of, prefault_config, schedule_of
from psdse_gym.dynamics.system import SwingSystem
from psdse_gym.envs.sampler import Sampler, candidate_events
from psdse_gym.grid.powerflow import PowerFlowResult
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.matrices import measurement_matrices
from psdse_gym.model import SystemModel


def sampler_candidates(sampler: Sampler, case: Case) -> list[tuple[str, tuple[Event, ...]]]:
    """``(label, events)`` of each candidate network of ``sampler`` on ``case``; a sampler
    without a ``candidate_events`` method gets the generic set (every bus fault and trip)."""
    own = getattr(sampler, "candidate_events", None)
    return own(case) if callable(own) else candidate_events(case)


def empty_candidate_model(template: SystemModel, n_candidates: int) -> SystemModel:
    """A `SystemModel` of ``template``'s episodes and sizes with ``1 + n_candidates`` stage slots."""
    return SystemModel(
        template.layout, template.n_machines, 1 + n_candidates, template.batch_size, template.report_interval_s,
        template.substeps_per_report, template.process_noise_pu,
        noise_distribution=template.noise_distribution, student_t_dof=template.student_t_dof,
    )


def fill_candidates(
    candidates: SystemModel,
    row: int,
    case: Case,
    power_flow: PowerFlowResult,
    system: SwingSystem,
    events: Sequence[tuple[str, tuple[Event, ...]]],
    layout: ChannelLayout,
    prior_mean: np.ndarray,
    prior_cov: np.ndarray,
    process_noise_cov: np.ndarray | None = None,
) -> None:
    """Build the candidate networks of one episode into row ``row`` of ``candidates``, every
    slot revealed: the model's ``case`` at its operating point ``power_flow``, with the machine
    constants of its ``system`` (a batch of one). ``process_noise_cov`` is the episode's Q where
    the caller has it (slot 0, the pre-disturbance network, is the one Q is taken at)."""
    base = prefault_config(case, power_flow)
    configs = [base] + [apply_events(case, base, evs, power_flow) for _, evs in events]
    phases = ["pre-fault"] + [phase_of(c) for c in configs[1:]]
    schedule = schedule_of(case, configs, phases, np.zeros(len(configs) - 1))
    y_red = np.stack([stage.y_red for stage in schedule.stages])[None]
    networks = dataclasses.replace(system, y_red=y_red, v_recon=np.zeros((1, len(configs), 0, y_red.shape[-1])))
    mats, available = measurement_matrices(case, schedule, layout)
    candidates.set_episode(
        row, networks, mats, available, prior_mean, prior_cov, revealed=len(configs) - 1,
        process_noise_cov=process_noise_cov,
    )
