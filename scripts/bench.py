"""Benchmarks of psdse-gym, one section per subsystem, selected by flag.

Usage::

    python scripts/bench.py                 # every section
    python scripts/bench.py --only pf       # just the power flow
    python scripts/bench.py --only pf --repeats 50 --json runs/bench.json

Each section is a function ``(BenchArgs) -> Table`` registered in `SECTIONS`; add a new
one (simulator, env, filters, ...) by writing the function and registering it under a
short name. Timings are medians over ``--repeats`` calls after one warm-up call, and any
reference the section compares against runs in the same process, so ratios are fair.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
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
    pf_cases: tuple[str, ...] = ("ieee118", "case300")
    """Built-in cases timed by the power-flow section."""
    pf_tol: float = 1e-10
    """Mismatch tolerance (pu) given to both power-flow solvers."""
    json: Path | None = None
    """Also write the tables as JSON to this file (e.g. runs/bench.json)."""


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


# ------------------------------------------------------------------ sections
def bench_power_flow(args: BenchArgs) -> Table:
    """`solve_power_flow` against PYPOWER's ``runpf`` (Newton-Raphson) on the same networks."""
    try:
        import pypower.api as pypower
    except ImportError:  # pypower is a dev extra
        raise SystemExit("the pf section needs PYPOWER: pip install -e '.[dev]'") from None

    from psdse_gym.cases import load_case
    from psdse_gym.grid import solve_power_flow

    # Built-in name -> PYPOWER case function holding the same network.
    pypower_name = {"ieee14": "case14", "ieee39": "case39", "ieee118": "case118", "case300": "case300"}
    options = pypower.ppoption(VERBOSE=0, OUT_ALL=0, PF_ALG=1, PF_TOL=args.pf_tol)
    table = Table(
        title=f"power flow (Newton-Raphson, tol {args.pf_tol:g} pu, median of {args.repeats})",
        columns=["case", "buses", "NR iters", "psdse_gym ms", "PYPOWER ms", "PYPOWER / psdse_gym"],
    )
    for name in args.pf_cases:
        if name not in pypower_name:
            raise SystemExit(f"no PYPOWER reference for case {name!r}; choose from {sorted(pypower_name)}")
        case = load_case(name)
        ppc = getattr(pypower, pypower_name[name])()
        ours = solve_power_flow(case, tol=args.pf_tol)
        _, success = pypower.runpf(ppc, options)
        if not success:
            raise SystemExit(f"PYPOWER did not converge on {name}")
        ours_s = median_time_s(lambda: solve_power_flow(case, tol=args.pf_tol), args.repeats)
        ref_s = median_time_s(lambda: pypower.runpf(ppc, options), args.repeats)
        table.rows.append(
            [name, case.n_bus, ours.iterations, 1e3 * ours_s, 1e3 * ref_s, ref_s / ours_s]
        )
    table.notes.append("ratio > 1: psdse_gym is faster; both time a full call (Ybus, checks, NR, outputs)")
    return table


#: Registered sections, in the order they run. Others add theirs here.
SECTIONS: dict[str, Callable[[BenchArgs], Table]] = {
    "pf": bench_power_flow,
}


# ------------------------------------------------------------------ output
def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1e4 else f"{value:.3g}"
    return str(value)


def print_table(table: Table) -> None:
    cells = [table.columns] + [[_format(v) for v in row] for row in table.rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(table.columns))]
    print(f"\n{table.title}")
    for i, row in enumerate(cells):
        print("  ".join(c.rjust(w) if i else c.ljust(w) for c, w in zip(row, widths)))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    for note in table.notes:
        print(f"  note: {note}")


def parse_args(argv: list[str] | None = None) -> BenchArgs:
    defaults = BenchArgs()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", choices=sorted(SECTIONS), default=[], help="sections to run (default: all)")
    parser.add_argument("--repeats", type=int, default=defaults.repeats, help="timed repeats per measurement")
    parser.add_argument("--pf-cases", nargs="+", default=list(defaults.pf_cases), help="cases for the pf section")
    parser.add_argument("--pf-tol", type=float, default=defaults.pf_tol, help="power-flow tolerance, pu")
    parser.add_argument("--json", type=Path, default=None, help="also write the tables as JSON here")
    ns = parser.parse_args(argv)
    if ns.repeats < 1:
        parser.error("--repeats must be at least 1")
    return BenchArgs(
        only=tuple(ns.only), repeats=ns.repeats, pf_cases=tuple(ns.pf_cases), pf_tol=ns.pf_tol, json=ns.json
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    selected = args.only or tuple(SECTIONS)
    print(f"python {platform.python_version()} on {platform.machine()} ({platform.processor() or platform.system()})")
    tables = []
    for name in selected:
        table = SECTIONS[name](args)
        print_table(table)
        tables.append(table)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([dataclasses.asdict(t) for t in tables], indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
