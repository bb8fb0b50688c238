"""What every bench section shares: the command-line arguments, the result table and the timer."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class BenchArgs:
    """Command-line arguments (field docstrings are the ``--help`` text)."""

    only: tuple[str, ...] = ()
    """Sections to run (default: all registered ones)."""
    repeats: int = 20
    """Timed repeats per measurement (the median is reported)."""
    pf_cases: tuple[str, ...] = ("ieee118", "case300", "activsg2000")
    """Built-in cases timed by the power-flow section."""
    pf_tol: float = 1e-10
    """Mismatch tolerance (pu) given to both power-flow solvers."""
    json: Path | None = None
    """Also write the tables as JSON to this file (e.g. runs/bench.json)."""
    quick: bool = False
    """Shrink the sizes of the long sections (sim) for a fast smoke run."""
    scaling_plot: Path = Path("runs/bench/scaling.png")
    """Where the scaling section writes its log-log plot."""
    scaling_cases: tuple[str, ...] = ()
    """Cases of the scaling section (default: all of `_SCALING_CASES`, or the small two with --quick)."""


@dataclass
class Table:
    """A section's result: a title, column names and rows of plain values."""

    title: str
    columns: list[str]
    rows: list[list[object]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def median_time_s(func: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``func()`` over ``repeats`` calls, after one warm-up call (s)."""
    func()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


#: Repeats of `rk4_kernel_time_s` at most (one call integrates a whole batch for seconds).
RK4_KERNEL_MAX_REPEATS = 3


def rk4_kernel_time_s(system, dt_s: float, n_steps: int, steps_per_call: int, repeats: int) -> float:
    """Median time of ``n_steps`` compiled RK4 steps of every scenario of ``system`` (a
    `SwingSystem`, held in its first stage: no events), ``steps_per_call`` steps a call of
    `RK4Integrator.step` and nothing else: the arithmetic a batched RK4 run of these scenarios
    cannot shed (its four n x n complex products and 4 n sines and cosines a step), with no
    event steps, records or checks."""
    import dataclasses

    import numpy as np

    from psdse_gym.dynamics import RK4Integrator

    no_events = dataclasses.replace(system, t_switch_s=np.full_like(system.t_switch_s, np.inf))

    def run():
        integrator = RK4Integrator(no_events, dt_s)
        for _ in range(n_steps // steps_per_call):
            integrator.step(steps_per_call)

    return median_time_s(run, min(repeats, RK4_KERNEL_MAX_REPEATS))


def yes(flag: bool) -> str:
    """``yes`` or ``NO`` (a missed target stands out)."""
    return "yes" if flag else "NO"
