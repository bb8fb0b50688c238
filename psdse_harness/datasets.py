"""Seeded episode datasets for the learned estimators, drawn from the native vector env.

An `EpisodeDataset` holds E episodes of T reports exactly as an estimator meets them in the
harness (`psdse_harness.evaluate`): the observation of every report (``z``, ``mask``, ``stage``,
``t_s``), the true state it is scored against (from the truth the env tells at the episode's end),
the prior the env gives at reset, and the per-episode *model* arrays of the env's
`SystemModel` (which differ from the truth on model-error tasks), so a model-based learner
(KalmanNet) trains on the model it will run with. Episode j of a dataset made from seed s
is the vector env's sub-env seeded ``s + j``: the same episode the harness scores with
``evaluate(..., seed=s)``.

Splits are seed ranges (`SeedSplits`): the harness's default evaluation seeds (0, 1, ...)
form the test range, and training and validation draw from ranges far above it, so a test
episode is never trained on.

Caches are ``.npz`` files written atomically (a temporary file in the same folder, then a
rename) with their metadata inside: env id, env kwargs, seeds, the psdse_gym version and
the dataset format. A cache whose metadata does not match what is asked for (another
version of the package, above all) is refused with a `DatasetError`, never silently used.

This module needs numpy only (no torch).

Why one long module: the dataset format, its cache, its checks on load and its generation are one
file format's reader and writer; they change together.
"""

from __future__ import annotations

import hashlib
import json
import logging
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import psdse_gym
from psdse_gym.atomic import atomic_open
from psdse_gym.detailed_model import concatenate_episode_arrays
from psdse_harness.sweep import SweepConfig, batch_envs, run_units, seed_chunks
from psdse_harness.units import SweepError, UnitOutput, spec_digest
from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs
from psdse_gym.errors import PsdseError

logger = logging.getLogger(__name__)

#: Bumped whenever the arrays or the metadata of a cached dataset change meaning.
DATASET_FORMAT = 3
#: First seed of each split. The test range starts at the harness's default seed (0), so
#: ``evaluate(env_id, ..., seed=0)`` scores episodes that no training run has seen.
TEST_SEED_START = 0
VALIDATION_SEED_START = 500_000
TRAIN_SEED_START = 1_000_000
#: Episodes simulated together while generating a dataset.
GENERATION_BATCH = 64
_EPISODE_ARRAYS = ("seeds", "z", "mask", "stage", "t_s", "x_true", "prior_mean")


class DatasetError(PsdseError):
    """A dataset cache does not match what was asked for, or a split is invalid."""


class DatasetFileError(DatasetError):
    """A dataset file is damaged: unreadable, truncated, empty, or its arrays are not a dataset
    (missing, of inconsistent shapes, non-finite). A cache in that state is regenerated."""


# ---------------------------------------------------------------------- splits
@dataclass(frozen=True)
class SeedSplits:
    """Train, validation and test episodes as disjoint seed ranges."""

    train: range
    validation: range
    test: range = field(default_factory=lambda: range(TEST_SEED_START, VALIDATION_SEED_START))

    def __post_init__(self) -> None:
        named = {"train": self.train, "validation": self.validation, "test": self.test}
        for name, r in named.items():
            if r.step != 1 or len(r) < 1 or r.start < 0:
                raise DatasetError(f"{name} seeds must be a non-empty range of seeds >= 0 with step 1, got {r!r}")
        items = list(named.items())
        for i, (a, ra) in enumerate(items):
            for b, rb in items[i + 1:]:
                if ra.start < rb.stop and rb.start < ra.stop:
                    raise DatasetError(f"{a} seeds {ra!r} overlap {b} seeds {rb!r}; splits must be disjoint")

    @classmethod
    def default(cls, train_episodes: int, validation_episodes: int) -> SeedSplits:
        """Training from `TRAIN_SEED_START`, validation from `VALIDATION_SEED_START`."""
        if validation_episodes > TRAIN_SEED_START - VALIDATION_SEED_START:
            raise DatasetError(f"at most {TRAIN_SEED_START - VALIDATION_SEED_START} validation episodes")
        return cls(
            train=range(TRAIN_SEED_START, TRAIN_SEED_START + int(train_episodes)),
            validation=range(VALIDATION_SEED_START, VALIDATION_SEED_START + int(validation_episodes)),
        )


