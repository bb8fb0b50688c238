"""Tests of `psdse_gym.dynamics.swing_kernel`: the compiled RK4 against its plain numpy version.

The plain version is `integrators.rk4_step_numpy` (`event_grid.rk4` on `swing.swing_rhs`:
numpy's libm cos and sin, BLAS sums); the kernel has its own cos, sin and sums, so the two
agree to round-off, not bit for bit. What the kernel must hold exactly: a row's numbers do not
depend on the batch around it or on how its steps are grouped into calls (the vector env's
equality with a loop of scalar envs rests on it).
"""

from __future__ import annotations

import numpy as np
import pytest

from psdse_gym.cases import load_case
from psdse_gym.dynamics import RK4Integrator, Scenario, prepare_scenario, rk4_step, stack_systems
from psdse_gym.dynamics.integrators import (
    COMPILED_MAX_MACHINES,
    rk4_step_jacobian,
    rk4_step_numpy,
    rk4_steps_jacobian,
)
from psdse_gym.dynamics.swing_kernel import BLOCK_ROWS, ROW_BY_ROW_BELOW, sincos
from psdse_gym.grid import solve_power_flow

SEED = 17
#: sin and cos of the kernel against libm's: within one unit in the last place of the result
#: for random angles on [-pi, pi], and within 2^-53 (half the spacing of floats near one) in absolute terms for
#: every angle (the range reduction's error grows with the angle; near a zero of sin or cos
#: it is a few ulps of a value near 1e-16, i.e. 1e-30).
SINCOS_MAX_ULPS = 1.0
SINCOS_ATOL = 2.0**-53
#: One RK4 step of the kernel against numpy's (rad and rad/s): a few ulps of the state.
STEP_ATOL = 1e-14
#: A report's Jacobian (8 steps) of the kernel against numpy's chain rule, relative to its
#: largest entry: round-off of the 2n x 2n products.
JACOBIAN_RTOL = 1e-13
#: Five seconds of a 39-bus fault at the envs' step (2 400 steps), kernel against numpy: the
#: round-off of each step, carried along the trajectory.
TRAJECTORY_ATOL = 1e-11


@pytest.fixture(scope="module")
def sincos_array():
    import numba

    @numba.njit
    def apply(x):
        s, c = np.empty_like(x), np.empty_like(x)
        for i in range(x.shape[0]):
            s[i], c[i] = sincos(x[i])
        return s, c

    return apply


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.abs(want))


def test_sincos_is_within_an_ulp_of_libm_over_the_angles_a_run_can_reach(sincos_array):
    rng = np.random.default_rng(SEED)
    quadrant_edges = np.arange(-40, 41) * (np.pi / 4)
    x = np.concatenate([
        rng.uniform(-np.pi, np.pi, 100_000),
        rng.uniform(-1e4, 1e4, 100_000),  # a machine that lost synchronism keeps turning
        rng.uniform(-1.5e6, 1.5e6, 20_000),
        np.nextafter(quadrant_edges, np.inf), np.nextafter(quadrant_edges, -np.inf), quadrant_edges,
        [0.0, -0.0, 1e-300, -1e-300, 5e-324],
    ])
    s, c = sincos_array(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=SINCOS_ATOL)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=SINCOS_ATOL)
    small = slice(0, 100_000)  # the draws on [-pi, pi]
    assert _ulps(s[small], np.sin(x[small])).max() <= SINCOS_MAX_ULPS
    assert _ulps(c[small], np.cos(x[small])).max() <= SINCOS_MAX_ULPS


def test_sincos_takes_libm_beyond_its_reduction_and_keeps_non_finite_angles_non_finite(sincos_array):
    x = np.array([2e6, -3e9, 1e300, np.inf, -np.inf, np.nan])
    s, c = sincos_array(x)
    np.testing.assert_array_equal(s[:3], np.sin(x[:3]))
    np.testing.assert_array_equal(c[:3], np.cos(x[:3]))
    assert np.isnan(s[3:]).all() and np.isnan(c[3:]).all()


def _random_swing(rng, batch, n):
    """A batch of swing systems with symmetric random networks, states off equilibrium."""
    y = rng.normal(size=(batch, n, n)) + 1j * rng.normal(size=(batch, n, n))
    y = y + np.swapaxes(y, -1, -2)
    x = np.concatenate([rng.uniform(-np.pi, np.pi, (batch, n)), rng.normal(0.0, 2.0, (batch, n))], axis=-1)
    e = rng.uniform(0.9, 1.2, (batch, n))
    pm = rng.uniform(0.0, 2.0, (batch, n))
    m = rng.uniform(0.01, 0.1, (batch, n))
    d = rng.uniform(0.0, 0.5, (batch, n))
    return x, y, e, pm, m, d


