"""Integration of a `DetailedSystem`: batched fixed-step RK4 with exact event stops, and a solve_ivp reference.

The RK4 integrator advances all B episodes on one grid with exact stops at events, as the
classical `psdse_gym.dynamics.integrators.RK4Integrator` does (both are an
`psdse_gym.dynamics.event_grid.EventGridIntegrator`). After every (partial) step the models
with non-windup limits bring their states back inside them (`DetailedSystem.project`).

Why explicit RK4: with the network solved algebraically inside f, the detailed model is an ODE
whose fastest built-in modes (exciter T_A ~ 0.02 s, transducers T_R ~ 0.02 s, GENROU's dampers
at ``T''_d0 x''_d / x'_d`` ~ 0.025 s, and the stiffest, a GENSAL's single q-axis damper when
the machine is loaded, ``T''_q0 x'' / x_q``, a few ms) have ``|lambda| dt`` inside RK4's
stability region (``|lambda| dt < 2.78`` on the real axis) at the env's sub-steps, 1/1920 to
1/480 s; it costs four batched derivative evaluations a step and no Jacobian. The implicit
trapezoidal rule PSS/E and ANDES use needs a Newton solve with an ``N x N`` Jacobian per
episode and step; its advantage is large steps, which the accuracy needed here does not
allow (the bench and the tests measure both against a tight `solve_ivp` reference).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from psdse_gym.dynamics.detailed.system import DetailedSystem
from psdse_gym.dynamics.event_grid import EventGridIntegrator, rk4
from psdse_gym.dynamics.system import EVENT_TIME_TOL_S
from psdse_gym.errors import SimulationError


class DetailedIntegrator(EventGridIntegrator):
    """Stateful RK4 stepping of a `DetailedSystem` on a uniform grid with exact event stops
    (`EventGridIntegrator` has the grid and the events); after every (partial) step the models
    with non-windup limits project their states back inside them.

    Parameters
    ----------
    system
        The batch to integrate.
    dt_s
        Step, s.
    x, t_s
        Initial state ``(B, N)`` (default ``system.x0``) and time (default 0).
    """

    def __init__(self, system: DetailedSystem, dt_s: float, x: NDArray | None = None, t_s: float = 0.0):
        super().__init__(system, dt_s, x, t_s)
        self._factors = system.network.stage_factors(self._stage)
        #: ``(B, n)`` added to the machines' mechanical power (internal order, machine base) until
        #: changed: the truth's prime-mover disturbance, held over each report by the env.
        self.p_mech_offset_pu: NDArray | None = None

    def _switch_stages(self, changed: NDArray[np.int64], stage: NDArray[np.int64]) -> None:
        new = self.system.network.take(changed).stage_factors(stage[changed])
        for mine, theirs in zip(self._factors, new):
            mine[changed] = theirs

    def _advance(self, x: NDArray, h, rows: NDArray[np.int64] | None, stage: NDArray[np.int64] | None) -> NDArray:
        sys = self.system
        factors = self._factors if rows is None else sys.network.take(rows).stage_factors(stage)
        offset = self.p_mech_offset_pu
        return rk4_step(sys, x, h, factors, offset if offset is None or rows is None else offset[rows])

    def step(self, n_steps: int = 1) -> NDArray[np.float64]:
        """Advance ``n_steps`` grid steps; return the new state ``(B, N)``."""
        return self._steps(n_steps, self._advance)


def rk4_step(
    system: DetailedSystem, x: NDArray, h_s, factors: tuple[NDArray, NDArray], p_mech_offset_pu: NDArray | None = None
) -> NDArray:
    """One RK4 step of ``h_s`` from ``x (B, N)`` with stage ``factors``, limited states projected after it.

    The one step of the truth (`DetailedIntegrator`) and of an estimator's model
    (`psdse_gym.detailed_model.DetailedSystemModel`); ``x`` may be complex (a complex step).
    """
    x_new = rk4(lambda z: system.derivative(z, factors, p_mech_offset_pu), x, h_s)
    return system.project(x_new, factors) if system.projects else x_new


#: `run_rk4` integrates larger batches this many episodes at a time: the per-call overhead is
#: spread over many episodes while the working arrays stay a few hundred kilobytes.
CHUNK_EPISODES = 256


def run_rk4(
    system: DetailedSystem, dt_s: float, n_steps: int, record_every: int, chunk: int = CHUNK_EPISODES
) -> NDArray[np.float64]:
    """States every ``record_every`` steps from t = 0, ``(B, n_steps // record_every + 1, N)``.

    Episodes are independent: a batch larger than ``chunk`` runs ``chunk`` episodes at a time.
    """
    if system.batch_size > chunk:
        parts = [
            run_rk4(system.take(np.arange(a, min(a + chunk, system.batch_size))), dt_s, n_steps, record_every, chunk)
            for a in range(0, system.batch_size, chunk)
        ]
        return np.concatenate(parts, axis=0)
    integrator = DetailedIntegrator(system, dt_s)
    records = [integrator.x.copy()]
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(n_steps // record_every):
            records.append(integrator.step(record_every).copy())
            bad = ~np.all(np.isfinite(integrator.x), axis=-1)
            if bad.any():
                raise SimulationError(
                    f"non-finite state in scenarios {np.flatnonzero(bad).tolist()} by t = {integrator.t_s:.6g} s "
                    "(step too large for this system, or a diverging scenario)"
                )
    return np.stack(records, axis=1)


def run_solve_ivp(
    system: DetailedSystem, t_rec: NDArray[np.float64], method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-10
) -> NDArray[np.float64]:
    """The reference: `solve_ivp` episode by episode and stage by stage, states at ``t_rec``; ``(B, T, N)``."""
    out = np.empty((system.batch_size, len(t_rec), system.x0.shape[1]))
    t_end = float(t_rec[-1])
    for b in range(system.batch_size):  # reference path: clarity over speed
        sub = system.take(np.array([b]))
        bounds = [0.0, *[t for t in sub.t_switch_s[0] if t < t_end], t_end]
        x = sub.x0[0].copy()
        for s, (t_a, t_b) in enumerate(pairwise(bounds)):
            factors = sub.network.stage_factors(np.array([s]))
            in_stage = (t_rec >= t_a - EVENT_TIME_TOL_S) & (t_rec < t_b - EVENT_TIME_TOL_S)
            if t_b - t_a > EVENT_TIME_TOL_S:

                def rhs(_t, z, sub=sub, factors=factors):
                    return sub.derivative(z[None], factors)[0]

                sol = solve_ivp(
                    rhs,
                    (t_a, t_b),
                    x,
                    method=method,
                    rtol=rtol,
                    atol=atol,
                    dense_output=True,
                )
                if not sol.success:
                    raise SimulationError(f"solve_ivp ({method}) failed in scenario {b}, stage {s}: {sol.message}")
                if in_stage.any():
                    out[b, in_stage] = sol.sol(t_rec[in_stage]).T
                x = sol.y[:, -1]
        out[b, -1] = x
    return out
