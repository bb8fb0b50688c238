"""Evaluation harness: every estimator on the same seeded episodes, scored the same way.

`evaluate` runs each estimator over ``episodes`` episodes of an env id through the native
vector env (episode j is seeded ``seed + j``, so every estimator meets the same
disturbances, noise and priors), and returns per-episode and aggregate metrics: RMSE of
the rotor angles (rad and deg) and speeds (rad/s), overall and per phase (pre-fault,
fault, post-fault), NEES (mean, and the share of reports whose episode-averaged NEES lies
in the 95 % chi-square band), divergence rate and wall time per estimator step.
"""

from __future__ import annotations

import csv
import importlib
import io
import json
import platform
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import psdse_gym
from baselines.atomic import write_atomic
from baselines.sweep import (
    SweepConfig,
    SweepOutcome,
    UnitOutput,
    batch_envs,
    canonical_kwargs,
    code_version,
    run_units,
    seed_chunks,
    spec_digest,
)
from psdse_gym import metrics
from psdse_gym.dynamics.stages import PHASES

#: Built-in estimators by CLI name: "module:Class" (resolved lazily) and constructor kwargs.
ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "ekf": ("baselines.ekf:EKF", {}),
    "ukf": ("baselines.ukf:UKF", {}),
    "ukf-symmetric": ("baselines.ukf:UKF", {"sigma_points": "symmetric"}),
    "ckf": ("baselines.ckf:CKF", {}),
    "enkf": ("baselines.enkf:EnKF", {}),
    "pf": ("baselines.pf:PF", {}),
    "pf-bootstrap": (
        "baselines.pf:PF", {"likelihood": "gaussian", "regularization": "roughening", "max_corrections": 1}
    ),  # Gordon et al. (1993) as published
    "robust-ukf": ("baselines.robust_ukf:RobustUKF", {}),
    # filterpy-backed references (one filterpy object per episode: slow, for checking)
    "ekf-filterpy": ("baselines.filterpy_ref:FilterpyEKF", {}),
    "ukf-filterpy": ("baselines.filterpy_ref:FilterpyUKF", {}),
    # torch (baselines/learned); imported only when asked for, with the checkpoint shipped for the env
    "gru": ("baselines.learned.gru:GRUEstimator", {}),
    "kalmannet": ("baselines.learned.kalmannet:KalmanNetEstimator", {}),
}

EstimatorFactory = Callable[[Any], Any]


def estimator_factory(name: str) -> EstimatorFactory:
    """A ``factory(env) -> estimator`` for a name in `ESTIMATORS`."""
    if name not in ESTIMATORS:
        raise ValueError(f"unknown estimator {name!r}; available: {sorted(ESTIMATORS)}")
    target, kwargs = ESTIMATORS[name]
    module, cls = target.split(":")
    klass = getattr(importlib.import_module(module), cls)
    return lambda env: klass.from_env(env, **kwargs)


@dataclass
class EstimatorResult:
    """Metrics of one estimator (aggregate) and its per-episode rows."""

    name: str
    rmse_delta_rad: float
    rmse_delta_deg: float
    rmse_omega_rad_s: float
    rmse_by_phase: dict[str, dict[str, float]]
    nees_mean: float
    nees_dof: int
    nees_in_band_share: float
    nees_band: tuple[float, float]
    divergence_rate: float
    us_per_episode_step: float
    us_per_batched_call: float
    episodes: list[dict[str, Any]] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)


