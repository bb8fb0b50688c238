"""The detailed RK4 integrator: accuracy against a tight solve_ivp reference, exact event stops, steps."""

from __future__ import annotations

import numpy as np
import pytest
from detailed_helpers import wscc9_with

from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, Scenario
from psdse_gym.dynamics.detailed.integrate import DetailedIntegrator, run_rk4, run_solve_ivp
from psdse_gym.dynamics.event_grid import rk4
from psdse_gym.dynamics.detailed.system import build_detailed_system
from psdse_gym.errors import SimulationError

#: RK4 at 1/480 s against DOP853 at 1e-10 over a fault and its clearing (every state, pu / rad). The
#: stiffest mode here is GENSAL's q-axis damper under the fault, T''_q0 x''/x_q ~ 6 ms (|lambda| dt ~ 0.4).
RK4_VS_IVP_ATOL = 2e-5
#: Rotor angles and speeds, which that fast mode barely moves.
RK4_VS_IVP_SHAFT_ATOL = 1e-6
#: The same at 1/1920 s (fourth order: 256x smaller, bounded by the reference's own error).
RK4_FINE_VS_IVP_ATOL = 1e-8


def _fault_system():
    case, recs = wscc9_with(("GENROU", "GENSAL", "GENROU"))
    # events off the step grid, so that the integrator must stop inside steps
    scenario = Scenario((BusFault(7, 0.10013, 0.02j), FaultClear(0.1837), LineTrip(7, 5, 0.1837)))
    return build_detailed_system(case, [scenario], records=recs)


def test_rk4_matches_a_tight_solve_ivp_reference_across_events():
    system = _fault_system()
    t_rec = np.arange(0, 61) / 120.0
    reference = run_solve_ivp(system, t_rec, "DOP853", 1e-10, 1e-10)
    x = run_rk4(system, 1.0 / 480.0, 240, 4)
    np.testing.assert_allclose(x, reference, atol=RK4_VS_IVP_ATOL)
    shaft = np.concatenate([system.layout.angle_index, system.layout.speed_index])
    np.testing.assert_allclose(x[..., shaft], reference[..., shaft], atol=RK4_VS_IVP_SHAFT_ATOL)


@pytest.mark.slow
def test_rk4_converges_to_the_reference_at_the_finest_substep():
    system = _fault_system()
    t_rec = np.arange(0, 121) / 120.0
    reference = run_solve_ivp(system, t_rec, "DOP853", 1e-12, 1e-12)
    x = run_rk4(system, 1.0 / 1920.0, 1920, 16)
    np.testing.assert_allclose(x, reference, atol=RK4_FINE_VS_IVP_ATOL)


def test_events_inside_a_step_are_stopped_at():
    """One step across the fault equals two partial steps that meet at the fault time."""
    system = _fault_system()
    dt = 1.0 / 480.0
    k = int(0.10013 // dt)  # the fault falls inside step k
    integrator = DetailedIntegrator(system, dt)
    integrator.step(k)
    x_before = integrator.x.copy()
    integrator.step(1)
    assert integrator.stage[0] == 1
    # by hand: RK4 to the fault in the pre-fault stage, then on to the grid point in the fault stage
    t0 = k * dt
    pre = system.network.stage_factors(np.array([0]))
    fault = system.network.stage_factors(np.array([1]))
    x_mid = rk4(lambda z: system.derivative(z, pre), x_before, 0.10013 - t0)
    x_end = rk4(lambda z: system.derivative(z, fault), x_mid, t0 + dt - 0.10013)
    np.testing.assert_allclose(integrator.x, x_end, atol=1e-15)
    np.testing.assert_allclose(integrator.t_s, (k + 1) * dt, atol=0.0)


def test_bad_step_is_refused():
    with pytest.raises(SimulationError, match="dt_s must be positive"):
        DetailedIntegrator(_fault_system(), 0.0)


def test_chunked_batch_equals_whole_batch():
    case, recs = wscc9_with(("GENROU", "GENCLS", "GENROU"))
    scenarios = [Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.02 + 0.01 * k) for k in range(5)]
    system = build_detailed_system(case, scenarios, records=recs)
    whole = run_rk4(system, 1.0 / 240.0, 24, 6, chunk=8)
    chunked = run_rk4(system, 1.0 / 240.0, 24, 6, chunk=2)
    np.testing.assert_allclose(chunked, whole, atol=1e-13)
