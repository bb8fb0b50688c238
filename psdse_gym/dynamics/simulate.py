"""`simulate`: a batched swing simulation over network stages with the RK4 integrator
(`psdse_gym.dynamics.integrators`), or scenario by scenario with `scipy.integrate.solve_ivp`
as the reference path.

Loss of synchronism: a scenario is flagged when any rotor angle leaves the centre of
inertia, ``delta_COI = sum M_i delta_i / sum M_i``, by more than ``max_angle_from_coi_rad``
(default pi). It is reported in the `Trajectory` (and raised on request); non-finite
states always raise `SimulationError`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from psdse_gym.cases import Case
from psdse_gym.dynamics.events import Scenario
from psdse_gym.dynamics.state import delta_of, omega_of
from psdse_gym.dynamics.integrators import RK4Integrator
from psdse_gym.dynamics.swing import internal_emf, swing_jacobian, swing_rhs
from psdse_gym.dynamics.system import EVENT_TIME_TOL_S, SwingSystem, build_swing_system
from psdse_gym.errors import SimulationError
from psdse_gym.validation import choice, integer, real
from psdse_gym.grid.powerflow import PowerFlowResult, solve_power_flow

logger = logging.getLogger(__name__)

#: Default integration step: 32 sub-steps per 60 Hz PMU report.
DEFAULT_DT_S = 1.0 / 1920.0
#: Default loss-of-synchronism threshold on |delta_i - delta_COI|.
MAX_ANGLE_FROM_COI_RAD = np.pi
#: What `simulate_system` does when a scenario loses synchronism.
INSTABILITY_OPTIONS = ("report", "raise")
#: ``method`` values: the batched RK4, or a `scipy.integrate.solve_ivp` method (the reference path).
SIMULATION_METHODS = ("rk4", "RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
#: Most integration steps one simulation may take (1e3 s at 1e-4 s): more means dt_s was not in s.
MAX_STEPS = 1e7


def angle_from_coi(delta_rad: NDArray, m: NDArray) -> NDArray[np.float64]:
    """delta_i - delta_COI, shape ``(..., n)``; ``m (..., n)`` are the inertias M_i."""
    coi = np.sum(m * delta_rad, axis=-1, keepdims=True) / np.sum(m, axis=-1, keepdims=True)
    return delta_rad - coi


def out_of_step(x: NDArray, angle_index: NDArray[np.int64], m: NDArray) -> NDArray[np.bool_]:
    """``(...)`` which states ``x (..., N)`` are lost: a non-finite state, or some rotor angle
    (``x[..., angle_index]``) more than `MAX_ANGLE_FROM_COI_RAD` from the centre of inertia (weights
    ``m``, broadcasting against the angles). The engines' test of an episode that lost synchronism
    at some report."""
    spread = np.abs(angle_from_coi(x[..., angle_index], m))
    return ~np.all(np.isfinite(x), axis=-1) | ~(spread.max(axis=-1) <= MAX_ANGLE_FROM_COI_RAD)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Result of a simulation; leading batch axis ``B`` only for batched runs.

    Attributes
    ----------
    t_s
        Recorded times, ``(T,)``.
    delta_rad, omega_rad_s
        Rotor angles and speed deviations, ``([B,] T, n)``.
    stage
        Stage in force at each recorded time (right-continuous), ``([B,] T)``.
    phase
        Phase index (into ``psdse_gym.dynamics.stages.PHASES``) at each time, ``([B,] T)``.
    v_bus_pu
        Complex bus voltages ``([B,] T, n_bus)`` when requested, else None.
    lost_synchronism
        Whether the angle spread from the COI passed the threshold, ``([B,])``.
    t_loss_s
        First recorded time it did (NaN if never), ``([B,])``.
    method
        ``"rk4"`` or the ``solve_ivp`` method name.
    """

    t_s: NDArray[np.float64]
    delta_rad: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    stage: NDArray[np.int64]
    phase: NDArray[np.int64]
    v_bus_pu: NDArray[np.complex128] | None
    lost_synchronism: NDArray[np.bool_]
    t_loss_s: NDArray[np.float64]
    method: str

    def squeeze(self) -> Trajectory:
        """Drop a batch axis of length one."""
        def first(a):
            return None if a is None else a[0]

        return Trajectory(
            self.t_s, self.delta_rad[0], self.omega_rad_s[0], self.stage[0], self.phase[0],
            first(self.v_bus_pu), self.lost_synchronism[0], self.t_loss_s[0], self.method,
        )


