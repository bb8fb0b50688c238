"""Fixed-step integrators of the swing equations: RK4 steps, their exact Jacobian, and the
batched `RK4Integrator` that the simulator and the envs step with.

The RK4 integrator advances all B scenarios of a `SwingSystem` on one time grid with exact
stops at events (`psdse_gym.dynamics.event_grid`); the steps between events are one compiled
call over the whole batch (`psdse_gym.dynamics.swing_kernel`), and so is a report's Jacobian
(`rk4_steps_jacobian`). The one-step Jacobian and the power sensitivity are numpy, on
`swing_rhs` and `swing_jacobian`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.event_grid import EventGridIntegrator, rk4
from psdse_gym.dynamics.swing import swing_jacobian, swing_rhs
from psdse_gym.dynamics.swing_kernel import (
    block_networks,
    rk4_swing_blocked_rows,
    rk4_swing_jacobian_rows,
    rk4_swing_rows,
    set_blocked_networks,
)
from psdse_gym.dynamics.system import SwingSystem

#: Largest system (machines) `rk4_step` integrates with the compiled kernel. Its products are
#: written loops over SIMD lanes of scenarios; beyond a few dozen machines BLAS's n x n
#: products (the numpy path) are faster, at batch 1 by far. Of the built-in cases wscc9,
#: ieee14 and ieee39 take the kernel, ieee118 and the larger grids numpy.
COMPILED_MAX_MACHINES = 40


def rk4_step(
    x: NDArray,
    h: float | NDArray,
    y_red: NDArray,
    e_mag: NDArray,
    p_mech: NDArray,
    m: NDArray,
    d: NDArray,
    n_steps: int = 1,
) -> NDArray[np.float64]:
    """``n_steps`` classical RK4 steps (`event_grid.rk4`) of the swing equations.

    Systems of up to `COMPILED_MAX_MACHINES` machines take the compiled kernel
    (`psdse_gym.dynamics.swing_kernel`), larger ones `rk4_step_numpy` (whose BLAS products
    are faster there); the choice depends on n alone, so a row's numbers never depend on
    the batch it is in.

    Parameters
    ----------
    x
        States ``(..., 2n)``: angles (rad), speed deviations (rad/s).
    h
        Step, s: a scalar or an array broadcasting against ``x[..., :1]`` (``(B, 1)``).
    y_red
        Reduced admittances ``(..., n, n)`` complex pu, whose leading axes broadcast against
        ``x``'s (``(B, 1, n, n)`` for K sigma points ``(B, K, 2n)`` of B episodes).
    e_mag, p_mech, m, d
        |E'| (pu), P_m (pu), M = 2H/omega_s (pu s^2/rad), D (pu per rad/s), each broadcasting
        against ``(..., n)``.
    n_steps
        Steps of ``h`` to take with these arrays.

    Returns
    -------
    NDArray
        The state after the steps, shaped as ``x``; on the compiled path equal to
        `rk4_step_numpy`'s to round-off (the kernel's own cos, sin and sums).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] // 2 > COMPILED_MAX_MACHINES:
        return rk4_step_numpy(x, h, y_red, e_mag, p_mech, m, d, n_steps)
    args = _kernel_rows(x, h, y_red, e_mag, p_mech, m, d)
    out = np.empty_like(args[0])
    rk4_swing_rows(args[0], args[1], int(n_steps), *args[2:], out)
    return out.reshape(x.shape)


