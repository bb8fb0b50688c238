"""Estimators as agents: EKF and UKF (native, batched numpy) and filterpy-backed references.

``EKF.from_env(env)`` builds a filter from ``env.unwrapped.model``; ``reset(obs, info)``
starts the episodes, ``estimate(obs)`` returns the action. See `baselines.base`.
"""

from baselines.base import (
    Estimator, EstimatorError, KalmanEstimator, NoiseSettings, Report, new_diagnostics, read_observation,
)
from baselines.ekf import EKF
from baselines.filterpy_ref import FilterpyEKF, FilterpyUKF
from baselines.sigma_points import MerweSigmaPoints, SymmetricSigmaPoints
from baselines.ukf import UKF

__all__ = [
    "EKF", "Estimator", "EstimatorError", "FilterpyEKF", "FilterpyUKF", "KalmanEstimator", "MerweSigmaPoints",
    "NoiseSettings", "Report", "SymmetricSigmaPoints", "UKF", "new_diagnostics", "read_observation",
]
