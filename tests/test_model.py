"""Tests of `psdse_gym.model.SystemModel`: what an estimator is told must be what the env does.

References: the batched `RK4Integrator` (the simulator the truth comes from), central finite
differences for the Jacobians, and the env's own truth and measurements (with the truth's
process noise switched off, f must reproduce the truth report to report).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from psdse_gym.dynamics import RK4Integrator, Scenario
from psdse_gym.dynamics.state import angle_slice, speed_slice, wrap_angle
from psdse_gym.dynamics.swing import block_transition_jacobian, swing_jacobian, swing_jacobian_blocks
from psdse_gym.dynamics.system import SwingSystem
from psdse_gym.envs import DSEEnv, DSEVectorEnv
from psdse_gym.measurements import CHANNEL_KINDS
from psdse_gym.model import PROCESS_NOISE_FLOOR

#: model.f against the integrator on the same system and stage (same arithmetic).
INTEGRATOR_ATOL = 1e-12
#: f and h over the truth when the truth has no process noise (rad, rad/s, pu).
TRUTH_ATOL = 1e-12
#: Finite-difference steps and tolerance relative to each row's largest entry.
FD_STEP = 1e-6
FD_RTOL = 1e-6
#: Sample std of normalized residuals vs 1 (5 %: several times the sampling error of the count used).
STD_RTOL = 0.05
#: Quantities computed two ways by plain arithmetic.
ROUND_OFF_RTOL = 1e-12
#: Empirical covariance of 4800 increments vs Q, in units of the standard deviations (a
#: correlation's sampling error is ~1/sqrt(4800) = 0.014).
COV_ATOL = 0.08
#: Q's stds vs the double-integrator formulas, which neglect the network's restoring torque
#: over one report ((omega_n T)^2 / 12 ~ 1e-3 for the 9-bus modes).
SMALL_SIGNAL_RTOL = 0.02
#: Spread of random states around the equilibrium (rad, rad/s).
STATE_SPREAD = (0.3, 1.0)
N_STATES = 3
RNG_SEED = 99
SEED = 11

PAPER = {"wscc9": Scenario.paper_wscc9(), "ieee39": Scenario.paper_ieee39()}


def _env(case: str, **kwargs) -> DSEEnv:
    """An episode of the paper's scenario run to its end, so that the model has seen every stage."""
    kwargs.setdefault("episode_length_s", 2.0)
    env = DSEEnv(case=case, scenario=PAPER[case], pmu={"channels": CHANNEL_KINDS}, **kwargs)
    _, info = env.reset(seed=SEED)
    truncated = False
    while not truncated:
        truncated = env.step(info["prior_mean"])[3]
    return env


@pytest.fixture(scope="module", params=["wscc9", "ieee39"])
def env(request):
    return _env(request.param)


def _random_states(model, rng) -> np.ndarray:
    """``(1, K, 2n)`` states around the model's equilibrium."""
    n = model.n_machines
    spread = np.concatenate([np.full(n, STATE_SPREAD[0]), np.full(n, STATE_SPREAD[1])])
    return model.system.x0[:, None] + spread * rng.standard_normal((1, N_STATES, 2 * n))


def _single_stage_system(model, stage: int, x: np.ndarray) -> SwingSystem:
    """The model's network of ``stage`` as a one-stage `SwingSystem` over the K states."""
    k = x.shape[0]
    rep = lambda a: np.repeat(a, k, axis=0)  # noqa: E731
    n = model.n_machines
    return SwingSystem(
        y_red=rep(model.system.y_red[:, stage : stage + 1]),
        v_recon=np.zeros((k, 1, 1, n), dtype=complex),
        t_switch_s=np.zeros((k, 0)),
        phase=np.zeros((k, 1), dtype=np.int64),
        e_mag_pu=rep(model.system.e_mag_pu),
        p_mech_pu=rep(model.system.p_mech_pu),
        m_inertia=rep(model.system.m_inertia),
        d_pu=rep(model.system.d_pu),
        x0=x,
        machine_bus=np.arange(n),
    )