def rk4_steps_jacobian(
    x: NDArray, h: float, y_red: NDArray, e_mag: NDArray, p_mech: NDArray, m: NDArray, d: NDArray, n_steps: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`rk4_step` over ``n_steps`` steps and the exact Jacobian of that map, ``(B, 2n)`` and ``(B, 2n, 2n)``.

    Arguments as `rk4_step` (``x (B, 2n)``). Up to `COMPILED_MAX_MACHINES` machines the
    compiled kernel carries the tangent through every RK4 stage (its state is `rk4_step`'s, bit
    for bit); larger systems chain `rk4_step_jacobian`'s steps in numpy.
    """
    x = np.asarray(x, dtype=np.float64)
    n_states = x.shape[-1]
    if n_states // 2 > COMPILED_MAX_MACHINES:
        jac = np.broadcast_to(np.eye(n_states), (*x.shape[:-1], n_states, n_states))
        for _ in range(n_steps):
            x, j_step = rk4_step_jacobian(x, h, y_red, e_mag, p_mech, m, d)
            jac = j_step @ jac
        return x, jac
    args = _kernel_rows(x, h, y_red, e_mag, p_mech, m, d)
    out = np.empty_like(args[0])
    out_jac = np.empty((out.shape[0], n_states, n_states))
    rk4_swing_jacobian_rows(args[0], args[1], int(n_steps), *args[2:], out, out_jac)
    return out.reshape(x.shape), out_jac.reshape((*x.shape, n_states))


def _kernel_rows(x, h, y_red, e_mag, p_mech, m, d) -> tuple:
    """The kernel's arguments for `rk4_step`'s: rows ``(R, 2n)``, steps ``(R,)``, the networks'
    real and imaginary parts ``(E, n, n)``, each row's network ``(R,)`` and parameters ``(R, n)``."""
    lead, n = x.shape[:-1], x.shape[-1] // 2
    n_rows = int(np.prod(lead, dtype=np.int64))
    networks = np.asarray(y_red).reshape(-1, n, n)
    episode = np.broadcast_to(np.arange(networks.shape[0]).reshape(np.shape(y_red)[:-2]), lead).reshape(n_rows)

    def rows(a):
        return np.ascontiguousarray(np.broadcast_to(a, (*lead, n)), dtype=np.float64).reshape(n_rows, n)

    h_rows = np.ascontiguousarray(np.broadcast_to(np.asarray(h, dtype=np.float64), (*lead, 1))).reshape(n_rows)
    return (
        np.ascontiguousarray(x).reshape(n_rows, 2 * n), h_rows,
        np.ascontiguousarray(networks.real), np.ascontiguousarray(networks.imag), np.ascontiguousarray(episode),
        rows(e_mag), rows(p_mech), rows(m), rows(d),
    )


def rk4_step_numpy(
    x: NDArray,
    h: float | NDArray,
    y_red: NDArray,
    e_mag: NDArray,
    p_mech: NDArray,
    m: NDArray,
    d: NDArray,
    n_steps: int = 1,
) -> NDArray[np.float64]:
    """`rk4_step` in numpy: `event_grid.rk4` on `swing_rhs`, ``n_steps`` times (same arguments).

    What `rk4_step` runs for systems of more than `COMPILED_MAX_MACHINES` machines, and the
    plain version the compiled kernel is tested against.
    """
    for _ in range(n_steps):
        x = rk4(lambda z: swing_rhs(z, y_red, e_mag, p_mech, m, d), x, h)
    return x


def rk4_step_jacobian(
    x: NDArray, h: float, y_red: NDArray, e_mag: NDArray, p_mech: NDArray, m: NDArray, d: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`rk4_step` and its exact Jacobian d x_next / d x, ``(B, 2n)`` and ``(B, 2n, 2n)``.

    Differentiates the four RK4 stages by the chain rule (``J_s = A(x_s) (I + c h J_{s-1})``
    with ``A = d swing_rhs / dx``), so the EKF linearizes the discrete map it predicts with.
    """
    eye = np.eye(x.shape[-1])
    k1 = swing_rhs(x, y_red, e_mag, p_mech, m, d)
    j1 = swing_jacobian(x, y_red, e_mag, m, d)
    x2 = x + (0.5 * h) * k1
    k2 = swing_rhs(x2, y_red, e_mag, p_mech, m, d)
    j2 = swing_jacobian(x2, y_red, e_mag, m, d) @ (eye + (0.5 * h) * j1)
    x3 = x + (0.5 * h) * k2
    k3 = swing_rhs(x3, y_red, e_mag, p_mech, m, d)
    j3 = swing_jacobian(x3, y_red, e_mag, m, d) @ (eye + (0.5 * h) * j2)
    x4 = x + h * k3
    k4 = swing_rhs(x4, y_red, e_mag, p_mech, m, d)
    j4 = swing_jacobian(x4, y_red, e_mag, m, d) @ (eye + h * j3)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x_next, eye + (h / 6.0) * (j1 + 2.0 * j2 + 2.0 * j3 + j4)


def rk4_power_sensitivity(
    x: NDArray, h: float, n_steps: int, y_red: NDArray, e_mag: NDArray, p_mech: NDArray, m: NDArray, d: NDArray
) -> NDArray[np.float64]:
    """d x(t + n_steps h) / d P_m over ``n_steps`` RK4 steps from ``x``, ``(B, 2n, n)``.

    The sensitivity of the discrete map to a mechanical-power offset held over the steps (what
    a held power noise does to the state), by the chain rule through every RK4 stage::

        S_k = A(x_k) X_s + B,   X_2 = X + h/2 S_1,  X_3 = X + h/2 S_2,  X_4 = X + h S_3,
        X_next = X + h/6 (S_1 + 2 S_2 + 2 S_3 + S_4)

    with ``A = d swing_rhs / dx`` at each stage's state, ``B = d swing_rhs / d P_m = [0; M^-1]``
    and X the sensitivity of the state so far (0 at the start).
    """
    n = x.shape[-1] // 2
    b_mat = np.zeros((*x.shape[:-1], 2 * n, n))
    b_mat[..., n:, :] = np.einsum("...i,ij->...ij", 1.0 / m, np.eye(n))
    sens = np.zeros_like(b_mat)
    for _ in range(n_steps):
        k1 = swing_rhs(x, y_red, e_mag, p_mech, m, d)
        s1 = swing_jacobian(x, y_red, e_mag, m, d) @ sens + b_mat
        x2, x_sens2 = x + (0.5 * h) * k1, sens + (0.5 * h) * s1
        k2 = swing_rhs(x2, y_red, e_mag, p_mech, m, d)
        s2 = swing_jacobian(x2, y_red, e_mag, m, d) @ x_sens2 + b_mat
        x3, x_sens3 = x + (0.5 * h) * k2, sens + (0.5 * h) * s2
        k3 = swing_rhs(x3, y_red, e_mag, p_mech, m, d)
        s3 = swing_jacobian(x3, y_red, e_mag, m, d) @ x_sens3 + b_mat
        x4, x_sens4 = x + h * k3, sens + h * s3
        k4 = swing_rhs(x4, y_red, e_mag, p_mech, m, d)
        s4 = swing_jacobian(x4, y_red, e_mag, m, d) @ x_sens4 + b_mat
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        sens = sens + (h / 6.0) * (s1 + 2.0 * s2 + 2.0 * s3 + s4)
    return sens


class RK4Integrator(EventGridIntegrator):
    """Stateful RK4 stepping of a `SwingSystem` on a uniform grid with exact event stops
    (what the envs and `simulate` use; `EventGridIntegrator` has the grid and the events).

    Parameters
    ----------
    system
        The batch to integrate.
    dt_s
        Step, s.
    x, t_s
        Initial state ``(B, 2n)`` (default ``system.x0``) and time (default 0).
    """

    def __init__(self, system: SwingSystem, dt_s: float, x: NDArray | None = None, t_s: float = 0.0):
        super().__init__(system, dt_s, x, t_s)
        self._compiled = system.n_machines <= COMPILED_MAX_MACHINES
        self._y = system.y_red[np.arange(system.batch_size), self._stage]
        # The networks in force in the kernel's layout, rewritten only where a stage changes.
        if self._compiled:
            self._y_blocked = block_networks(self._y)
        self._h = np.full(system.batch_size, self.dt_s)
        self._params = tuple(
            np.ascontiguousarray(a, dtype=np.float64) for a in (system.e_mag_pu, system.m_inertia, system.d_pu)
        )

    def _switch_stages(self, changed: NDArray[np.int64], stage: NDArray[np.int64]) -> None:
        self._y[changed] = y = self.system.y_red[changed, stage[changed]]
        if self._compiled:
            set_blocked_networks(*self._y_blocked, changed, y)

    def step(self, n_steps: int = 1, p_mech_pu: NDArray | None = None) -> NDArray[np.float64]:
        """Advance ``n_steps`` grid steps; return the new state ``(B, 2n)``.

        ``p_mech_pu (B, n)`` replaces the system's mechanical powers over these steps (a
        power disturbance held constant, such as the truth's process noise).
        """
        sys = self.system
        p_mech = np.ascontiguousarray(sys.p_mech_pu if p_mech_pu is None else p_mech_pu, dtype=np.float64)
        e_mag, m, d = self._params

        def advance(x, h, rows, stage):
            if rows is None:
                return plain(x, 1)
            y = sys.y_red[rows, stage]
            if not self._compiled:
                return rk4_step_numpy(x, h, y, e_mag[rows], p_mech[rows], m[rows], d[rows])
            # The rows that stop at an event inside this step: a few, in their own networks.
            out = np.empty_like(x)
            rk4_swing_rows(
                np.ascontiguousarray(x), np.ascontiguousarray(h[:, 0]), 1, np.ascontiguousarray(y.real),
                np.ascontiguousarray(y.imag), np.arange(len(rows)), e_mag[rows], p_mech[rows], m[rows], d[rows], out,
            )
            return out

        def plain(x, k):
            if not self._compiled:
                return rk4_step_numpy(x, self.dt_s, self._y, e_mag, p_mech, m, d, k)
            out = np.empty_like(x)
            rk4_swing_blocked_rows(np.ascontiguousarray(x), self._h, k, *self._y_blocked, e_mag, p_mech, m, d, out)
            return out

        return self._steps(n_steps, advance, plain)