@pytest.mark.parametrize("batch, n", [(1, 7), (BLOCK_ROWS - 1, 7), (3 * BLOCK_ROWS + 5, 7), (3, COMPILED_MAX_MACHINES)])
def test_a_step_equals_numpys_to_round_off(batch, n):
    rng = np.random.default_rng(SEED + batch)
    x, y, e, pm, m, d = _random_swing(rng, batch, n=n)
    h = rng.uniform(1e-3, 5e-3, (batch, 1))  # a step per row, as the event sub-steps take
    got = rk4_step(x, h, y, e, pm, m, d)
    np.testing.assert_allclose(got, rk4_step_numpy(x, h, y, e, pm, m, d), rtol=0, atol=STEP_ATOL)
    fixed_step = rk4_step(x, 2e-3, y, e, pm, m, d)
    np.testing.assert_allclose(fixed_step, rk4_step_numpy(x, 2e-3, y, e, pm, m, d), rtol=0, atol=STEP_ATOL)


def test_a_larger_system_takes_the_numpy_path():
    rng = np.random.default_rng(SEED)
    x, y, e, pm, m, d = _random_swing(rng, 2, n=COMPILED_MAX_MACHINES + 1)
    np.testing.assert_array_equal(rk4_step(x, 2e-3, y, e, pm, m, d, 3), rk4_step_numpy(x, 2e-3, y, e, pm, m, d, 3))


def test_sigma_points_share_their_episodes_network():
    rng = np.random.default_rng(SEED)
    x, y, e, pm, m, d = _random_swing(rng, 3, n=5)
    points = x[:, None] + rng.normal(0.0, 0.1, (3, 11, 10))
    args = (y[:, None], e[:, None], pm[:, None], m[:, None], d[:, None])
    got = rk4_step(points, 1 / 480, *args, n_steps=4)
    assert got.shape == points.shape
    np.testing.assert_allclose(got, rk4_step_numpy(points, 1 / 480, *args, n_steps=4), atol=4 * STEP_ATOL)


def test_a_row_does_not_depend_on_its_batch_nor_on_how_its_steps_are_grouped():
    rng = np.random.default_rng(SEED)
    batch = 2 * BLOCK_ROWS + 3
    x, y, e, pm, m, d = _random_swing(rng, batch, n=6)
    together = rk4_step(x, 1 / 480, y, e, pm, m, d, n_steps=8)
    for b in (0, BLOCK_ROWS - 1, BLOCK_ROWS, batch - 1):
        row = slice(b, b + 1)
        alone = rk4_step(x[row], 1 / 480, y[row], e[row], pm[row], m[row], d[row], n_steps=8)
        np.testing.assert_array_equal(alone[0], together[b])
    one_at_a_time = x
    for _ in range(8):
        one_at_a_time = rk4_step(one_at_a_time, 1 / 480, y, e, pm, m, d)
    np.testing.assert_array_equal(one_at_a_time, together)


@pytest.mark.parametrize("tail", range(1, ROW_BY_ROW_BELOW + 1))
def test_rows_stepped_one_by_one_equal_the_same_rows_in_a_full_block(tail):
    """A block of fewer than `ROW_BY_ROW_BELOW` rows takes the scalar row-by-row loop, a full one
    the SIMD block loops: the same numbers bit for bit, out-of-range and non-finite angles included."""
    rng = np.random.default_rng(SEED + tail)
    batch = BLOCK_ROWS + tail  # a full block, then `tail` rows
    x, y, e, pm, m, d = _random_swing(rng, batch, n=7)
    x[::5, 0] = 2.5e6  # beyond the polynomial's reduction: libm's cos and sin on both paths
    x[3, 1] = np.nan
    h = rng.uniform(1e-3, 5e-3, (batch, 1))
    with np.errstate(invalid="ignore"):
        together = rk4_step(x, h, y, e, pm, m, d, n_steps=5)
        for b in range(batch):
            row = slice(b, b + 1)
            alone = rk4_step(x[row], h[row], y[row], e[row], pm[row], m[row], d[row], n_steps=5)
            np.testing.assert_array_equal(alone[0], together[b])
        # The leading rows, now a block of `tail` rows alone, step row by row as well.
        head = slice(0, tail)
        np.testing.assert_array_equal(rk4_step(x[head], h[head], y[head], e[head], pm[head], m[head], d[head], 5),
                                      together[head])
    assert np.isnan(together[3]).all() and np.isfinite(together[4]).all()


