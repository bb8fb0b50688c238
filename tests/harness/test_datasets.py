"""Tests of `psdse_harness.datasets`: datasets are the harness's episodes, caches are checked.

References: the vector env itself (what `psdse_harness.evaluate` runs), and the metadata a
cache must carry (env id, kwargs, seeds, package version).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import psdse_gym
from psdse_harness import datasets as data_module
from psdse_harness.datasets import (
    DatasetError, EpisodeDataset, SeedSplits, cache_path, cached_dataset, generate_dataset,
)
from learned_helpers import TINY_ENV, TINY_KWARGS

SEEDS = range(1_000_000, 1_000_003)


@pytest.fixture(scope="module")
def small():
    return generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=2)


def test_episodes_are_the_vector_envs_seeded_episodes(small):
    """Episode j is the sub-env seeded seed + j: same observations and truth as a direct run."""
    envs = gym.make_vec(TINY_ENV, num_envs=len(SEEDS), vectorization_mode="vector_entry_point", **TINY_KWARGS)
    obs, _ = envs.reset(seed=SEEDS.start)
    engine = envs.unwrapped.engine
    np.testing.assert_array_equal(small.seeds, np.array(SEEDS))
    np.testing.assert_array_equal(small.x_true, engine.x_true[:, : engine.n_reports])
    np.testing.assert_array_equal(small.z[:, 0], obs["z"])
    np.testing.assert_array_equal(small.prior_mean, envs.unwrapped.model.prior_mean)
    np.testing.assert_array_equal(small.model["system.e_mag_pu"], envs.unwrapped.model.system.e_mag_pu)
    assert small.z.shape == (len(SEEDS), engine.n_reports, envs.unwrapped.model.n_channels)
    assert small.stage.max() > 0  # the tiny episodes cross the fault


def test_generation_does_not_depend_on_the_batch(small):
    other = generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=3)
    np.testing.assert_array_equal(other.z, small.z)
    np.testing.assert_array_equal(other.x_true, small.x_true)


def test_cache_round_trip_and_metadata(small, tmp_path):
    path = small.save(tmp_path / "d.npz")
    loaded = EpisodeDataset.load(path, expect={"env_id": TINY_ENV})
    for name in ("seeds", "z", "mask", "stage", "t_s", "x_true", "prior_mean"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(small, name))
    for name, value in small.model.items():
        np.testing.assert_array_equal(loaded.model[name], value)
    assert loaded.metadata == small.metadata
    meta = loaded.metadata
    assert (meta["env_id"], meta["seed_start"], meta["episodes"]) == (TINY_ENV, SEEDS.start, len(SEEDS))
    assert meta["psdse_gym_version"] == psdse_gym.__version__
    assert "episode_length_s" in meta["env_kwargs"]
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_cached_dataset_reuses_a_matching_cache(tmp_path):
    first = cached_dataset(TINY_ENV, range(1_000_000, 1_000_001), tmp_path, TINY_KWARGS)
    path = cache_path(tmp_path, TINY_ENV, TINY_KWARGS, range(1_000_000, 1_000_001))
    mtime = path.stat().st_mtime_ns
    again = cached_dataset(TINY_ENV, range(1_000_000, 1_000_001), tmp_path, TINY_KWARGS)
    assert path.stat().st_mtime_ns == mtime
    np.testing.assert_array_equal(again.z, first.z)


def test_a_longer_cache_from_the_same_seed_serves_its_first_episodes(small, tmp_path):
    """Reference: the same episodes generated directly (``small``'s first two)."""
    small.save(cache_path(tmp_path, TINY_ENV, TINY_KWARGS, SEEDS))
    part = cached_dataset(TINY_ENV, range(SEEDS.start, SEEDS.start + 2), tmp_path, TINY_KWARGS)
    np.testing.assert_array_equal(part.seeds, small.seeds[:2])
    np.testing.assert_array_equal(part.z, small.z[:2])
    np.testing.assert_array_equal(part.model["system.y_red"], small.model["system.y_red"][:2])
    assert (part.metadata["seed_start"], part.metadata["episodes"]) == (SEEDS.start, 2)
    assert len(list(tmp_path.iterdir())) == 1  # nothing generated or written
    later = cached_dataset(TINY_ENV, range(SEEDS.start + 1, SEEDS.start + 2), tmp_path, TINY_KWARGS)
    assert len(list(tmp_path.iterdir())) == 2  # another first seed: generated, not taken from the cache
    np.testing.assert_array_equal(later.z, small.z[1:2])


def test_a_cache_from_another_version_is_refused(small, tmp_path, monkeypatch):
    seeds = SEEDS
    path = cache_path(tmp_path, TINY_ENV, TINY_KWARGS, seeds)
    monkeypatch.setattr(psdse_gym, "__version__", "0.0.0-old")
    data_module.generate_dataset(TINY_ENV, seeds, TINY_KWARGS).save(path)
    monkeypatch.undo()
    with pytest.raises(DatasetError, match="psdse_gym_version"):
        cached_dataset(TINY_ENV, seeds, tmp_path, TINY_KWARGS)
    rebuilt = cached_dataset(TINY_ENV, seeds, tmp_path, TINY_KWARGS, regenerate=True)
    assert rebuilt.metadata["psdse_gym_version"] == psdse_gym.__version__
    assert EpisodeDataset.load(path).metadata["psdse_gym_version"] == psdse_gym.__version__


def test_a_cache_for_other_episodes_is_refused(small, tmp_path):
    path = small.save(tmp_path / "d.npz")
    with pytest.raises(DatasetError, match="env_id"):
        EpisodeDataset.load(path, expect={"env_id": "psdse_gym/WSCC9-v1"})
    with pytest.raises(DatasetError, match="seed_start"):
        EpisodeDataset.load(path, expect={"seed_start": 0})


def test_subset_keeps_episodes_together(small):
    part = small.subset([2, 0])
    np.testing.assert_array_equal(part.seeds, small.seeds[[2, 0]])
    np.testing.assert_array_equal(part.model["system.y_red"], small.model["system.y_red"][[2, 0]])
    assert len(part) == 2 and part.metadata["episodes"] == 2


def test_default_splits_keep_the_harness_seeds_for_testing():
    splits = SeedSplits.default(100, 10)
    assert splits.test.start == 0 and 0 not in splits.train and 0 not in splits.validation
    assert set(splits.train).isdisjoint(splits.validation)


def test_overlapping_splits_are_refused():
    with pytest.raises(DatasetError, match="overlap"):
        SeedSplits(train=range(10, 20), validation=range(15, 25), test=range(0, 5))
    with pytest.raises(DatasetError, match="overlap"):
        SeedSplits(train=range(0, 20), validation=range(30, 35))  # the default test range holds 0..
    with pytest.raises(DatasetError, match="non-empty"):
        SeedSplits(train=range(10, 10), validation=range(30, 35), test=range(0, 5))


def test_generation_in_units_equals_serial_and_resumes_from_its_run_directory(small, tmp_path, monkeypatch):
    """Seed-chunk units (`DatasetUnit`, as on Ray) give the serial arrays; a rerun after a crash
    computes only the chunks whose file is missing."""
    from psdse_harness import provenance as provenance_module
    from psdse_harness.sweep import SweepConfig

    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+pinned")  # files may change under the suite
    batches = []
    record = data_module._record
    monkeypatch.setattr(data_module, "_record", lambda envs, seed: batches.append(seed) or record(envs, seed))
    config = SweepConfig(run_dir=tmp_path, chunk_episodes=1)
    swept = generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=1, sweep=config)
    assert batches == list(SEEDS)
    for name in ("seeds", "z", "mask", "stage", "t_s", "x_true", "prior_mean"):
        np.testing.assert_array_equal(getattr(swept, name), getattr(small, name))
    for name, value in small.model.items():
        np.testing.assert_array_equal(swept.model[name], value)
    assert swept.metadata == small.metadata
    files = sorted((tmp_path / "units").glob("*.npz"))
    files[1].unlink()
    again = generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=1, sweep=config)
    assert batches == [*SEEDS, SEEDS[1]]
    np.testing.assert_array_equal(again.x_true, small.x_true)


