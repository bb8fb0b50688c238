"""Bench section ``detailed``: random NPCC faults through the batched detailed simulator against
ANDES (one scenario, at its default step and at ours), the RK4 and trapezoidal accuracy against
a tight solve_ivp reference, and one report's derivative evaluations on the 39-bus detailed case."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from benchmarks.common import BenchArgs, Table, median_time_s, yes


@dataclass(frozen=True)
class _DetailedSizes:
    """Sizes of the detailed section."""

    n_scenarios: int
    t_end_s: float
    accuracy_t_end_s: float
    rk4_steps_inv_s: tuple[int, ...]
    trapezoid_steps_inv_s: tuple[int, ...]


_DETAILED_FULL = _DetailedSizes(256, 10.0, 5.0, (60, 120, 240, 480, 1920), (30, 120, 480))
_DETAILED_QUICK = _DetailedSizes(16, 2.0, 2.0, (120, 480), (30, 120))
_DETAILED_SEED = 15
#: The NPCC batch's RK4 step: at 1/120 s RK4's error on the accuracy rows is orders of magnitude
#: below the trapezoidal rule's at ANDES's default step (compare the rows in the same table).
_DETAILED_DT_S = 1.0 / 120.0
#: Fault through this reactance (pu, system base), cleared 3-6 cycles later by a line trip.
_DETAILED_FAULT_X_PU = 0.01
_DETAILED_TARGET_VS_ANDES = 100.0
#: One PMU report at 60 reports/s and the finest env sub-step: 32 RK4 steps, 4 evaluations each.
_REPORT_EVALUATIONS = 4 * 32

_ANDES_RUNNER = r"""
import json, sys, time
import andes
andes.config_logger(stream_level=50)
spec = json.loads(sys.argv[1])
t0 = time.perf_counter()
ss = andes.load(spec["raw"], addfile=spec["dyr"], setup=False, no_output=True, default_config=True)
ss.add("Fault", dict(bus=spec["bus"], tf=spec["t_fault"], tc=spec["t_clear"], xf=spec["xf"], rf=0.0))
lines = [i for i, (a, b) in enumerate(zip(ss.Line.bus1.v, ss.Line.bus2.v)) if {a, b} == set(spec["line"])]
ss.add("Toggle", dict(model="Line", dev=ss.Line.idx.v[lines[spec["circuit"]]], t=spec["t_clear"]))
ss.setup()
ss.PFlow.config.tol = 1e-12
ss.PFlow.run()
t1 = time.perf_counter()
ss.TDS.config.tf = spec["t_end"]
ss.TDS.config.no_tqdm = 1
if spec["h"]:
    ss.TDS.config.tstep = spec["h"]
    ss.TDS.config.fixt = 1
    ss.TDS.config.shrinkt = 0
ss.TDS.run()
t2 = time.perf_counter()
print(json.dumps({"setup_s": t1 - t0, "tds_s": t2 - t1, "h": ss.TDS.config.tstep, "t_final": float(ss.dae.t)}))
"""


def andes_installed() -> bool:
    """Whether ANDES can be run (it is found, not imported: GPL, run in a subprocess only)."""
    import importlib.util

    return importlib.util.find_spec("andes") is not None


def run_andes_tds(spec: dict) -> dict:
    """One ANDES time-domain simulation in a subprocess (`_ANDES_RUNNER`, given ``spec`` as JSON):
    its printed result (``tds_s``, ``setup_s``, ``h``, ``t_final``, ...). Raises RuntimeError with
    the last line of its stderr when it fails."""
    import json
    import subprocess

    done = subprocess.run([sys.executable, "-c", _ANDES_RUNNER, json.dumps(spec)], capture_output=True, text=True,
                          check=False)
    if done.returncode:
        raise RuntimeError(f"ANDES run failed: {done.stderr.strip().splitlines()[-1:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _random_detailed_faults(case, power_flow, n, rng):
    """``n`` scenarios: a fault through `_DETAILED_FAULT_X_PU` at a random bus at a random time in
    0.5-1.5 s, cleared 3-6 cycles later by tripping a random line at that bus (islanding draws and
    unstable ones are skipped by the caller). Returns the scenarios and the trip's circuit data."""
    import numpy as np

    from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, Scenario
    from psdse_gym.dynamics.stages import check_not_islanded, find_branch
    from psdse_gym.errors import ScenarioError

    br = case.branches
    out, skipped = [], 0
    while len(out) < n:
        bus = int(rng.choice(case.buses.bus_id))
        rows = np.flatnonzero(((br.from_bus == bus) | (br.to_bus == bus)) & br.in_service)
        if not rows.size:
            continue
        row = int(rng.choice(rows))
        other = int(br.to_bus[row] if br.from_bus[row] == bus else br.from_bus[row])
        between = np.flatnonzero((((br.from_bus == bus) & (br.to_bus == other)) |
                                  ((br.from_bus == other) & (br.to_bus == bus))) & br.in_service)
        circuit = int(np.flatnonzero(between == row)[0])
        t_fault = float(rng.uniform(0.5, 1.5))
        t_clear = t_fault + float(rng.uniform(3.0, 6.0)) / 60.0
        try:
            in_service = br.in_service.copy()
            in_service[find_branch(case, bus, other, circuit, in_service)] = False
            check_not_islanded(case, in_service, "bench trip")
        except ScenarioError:
            skipped += 1
            continue
        scenario = Scenario((BusFault(bus, t_fault, 1j * _DETAILED_FAULT_X_PU), FaultClear(t_clear),
                             LineTrip(bus, other, t_clear, circuit)))
        trip = {"bus": bus, "line": [bus, other], "circuit": circuit, "t_fault": t_fault, "t_clear": t_clear}
        out.append((scenario, trip))
    return out, skipped


