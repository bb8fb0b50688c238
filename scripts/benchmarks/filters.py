"""Bench section ``filters``: the batched EKF and UKF against their filterpy references on the
same model, at batch 1 and batch 64, with achieved GFLOP/s against a dense matmul."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

from benchmarks.common import BenchArgs, Table, median_time_s, yes


@dataclass(frozen=True)
class _FilterSizes:
    """Sizes of the filters section."""

    batch_sizes: tuple[int, ...]
    """Episodes the native filters run batched (the vector env's num_envs), one row each."""
    n_reports: int
    """Reports timed per episode (after the reset report)."""
    n_filterpy_ukf: int
    """Episodes the filterpy UKF loops over; its per-episode rate is the reference at every batch size."""
    n_filterpy_ekf: int
    """Episodes the filterpy EKF loops over; scaled likewise."""


_FILTERS_FULL = _FilterSizes(batch_sizes=(1, 64), n_reports=60, n_filterpy_ukf=8, n_filterpy_ekf=32)
_FILTERS_QUICK = _FilterSizes(batch_sizes=(1, 8), n_reports=12, n_filterpy_ukf=2, n_filterpy_ekf=4)
_FILTERS_ENV_ID = "psdse_gym/NewEngland39-v1"
_FILTERS_SEED = 2000
#: Native / filterpy rate targets, per filter and batch size (the full run's sizes).
_FILTERS_TARGETS = {("UKF", 1): 20.0, ("UKF", 64): 50.0, ("EKF", 1): 5.0, ("EKF", 64): 50.0}
#: What the floor's time is, per filter and batch of one or more (the miss notes).
_FLOOR_COST = {
    ("UKF", True): "the compiled RK4 sub-steps and the phasors, which filterpy calls once per sigma point and the "
    "native filter once for all of them, and the gain's products, which no form of the update avoids",
    ("UKF", False): "the compiled RK4 sub-steps of every sigma point of every episode and the gain's products: "
    "arithmetic, not overhead",
    ("EKF", True): "the compiled RK4 Jacobian through the sub-steps, which filterpy calls alike: at batch 1 the "
    "native filter has nothing to batch",
    ("EKF", False): "the compiled RK4 Jacobian: the tangent's n x n products of every episode and stage",
}
#: Size of the square matmul that measures numpy's (BLAS) peak rate.
_MATMUL_N = 1024


def _ukf_step_flops(b: int, n: int, k: int, m: int) -> float:
    """Dense linear-algebra flops of one batched UKF step (default square-root-gain path).

    Counted: a matmul (p x q)(q x r) as 2pqr, a Cholesky of n as n^3/3, a triangular solve
    of n with r right-hand sides as n^2 r, a weighted sum of k vectors of length l as 2kl.
    Not counted: f and h (the model's trigonometry and complex matvecs), the
    residual wrapping and elementwise scalings.
    """
    predict = n**3 / 3 + 2 * k * n + 2 * k * n * n  # chol(P), mean, sum Wc dX dX^T
    update = (
        n**3 / 3  # chol(P^-) for the redrawn points
        + 2 * k * m  # measurement mean
        + 2 * n * k * m  # Pxz = sum Wc dX dZ^T
        + 2 * k * k * m + k**3 / 3  # M = I + G^T G, chol(M)
        + 2 * k * k * n  # M^-1 Xs^T: two triangular solves with n right-hand sides
        + 2 * m * k * n  # K = (G M^-1 Xs^T)^T D^-1
        + 2 * n * m + 2 * n * n * m  # x += K y, P -= K Pxz^T
    )
    return b * (predict + update)


def _step_times(estimator, observations) -> list[float]:
    """Seconds of each ``estimate`` over ``observations[1:]``, after ``reset(observations[0])``."""
    estimator.reset(observations[0])
    times = []
    for obs in observations[1:]:
        start = time.perf_counter()
        estimator.estimate(obs)
        times.append(time.perf_counter() - start)
    return times


def _small_matmul_rate(b: int, k: int, m: int, repeats: int) -> float:
    """FLOP/s of the UKF update's largest product at this batch, ``b x (k x m)(m x k)`` (``G^T G``)."""
    import numpy as np

    d_z = np.random.default_rng(0).standard_normal((b, k, m))
    d_z_t = np.swapaxes(d_z, -1, -2)
    return 2 * b * k * k * m / median_time_s(lambda: d_z @ d_z_t, repeats)


def _floor_times(name, native, model, full_model, stage, repeats) -> tuple[float, float, str]:
    """What no reformulation of the native filter removes: ``(s natively for the batch, s per
    episode as the filterpy reference spends it, what it is)``, at the native filter's last states.

    EKF: the model's transition Jacobian (the reference calls the same compiled code). UKF: the
    model's f and h on the sigma points, plus the step's dense linear algebra (`_ukf_step_flops`)
    at the rate this machine gives the step's largest product at this batch size; the reference's
    share is its f and h, called per sigma point.
    """
    one = full_model.take(slice(0, 1))
    if name == "EKF":
        x = native.x.copy()
        native_s = median_time_s(lambda: model.f_jacobian(x, stage), repeats)
        ref_s = median_time_s(lambda: one.f_jacobian(x[:1], stage[:1]), repeats)
        return native_s, ref_s, f"f_jacobian ({model.substeps_per_report} RK4 sub-steps)"
    sigmas = native.sigmas_f.copy()
    b, k = sigmas.shape[:2]
    n, m = model.n_states, model.n_channels
    f_s = median_time_s(lambda: model.f(sigmas, stage), repeats)
    h_s = median_time_s(lambda: model.h(sigmas, stage), repeats)
    algebra_s = _ukf_step_flops(b, n, k, m) / _small_matmul_rate(b, k, m, repeats)
    point = sigmas[:1, :1]
    ref_s = k * (
        median_time_s(lambda: one.f(point[:, 0], stage[:1]), repeats)
        + median_time_s(lambda: one.h(point, stage[:1])[:, 0], repeats)
    )
    return f_s + h_s + algebra_s, ref_s, f"f and h on {k} sigma points, dense algebra at matmul rate"


def bench_filters(args: BenchArgs) -> Table:
    """Batched native EKF/UKF vs the filterpy references looping over the same ieee39 episodes.

    The native filters step all episodes at once; the filterpy ones (one filter object per
    episode, `FilterpyEKF` / `FilterpyUKF`) loop over a subset of them, and their rate is
    the subset's, per episode. Both use medians of per-step times, which keeps other load
    on the machine out of the ratio.
    """
    import os

    import gymnasium as gym
    import numpy as np

    import psdse_gym  # noqa: F401  (registers the ids)
    from baselines.ekf import EKF
    from baselines.filterpy_ref import FilterpyEKF, FilterpyUKF, episode_view
    from baselines.ukf import UKF

    sizes = _FILTERS_QUICK if args.quick else _FILTERS_FULL
    b, t = max(sizes.batch_sizes), sizes.n_reports
    envs = gym.make_vec(_FILTERS_ENV_ID, num_envs=b, vectorization_mode="vector_entry_point")
    obs, info = envs.reset(seed=_FILTERS_SEED)
    observations = [obs]
    for _ in range(t):
        obs, *_ = envs.step(info["prior_mean"])
        observations.append(obs)
    full_model = envs.unwrapped.model
    n, m = full_model.n_states, full_model.n_channels

    def episode_rows(e):
        return [{key: value[e] for key, value in o.items()} for o in observations]

    def first_rows(k):
        return [{key: value[:k] for key, value in o.items()} for o in observations]

    table = Table(
        title=f"filters: {_FILTERS_ENV_ID}, batches of {' and '.join(map(str, sizes.batch_sizes))} episodes, "
        f"{t} reports (2n = {n} states, m = {m} channels)",
        columns=["quantity", "value", "target", "met"],
    )
    rows = []
    repeats = max(3, args.repeats // 4)
    stage_b = observations[-1]["stage"]
    for name, native_cls, ref_cls, n_loop in (
        ("UKF", UKF, FilterpyUKF, sizes.n_filterpy_ukf),
        ("EKF", EKF, FilterpyEKF, sizes.n_filterpy_ekf),
    ):
        # The reference: one filterpy object per episode; its per-episode rate is the same at any batch size.
        ref_times, max_diff = [], 0.0
        reference = native_cls(full_model)
        _step_times(reference, observations)
        for e in range(n_loop):
            ref = ref_cls(episode_view(full_model, e))
            ref_times += _step_times(ref, episode_rows(e))
            ref_x = ref.x if hasattr(ref, "x") else ref._state()
            max_diff = max(max_diff, float(np.abs(ref_x - reference.x[e]).max()))
        ref_step_s = statistics.median(ref_times)  # one episode, one report
        ref_rate = 1.0 / ref_step_s
        rows.append([
            f"filterpy {name}, loop",
            f"{ref_rate:,.0f} episode-steps/s ({1e3 * ref_step_s:.2f} ms per episode-step, "
            f"{n_loop} episodes); final max |dx| vs native {max_diff:.1e}",
        ])
        for batch in sizes.batch_sizes:
            model = full_model.take(slice(0, batch))
            obs_b = first_rows(batch)
            _step_times(native_cls(model), obs_b[:3])  # warm-up
            native = native_cls(model)
            native_step_s = statistics.median(_step_times(native, obs_b))
            native_rate = batch / native_step_s
            ratio = native_rate / ref_rate
            target = _FILTERS_TARGETS.get((name, batch))
            # What no reformulation removes, natively and as the reference spends it.
            stage = stage_b[:batch]
            transition_s, ref_transition_s, what = _floor_times(name, native, model, full_model, stage, repeats)
            bound = batch * ref_step_s / transition_s  # the ratio if the rest of the native step were free
            rows += [
                [
                    f"native {name}, {batch} batched",
                    f"{native_rate:,.0f} episode-steps/s ({1e3 * native_step_s:.2f} ms per step; "
                    f"{what} {1e3 * transition_s:.2f} ms of it)",
                ],
                [
                    f"native / filterpy {name}, batch {batch}", f"{ratio:.1f}x",
                    "" if target is None else f">= {target:g}x", "" if target is None else yes(ratio >= target),
                ],
                [f"floor: {what}, batch {batch}", f"native / filterpy at most {bound:.1f}x"],
            ]
            if target is not None and ratio < target:
                # Both filters spend their model calls in the same SystemModel code: the native
                # filter saves only what it batches (episodes, sigma points) and its own overhead.
                other_s = max(native_step_s - transition_s, 0.0)
                ref_other_s = max(ref_step_s - ref_transition_s, 0.0)
                table.notes.append(
                    f"{name} batch {batch} misses {target:g}x: {what} cost "
                    f"{1e3 * transition_s:.2f} ms natively for {batch} episode(s); the model calls "
                    f"{1e3 * ref_transition_s:.2f} ms per episode as filterpy makes them (the same SystemModel "
                    f"code); the rest of the step {1e3 * other_s:.2f} ms native vs {1e3 * ref_other_s:.2f} ms per "
                    f"episode in filterpy; with that rest free the ratio would be at most {bound:.1f}x "
                    f"({_FLOOR_COST[name, batch == 1]})"
                )
    ukf = UKF(full_model)
    model = full_model

    # Where the batched UKF step goes (model f and h on the sigma batch vs the filter's own
    # algebra), the rate of that algebra, and numpy's matmul rates in the same process.
    k = ukf.points.num_sigmas
    stage = observations[-1]["stage"]
    ukf_step_s = statistics.median(_step_times(ukf, observations))
    f_s = median_time_s(lambda: model.f(ukf.sigmas_f, stage), repeats)
    h_s = median_time_s(lambda: model.h(ukf.sigmas_f, stage), repeats)
    algebra_s = max(ukf_step_s - f_s - h_s, 1e-9)
    flops = _ukf_step_flops(b, n, k, m)
    rng = np.random.default_rng(0)
    a = rng.standard_normal((_MATMUL_N, _MATMUL_N))
    peak = 2 * _MATMUL_N**3 / median_time_s(lambda: a @ a, repeats)
    batched = _small_matmul_rate(b, k, m, repeats)
    rows += [
        [
            "UKF step split",
            f"{1e3 * ukf_step_s:.1f} ms = model.f {1e3 * f_s:.1f} + model.h {1e3 * h_s:.1f} "
            f"+ filter algebra {1e3 * algebra_s:.1f}",
        ],
        ["UKF step dense linear algebra", f"{flops / 1e9:.3f} GFLOP ({k} sigma points)"],
        ["UKF GFLOP/s, whole step", f"{flops / ukf_step_s / 1e9:.2f}"],
        ["UKF GFLOP/s, filter algebra only", f"{flops / algebra_s / 1e9:.2f}"],
        [f"numpy matmul GFLOP/s, {_MATMUL_N}x{_MATMUL_N} float64", f"{peak / 1e9:.1f}"],
        [f"numpy matmul GFLOP/s, {b} x ({k}x{m})({m}x{k}) batched", f"{batched / 1e9:.1f}"],
    ]
    table.rows.extend(row + [""] * (4 - len(row)) for row in rows)
    table.notes.append(
        "filterpy: one filter object per episode, fx/hx called per sigma point into the same SystemModel; "
        "its per-episode rate is scaled linearly to the batch"
    )
    table.notes.append(
        "GFLOP counts matmuls 2pqr, Cholesky n^3/3, triangular solves n^2 r and weighted sums; not the model's f/h"
    )
    threads = os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS") or "unset"
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    table.notes.append(
        f"BLAS threads: OPENBLAS_NUM_THREADS={threads}, load average {load} on {os.cpu_count()} CPUs; "
        "on a shared machine set OPENBLAS_NUM_THREADS=1 for stable small-matrix timings"
    )
    if args.quick:
        table.notes.append("--quick: reduced sizes; the targets refer to the full run")
    return table
