"""Bench section ``scaling``: one report's time and peak memory of the simulator, EKF and UKF
(centralized and decentralized) from 9 to about 2000 buses, growth exponents, and a log-log plot."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from benchmarks.common import BenchArgs, Table


@dataclass(frozen=True)
class _ScalingSizes:
    """Sizes of the scaling section."""

    n_cases: int
    """How many of `SCALING_CASES` (smallest first) to run."""
    episode_length_s: float
    """Episode length: the reset simulates the whole episode, so big cases want it short."""
    budget_s: float
    """Seconds one measurement may take: repeats shrink to fit (at least one timed call)."""


_SCALING_FULL = _ScalingSizes(n_cases=5, episode_length_s=1.0, budget_s=5.0)
_SCALING_QUICK = _ScalingSizes(n_cases=2, episode_length_s=0.25, budget_s=0.2)
#: (case, registered env id) from 9 to ~2000 buses; the env id gives the PMU placement.
SCALING_CASES = (
    ("wscc9", "psdse_gym/WSCC9-v1"),
    ("ieee39", "psdse_gym/NewEngland39-v1"),
    ("ieee118", "psdse_gym/IEEE118-v1"),
    ("case300", "psdse_gym/Case300-v1"),
    ("activsg2000", "psdse_gym/ACTIVSg2000-v1"),
)
_SCALING_SEED = 3000
#: Smallest machine count of the second growth fit: below it, per-call overhead (Python,
#: small-array dispatch) hides the algorithm's growth.
_SCALING_FIT_MIN_N = 50
#: Reports fed to a filter before its steps are timed.
_SCALING_WARM_REPORTS = 2
#: Target for the scalable EKF's step on the ~2000-bus system, ms (a third of a 60 reports/s interval
#: would leave room for the rest of a real-time pipeline).
_SCALING_TARGET_MS = 50.0
#: Estimators timed: name -> (class name in baselines, keyword arguments).
_SCALING_ESTIMATORS = {
    "EKF (exact F, standard update)": ("EKF", {}),
    "EKF (averaged F, information)": ("EKF", {"jacobian": "averaged", "update": "information"}),
    "UKF (standard update)": ("UKF", {}),
    "UKF (information)": ("UKF", {"update": "information"}),
    "DEKF (decentralized)": ("DEKF", {}),
    "DUKF (decentralized)": ("DUKF", {}),
}
_SCALING_SCALABLE_EKF = "EKF (averaged F, information)"
#: Target for the scalable EKF's report on the ~2000-bus system in dense 2n x 2n matmul
#: equivalents (its time over one such product's, same run): the algorithm's own flop count
#: is `_SCALING_ALGORITHM_MATMULS` of them (the block expm, the time update, the Cholesky factors and the update).
_SCALING_TARGET_MATMULS = 6.0
#: The algorithm's own count of those matmul-equivalents (the floor the target leaves room above): the
#: time update from the posterior's square root, ``(F W)(F W)^T``, is 1.25 of them (``F P F^T`` was 2).
_SCALING_ALGORITHM_MATMULS = 4.45


def _time_and_peak(func: Callable[[], object], budget_s: float, repeats: int) -> tuple[float, float, int]:
    """Median seconds of ``func()``, its peak traced memory (MiB above what was allocated
    before the call) and the number of calls the time is the median of.

    The first call runs under tracemalloc (it gives the memory and the cost estimate); the
    ``repeats`` timed calls after it are cut to fit ``budget_s``. A call longer than the
    budget is timed once, that first call (tracing costs little next to its big arrays).
    """
    import tracemalloc

    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    start = time.perf_counter()
    func()
    first_s = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    peak_mib = (peak - base) / 2**20
    if first_s >= budget_s:
        return first_s, peak_mib, 1
    n = max(1, min(repeats, int(budget_s / max(first_s, 1e-9))))
    samples = []
    for _ in range(n):
        start = time.perf_counter()
        func()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples), peak_mib, n


def _swing_system_of(model, stage: int):
    """Batch row 0 of a `SystemModel` as a one-stage `SwingSystem` (what the simulator steps)."""
    import numpy as np

    from psdse_gym.dynamics.system import SwingSystem

    n = model.n_machines
    return SwingSystem(
        y_red=model.system.y_red[:1, stage : stage + 1].copy(),
        v_recon=np.zeros((1, 1, 1, n), dtype=complex),
        t_switch_s=np.zeros((1, 0)),
        phase=np.zeros((1, 1), dtype=np.int64),
        e_mag_pu=model.system.e_mag_pu[:1].copy(),
        p_mech_pu=model.system.p_mech_pu[:1].copy(),
        m_inertia=model.system.m_inertia[:1].copy(),
        d_pu=model.system.d_pu[:1].copy(),
        x0=model.system.x0[:1].copy(),
        machine_bus=np.arange(n),
    )


def _growth_exponent(n: list[int], values: list[float]) -> float:
    """Slope of ``log(values)`` against ``log(n)`` by least squares (NaN with fewer than 2 points)."""
    import numpy as np

    if len(n) < 2:
        return float("nan")
    return float(np.polyfit(np.log(n), np.log(values), 1)[0])


def _profile_scalable_ekf(est, obs, repeats: int, budget_s: float) -> str:
    """Where the scalable EKF's step goes: the model's f + F, P's time update, h + H, the update."""
    import numpy as np

    from baselines.linalg import cholesky_pd, information_update

    model = est.model
    stage = np.asarray(obs["stage"]).reshape(-1)
    x = est.x.copy()
    H = model.h_jacobian(x, stage)
    n = model.n_machines
    chol = np.linalg.cholesky(est.P_prior)
    y = np.zeros((1, model.n_channels))
    no_restart = np.zeros(model.batch_size, dtype=bool)
    parts = {
        "f and F (block expm)": lambda: model.f_jacobian_averaged(x, stage),
        "time update": lambda: est._predict(stage, no_restart),  # f and F again, then P^-
        "h and H": lambda: (model.h(x, stage), model.h_jacobian(x, stage)),
        "Cholesky of P^-": lambda: cholesky_pd(est.P_prior),
        "information update": lambda: information_update(chol, H[..., :n], y, est.r_var),
    }
    times = {name: _time_and_peak(func, budget_s, repeats)[0] for name, func in parts.items()}
    # The EKF's own time update less its f and F: what P^- = (F W)(F W)^T + Q costs.
    times["P^- = (F W)(F W)^T + Q"] = max(times.pop("time update") - times["f and F (block expm)"], 0.0)
    total = sum(times.values())
    return ", ".join(f"{name} {1e3 * s:.1f} ms ({100 * s / total:.0f} %)" for name, s in times.items())


