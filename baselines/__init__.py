"""Estimators as agents: EKF, UKF, CKF, EnKF, PF, a robust UKF, an EKF with unknown inputs and an
IMM over the candidate networks (native, batched numpy),
their decentralized per-machine variants DEKF and DUKF (`baselines.decentralized`), and
filterpy-backed references.

``EKF.from_env(env)`` builds a filter from ``env.unwrapped.model``; ``reset(obs, info)``
starts the episodes, ``estimate(obs)`` returns the action. See `baselines.base`.
"""

from baselines.base import (
    Estimator, EstimatorError, KalmanEstimator, NoiseSettings, Report, new_diagnostics, read_observation,
)
from baselines.ckf import CKF
from baselines.decentralized import DEKF, DUKF
from baselines.ekf import EKF
from baselines.ekf_ui import EKFUI
from baselines.enkf import EnKF
from baselines.filterpy_ref import FilterpyCKF, FilterpyEKF, FilterpyEnKF, FilterpyUKF
from baselines.imm import IMM
from baselines.pf import PF
from baselines.robust_ukf import RobustUKF
from baselines.sigma_points import MerweSigmaPoints, SymmetricSigmaPoints
from baselines.ukf import UKF

__all__ = [
    "CKF", "DEKF", "DUKF", "EKF", "EKFUI", "EnKF", "Estimator", "EstimatorError", "FilterpyCKF", "FilterpyEKF",
    "FilterpyEnKF", "FilterpyUKF", "IMM",
    "KalmanEstimator", "MerweSigmaPoints", "NoiseSettings", "PF", "Report", "RobustUKF", "SymmetricSigmaPoints", "UKF",
    "new_diagnostics", "read_observation",
]