def _numpy_report_jacobian(x, h, y, e, pm, m, d, n_steps):
    jac = np.broadcast_to(np.eye(x.shape[-1]), (*x.shape, x.shape[-1]))
    for _ in range(n_steps):
        x, j_step = rk4_step_jacobian(x, h, y, e, pm, m, d)
        jac = j_step @ jac
    return x, jac


@pytest.mark.parametrize("batch", [1, BLOCK_ROWS + 3])
def test_the_kernels_jacobian_is_numpys_chain_rule_and_its_state_is_rk4_steps(batch):
    rng = np.random.default_rng(SEED + batch)
    x, y, e, pm, m, d = _random_swing(rng, batch, n=6)
    x_end, jac = rk4_steps_jacobian(x, 1 / 480, y, e, pm, m, d, 8)
    x_ref, jac_ref = _numpy_report_jacobian(x, 1 / 480, y, e, pm, m, d, 8)
    np.testing.assert_array_equal(x_end, rk4_step(x, 1 / 480, y, e, pm, m, d, n_steps=8))
    np.testing.assert_allclose(x_end, x_ref, rtol=0, atol=8 * STEP_ATOL)
    np.testing.assert_allclose(jac, jac_ref, rtol=0, atol=JACOBIAN_RTOL * np.abs(jac_ref).max())
    assert np.abs(jac - np.eye(12)).max() > 1e-3  # the dynamics moved the tangent


def test_the_kernels_jacobian_matches_central_differences_of_its_own_map():
    rng = np.random.default_rng(SEED)
    x, y, e, pm, m, d = _random_swing(rng, 1, n=4)
    _, jac = rk4_steps_jacobian(x, 1 / 480, y, e, pm, m, d, 8)
    step = 1e-6
    for q in range(8):
        dx = np.zeros_like(x)
        dx[0, q] = step
        plus = rk4_step(x + dx, 1 / 480, y, e, pm, m, d, n_steps=8)
        minus = rk4_step(x - dx, 1 / 480, y, e, pm, m, d, n_steps=8)
        np.testing.assert_allclose(jac[0, :, q], ((plus - minus) / (2 * step))[0], rtol=0, atol=1e-8)


def test_a_larger_systems_jacobian_is_numpys_chain_rule():
    rng = np.random.default_rng(SEED)
    x, y, e, pm, m, d = _random_swing(rng, 2, n=COMPILED_MAX_MACHINES + 1)
    got, want = rk4_steps_jacobian(x, 2e-3, y, e, pm, m, d, 2), _numpy_report_jacobian(x, 2e-3, y, e, pm, m, d, 2)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


@pytest.fixture(scope="module")
def ieee39_faults():
    case = load_case("ieee39")
    pf = solve_power_flow(case)
    # Events on and off the 1/480-s grid, one episode with none.
    scenarios = [
        Scenario.fault_and_trip(16, (16, 17), t_fault_s=0.5, clear_after_s=5 / 60),
        Scenario.fault_and_trip(4, (4, 5), t_fault_s=0.3137, clear_after_s=0.0711),
        Scenario.fault_and_trip(21, (21, 22), t_fault_s=1 / 480 * 100, clear_after_s=1 / 480 * 37),
        Scenario(events=()),
    ]
    return stack_systems([prepare_scenario(case, s, pf)[0] for s in scenarios])


def test_grouped_integrator_steps_equal_one_step_calls_across_events(ieee39_faults):
    dt = 1 / 480
    grouped, single = RK4Integrator(ieee39_faults, dt), RK4Integrator(ieee39_faults, dt)
    for _ in range(30):  # 8 steps a call, as the envs take a report
        grouped.step(8)
        for _ in range(8):
            single.step(1)
        np.testing.assert_array_equal(grouped.x, single.x)
        np.testing.assert_array_equal(grouped.stage, single.stage)


def test_five_seconds_of_39_bus_faults_follow_numpys_rk4(ieee39_faults, monkeypatch):
    from psdse_gym.dynamics import integrators

    dt, n_steps = 1 / 480, 2400
    fast = RK4Integrator(ieee39_faults, dt)
    fast.step(n_steps)
    monkeypatch.setattr(integrators, "COMPILED_MAX_MACHINES", 0)  # every system takes the numpy path
    slow = RK4Integrator(ieee39_faults, dt)
    slow.step(n_steps)
    assert np.abs(fast.x).max() > 1.0  # the faults moved the machines
    assert np.abs(fast.x - slow.x).max() > 0.0  # two paths, not one
    np.testing.assert_allclose(fast.x, slow.x, rtol=0, atol=TRAJECTORY_ATOL)
