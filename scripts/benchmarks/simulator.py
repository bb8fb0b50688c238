"""Bench section ``sim``: the batched RK4 simulator against a per-scenario `solve_ivp` loop and an
unbatched RK4 loop at matched accuracy, at the step the envs integrate their truth with."""

from __future__ import annotations

import time
from dataclasses import dataclass

from benchmarks.common import BenchArgs, Table, rk4_kernel_time_s, yes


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
#: DOP853 tolerances tried (loosest first) to match the RK4 error, and the tight reference's.
_SIM_IVP_TOLS = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)
_SIM_REFERENCE_TOL = 1e-13
_SIM_SEED = 39
_SIM_FAULT_WINDOW_S = (0.5, 1.5)
_SIM_CLEAR_CYCLES = (3.0, 6.0)
_SIM_TARGET_VS_SOLVE_IVP = 20.0
_SIM_TARGET_VS_UNBATCHED = 20.0
#: ANDES's TDS of one scenario at our step over our batched cost per scenario (setup included).
_SIM_TARGET_VS_ANDES = 2000.0
#: ANDES's fault reactance for the bolted faults of the sim section (its own default), pu.
_ANDES_FAULT_X_PU = 1e-4


def _random_ieee39_fault_systems(case, power_flow, n, rng):
    """``n`` one-scenario `SwingSystem`s: a bolted fault at a random load bus at a random time,
    cleared 3-6 cycles later by tripping a random adjacent line; draws whose trip would island
    part of the network are skipped. Returns the systems, the number skipped and each system's
    fault and trip (``bus``, ``line``, ``circuit``, ``t_fault``, ``t_clear``: what ANDES is given)."""
    import numpy as np

    from psdse_gym.cases import PQ
    from psdse_gym.dynamics import Scenario, prepare_scenario
    from psdse_gym.errors import ScenarioError

    buses, br = case.buses, case.branches
    load_bus = buses.bus_id[(buses.bus_type == PQ) & ((buses.pd_mw != 0) | (buses.qd_mvar != 0))]
    systems, trips, skipped = [], [], 0
    while len(systems) < n:
        bus = int(rng.choice(load_bus))
        rows = np.flatnonzero(((br.from_bus == bus) | (br.to_bus == bus)) & br.in_service)
        row = int(rng.choice(rows))
        other = int(br.to_bus[row] if br.from_bus[row] == bus else br.from_bus[row])
        t_fault_s = float(rng.uniform(*_SIM_FAULT_WINDOW_S))
        clear_after_s = float(rng.uniform(*_SIM_CLEAR_CYCLES)) / 60.0
        scenario = Scenario.fault_and_trip(bus, (bus, other), t_fault_s=t_fault_s, clear_after_s=clear_after_s)
        try:
            systems.append(prepare_scenario(case, scenario, power_flow)[0])
        except ScenarioError:
            skipped += 1
            continue
        trips.append(
            {"bus": bus, "line": [bus, other], "circuit": 0, "t_fault": t_fault_s, "t_clear": t_fault_s + clear_after_s}
        )
    return systems, skipped, trips


