"""Bench section ``env``: the native vector env (with its resets) against Gymnasium's
`SyncVectorEnv` of scalar envs, and the env's overhead over the bare simulator."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

from benchmarks.common import BenchArgs, Table, median_time_s, rk4_kernel_time_s


@dataclass(frozen=True)
class _EnvSizes:
    """Sizes of the env section."""

    episode_length_s: float | None
    """Episode length (None: the registered 5 s)."""
    n_vector: int
    """Sub-envs of the native vector env (and of the SyncVectorEnv it is compared with)."""
    n_sync_timed: int
    """Sub-envs of the SyncVectorEnv actually timed; its times are scaled to ``n_vector``."""
    scalar_episodes: int
    """Scalar episodes timed (medians are reported)."""
    vector_episodes: int
    """Vector-env episodes timed (medians are reported)."""


_ENV_FULL = _EnvSizes(episode_length_s=None, n_vector=256, n_sync_timed=32, scalar_episodes=7, vector_episodes=2)
_ENV_QUICK = _EnvSizes(episode_length_s=1.0, n_vector=64, n_sync_timed=8, scalar_episodes=3, vector_episodes=1)
_ENV_ID = "psdse_gym/NewEngland39-v1"
_ENV_SEED = 1000
_ENV_TARGET_VS_SYNC = 30.0
_ENV_TARGET_OVERHEAD = 0.30
#: Episode draws timed alone (the per-episode work no batching removes).
_ENV_DRAWS_TIMED = 16


def _time_episode(env, seed, actions, n_steps) -> tuple[float, float]:
    """``(reset s, steps s)`` of one episode of ``n_steps`` of a scalar or vector env (fixed actions)."""
    start = time.perf_counter()
    env.reset(seed=seed)
    reset_s = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(n_steps):
        env.step(actions)
    return reset_s, time.perf_counter() - start


def bench_env(args: BenchArgs) -> Table:
    """Scalar `DSEEnv`, native `DSEVectorEnv` and SyncVectorEnv on ieee39, and the env's overhead.

    The engine simulates an episode's whole truth at reset (batched over the slots being
    reset), so a step only indexes it: "step only" rates leave the reset out, "incl. reset"
    rates spread it over the episode's steps (the honest throughput of whole episodes).
    """
    import gymnasium as gym
    import numpy as np

    import psdse_gym  # noqa: F401  (registers the ids)
    from psdse_gym.dynamics import RK4Integrator, prepare_scenario, stack_systems
    from psdse_gym.cases import scale_loading
    from psdse_gym.grid import solve_power_flow

    sizes = _ENV_QUICK if args.quick else _ENV_FULL
    kwargs = {} if sizes.episode_length_s is None else {"episode_length_s": sizes.episode_length_s}

    # Scalar env: reset and steps of whole episodes, and the raw RK4 work of the same scenario.
    env = gym.make(_ENV_ID, **kwargs)
    engine = env.unwrapped.engine
    action = np.zeros(2 * engine.n_machines)
    n_steps = engine.n_reports
    _time_episode(env, _ENV_SEED - 1, action, n_steps)  # warm-up
    scalar, raw = [], []
    for e in range(sizes.scalar_episodes):
        scalar.append(_time_episode(env, _ENV_SEED + e, action, n_steps))
        case = scale_loading(env.unwrapped.config.case, float(engine.load_scales[0]))
        system, _ = prepare_scenario(case, engine.scenarios[0], solve_power_flow(case))
        integrator = RK4Integrator(system, env.unwrapped.config.dt_s)
        start = time.perf_counter()
        integrator.step(engine.n_reports * env.unwrapped.config.substeps_per_report)
        raw.append(time.perf_counter() - start)
    reset_s = statistics.median(r for r, _ in scalar)
    steps_s = statistics.median(s for _, s in scalar)
    episode_s = statistics.median(r + s for r, s in scalar)
    raw_s = statistics.median(raw)
    scalar_step_rate = n_steps / steps_s
    scalar_full_rate = n_steps / episode_s
    overhead = episode_s / raw_s - 1.0

    # Native vector env over n_vector slots.
    n = sizes.n_vector
    venv = gym.make_vec(_ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    actions = np.zeros((n, 2 * engine.n_machines))
    vector = [_time_episode(venv, _ENV_SEED + 10_000 * e, actions, n_steps) for e in range(sizes.vector_episodes)]
    v_reset_s = statistics.median(r for r, _ in vector)
    v_steps_s = statistics.median(s for _, s in vector)
    v_step_rate = n * n_steps / v_steps_s
    v_full_rate = n * n_steps / (v_reset_s + v_steps_s)
    # What every episode costs on its own before any batching: the engine's draw (sampler, power
    # flow, Kron reduction of each stage, measurement matrices), paid alike by a scalar env.
    v_engine = venv.unwrapped.engine
    draw_rng = np.random.default_rng(_ENV_SEED)
    draw_s = median_time_s(lambda: v_engine._draw_one(draw_rng, None, None), _ENV_DRAWS_TIMED)
    # And what the batched truth simulation cannot shed: the compiled RK4 steps of the episodes'
    # truth alone (no events, records or checks; the arithmetic is that of any n scenarios of
    # this system, here the last scalar one's n times), per episode.
    substeps = engine.config.substeps_per_report
    batch = stack_systems([system] * n)
    truth_rk4_s = rk4_kernel_time_s(batch, engine.config.dt_s, n_steps * substeps, substeps, args.repeats) / n
    venv.close()

    # SyncVectorEnv over scalar envs: time a subset; a Python loop over sub-envs scales linearly.
    k = min(sizes.n_sync_timed, n)
    sync = gym.make_vec(_ENV_ID, num_envs=k, vectorization_mode="sync", **kwargs)
    s_reset_s, s_steps_s = _time_episode(sync, _ENV_SEED, np.zeros((k, 2 * engine.n_machines)), n_steps)
    sync.close()
    scale = n / k
    s_step_rate = n * n_steps / (s_steps_s * scale)
    s_full_rate = n * n_steps / ((s_reset_s + s_steps_s) * scale)

    # Whole episodes of the SyncVectorEnv against the draw and the truth's RK4 steps alone, and
    # against the truth's steps alone (what a draw that cost nothing would leave).
    sync_episode_s = (s_reset_s + s_steps_s) * scale / n
    draw_floor_ratio = sync_episode_s / (draw_s + truth_rk4_s)
    rk4_ceiling_ratio = sync_episode_s / truth_rk4_s
    table = Table(
        title=f"env: {_ENV_ID}, {n_steps} reports per episode ({engine.config.substeps_per_report} RK4 sub-steps each)",
        columns=["quantity", "value", "target", "met"],
    )
    rows = [
        ["scalar reset (simulates the episode)", f"{1e3 * reset_s:.1f} ms (median of {sizes.scalar_episodes})"],
        ["scalar step", f"{1e6 * steps_s / n_steps:.1f} us"],
        ["scalar steps/s, step only", f"{scalar_step_rate:,.0f}"],
        ["scalar steps/s, incl. reset amortized", f"{scalar_full_rate:,.0f}"],
        [f"DSEVectorEnv({n}) reset", f"{v_reset_s:.2f} s ({1e3 * v_reset_s / n:.1f} ms per episode)"],
        [f"DSEVectorEnv({n}) step", f"{1e3 * v_steps_s / n_steps:.2f} ms"],
        [f"DSEVectorEnv({n}) steps/s, step only", f"{v_step_rate:,.0f}"],
        [f"DSEVectorEnv({n}) steps/s, incl. reset amortized", f"{v_full_rate:,.0f}"],
        [f"SyncVectorEnv({n}) steps/s, step only", f"{s_step_rate:,.0f} (timed on {k}, scaled)"],
        [f"SyncVectorEnv({n}) steps/s, incl. reset amortized", f"{s_full_rate:,.0f}"],
        [
            "DSEVectorEnv / SyncVectorEnv, step only",
            f"{v_step_rate / s_step_rate:.1f}x",
            f">= {_ENV_TARGET_VS_SYNC:g}x",
            "yes" if v_step_rate / s_step_rate >= _ENV_TARGET_VS_SYNC else "NO",
        ],
        [
            "DSEVectorEnv / SyncVectorEnv, incl. reset",
            f"{v_full_rate / s_full_rate:.1f}x",
            f">= {_ENV_TARGET_VS_SYNC:g}x",
            "yes" if v_full_rate / s_full_rate >= _ENV_TARGET_VS_SYNC else "NO",
        ],
        [
            "floor: one episode's draw and its truth's compiled RK4 steps",
            f"{1e3 * draw_s:.1f} ms (sampler, power flow, reductions; median of {_ENV_DRAWS_TIMED}) + "
            f"{1e3 * truth_rk4_s:.1f} ms; incl. reset at most {draw_floor_ratio:.1f}x",
        ],
        [
            "ceiling: the truth's compiled RK4 steps alone (a draw that cost nothing)",
            f"incl. reset at most {rk4_ceiling_ratio:.1f}x",
            f">= {_ENV_TARGET_VS_SYNC:g}x",
            "yes" if rk4_ceiling_ratio >= _ENV_TARGET_VS_SYNC else "NO",
        ],
        ["raw RK4Integrator, one episode's sub-steps", f"{1e3 * raw_s:.1f} ms"],
        ["scalar episode (reset + steps)", f"{1e3 * episode_s:.1f} ms"],
        [
            "env overhead over raw RK4",
            f"{100 * overhead:.0f} %",
            f"< {100 * _ENV_TARGET_OVERHEAD:.0f} %",
            "yes" if overhead < _ENV_TARGET_OVERHEAD else "NO",
        ],
    ]
    table.rows.extend(row + [""] * (4 - len(row)) for row in rows)
    table.notes.append(
        "overhead: whole scalar episode (sampling, power flow, Kron reductions, measurements, noise, steps) "
        "vs RK4Integrator stepping the same scenario's sub-steps alone"
    )
    full_ratio = v_full_rate / s_full_rate
    if full_ratio < _ENV_TARGET_VS_SYNC:
        table.notes.append(
            f"incl. reset misses {_ENV_TARGET_VS_SYNC:g}x: the reset simulates the whole episode "
            f"({v_reset_s:.2f} s of {v_reset_s + v_steps_s:.2f} s for {n} episodes), batched RK4 whose per-scenario "
            "cost is the simulator's (see the sim section); the scalar envs pay that RK4 work at batch 1 plus "
            f"overhead. Each episode's own draw ({1e3 * draw_s:.1f} ms: a power flow and a Kron reduction per "
            f"stage, done alike in both) and its truth's compiled RK4 steps ({1e3 * truth_rk4_s:.1f} ms) cap the "
            f"ratio at {draw_floor_ratio:.1f}x"
        )
        if rk4_ceiling_ratio < _ENV_TARGET_VS_SYNC:
            table.notes.append(
                f"incl. reset cannot reach {_ENV_TARGET_VS_SYNC:g}x on this machine: a whole scalar episode "
                f"({1e3 * sync_episode_s:.1f} ms in the SyncVectorEnv) is {rk4_ceiling_ratio:.1f}x the batched truth's "
                "compiled steps alone, which every episode needs (the step is chosen for accuracy, the sim section)"
            )
    if overhead >= _ENV_TARGET_OVERHEAD:
        table.notes.append(
            f"overhead misses {100 * _ENV_TARGET_OVERHEAD:.0f} %: the episode's draw ({1e3 * draw_s:.1f} ms) alone is "
            f"{100 * draw_s / raw_s:.0f} % of the raw RK4 ({1e3 * raw_s:.1f} ms); the rest is the reset's measurement "
            "synthesis and model arrays and the steps' Python, none of which the RK4 kernel can shed"
        )
    if args.quick:
        table.notes.append("--quick: reduced sizes; the targets refer to the full run")
    return table
