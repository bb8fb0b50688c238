"""`DetailedSystemModel`: an estimator's model of B episodes of a detailed (PSS/E-data) system.

The same interface as the classical `psdse_gym.model.SystemModel` (what the baselines use:
f, h and their Jacobians, Q, R, the prior, residuals), over another state: the estimator
model's own (`state_names`, `state_kinds`; a `psdse_gym.dynamics.detailed.system.StateLayout`).
Which models it holds is the task's *estimator-model choice* (`ESTIMATOR_MODELS`):

==============  ==============================================================================
``exact``       the plant's own records: machines, exciters, governors, stabilizers
``two-axis``    GENROU / GENSAL as TWOAXIS (fourth order, no dampers, no saturation) with
                ``x'_q = x'_d``, the plant's controls (`two_axis_records`)
``classical``   every machine as GENCLS (H, D, x'_d), no controls (`GENCLS.records_from`)
``unknown-      the plant's machines, no exciter or governor model: each unit's E_fd and P_m
input``         are states that random-walk (`psdse_gym.dynamics.detailed.inputs`)
==============  ==============================================================================

The plant and the estimator run the same code (`psdse_gym.dynamics.detailed`); they differ in
which records build it. f is the RK4 transition over one report with the network of the
telemetered stage (`psdse_gym.dynamics.detailed.integrate.rk4_step`, the truth's step), h the
PMU channels of the estimator's network (`psdse_gym.dynamics.detailed.measurement`): the phasor
channels from the sources E, the frequency and ROCOF channels (where the layout has them) from
E and its derivatives along the model's own motion (`measure_frequency`).

Jacobians by complex step
-------------------------
``F = df/dx``, ``dE/dx`` (for the phasor rows of ``dh/dx``) and the frequency rows of ``dh/dx``
are complex-step derivatives (Squire & Trapp,
SIAM Review 40, 1998; Martins, Sturdza & Alonso, ACM TOMS 29, 2003): the N perturbed states
``x + i h e_k`` go through f as one batch of ``B N`` rows, and ``Im f(x + i h e_k) / h`` is
column k. With ``h = 1e-30`` there is no subtraction, so the result is exact to rounding, not
to a finite-difference step, and it differentiates every model (limits, saturation, the
projection after a step) without a hand-written Jacobian per model. It needs f to be
complex-analytic on the way (no ``abs``, ``real`` or float buffers in the derivative); the
tests hold F and dh/dx to central finite differences on every model choice.

Stages are revealed as in `SystemModel`: a stage slot is filled in only once a report's
telemetered stage shows it; f and h refuse a hidden stage with `StageNotRevealedError`.

Shapes: ``x (B, N)`` or ``(B, K, N)`` (sigma points, particles), ``stage (B,)``, ``z (B, [K,] m)``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import fields

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from psdse_gym.dynamics.detailed.inputs import EFDIN, PMIN
from psdse_gym.dynamics.detailed.integrate import rk4_step
from psdse_gym.dynamics.detailed.machines.gencls import GENCLS
from psdse_gym.dynamics.detailed.machines.twoaxis import TWOAXIS
from psdse_gym.dynamics.detailed.measurement import measure_frequency
from psdse_gym.dynamics.detailed.registry import model_class
from psdse_gym.dynamics.detailed.system import DetailedSystem
from psdse_gym.dynamics.event_grid import simpson_average, steps_with_interval_nodes
from psdse_gym.dynamics.state import state_error, wrap_angle
from psdse_gym.errors import ConfigError
from psdse_gym.measurements.config import FREQUENCY_KINDS
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.phasors import MeasurementMatrices, measure_sources, measure_sources_jacobian
from psdse_gym.model import ModelStructure, StageSlots, checked_stages

#: The estimator-model choices (module docstring).
ESTIMATOR_MODELS = ("exact", "two-axis", "classical", "unknown-input")

#: Standard deviation per report of the random walk of the unknown inputs (pu, machine base):
#: what Q lets E_fd and P_m move by in one report. A fault moves a high-gain exciter's E_fd by
#: about 0.1 pu a report and a steam governor's P_m by about 1e-3; these are round values of
#: that order, not tuned.
UNKNOWN_INPUT_WALK_STD_PU = {"efd_pu": 0.05, "pm_pu": 0.005}

#: Imaginary step of the complex-step derivatives (any value far below 1e-8 gives the same result).
COMPLEX_STEP = 1e-30

#: Variance floor added to Q's diagonal per report (rad^2, pu^2): keeps P positive definite. Far
#: below the classical model's 1e-12 (`psdse_gym.model.PROCESS_NOISE_FLOOR`): the held power noise
#: moves the fluxes and exciter states the measurements pin down by far less than 1e-6 per report,
#: and a 1e-12 floor there made P too large in ~20 of Kundur's 52 directions (the UKF's mean NEES
#: fell to about half the state dimension on Clean; 1e-16 puts it in the band).
DETAILED_PROCESS_NOISE_FLOOR = 1e-16


#: The states of an estimator model that are *not* the plant's quantity of the same name (the
#: rest are, and are scored): the classical angle is that of E' behind x'_d, not the rotor's
#: (they differ by the machine's internal load angle, tens of degrees); the two-axis E'_d is the
#: EMF behind x'_d once ``x'_q = x'_d``, not GENROU's behind x'_q.
#: The unknown-input model's P_m is the plant's, but a signal of its governor, not a state.
NOT_THE_PLANTS = {"exact": (), "two-axis": ("e_d1_pu",), "classical": ("delta_rad",), "unknown-input": ("pm_pu",)}


#: The per-episode attributes besides the measurement matrices that `DetailedSystemModel.episode_arrays`
#: stores (the matrices are ``"mats.<field>"``).
EPISODE_ARRAY_FIELDS = ("stage_gu", "stage_gw", "available", "revealed_stages", "prior_mean", "prior_cov",
                        "process_noise_cov")


def concatenate_episode_arrays(parts: Sequence[Mapping[str, NDArray]]) -> dict[str, NDArray]:
    """`DetailedSystemModel.episode_arrays` of several models joined along the episode axis.

    The stage factors of models that held stage changes of different widths are padded with
    zero columns of ``stage_gu`` and zero rows of ``stage_gw`` to the widest (as `set_episode`
    pads a model's own rows): ``gu gw`` is unchanged.
    """
    width = max(int(np.shape(p["stage_gu"])[-1]) for p in parts)
    padded = []
    for p in parts:
        extra = width - int(np.shape(p["stage_gu"])[-1])
        p = dict(p)
        if extra:
            gu, gw = np.asarray(p["stage_gu"]), np.asarray(p["stage_gw"])
            slots = np.arange(gu.shape[1])
            hidden = np.where(slots[None, :] > np.asarray(p["revealed_stages"])[:, None], np.nan, 0.0)  # (E, S)
            p["stage_gu"] = np.concatenate([gu, np.broadcast_to(hidden[:, :, None, None], (*gu.shape[:3], extra))], -1)
            p["stage_gw"] = np.concatenate(
                [gw, np.broadcast_to(hidden[:, :, None, None], (*gw.shape[:2], extra, gw.shape[3]))], -2)
        padded.append(p)
    return {k: np.concatenate([p[k] for p in padded]) for k in padded[0]}


def estimator_records(records, choice: str) -> tuple:
    """The dynamic records of the estimator-model ``choice`` (`ESTIMATOR_MODELS`) for a plant's ``records``."""
    if choice == "exact":
        return tuple(records)
    if choice == "two-axis":
        return two_axis_records(records)
    if choice == "classical":
        return GENCLS.records_from(records)
    if choice == "unknown-input":
        return unknown_input_records(records)
    raise ConfigError(f"estimator_model must be one of {ESTIMATOR_MODELS}, got {choice!r}")


def unknown_input_records(records) -> tuple:
    """The machine records, and an `EFDIN` / `PMIN` record for each unit whose plant has an
    exciter / a governor (a unit without one holds its E_fd / P_m, in the plant as here)."""
    kinds = {name: model_class(name).kind for name in {r.model.upper() for r in records}}
    out = [r for r in records if kinds[r.model.upper()] == "machine"]
    for r in records:
        unknown = {"exciter": EFDIN, "governor": PMIN}.get(kinds[r.model.upper()])
        if unknown is not None:
            out.append(type(r)(model=unknown.name, bus=r.bus, unit_id=r.unit_id, values=(),
                               source=f"{r.source} (its output as a state)"))
    return tuple(out)


def two_axis_records(records) -> tuple:
    """`TWOAXIS.records_from` with ``X'q = X'd``: no transient saliency.

    With ``x'_q != x'_d`` the stator is salient and the network equations are real-linear only
    with a rotor-angle-dependent term (`psdse_gym.dynamics.detailed.network`), solved by a
    complex Newton step that neither the linear PMU matrices nor a complex-step derivative
    go through. Equal transient reactances are the classic simplification of the two-axis
    model in a multimachine network (Sauer & Pai, *Power System Dynamics and Stability*, 1998,
    sec. 7.2), and an estimator model is allowed to be simpler than the plant.
    """
    out = []
    for r in TWOAXIS.records_from(records):
        if r.model == TWOAXIS.name:
            v = r.values  # T'do T'qo H D Xd Xq X'd X'q
            r = type(r)(model=r.model, bus=r.bus, unit_id=r.unit_id, values=(*v[:7], v[6]),
                        source=f"{r.source} (X'q = X'd)")
        out.append(r)
    return tuple(out)


class DetailedSystemModel(StageSlots):
    """Batched detailed model of B episodes at one operating point; see the module docstring.

    Attributes
    ----------
    system
        The estimator's `DetailedSystem` (a batch of one at the pre-disturbance state: its
        blocks, base network and equilibrium ``x0``); the episodes' stages are the factors below.
    state_names, state_kinds, angle_index, speed_index
        The estimator state's layout (`StateLayout`): ``(N,)`` names and kinds, the rotor angle
        and speed of each machine ``(n,)`` in generator order.
    input_index
        ``(p,)`` positions of the unknown-input states (E_fd, P_m) of the ``unknown-input`` model,
        in state order; empty for the other models (`baselines.ekf_ui.EKFUI` estimates them as inputs).
    layout
        The measurement channel layout.
    n_machines, n_states, n_channels, n_stages, batch_size
        n, N, m, S (stage slots), B.
    report_interval_s, substeps_per_report, dt_s
        f covers one report with ``substeps_per_report`` RK4 steps of ``dt_s``.
    stage_gu, stage_gw
        ``(B, S, 2n, 2R)``, ``(B, S, 2R, 2n)``: each episode's stage factors of the estimator's
        network (`PortNetwork.gu`, ``gw``; NaN in the stages not yet revealed).
    mats, available
        `MeasurementMatrices` with leading ``(B, S)``; ``(B, S, m)`` channels that exist.
    revealed_stages
        ``(B,)`` the highest stage slot of each episode the telemetry has shown so far.
    candidates, candidate_labels
        Without stage telemetry: a model of the same episodes whose stage slots are the
        candidate networks, all revealed (`psdse_gym.envs.detailed.candidates`), and their
        labels; None and ``()`` otherwise.
    prior_mean, prior_cov, process_noise_cov
        ``(B, N)``, ``(B, N, N)``, ``(B, N, N)``.
    measurement_noise_var
        ``(m,)`` diagonal of R.
    noise_distribution, student_t_dof
        Shape of the measurement noise, as in `SystemModel`.
    """

    #: Per-episode attributes sliced by `take`.
    EPISODE_FIELDS = ("stage_gu", "stage_gw", "mats", "available", "revealed_stages", "prior_mean", "prior_cov",
                      "process_noise_cov")

    def __init__(
        self,
        system: DetailedSystem,
        layout: ChannelLayout,
        n_stages: int,
        batch_size: int,
        report_interval_s: float,
        substeps_per_report: int,
        process_noise_pu: float,
        noise_distribution: str = "gaussian",
        student_t_dof: float = 3.0,
    ):
        if system.batch_size != 1:
            raise ValueError(f"the model's system is a batch of one (its base network), got {system.batch_size}")
        n, s, b, m = system.n_machines, n_stages, batch_size, layout.n_channels
        big_n = system.x0.shape[1]
        self.system = system
        states = system.layout
        self.state_names, self.state_kinds = states.names, states.kinds
        self.angle_index, self.speed_index = states.angle_index, states.speed_index
        self.input_index = unknown_input_index(system)
        self.layout = layout
        self.kinds = tuple(kind for kind, _ in layout.blocks)
        self._phasor_kinds = tuple(kind for kind in self.kinds if kind not in FREQUENCY_KINDS)
        self._frequency_kinds = tuple(kind for kind in self.kinds if kind in FREQUENCY_KINDS)
        self.n_machines, self.n_states, self.n_channels = n, big_n, m
        self.n_stages, self.batch_size = s, b
        self.report_interval_s = float(report_interval_s)
        self.substeps_per_report = int(substeps_per_report)
        self.dt_s = self.report_interval_s / self.substeps_per_report
        self.stage_gu = np.zeros((b, s, 2 * n, 0))
        self.stage_gw = np.zeros((b, s, 0, 2 * n))
        self.mats = MeasurementMatrices.zeros(layout, (b, s), n)
        self.available = np.ones((b, s, m), dtype=bool)
        self.revealed_stages = np.zeros(b, dtype=np.int64)
        self.candidates: DetailedSystemModel | None = None
        self.candidate_labels: tuple[str, ...] = ()
        self.prior_mean = np.broadcast_to(system.x0[0], (b, big_n)).copy()
        self.prior_cov = np.tile(np.eye(big_n), (b, 1, 1))
        q = held_power_noise_cov(system, self.dt_s, self.substeps_per_report, process_noise_pu)
        q += np.diag(unknown_input_walk_var(system))
        self.process_noise_cov = np.broadcast_to(q, (b, big_n, big_n)).copy()
        self.measurement_noise_var = layout.sigma**2
        self.noise_distribution = str(noise_distribution)
        self.student_t_dof = float(student_t_dof)
        self._angle_channels = np.flatnonzero(layout.is_angle)

    # ------------------------------------------------------------ env side
    def set_episode(
        self, row: int, factors: tuple[NDArray, NDArray], mats: MeasurementMatrices, available: NDArray[np.bool_],
        prior_mean: NDArray, prior_cov: NDArray, revealed: int = 0,
    ) -> None:
        """Load one episode into row ``row``: its stage factors ``(gu (S, 2n, 2R), gw (S, 2R, 2n))``,
        matrices and availability with leading ``(S,)``, the prior. Stages after ``revealed`` are hidden."""
        gu, gw = factors
        if gu.shape[-1] > self.stage_gu.shape[-1]:  # a wider stage change than any so far: pad every row
            extra = gu.shape[-1] - self.stage_gu.shape[-1]
            self.stage_gu = np.concatenate([self.stage_gu, np.zeros((*self.stage_gu.shape[:-1], extra))], axis=-1)
            self.stage_gw = np.concatenate([self.stage_gw, np.zeros((*self.stage_gw.shape[:2], extra,
                                                                    self.stage_gw.shape[-1]))], axis=-2)
        r = gu.shape[-1]
        self.stage_gu[row] = 0.0
        self.stage_gw[row] = 0.0
        self.stage_gu[row, :, :, :r] = gu
        self.stage_gw[row, :, :r, :] = gw
        for f in fields(MeasurementMatrices):
            getattr(self.mats, f.name)[row] = getattr(mats, f.name)
        self.available[row] = available
        self.prior_mean[row] = prior_mean
        self.prior_cov[row] = prior_cov
        self.revealed_stages[row] = self.n_stages - 1
        self.hide_stages(row, revealed)

    def _stage_arrays(self) -> list[NDArray]:
        # The env's private copy is loaded by the same `set_episode` calls: its factors are as wide.
        return [self.stage_gu, self.stage_gw, *(getattr(self.mats, f.name) for f in fields(MeasurementMatrices))]

    def take(self, rows: NDArray[np.int64] | slice) -> DetailedSystemModel:
        """The episodes ``rows`` as a model of their own (shallow: shared parts are the same objects)."""
        out = copy.copy(self)
        for name in self.EPISODE_FIELDS:
            value = getattr(self, name)
            setattr(out, name, value.take((rows,)) if isinstance(value, MeasurementMatrices) else value[rows])
        out.candidates = None if self.candidates is None else self.candidates.take(rows)
        out.batch_size = int(out.prior_mean.shape[0])
        return out

    @property
    def structure(self) -> ModelStructure:
        """Sizes, channel layout, step and state layout (`ModelStructure`; what a learned estimator
        trained on this model must match)."""
        return ModelStructure(
            n_machines=self.n_machines, n_channels=self.n_channels, n_stages=self.n_stages, kinds=self.kinds,
            is_angle=tuple(bool(a) for a in self.layout.is_angle), sigma=tuple(float(s) for s in self.layout.sigma),
            report_interval_s=self.report_interval_s, substeps_per_report=self.substeps_per_report,
            state_kinds=tuple(self.state_kinds), speed_unit_rad_s=float(self.system.omega_s_rad_s),
        )

    def episode_arrays(self, rows: NDArray[np.int64] | slice = slice(None)) -> dict[str, NDArray]:
        """Copies of the per-episode arrays of ``rows``, named ``"mats.<field>"`` / ``"<attribute>"``
        (what a dataset stores of the model; `with_episode_arrays` takes them back).

        The stage factors ``stage_gu (E, S, 2n, 2R)`` and ``stage_gw (E, S, 2R, 2n)`` are as wide
        as the widest stage change this model has held (`concatenate_episode_arrays` joins
        arrays of different widths); stages not revealed are NaN, as in the model.
        """
        out = {f"mats.{f.name}": np.array(getattr(self.mats, f.name)[rows]) for f in fields(MeasurementMatrices)}
        for name in EPISODE_ARRAY_FIELDS:
            out[name] = np.array(getattr(self, name)[rows])
        return out

    def with_episode_arrays(self, arrays: Mapping[str, NDArray]) -> DetailedSystemModel:
        """A model of the same system whose episodes are the stored ``arrays`` (`episode_arrays`'
        names, ``E`` episodes first): what a learned filter trains on. Candidates are not kept."""
        missing = [name for name in (*EPISODE_ARRAY_FIELDS, *(f"mats.{f.name}" for f in fields(MeasurementMatrices)))
                   if name not in arrays]
        if missing:
            raise ConfigError(f"arrays lack the detailed model's episode arrays {missing}; got {sorted(arrays)}")
        out = copy.copy(self)
        for name in EPISODE_ARRAY_FIELDS:
            setattr(out, name, np.array(arrays[name]))
        out.mats = MeasurementMatrices(**{f.name: np.array(arrays[f"mats.{f.name}"])
                                          for f in fields(MeasurementMatrices)})
        out.candidates, out.candidate_labels = None, ()
        out.batch_size = int(out.prior_mean.shape[0])
        shapes = {name: np.shape(getattr(out, name))[:2] for name in ("stage_gu", "stage_gw", "available")}
        if any(shape != (out.batch_size, self.n_stages) for shape in shapes.values()) or out.prior_mean.shape[1:] != (
                self.n_states,):
            raise ConfigError(
                f"arrays of {shapes} (episodes, stages) and a prior of {out.prior_mean.shape} do not fit this model's "
                f"{self.n_stages} stages and {self.n_states} states"
            )
        return out

    # ------------------------------------------------------- helpers
    def _stage_rows(self, x: NDArray, stage: NDArray) -> NDArray[np.int64]:
        if x.shape[-1] != self.n_states:
            raise ValueError(f"states {x.shape} must have the model's {self.n_states} states on their last axis")
        return checked_stages(x, stage, self.revealed_stages)

    def _factors(self, stage: NDArray[np.int64], repeat: int) -> tuple[NDArray, NDArray]:
        rows = np.arange(self.batch_size)
        gu, gw = self.stage_gu[rows, stage], self.stage_gw[rows, stage]
        if repeat > 1:
            gu, gw = np.repeat(gu, repeat, axis=0), np.repeat(gw, repeat, axis=0)
        return gu, gw

    def _transition(self, x: NDArray, factors: tuple[NDArray, NDArray], p_mech_offset_pu=None) -> NDArray:
        for _ in range(self.substeps_per_report):
            x = rk4_step(self.system, x, self.dt_s, factors, p_mech_offset_pu)
        return x

    # ------------------------------------------------------- transition
    def f(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """State after one report interval, with the network of ``stage`` throughout."""
        stage = self._stage_rows(x, stage)
        k = 1 if x.ndim == 2 else x.shape[1]
        return self._transition(x.reshape(-1, self.n_states), self._factors(stage, k)).reshape(x.shape)

    def f_jacobian(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F = df/dx ``(B, N, N)`` by complex step through the RK4 sub-steps."""
        stage = self._stage_rows(x, stage)
        b, big_n = x.shape
        probe = (x[:, None, :] + 1j * COMPLEX_STEP * np.eye(big_n)).reshape(-1, big_n)
        out = self._transition(probe, self._factors(stage, big_n)).reshape(b, big_n, big_n)
        return out.real[:, 0].copy(), np.swapaxes(out.imag, 1, 2) / COMPLEX_STEP

    def f_jacobian_averaged(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F ``(B, N, N)`` the transition matrix of the interval-averaged Jacobian.

        ``F = expm(A_bar T)``: ``A = d(dx/dt)/dx`` by complex step through one derivative
        evaluation at the states the RK4 sub-steps pass at the report's start, middle and end,
        ``A_bar`` their Simpson average, as in the swing model's `SystemModel.f_jacobian_averaged`
        (the first term of the Magnus expansion of the exact linearization; the commutator term,
        ``O(T^3)``, is left out). Three derivative evaluations on N complex rows and an N x N
        matrix exponential, where `f_jacobian` takes ``4 x substeps_per_report`` evaluations on N
        complex rows. Between the nodes it sees nothing: a limit that engages or releases inside
        the report, and the projection back inside a non-windup limit after each sub-step, are
        in `f_jacobian` and not here.
        """
        stage = self._stage_rows(x, stage)
        b, big_n = x.shape
        factors = self._factors(stage, 1)
        nodes = steps_with_interval_nodes(
            lambda s: rk4_step(self.system, s, self.dt_s, factors), x, self.substeps_per_report
        )
        probe = (np.stack(nodes, axis=1)[:, :, None, :] + 1j * COMPLEX_STEP * np.eye(big_n)).reshape(-1, big_n)
        rates = self.system.derivative(probe, self._factors(stage, 3 * big_n)).reshape(b, 3, big_n, big_n)
        a = np.swapaxes(rates.imag, -1, -2) / COMPLEX_STEP  # (B, node, N, N): d(dx/dt)/dx at each node
        a_bar = simpson_average(a[:, 0], a[:, 1], a[:, 2])
        return nodes[-1], scipy.linalg.expm(a_bar * self.report_interval_s)

    # ------------------------------------------------------- measurement
    def _mats(self, x: NDArray, stage: NDArray[np.int64]) -> MeasurementMatrices:
        mats = self.mats.take((np.arange(self.batch_size), stage))
        return mats.take((slice(None), None)) if x.ndim == 3 else mats

    def sources(self, x: NDArray) -> NDArray[np.complex128]:
        """The machines' source phasors E ``(B, [K,] n)`` in generator order (what h measures)."""
        e_re, e_im = self.system.source_phasors(x.reshape(-1, self.n_states))
        return (e_re + 1j * e_im).reshape(*x.shape[:-1], self.n_machines)

    def h(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """Noise-free measurements of the states ``x`` in ``stage``, ``(B, [K,] m)``."""
        stage = self._stage_rows(x, stage)
        z = measure_sources(self.sources(x), self._mats(x, stage), self._phasor_kinds)
        if not self._frequency_kinds:
            return z
        k = 1 if x.ndim == 2 else x.shape[1]
        frequency = self._frequency(x.reshape(-1, self.n_states), stage, k)
        return np.concatenate([z, frequency.reshape(*x.shape[:-1], -1)], axis=-1)

    def _frequency(self, x: NDArray, stage: NDArray[np.int64], repeat: int) -> NDArray:
        """The frequency channels of ``x (B repeat, N)``, each episode's row repeated ``repeat`` times."""
        v_pmu = self.mats.v_pmu[np.arange(self.batch_size), stage]
        v_pmu = np.repeat(v_pmu, repeat, axis=0) if repeat > 1 else v_pmu
        return measure_frequency(self.system, x, self._factors(stage, repeat), v_pmu, "rocof" in self._frequency_kinds)

    def h_jacobian(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """dh/dx ``(B, m, N)`` for ``x (B, N)``: the chain rule through E, with dE/dx by complex step."""
        stage = self._stage_rows(x, stage)
        b, big_n = x.shape
        probe = (x[:, None, :] + 1j * COMPLEX_STEP * np.eye(big_n)).reshape(-1, big_n)
        e_re, e_im = self.system.source_phasors(probe)
        e_re, e_im = e_re.reshape(b, big_n, -1), e_im.reshape(b, big_n, -1)
        e = e_re[:, 0].real + 1j * e_im[:, 0].real
        de = np.swapaxes(e_re.imag + 1j * e_im.imag, 1, 2) / COMPLEX_STEP  # (B, n, N)
        jac = measure_sources_jacobian(e, de, self._mats(x, stage), self._phasor_kinds)
        if not self._frequency_kinds:
            return jac
        frequency = self._frequency(probe, stage, big_n).imag.reshape(b, big_n, -1) / COMPLEX_STEP
        return np.concatenate([jac, np.swapaxes(frequency, 1, 2)], axis=-2)

    # ------------------------------------------------------- residuals
    def residual_z(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """``a - b`` for measurement vectors, angle channels wrapped to (-pi, pi]."""
        r = np.array(a - b, dtype=float)
        r[..., self._angle_channels] = wrap_angle(r[..., self._angle_channels])
        return r

    def residual_x(self, a: NDArray, b: NDArray) -> NDArray[np.float64]:
        """``a - b`` for states, rotor-angle entries wrapped to (-pi, pi]."""
        return state_error(a, b, self.angle_index)

    @property
    def measurement_noise_cov(self) -> NDArray[np.float64]:
        """R as a dense ``(m, m)`` diagonal matrix."""
        return np.diag(self.measurement_noise_var)


def _input_blocks(system: DetailedSystem) -> list:
    return [block for block in system.blocks if block.model in (EFDIN, PMIN)]


def unknown_input_index(system: DetailedSystem) -> NDArray[np.int64]:
    """``(p,)`` positions of the unknown-input states (`EFDIN`, `PMIN` blocks), ascending."""
    index = [np.arange(b.offset, b.offset + b.n_states) for b in _input_blocks(system)]
    return np.sort(np.concatenate(index)) if index else np.zeros(0, dtype=np.int64)


def unknown_input_walk_var(system: DetailedSystem) -> NDArray[np.float64]:
    """``(N,)`` the random walk's variance per report of each unknown-input state (0 for the others)."""
    var = np.zeros(system.x0.shape[1])
    for block in _input_blocks(system):
        var[block.offset : block.offset + block.n_states] = UNKNOWN_INPUT_WALK_STD_PU[block.model.signal] ** 2
    return var


def held_power_noise_cov(
    system: DetailedSystem, dt_s: float, substeps_per_report: int, process_noise_pu: float
) -> NDArray[np.float64]:
    """Q per report ``(N, N)`` of a mechanical-power noise held over each report.

    The truth adds ``w ~ N(0, process_noise_pu^2 I)`` (pu, system base, one draw per machine
    and report) to every machine's mechanical power for the length of a report, as the
    classical truth does (`psdse_gym.model.held_power_noise_cov`). To first order the state
    after the report moves by ``G w`` with ``G = df/dw`` at the pre-disturbance equilibrium
    (complex step over the n machines, through the same RK4 sub-steps as f), so
    ``Q = sigma^2 G G^T`` plus `DETAILED_PROCESS_NOISE_FLOOR` on the diagonal (rad^2 and pu^2;
    the speeds' floor is divided by ``omega_s^2``, a speed being in pu).
    """
    n, big_n = system.n_machines, system.x0.shape[1]
    factors = tuple(np.repeat(f, n, axis=0) for f in system.network.stage_factors(np.zeros(1, dtype=np.int64)))
    x = np.repeat(system.x0, n, axis=0).astype(complex)
    # w is on the system base; the machines' P_m is on their own (internal order).
    offset = 1j * COMPLEX_STEP * np.eye(n) / system.mbase_ratio
    for _ in range(substeps_per_report):
        x = rk4_step(system, x, dt_s, factors, offset)
    gain_internal = x.imag.T / COMPLEX_STEP  # (N, n): column i, internal machine i
    q = process_noise_pu**2 * (gain_internal @ gain_internal.T)
    # A speed in pu is 1 / omega_s of one in rad/s.
    floor = np.full(big_n, DETAILED_PROCESS_NOISE_FLOOR)
    floor[system.layout.speed_index] /= system.omega_s_rad_s**2
    return 0.5 * (q + q.T) + np.diag(floor)
