"""`SystemModel`: what a model-based estimator may know, for a batch of B episodes.

It holds the estimator's *model* of each episode: the nominal machine constants and network
at the episode's loading (on model-error tasks the truth's parameters differ from these), the
reduced network of each stage the telemetry has shown, the report interval and RK4
sub-steps, the noise covariances, and a prior on the initial state. Its methods are the
discrete transition over one report and the measurement function, batched, with their
analytic Jacobians.

What it does not know: when, or whether, the next stage begins. A stage slot is filled in
only once a report's telemetered ``stage`` shows it (`revealed_stages`); until then its
arrays hold NaN and f, h and their Jacobians refuse it with `StageNotRevealedError`. On
tasks without stage telemetry the observed stage is always 0 and the model offers instead
`candidates`: a model whose stages are the post-event networks the env's sampler can draw
for this case (a bank of models or an IMM estimator runs on them), never the episode's own.

The env refreshes the rows of the episodes it resets, in place, so an estimator built
once from ``env.unwrapped.model`` always sees the current episodes. A scalar env's model
is a batch of one.

Shapes: ``x (B, 2n)`` or ``(B, K, 2n)`` (K sigma points / particles per episode),
``stage (B,)`` integers, ``z (B, [K,] m)``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.event_grid import simpson_average, steps_with_interval_nodes
from psdse_gym.dynamics.integrators import rk4_power_sensitivity, rk4_step, rk4_steps_jacobian
from psdse_gym.dynamics.state import angle_slice, state_error, wrap_angle
from psdse_gym.dynamics.swing import block_transition_jacobian, swing_jacobian_blocks
from psdse_gym.dynamics.system import SwingSystem
from psdse_gym.errors import StageNotRevealedError
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.phasors import MeasurementMatrices, measure, measure_jacobian

#: Variance floor added to every diagonal entry of Q (rad^2 and (rad/s)^2): keeps P positive
#: definite (the held power noise moves only n directions of the 2n-dimensional state).
PROCESS_NOISE_FLOOR = 1e-12


def held_power_noise_cov(
    system: SwingSystem, report_interval_s: float, substeps_per_report: int, process_noise_pu: float
) -> NDArray[np.float64]:
    """Q per report ``(B, 2n, 2n)`` of a mechanical-power noise held over each report.

    The truth adds ``w ~ N(0, process_noise_pu^2 I)`` (pu, system base, one draw per machine
    and report) to every P_m for the length of a report. To first order in w the state after
    the report moves by ``G w`` with ``G = d f / d P_m`` (`rk4_power_sensitivity`, through the
    same RK4 sub-steps as f) at the pre-disturbance equilibrium, so ``Q = sigma^2 G G^T``: the
    speed block ~ ``(sigma T / M)^2``, the angle block ~ ``(sigma T^2 / 2M)^2`` and their
    correlation, as the held power gives them. Away from the equilibrium (a fault, a swing)
    the linearization and hence Q change; this Q is the filters' constant approximation.
    """
    x0 = system.x0
    h = report_interval_s / substeps_per_report
    gain = rk4_power_sensitivity(
        x0, h, substeps_per_report, system.y_red[:, 0], system.e_mag_pu, system.p_mech_pu, system.m_inertia,
        system.d_pu,
    )
    q = process_noise_pu**2 * (gain @ np.swapaxes(gain, -1, -2))
    q = 0.5 * (q + np.swapaxes(q, -1, -2))
    return q + PROCESS_NOISE_FLOOR * np.eye(2 * system.n_machines)


def checked_stages(x: NDArray, stage: NDArray, revealed_stages: NDArray[np.int64]) -> NDArray[np.int64]:
    """``stage`` as ``(B,)`` integers, after checking that ``x`` and it have one row per episode of
    the model (``B = len(revealed_stages)``) and that every stage has been telemetered."""
    stage = np.asarray(stage, dtype=np.int64).reshape(-1)
    batch = len(revealed_stages)
    if x.shape[0] != batch or stage.shape[0] != batch:
        raise ValueError(
            f"states {x.shape} and stages ({stage.shape[0]},) must have the model's batch size "
            f"{batch} on their first axis (one row per episode)"
        )
    unseen = (stage > revealed_stages) | (stage < 0)
    if unseen.any():
        row = int(np.flatnonzero(unseen)[0])
        raise StageNotRevealedError(
            f"stage {int(stage[row])} of episode row {row} has not begun (the telemetry has shown stages "
            f"0..{int(revealed_stages[row])}); a model knows a network stage only once a report's "
            "stage shows it"
        )
    return stage


class StageSlots:
    """Hiding and revealing the stage slots of a model's episodes (shared by the models).

    A subclass has ``available (B, S, m)``, ``revealed_stages (B,)``, ``n_stages`` and lists in
    `_stage_arrays` its other arrays with leading ``(B, S)`` (what a hidden stage sets to NaN).
    """

    def _stage_arrays(self) -> list[NDArray]:
        raise NotImplementedError

    def hide_stages(self, row: int, revealed: int) -> None:
        """Hide the stage slots of ``row`` after ``revealed`` (NaN, channels unavailable)."""
        hidden = slice(revealed + 1, None)
        for array in self._stage_arrays():
            array[row, hidden] = np.nan
        self.available[row, hidden] = False
        self.revealed_stages[row] = min(int(self.revealed_stages[row]), revealed)

    def reveal_stages(self, rows: NDArray[np.int64], upto: NDArray[np.int64], source: StageSlots) -> None:
        """Show the stage slots of ``rows`` up to ``upto`` (per row), copied from ``source`` (the
        env's private copy of the same episodes with every stage filled in)."""
        rows, upto = np.asarray(rows), np.asarray(upto)
        new = upto > self.revealed_stages[rows]  # rare: only at a report whose stage is new
        for row, last in zip(rows[new].tolist(), upto[new].tolist()):
            shown = slice(int(self.revealed_stages[row]) + 1, last + 1)
            for mine, theirs in zip(self._stage_arrays(), source._stage_arrays()):
                mine[row, shown] = theirs[row, shown]
            self.available[row, shown] = source.available[row, shown]
            self.revealed_stages[row] = last


@dataclass(frozen=True)
class ModelStructure:
    """What a `SystemModel` shares across its episodes: sizes, the channel layout, the step.

    Plain types only, so it can be stored in a dataset or a checkpoint and compared.

    Attributes
    ----------
    n_machines, n_channels, n_stages
        n, m and the number of stage slots S.
    kinds
        Channel kinds in the order of the measurement blocks (``p_gen``, ``q_gen``, ``vm``, ...).
    is_angle
        ``(m,)`` which channels are angles (wrapped residuals).
    sigma
        ``(m,)`` PMU noise standard deviation of each channel (physical units).
    report_interval_s, substeps_per_report
        f covers one report with ``substeps_per_report`` RK4 steps of
        ``report_interval_s / substeps_per_report``.
    state_kinds
        ``(N,)`` the kind of each state of a detailed model (``"angle"``, ``"speed"``, ``"machine"``,
        ``"exciter"``, ...; `psdse_gym.dynamics.detailed.system.StateLayout.kinds`); empty for the
        classical model, whose state is ``[delta (n), Delta omega (n)]``.
    speed_unit_rad_s
        The unit of a speed state in rad/s: 1 for the classical model (rad/s), the synchronous
        speed for a detailed one (its speeds are in pu).
    """

    n_machines: int
    n_channels: int
    n_stages: int
    kinds: tuple[str, ...]
    is_angle: tuple[bool, ...]
    sigma: tuple[float, ...]
    report_interval_s: float
    substeps_per_report: int
    state_kinds: tuple[str, ...] = ()
    speed_unit_rad_s: float = 1.0

    @property
    def n_states(self) -> int:
        return len(self.state_kinds) or 2 * self.n_machines

    @property
    def kinds_of_states(self) -> tuple[str, ...]:
        """``(N,)`` the kind of every state (the classical model's: n angles, then n speeds)."""
        return self.state_kinds or ("angle",) * self.n_machines + ("speed",) * self.n_machines

    @property
    def angle_index(self) -> NDArray[np.int64]:
        """``(n,)`` positions of the rotor angles."""
        return np.flatnonzero(np.array(self.kinds_of_states) == "angle")

    @property
    def speed_index(self) -> NDArray[np.int64]:
        """``(n,)`` positions of the rotor speeds."""
        return np.flatnonzero(np.array(self.kinds_of_states) == "speed")

    @property
    def dt_s(self) -> float:
        return self.report_interval_s / self.substeps_per_report

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (a checkpoint config loads with ``weights_only=True``)."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelStructure:
        return cls(
            n_machines=int(data["n_machines"]), n_channels=int(data["n_channels"]), n_stages=int(data["n_stages"]),
            kinds=tuple(str(k) for k in data["kinds"]), is_angle=tuple(bool(a) for a in data["is_angle"]),
            sigma=tuple(float(s) for s in data["sigma"]), report_interval_s=float(data["report_interval_s"]),
            substeps_per_report=int(data["substeps_per_report"]),
            state_kinds=tuple(str(k) for k in data.get("state_kinds", ())),
            speed_unit_rad_s=float(data.get("speed_unit_rad_s", 1.0)),
        )


class SystemModel(StageSlots):
    """Batched model of B episodes; see the module docstring.

    Attributes
    ----------
    layout
        The measurement channel layout (names, sigmas, angle channels).
    n_machines, n_states, n_channels, n_stages, batch_size
        Sizes: n, 2n, m, S (stage slots), B.
    report_interval_s, substeps_per_report, dt_s
        The transition covers one report with ``substeps_per_report`` RK4 steps of ``dt_s``.
    system
        The `SwingSystem` of the B episodes (``(B, S, n, n)`` reduced admittance per stage,
        NaN in the stages not yet revealed; the machine constants |E'|, P_m, M, D ``(B, n)``;
        the pre-disturbance equilibrium ``x0 (B, 2n)``). It carries no event times
        (``t_switch_s`` is inf, ``phase`` 0): the stage in force is known from the telemetry.
    revealed_stages
        ``(B,)`` the highest stage slot of each episode the telemetry has shown so far.
    candidates
        On tasks without stage telemetry: a `SystemModel` of the same episodes whose stage
        slots are candidate networks (slot 0 the pre-disturbance network, then every network
        the sampler's events can produce, in `candidate_labels`'s order), all revealed.
        ``None`` where the stage is telemetered.
    mats
        `MeasurementMatrices` with leading ``(B, S)``.
    available
        ``(B, S, m)`` channels that exist in each stage.
    prior_mean, prior_cov
        ``(B, 2n)``, ``(B, 2n, 2n)``: the prior on the initial state the env provides.
    process_noise_cov
        ``(B, 2n, 2n)`` Q per report (`held_power_noise_cov`).
    measurement_noise_var
        ``(m,)`` diagonal of R.
    noise_distribution, student_t_dof
        Shape of the measurement noise (``"gaussian"``, ``"laplace"`` or ``"student_t"``
        with that many dof), scaled to variance R; a likelihood-based estimator (the particle
        filter) reads it, a Gaussian filter sees only R.
    """

    #: The attributes that hold one row per episode (what `take` slices).
    EPISODE_FIELDS = ("system", "mats", "available", "prior_mean", "prior_cov", "process_noise_cov")

    def __init__(
        self,
        layout: ChannelLayout,
        n_machines: int,
        n_stages: int,
        batch_size: int,
        report_interval_s: float,
        substeps_per_report: int,
        process_noise_pu: float,
        noise_distribution: str = "gaussian",
        student_t_dof: float = 3.0,
    ):
        n, s, b, m = n_machines, n_stages, batch_size, layout.n_channels
        self.layout = layout
        self.n_machines, self.n_states, self.n_channels = n, 2 * n, m
        self.n_stages, self.batch_size = s, b
        self.report_interval_s = float(report_interval_s)
        self.substeps_per_report = int(substeps_per_report)
        self.dt_s = self.report_interval_s / self.substeps_per_report
        self.process_noise_pu = float(process_noise_pu)
        self.kinds = tuple(kind for kind, _ in layout.blocks)
        self.system = SwingSystem(
            y_red=np.zeros((b, s, n, n), dtype=complex), v_recon=np.zeros((b, s, 0, n), dtype=complex),
            t_switch_s=np.full((b, s - 1), np.inf), phase=np.zeros((b, s), dtype=np.int64),
            e_mag_pu=np.ones((b, n)), p_mech_pu=np.zeros((b, n)), m_inertia=np.ones((b, n)), d_pu=np.zeros((b, n)),
            x0=np.zeros((b, 2 * n)), machine_bus=np.zeros(n, dtype=np.int64),
        )
        self.mats = MeasurementMatrices.zeros(layout, (b, s), n)
        self.available = np.ones((b, s, m), dtype=bool)
        self.revealed_stages = np.zeros(b, dtype=np.int64)
        self.candidates: SystemModel | None = None
        self.candidate_labels: tuple[str, ...] = ()
        self.prior_mean = np.zeros((b, 2 * n))
        self.prior_cov = np.tile(np.eye(2 * n), (b, 1, 1))
        self.process_noise_cov = np.tile(PROCESS_NOISE_FLOOR * np.eye(2 * n), (b, 1, 1))
        self.measurement_noise_var = layout.sigma**2
        self.noise_distribution = str(noise_distribution)
        self.student_t_dof = float(student_t_dof)
        self._angle_channels = np.flatnonzero(layout.is_angle)

    @property
    def structure(self) -> ModelStructure:
        """Sizes, layout and step (`ModelStructure`)."""
        return ModelStructure(
            n_machines=self.n_machines, n_channels=self.n_channels, n_stages=self.n_stages, kinds=self.kinds,
            is_angle=tuple(bool(a) for a in self.layout.is_angle), sigma=tuple(float(s) for s in self.layout.sigma),
            report_interval_s=self.report_interval_s, substeps_per_report=self.substeps_per_report,
        )

    def take(self, rows: NDArray[np.int64] | slice) -> SystemModel:
        """The episodes ``rows`` as a model of their own (views of these rows for a slice).

        The copy is shallow: everything shared by the episodes (layout, step, noise shape)
        is the same object, and a view taken with a slice sees the env's later resets.
        """
        out = copy.copy(self)
        out.system = self.system.take(rows)
        out.mats = self.mats.take((rows,))
        for name in ("available", "revealed_stages", "prior_mean", "prior_cov", "process_noise_cov"):
            setattr(out, name, getattr(self, name)[rows])
        out.candidates = None if self.candidates is None else self.candidates.take(rows)
        out.batch_size = int(out.prior_mean.shape[0])
        return out

    def episode_arrays(self, rows: NDArray[np.int64] | slice = slice(None)) -> dict[str, NDArray]:
        """Copies of the per-episode arrays of ``rows``, named ``"system.<field>"`` /
        ``"mats.<field>"`` / ``"<attribute>"`` (what a dataset stores of the model).

        `SwingSystem.machine_bus` is shared by the episodes and not included.
        """
        out: dict[str, NDArray] = {}
        for group in ("system", "mats"):
            value = getattr(self, group)
            for f in fields(value):
                if f.name != "machine_bus":
                    out[f"{group}.{f.name}"] = np.array(getattr(value, f.name)[rows])
        for name in ("available", "prior_mean", "prior_cov", "process_noise_cov"):
            out[name] = np.array(getattr(self, name)[rows])
        return out

    # ------------------------------------------------------------ env side
    def set_episode(
        self,
        row: int,
        system: SwingSystem,
        mats: MeasurementMatrices,
        available: NDArray[np.bool_],
        prior_mean: NDArray,
        prior_cov: NDArray,
        revealed: int = 0,
        process_noise_cov: NDArray | None = None,
    ) -> None:
        """Load one episode's model into batch row ``row`` (called by the env at reset).

        ``system`` is a batch of one padded to `n_stages` (its event times and phases are
        not copied); ``mats`` and ``available`` have leading ``(S,)``. Stage slots after
        ``revealed`` are hidden (NaN, channels unavailable) until `reveal_stages`.
        ``process_noise_cov (2n, 2n)`` is the episode's `held_power_noise_cov` if the caller
        has it already (the env computes it for all the episodes of a reset in one call);
        otherwise it is computed here.
        """
        for f in fields(SwingSystem):
            if f.name not in ("t_switch_s", "phase", "machine_bus", "v_recon"):
                getattr(self.system, f.name)[row] = getattr(system, f.name)[0]
        self.system.machine_bus[:] = system.machine_bus
        for f in fields(MeasurementMatrices):
            getattr(self.mats, f.name)[row] = getattr(mats, f.name)
        self.available[row] = available
        self.prior_mean[row] = prior_mean
        self.prior_cov[row] = prior_cov
        if process_noise_cov is None:
            process_noise_cov = self.process_noise_cov_of(system)[0]
        self.process_noise_cov[row] = process_noise_cov
        self.revealed_stages[row] = self.n_stages - 1
        self.hide_stages(row, revealed)

    def process_noise_cov_of(self, system: SwingSystem) -> NDArray[np.float64]:
        """Q per report ``(B', 2n, 2n)`` of the episodes of ``system`` (a batch of B'), at this
        model's report interval, sub-steps and power noise (`held_power_noise_cov`)."""
        return held_power_noise_cov(system, self.report_interval_s, self.substeps_per_report, self.process_noise_pu)

    def _stage_arrays(self) -> list[NDArray]:
        return [self.system.y_red, *(getattr(self.mats, f.name) for f in fields(MeasurementMatrices))]

    # ------------------------------------------------------- helpers
    def _per_episode(self, x: NDArray, stage: NDArray, measurement: bool = False) -> tuple:
        """Stage-selected arrays shaped to broadcast against ``x (B, [K,] 2n)``.

        The measurement matrices are gathered only when asked for (h, not f).
        """
        stage = checked_stages(x, stage, self.revealed_stages)
        rows = np.arange(x.shape[0])
        system = self.system
        y = system.y_red[rows, stage]
        params = (system.e_mag_pu, system.p_mech_pu, system.m_inertia, system.d_pu)
        mats = self.mats.take((rows, stage)) if measurement else None
        if x.ndim == 3:
            y = y[:, None]
            params = tuple(p[:, None] for p in params)
            if measurement:
                mats = mats.take((slice(None), None))
        return y, params, mats

    # ------------------------------------------------------- transition
    def f(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """State after one report interval, with the network of ``stage`` throughout."""
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        return rk4_step(x, self.dt_s, y, e, pm, m, d, n_steps=self.substeps_per_report)

    def f_jacobian(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F = d f / d x ``(B, 2n, 2n)`` exact through the RK4 sub-steps."""
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        return rk4_steps_jacobian(x, self.dt_s, y, e, pm, m, d, self.substeps_per_report)

    def f_jacobian_averaged(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F the transition matrix of the interval-averaged swing Jacobian.

        ``F = expm(A_bar T)``, ``A_bar = (A(x_0) + 4 A(x_mid) + A(x_T)) / 6``: the swing Jacobian
        ``A = [[0, I], [J, diag(c)]]`` averaged over the report interval T by Simpson's rule on
        the states the RK4 sub-steps pass at 0, ``T / 2`` (the mean of the two around it for
        an odd count) and T, and exponentiated in n x n blocks (`block_transition_jacobian`).
        ``A_bar T`` is the first term of the Magnus expansion of the exact linearization; the
        neglected commutator term is ``O(T^3)`` (``scripts/bench.py --only filters`` measures
        the relative difference to `f_jacobian`). Costs about ``12 x 2 n^3`` flops where
        `f_jacobian` costs ``substeps_per_report x 80 n^3``.
        """
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        nodes = steps_with_interval_nodes(lambda s: rk4_step(s, self.dt_s, y, e, pm, m, d), x, self.substeps_per_report)
        (j_0, c), (j_mid, _), (j_end, _) = (swing_jacobian_blocks(s, y, e, m, d) for s in nodes)
        return nodes[-1], block_transition_jacobian(simpson_average(j_0, j_mid, j_end), c, self.report_interval_s)

    # ------------------------------------------------------- measurement
    def h(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """Noise-free measurements of the states ``x`` in ``stage``, ``(B, [K,] m)``."""
        _, (e, *_), mats = self._per_episode(x, stage, measurement=True)
        return measure(x[..., angle_slice(self.n_machines)], e, mats, self.kinds)

    def h_jacobian(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """dh/dx ``(B, m, 2n)`` for ``x (B, 2n)``; the speed columns are zero."""
        _, (e, *_), mats = self._per_episode(x, stage, measurement=True)
        jac = np.zeros((*x.shape[:-1], self.n_channels, self.n_states))
        jac[..., : self.n_machines] = measure_jacobian(x[..., angle_slice(self.n_machines)], e, mats, self.kinds)
        return jac

    # ------------------------------------------------------- residuals
    def residual_z(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """``a - b`` for measurement vectors, angle channels wrapped to (-pi, pi]."""
        r = np.array(a - b, dtype=float)
        angles = self._angle_channels
        r[..., angles] = wrap_angle(r[..., angles])
        return r

    def residual_x(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """``a - b`` for states, rotor-angle entries wrapped to (-pi, pi]."""
        return state_error(a, b)

    @property
    def measurement_noise_cov(self) -> NDArray[np.float64]:
        """R as a dense ``(m, m)`` diagonal matrix."""
        return np.diag(self.measurement_noise_var)