def test_f_is_the_integrator_over_one_report(env):
    model = env.unwrapped.model
    rng = np.random.default_rng(RNG_SEED)
    for stage in range(int(model.revealed_stages[0]) + 1):
        x = _random_states(model, rng)
        integrator = RK4Integrator(_single_stage_system(model, stage, x[0]), model.dt_s)
        expected = integrator.step(model.substeps_per_report)
        np.testing.assert_allclose(model.f(x, [stage])[0], expected, rtol=0, atol=INTEGRATOR_ATOL)
        # (B, 2n) and (B, K, 2n) inputs agree.
        np.testing.assert_allclose(model.f(x[:, 0], [stage]), expected[:1], rtol=0, atol=INTEGRATOR_ATOL)
    np.testing.assert_allclose(model.substeps_per_report * model.dt_s, model.report_interval_s, rtol=ROUND_OFF_RTOL)


def test_f_and_h_reproduce_the_truth_without_process_noise():
    # With no process noise and no model error, the truth is f applied report to report
    # (events fall on the report grid here), and the noise-free z is h.
    env = _env("wscc9", process_noise_pu=0.0)
    engine, model = env.unwrapped.engine, env.unwrapped.model
    x, stage = engine.x_true[0], engine.stage[0]
    predicted = np.stack([model.f(x[k : k + 1], stage[k : k + 1])[0] for k in range(engine.n_reports)])
    np.testing.assert_allclose(predicted, x[1:], rtol=0, atol=TRUTH_ATOL)


def test_truth_process_noise_is_the_held_power_noise_q_states():
    """One-report increments x(k+1) - f(x(k)) of an undisturbed truth have covariance Q: the speed
    block, the angle block and their correlation (a held power moves the angle too)."""
    noise_pu = 1e-2  # large enough that the angle block stands well above the variance floor
    venv = DSEVectorEnv(num_envs=8, case="wscc9", scenario=Scenario(), episode_length_s=10.0, process_noise_pu=noise_pu)
    venv.reset(seed=SEED)
    engine, model = venv.engine, venv.model
    x, stage = engine.x_true[:, :-1], engine.stage[:, :-1]
    increments = np.concatenate(
        [engine.x_true[:, k + 1] - model.f(x[:, k], stage[:, k]) for k in range(engine.n_reports)]
    )
    empirical = np.cov(increments, rowvar=False)
    q = model.process_noise_cov[0] - PROCESS_NOISE_FLOOR * np.eye(model.n_states)
    np.testing.assert_array_equal(model.process_noise_cov, np.repeat(model.process_noise_cov[:1], 8, axis=0))
    scale = np.sqrt(np.outer(np.diag(q), np.diag(q)))
    np.testing.assert_allclose(empirical / scale, q / scale, rtol=0, atol=COV_ATOL)
    n = model.n_machines
    angle, speed = np.diag(q)[angle_slice(n)], np.diag(q)[speed_slice(n)]
    # A held power dP over T moves the speed by dP T / M and the angle by ~ dP T^2 / 2M.
    t, m = model.report_interval_s, model.system.m_inertia[0]
    np.testing.assert_allclose(np.sqrt(speed), noise_pu * t / m, rtol=SMALL_SIGNAL_RTOL)
    np.testing.assert_allclose(np.sqrt(angle), noise_pu * t**2 / (2 * m), rtol=SMALL_SIGNAL_RTOL)


@pytest.mark.parametrize("task", [{"model_error": True}, {"stage_telemetry": False}])
def test_the_envs_batched_q_is_each_episodes_own_to_the_bit(task):
    # A reset computes Q for all its episodes in one call and hands it to the env's models; each
    # row must be what a model gives that episode alone (ModelError: the nominal model's system,
    # not the truth's; without stage telemetry also the candidate networks' model).
    venv = DSEVectorEnv(num_envs=5, case="wscc9", episode_length_s=0.5, **task)
    venv.reset(seed=SEED)
    model = venv.model
    models = [model, venv.engine._model_stages] + ([model.candidates] if model.candidates is not None else [])
    for each in models:
        for row in range(model.batch_size):
            alone = each.process_noise_cov_of(each.system.take(np.array([row])))[0]
            np.testing.assert_array_equal(each.process_noise_cov[row], alone)
    assert not np.array_equal(model.process_noise_cov[0], model.process_noise_cov[1])  # episodes differ


