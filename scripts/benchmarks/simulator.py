"""Bench section ``sim``: the batched RK4 simulator against a per-scenario `solve_ivp` loop and an
unbatched RK4 loop at matched accuracy."""

from __future__ import annotations

import time
from dataclasses import dataclass

from benchmarks.common import BenchArgs, Table, yes


@dataclass(frozen=True)
class _SimSizes:
    """Sizes of the sim section: batch, simulated time, and the subsets the references run on."""

    n_scenarios: int
    t_end_s: float
    n_calibrate: int
    n_solve_ivp: int
    n_unbatched: int


_SIM_FULL = _SimSizes(n_scenarios=1024, t_end_s=5.0, n_calibrate=4, n_solve_ivp=32, n_unbatched=16)
_SIM_QUICK = _SimSizes(n_scenarios=64, t_end_s=2.0, n_calibrate=2, n_solve_ivp=4, n_unbatched=2)
#: Outputs every 32 steps (60 per second at the default step) keep the recorded states small.
_SIM_RECORD_EVERY = 32
#: DOP853 tolerances tried (loosest first) to match the RK4 error, and the tight reference's.
_SIM_IVP_TOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)
_SIM_REFERENCE_TOL = 1e-13
_SIM_SEED = 39
_SIM_FAULT_WINDOW_S = (0.5, 1.5)
_SIM_CLEAR_CYCLES = (3.0, 6.0)
_SIM_TARGET_VS_SOLVE_IVP = 20.0
_SIM_TARGET_VS_UNBATCHED = 20.0


def _random_ieee39_fault_systems(case, power_flow, n, rng):
    """``n`` one-scenario `SwingSystem`s: a bolted fault at a random load bus at a random time,
    cleared 3-6 cycles later by tripping a random adjacent line; draws whose trip would island
    part of the network are skipped. Returns the systems and the number skipped."""
    import numpy as np

    from psdse_gym.cases import PQ
    from psdse_gym.dynamics import Scenario, prepare_scenario
    from psdse_gym.errors import ScenarioError

    buses, br = case.buses, case.branches
    load_bus = buses.bus_id[(buses.bus_type == PQ) & ((buses.pd_mw != 0) | (buses.qd_mvar != 0))]
    systems, skipped = [], 0
    while len(systems) < n:
        bus = int(rng.choice(load_bus))
        rows = np.flatnonzero(((br.from_bus == bus) | (br.to_bus == bus)) & br.in_service)
        row = int(rng.choice(rows))
        other = int(br.to_bus[row] if br.from_bus[row] == bus else br.from_bus[row])
        scenario = Scenario.fault_and_trip(
            bus, (bus, other), t_fault_s=float(rng.uniform(*_SIM_FAULT_WINDOW_S)),
            clear_after_s=float(rng.uniform(*_SIM_CLEAR_CYCLES)) / 60.0,
        )
        try:
            systems.append(prepare_scenario(case, scenario, power_flow)[0])
        except ScenarioError:
            skipped += 1
    return systems, skipped


