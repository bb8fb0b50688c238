"""Sweeps as work units (`psdse_harness.sweep`): serial and Ray runs give the serial numbers bit
for bit, finished units are written and resumed, failing units are retried and reported.

References: `evaluate` and `generate_dataset` without a sweep (the plain serial loops).
Executions are counted through a file that the estimator factory appends to, so the count
holds across Ray worker processes. The sweep's code version is pinned in every test
(`pinned_code_version`): the real one digests the package files, which may be edited while
the suite runs; `source_digest` is tested on its own.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import psdse_gym
from psdse_harness import provenance as provenance_module
from psdse_harness.estimators import estimator_factory
from psdse_harness.evaluate import evaluate
from psdse_harness.datasets import generate_dataset
from psdse_harness.sweep import SweepConfig, import_ray, seed_chunks
from psdse_harness.units import SweepError, UnitStore
from psdse_harness.provenance import source_digest

ENV = "psdse_gym/WSCC9-Paper-v1"
SHORT = {"episode_length_s": 1.25}  # through the fault and the clearing
TINY = {"episode_length_s": 0.5}  # pre-fault only: for the bookkeeping tests
#: Per-episode rows and aggregates compared exactly; the timings are not results.
TIMING_KEYS = ("us_per_episode_step", "us_per_batched_call")
#: A small local cluster (2 CPUs, small object store, quiet workers), as the tests run it.
RAY_TEST_CLUSTER = {
    "num_cpus": 2,
    "include_dashboard": False,
    "object_store_memory": 200 * 1024**2,
    "log_to_driver": False,
}


PINNED_CODE_VERSION = "0.0.0+pinned"


@pytest.fixture(autouse=True)
def pinned_code_version(monkeypatch):
    monkeypatch.setattr(provenance_module, "code_version", lambda: PINNED_CODE_VERSION)


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(**RAY_TEST_CLUSTER)
    yield ray
    ray.shutdown()


def counting(name: str, log: Path, fail_first: int = 0):
    """A factory for estimator ``name`` that appends a line to ``log`` per call (one call per
    batch) and raises on its first ``fail_first`` calls. Defined in a function, so that Ray
    pickles it by value."""
    inner = estimator_factory(name)

    def factory(env):
        with log.open("a", encoding="utf-8") as handle:
            handle.write(f"{name}\n")
        calls = log.read_text(encoding="utf-8").count(f"{name}\n")
        if calls <= fail_first:
            raise RuntimeError(f"injected failure {calls} of {name}")
        return inner(env)

    return factory


def executions(log: Path, name: str) -> int:
    return log.read_text(encoding="utf-8").count(f"{name}\n") if log.exists() else 0


def numbers(result) -> dict:
    """Everything `evaluate` measured but the timings: aggregates and per-episode rows."""
    out = {}
    for name, r in result.estimators.items():
        fields = {k: v for k, v in vars(r).items() if k not in TIMING_KEYS}
        out[name] = json.dumps(fields, sort_keys=True, default=repr)  # NaN-safe exact comparison
    return out


@pytest.fixture(scope="module")
def serial():
    """The plain serial run: EKF (deterministic) and EnKF (seeded random streams)."""
    return evaluate(ENV, ["ekf", "enkf"], episodes=4, seed=7, batch_size=2, keep_trajectories=True, **SHORT)


# ---------------------------------------------------------------------- chunking
def test_units_are_whole_batches_of_the_serial_run():
    assert seed_chunks(5, 10, batch_size=4, chunk_episodes=8) == [(5, 8), (13, 2)]
    assert seed_chunks(0, 3, batch_size=64, chunk_episodes=None) == [(0, 3)]
    assert seed_chunks(0, 5, batch_size=2, chunk_episodes=None) == [(0, 2), (2, 2), (4, 1)]
    with pytest.raises(SweepError, match="chunk_episodes=3 is not a multiple of the batch size 2"):
        seed_chunks(0, 6, batch_size=2, chunk_episodes=3)
    with pytest.raises(SweepError, match="retries must be >= 0"):
        SweepConfig(retries=-1)


@pytest.mark.parametrize("name", ["enkf", "pf"])
def test_an_episode_estimate_does_not_depend_on_its_batch(name):
    """The sampling filters draw from one stream per episode (`baselines.streams`), keyed by
    the episode's prior: the same episode gives the same estimate alone or in a batch."""
    alone = evaluate(ENV, [name], episodes=2, seed=0, batch_size=1, keep_trajectories=True, **TINY)
    together = evaluate(ENV, [name], episodes=2, seed=0, batch_size=2, keep_trajectories=True, **TINY)
    np.testing.assert_array_equal(alone.trajectories[name]["estimates"], together.trajectories[name]["estimates"])