def test_measurement_noise_in_the_env_matches_r(env):
    # z - h(x_true) over delivered channels, divided by sqrt(R), has unit std.
    engine, model = env.unwrapped.engine, env.unwrapped.model
    z_true = np.stack(
        [model.h(engine.x_true[0, k][None], engine.stage[0, k : k + 1])[0] for k in range(engine.n_reports + 1)]
    )
    resid = model.residual_z(engine.z_obs[0], z_true)
    delivered = engine.mask[0].astype(bool)
    normalized = resid / np.sqrt(model.measurement_noise_var)
    np.testing.assert_allclose(normalized[delivered].std(), 1.0, rtol=STD_RTOL)
    np.testing.assert_array_equal(np.diag(model.measurement_noise_cov), model.measurement_noise_var)
    np.testing.assert_array_equal(model.measurement_noise_var, model.layout.sigma**2)


def _fd(func, x: np.ndarray, residual) -> np.ndarray:
    """Central differences of ``func (B, K, d) -> (B, K, r)``: ``(B, K, r, d)``."""
    cols = []
    for j in range(x.shape[-1]):
        step = np.zeros(x.shape[-1])
        step[j] = FD_STEP
        cols.append(residual(func(x + step), func(x - step)) / (2 * FD_STEP))
    return np.stack(cols, axis=-1)


def _assert_jacobian_close(analytic, numeric, msg):
    scale = np.maximum(np.abs(numeric).max(axis=-1, keepdims=True), 1.0)
    np.testing.assert_allclose(analytic / scale, numeric / scale, rtol=0, atol=FD_RTOL, err_msg=msg)


def test_f_jacobian_matches_finite_differences(env):
    model = env.unwrapped.model
    rng = np.random.default_rng(RNG_SEED)
    for stage in range(int(model.revealed_stages[0]) + 1):
        x = _random_states(model, rng)
        fx, jac = model.f_jacobian(x, [stage])
        np.testing.assert_allclose(fx, model.f(x, [stage]), rtol=0, atol=INTEGRATOR_ATOL)
        numeric = _fd(lambda s, stage=stage: model.f(s, [stage]), x, np.subtract)
        _assert_jacobian_close(jac, numeric, f"stage {stage}")


def test_h_jacobian_matches_finite_differences(env):
    model = env.unwrapped.model
    assert model.kinds == CHANNEL_KINDS  # branch currents included
    rng = np.random.default_rng(RNG_SEED)
    for stage in range(int(model.revealed_stages[0]) + 1):
        x = _random_states(model, rng)
        jac = model.h_jacobian(x, [stage])
        numeric = _fd(lambda s, stage=stage: model.h(s, [stage]), x, model.residual_z)
        _assert_jacobian_close(jac, numeric, f"stage {stage}")
        np.testing.assert_array_equal(jac[..., speed_slice(model.n_machines)], 0.0)


def test_batched_calls_select_each_episodes_stage():
    # A vector env's model takes one stage per episode; rows do not mix.
    venv = DSEVectorEnv(num_envs=3, case="wscc9", scenario=PAPER["wscc9"], episode_length_s=2.0)
    venv.reset(seed=SEED)
    for _ in range(venv.n_reports):  # to the end: the model has seen every stage
        venv.step(np.zeros((3, venv.model.n_states)))
    model = venv.model
    rng = np.random.default_rng(RNG_SEED)
    x = model.system.x0 + 0.1 * rng.standard_normal((3, model.n_states))
    stage = np.array([2, 0, 1])
    batched_f, batched_h = model.f(x, stage), model.h(x, stage)
    for b in range(3):
        np.testing.assert_array_equal(model.f(x, np.full(3, stage[b]))[b], batched_f[b])
        np.testing.assert_array_equal(model.h(x, np.full(3, stage[b]))[b], batched_h[b])
    with pytest.raises(ValueError, match=r"stages \(2,\) must have the model's batch size 3"):
        model.f(x, [0, 1])
    with pytest.raises(ValueError, match="must have the model's batch size 3"):
        model.h(x[:2], [0, 1])  # fewer episodes than the model: never silently the first rows


