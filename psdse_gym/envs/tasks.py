"""The benchmark suite: named task variants of each system, as registered env ids.

Each task changes one condition that real estimators meet (the IEEE PES task force on
power-system DSE lists them) and keeps everything else at the default (random
fault-and-trip episodes of 5 s, the paper's PMU set, sigma 1e-2, 60 reports/s, a correct
model, telemetered topology). Ids are ``psdse_gym/<System>-<Task>-v1`` for the systems in
`SYSTEMS`; a task's version bumps whenever its behaviour changes.

The truth and the estimators' model f integrate with the same RK4 and the same step
(``substeps_per_report`` sub-steps per report): apart from the process noise, the model is
exact on every task but ModelError, so Clean measures estimation with a perfect model, an
upper bound on what the same estimator does against a real plant.

ModelError's identifiability floor: delta is the angle of E' behind x'_d, so with a wrong
x'_d even noise-free measurements place it wrongly. ``python scripts/identifiability_floor.py``
measures the floor (a static least-squares fit of delta to noise-free measurements with the
nominal model, at every report); the README gives its value per system.

================  =======================================================  ======================================
task              what it stresses                                         kwargs
================  =======================================================  ======================================
Clean             nothing: the reference conditions                        (defaults)
LowRate           longer prediction steps: 30 reports/s                    pmu.rate_hz=30, substeps_per_report=16,
                                                                           sampler clears on the report grid
Sparse            observability: PMUs at generator terminals only          pmu.placement="generators"
Dropout           missing data: 10 % channel loss in bursts (mean 5)       pmu.dropout_prob=0.1,
                                                                           dropout_burst_reports=5
BadData           gross errors: 2 % of values off by 20 sigma              pmu.bad_data_prob=0.02,
                                                                           bad_data_sigmas=20
ModelError        a wrong model: the truth's H, x'_d off by up to 10 %,    model_error=ModelError()
                  D by 25 %, loads by 5 %; the model is nominal
HeavyTail         non-Gaussian noise: Student-t, 3 dof, same sigma         pmu.noise_distribution="student_t"
UnknownSwitching  an untold topology change: the stage is not telemetered  stage_telemetry=False
                  (the model offers the candidate networks instead)
================  =======================================================  ======================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from psdse_gym.envs.detailed.config import nominal_sampler
from psdse_gym.envs.sampler import ModelError, ScenarioSampler
from psdse_gym.measurements.config import PMUConfig

#: System prefix of the ids -> case name.
SYSTEMS = {"WSCC9": "wscc9", "IEEE14": "ieee14", "NewEngland39": "ieee39"}


@dataclass(frozen=True)
class Task:
    """A benchmark condition: env kwargs and what it stresses."""

    name: str
    stresses: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    version: int = 1

    def env_id(self, system: str) -> str:
        return f"psdse_gym/{system}-{self.name}-v{self.version}"


TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("Clean", "nothing: default noise, correct model, telemetered topology"),
        Task(
            "LowRate",
            "longer prediction steps: 30 reports/s (clearing delayed to the next report)",
            {
                "pmu": PMUConfig(rate_hz=30),
                "substeps_per_report": 16,
                "sampler": ScenarioSampler(clear_on_report_grid=True),
            },
        ),
        Task("Sparse", "observability: PMUs at generator terminals only", {"pmu": PMUConfig(placement="generators")}),
        Task(
            "Dropout",
            "missing data: 10 % channel loss in bursts of 5 reports on average",
            {"pmu": PMUConfig(dropout_prob=0.1, dropout_burst_reports=5.0)},
        ),
        Task(
            "BadData",
            "gross errors: 2 % of values off by 20 sigma",
            {"pmu": PMUConfig(bad_data_prob=0.02, bad_data_sigmas=20.0)},
        ),
        Task(
            "ModelError",
            "a wrong model: the truth's H and x'_d off by up to 10 %, D by 25 %, loads by 5 %; the model is nominal",
            {"model_error": ModelError()},
        ),
        Task(
            "HeavyTail",
            "non-Gaussian noise: Student-t with 3 dof at the same sigma",
            {"pmu": PMUConfig(noise_distribution="student_t", student_t_dof=3.0)},
        ),
        Task("UnknownSwitching", "a topology change the estimator is not told about", {"stage_telemetry": False}),
    )
}


#: Detailed-dynamics systems (PSS/E machines, exciters, governors): id prefix -> case name. NPCC's
#: data are read from an installed ANDES (`psdse_gym.cases.library.ANDES_CASES`): its ids make an
#: env only where ANDES is installed.
DETAILED_SYSTEMS = {"Kundur": "kundur", "NewEngland39Detailed": "ieee39_detailed", "NPCC": "npcc"}

#: The tasks the detailed envs offer: all of them. ModelError perturbs the machine records too (H,
#: D, and every reactance with x'_d); UnknownSwitching's candidates are the estimator model's network.
DETAILED_TASK_NAMES = tuple(TASKS)


def detailed_task_kwargs(task: Task) -> dict[str, Any]:
    """A task's kwargs on the detailed envs: its sampler at the case's own loading."""
    kwargs = dict(task.kwargs)
    kwargs["sampler"] = nominal_sampler(kwargs.get("sampler"))
    return kwargs


def task_ids(systems: tuple[str, ...] = tuple(SYSTEMS)) -> list[str]:
    """Every task id of ``systems``, system by system (a detailed system's: `DETAILED_TASK_NAMES`)."""
    return [
        TASKS[name].env_id(system)
        for system in systems
        for name in (DETAILED_TASK_NAMES if system in DETAILED_SYSTEMS else TASKS)
    ]