def test_a_chunk_that_keeps_failing_fails_the_dataset_by_name(tmp_path, monkeypatch):
    from psdse_harness import provenance as provenance_module
    from psdse_harness.sweep import SweepConfig
    from psdse_harness.units import SweepError

    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+pinned")
    record = data_module._record

    def flaky(envs, seed):
        if seed == SEEDS[2]:
            raise RuntimeError(f"no episode {seed}")
        return record(envs, seed)

    monkeypatch.setattr(data_module, "_record", flaky)
    failed = rf"FAILED .*__dataset__seeds{SEEDS[2]}-{SEEDS[2]}__.*RuntimeError: no episode"
    with pytest.raises(SweepError, match=failed):
        generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=1, sweep=SweepConfig(run_dir=tmp_path, retries=1))
    assert len(list((tmp_path / "units").glob("*.npz"))) == 2  # the finished chunks are kept


@pytest.mark.parametrize("damage", ["empty", "truncated", "zero-filled", "NaN"])
def test_a_damaged_cache_is_named_and_regenerated(small, tmp_path, monkeypatch, caplog, damage):
    seeds = SEEDS
    path = cache_path(tmp_path, TINY_ENV, TINY_KWARGS, seeds)
    good = small.save(path).read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "zero-filled":
        path.write_bytes(bytes(len(good)))
    else:
        x_true = small.x_true.copy()
        x_true[0, 3, 1] = np.nan
        arrays = dict(np.load(path))
        np.savez(path, **{**arrays, "x_true": x_true})
    generated = []
    monkeypatch.setattr(data_module, "generate_dataset", lambda *a, **k: generated.append(a) or small)
    with caplog.at_level("WARNING", logger="psdse_harness.datasets"):
        data = cached_dataset(TINY_ENV, seeds, tmp_path, TINY_KWARGS)
    assert generated and data is small
    assert str(path) in caplog.text and "regenerating it" in caplog.text
    assert EpisodeDataset.load(path).metadata == small.metadata  # the cache is whole again


def test_a_forged_dataset_unit_file_is_run_again(small, tmp_path, monkeypatch, caplog):
    """A unit file whose spec matches but whose arrays are not its episodes is recomputed."""
    from psdse_harness import provenance as provenance_module
    from psdse_harness.sweep import SweepConfig

    monkeypatch.setattr(provenance_module, "code_version", lambda: "0.0.0+pinned")
    config = SweepConfig(run_dir=tmp_path, chunk_episodes=1)
    generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=1, sweep=config)
    unit_file = sorted((tmp_path / "units").glob("*.npz"))[0]
    arrays = dict(np.load(unit_file))
    arrays.pop("x_true")  # the spec and everything else still match
    np.savez(unit_file, **arrays)
    batches = []
    record = data_module._record
    monkeypatch.setattr(data_module, "_record", lambda envs, seed: batches.append(seed) or record(envs, seed))
    with caplog.at_level("WARNING", logger="psdse_harness.units"):
        again = generate_dataset(TINY_ENV, SEEDS, TINY_KWARGS, batch_size=1, sweep=config)
    assert batches == [SEEDS[0]]
    assert "does not hold the unit's output (arrays ['x_true'] are missing)" in caplog.text
    np.testing.assert_array_equal(again.x_true, small.x_true)