def test_a_serial_sweep_equals_the_plain_run(serial, tmp_path):
    swept = evaluate(
        ENV,
        ["ekf", "enkf"],
        episodes=4,
        seed=7,
        batch_size=2,
        keep_trajectories=True,
        sweep=SweepConfig(run_dir=tmp_path, chunk_episodes=2),
        **SHORT,
    )
    assert numbers(swept) == numbers(serial)
    for name in ("ekf", "enkf"):
        np.testing.assert_array_equal(swept.trajectories[name]["estimates"], serial.trajectories[name]["estimates"])
    assert swept.failures == {} and len(list((tmp_path / "units").glob("*.npz"))) == 4


# ---------------------------------------------------------------------- files and resume
def test_resume_redoes_only_missing_or_broken_units(tmp_path):
    log, run_dir = tmp_path / "calls.log", tmp_path / "run"
    config = SweepConfig(run_dir=run_dir, chunk_episodes=1)
    first = evaluate(ENV, {"ekf": counting("ekf", log)}, episodes=4, seed=3, batch_size=1, sweep=config, **TINY)
    assert executions(log, "ekf") == 4
    files = sorted((run_dir / "units").glob("*.npz"))
    assert len(files) == 4
    # a crash: one unit never written, one half-written (not by atomic_open), a stray temporary file
    files[0].unlink()
    files[1].write_bytes(files[1].read_bytes()[:100])
    (run_dir / "units" / f".{files[2].name}.abc.tmp").write_bytes(b"partial")
    again = evaluate(ENV, {"ekf": counting("ekf", log)}, episodes=4, seed=3, batch_size=1, sweep=config, **TINY)
    assert executions(log, "ekf") == 4 + 2
    assert numbers(again) == numbers(first)
    third = evaluate(ENV, {"ekf": counting("ekf", log)}, episodes=4, seed=3, batch_size=1, sweep=config, **TINY)
    assert executions(log, "ekf") == 6 and numbers(third) == numbers(first)


def test_unit_files_carry_spec_and_provenance_and_other_code_is_refused(tmp_path, monkeypatch):
    config = SweepConfig(run_dir=tmp_path, chunk_episodes=2)
    evaluate(ENV, ["ekf"], episodes=2, seed=11, batch_size=2, sweep=config, **TINY)
    (path,) = (tmp_path / "units").glob("*.npz")
    with np.load(path, allow_pickle=False) as data:
        spec = json.loads(str(data["__spec__"]))
        prov = json.loads(str(data["__provenance__"]))
        assert data["errors"].shape[0] == 2
    assert (spec["env_id"], spec["estimator"], spec["seeds"], spec["batch_size"]) == (ENV, "ekf", [11, 12], 2)
    assert spec["code_version"] == PINNED_CODE_VERSION == prov["code_version"]
    assert spec["psdse_gym_version"] and prov["numpy"] == np.__version__ and prov["host"]
    assert json.loads((tmp_path / "failures.json").read_text(encoding="utf-8")) == {}
    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+other")
    with pytest.raises(SweepError, match="code_version: file .* this sweep '0.0.0\\+other'"):
        evaluate(ENV, ["ekf"], episodes=2, seed=11, batch_size=2, sweep=config, **TINY)


