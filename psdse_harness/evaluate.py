"""Evaluation harness: every estimator on the same seeded episodes, scored the same way.

`evaluate` runs each estimator over ``episodes`` episodes of an env id through the native
vector env (episode j is seeded ``seed + j``, so every estimator meets the same
disturbances, noise and priors), and returns per-episode and aggregate metrics: RMSE of
the rotor angles (rad and deg) and speeds (rad/s), overall and per phase (pre-fault,
fault, post-fault), NEES (mean, and the share of reports whose episode-averaged NEES lies
in the 95 % chi-square band), the Gaussian negative log-likelihood per report, divergence
rate and wall time per estimator step.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from psdse_harness.estimators import ESTIMATORS, EstimatorFactory, estimator_factory, resolve_estimators
from psdse_harness.progress import progress_bar
from psdse_harness.provenance import provenance
from psdse_harness.results import EstimatorResult, EvaluationResult
from psdse_harness.sweep import SweepConfig, SweepOutcome, batch_envs, run_units, seed_chunks
from psdse_harness.units import UnitOutput, spec_digest
from psdse_gym import metrics
from psdse_gym.envs.registration import canonical_kwargs
from psdse_gym.envs.report_engine import action_error
from psdse_gym.envs.view import EstimatorView
from psdse_gym.errors import PsdseError

class EvaluationError(PsdseError):
    """An evaluation was asked for on an env that would show estimators the truth."""


def check_scored_env(envs: Any) -> None:
    """Refuse an env that reveals the truth in its step info (``reveal_truth=True``)."""
    if getattr(envs.unwrapped.config, "reveal_truth", False):
        raise EvaluationError(
            "this env was made with reveal_truth=True (every step's info holds the true state): it is for supervised "
            "learning only and cannot be scored; make it without reveal_truth"
        )


def run_episodes(
    envs: Any, factory: EstimatorFactory, seed: int, progress: Any = None
) -> dict[str, Any]:
    """Run one estimator over one batch of episodes of the vector env ``envs``.

    The estimator is built from an `EstimatorView` of ``envs`` and given only observations
    (and the reset info). The harness is the referee: it reads each report's true state from
    the env's engine to score the estimate and its covariance there (NEES needs the
    covariance of that report), and checks its errors against the truth the env tells at the
    episode's end.

    Returns the per-report errors of the rotor angles (rad) and speeds (rad/s) ``(E, T, 2n)``
    (on a detailed env, those of its state: `DetailedEpisodeEngine.to_angle_speed`), NEES and
    NLL ``(E, T)`` over the scored states (``engine.scored_index``: the whole state but on a
    detailed env whose estimator model holds states the truth has not; NaN without a
    covariance) and their number ``nees_dof`` ``(E,)``, phases ``(E, T)`` (indices into
    `PHASES`), estimates ``(E, T, N)``, variances ``(E, T, N)`` (the covariance's diagonal; NaN
    without one), truths ``(E, T, N)`` and the estimator's time.
    """
    check_scored_env(envs)
    obs, info = envs.reset(seed=seed)
    estimator = factory(EstimatorView(envs))
    engine = envs.unwrapped.engine
    truth = engine.x_true  # the referee's copy of every report's true state
    scored = engine.scored_index  # the states the truth has (a detailed estimator model may hold others)
    n_reports = envs.unwrapped.n_reports
    e = envs.num_envs
    d = envs.single_action_space.shape[0]
    errors = np.empty((e, n_reports, d))
    estimates = np.empty((e, n_reports, d))
    variances = np.full((e, n_reports, d), np.nan)
    nees = np.full((e, n_reports), np.nan)
    nll = np.full((e, n_reports), np.nan)
    elapsed = 0.0
    step_info: dict[str, Any] = {}
    for k in range(n_reports):
        start = time.perf_counter()
        action = estimator.reset(obs, info) if k == 0 else estimator.estimate(obs)
        elapsed += time.perf_counter() - start
        action = np.asarray(action, dtype=float).reshape(e, d)
        cov = getattr(estimator, "covariance", None)
        errors[:, k] = action_error(action, truth[:, k], engine.angle_index)  # as the env scores it
        estimates[:, k] = action
        if cov is not None:
            cov = np.asarray(cov).reshape(e, d, d)
            if len(scored) < d:  # the block of the scored states
                nees[:, k], nll[:, k] = metrics.nees_and_nll(errors[:, k, scored], cov[:, scored][:, :, scored])
            else:
                nees[:, k], nll[:, k] = metrics.nees_and_nll(errors[:, k], cov)
            variances[:, k] = np.diagonal(cov, axis1=1, axis2=2)
        obs, _, _, _, step_info = envs.step(action)
        if progress is not None:
            progress.update(e)
    if not np.array_equal(errors, step_info["errors"], equal_nan=True):
        raise EvaluationError("the referee's errors differ from the truth the env told at the episode's end")
    diagnostics = dict(getattr(estimator, "diagnostics", {}) or {})
    return {
        "errors": engine.to_angle_speed(errors), "nees_dof": np.full(e, len(scored)), "nees": nees, "nll": nll,
        "phases": np.asarray(step_info["phases"]), "estimates": estimates, "variances": variances,
        "truths": np.asarray(step_info["true_states"]), "seconds": elapsed, "calls": n_reports,
        "episode_steps": n_reports * e, "diagnostics": diagnostics,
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
    nll = np.concatenate([r["nll"] for r in runs])
    phases = np.concatenate([r["phases"] for r in runs])
    # The NEES is over the estimator's whole state (a detailed model's N, not the 2n scored here).
    dof = int(runs[0]["nees_dof"][0]) if "nees_dof" in runs[0] else errors.shape[-1]
    delta, omega = metrics.angle_and_speed_rmse(errors)
    in_band, band = metrics.nees_in_band_share(nees, dof)
    seconds = sum(r["seconds"] for r in runs)
    calls = sum(r["calls"] for r in runs)
    episode_steps = sum(r["episode_steps"] for r in runs)
    diagnostics = merge_diagnostics([r["diagnostics"] for r in runs], [r["episode_steps"] for r in runs])
    episodes = metrics.episode_rows(errors, nees, phases, seed, nll)
    delta_ci = metrics.pooled_rmse_interval([row["rmse_delta_deg"] for row in episodes])
    omega_ci = metrics.pooled_rmse_interval([row["rmse_omega_rad_s"] for row in episodes])
    band_ci = metrics.episode_bootstrap(lambda idx: metrics.nees_in_band_share(nees[idx], dof)[0], len(episodes))
    episode_nll = np.array([row["nll_mean"] for row in episodes])
    nll_ci = (metrics.episode_bootstrap(lambda idx: float(np.nanmean(episode_nll[idx])), len(episodes))
              if np.isfinite(episode_nll).any() else (float("nan"), float("nan")))
    return EstimatorResult(
        name=name, rmse_delta_rad=delta, rmse_delta_deg=float(np.rad2deg(delta)), rmse_omega_rad_s=omega,
        rmse_by_phase=metrics.rmse_by_phase(errors, phases), nees_mean=metrics.mean_nees(nees), nees_dof=dof,
        nees_in_band_share=in_band, nees_band=band, divergence_rate=float(np.mean(metrics.diverged(errors))),
        us_per_episode_step=1e6 * seconds / episode_steps if episode_steps else float("nan"),
        us_per_batched_call=1e6 * seconds / calls if calls else float("nan"),
        rmse_delta_deg_ci=delta_ci, rmse_omega_rad_s_ci=omega_ci, nees_in_band_share_ci=band_ci,
        nll_mean=metrics.mean_nll(nll), nll_mean_ci=nll_ci,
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
        A registered id, e.g. ``"psdse_gym/NewEngland39-Paper-v1"``.
    estimators
        Built-in names (`ESTIMATORS`), import targets (``package.module:Name``,
        ``path/to/file.py:Name``, ``label=target``), classes with ``from_env``, factories,
        ``(label, thing)`` pairs, or a mapping label -> any of these
        (`psdse_harness.estimators.resolve_estimators`). Each is built from an
        `EstimatorView` of the env.
    episodes, seed
        Episode j is the vector env's sub-env seeded ``seed + j``.
    batch_size
        Episodes run together in one vector env.
    progress
        Show a progress bar (`psdse_harness.progress.progress_bar`: quiet in a log).
    keep_trajectories
        Also return estimates, the diagonal of the estimator's covariance (``variances``,
        NaN without one) and truths (``result.trajectories[name]``) for plotting.
    sweep
        Run the (estimator, seed-chunk) units through `psdse_harness.sweep` (on Ray, resumable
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
    # Built-in names resolve to None (looked up by name where the unit runs); others to factories.
    factories: dict[str, EstimatorFactory | None] = resolve_estimators(estimators)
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
        desc = env_ids[0].split("/")[-1] if len(env_ids) == 1 else f"{len(env_ids)} tasks"
        bar = progress_bar(total=sum(u.work for u in everything), unit="report", desc=desc)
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
        return int(probe.unwrapped.n_reports)
    finally:
        probe.close()


# ---------------------------------------------------------------------- work units
@dataclass(frozen=True, eq=False)
class EvaluationUnit:
    """One estimator on ``episodes`` episodes from seed ``seed_start`` of one env: a unit of
    `psdse_harness.sweep`, run as whole batches of ``batch_size`` exactly as `evaluate` runs them.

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
            qualname = getattr(self.factory, "__qualname__", repr(self.factory))
            source = f"factory {getattr(self.factory, '__module__', '?')}.{qualname}"
        return {
            "kind": "evaluation",
            "env_id": self.env_id,
            "env_kwargs": canonical_kwargs(self.env_kwargs),
            "estimator": self.estimator,
            "estimator_source": source,
            "seed_start": self.seed_start,
            "episodes": self.episodes,
            "seeds": [self.seed_start, self.seed_start + self.episodes - 1],
            "batch_size": self.batch_size,
            "keep_trajectories": self.keep_trajectories,
        }

    @property
    def name(self) -> str:
        last = self.seed_start + self.episodes - 1
        return (
            f"{self.env_id.split('/')[-1]}__{self.estimator}__seeds{self.seed_start}-{last}__{spec_digest(self.spec())}"
        )

    @property
    def label(self) -> str:
        return f"{self.estimator} seeds {self.seed_start}-{self.seed_start + self.episodes - 1}"

    @property
    def work(self) -> int:
        return self.episodes * self.reports_per_episode

    def execute(self, progress: Any = None) -> UnitOutput:
        """Run the unit's batches; arrays ``errors``, ``nees``, ``nll``, ``phases`` (and ``estimates``,
        ``truths``) over its episodes, and per batch its time, calls and diagnostics."""
        factory = self.factory or estimator_factory(self.estimator)
        runs = []
        for start, envs in batch_envs(self.env_id, self.seed_start, self.episodes, self.batch_size, self.env_kwargs):
            runs.append(run_episodes(envs, factory, start, progress))
        keys = _TRAJECTORY_KEYS if self.keep_trajectories else _SCORE_KEYS
        arrays = {key: np.concatenate([r[key] for r in runs]) for key in keys}
        batches = [
            {
                "episodes": int(r["errors"].shape[0]),
                "seconds": r["seconds"],
                "calls": r["calls"],
                "episode_steps": r["episode_steps"],
                "diagnostics": _numeric(r["diagnostics"]),
            }
            for r in runs
        ]
        return UnitOutput(arrays=arrays, meta={"batches": batches})


_SCORE_KEYS = ("errors", "nees_dof", "nees", "nll", "phases")
_TRAJECTORY_KEYS = _SCORE_KEYS + ("estimates", "variances", "truths")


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

    Chunks are whole batches (`psdse_harness.sweep.seed_chunks`), so the units reproduce the
    serial run; ``chunk_episodes=None`` makes one unit per batch.
    """
    chunks = seed_chunks(seed, episodes, batch_size, chunk_episodes)
    batch = min(batch_size, episodes)
    return [
        EvaluationUnit(
            env_id, name, start, size, batch, dict(env_kwargs or {}), keep_trajectories, factory, reports_per_episode
        )
        for name, factory in estimators.items()
        for start, size in chunks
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
            trajectories[name] = {
                key: np.concatenate([r[key] for r in runs]) for key in ("estimates", "variances", "truths", "phases")
            }
    return EvaluationResult(
        env_id=env_id,
        env_kwargs={k: repr(v) for k, v in env_kwargs.items()},
        episodes=episodes,
        seed=seed,
        estimators=results,
        provenance=dict(meta),
        trajectories=trajectories,
        failures=failures,
    )