def _trapezoid(system, h_s: float, t_end_s: float):
    """Implicit trapezoidal rule (PSS/E's and ANDES's method) on one episode, for the accuracy
    table: Newton with a finite-difference Jacobian, refreshed at every stage change and whenever
    a step needs more than a few iterations; steps land on every event (the bench's events are on
    the grid), and non-windup states are projected after each step as in the RK4 integrator.
    States every step, ``(n_steps + 1, N)``."""
    import numpy as np
    from scipy.linalg import lu_factor, lu_solve

    x = system.x0[0].copy()
    n = x.size
    out = [x.copy()]
    stage, lu = None, None

    def jacobian(f, z):
        f0 = f(z)
        eps = 1e-7
        return np.stack([(f(z + eps * e) - f0) / eps for e in np.eye(n)], axis=1)

    for k in range(round(t_end_s / h_s)):
        s_now = int(system.stage_at(k * h_s + 0.5 * h_s)[0])
        factors = system.network.stage_factors(np.array([s_now]))

        def f(z, factors=factors):
            return system.derivative(z[None], factors)[0]

        if s_now != stage:
            stage, lu = s_now, lu_factor(np.eye(n) - 0.5 * h_s * jacobian(f, x))
        fx = f(x)
        y = x + h_s * fx
        for iteration in range(30):
            dy = lu_solve(lu, -(y - x - 0.5 * h_s * (fx + f(y))))
            y = y + dy
            if np.abs(dy).max() < 1e-11:
                break
            if iteration == 4:
                lu = lu_factor(np.eye(n) - 0.5 * h_s * jacobian(f, y))
        x = system.project(y[None], factors)[0] if system.projects else y
        out.append(x.copy())
    return np.array(out)