@dataclass
class EvaluationResult:
    """Everything `evaluate` measured, with the provenance needed to reproduce it."""

    env_id: str
    env_kwargs: dict[str, str]
    episodes: int
    seed: int
    estimators: dict[str, EstimatorResult]
    provenance: dict[str, str]
    #: Per estimator: estimates, truths ``(E, T, 2n)`` and phases ``(E, T)``, when kept.
    trajectories: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    #: Unit name -> error, for the units of a sweep that kept failing (their estimators are
    #: missing from ``estimators``).
    failures: dict[str, str] = field(default_factory=dict)

    def table(self) -> str:
        """A plain-text results table."""
        head = ["estimator", "δ RMSE (deg)", "Δω RMSE (rad/s)", "δ post-fault (deg)", "NEES mean",
                "NEES in band", "diverged", "µs/step"]
        rows = []
        for r in self.estimators.values():
            post = r.rmse_by_phase.get("post-fault", {}).get("delta_deg", float("nan"))
            rows.append([
                r.name, f"{r.rmse_delta_deg:.4f}", f"{r.rmse_omega_rad_s:.5f}", f"{post:.4f}",
                f"{r.nees_mean:.2f} (dof {r.nees_dof})", f"{100 * r.nees_in_band_share:.0f} %",
                f"{100 * r.divergence_rate:.0f} %", f"{r.us_per_episode_step:.1f}",
            ])
        widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
        lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
        lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
        return "\n".join(lines)

    def to_json(self) -> str:
        data = asdict(self)
        data.pop("trajectories")
        return json.dumps(data, indent=2, default=_json_default)

    def to_csv(self) -> str:
        """One row per (estimator, episode)."""
        buffer = io.StringIO()
        rows = [dict(estimator=name, **row) for name, r in self.estimators.items() for row in r.episodes]
        if rows:
            meta = {"env_id": self.env_id, "git_commit": self.provenance.get("git_commit", ""),
                    "psdse_gym_version": self.provenance.get("psdse_gym_version", "")}
            fields = list(rows[0]) + list(meta)
            writer = csv.DictWriter(buffer, fieldnames=fields)
            writer.writeheader()
            for row in rows:
                writer.writerow({**row, **meta})
        return buffer.getvalue()

    def save(self, directory: str | Path) -> tuple[Path, Path]:
        """Write ``results.json`` and ``results.csv`` into ``directory``, atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        json_path, csv_path = directory / "results.json", directory / "results.csv"
        write_atomic(json_path, self.to_json())
        write_atomic(csv_path, self.to_csv())
        return json_path, csv_path


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def provenance() -> dict[str, str]:
    """Versions of the code and libraries behind a result."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=10,
            check=False,
        ).stdout.strip()
        commit += "-dirty" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    import filterpy
    import scipy

    return {
        "psdse_gym_version": psdse_gym.__version__,
        "git_commit": commit,
        "code_version": code_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "gymnasium": gym.__version__,
        "filterpy": getattr(filterpy, "__version__", "unknown"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def run_episodes(
    envs: Any, factory: EstimatorFactory, seed: int, progress: Any = None
) -> dict[str, Any]:
    """Run one estimator over one batch of episodes of the vector env ``envs``.

    Returns the per-report errors ``(E, T, 2n)``, NEES ``(E, T)`` (NaN without a
    covariance), phases ``(E, T)`` (indices into `PHASES`), estimates ``(E, T, 2n)``,
    truths ``(E, T, 2n)`` and the estimator's time.
    """
    obs, info = envs.reset(seed=seed)
    estimator = factory(envs)
    n_reports = envs.unwrapped.engine.T
    e = envs.num_envs
    d = envs.single_action_space.shape[0]
    errors = np.empty((e, n_reports, d))
    estimates = np.empty((e, n_reports, d))
    truths = np.empty((e, n_reports, d))
    nees = np.full((e, n_reports), np.nan)
    phases = np.empty((e, n_reports), dtype=np.int64)
    elapsed = 0.0
    for k in range(n_reports):
        start = time.perf_counter()
        action = estimator.reset(obs, info) if k == 0 else estimator.estimate(obs)
        elapsed += time.perf_counter() - start
        action = np.asarray(action, dtype=float).reshape(e, d)
        cov = getattr(estimator, "covariance", None)
        obs, _, _, _, step_info = envs.step(action)
        errors[:, k] = step_info["error"]
        truths[:, k] = step_info["true_state"]
        estimates[:, k] = action
        phases[:, k] = [PHASES.index(p) for p in step_info["phase"]]
        if cov is not None:
            nees[:, k] = metrics.nees(step_info["error"], np.asarray(cov).reshape(e, d, d))
        if progress is not None:
            progress.update(e)
    diagnostics = dict(getattr(estimator, "diagnostics", {}) or {})
    return {
        "errors": errors, "nees": nees, "phases": phases, "estimates": estimates, "truths": truths,
        "seconds": elapsed, "calls": n_reports, "episode_steps": n_reports * e, "diagnostics": diagnostics,
    }


def merge_diagnostics(parts: Sequence[Mapping[str, Any]], weights: Sequence[float]) -> dict[str, float]:
    """Combine the numeric diagnostics of several batches: counts add up, ``*_min`` / ``*_max``
    take the extreme, ``*_mean`` is weighted by ``weights`` (the batches' episode-steps)."""
    out: dict[str, float] = {}
    total: dict[str, float] = {}
    for part, weight in zip(parts, weights):
        for key, value in part.items():
            if not isinstance(value, (int, float, np.integer, np.floating)):
                continue
            value = float(value)
            if key.endswith("_min"):
                out[key] = min(out.get(key, np.inf), value)
            elif key.endswith("_max"):
                out[key] = max(out.get(key, -np.inf), value)
            elif key.endswith("_mean"):
                out[key] = out.get(key, 0.0) + weight * value
                total[key] = total.get(key, 0.0) + weight
            else:
                out[key] = out.get(key, 0.0) + value
    for key, weight in total.items():
        out[key] /= weight
    return out


def _score(name: str, runs: Sequence[dict[str, Any]], seed: int) -> EstimatorResult:
    errors = np.concatenate([r["errors"] for r in runs])
    nees = np.concatenate([r["nees"] for r in runs])
    phases = np.concatenate([r["phases"] for r in runs])
    e, _, d = errors.shape
    delta, omega = metrics.angle_and_speed_rmse(errors)
    by_phase = {}
    for p, label in enumerate(PHASES):
        where = phases == p
        if where.any():
            pd, po = metrics.angle_and_speed_rmse(errors, where)
            by_phase[label] = {"delta_rad": pd, "delta_deg": float(np.rad2deg(pd)), "omega_rad_s": po}
    lo, hi = metrics.nees_band(d, e)
    # Episode-averaged NEES per report; a report where every episode's NEES is NaN (no
    # covariance, or a diverged filter) counts as outside the band.
    finite = np.isfinite(nees)
    count = finite.sum(axis=0)
    per_report = np.where(count > 0, np.where(finite, nees, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)
    in_band = float(np.mean((per_report >= lo) & (per_report <= hi))) if finite.any() else float("nan")
    div = metrics.diverged(errors)
    seconds = sum(r["seconds"] for r in runs)
    calls = sum(r["calls"] for r in runs)
    episode_steps = sum(r["episode_steps"] for r in runs)
    episodes = []
    for j in range(e):
        row_delta, row_omega = metrics.angle_and_speed_rmse(errors[j])
        row = {
            "episode": j, "seed": seed + j,
            "rmse_delta_rad": row_delta, "rmse_delta_deg": float(np.rad2deg(row_delta)), "rmse_omega_rad_s": row_omega,
            "nees_mean": float(np.nanmean(nees[j])) if np.isfinite(nees[j]).any() else float("nan"),
            "diverged": bool(div[j]),
        }
        for p, label in enumerate(PHASES):
            where = phases[j] == p
            if where.any():
                pd, po = metrics.angle_and_speed_rmse(errors[j], where)
                row[f"rmse_delta_deg_{label}"] = float(np.rad2deg(pd))
                row[f"rmse_omega_rad_s_{label}"] = po
        episodes.append(row)
    diagnostics = merge_diagnostics([r["diagnostics"] for r in runs], [r["episode_steps"] for r in runs])
    return EstimatorResult(
        name=name, rmse_delta_rad=delta, rmse_delta_deg=float(np.rad2deg(delta)), rmse_omega_rad_s=omega,
        rmse_by_phase=by_phase,
        nees_mean=float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan"), nees_dof=d,
        nees_in_band_share=in_band, nees_band=(lo, hi), divergence_rate=float(np.mean(div)),
        us_per_episode_step=1e6 * seconds / episode_steps if episode_steps else float("nan"),
        us_per_batched_call=1e6 * seconds / calls if calls else float("nan"),
        episodes=episodes, diagnostics=diagnostics,
    )


def evaluate(
    env_id: str,
    estimators: Sequence[str] | Mapping[str, EstimatorFactory],
    episodes: int = 20,
    seed: int = 0,
    batch_size: int = 64,
    progress: bool = False,
    keep_trajectories: bool = False,
    sweep: SweepConfig | None = None,
    **env_kwargs: Any,
) -> EvaluationResult:
    """Run every estimator on the same ``episodes`` seeded episodes of ``env_id``.

    Parameters
    ----------
    env_id
        A registered id, e.g. ``"psdse_gym/NewEngland39-Paper-v0"``.
    estimators
        Names from `ESTIMATORS`, or a mapping ``name -> factory(env)``.
    episodes, seed
        Episode j is the vector env's sub-env seeded ``seed + j``.
    batch_size
        Episodes run together in one vector env.
    progress
        Show a tqdm bar.
    keep_trajectories
        Also return estimates and truths (``result.trajectories[name]``) for plotting.
    sweep
        Run the (estimator, seed-chunk) units through `baselines.sweep` (on Ray, resumable
        from a run directory, failed units retried and reported in ``result.failures``).
        ``None``: serially, and an estimator's error is raised as it is. The numbers are the
        same either way.
    **env_kwargs
        Passed to ``gym.make_vec`` (e.g. ``pmu=``, ``model_error=``).
    """
    return evaluate_tasks(
        [env_id], estimators, episodes=episodes, seed=seed, batch_size=batch_size, progress=progress,
        keep_trajectories=keep_trajectories, sweep=sweep, **env_kwargs,
    )[env_id]


def evaluate_tasks(
    env_ids: Sequence[str],
    estimators: Sequence[str] | Mapping[str, EstimatorFactory],
    episodes: int = 20,
    seed: int = 0,
    batch_size: int = 64,
    progress: bool = False,
    keep_trajectories: bool = False,
    sweep: SweepConfig | None = None,
    **env_kwargs: Any,
) -> dict[str, EvaluationResult]:
    """`evaluate` on several env ids as one sweep (every unit of every task at once on Ray).

    Returns ``{env_id: EvaluationResult}``; the arguments are those of `evaluate`.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if isinstance(estimators, Mapping):
        factories: dict[str, EstimatorFactory | None] = dict(estimators)
    else:
        unknown = [name for name in estimators if name not in ESTIMATORS]
        if unknown:
            raise ValueError(f"unknown estimator {unknown[0]!r}; available: {sorted(ESTIMATORS)}")
        factories = {name: None for name in estimators}  # resolved by name where the unit runs
    chunk = sweep.chunk_episodes if sweep is not None else None
    reports = {env_id: _reports_per_episode(env_id, env_kwargs) if progress else 0 for env_id in env_ids}
    units = {
        env_id: evaluation_units(env_id, factories, episodes, seed, batch_size, chunk, keep_trajectories,
                                 env_kwargs, reports[env_id])
        for env_id in env_ids
    }
    everything = [u for task in units.values() for u in task]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        desc = env_ids[0].split("/")[-1] if len(env_ids) == 1 else f"{len(env_ids)} tasks"
        bar = tqdm(total=sum(u.work for u in everything), unit="report", desc=desc)
    try:
        outcome = run_units(everything, sweep, bar)
    finally:
        if bar is not None:
            bar.close()
    meta = provenance()
    if sweep is not None:
        meta["sweep"] = "ray " + (sweep.ray_address or "local") if sweep.ray else "serial"
        meta["unit_code_versions"] = ", ".join(outcome.code_versions)
    return {
        env_id: assemble_evaluation(env_id, list(factories), units[env_id], outcome, episodes, seed, env_kwargs, meta)
        for env_id in env_ids
    }


def _reports_per_episode(env_id: str, env_kwargs: Mapping[str, Any]) -> int:
    probe = gym.make(env_id, **env_kwargs)
    try:
        return int(probe.unwrapped.engine.T)
    finally:
        probe.close()


# ---------------------------------------------------------------------- work units
@dataclass(frozen=True, eq=False)
class EvaluationUnit:
    """One estimator on ``episodes`` episodes from seed ``seed_start`` of one env: a unit of
    `baselines.sweep`, run as whole batches of ``batch_size`` exactly as `evaluate` runs them.

    ``factory`` (not part of the spec) overrides the estimator's lookup by name in
    `ESTIMATORS`; ``reports_per_episode`` only sizes the progress bar.
    """

    env_id: str
    estimator: str
    seed_start: int
    episodes: int
    batch_size: int
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    keep_trajectories: bool = False
    factory: EstimatorFactory | None = None
    reports_per_episode: int = 0

    def spec(self) -> dict[str, Any]:
        if self.factory is None:
            target, kwargs = ESTIMATORS[self.estimator]
            source = f"{target} {canonical_kwargs(kwargs)}"
        else:
            source = f"factory {getattr(self.factory, '__module__', '?')}.{getattr(self.factory, '__qualname__', repr(self.factory))}"
        return {
            "kind": "evaluation", "env_id": self.env_id, "env_kwargs": canonical_kwargs(self.env_kwargs),
            "estimator": self.estimator, "estimator_source": source, "seed_start": self.seed_start,
            "episodes": self.episodes, "seeds": [self.seed_start, self.seed_start + self.episodes - 1],
            "batch_size": self.batch_size, "keep_trajectories": self.keep_trajectories,
        }

    @property
    def name(self) -> str:
        last = self.seed_start + self.episodes - 1
        return f"{self.env_id.split('/')[-1]}__{self.estimator}__seeds{self.seed_start}-{last}__{spec_digest(self.spec())}"

    @property
    def label(self) -> str:
        return f"{self.estimator} seeds {self.seed_start}-{self.seed_start + self.episodes - 1}"

    @property
    def work(self) -> int:
        return self.episodes * self.reports_per_episode

    def execute(self, progress: Any = None) -> UnitOutput:
        """Run the unit's batches; arrays ``errors``, ``nees``, ``phases`` (and ``estimates``,
        ``truths``) over its episodes, and per batch its time, calls and diagnostics."""
        factory = self.factory or estimator_factory(self.estimator)
        runs = []
        for start, envs in batch_envs(self.env_id, self.seed_start, self.episodes, self.batch_size, self.env_kwargs):
            runs.append(run_episodes(envs, factory, start, progress))
        keys = _TRAJECTORY_KEYS if self.keep_trajectories else _SCORE_KEYS
        arrays = {key: np.concatenate([r[key] for r in runs]) for key in keys}
        batches = [
            {"episodes": int(r["errors"].shape[0]), "seconds": r["seconds"], "calls": r["calls"],
             "episode_steps": r["episode_steps"], "diagnostics": _numeric(r["diagnostics"])}
            for r in runs
        ]
        return UnitOutput(arrays=arrays, meta={"batches": batches})


_SCORE_KEYS = ("errors", "nees", "phases")
_TRAJECTORY_KEYS = _SCORE_KEYS + ("estimates", "truths")


def _numeric(diagnostics: Mapping[str, Any]) -> dict[str, float]:
    """The numeric diagnostics (all that `merge_diagnostics` uses), as JSON-exact floats."""
    return {k: float(v) for k, v in diagnostics.items() if isinstance(v, (int, float, np.integer, np.floating))}


def evaluation_units(
    env_id: str,
    estimators: Mapping[str, EstimatorFactory | None],
    episodes: int,
    seed: int,
    batch_size: int = 64,
    chunk_episodes: int | None = None,
    keep_trajectories: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
    reports_per_episode: int = 0,
) -> list[EvaluationUnit]:
    """The (estimator, seed-chunk) units of one `evaluate` call, estimators in the given order.

    Chunks are whole batches (`baselines.sweep.seed_chunks`), so the units reproduce the
    serial run; ``chunk_episodes=None`` makes one unit per batch.
    """
    chunks = seed_chunks(seed, episodes, batch_size, chunk_episodes)
    batch = min(batch_size, episodes)
    return [
        EvaluationUnit(env_id, name, start, size, batch, dict(env_kwargs or {}), keep_trajectories, factory,
                       reports_per_episode)
        for name, factory in estimators.items() for start, size in chunks
    ]


def assemble_evaluation(
    env_id: str,
    estimators: Sequence[str],
    units: Sequence[EvaluationUnit],
    outcome: SweepOutcome,
    episodes: int,
    seed: int,
    env_kwargs: Mapping[str, Any],
    meta: dict[str, str],
) -> EvaluationResult:
    """Score each estimator from its units' per-episode arrays, batch by batch as `evaluate`
    does serially (so the metrics are identical); an estimator with a failed unit is left
    out of ``estimators`` and its failed units are listed in ``failures``."""
    results: dict[str, EstimatorResult] = {}
    trajectories: dict[str, dict[str, np.ndarray]] = {}
    failures: dict[str, str] = {}
    for name in estimators:
        mine = sorted((u for u in units if u.estimator == name), key=lambda u: u.seed_start)
        failed = {u.name: outcome.failures[u.name] for u in mine if u.name in outcome.failures}
        if failed:
            failures.update(failed)
            continue
        runs = []
        for unit in mine:
            output = outcome.outputs[unit.name]
            offset = 0
            for batch in output.meta["batches"]:
                rows = slice(offset, offset + batch["episodes"])
                offset += batch["episodes"]
                runs.append({**{k: v[rows] for k, v in output.arrays.items()}, **batch})
        results[name] = _score(name, runs, seed)
        if mine and mine[0].keep_trajectories:
            trajectories[name] = {key: np.concatenate([r[key] for r in runs]) for key in ("estimates", "truths", "phases")}
    return EvaluationResult(
        env_id=env_id, env_kwargs={k: repr(v) for k, v in env_kwargs.items()}, episodes=episodes, seed=seed,
        estimators=results, provenance=dict(meta), trajectories=trajectories, failures=failures,
    )
