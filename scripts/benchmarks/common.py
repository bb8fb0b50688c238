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


#: The fewest repeats of `trigonometry_time_s` (one call is microseconds: a median of few is noise).
TRIGONOMETRY_MIN_REPEATS = 20


def trigonometry_time_s(angles_rad, repeats: int) -> float:
    """Median time of the cos and sin of ``angles_rad`` (any shape): what each derivative evaluation
    of the swing equations spends on trigonometry, the part of an RK4 step numpy cannot batch away
    (libm element by element, no SIMD float64 sine or cosine below AVX-512)."""
    import numpy as np

    return median_time_s(lambda: (np.cos(angles_rad), np.sin(angles_rad)), max(repeats, TRIGONOMETRY_MIN_REPEATS))


def yes(flag: bool) -> str:
    """``yes`` or ``NO`` (a missed target stands out)."""
    return "yes" if flag else "NO"
