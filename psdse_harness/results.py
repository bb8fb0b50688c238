"""Results of an evaluation: per-estimator metrics with their per-episode rows, the run's
provenance, and their table, JSON and CSV forms (written atomically)."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from psdse_gym.atomic import AtomicSetError, read_atomic_set, write_atomic_set

#: File names of a saved evaluation (`EvaluationResult.save`).
RESULTS_JSON, RESULTS_CSV, RESULTS_MANIFEST = "results.json", "results.csv", "results.manifest.json"


def read_saved(directory: str | Path) -> tuple[dict[str, Any], str]:
    """The results JSON (parsed) and CSV text saved in ``directory`` by `EvaluationResult.save`.

    Raises
    ------
    psdse_gym.atomic.AtomicSetError
        If the pair is incomplete or the two files are not from the same save.
    """
    texts = read_atomic_set(directory, RESULTS_MANIFEST)
    missing = [name for name in (RESULTS_JSON, RESULTS_CSV) if name not in texts]
    if missing:
        raise AtomicSetError(f"{Path(directory) / RESULTS_MANIFEST} does not list {missing}")
    return json.loads(texts[RESULTS_JSON]), texts[RESULTS_CSV]


@dataclass
class EstimatorResult:
    """Metrics of one estimator (aggregate) and its per-episode rows.

    The ``*_ci`` fields are 95 % bootstrap intervals over episodes
    (`psdse_gym.metrics.episode_bootstrap`): a difference between two estimators whose
    intervals overlap is not shown to be real. ``nll_mean`` is the Gaussian negative
    log-likelihood per report (nats; `psdse_gym.metrics.gaussian_nll`), NaN for an estimator
    that gives no covariance.
    """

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
    rmse_delta_deg_ci: tuple[float, float] = (float("nan"), float("nan"))
    rmse_omega_rad_s_ci: tuple[float, float] = (float("nan"), float("nan"))
    nees_in_band_share_ci: tuple[float, float] = (float("nan"), float("nan"))
    nll_mean: float = float("nan")
    nll_mean_ci: tuple[float, float] = (float("nan"), float("nan"))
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
    #: Per estimator: estimates, variances (the covariance's diagonal, NaN without one), truths
    #: ``(E, T, 2n)`` and phases ``(E, T)``, when kept.
    trajectories: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    #: Unit name -> error, for the units of a sweep that kept failing (their estimators are
    #: missing from ``estimators``).
    failures: dict[str, str] = field(default_factory=dict)

    def table(self) -> str:
        """A plain-text results table."""
        head = ["estimator", "δ RMSE (deg) [95 % CI]", "Δω RMSE (rad/s) [95 % CI]", "δ post-fault (deg)",
                "NEES mean", "NEES in band", "NLL [95 % CI]", "diverged", "µs/step"]
        rows = []
        for r in self.estimators.values():
            post = r.rmse_by_phase.get("post-fault", {}).get("delta_deg", float("nan"))
            delta, omega, nll = _interval_cells(r)
            rows.append([
                r.name, delta, omega, f"{post:.4f}",
                f"{r.nees_mean:.2f} (dof {r.nees_dof})", f"{100 * r.nees_in_band_share:.0f} %",
                nll, f"{100 * r.divergence_rate:.0f} %", f"{r.us_per_episode_step:.1f}",
            ])
        widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
        lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
        lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
        return "\n".join(lines)

    def markdown(self) -> str:
        """The results as a Markdown table, one row per estimator (the README's results tables)."""
        env = self.env_id.split("/")[-1]
        lines = [
            "| env | estimator | δ RMSE (deg) [95 % CI] | Δω RMSE (rad/s) [95 % CI] | mean NEES (dof) "
            "| NEES in the 95 % band | NLL per report [95 % CI] | diverged | µs/step |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in self.estimators.values():
            delta, omega, nll = _interval_cells(r)
            lines.append(
                f"| {env} | {r.name} | {delta} | {omega} | {r.nees_mean:.4g} ({r.nees_dof}) "
                f"| {100 * r.nees_in_band_share:.0f} % | {nll} | {100 * r.divergence_rate:.0f} % "
                f"| {r.us_per_episode_step:.0f} |"
            )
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
        """Write ``results.json`` and ``results.csv`` into ``directory`` as a pair: each
        atomically, then ``results.manifest.json`` with their digests (`read_saved` checks it),
        so a crash between the two never passes for a whole pair."""
        if Path(directory).exists() and not Path(directory).is_dir():
            raise AtomicSetError(f"cannot write results into {directory}: it is a file, not a directory")
        paths = write_atomic_set(
            directory, {RESULTS_JSON: self.to_json(), RESULTS_CSV: self.to_csv()}, RESULTS_MANIFEST
        )
        return paths[RESULTS_JSON], paths[RESULTS_CSV]


def _interval_cells(r: EstimatorResult) -> tuple[str, str, str]:
    """δ RMSE (deg), Δω RMSE (rad/s) and NLL, each as ``value [low, high]``, for both tables."""
    (d_lo, d_hi), (w_lo, w_hi), (n_lo, n_hi) = r.rmse_delta_deg_ci, r.rmse_omega_rad_s_ci, r.nll_mean_ci
    return (
        f"{r.rmse_delta_deg:.4f} [{d_lo:.4f}, {d_hi:.4f}]",
        f"{r.rmse_omega_rad_s:.5f} [{w_lo:.5f}, {w_hi:.5f}]",
        f"{r.nll_mean:.2f} [{n_lo:.2f}, {n_hi:.2f}]",
    )


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
