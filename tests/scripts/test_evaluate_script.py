"""The evaluate script: the plain run as before, and the sweep options (run directory,
resume, failures listed with exit status 1) giving the plain run's numbers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from psdse_harness import provenance as provenance_module
from psdse_harness.estimators import ESTIMATORS
from user_estimators import HOLD_PRIOR_SOURCE
from script_helpers import load_script

COMMON = ["--env", "psdse_gym/WSCC9-Paper-v1", "--episodes", "2", "--batch-size", "1", "--seed", "4",
          "--env-kwargs", '{"episode_length_s": 0.5}']
TIMING_KEYS = ("us_per_episode_step", "us_per_batched_call")


@pytest.fixture(autouse=True)
def pinned_code_version(monkeypatch):
    """The real code version digests the package files, which may be edited while the suite runs."""
    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+pinned")


@pytest.fixture(scope="module")
def script():
    return load_script("evaluate")


def numbers(json_path: Path) -> dict:
    data = json.loads(json_path.read_text(encoding="utf-8"))
    return {name: {k: v for k, v in r.items() if k not in TIMING_KEYS} for name, r in data["estimators"].items()}


def test_a_run_directory_resumes_and_gives_the_plain_numbers(script, tmp_path, capsys):
    assert script.main([*COMMON, "--estimators", "ekf", "--out-dir", str(tmp_path / "plain"), "--name", "r"]) == 0
    plain_out = capsys.readouterr().out
    assert "ekf" in plain_out and not (tmp_path / "plain" / "r" / "units").exists()  # the plain run writes no units
    swept = [*COMMON, "--estimators", "ekf", "--out-dir", str(tmp_path / "swept"), "--name", "r"]
    assert script.main([*swept, "--run-dir", str(tmp_path / "units-here")]) == 0
    units = sorted((tmp_path / "units-here" / "units").glob("*.npz"))
    assert len(units) == 2
    stamps = [u.stat().st_mtime_ns for u in units]
    assert numbers(tmp_path / "swept" / "r" / "results.json") == numbers(tmp_path / "plain" / "r" / "results.json")
    assert script.main([*swept, "--run-dir", str(tmp_path / "units-here")]) == 0  # everything resumed
    assert [u.stat().st_mtime_ns for u in units] == stamps
    assert numbers(tmp_path / "swept" / "r" / "results.json") == numbers(tmp_path / "plain" / "r" / "results.json")


def _broken_while_running(monkeypatch):
    """Register ``broken``: a UKF that builds (so the script's check before the run passes)
    and fails at its first estimate, as an estimator with a bug would."""
    from baselines.ukf import UKF

    class BrokenUKF(UKF):
        def estimate(self, obs):
            raise AttributeError("injected failure while running")

    monkeypatch.setattr(sys.modules["baselines.ukf"], "BrokenUKF", BrokenUKF, raising=False)
    monkeypatch.setitem(ESTIMATORS, "broken", ("baselines.ukf:BrokenUKF", {}))


def test_failed_units_are_listed_and_the_exit_status_is_1(script, tmp_path, capsys, monkeypatch):
    _broken_while_running(monkeypatch)
    argv = [
        *COMMON,
        "--estimators",
        "ekf",
        "broken",
        "--out-dir",
        str(tmp_path),
        "--name",
        "r",
        "--chunk-episodes",
        "1",
        "--retries",
        "0",
    ]
    assert script.main(argv) == 1
    out, err = capsys.readouterr()
    assert "ekf" in out  # the other estimator's table
    failed = [line for line in err.splitlines() if line.startswith("FAILED ")]
    assert len(failed) == 2 and all("__broken__" in line and "injected failure" in line for line in failed)
    data = json.loads((tmp_path / "r" / "results.json").read_text(encoding="utf-8"))
    assert list(data["estimators"]) == ["ekf"] and len(data["failures"]) == 2
    assert (tmp_path / "r" / "units").is_dir()  # default run directory: beside results.json


def test_bad_sweep_options_are_named(script, tmp_path, capsys):
    assert script.main([*COMMON, "--batch-size", "2", "--chunk-episodes", "3", "--out-dir", str(tmp_path)]) == 2
    assert "chunk_episodes=3 is not a multiple of the batch size 2" in capsys.readouterr().err
    assert script.main([*COMMON, "--env-kwargs", "[1]", "--out-dir", str(tmp_path)]) == 2
    assert "--env-kwargs must be a JSON object" in capsys.readouterr().err


def test_an_estimator_that_cannot_be_built_fails_before_any_episode(script, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(ESTIMATORS, "broken", ("baselines.ekf:NoSuchFilter", {}))
    assert script.main([*COMMON, "--estimators", "ekf", "broken", "--out-dir", str(tmp_path), "--name", "r"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: estimator 'broken' cannot be built for this env: EstimatorError")
    assert "baselines.ekf has no attribute 'NoSuchFilter'" in err
    assert not (tmp_path / "r").exists()


def test_a_plain_run_keeps_the_finished_estimators_when_one_fails(script, tmp_path, capsys, monkeypatch):
    """Without any sweep option: the EKF's results are written, the failure listed, exit 1."""
    _broken_while_running(monkeypatch)
    argv = [*COMMON, "--estimators", "ekf", "broken", "--out-dir", str(tmp_path), "--name", "r"]
    assert script.main(argv) == 1
    out, err = capsys.readouterr()
    assert "ekf" in out
    failed = [line for line in err.splitlines() if line.startswith("FAILED ")]
    assert len(failed) == 2 and all("__broken__" in line and "injected failure" in line for line in failed)
    data = json.loads((tmp_path / "r" / "results.json").read_text(encoding="utf-8"))
    assert list(data["estimators"]) == ["ekf"] and len(data["failures"]) == 2
    assert "sweep" not in data["provenance"]
    assert not (tmp_path / "r" / "units").exists()  # a plain run writes no unit files




def test_an_estimator_of_ones_own_from_a_file_is_scored_beside_a_built_in(script, tmp_path, capsys):
    user_file = tmp_path / "my_estimators.py"
    user_file.write_text(HOLD_PRIOR_SOURCE, encoding="utf-8")
    argv = [*COMMON, "--estimators", "ekf", f"hold={user_file}:HoldPrior", "--out-dir", str(tmp_path), "--name", "r"]
    assert script.main(argv) == 0
    assert "hold" in capsys.readouterr().out
    data = json.loads((tmp_path / "r" / "results.json").read_text(encoding="utf-8"))
    assert list(data["estimators"]) == ["ekf", "hold"]


def test_a_bad_estimator_spec_exits_2_before_running(script, tmp_path, capsys):
    assert script.main([*COMMON, "--estimators", "ekf", "nosuchpkg.mod:Thing", "--out-dir", str(tmp_path)]) == 2
    assert "cannot import nosuchpkg.mod" in capsys.readouterr().err
    assert script.main([*COMMON, "--checkpoint", "broken", "--out-dir", str(tmp_path)]) == 2
    assert "must read NAME=PATH" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("tiny_trainer", ["gru"], indirect=True)
def test_a_checkpoint_of_ones_own_from_the_command_line(script, tiny_trainer, tmp_path, capsys):
    pytest.importorskip("torch")
    from learned_helpers import TINY_ENV, TINY_KWARGS

    from psdse_harness.training import save_checkpoint

    path = save_checkpoint(tmp_path / "mine.pt", tiny_trainer.payload(1, [], {"command": "test"}))
    tiny = ["--env", TINY_ENV, "--episodes", "1", "--env-kwargs", json.dumps(TINY_KWARGS), "--out-dir", str(tmp_path)]
    assert script.main([*tiny, "--estimators", "ekf", "--checkpoint", f"mine={path}", "--name", "r"]) == 0
    data = json.loads((tmp_path / "r" / "results.json").read_text(encoding="utf-8"))
    assert list(data["estimators"]) == ["ekf", "mine"]
    elsewhere = [*COMMON, "--estimators", "ekf", "--checkpoint", f"mine={path}", "--out-dir", str(tmp_path)]
    assert script.main(elsewhere) == 2  # trained on another env (kwargs): refused up front
    assert "no checkpoint of ['mine'] was trained on psdse_gym/WSCC9-Paper-v1 with these" in capsys.readouterr().err


def test_markdown_prints_the_table_as_the_readme_has_it(script, tmp_path, capsys):
    assert script.main([*COMMON, "--estimators", "ekf", "--out-dir", str(tmp_path), "--markdown"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| env | estimator |") and rows[1].split(" | ")[1] == "ekf"


def test_runs_with_other_env_kwargs_get_folders_of_their_own(script, tmp_path, capsys):
    args = ["--env", "psdse_gym/WSCC9-Paper-v1", "--episodes", "1", "--batch-size", "1", "--estimators", "ekf",
            "--out-dir", str(tmp_path)]
    for length in ("0.2", "0.3"):
        assert script.main([*args, "--env-kwargs", f'{{"episode_length_s": {length}}}']) == 0
    assert script.main(args) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert len(names) == 3 and "WSCC9-Paper-v1-ekf-1ep-seed0" in names
    assert all(n.startswith("WSCC9-Paper-v1-ekf-1ep-seed0-kw") for n in names if n != "WSCC9-Paper-v1-ekf-1ep-seed0")
