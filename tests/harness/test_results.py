"""Tests of `psdse_harness.results`: results.json and results.csv are saved and read as a pair."""

from __future__ import annotations

import pytest

from psdse_gym import atomic as atomic_module
from psdse_gym.atomic import AtomicSetError
from psdse_harness.results import EstimatorResult, EvaluationResult, read_saved


def _result(rmse: float) -> EvaluationResult:
    row = {"seed": 0, "rmse_delta_rad": rmse}
    ekf = EstimatorResult(
        name="ekf", rmse_delta_rad=rmse, rmse_delta_deg=rmse, rmse_omega_rad_s=rmse, rmse_by_phase={},
        nees_mean=1.0, nees_dof=6, nees_in_band_share=1.0, nees_band=(0.5, 2.0), divergence_rate=0.0,
        us_per_episode_step=1.0, us_per_batched_call=1.0, episodes=[row],
    )
    return EvaluationResult(
        env_id="psdse_gym/WSCC9-v1", env_kwargs={}, episodes=1, seed=0, estimators={"ekf": ekf},
        provenance={"git_commit": "abc", "psdse_gym_version": "0"},
    )


def test_a_saved_pair_reads_back(tmp_path):
    json_path, csv_path = _result(0.5).save(tmp_path / "run")
    data, csv_text = read_saved(tmp_path / "run")
    assert data["estimators"]["ekf"]["rmse_delta_rad"] == 0.5
    assert csv_text == csv_path.read_bytes().decode("utf-8") and "0.5" in csv_text
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "results.csv", "results.json", "results.manifest.json",
    ]


def test_a_save_cut_between_the_two_files_is_not_a_pair(tmp_path, monkeypatch):
    _result(0.5).save(tmp_path / "run")
    real_write = atomic_module.write_atomic

    def killed_before_the_csv(path, text):
        if str(path).endswith("results.csv"):
            raise KeyboardInterrupt  # the process dies between the two files
        real_write(path, text)

    monkeypatch.setattr(atomic_module, "write_atomic", killed_before_the_csv)
    with pytest.raises(KeyboardInterrupt):
        _result(0.25).save(tmp_path / "run")
    monkeypatch.undo()
    with pytest.raises(AtomicSetError, match="results.manifest.json is missing"):
        read_saved(tmp_path / "run")


def test_results_are_not_written_into_a_file(tmp_path):
    (tmp_path / "run").write_text("a file")
    with pytest.raises(AtomicSetError, match="it is a file, not a directory"):
        _result(0.5).save(tmp_path / "run")


def test_the_markdown_table_has_one_row_per_estimator_with_its_intervals():
    result = _result(0.5)
    ekf = result.estimators["ekf"]
    ekf.rmse_delta_deg_ci, ekf.rmse_omega_rad_s_ci = (0.25, 0.75), (0.125, 1.0)
    ekf.nll_mean, ekf.nll_mean_ci = -3.0, (-3.5, -2.5)
    header, rule, row = result.markdown().splitlines()
    assert header.count("|") == rule.count("|") == row.count("|") == 10
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells == [
        "WSCC9-v1", "ekf", "0.5000 [0.2500, 0.7500]", "0.50000 [0.12500, 1.00000]", "1 (6)", "100 %",
        "-3.00 [-3.50, -2.50]", "0 %", "1",
    ]