def _andes_rows(
    trip: dict, t_end_s: float, dt_s: float, ours_each_s: float, floor_each_s: float, notes: list[str]
) -> list[list[str]]:
    """ANDES's time-domain simulation of the first scenario against ours per scenario (setup included),
    and against our floor per scenario (the setup and the compiled RK4 steps alone).

    ANDES runs in a subprocess (it is GPL: never imported here) on the 39-bus system's PSS/E data
    (``ieee39_detailed``: round-rotor machines, exciters, governors; our rows integrate the classical
    model), at its default step and at ours; the fault is ANDES's default near-bolted 1e-4 pu.
    """
    from benchmarks.detailed import andes_installed, run_andes_tds

    from psdse_gym.cases.library import DATA_DIR

    if not andes_installed():
        notes.append("ANDES is not installed: no ANDES rows")
        return []
    rows = []
    for h in (None, dt_s):
        spec = {
            "raw": str(DATA_DIR / "ieee39_detailed.raw"), "dyr": str(DATA_DIR / "ieee39_detailed.dyr"),
            "xf": _ANDES_FAULT_X_PU, "t_end": t_end_s, "h": h, **trip,
        }
        try:
            andes = run_andes_tds(spec)
        except RuntimeError as failed:
            notes.append(str(failed))
            continue
        label = "its default step" if h is None else f"our step 1/{round(1 / h)} s"
        if abs(andes["t_final"] - t_end_s) > 1e-6:
            notes.append(f"ANDES ({label}) stopped at t = {andes['t_final']:.4g} s of {t_end_s:g} s: no row")
            continue
        ratio = andes["tds_s"] / ours_each_s
        rows.append([
            f"ANDES TDS, 39-bus PSS/E data, one {t_end_s:g}-s scenario, {label}",
            f"{andes['tds_s']:.2f} s (h = {andes['h']:.4g} s; +{andes['setup_s']:.1f} s load, setup, power flow)",
        ])
        target = _SIM_TARGET_VS_ANDES if h is not None else None
        rows.append([
            f"ANDES TDS / ours per scenario ({label})", f"{ratio:.0f}x",
            "" if target is None else f">= {target:g}x", "" if target is None else yes(ratio >= target),
        ])
        if target is not None:
            rows.append([
                "floor: our setup (Kron reductions) and the compiled RK4 steps alone",
                f"{1e3 * floor_each_s:.2f} ms per scenario; ANDES TDS / ours at most "
                f"{andes['tds_s'] / floor_each_s:.0f}x",
            ])
    return rows