def test_the_code_version_digests_code_data_and_checkpoints_only(tmp_path):
    (tmp_path / "pkg" / "__pycache__").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "case.m").write_text("mpc = 1;\n")
    roots = {"pkg": tmp_path / "pkg"}
    first = source_digest(roots)
    (tmp_path / "pkg" / "notes.txt").write_text("not code")
    (tmp_path / "pkg" / "__pycache__" / "a.py").write_text("cached")
    assert source_digest(roots) == first
    (tmp_path / "pkg" / "case.m").write_text("mpc = 2;\n")
    assert source_digest(roots) != first
    assert len(first) == 16 and set(first) <= set("0123456789abcdef")


def test_a_truncated_unit_file_reads_as_missing(tmp_path):
    class Unit:
        name, label, work = "u", "u", 1

        def spec(self):
            return {"kind": "test"}

    store = UnitStore(tmp_path)
    store.path(Unit()).parent.mkdir(parents=True)
    store.path(Unit()).write_bytes(b"PK\x03\x04 not a zip")
    assert store.load(Unit(), {"kind": "test"}) is None


# ---------------------------------------------------------------------- failures
def test_a_failing_unit_is_retried_then_reported_and_the_rest_completes(tmp_path):
    log = tmp_path / "calls.log"
    estimators = {
        "ekf": counting("ekf", log),
        "flaky": counting("ekf", tmp_path / "flaky.log", fail_first=1),  # fails once, then runs
        "broken": counting("ukf", tmp_path / "broken.log", fail_first=99),
    }
    result = evaluate(
        ENV,
        estimators,
        episodes=2,
        seed=0,
        batch_size=1,
        sweep=SweepConfig(run_dir=tmp_path / "run", retries=2),
        **TINY,
    )
    assert set(result.estimators) == {"ekf", "flaky"}
    assert executions(tmp_path / "flaky.log", "ekf") == 3  # 2 units, one retried once
    assert executions(tmp_path / "broken.log", "ukf") == 2 * 3  # 2 units x (1 + 2 retries)
    assert len(result.failures) == 2 and all("__broken__" in name for name in result.failures)
    assert all(
        error == f"RuntimeError: injected failure {n} of ukf"
        for n, error in zip((5, 6), sorted(result.failures.values()))
    )
    saved = json.loads((tmp_path / "run" / "failures.json").read_text(encoding="utf-8"))
    assert saved == result.failures


def test_without_a_sweep_the_first_error_is_raised_as_it_is(tmp_path):
    with pytest.raises(RuntimeError, match="injected failure 1 of ekf"):
        evaluate(ENV, {"ekf": counting("ekf", tmp_path / "log", fail_first=1)}, episodes=1, **TINY)


# ---------------------------------------------------------------------- the optional extra
def test_a_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ImportError, match=r"psdse-gym\[ray\]"):
        import_ray()
    with pytest.raises(ImportError, match=r"psdse-gym\[ray\]"):
        evaluate(ENV, ["ekf"], episodes=1, sweep=SweepConfig(ray=True), **TINY)


