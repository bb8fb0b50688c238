"""`SystemModel`: what a model-based estimator may know, for a batch of B episodes.

It holds the estimator's *model* of each episode (which equals the truth unless the env
was made with a ``model_error``): the reduced network of every stage (the stage in force is
telemetered in the observation), the machine constants, the report interval and RK4
sub-steps, the noise covariances, and a prior on the initial state. Its methods are the
discrete transition over one report and the measurement function, batched, with their
analytic Jacobians.

The env refreshes the rows of the episodes it resets, in place, so an estimator built
once from ``env.unwrapped.model`` always sees the current episodes. A scalar env's model
is a batch of one.

Shapes: ``x (B, 2n)`` or ``(B, K, 2n)`` (K sigma points / particles per episode),
``stage (B,)`` integers, ``z (B, [K,] m)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.simulate import rk4_step, rk4_step_jacobian
from psdse_gym.dynamics.state import angle_slice, wrap_angle
from psdse_gym.dynamics.swing import block_transition_jacobian, swing_jacobian_blocks
from psdse_gym.dynamics.system import SwingSystem
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.phasors import MeasurementMatrices, measure, measure_jacobian

#: Variance floor added to every diagonal entry of Q (rad^2 and (rad/s)^2): keeps P positive
#: definite when the truth has no process noise.
PROCESS_NOISE_FLOOR = 1e-12


def process_noise_speed_std(process_noise_pu: float, report_interval_s: float, m: NDArray) -> NDArray:
    """Std of the per-report speed kick from a mechanical-power noise of std ``process_noise_pu``.

    A power error dP held over one report interval dt changes the speed by dP dt / M.
    """
    return process_noise_pu * report_interval_s / m


class SystemModel:
    """Batched model of B episodes; see the module docstring.

    Attributes
    ----------
    layout
        The measurement channel layout (names, sigmas, angle channels).
    n_machines, n_states, n_channels, n_stages, batch_size
        Sizes: n, 2n, m, S (stage slots), B.
    report_interval_s, n_substeps, dt_s
        The transition covers one report with ``n_substeps`` RK4 steps of ``dt_s``.
    y_red
        ``(B, S, n, n)`` reduced admittance per stage.
    mats
        `MeasurementMatrices` with leading ``(B, S)``.
    available
        ``(B, S, m)`` channels that exist in each stage.
    e_mag_pu, p_mech_pu, m, d_pu
        ``(B, n)`` machine constants (M = 2H/omega_s).
    x_equilibrium
        ``(B, 2n)`` the model's pre-disturbance equilibrium.
    prior_mean, prior_cov
        ``(B, 2n)``, ``(B, 2n, 2n)``: the prior on the initial state the env provides.
    process_noise_cov
        ``(B, 2n, 2n)`` Q per report.
    measurement_noise_var
        ``(m,)`` diagonal of R.
    noise_distribution, student_t_dof
        Shape of the measurement noise (``"gaussian"``, ``"laplace"`` or ``"student_t"``
        with that many dof), scaled to variance R; a likelihood-based estimator (the particle
        filter) reads it, a Gaussian filter sees only R.
    """

    def __init__(
        self,
        layout: ChannelLayout,
        n_machines: int,
        n_stages: int,
        batch_size: int,
        report_interval_s: float,
        n_substeps: int,
        process_noise_pu: float,
        noise_distribution: str = "gaussian",
        student_t_dof: float = 3.0,
    ):
        n, s, b, m = n_machines, n_stages, batch_size, layout.n_channels
        self.layout = layout
        self.n_machines, self.n_states, self.n_channels = n, 2 * n, m
        self.n_stages, self.batch_size = s, b
        self.report_interval_s = float(report_interval_s)
        self.n_substeps = int(n_substeps)
        self.dt_s = self.report_interval_s / self.n_substeps
        self.process_noise_pu = float(process_noise_pu)
        self.kinds = tuple(kind for kind, _ in layout.blocks)
        self.y_red = np.zeros((b, s, n, n), dtype=complex)
        self.mats = MeasurementMatrices(
            v_pmu=np.zeros((b, s, len(layout.pmu_bus), n), dtype=complex),
            v_term=np.zeros((b, s, len(layout.gen_rows), n), dtype=complex),
            y_term=np.zeros((b, s, len(layout.gen_rows), n), dtype=complex),
            i_branch=np.zeros((b, s, len(layout.branch_rows), n), dtype=complex),
        )
        self.available = np.ones((b, s, m), dtype=bool)
        self.e_mag_pu = np.ones((b, n))
        self.p_mech_pu = np.zeros((b, n))
        self.m = np.ones((b, n))
        self.d_pu = np.zeros((b, n))
        self.x_equilibrium = np.zeros((b, 2 * n))
        self.prior_mean = np.zeros((b, 2 * n))
        self.prior_cov = np.tile(np.eye(2 * n), (b, 1, 1))
        self.process_noise_cov = np.tile(PROCESS_NOISE_FLOOR * np.eye(2 * n), (b, 1, 1))
        self.measurement_noise_var = layout.sigma**2
        self.noise_distribution = str(noise_distribution)
        self.student_t_dof = float(student_t_dof)
        self._angle_channels = np.flatnonzero(layout.is_angle)

    # ------------------------------------------------------------ env side
    def set_episode(
        self,
        row: int,
        system: SwingSystem,
        mats: MeasurementMatrices,
        available: NDArray[np.bool_],
        prior_mean: NDArray,
        prior_cov: NDArray,
    ) -> None:
        """Load one episode's model into batch row ``row`` (called by the env at reset).

        ``system`` is a batch of one padded to `n_stages`; ``mats`` and ``available``
        have leading ``(S,)``.
        """
        self.y_red[row] = system.y_red[0]
        for name in ("v_pmu", "v_term", "y_term", "i_branch"):
            getattr(self.mats, name)[row] = getattr(mats, name)
        self.available[row] = available
        self.e_mag_pu[row] = system.e_mag_pu[0]
        self.p_mech_pu[row] = system.p_mech_pu[0]
        self.m[row] = system.m[0]
        self.d_pu[row] = system.d_pu[0]
        self.x_equilibrium[row] = system.x0[0]
        self.prior_mean[row] = prior_mean
        self.prior_cov[row] = prior_cov
        q = np.full(self.n_states, PROCESS_NOISE_FLOOR)
        sigma_w = process_noise_speed_std(self.process_noise_pu, self.report_interval_s, system.m[0])
        q[self.n_machines :] += sigma_w**2
        self.process_noise_cov[row] = np.diag(q)

    # ------------------------------------------------------- helpers
    def _per_episode(self, x: NDArray, stage: NDArray, measurement: bool = False) -> tuple:
        """Stage-selected arrays shaped to broadcast against ``x (B, [K,] 2n)``.

        The measurement matrices are gathered only when asked for (h, not f).
        """
        stage = np.asarray(stage, dtype=np.int64).reshape(-1)
        if x.shape[0] != self.batch_size or stage.shape[0] != self.batch_size:
            raise ValueError(
                f"states {x.shape} and stages ({stage.shape[0]},) must have the model's batch size "
                f"{self.batch_size} on their first axis (one row per episode)"
            )
        rows = np.arange(x.shape[0])
        y = self.y_red[rows, stage]
        params = (self.e_mag_pu, self.p_mech_pu, self.m, self.d_pu)
        mats = self.mats.take((rows, stage)) if measurement else None
        if x.ndim == 3:
            y = y[:, None]
            params = tuple(p[:, None] for p in params)
            if measurement:
                mats = MeasurementMatrices(*(a[:, None] for a in (mats.v_pmu, mats.v_term, mats.y_term, mats.i_branch)))
        return y, params, mats

    # ------------------------------------------------------- transition
    def f(self, x: NDArray, stage: NDArray) -> NDArray[np.float64]:
        """State after one report interval, with the network of ``stage`` throughout."""
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        for _ in range(self.n_substeps):
            x = rk4_step(x, self.dt_s, y, e, pm, m, d)
        return x

    def f_jacobian(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F = d f / d x ``(B, 2n, 2n)`` exact through the RK4 sub-steps."""
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        jac = np.broadcast_to(np.eye(self.n_states), (*x.shape[:-1], self.n_states, self.n_states))
        for _ in range(self.n_substeps):
            x, j_step = rk4_step_jacobian(x, self.dt_s, y, e, pm, m, d)
            jac = j_step @ jac
        return x, jac

    def f_jacobian_averaged(self, x: NDArray, stage: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f(x), F)`` with F the transition matrix of the interval-averaged swing Jacobian.

        ``F = expm(A_bar T)``, ``A_bar = (A(x_0) + 4 A(x_mid) + A(x_T)) / 6``: the swing Jacobian
        ``A = [[0, I], [J, diag(c)]]`` averaged over the report interval T by Simpson's rule on
        the states the RK4 sub-steps pass at 0, ``T / 2`` (the mean of the two around it for
        an odd count) and T, and exponentiated in n x n blocks (`block_transition_jacobian`).
        ``A_bar T`` is the first term of the Magnus expansion of the exact linearization; the
        neglected commutator term is ``O(T^3)`` (relative error ~5e-5 against `f_jacobian` on
        39-bus faults at 60 reports/s, ~3x below the midpoint ``A(x_mid)`` alone). Costs about
        ``12 x 2 n^3`` flops where `f_jacobian` costs ``n_substeps x 80 n^3``.
        """
        y, (e, pm, m, d), _ = self._per_episode(x, stage)
        x_start = x_mid = x
        for k in range(self.n_substeps):
            if 2 * k == self.n_substeps:
                x_mid = x
            x_next = rk4_step(x, self.dt_s, y, e, pm, m, d)
            if 2 * k + 1 == self.n_substeps:
                x_mid = 0.5 * (x + x_next)
            x = x_next
        (j_0, c), (j_mid, _), (j_end, _) = (swing_jacobian_blocks(s, y, e, m, d) for s in (x_start, x_mid, x))
        j_bar = (j_0 + 4.0 * j_mid + j_end) / 6.0
        return x, block_transition_jacobian(j_bar, c, self.report_interval_s)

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
        r = np.array(a - b, dtype=float)
        r[..., angle_slice(self.n_machines)] = wrap_angle(r[..., angle_slice(self.n_machines)])
        return r

    @property
    def measurement_noise_cov(self) -> NDArray[np.float64]:
        """R as a dense ``(m, m)`` diagonal matrix."""
        return np.diag(self.measurement_noise_var)