def bench_simulator(args: BenchArgs) -> Table:
    """Batched RK4 over random ieee39 faults vs a per-scenario solve_ivp loop and unbatched RK4."""
    import resource
    import tracemalloc

    import numpy as np

    from psdse_gym.cases import load_case
    from psdse_gym.dynamics import DEFAULT_DT_S, simulate_system, stack_systems
    from psdse_gym.grid import solve_power_flow

    sizes = _SIM_QUICK if args.quick else _SIM_FULL
    rng = np.random.default_rng(_SIM_SEED)
    case = load_case("ieee39")
    power_flow = solve_power_flow(case)
    start = time.perf_counter()
    systems, skipped = _random_ieee39_fault_systems(case, power_flow, sizes.n_scenarios, rng)
    system = stack_systems(systems)
    setup_s = time.perf_counter() - start

    def run(sub, **options):
        return simulate_system(sub, sizes.t_end_s, DEFAULT_DT_S, record_every=_SIM_RECORD_EVERY, **options)

    def first(k):
        return system.take(np.arange(k))

    def max_error(traj, ref):
        return max(np.abs(traj.delta_rad - ref.delta_rad).max(), np.abs(traj.omega_rad_s - ref.omega_rad_s).max())

    run(first(2))  # warm-up
    start = time.perf_counter()
    batched = run(system)
    batched_s = time.perf_counter() - start
    throughput = sizes.n_scenarios * sizes.t_end_s / batched_s

    # solve_ivp at the same accuracy: the loosest DOP853 tolerance whose error on a few
    # scenarios (vs a tight DOP853 reference) is no larger than the batched RK4's there.
    calibrate = first(sizes.n_calibrate)
    reference = run(calibrate, method="DOP853", rtol=_SIM_REFERENCE_TOL, atol=_SIM_REFERENCE_TOL)
    rk4_error = max_error(run(calibrate), reference)
    for ivp_tol in _SIM_IVP_TOLS:
        ivp_error = max_error(run(calibrate, method="DOP853", rtol=ivp_tol, atol=ivp_tol), reference)
        if ivp_error <= rk4_error:
            break
    matched = ivp_error <= rk4_error
    start = time.perf_counter()
    run(first(sizes.n_solve_ivp), method="DOP853", rtol=ivp_tol, atol=ivp_tol)
    ivp_each_s = (time.perf_counter() - start) / sizes.n_solve_ivp

    start = time.perf_counter()
    for b in range(sizes.n_unbatched):
        run(system.take(np.array([b])))
    unbatched_each_s = (time.perf_counter() - start) / sizes.n_unbatched

    tracemalloc.start()
    run(system)
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    max_rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

    n = sizes.n_scenarios
    vs_ivp = ivp_each_s * n / batched_s
    vs_unbatched = unbatched_each_s * n / batched_s
    steps = int(round(sizes.t_end_s / DEFAULT_DT_S))
    system_mib = sum(getattr(system, f).nbytes for f in system.__dataclass_fields__) / 2**20
    table = Table(
        title=f"swing simulator: batched RK4, {n} random ieee39 faults, {sizes.t_end_s:g} s at dt = 1/1920 s",
        columns=["quantity", "value", "target", "met"],
    )
    n_lost = int(batched.lost_synchronism.sum())
    ivp_loop = f"{1e3 * ivp_each_s:.1f} ms/scenario (over {sizes.n_solve_ivp}); {ivp_each_s * n:.1f} s for {n}"
    unbatched_loop = (
        f"{1e3 * unbatched_each_s:.1f} ms/scenario (over {sizes.n_unbatched}); {unbatched_each_s * n:.1f} s for {n}"
    )
    rows = [
        ["scenarios", f"{n} (+{skipped} islanding draws skipped), {n_lost} lose sync"],
        ["steps per scenario", f"{steps} (outputs every {_SIM_RECORD_EVERY})"],
        ["setup: schedules + Kron reductions", f"{setup_s:.2f} s"],
        ["batched RK4 wall time", f"{batched_s:.2f} s ({1e3 * batched_s / steps:.3f} ms/step)"],
        ["batched RK4 throughput", f"{throughput:.0f} scenario-s per s"],
        [f"RK4 max error vs DOP853 tol {_SIM_REFERENCE_TOL:g}", f"{rk4_error:.1e} ({sizes.n_calibrate} scenarios)"],
        ["DOP853 at the same accuracy", f"rtol = atol = {ivp_tol:g}, max error {ivp_error:.1e}"],
        ["solve_ivp loop", ivp_loop],
        [
            "batched RK4 / solve_ivp loop", f"{vs_ivp:.1f}x",
            f">= {_SIM_TARGET_VS_SOLVE_IVP:g}x", yes(vs_ivp >= _SIM_TARGET_VS_SOLVE_IVP),
        ],
        ["unbatched RK4 loop", unbatched_loop],
        [
            "batched RK4 / unbatched RK4", f"{vs_unbatched:.1f}x",
            f">= {_SIM_TARGET_VS_UNBATCHED:g}x", yes(vs_unbatched >= _SIM_TARGET_VS_UNBATCHED),
        ],
        ["peak traced memory, batched run", f"{traced_peak / 2**20:.1f} MiB (system arrays {system_mib:.1f} MiB)"],
        ["process max RSS", f"{max_rss_mib:.0f} MiB"],
    ]
    table.rows.extend(row + [""] * (4 - len(row)) for row in rows)
    table.notes.append("ratios scale the per-scenario times of the subsets to the whole batch; all timed in this run")
    if not matched:
        table.notes.append(
            f"DOP853 at its tightest tolerance tried ({ivp_tol:g}) is still less accurate than RK4: "
            "the solve_ivp ratio is in its favour"
        )
    if vs_ivp < _SIM_TARGET_VS_SOLVE_IVP:
        table.notes.append(
            f"batched RK4 / solve_ivp misses {_SIM_TARGET_VS_SOLVE_IVP:g}x: {steps} fixed steps of "
            f"{1e6 * batched_s / steps / n:.2f} us per scenario (4 derivative evaluations, each one cos/sin "
            "(libm, no SIMD float64 trig below AVX-512) and one small BLAS call per scenario) against DOP853's "
            "adaptive steps at the matched tolerance; the step is what the published truths are integrated with"
        )
    if args.quick:
        table.notes.append("--quick: reduced sizes; the targets refer to the full run")
    return table