def _grid(t_end_s: float, dt_s: float, record_every: int) -> tuple[int, NDArray[np.float64]]:
    t_end_s = real("t_end_s", t_end_s, SimulationError, low=0.0, low_open=True)
    dt_s = real("dt_s (integration step, s)", dt_s, SimulationError, low=0.0, low_open=True)
    record_every = integer("record_every (steps per recorded point)", record_every, SimulationError, low=1)
    if t_end_s / dt_s > MAX_STEPS:
        raise SimulationError(
            f"t_end_s / dt_s = {t_end_s:g} / {dt_s:g} s is {t_end_s / dt_s:.3g} steps, more than {MAX_STEPS:g}: "
            "is dt_s in seconds?"
        )
    n_steps = int(round(t_end_s / dt_s))
    if abs(n_steps * dt_s - t_end_s) > 1e-9 * max(1.0, t_end_s):
        raise SimulationError(f"t_end_s = {t_end_s} is not a whole number of steps dt_s = {dt_s}")
    if record_every < 1 or n_steps % record_every:
        raise SimulationError(f"record_every = {record_every} must divide the {n_steps} steps")
    return n_steps, np.arange(0, n_steps + 1, record_every) * dt_s


def simulate_system(
    system: SwingSystem,
    t_end_s: float,
    dt_s: float = DEFAULT_DT_S,
    *,
    method: str = "rk4",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    record_every: int = 1,
    bus_voltages: bool = False,
    max_angle_from_coi_rad: float = MAX_ANGLE_FROM_COI_RAD,
    instability: Literal["report", "raise"] = "report",
) -> Trajectory:
    """Integrate a batched `SwingSystem` from t = 0 to ``t_end_s``; outputs every ``record_every`` steps.

    ``method="rk4"`` is the batched fixed-step integrator; any other value is passed to
    `scipy.integrate.solve_ivp` (with ``rtol``, ``atol``; analytic Jacobian for implicit
    methods), run scenario by scenario and stage by stage, as the reference.
    """
    n_steps, t_rec = _grid(t_end_s, dt_s, record_every)
    choice("instability", instability, INSTABILITY_OPTIONS, SimulationError)
    if not isinstance(method, str) or method not in SIMULATION_METHODS:
        raise SimulationError(
            f"method must be 'rk4' or a scipy.integrate.solve_ivp method ({', '.join(SIMULATION_METHODS[1:])}), "
            f"got {method!r}"
        )
    real("max_angle_from_coi_rad", max_angle_from_coi_rad, SimulationError, low=0.0, low_open=True)
    if method != "rk4":
        real("rtol", rtol, SimulationError, low=0.0, low_open=True)
        real("atol", atol, SimulationError, low=0.0, low_open=True)
    if method == "rk4":
        x_rec = _run_rk4(system, dt_s, n_steps, record_every)
    else:
        x_rec = _run_solve_ivp(system, t_rec, method, rtol, atol)
    stage = system.stages_at(t_rec)
    batch = np.arange(system.batch_size)[:, None]
    delta, omega = delta_of(x_rec), omega_of(x_rec)
    spread = np.abs(angle_from_coi(delta, system.m_inertia[:, None, :])).max(axis=-1)
    over = spread > max_angle_from_coi_rad
    lost = over.any(axis=1)
    t_loss = np.where(lost, t_rec[np.argmax(over, axis=1)], np.nan)
    if lost.any():
        which = np.flatnonzero(lost).tolist()
        message = (
            f"loss of synchronism in scenarios {which}: an angle left the COI by more than "
            f"{max_angle_from_coi_rad:.3g} rad (first at t = {np.nanmin(t_loss):.4g} s)"
        )
        if instability == "raise":
            raise SimulationError(message)
        logger.info(message)
    v_bus = _bus_voltages(system, delta, stage) if bus_voltages else None
    return Trajectory(
        t_s=t_rec, delta_rad=delta, omega_rad_s=omega, stage=stage, phase=system.phase[batch, stage],
        v_bus_pu=v_bus, lost_synchronism=lost, t_loss_s=t_loss, method=method,
    )


def _check_finite(x: NDArray, t_s: float) -> None:
    bad = ~np.all(np.isfinite(x), axis=-1)
    if bad.any():
        raise SimulationError(
            f"non-finite state in scenarios {np.flatnonzero(bad).tolist()} by t = {t_s:.6g} s "
            "(step too large for this system, or a diverging scenario)"
        )


