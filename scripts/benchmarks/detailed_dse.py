"""Bench section ``detailed-dse``: one EKF (exact and interval-averaged transition Jacobian) and one
UKF report on the 39-bus detailed system (the exact estimator model: 10 GENROU machines, 9 exciters
and governors, 123 states) at batch 1 and batch 64, against the real-time budget of one report at
60 reports/s."""

from __future__ import annotations

import gymnasium as gym

import psdse_gym  # noqa: F401  (registers the ids)
from baselines import EKF, UKF
from benchmarks.common import BenchArgs, Table, median_time_s, yes

#: One report at 60 reports/s, ms.
_BUDGET_MS = 1000.0 / 60.0
_FULL = ("psdse_gym/NewEngland39Detailed-Clean-v1", (1, 64))
_QUICK = ("psdse_gym/Kundur-Clean-v1", (1, 8))
_SEED = 21
#: (label, estimator class, its keyword arguments, why a report of it misses the budget: a template
#: of the batch ``b`` and the states ``n``); the label names the row.
_ESTIMATORS = (
    ("EKF", EKF, {}, "{b} x {n} complex rows through 32 derivative evaluations; the averaged F or a hand-written "
     "Jacobian per model is what would bring it under the budget"),
    ("EKF (averaged F)", EKF, {"jacobian": "averaged"}, "f on {b} rows, one derivative evaluation on {b} x {n3} "
     "complex rows and {b} {n} x {n} matrix exponentials; at batch 1 it is numpy call overhead (a compiled "
     "derivative would remove it), at larger batches the per-row work of the derivative"),
    ("UKF", UKF, {}, "{b} x {sigmas} sigma points through 32 derivative evaluations; a compiled derivative is what "
     "would bring it under the budget"),
)


def _report_ms(env_id: str, cls, kwargs: dict, batch: int, repeats: int) -> tuple[float, int]:
    """Median ms of one ``estimate`` call (predict over a report and update) on ``batch`` episodes."""
    envs = gym.make_vec(env_id, num_envs=batch, vectorization_mode="vector_entry_point", episode_length_s=0.5)
    obs, info = envs.reset(seed=_SEED)
    estimator = cls.from_env(envs, **kwargs)
    estimator.reset(obs, info)
    obs, *_ = envs.step(estimator.estimate(obs))
    return 1e3 * median_time_s(lambda: estimator.estimate(obs), repeats), envs.unwrapped.model.n_states


def bench_detailed_dse(args: BenchArgs) -> Table:
    env_id, batches = _QUICK if args.quick else _FULL
    table = Table(
        f"Detailed DSE: one report of {env_id.split('/')[-1]} (exact estimator model), against "
        f"{_BUDGET_MS:.1f} ms (60 reports/s)",
        ["estimator", "batch", "states", "ms / report (batched call)", "ms / episode-report", "real time"],
    )
    missed = []  # a note per row over the budget, after the note on where the time goes
    for label, cls, kwargs, why in _ESTIMATORS:
        for batch in batches:
            # batch 1 is a few tens of ms a call and the most exposed to a shared machine: more repeats
            repeats = max(3, args.repeats // 4) if batch > 1 else max(15, args.repeats)
            ms, n_states = _report_ms(env_id, cls, kwargs, batch, repeats)
            per_episode = ms / batch
            table.rows.append([label, batch, n_states, ms, per_episode, yes(per_episode <= _BUDGET_MS)])
            if per_episode > _BUDGET_MS:
                reason = why.format(b=batch, n=n_states, n3=3 * n_states, sigmas=2 * n_states + 1)
                missed.append(f"missed: {label} at batch {batch}, {per_episode:.1f} ms per episode-report: {reason}")
    table.notes.append(
        "where the time goes: f is 32 RK4 derivative evaluations per report (8 sub-steps), each a network solve "
        "and every machine and control model; the EKF's F runs f on N complex copies of each state (complex step, "
        "N = the states); the averaged F runs f once and one derivative evaluation on 3N complex copies (the "
        "states at the report's start, middle and end) and an N x N matrix exponential; the UKF runs f on its "
        "2N + 1 sigma points"
    )
    table.notes.extend(missed)
    return table