def bench_simulator(args: BenchArgs) -> Table:
    """Batched RK4 over random ieee39 faults vs a per-scenario solve_ivp loop and unbatched RK4."""
    import resource
    import tracemalloc

    import numpy as np

    from psdse_gym.cases import load_case
    from psdse_gym.dynamics import simulate_system, stack_systems
    from psdse_gym.envs.config import EnvConfig
    from psdse_gym.grid import solve_power_flow

    sizes = _SIM_QUICK if args.quick else _SIM_FULL
    rng = np.random.default_rng(_SIM_SEED)
    case = load_case("ieee39")
    # The envs' truth step (their default sub-steps per 60 Hz report), recorded once a report.
    env_config = EnvConfig.build(case=case)
    dt_s, record_every = env_config.dt_s, env_config.substeps_per_report
    power_flow = solve_power_flow(case)
    start = time.perf_counter()
    systems, skipped, trips = _random_ieee39_fault_systems(case, power_flow, sizes.n_scenarios, rng)
    system = stack_systems(systems)
    setup_s = time.perf_counter() - start

    def run(sub, **options):
        return simulate_system(sub, sizes.t_end_s, dt_s, record_every=record_every, **options)

    def first(k):
        return system.take(np.arange(k))

    def max_error(traj, ref):
        return max(np.abs(traj.delta_rad - ref.delta_rad).max(), np.abs(traj.omega_rad_s - ref.omega_rad_s).max())

    run(system)  # warm-up: compiled code loaded, the batch's memory touched once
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
    steps = int(round(sizes.t_end_s / dt_s))
    # The floor of the batched run: the compiled RK4 steps alone, with no events, records or checks.
    floor_s = rk4_kernel_time_s(system, dt_s, steps, record_every, args.repeats)
    vs_ivp_floor = ivp_each_s * n / floor_s
    # The products' arithmetic in that floor (8 n^2 flops per n x n complex product, four a step).
    product_gflops = 4 * 8 * system.n_machines**2 * steps * n / floor_s / 1e9
    system_mib = sum(getattr(system, f).nbytes for f in system.__dataclass_fields__) / 2**20
    table = Table(
        title=(
            f"swing simulator: batched RK4, {n} random ieee39 faults, {sizes.t_end_s:g} s at the envs' step "
            f"dt = 1/{round(1 / dt_s)} s"
        ),
        columns=["quantity", "value", "target", "met"],
    )
    n_lost = int(batched.lost_synchronism.sum())
    ivp_loop = f"{1e3 * ivp_each_s:.1f} ms/scenario (over {sizes.n_solve_ivp}); {ivp_each_s * n:.1f} s for {n}"
    unbatched_loop = (
        f"{1e3 * unbatched_each_s:.1f} ms/scenario (over {sizes.n_unbatched}); {unbatched_each_s * n:.1f} s for {n}"
    )
    rows = [
        ["scenarios", f"{n} (+{skipped} islanding draws skipped), {n_lost} lose sync"],
        ["steps per scenario", f"{steps} (outputs every {record_every}: one per PMU report)"],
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
        [
            "floor: the compiled RK4 steps alone (no events, records, checks)",
            f"{floor_s:.2f} s ({1e6 * floor_s / steps:.0f} us a step; its n x n complex products at "
            f"{product_gflops:.1f} GFLOP/s); batched RK4 / solve_ivp at most {vs_ivp_floor:.1f}x",
        ],
        ["unbatched RK4 loop", unbatched_loop],
        [
            "batched RK4 / unbatched RK4", f"{vs_unbatched:.1f}x",
            f">= {_SIM_TARGET_VS_UNBATCHED:g}x", yes(vs_unbatched >= _SIM_TARGET_VS_UNBATCHED),
        ],
        [
            "floor: the same compiled steps alone, batched",
            f"batched RK4 / unbatched RK4 at most {unbatched_each_s * n / floor_s:.1f}x",
        ],
        ["peak traced memory, batched run", f"{traced_peak / 2**20:.1f} MiB (system arrays {system_mib:.1f} MiB)"],
        ["process max RSS", f"{max_rss_mib:.0f} MiB"],
    ]
    rows += _andes_rows(trips[0], sizes.t_end_s, dt_s, (setup_s + batched_s) / n, (setup_s + floor_s) / n, table.notes)
    table.rows.extend(row + [""] * (4 - len(row)) for row in rows)
    table.notes.append("ratios scale the per-scenario times of the subsets to the whole batch; all timed in this run")
    if not matched:
        table.notes.append(
            f"DOP853 at its tightest tolerance tried ({ivp_tol:g}) is still less accurate than RK4: "
            "the solve_ivp ratio is in its favour"
        )
    if vs_ivp < _SIM_TARGET_VS_SOLVE_IVP:
        reach = (
            "below the target even so: fixed RK4 steps at this accuracy do not reach it on this machine"
            if vs_ivp_floor < _SIM_TARGET_VS_SOLVE_IVP else "above the target: the rest of the step is what misses it"
        )
        table.notes.append(
            f"batched RK4 / solve_ivp misses {_SIM_TARGET_VS_SOLVE_IVP:g}x: {steps} fixed steps of "
            f"{1e6 * batched_s / steps / n:.2f} us per scenario against DOP853's adaptive steps at the matched "
            f"tolerance. The compiled steps alone (SIMD over scenarios, polynomial cos and sin) would allow "
            f"{vs_ivp_floor:.1f}x with events, records and checks free, {reach}; "
            "a larger step misses the truth's accuracy target (tests/dynamics/test_simulate.py)"
        )
    if vs_unbatched < _SIM_TARGET_VS_UNBATCHED:
        table.notes.append(
            f"batched RK4 / unbatched RK4 misses {_SIM_TARGET_VS_UNBATCHED:g}x: a scenario alone takes the "
            "kernel's scalar row-by-row loop (the same operations), the batch its SIMD loops over eight scenarios "
            "a lane set; batching buys those lanes and the integrator's per-call work, not the arithmetic"
        )
    if args.quick:
        table.notes.append("--quick: reduced sizes; the targets refer to the full run")
    return table