def test_residuals_wrap_angles_only(env):
    model = env.unwrapped.model
    n = model.n_machines
    a = np.zeros(model.n_states)
    b = np.zeros(model.n_states)
    b[0] = 2 * np.pi - 0.1
    b[n] = 2 * np.pi - 0.1
    r = model.residual_x(a, b)
    np.testing.assert_allclose(r[0], 0.1, rtol=ROUND_OFF_RTOL)
    np.testing.assert_allclose(r[n], -(2 * np.pi - 0.1), rtol=ROUND_OFF_RTOL)
    za = np.zeros(model.n_channels)
    zb = np.where(model.layout.is_angle, 2 * np.pi - 0.1, 2 * np.pi - 0.1)
    rz = model.residual_z(za, zb)
    np.testing.assert_allclose(rz[model.layout.is_angle], 0.1, rtol=ROUND_OFF_RTOL)
    np.testing.assert_allclose(rz[~model.layout.is_angle], -(2 * np.pi - 0.1), rtol=ROUND_OFF_RTOL)
    np.testing.assert_allclose(wrap_angle(np.array([np.pi, -np.pi])), [np.pi, np.pi])


def test_prior_is_consistent_with_the_reset_info():
    env = DSEEnv(case="wscc9", prior_std=(0.02, 0.3), episode_length_s=1.0)
    _, info = env.reset(seed=SEED)
    model = env.unwrapped.model
    n = model.n_machines
    np.testing.assert_array_equal(info["prior_mean"], model.prior_mean[0])
    np.testing.assert_array_equal(info["prior_cov"], model.prior_cov[0])
    np.testing.assert_allclose(np.diag(model.prior_cov[0]), [0.02**2] * n + [0.3**2] * n, rtol=ROUND_OFF_RTOL)
    assert not np.array_equal(model.prior_mean[0], env.unwrapped.engine.x_true[0, 0])


#: Block series for expm(A T) vs scipy's expm of the dense swing Jacobian (round-off).
EXPM_RTOL = 1e-12
#: The averaged (one-per-report) Jacobian vs the exact RK4 one along 39-bus faults at 60
#: reports/s, relative to the largest entry (measured: 5e-5 at worst, 1e-5 typical).
AVERAGED_JACOBIAN_RTOL = 1e-4


def test_block_transition_jacobian_is_the_matrix_exponential(env):
    model = env.unwrapped.model
    rng = np.random.default_rng(RNG_SEED)
    x = _random_states(model, rng)[0]  # (K, 2n): a batch of states
    y = model.system.y_red[0, 1]  # the faulted network: the stiffest J
    e, m, d = (
        model.system.e_mag_pu[0],
        model.system.m_inertia[0],
        model.system.d_pu[0] + 0.05,
    )  # some damping in diag(c)
    j, c = swing_jacobian_blocks(x, y, e, m, d)
    t_s = model.report_interval_s
    expected = np.stack([scipy.linalg.expm(a * t_s) for a in swing_jacobian(x, y, e, m, d)])
    np.testing.assert_allclose(block_transition_jacobian(j, c, t_s), expected, rtol=0, atol=EXPM_RTOL)


@pytest.mark.parametrize("kwargs", [{}, {"scenario": None}, {"substeps_per_report": 5}], ids=["paper", "random", "odd"])
def test_averaged_jacobian_is_close_to_the_exact_one_on_39_bus_faults(kwargs):
    # Along the true trajectory (fault at 1 s, cleared 2 cycles later) report by report.
    kwargs = dict(kwargs)
    scenario = kwargs.pop("scenario", PAPER["ieee39"])
    env = DSEEnv(case="ieee39", scenario=scenario, episode_length_s=2.0, **kwargs)
    env.reset(seed=SEED)
    engine, model = env.unwrapped.engine, env.unwrapped.model
    assert model.report_interval_s == pytest.approx(1 / 60)
    x, stage = engine.x_true[0], engine.stage[0]
    worst = 0.0
    for k in range(engine.n_reports):
        fx, exact = model.f_jacobian(x[k : k + 1], stage[k : k + 1])
        fx_avg, averaged = model.f_jacobian_averaged(x[k : k + 1], stage[k : k + 1])
        np.testing.assert_array_equal(fx_avg, fx)
        worst = max(worst, np.abs(averaged - exact).max() / np.abs(exact).max())
        env.step(x[k])  # the next report shows the model its stage
    assert worst < AVERAGED_JACOBIAN_RTOL
    assert worst > 0.0  # it is an approximation: the test would see a copy of the exact one
