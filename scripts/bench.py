"""Benchmarks of psdse-gym, one section per subsystem, selected by flag.

Usage::

    python scripts/bench.py                 # every section
    python scripts/bench.py --only pf       # just the power flow
    python scripts/bench.py --only pf --repeats 50 --json runs/bench.json
    python scripts/bench.py --scaling       # 9 to ~2000 buses; plot in runs/bench/scaling.png
    python scripts/bench.py --detailed      # detailed dynamics: NPCC faults vs ANDES, accuracy, f(x) cost
    python scripts/bench.py --only detailed-dse  # EKF (exact, averaged F), UKF reports on the 39-bus detailed model

Each section is a function ``(BenchArgs) -> Table`` in its own module of ``benchmarks/``,
registered in `SECTIONS`; add a new one by writing the module and registering it under a
short name. Timings are medians over ``--repeats`` calls after one warm-up call, and any
reference the section compares against runs in the same process, so ratios are fair.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
from collections.abc import Callable
from pathlib import Path

from benchmarks.common import BenchArgs, Table
from benchmarks.decentralized import bench_decentralized
from benchmarks.detailed import bench_detailed
from benchmarks.detailed_dse import bench_detailed_dse
from benchmarks.env import bench_env
from benchmarks.filters import bench_filters
from benchmarks.power_flow import bench_power_flow
from benchmarks.scaling import SCALING_CASES, bench_scaling
from benchmarks.simulator import bench_simulator
from psdse_gym.atomic import write_atomic

#: Registered sections, in the order they run. Others add theirs here.
SECTIONS: dict[str, Callable[[BenchArgs], Table]] = {
    "pf": bench_power_flow,
    "sim": bench_simulator,
    "env": bench_env,
    "filters": bench_filters,
    "scaling": bench_scaling,
    "decentralized": bench_decentralized,
    "detailed": bench_detailed,
    "detailed-dse": bench_detailed_dse,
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
    parser.add_argument(
        "--only", nargs="+", choices=sorted(SECTIONS), default=[], help="sections to run (default: all)"
    )
    parser.add_argument("--repeats", type=int, default=defaults.repeats, help="timed repeats per measurement")
    parser.add_argument("--pf-cases", nargs="+", default=list(defaults.pf_cases), help="cases for the pf section")
    parser.add_argument("--pf-tol", type=float, default=defaults.pf_tol, help="power-flow tolerance, pu")
    parser.add_argument("--json", type=Path, default=None, help="also write the tables as JSON here")
    parser.add_argument("--quick", action="store_true", help="reduced sizes for the long sections (sim)")
    parser.add_argument("--scaling", action="store_true", help="run the scaling section (same as --only scaling)")
    parser.add_argument("--detailed", action="store_true", help="run the detailed-dynamics section (--only detailed)")
    parser.add_argument("--scaling-plot", type=Path, default=defaults.scaling_plot, help="scaling section's plot")
    parser.add_argument(
        "--scaling-cases",
        nargs="+",
        default=[],
        choices=[case for case, _ in SCALING_CASES],
        help="cases of the scaling section (default: all; --quick: the two smallest)",
    )
    ns = parser.parse_args(argv)
    if ns.scaling and "scaling" not in ns.only:
        ns.only = [*ns.only, "scaling"]
    if ns.detailed and "detailed" not in ns.only:
        ns.only = [*ns.only, "detailed"]
    if ns.repeats < 1:
        parser.error("--repeats must be at least 1")
    if ns.json is not None and ns.json.is_dir():
        parser.error(f"--json {ns.json} is a directory; give a file name")
    return BenchArgs(
        only=tuple(ns.only),
        repeats=ns.repeats,
        pf_cases=tuple(ns.pf_cases),
        pf_tol=ns.pf_tol,
        json=ns.json,
        quick=ns.quick,
        scaling_plot=ns.scaling_plot,
        scaling_cases=tuple(ns.scaling_cases),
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
        write_atomic(args.json, json.dumps([dataclasses.asdict(t) for t in tables], indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