def test_the_packages_do_not_import_ray():
    code = (
        "import sys, psdse_gym, baselines, psdse_harness.evaluate, psdse_harness.sweep, psdse_harness.datasets; "
        "print('ray' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert out.stdout.strip() == "False"


# ---------------------------------------------------------------------- on a local Ray cluster
# In the slow set: a local cluster takes seconds to start and its workers to import the package.
@pytest.mark.slow
def test_ray_equals_serial_and_resumes(ray_cluster, serial, tmp_path, caplog):
    log, run_dir = tmp_path / "calls.log", tmp_path / "run"
    estimators = {"ekf": counting("ekf", log), "enkf": counting("enkf", log)}
    config = SweepConfig(ray=True, run_dir=run_dir, chunk_episodes=2)
    on_ray = evaluate(ENV, estimators, episodes=4, seed=7, batch_size=2, keep_trajectories=True, sweep=config, **SHORT)
    assert numbers(on_ray) == numbers(serial)
    for name in ("ekf", "enkf"):
        np.testing.assert_array_equal(on_ray.trajectories[name]["estimates"], serial.trajectories[name]["estimates"])
    assert (executions(log, "ekf"), executions(log, "enkf")) == (2, 2)
    assert on_ray.provenance["sweep"] == "ray local"
    # the workers' own (unpinned) code version is recorded, and the difference logged
    worker_versions = on_ray.provenance["unit_code_versions"].split(", ")
    assert all(v.startswith(f"{psdse_gym.__version__}+") and v != PINNED_CODE_VERSION for v in worker_versions)
    assert "ran with code version" in caplog.text
    files = sorted((run_dir / "units").glob("*.npz"))
    files[0].unlink()
    files[3].write_bytes(b"")
    resumed = evaluate(ENV, estimators, episodes=4, seed=7, batch_size=2, keep_trajectories=True, sweep=config, **SHORT)
    assert executions(log, "ekf") + executions(log, "enkf") == 4 + 2
    assert numbers(resumed) == numbers(serial)


@pytest.mark.slow
def test_ray_retries_and_reports_a_failing_unit(ray_cluster, tmp_path):
    estimators = {
        "flaky": counting("ekf", tmp_path / "flaky.log", fail_first=1),
        "broken": counting("ekf", tmp_path / "broken.log", fail_first=99),
    }
    result = evaluate(ENV, estimators, episodes=1, seed=0, batch_size=1, sweep=SweepConfig(ray=True, retries=1), **TINY)
    assert list(result.estimators) == ["flaky"]
    assert executions(tmp_path / "flaky.log", "ekf") == 2 and executions(tmp_path / "broken.log", "ekf") == 2
    ((name, error),) = result.failures.items()
    assert "__broken__seeds0-0__" in name and error == "RuntimeError: injected failure 2 of ekf"


@pytest.mark.slow
def test_dataset_generation_on_ray_equals_serial(ray_cluster, tmp_path):
    seeds, kwargs = range(1_000_000, 1_000_004), {"episode_length_s": 1.25}
    plain = generate_dataset(ENV, seeds, kwargs)
    swept = generate_dataset(
        ENV, seeds, kwargs, batch_size=1, sweep=SweepConfig(ray=True, run_dir=tmp_path, chunk_episodes=2)
    )
    assert swept.metadata == plain.metadata
    for name in ("seeds", "z", "mask", "stage", "t_s", "x_true", "prior_mean"):
        np.testing.assert_array_equal(getattr(swept, name), getattr(plain, name))
    for name, value in plain.model.items():
        np.testing.assert_array_equal(swept.model[name], value)
    assert len(list((tmp_path / "units").glob("*dataset*.npz"))) == 2


def test_a_unit_file_its_unit_refuses_reads_as_missing(tmp_path, caplog):
    class Unit:
        name, label, work = "u", "u", 1

        def spec(self):
            return {"kind": "test"}

        def check_output(self, output):
            if output.arrays["x"].shape != (3,):
                raise SweepError(f"x has shape {output.arrays['x'].shape}, expected (3,)")

    from psdse_harness.units import UnitOutput

    store = UnitStore(tmp_path)
    store.save(Unit(), {"kind": "test"}, UnitOutput(arrays={"x": np.zeros(2)}))
    with caplog.at_level("WARNING", logger="psdse_harness.units"):
        assert store.load(Unit(), {"kind": "test"}) is None
    assert "x has shape (2,), expected (3,)" in caplog.text and "running the unit again" in caplog.text
    store.save(Unit(), {"kind": "test"}, UnitOutput(arrays={"x": np.zeros(3)}))
    assert store.load(Unit(), {"kind": "test"}).arrays["x"].shape == (3,)
