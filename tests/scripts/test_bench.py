"""scripts/bench.py: the scaling section runs on the small cases and reports what it promises."""

from __future__ import annotations

import json
import os

import pytest
from script_helpers import load_script, scripts_on_path



@pytest.fixture(scope="module")
def bench():
    with scripts_on_path():
        module = load_script("bench", "bench_script")
        from benchmarks import scaling

        yield module, scaling


def test_scaling_quick_runs_on_the_small_cases(bench, tmp_path):
    bench, scaling = bench
    plot = tmp_path / "scaling.png"
    args = bench.parse_args(["--scaling", "--quick", "--repeats", "2", "--scaling-plot", str(plot)])
    assert args.only == ("scaling",)
    table = scaling.bench_scaling(args)
    quick_cases = [case for case, _ in scaling.SCALING_CASES[: scaling._SCALING_QUICK.n_cases]]
    measured = [row for row in table.rows if not str(row[0]).startswith("growth")]
    components = ["simulator (RK4 over one report)", *scaling._SCALING_ESTIMATORS]
    assert [(row[0], row[4]) for row in measured] == [(case, c) for case in quick_cases for c in components]
    assert all(row[5] > 0 and row[6] >= 0 and row[7] >= 1 for row in measured)
    growth = [row for row in table.rows if row[0] == "growth"]
    assert [row[4] for row in growth] == components
    assert all(row[5].startswith("n^") and row[5] != "n^nan" and row[7] == 2 for row in growth)  # two cases fitted
    notes = " ".join(table.notes)
    assert "OPENBLAS_NUM_THREADS=" in notes and "profile:" in notes and "met: not run" in notes
    assert "matmuls (one takes" in notes and "GFLOP/s" in notes  # the report in matmul-equivalents
    assert plot.stat().st_size > 0
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically: no temporary file left


def test_scaling_skips_ids_that_are_not_registered(bench, tmp_path, monkeypatch):
    bench, scaling = bench
    monkeypatch.setattr(
        scaling, "SCALING_CASES", (("wscc9", "psdse_gym/WSCC9-v1"), ("nowhere", "psdse_gym/Nowhere-v1"))
    )
    args = bench.parse_args(["--scaling", "--quick", "--repeats", "1", "--scaling-plot", str(tmp_path / "s.png")])
    table = scaling.bench_scaling(args)
    assert {row[0] for row in table.rows} == {"wscc9"}  # no growth fit from one case
    assert any("skipped nowhere: psdse_gym/Nowhere-v1 is not registered" in note for note in table.notes)


def test_json_output_is_written_atomically(bench, tmp_path, monkeypatch, capsys):
    bench, _ = bench
    from benchmarks.common import Table

    monkeypatch.setattr(bench, "SECTIONS", {"stub": lambda args: Table("stub", ["a"], [[1.0]])})
    path = tmp_path / "bench.json"
    assert bench.main(["--json", str(path)]) == 0
    assert json.loads(path.read_text(encoding="utf-8"))[0]["rows"] == [[1.0]]
    path.write_text("old", encoding="utf-8")

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space left"):
        bench.main(["--json", str(path)])
    assert path.read_text(encoding="utf-8") == "old"  # the old file is whole, no half-written one
    assert [p.name for p in tmp_path.iterdir()] == ["bench.json"]


#: The ratio rows of the hot-path sections that a floor row must follow (label prefixes).
FLOORED_ROWS = {
    "sim": ("batched RK4 / solve_ivp loop", "ANDES TDS / ours per scenario (our step"),
    "env": ("DSEVectorEnv / SyncVectorEnv, incl. reset",),
    "filters": ("native / filterpy",),
}


@pytest.mark.slow
@pytest.mark.parametrize("section", sorted(FLOORED_ROWS))
def test_the_hot_path_ratios_come_with_their_measured_floors(bench, section):
    # Each of these ratios has a target and, on the next row, the floor that bounds it: the time of
    # what no numpy reformulation removes, timed in the same run, and the ratio it would allow.
    bench, _ = bench
    table = bench.SECTIONS[section](bench.parse_args(["--only", section, "--quick", "--repeats", "1"]))
    labels = [str(row[0]) for row in table.rows]
    floored = [k for k, label in enumerate(labels) if label.startswith(FLOORED_ROWS[section])]
    assert any(str(table.rows[k][2]).startswith(">=") for k in floored)  # --quick's batch 8 has no target
    for k in floored:
        assert table.rows[k][2] == "" or table.rows[k][3] in ("yes", "NO")
        floor = table.rows[k + 1]
        assert str(floor[0]).startswith("floor:") and "at most" in floor[1], f"{labels[k]} has no floor after it"


@pytest.mark.slow
def test_the_detailed_dse_section_says_why_each_estimator_misses_the_budget(bench):
    # Every estimator at every batch has a row; a row over the 60-reports/s budget has its note.
    bench, _ = bench
    table = bench.SECTIONS["detailed-dse"](bench.parse_args(["--only", "detailed-dse", "--quick", "--repeats", "1"]))
    assert [(row[0], row[1]) for row in table.rows] == [
        (label, batch) for label in ("EKF", "EKF (averaged F)", "UKF") for batch in (1, 8)
    ]
    for label, batch, n_states, ms, per_episode, real_time in table.rows:
        assert n_states == 52 and 0.0 < per_episode <= ms
        missed = [note for note in table.notes if note.startswith(f"missed: {label} at batch {batch},")]
        assert (real_time == "NO") == bool(missed), (label, batch, real_time, missed)
