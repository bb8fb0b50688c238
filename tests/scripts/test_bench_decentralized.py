"""scripts/bench.py --only decentralized: runs on the small cases and reports what it promises."""

from __future__ import annotations


import pytest
from script_helpers import load_script, scripts_on_path



@pytest.fixture(scope="module")
def bench():
    with scripts_on_path():
        module = load_script("bench", "bench_script_decentralized")
        from benchmarks import decentralized

        yield module, decentralized


def test_decentralized_section_quick(bench):
    bench, section = bench
    args = bench.parse_args(["--only", "decentralized", "--quick", "--repeats", "3"])
    assert bench.SECTIONS["decentralized"] is section.bench_decentralized
    table = section.bench_decentralized(args)
    cases = [case for case, _ in section.SCALING_CASES[: section._QUICK.n_cases]]
    measured = [row for row in table.rows if not str(row[0]).startswith("growth")]
    expected = [(case, name) for case in cases for name in section._FILTERS] + [(cases[-1], section._CENTRALIZED)]
    assert [(row[0], row[3]) for row in measured] == expected
    assert all(row[4] > 0 and row[5] > 0 and row[6] >= 1 for row in measured)
    growth = [row for row in table.rows if row[0] == "growth"]
    assert [row[3] for row in growth] == list(section._FILTERS)
    assert all(row[4].startswith("n^") and row[5].startswith("n^") and row[6] == 2 for row in growth)
    notes = " ".join(table.notes)
    assert "per report =" in notes and "met (cpu): not run" in notes and "OPENBLAS_NUM_THREADS=" in notes
