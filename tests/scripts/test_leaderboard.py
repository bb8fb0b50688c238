"""The leaderboard script still produces every row (estimator) and column (task)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from psdse_harness import provenance as provenance_module
from psdse_harness.estimators import ESTIMATORS
from psdse_gym.envs.tasks import TASKS
from script_helpers import load_script

#: Episode length of the full board (s, as the CLI takes it): a whole number of reports at
#: every task's rate (6 at LowRate's 30/s, 12 at 60/s); the board's shape does not need more.
BOARD_EPISODE_S = "0.2"


@pytest.fixture(scope="module")
def leaderboard():
    return load_script("leaderboard")


#: The board of two estimators in the default suite; of every default estimator (the particle
#: filters among them cost seconds a task) in the slow set.
BOARD_ESTIMATORS = [
    pytest.param(("ekf", "ukf"), id="two-estimators"),
    pytest.param(None, id="every-default-estimator", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("chosen", BOARD_ESTIMATORS)
def test_every_estimator_and_task_is_on_the_board(leaderboard, tmp_path, chosen):
    estimators = list(leaderboard.DEFAULT_ESTIMATORS if chosen is None else chosen)
    argv = ["--systems", "WSCC9", "--episodes", "1", "--episode-length-s", BOARD_EPISODE_S, "--out-dir", str(tmp_path)]
    if chosen is not None:
        argv += ["--estimators", *chosen]
    assert leaderboard.main(argv) == 0
    markdown = (tmp_path / "leaderboard.md").read_text(encoding="utf-8")
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| estimator |"))
    header = lines[start]
    assert [c.strip() for c in header.strip("|").split("|")][1:] == [f"WSCC9-{t}" for t in TASKS]
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    rows = [line.split("|")[1].strip() for line in lines[start + 2 : end]]
    assert rows == estimators
    titles = [line for line in lines if line.startswith("## ")]
    assert len(titles) == len(leaderboard.TABLES) and lines.count(header) == len(leaderboard.TABLES)  # one per metric
    with (tmp_path / "leaderboard.csv").open(encoding="utf-8") as handle:
        records = list(csv.DictReader(handle))
    assert {(r["task"], r["estimator"]) for r in records} == {
        (TASKS[t].env_id("WSCC9"), e) for t in TASKS for e in estimators
    }
    assert (tmp_path / "leaderboard.png").read_bytes()[:4] == b"\x89PNG"
    assert f"]({leaderboard.PLOT_NAME})" in markdown  # the markdown shows the plot beside it
    assert "commit" in markdown and "numpy" in markdown  # versions that made it
    assert "## Gaussian NLL per report" in markdown
    # Every estimator on the board reports a covariance: no NaN in its NEES or NLL cells.
    for r in records:
        assert math.isfinite(float(r["nees_in_band_pct"])) and math.isfinite(float(r["nll"])), r


def read_csv(path: Path) -> dict[str, dict[str, str]]:
    with path.open(encoding="utf-8") as handle:
        return {r["estimator"]: {k: v for k, v in r.items() if k != "us_per_step"} for r in csv.DictReader(handle)}


def test_a_sweep_resumes_gives_the_plain_numbers_and_marks_failed_cells(leaderboard, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+pinned")  # files may change under the suite
    monkeypatch.setitem(ESTIMATORS, "broken", ("baselines.ekf:NoSuchFilter", {}))
    common = ["--systems", "WSCC9", "--tasks", next(iter(TASKS)), "--episodes", "2", "--batch-size", "1",
              "--episode-length-s", "0.5"]
    assert leaderboard.main([*common, "--estimators", "ekf", "--out-dir", str(tmp_path / "plain")]) == 0
    assert not (tmp_path / "plain" / "units").exists()
    swept = [*common, "--estimators", "ekf", "broken", "--out-dir", str(tmp_path / "swept"), "--retries", "0",
             "--chunk-episodes", "2"]
    assert leaderboard.main(swept) == 1
    err = capsys.readouterr().err
    assert "FAILED WSCC9-" in err and "__broken__" in err and "no attribute 'NoSuchFilter'" in err
    markdown = (tmp_path / "swept" / "leaderboard.md").read_text(encoding="utf-8")
    assert next(line for line in markdown.splitlines() if line.startswith("| broken |")) == "| broken | failed |"
    assert read_csv(tmp_path / "swept" / "leaderboard.csv") == read_csv(tmp_path / "plain" / "leaderboard.csv")
    (unit,) = (tmp_path / "swept" / "units").glob("*__ekf__*.npz")
    stamp = unit.stat().st_mtime_ns
    assert leaderboard.main(swept) == 1  # the ekf unit resumed, the broken one tried again
    assert unit.stat().st_mtime_ns == stamp
    assert read_csv(tmp_path / "swept" / "leaderboard.csv") == read_csv(tmp_path / "plain" / "leaderboard.csv")


def synthetic_board(leaderboard) -> dict:
    """Two tasks, three estimators: one unscored (no checkpoint), one failed on the second task."""
    rng = np.random.default_rng(11)
    board = {}
    for task in ("psdse_gym/WSCC9-Clean-v1", "psdse_gym/WSCC9-BadData-v1"):
        row = {}
        for est in ("ekf", "ukf"):
            c = {}
            for key, _ in leaderboard.PLOT_METRICS:
                value = float(rng.uniform(1e-3, 1.0))
                c.update({key: value, f"{key}_lo": value * 0.8, f"{key}_hi": value * 1.3})
            row[est] = c
        row["learned"] = None
        board[task] = row
    board["psdse_gym/WSCC9-BadData-v1"]["ukf"] = leaderboard.FAILED
    return board


def test_the_plot_has_a_log_panel_per_metric_with_the_intervals_as_bars(leaderboard, tmp_path):
    from matplotlib.collections import LineCollection

    board = synthetic_board(leaderboard)
    fig = leaderboard.plot_board(board)
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == [label for _, label in leaderboard.PLOT_METRICS]
    tasks = list(board)
    assert [t.get_text() for t in axes[-1].get_xticklabels()] == [t.split("/")[-1].removesuffix("-v1") for t in tasks]
    for ax, (key, _) in zip(axes, leaderboard.PLOT_METRICS):
        assert ax.get_yscale() == "log"
        containers = {c.get_label(): c for c in ax.containers}
        assert set(containers) == {"ekf", "ukf"}  # one marker series per scored estimator
        for est, container in containers.items():
            scored = [t for t in tasks if isinstance(board[t][est], dict)]
            marker, _, (bars,) = container.lines
            np.testing.assert_allclose(marker.get_ydata(), [board[t][est][key] for t in scored], rtol=1e-12)
            assert isinstance(bars, LineCollection)
            spans = [(seg[:, 1].min(), seg[:, 1].max()) for seg in bars.get_segments()]
            intervals = [(board[t][est][f"{key}_lo"], board[t][est][f"{key}_hi"]) for t in scored]
            np.testing.assert_allclose(spans, intervals, rtol=1e-12)
            assert np.all(np.abs(marker.get_xdata() - [tasks.index(t) for t in scored]) < 0.5)  # inside its task
    assert len({m.get_marker() for m in (c.lines[0] for c in axes[0].containers)}) == 2  # a marker per estimator
    leaderboard.plot(board, tmp_path / "board.png")
    assert (tmp_path / "board.png").read_bytes()[:4] == b"\x89PNG"


def test_the_detailed_board_runs_the_ekf_ui_on_the_unknown_input_model_only(leaderboard, tmp_path):
    argv = ["--detailed", "--systems", "Kundur", "--tasks", "Clean", "--estimator-models", "exact", "unknown-input",
            "--estimators", "ekf", "ekf-ui", "--frequency", "--episodes", "1", "--episode-length-s", BOARD_EPISODE_S,
            "--out-dir", str(tmp_path)]
    assert leaderboard.main(argv) == 0
    with (tmp_path / "leaderboard.csv").open(encoding="utf-8") as handle:
        cells = {(r["task"], r["estimator"]) for r in csv.DictReader(handle)}
    env_id = TASKS["Clean"].env_id("Kundur")
    assert cells == {(f"{env_id} [exact, frequency]", "ekf"), (f"{env_id} [unknown-input, frequency]", "ekf"),
                     (f"{env_id} [unknown-input, frequency]", "ekf-ui")}  # apart from the columns without them
    assert "--frequency" in (tmp_path / "leaderboard.md").read_text(encoding="utf-8")  # the command that made it
    with pytest.raises(SystemExit, match="--frequency needs --detailed"):
        leaderboard.main(["--systems", "WSCC9", "--frequency", "--out-dir", str(tmp_path / "classical")])


def test_the_imm_runs_on_the_tasks_without_stage_telemetry_only(leaderboard, tmp_path):
    argv = ["--systems", "WSCC9", "--tasks", "Clean", "UnknownSwitching", "--estimators", "ekf", "imm",
            "--episodes", "1", "--episode-length-s", BOARD_EPISODE_S, "--out-dir", str(tmp_path)]
    assert leaderboard.main(argv) == 0
    with (tmp_path / "leaderboard.csv").open(encoding="utf-8") as handle:
        cells = {(r["task"], r["estimator"]) for r in csv.DictReader(handle)}
    assert cells == {(TASKS["Clean"].env_id("WSCC9"), "ekf"), (TASKS["UnknownSwitching"].env_id("WSCC9"), "ekf"),
                     (TASKS["UnknownSwitching"].env_id("WSCC9"), "imm")}


def _detailed_cell(delta_deg: float) -> dict[str, float]:
    keys = ("delta_rmse_deg", "omega_rmse_rad_s", "nll")
    cell = {f"{k}{end}": delta_deg * scale for k in keys for end, scale in (("", 1.0), ("_lo", 0.9), ("_hi", 1.1))}
    return {**cell, "nees_in_band_pct": 50.0, "diverged_pct": 0.0, "us_per_step": 10.0}


def _write_part(leaderboard, page_dir: Path, index: int, board: dict) -> None:
    (page_dir / f"leaderboard-{index}.csv").write_text(leaderboard.to_csv(board), encoding="utf-8")


def test_summarize_writes_every_cell_of_a_pages_parts_once(leaderboard, tmp_path):
    clean, sparse = TASKS["Clean"].env_id("Kundur"), TASKS["Sparse"].env_id("Kundur")
    _write_part(leaderboard, tmp_path, 0, {
        f"{sparse} [exact]": {"ekf": _detailed_cell(0.2), "ukf": _detailed_cell(0.1)},
        f"{clean} [classical]": {"ekf": {**_detailed_cell(0.3), "delta_rmse_deg": math.nan}},
    })
    _write_part(leaderboard, tmp_path, 1, {  # overlaps part 0 in one cell, equal there but for the time
        f"{sparse} [exact]": {"ukf": {**_detailed_cell(0.1), "us_per_step": 99.0}, "ekf-ui": _detailed_cell(0.5)},
        f"{clean} [unknown-input, frequency]": {"ekf": _detailed_cell(0.4)},
    })
    page = tmp_path / "leaderboard.md"
    page.write_text("# A board\n\nProvenance: two runs.\n\nMade by `part 0`\n\n## δ\n", encoding="utf-8")
    assert leaderboard.main(["--summarize", str(tmp_path)]) == 0
    text = page.read_text(encoding="utf-8")
    assert text.index("Provenance") < text.index(leaderboard.SUMMARY_BEGIN) < text.index(leaderboard.SUMMARY_END)
    assert text.index(leaderboard.SUMMARY_END) < text.index("Made by `part 0`")
    block = text[text.index(leaderboard.SUMMARY_BEGIN):text.index(leaderboard.SUMMARY_END)]
    delta = block.split("### ")[1].splitlines()
    assert delta[2] == "| task [estimator model] | ekf | ukf | ekf-ui | parts |"
    # Rows in task order (Clean before Sparse), models in their order; a dash where nothing ran.
    assert [line.split(" | ")[0] for line in delta[4:] if line] == [
        "| Kundur-Clean [classical]", "| Kundur-Clean [unknown-input, frequency]", "| Kundur-Sparse [exact]"]
    assert delta[4] == "| Kundur-Clean [classical] | not scored | — | — | 0 |"
    assert delta[6] == ("| Kundur-Sparse [exact] | 0.200 [0.180, 0.220] | **0.100 [0.090, 0.110]** | "
                        "0.500 [0.450, 0.550] | 0, 1 |")
    timing = block.split("### ")[-1]
    assert "| 10 | 10 | 10 |" in timing  # the first part's time of a cell both hold
    assert leaderboard.main(["--summarize", str(tmp_path)]) == 0
    assert page.read_text(encoding="utf-8") == text  # in place: the marked tables replaced, nothing added


def test_summarize_refuses_parts_that_disagree_where_they_overlap(leaderboard, tmp_path):
    column = f"{TASKS['Clean'].env_id('Kundur')} [exact]"
    _write_part(leaderboard, tmp_path, 0, {column: {"ekf": _detailed_cell(0.2)}})
    _write_part(leaderboard, tmp_path, 3, {column: {"ekf": _detailed_cell(0.2 + 1e-9)}})
    (tmp_path / "leaderboard.md").write_text("# A board\n\nMade by `part 0`\n", encoding="utf-8")
    with pytest.raises(SystemExit, match=r"ekf on .*Kundur-Clean-v1 \[exact\] differs between parts 0 and 3"):
        leaderboard.main(["--summarize", str(tmp_path)])
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "leaderboard.md").write_text("# A board\n", encoding="utf-8")
    with pytest.raises(SystemExit, match="no part CSV files"):
        leaderboard.main(["--summarize", str(empty)])