def _run_rk4(system: SwingSystem, dt_s: float, n_steps: int, record_every: int) -> NDArray[np.float64]:
    integrator = RK4Integrator(system, dt_s)
    records = [integrator.x.copy()]
    # A diverging run overflows on its way to inf/NaN; let it, and report it as a SimulationError.
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(n_steps // record_every):
            records.append(integrator.step(record_every).copy())
            _check_finite(integrator.x, integrator.t_s)
    return np.stack(records, axis=1)


#: solve_ivp methods that use a Jacobian (the explicit ones warn when given one).
_IMPLICIT_METHODS = ("Radau", "BDF", "LSODA")


def _run_solve_ivp(
    system: SwingSystem, t_rec: NDArray[np.float64], method: str, rtol: float, atol: float
) -> NDArray[np.float64]:
    out = np.empty((system.batch_size, len(t_rec), 2 * system.n_machines))
    t_end = float(t_rec[-1])
    for b in range(system.batch_size):  # reference path: clarity over speed
        sub = system.take(np.array([b]))
        e, pm, m, d = sub.e_mag_pu[0], sub.p_mech_pu[0], sub.m_inertia[0], sub.d_pu[0]
        bounds = [0.0, *[t for t in sub.t_switch_s[0] if t < t_end], t_end]
        x = sub.x0[0].copy()
        for s, (t_a, t_b) in enumerate(zip(bounds[:-1], bounds[1:])):
            y = sub.y_red[0, s]
            in_stage = (t_rec >= t_a - EVENT_TIME_TOL_S) & (t_rec < t_b - EVENT_TIME_TOL_S)
            if t_b - t_a > EVENT_TIME_TOL_S:
                def rhs(_t, z, y=y, e=e, pm=pm, m=m, d=d):
                    return swing_rhs(z, y, e, pm, m, d)

                def jac(_t, z, y=y, e=e, m=m, d=d):
                    return swing_jacobian(z, y, e, m, d)

                sol = solve_ivp(
                    rhs, (t_a, t_b), x, method=method, rtol=rtol, atol=atol, dense_output=True,
                    **({"jac": jac} if method in _IMPLICIT_METHODS else {}),
                )
                if not sol.success:
                    raise SimulationError(f"solve_ivp ({method}) failed in scenario {b}, stage {s}: {sol.message}")
                if in_stage.any():  # a stage may fall between two recorded times
                    out[b, in_stage] = sol.sol(t_rec[in_stage]).T
                x = sol.y[:, -1]
        out[b, -1] = x
    _check_finite(out.reshape(-1, out.shape[-1]), t_end)
    return out


def _bus_voltages(system: SwingSystem, delta: NDArray, stage: NDArray[np.int64]) -> NDArray[np.complex128]:
    e = internal_emf(delta, system.e_mag_pu[:, None, :])  # (B, T, n)
    v = np.zeros((*stage.shape, system.v_recon.shape[2]), dtype=complex)
    for s in range(system.n_stages):  # few stages; each is one batched matmul
        in_s = stage == s
        if in_s.any():
            v_s = e @ np.swapaxes(system.v_recon[:, s], -1, -2)
            v[in_s] = v_s[in_s]
    return v


_OPTIONS = ("method", "rtol", "atol", "record_every", "bus_voltages", "max_angle_from_coi_rad", "instability")
#: Options only the detailed dynamics take.
_DETAILED_OPTIONS = ("records", "loads")


def simulate(
    case: Case,
    scenario: Scenario | Sequence[Scenario],
    t_end_s: float | None = None,
    dt_s: float | None = None,
    *,
    power_flow: PowerFlowResult | None = None,
    detailed: bool | None = None,
    **options,
) -> Trajectory:
    """Simulate one scenario (unbatched `Trajectory`) or a list of them (batched).

    A case with dynamic records (``case.dynamics``) runs the detailed model
    (`psdse_gym.dynamics.detailed.simulate.simulate_detailed`, a `DetailedTrajectory` with every
    state by name); one without runs the classical model.

    Parameters
    ----------
    case
        The system; its power flow is solved unless ``power_flow`` is given.
    scenario
        A `Scenario`, or a sequence of them for a batched run.
    t_end_s, dt_s
        Duration (default 10 s) and step (default `DEFAULT_DT_S`), s; ``t_end_s`` must be a
        whole number of steps.
    detailed
        Force the detailed (True) or the classical (False) model; default: detailed exactly
        when the case has dynamic records.
    **options
        Passed to `simulate_system`: ``method``, ``rtol``, ``atol``, ``record_every``,
        ``bus_voltages``, ``max_angle_from_coi_rad``, ``instability`` (and, detailed only,
        ``records``, ``loads``).
    """
    t_end_s = 10.0 if t_end_s is None else t_end_s
    dt_s = DEFAULT_DT_S if dt_s is None else dt_s
    _grid(t_end_s, dt_s, options.get("record_every", 1))  # refuse a bad grid before any power flow
    use_detailed = bool(detailed or (detailed is None and getattr(case, "dynamics", ())))
    known = _OPTIONS + _DETAILED_OPTIONS if use_detailed else _OPTIONS
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise SimulationError(f"unknown simulate options {unknown}; known: {', '.join(known)}")
    if use_detailed:
        from psdse_gym.dynamics.detailed.simulate import simulate_detailed  # it imports this module

        return simulate_detailed(case, scenario, t_end_s, dt_s, power_flow=power_flow, **options)
    single = isinstance(scenario, Scenario)
    if not single and not (isinstance(scenario, (list, tuple)) and all(isinstance(s, Scenario) for s in scenario)):
        raise SimulationError(f"scenario must be a Scenario or a list of them, got {type(scenario).__name__}")
    if not single and not scenario:
        raise SimulationError("scenario is an empty list; give at least one Scenario")
    power_flow = solve_power_flow(case) if power_flow is None else power_flow
    scenarios = [scenario] if single else list(scenario)
    system = build_swing_system(case, scenarios, power_flow)
    trajectory = simulate_system(system, t_end_s, dt_s, **options)
    return trajectory.squeeze() if single else trajectory
