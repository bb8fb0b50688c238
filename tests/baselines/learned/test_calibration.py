"""Every shipped learned estimator's covariance is calibrated on held-out episodes of the env it was trained on.

Reference: the chi-square distribution with 2n degrees of freedom, which the NEES of a
calibrated Gaussian estimate follows. Held-out: test seeds 0, 1, ... (training draws from
1,000,000 on, validation from 500,000), scored by the harness (`psdse_harness.evaluate`),
which reads the truth from the engine, as for every estimator.

Two checks per estimator: the mean NEES lies within a factor of the state dimension (an
over- or under-confident covariance moves it by the square of its error), and the share of
reports whose NEES lies inside the chi-square 95 % region (coverage of the 95 % ellipsoid)
is near 95 %. The bounds are loose enough for a network fitted on a few hundred training
episodes and tight enough that a covariance off by a factor of 2 in standard deviation
(4 in NEES) fails both. The coverage check applies to the tasks with Gaussian PMU noise
only: a right covariance of Student-t errors has the right mean NEES but not the chi-square
coverage.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.stats import chi2

pytest.importorskip("torch")

from baselines.learned.checkpoint import CHECKPOINT_DIR, CheckpointError, shipped_checkpoint  # noqa: E402
from psdse_harness.evaluate import run_episodes  # noqa: E402
from psdse_harness.estimators import estimator_factory  # noqa: E402
from psdse_harness.sweep import batch_envs  # noqa: E402

#: Every shipped checkpoint, as ``(env id, kind)`` from its file name ``<EnvName>-<kind>.pt``.
SHIPPED = [
    (f"psdse_gym/{path.stem.rsplit('-', 1)[0]}", path.stem.rsplit("-", 1)[1])
    for path in sorted(CHECKPOINT_DIR.glob("*.pt"))
]
#: Held-out test episodes (seeds 0..EPISODES-1).
EPISODES = 16
#: Mean NEES / state dimension within these factors.
NEES_RATIO_BOUNDS = (0.5, 2.0)
#: Coverage of the chi-square 95 % region, within these shares.
COVERAGE_BOUNDS = (0.85, 0.995)
#: A covariance too small by this factor in standard deviation must fail (the test can fail).
MISCALIBRATION = 2.0


#: Those whose task has Gaussian PMU noise: on HeavyTail (Student-t noise) the errors are not
#: Gaussian, so a right covariance still gives the right mean NEES but not chi-square coverage.
SHIPPED_GAUSSIAN_NOISE = [(env_id, kind) for env_id, kind in SHIPPED if "HeavyTail" not in env_id]


@functools.lru_cache(maxsize=None)
def _scores(env_id: str, kind: str) -> tuple[np.ndarray, int]:
    try:
        shipped_checkpoint(kind, env_id)
    except CheckpointError as exc:
        pytest.fail(f"no shipped {kind} checkpoint for {env_id}: {exc}")
    for start, envs in batch_envs(env_id, 0, EPISODES, EPISODES, {}):  # one batch
        run = run_episodes(envs, estimator_factory(kind), start)
    return run["nees"], run["errors"].shape[-1]


def test_every_kind_ships_for_the_clean_task():
    assert {kind for env_id, kind in SHIPPED if env_id == "psdse_gym/WSCC9-Clean-v1"} == {"gru", "kalmannet"}


def _label(pair: tuple[str, str]) -> str:
    return f"{pair[0].split('/')[-1]}-{pair[1]}"


def _params(pairs: list[tuple[str, str]]) -> list:
    """The Clean checkpoints in the default suite, the others (seconds each) in the slow set."""
    return [
        pytest.param(p, id=_label(p), marks=() if p[0] == "psdse_gym/WSCC9-Clean-v1" else pytest.mark.slow)
        for p in pairs
    ]


@pytest.fixture(scope="module", params=_params(SHIPPED))
def held_out(request):
    env_id, kind = request.param
    return f"{kind} on {env_id}", *_scores(env_id, kind)


@pytest.fixture(scope="module", params=_params(SHIPPED_GAUSSIAN_NOISE))
def held_out_gaussian_noise(request):
    env_id, kind = request.param
    return f"{kind} on {env_id}", *_scores(env_id, kind)


def test_mean_nees_is_near_the_state_dimension(held_out):
    kind, nees, dof = held_out
    ratio = float(np.mean(nees)) / dof
    assert NEES_RATIO_BOUNDS[0] < ratio < NEES_RATIO_BOUNDS[1], f"{kind}: mean NEES / dof = {ratio:.2f}"
    assert not NEES_RATIO_BOUNDS[0] < ratio * MISCALIBRATION**2 < NEES_RATIO_BOUNDS[1]


def test_the_95_percent_ellipsoid_covers_about_95_percent(held_out_gaussian_noise):
    kind, nees, dof = held_out_gaussian_noise
    inside = nees <= chi2.ppf(0.95, dof)
    coverage = float(np.mean(inside))
    assert COVERAGE_BOUNDS[0] < coverage < COVERAGE_BOUNDS[1], f"{kind}: coverage {coverage:.3f}"
    shrunk = float(np.mean(nees * MISCALIBRATION**2 <= chi2.ppf(0.95, dof)))
    assert not COVERAGE_BOUNDS[0] < shrunk < COVERAGE_BOUNDS[1]