def bench_detailed(args: BenchArgs) -> Table:
    """Detailed dynamics: batched NPCC faults vs ANDES, RK4 vs trapezoidal accuracy, derivative cost."""
    import numpy as np

    from psdse_gym.cases import load_case
    from psdse_gym.cases.library import andes_case_files
    from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, Scenario
    from psdse_gym.dynamics.detailed.integrate import CHUNK_EPISODES, run_rk4, run_solve_ivp
    from psdse_gym.dynamics.detailed.system import build_detailed_system
    from psdse_gym.grid import solve_power_flow

    sizes = _DETAILED_QUICK if args.quick else _DETAILED_FULL
    table = Table(
        title=f"detailed dynamics: {sizes.n_scenarios} random NPCC faults, {sizes.t_end_s:g} s; accuracy; f(x) cost",
        columns=["quantity", "value", "target", "met"],
    )

    def row(*cells):
        table.rows.append(list(cells) + [""] * (4 - len(cells)))

    # --- integrator accuracy (Kundur, fault through 0.01 pu at 1 s, line 8-9 tripped at 1.1 s)
    kundur = load_case("kundur")
    scenario = Scenario((BusFault(8, 1.0, 0.01j), FaultClear(1.1), LineTrip(8, 9, 1.1, 0)))
    k_system = build_detailed_system(kundur, [scenario])
    t_acc = sizes.accuracy_t_end_s
    t_rec = np.arange(round(t_acc * 30) + 1) / 30.0
    start = time.perf_counter()
    reference = run_solve_ivp(k_system, t_rec, "DOP853", 1e-10, 1e-10)[0]
    ivp_s = time.perf_counter() - start
    angle, speed = k_system.layout.angle_index, k_system.layout.speed_index

    def errors(x):
        rel = (x[:, angle] - x[:, angle[:1]]) - (reference[:, angle] - reference[:, angle[:1]])
        return np.abs(rel).max(), np.abs(x[:, speed] - reference[:, speed]).max(), np.abs(x - reference).max()

    row(f"reference: DOP853 rtol = atol = 1e-10, Kundur fault, {t_acc:g} s", f"{ivp_s:.1f} s")
    for inv in sizes.rk4_steps_inv_s:
        start = time.perf_counter()
        x = run_rk4(k_system, 1.0 / inv, round(t_acc * inv), inv // 30)[0]
        elapsed = time.perf_counter() - start
        a, w, anything = errors(x)
        row(f"RK4 dt = 1/{inv} s: max error angle / speed / any state", f"{a:.1e} rad / {w:.1e} pu / {anything:.1e}",
            f"{elapsed:.1f} s")
    for inv in sizes.trapezoid_steps_inv_s:
        start = time.perf_counter()
        x = _trapezoid(k_system, 1.0 / inv, t_acc)[:: inv // 30]
        elapsed = time.perf_counter() - start
        a, w, anything = errors(x)
        row(f"trapezoidal h = 1/{inv} s: max error angle / speed / any state",
            f"{a:.1e} rad / {w:.1e} pu / {anything:.1e}", f"{elapsed:.1f} s")

    # --- derivative evaluations of one report, 39-bus detailed system
    ieee39 = load_case("ieee39_detailed")
    for batch in (1, 256):
        system = build_detailed_system(ieee39, [Scenario()] * batch)
        factors = system.network.stage_factors(np.zeros(batch, dtype=np.int64))
        x0 = system.x0

        def report(system=system, factors=factors, x0=x0):
            for _ in range(_REPORT_EVALUATIONS):
                system.derivative(x0, factors)

        each = median_time_s(report, max(1, args.repeats // 10))
        row(f"ieee39_detailed: one report's {_REPORT_EVALUATIONS} f(x) evaluations, batch {batch}",
            f"{1e3 * each:.1f} ms ({1e6 * each / _REPORT_EVALUATIONS / batch:.1f} us per f(x) per episode)")

    # --- NPCC: batched faults vs ANDES
    files = andes_case_files("npcc")
    if files is None or not andes_installed():
        table.notes.append("ANDES is not installed: no NPCC data and no ANDES timing")
        return table
    raw, dyr = files
    npcc = load_case(raw, dyr=dyr)
    power_flow = solve_power_flow(npcc)
    rng = np.random.default_rng(_DETAILED_SEED)
    drawn, skipped = _random_detailed_faults(npcc, power_flow, sizes.n_scenarios, rng)
    steps = round(sizes.t_end_s / _DETAILED_DT_S)
    start = time.perf_counter()
    system = build_detailed_system(npcc, [s for s, _ in drawn], power_flow)
    setup_s = time.perf_counter() - start
    start = time.perf_counter()
    x = run_rk4(system, _DETAILED_DT_S, steps, 2)
    run_s = time.perf_counter() - start
    ours_each_s = (setup_s + run_s) / sizes.n_scenarios
    rel = x[..., system.layout.angle_index] - x[..., system.layout.angle_index[:1]]
    row("scenarios", f"{sizes.n_scenarios} (+{skipped} islanding draws skipped); "
        f"{int((np.abs(rel).max(axis=(1, 2)) > np.pi).sum())} with a relative angle beyond pi")
    row("ours: setup (records, init, stages, network)", f"{setup_s:.2f} s")
    row(f"ours: batched RK4, dt = 1/{round(1 / _DETAILED_DT_S)} s, chunks of {CHUNK_EPISODES}",
        f"{run_s:.1f} s ({1e3 * run_s / steps:.2f} ms/step for the batch)")
    row("ours: per scenario", f"{1e3 * ours_each_s:.1f} ms")
    first = drawn[0][1]
    for h in (None, _DETAILED_DT_S):
        spec = {"raw": str(raw), "dyr": str(dyr), "xf": _DETAILED_FAULT_X_PU, "t_end": sizes.t_end_s, "h": h, **first}
        try:
            andes = run_andes_tds(spec)
        except RuntimeError as failed:
            table.notes.append(str(failed))
            continue
        ratio = andes["tds_s"] / ours_each_s
        label = "its default step" if h is None else f"h = 1/{round(1 / h)} s"
        row(f"ANDES, one scenario, {label} (h = {andes['h']:.4g} s): TDS time (+ load/setup/PF)",
            f"{andes['tds_s']:.1f} s (+{andes['setup_s']:.1f} s)")
        row(f"ANDES TDS / ours per scenario ({label})", f"{ratio:.0f}x", f">= {_DETAILED_TARGET_VS_ANDES:g}x",
            yes(ratio >= _DETAILED_TARGET_VS_ANDES))
        if h is None and ratio < _DETAILED_TARGET_VS_ANDES:
            table.notes.append(
                f"target missed: ANDES at its default step ({andes['h']:.4g} s) takes "
                f"{_DETAILED_DT_S and andes['h'] / _DETAILED_DT_S:.0f}x fewer steps than our RK4 (its error there: the "
                "trapezoidal h = 1/30 s row); our cost is numpy's per-call overhead and memory traffic per f(x)"
            )
    table.notes.append("all times in this run, on this machine; OPENBLAS_NUM_THREADS as set in the environment")
    if args.quick:
        table.notes.append("--quick: reduced sizes; the target refers to the full run")
    return table