def _dense_matmul_s(n_states: int, repeats: int, budget_s: float) -> float:
    """Median seconds of one dense ``(n_states x n_states) @ (n_states x n_states)`` float64 product."""
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, n_states, n_states))
    return _time_and_peak(lambda: a @ b, budget_s, repeats)[0]


def bench_scaling(args: BenchArgs) -> Table:
    """Per-report time and peak memory of the simulator, EKF and UKF from 9 to ~2000 buses.

    One scalar env (a batch of one) per registered id, so the PMU placement is the env's;
    each quantity is one report: the simulator's RK4 sub-steps over a report, a filter's
    ``estimate`` (predict + update). Growth exponents are log-log least-squares slopes
    against the number of machines n over the cases measured in this run: over all of them,
    and over those with at least `_SCALING_FIT_MIN_N` machines (the "calls" column of a growth
    row is the number of cases fitted).
    """
    import os

    import gymnasium as gym
    import numpy as np

    import baselines
    import psdse_gym  # noqa: F401  (registers the ids)
    from psdse_gym.dynamics import RK4Integrator

    sizes = _SCALING_QUICK if args.quick else _SCALING_FULL
    table = Table(
        title="scaling: one report (scalar env, batch of one), simulator and filters, 9 to ~2000 buses",
        columns=["case", "buses", "machines n", "channels m", "component", "ms per report", "peak MiB", "calls"],
    )
    series: dict[str, tuple[list[int], list[float], list[float]]] = {}
    largest = None
    cases = (
        [c for c in SCALING_CASES if c[0] in args.scaling_cases]
        if args.scaling_cases
        else SCALING_CASES[: sizes.n_cases]
    )
    for case, env_id in cases:
        if env_id not in gym.registry:
            table.notes.append(f"skipped {case}: {env_id} is not registered (yet)")
            continue
        start = time.perf_counter()
        env = gym.make(env_id, episode_length_s=sizes.episode_length_s)
        obs, info = env.reset(seed=_SCALING_SEED)
        model, engine = env.unwrapped.model, env.unwrapped.engine
        observations = [obs]
        for _ in range(engine.n_reports - 1):
            obs, *_ = env.step(info["prior_mean"])
            observations.append(obs)
        setup_s = time.perf_counter() - start
        n, m = model.n_machines, model.n_channels
        n_bus = env.unwrapped.config.case.n_bus
        table.notes.append(f"{case}: env make + reset + episode {setup_s:.1f} s (not in the per-report times)")
        stage = int(np.asarray(observations[-1]["stage"]).reshape(-1)[0])
        integrator = RK4Integrator(_swing_system_of(model, stage), model.dt_s)
        measured = {"simulator (RK4 over one report)": lambda f=integrator.step, k=model.substeps_per_report: f(k)}
        estimators = {}
        for name, (cls_name, kwargs) in _SCALING_ESTIMATORS.items():
            est = getattr(baselines, cls_name)(model, **kwargs)
            est.reset(observations[0])
            for o in observations[1 : 1 + _SCALING_WARM_REPORTS]:
                est.estimate(o)
            timed = observations[1 + _SCALING_WARM_REPORTS :]
            feed = iter(timed * (1 + args.repeats // max(len(timed), 1)))
            measured[name] = lambda est=est, feed=feed: est.estimate(next(feed))
            estimators[name] = est
        for name, func in measured.items():
            seconds, peak_mib, calls = _time_and_peak(func, sizes.budget_s, args.repeats)
            table.rows.append([case, n_bus, n, m, name, 1e3 * seconds, peak_mib, calls])
            ns, ts, ms = series.setdefault(name, ([], [], []))
            ns.append(n)
            ts.append(1e3 * seconds)
            ms.append(max(peak_mib, 1e-3))
        largest = (case, n_bus, estimators[_SCALING_SCALABLE_EKF], observations[-1])
        env.close()

    for label, min_n in (("growth", 0), (f"growth n>={_SCALING_FIT_MIN_N}", _SCALING_FIT_MIN_N)):
        for name, (ns, ts, ms) in series.items():
            keep = [i for i, n in enumerate(ns) if n >= min_n]
            if len(keep) < 2 or (min_n and len(keep) == len(ns)):  # too few, or the same fit again
                continue
            n_fit = [ns[i] for i in keep]
            t_exp, m_exp = (
                _growth_exponent(n_fit, [ts[i] for i in keep]),
                _growth_exponent(n_fit, [ms[i] for i in keep]),
            )
            table.rows.append([label, "", "", "", name, f"n^{t_exp:.2f}", f"n^{m_exp:.2f}", len(keep)])
    if largest is not None:
        case, n_bus, est, obs = largest
        ekf_ms = next(r[5] for r in table.rows if r[0] == case and r[4] == _SCALING_SCALABLE_EKF)
        met = ("yes" if ekf_ms < _SCALING_TARGET_MS else "NO") if case == SCALING_CASES[-1][0] else "not run"
        table.notes.append(
            f"target: {_SCALING_SCALABLE_EKF} on ~2000 buses < {_SCALING_TARGET_MS:g} ms; "
            f"largest case run here, {case} ({n_bus} buses): {ekf_ms:.1f} ms, met: {met}"
        )
        table.notes.append(
            f"{case} {_SCALING_SCALABLE_EKF} profile: {_profile_scalable_ekf(est, obs, 5, sizes.budget_s)}"
        )
        n_states = est.model.n_states
        matmul_s = _dense_matmul_s(n_states, 5, sizes.budget_s)
        equivalents = 1e-3 * ekf_ms / matmul_s
        full_size = case == SCALING_CASES[-1][0]
        met_mm = ("yes" if equivalents <= _SCALING_TARGET_MATMULS else "NO") if full_size else "not run"
        table.notes.append(
            f"{case} {_SCALING_SCALABLE_EKF}: one report = {equivalents:.1f} dense {n_states}x{n_states} matmuls "
            f"(one takes {1e3 * matmul_s:.2f} ms, {2 * n_states**3 / matmul_s / 1e9:.1f} GFLOP/s, this run); "
            f"target on ~2000 buses <= {_SCALING_TARGET_MATMULS:g}, met: {met_mm}"
        )
        if full_size and equivalents > _SCALING_TARGET_MATMULS:
            table.notes.append(
                f"missed: the report costs {equivalents:.1f} matmul-equivalents against the algorithm's "
                f"~{_SCALING_ALGORITHM_MATMULS:g}; the "
                "profile above says which step holds the rest (each is a separate numpy/BLAS call on the "
                "full 2n x 2n arrays, none fused)"
            )
        args.scaling_plot.parent.mkdir(parents=True, exist_ok=True)
        _plot_scaling(series, args.scaling_plot)
        table.notes.append(f"log-log plot: {args.scaling_plot}")
    threads = {k: os.environ.get(k, "unset") for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    table.notes.append(
        "threads: "
        + ", ".join(f"{k}={v}" for k, v in threads.items())
        + f"; load average {load} on {os.cpu_count()} CPUs (others' load slows the big cases most; on a "
        "shared machine OPENBLAS_NUM_THREADS=1: threads that wait on busy cores made a 2000-bus EKF report 7x slower)"
    )
    table.notes.append("peak MiB: tracemalloc peak of one call above what was allocated before it")
    if args.quick:
        table.notes.append("--quick: the small cases only; the target refers to the full run")
    return table


def _plot_scaling(series: dict[str, tuple[list[int], list[float], list[float]]], path: Path) -> None:
    """Log-log plot of ms per report and peak MiB against machines, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from psdse_gym.atomic import atomic_open

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11, 4.5))
    for name, (ns, ts, ms) in series.items():
        ax_t.loglog(ns, ts, "o-", label=f"{name} (n^{_growth_exponent(ns, ts):.2f})")
        ax_m.loglog(ns, ms, "o-", label=name)
    ax_t.axhline(_SCALING_TARGET_MS, color="grey", ls=":", lw=1, label=f"target {_SCALING_TARGET_MS:g} ms")
    ax_t.set(xlabel="machines n", ylabel="ms per report", title="time per report")
    ax_m.set(xlabel="machines n", ylabel="peak MiB (tracemalloc)", title="peak memory per report")
    ax_t.legend(fontsize=7)
    ax_m.legend(fontsize=7)
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=100)
    plt.close(fig)