# ---------------------------------------------------------------------- dataset
@dataclass(frozen=True, eq=False)
class EpisodeDataset:
    """E episodes of T reports; see the module docstring.

    Attributes
    ----------
    metadata
        ``format``, ``env_id``, ``env_kwargs`` (canonical reprs), ``seed_start``,
        ``episodes``, ``psdse_gym_version``, ``structure`` (`psdse_gym.model.ModelStructure.to_dict`).
    seeds
        ``(E,)`` the seed of each episode.
    z, mask
        ``(E, T, m)`` measurements (0 where not delivered) and delivery mask.
    stage
        ``(E, T)`` telemetered network stage of each report.
    t_s
        ``(E, T)`` report times, s.
    x_true
        ``(E, T, N)`` true state at each report in the model's layout: [delta (rad), omega (rad/s)]
        on the classical envs; the estimator model's state on the detailed ones, NaN throughout in
        a state the truth has not (`psdse_gym.envs.detailed.engine`).
    prior_mean
        ``(E, N)`` the prior the env gives at reset.
    model
        Name -> ``(E, ...)`` per-episode model arrays (`psdse_gym.model.SystemModel.episode_arrays`).
    """

    metadata: dict[str, Any]
    seeds: NDArray[np.int64]
    z: NDArray[np.float64]
    mask: NDArray[np.bool_]
    stage: NDArray[np.int64]
    t_s: NDArray[np.float64]
    x_true: NDArray[np.float64]
    prior_mean: NDArray[np.float64]
    model: dict[str, NDArray]

    def __post_init__(self) -> None:
        problem = _shape_problem(self)
        if problem is not None:
            raise DatasetFileError(f"dataset arrays are inconsistent: {problem}")

    def __len__(self) -> int:
        return int(self.z.shape[0])

    @property
    def n_reports(self) -> int:
        return int(self.z.shape[1])

    @property
    def structure(self) -> dict[str, Any]:
        return self.metadata["structure"]

    def subset(self, index: NDArray | slice | list[int]) -> EpisodeDataset:
        """The episodes ``index`` (metadata unchanged but for the episode count)."""
        seeds = self.seeds[index]
        return EpisodeDataset(
            metadata={**self.metadata, "episodes": int(np.size(seeds))}, seeds=seeds, z=self.z[index],
            mask=self.mask[index], stage=self.stage[index], t_s=self.t_s[index], x_true=self.x_true[index],
            prior_mean=self.prior_mean[index], model={k: v[index] for k, v in self.model.items()},
        )

    # ------------------------------------------------------------------ disk
    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` with the metadata inside, atomically (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in _EPISODE_ARRAYS}
        arrays.update({f"model__{k}": v for k, v in self.model.items()})
        arrays["metadata_json"] = np.array(json.dumps(self.metadata, sort_keys=True))
        with atomic_open(path, "wb") as handle:
            np.savez(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, expect: Mapping[str, Any] | None = None) -> EpisodeDataset:
        """Read a dataset written by `save`.

        Parameters
        ----------
        path
            The ``.npz`` file.
        expect
            Metadata it must have (e.g. `dataset_metadata` of what is asked for); the
            dataset format and the installed psdse_gym version are always checked.

        Raises
        ------
        DatasetError
            If a metadata entry differs (the message names it and both values).
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if not hasattr(data, "files"):
                    raise DatasetFileError(f"dataset file {path} holds one array, not a dataset (.npz of arrays)")
                missing = [k for k in ("metadata_json", *_EPISODE_ARRAYS) if k not in data.files]
                if missing:
                    raise DatasetFileError(f"dataset file {path} lacks the arrays {missing}")
                metadata = json.loads(str(data["metadata_json"]))
                if not isinstance(metadata, dict):
                    raise DatasetFileError(f"dataset file {path}: its metadata is not a JSON object")
                required = {"format": DATASET_FORMAT, "psdse_gym_version": psdse_gym.__version__, **(expect or {})}
                for key, want in required.items():
                    have = metadata.get(key)
                    if have != want:
                        raise DatasetError(
                            f"dataset cache {path} has {key} = {have!r}, but {want!r} is needed; it was made by "
                            "another version or for another env: delete it (or pass --regenerate-data) to rebuild it"
                        )
                fields = {name: data[name] for name in _EPISODE_ARRAYS}
                model = {k.removeprefix("model__"): data[k] for k in data.files if k.startswith("model__")}
        except DatasetError:
            raise
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            # A truncated or zero-filled file, or one that is not an .npz at all (numpy then
            # suggests allow_pickle, which is never the answer for a cache).
            size = path.stat().st_size if path.exists() else 0
            what = "is empty (0 bytes)" if path.exists() and size == 0 else f"cannot be read ({type(exc).__name__})"
            raise DatasetFileError(f"dataset file {path} {what}: truncated or corrupt") from None
        try:
            data = cls(metadata=metadata, model=model, **fields)
        except DatasetFileError as exc:
            raise DatasetFileError(f"dataset file {path}: {exc}") from None
        if metadata.get("episodes") != len(data):
            raise DatasetFileError(
                f"dataset file {path}: its metadata says {metadata.get('episodes')!r} episodes, "
                f"its arrays hold {len(data)}"
            )
        return data


def _shape_problem(data: EpisodeDataset) -> str | None:
    """What is wrong with the arrays of a dataset (shapes, dtypes, finiteness), or None."""
    z = np.asarray(data.z)
    if z.ndim != 3:
        return f"z has shape {z.shape}, expected (episodes, reports, channels)"
    e, t, m = z.shape
    x = np.asarray(data.x_true)
    if x.ndim != 3 or x.shape[:2] != (e, t):
        return f"x_true has shape {x.shape}, expected ({e}, {t}, states)"
    expected = {
        "seeds": (e,), "mask": (e, t, m), "stage": (e, t), "t_s": (e, t), "prior_mean": (e, x.shape[2]),
    }
    for name, shape in expected.items():
        have = np.shape(getattr(data, name))
        if have != shape:
            return f"{name} has shape {have}, expected {shape} (z is {z.shape})"
    for name in ("z", "t_s", "x_true", "prior_mean"):
        a = np.asarray(getattr(data, name))
        if a.dtype.kind != "f":
            return f"{name} has dtype {a.dtype}, expected floats"
        bad = ~np.isfinite(a)
        if name == "x_true":  # a state the truth has not (a detailed estimator model's) is NaN throughout
            bad &= ~np.all(np.isnan(a), axis=(0, 1))
        if bad.any():
            where = np.argwhere(bad)[0].tolist()
            return f"{name} has {int(bad.sum())} non-finite values (first at index {where})"
    for name in ("seeds", "stage"):
        if np.asarray(getattr(data, name)).dtype.kind not in "iu":
            return f"{name} has dtype {np.asarray(getattr(data, name)).dtype}, expected integers"
    for name, a in data.model.items():
        if np.ndim(a) < 1 or np.shape(a)[0] != e:
            return f"model array {name!r} has shape {np.shape(a)}, expected {e} episodes first"
    return None


def dataset_metadata(env_id: str, env_kwargs: Mapping[str, Any], seeds: range) -> dict[str, Any]:
    """The identity of a dataset: format, env id and kwargs, seeds, package version."""
    return {
        "format": DATASET_FORMAT, "env_id": env_id, "env_kwargs": canonical_env_kwargs(env_kwargs),
        "seed_start": int(seeds.start), "episodes": len(seeds), "psdse_gym_version": psdse_gym.__version__,
    }


def generate_dataset(
    env_id: str, seeds: range, env_kwargs: Mapping[str, Any] | None = None, batch_size: int = GENERATION_BATCH,
    progress: Any = None, sweep: SweepConfig | None = None,
) -> EpisodeDataset:
    """Simulate the episodes ``seeds`` of ``env_id`` through the native vector env.

    Parameters
    ----------
    env_id
        A registered id.
    seeds
        Episode j has seed ``seeds[j]`` (a contiguous range).
    env_kwargs
        Extra arguments for ``gym.make_vec``.
    batch_size
        Episodes simulated together (does not change the episodes: each sub-env has its own
        seeded generator).
    progress
        Optional tqdm-like bar, advanced by one per episode.
    sweep
        Generate the seed chunks (`DatasetUnit`) through `psdse_harness.sweep`: on Ray, one file
        per chunk in a run directory (resumed after a crash), failed chunks retried. ``None``:
        serially. The arrays are the same either way.

    Raises
    ------
    SweepError
        If a chunk of a sweep kept failing (the finished ones stay in the run directory).
    """
    env_kwargs = dict(env_kwargs or {})
    if seeds.step != 1 or len(seeds) < 1:
        raise DatasetError(f"seeds must be a non-empty range with step 1, got {seeds!r}")
    units = dataset_units(env_id, seeds, env_kwargs, batch_size, sweep.chunk_episodes if sweep is not None else None)
    outcome = run_units(units, sweep, progress)
    if outcome.failures:
        raise SweepError(f"dataset generation for {env_id} seeds {seeds.start}..{seeds.stop - 1}: {outcome.summary()}")
    parts = [outcome.outputs[u.name] for u in units]
    stacked = _concatenate([p.arrays for p in parts])
    structure = parts[0].meta["structure"]
    metadata = {**dataset_metadata(env_id, {**registered_kwargs(env_id), **env_kwargs}, seeds), "structure": structure}
    model = {k.removeprefix("model__"): stacked.pop(k) for k in list(stacked) if k.startswith("model__")}
    return EpisodeDataset(metadata=metadata, model=model, **stacked)


@dataclass(frozen=True, eq=False)
class DatasetUnit:
    """The episodes ``seed_start ..`` of one env, simulated in batches of ``batch_size``:
    a unit of `psdse_harness.sweep` (``execute`` returns `_record`'s arrays and the model
    structure)."""

    env_id: str
    seed_start: int
    episodes: int
    batch_size: int
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def spec(self) -> dict[str, Any]:
        return {
            "kind": "dataset", "env_id": self.env_id, "env_kwargs": canonical_env_kwargs(self.env_kwargs),
            "seed_start": self.seed_start, "episodes": self.episodes,
            "seeds": [self.seed_start, self.seed_start + self.episodes - 1], "batch_size": self.batch_size,
            "dataset_format": DATASET_FORMAT,
        }

    @property
    def name(self) -> str:
        last = self.seed_start + self.episodes - 1
        return f"{self.env_id.split('/')[-1]}__dataset__seeds{self.seed_start}-{last}__{spec_digest(self.spec())}"

    @property
    def label(self) -> str:
        return f"dataset seeds {self.seed_start}-{self.seed_start + self.episodes - 1}"

    @property
    def work(self) -> int:
        return self.episodes

    def check_output(self, output: UnitOutput) -> None:
        """`SweepError` if a stored output is not this unit's episodes (arrays missing, other
        shapes, non-finite values): `psdse_harness.units.UnitStore` then runs the unit again."""
        arrays = output.arrays
        missing = [k for k in _EPISODE_ARRAYS if k not in arrays]
        if missing:
            raise SweepError(f"arrays {missing} are missing")
        if not isinstance(output.meta.get("structure"), dict):
            raise SweepError("its metadata has no model structure")
        model = {k.removeprefix("model__"): v for k, v in arrays.items() if k.startswith("model__")}
        try:
            data = EpisodeDataset(metadata={}, model=model, **{k: arrays[k] for k in _EPISODE_ARRAYS})
        except DatasetFileError as exc:
            raise SweepError(str(exc)) from None
        seeds = np.arange(self.seed_start, self.seed_start + self.episodes)
        if len(data) != self.episodes or not np.array_equal(data.seeds, seeds):
            raise SweepError(f"it holds seeds {data.seeds[:3].tolist()}..., not {self.seed_start}..{seeds[-1]}")

    def execute(self, progress: Any = None) -> UnitOutput:
        parts: list[dict[str, NDArray]] = []
        structure = None
        for start, envs in batch_envs(self.env_id, self.seed_start, self.episodes, self.batch_size, self.env_kwargs):
            parts.append(_record(envs, start))
            structure = structure or envs.unwrapped.model.structure.to_dict()
            if progress is not None:
                progress.update(envs.num_envs)
        return UnitOutput(arrays=_concatenate(parts), meta={"structure": structure})


def dataset_units(
    env_id: str, seeds: range, env_kwargs: Mapping[str, Any] | None = None, batch_size: int = GENERATION_BATCH,
    chunk_episodes: int | None = None,
) -> list[DatasetUnit]:
    """The seed-chunk units of `generate_dataset` (``chunk_episodes=None``: one per batch)."""
    chunks = seed_chunks(seeds.start, len(seeds), batch_size, chunk_episodes)
    batch = min(batch_size, len(seeds))
    return [DatasetUnit(env_id, start, size, batch, dict(env_kwargs or {})) for start, size in chunks]


def _concatenate(parts: list[Mapping[str, NDArray]]) -> dict[str, NDArray]:
    """Batches' arrays joined along the episode axis; a detailed model's stage factors, whose width
    is each batch's widest stage change, padded to the widest (`concatenate_episode_arrays`)."""
    model_keys = [k for k in parts[0] if k.startswith("model__")]
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k not in model_keys}
    models = [{k.removeprefix("model__"): p[k] for k in model_keys} for p in parts]
    joined = concatenate_episode_arrays(models) if "stage_gu" in models[0] else {
        k: np.concatenate([m[k] for m in models]) for k in models[0]}
    out.update({f"model__{k}": v for k, v in joined.items()})
    return out


def _record(envs: Any, seed: int) -> dict[str, NDArray]:
    """One batch of episodes: reset with ``seed``, step T times, keep what the harness sees."""
    obs, _ = envs.reset(seed=seed)
    model = envs.unwrapped.model
    b = envs.num_envs
    n_reports = envs.unwrapped.n_reports
    out: dict[str, Any] = {"seeds": np.arange(seed, seed + b, dtype=np.int64), "prior_mean": model.prior_mean.copy()}
    m, d = model.n_channels, model.n_states
    z, mask = np.empty((b, n_reports, m)), np.empty((b, n_reports, m), dtype=bool)
    stage, t_s = np.empty((b, n_reports), dtype=np.int64), np.empty((b, n_reports))
    action = np.zeros((b, d))  # the env's dynamics do not depend on the action
    for k in range(n_reports):
        z[:, k] = obs["z"]
        mask[:, k] = np.asarray(obs["mask"]).astype(bool)
        stage[:, k] = obs["stage"]
        t_s[:, k] = np.asarray(obs["t_s"]).reshape(-1)
        obs, _, _, _, info = envs.step(action)
    x_true = np.asarray(info["true_states"])  # told at the episode's end
    out.update(z=z, mask=mask, stage=stage, t_s=t_s, x_true=x_true)
    # The model as it stands at the end: every stage the telemetry showed is filled in (the
    # vector env resets these rows only at the next step).
    out.update({f"model__{k}": v for k, v in model.episode_arrays().items()})
    return out


def cache_path(cache_dir: str | Path, env_id: str, env_kwargs: Mapping[str, Any], seeds: range) -> Path:
    """File name of a cached dataset: env name, a hash of the extra kwargs, the seed range.

    The package version is not in the name, so a cache from another version is found, and
    refused by `EpisodeDataset.load`, instead of piling up beside the new one.
    """
    extra = canonical_env_kwargs(env_kwargs)
    digest = hashlib.sha256(json.dumps(extra, sort_keys=True).encode()).hexdigest()[:10]
    name = env_id.replace("/", "__")
    return Path(cache_dir) / f"{name}-{digest}-seeds{seeds.start}-{seeds.stop - 1}.npz"


def _longer_cache(cache_dir: str | Path, env_id: str, env_kwargs: Mapping[str, Any], seeds: range) -> Path | None:
    """The cache with the most episodes that starts at ``seeds.start`` and covers ``seeds``, if any."""
    prefix = cache_path(cache_dir, env_id, env_kwargs, range(seeds.start, seeds.start + 1)).name.rsplit("-", 1)[0]
    best, best_stop = None, seeds.stop - 1
    for candidate in Path(cache_dir).glob(f"{prefix}-*.npz"):
        last = candidate.stem.rsplit("-", 1)[-1]
        if last.isdigit() and int(last) > best_stop:
            best, best_stop = candidate, int(last)
    return best


def cached_dataset(
    env_id: str, seeds: range, cache_dir: str | Path | None, env_kwargs: Mapping[str, Any] | None = None,
    regenerate: bool = False, progress: Any = None, sweep: SweepConfig | None = None,
) -> EpisodeDataset:
    """Load the dataset of ``seeds`` from ``cache_dir``, or generate (and cache) it.

    ``cache_dir=None`` generates without caching. A cache that does not match (another
    psdse_gym version, format, env or seeds) raises `DatasetError` unless ``regenerate``,
    which rebuilds and overwrites it. A damaged cache (unreadable, truncated, empty,
    arrays missing, of inconsistent shapes or non-finite: `DatasetFileError`) is logged as a
    warning naming the file and regenerated. Without a cache of exactly ``seeds``, a cache of
    more episodes from the same first seed serves its first ``len(seeds)`` (episode j depends
    on its seed only, so they are the same episodes). ``sweep`` generates through
    `psdse_harness.sweep` (see `generate_dataset`).
    """
    env_kwargs = dict(env_kwargs or {})
    if cache_dir is None:
        return generate_dataset(env_id, seeds, env_kwargs, progress=progress, sweep=sweep)
    path = cache_path(cache_dir, env_id, env_kwargs, seeds)
    expect = dataset_metadata(env_id, {**registered_kwargs(env_id), **env_kwargs}, seeds)
    if path.exists() and not regenerate:
        logger.info("loading cached dataset %s", path)
        try:
            return EpisodeDataset.load(path, expect=expect)
        except DatasetFileError as exc:
            # A damaged cache holds nothing worth keeping: say so and build it again.
            logger.warning("%s; regenerating it", exc)
    longer = None if regenerate else _longer_cache(cache_dir, env_id, env_kwargs, seeds)
    if longer is not None:
        logger.info("loading the first %d episodes of cached dataset %s", len(seeds), longer)
        stop = int(longer.stem.rsplit("-", 1)[-1]) + 1
        data = EpisodeDataset.load(longer, expect=dataset_metadata(
            env_id, {**registered_kwargs(env_id), **env_kwargs}, range(seeds.start, stop)))
        part = data.subset(slice(0, len(seeds)))
        return replace(part, metadata={**part.metadata, **expect})
    data = generate_dataset(env_id, seeds, env_kwargs, progress=progress, sweep=sweep)
    data.save(path)
    logger.info("wrote dataset cache %s", path)
    return data
