"""Interacting multiple model (IMM) estimator over the candidate networks of an untelemetered task.

Without stage telemetry (the UnknownSwitching tasks) the model cannot know which network an
episode is in, but it offers the set the sampler can produce: ``model.candidates``, a model of
the same episodes whose stage slots are the pre-disturbance network and every candidate fault
and line trip. The IMM (Blom & Bar-Shalom, "The interacting multiple model algorithm for systems
with Markovian switching coefficients", IEEE Trans. Automatic Control 33(8), 1988) runs one EKF
per candidate network ("mode") and mixes them every report by the modes' probabilities, which
the innovations' likelihoods update. The modes switch as a Markov chain: a mode stays with
probability ``1 - switch_probability`` per report and otherwise moves to any other with equal
probability.

Shapes: B episodes, K modes, N states; the bank runs as one EKF over ``B K`` rows (row
``b K + j`` is episode b's mode j), so nothing loops over episodes or modes. Its model holds
every candidate slot for every row (``B K`` rows of K slots), so memory grows as ``B K^2``: the
IMM is meant for the small candidate sets (Kundur's 16 networks, the 9-bus system's); on the
39-bus detailed system's 75 a report would cost 75 EKFs of 123 states.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.base import Estimator, EstimatorError, ModelLike, Report
from baselines.ekf import EKF
from baselines.linalg import cholesky_pd, symmetrize

#: Default probability per report that the network changes: an episode switches twice (the fault,
#: its clearing) in about a hundred reports. Not tuned.
DEFAULT_SWITCH_PROBABILITY = 0.01


class IMM(Estimator):
    """IMM over the candidate networks, one EKF per mode; see the module docstring.

    Parameters
    ----------
    model
        A model with ``candidates`` (an env of an UnknownSwitching task: ``IMM.from_env(env)``).
    switch_probability
        Probability per report that the network changes (to any other candidate, equally).
    **ekf_kwargs
        Passed to each mode's `EKF` (``process_noise_cov``, ``initial_cov``, ...).

    Attributes
    ----------
    mode_probability
        ``(B, K)`` the modes' probabilities after the last report (K = the candidates' stage slots).
    x, P
        The combined estimate ``(B, N)`` and covariance ``(B, N, N)`` (the mixture's mean and spread).
    bank
        The EKF over the ``B K`` episode-mode rows.
    labels
        ``(K,)`` the candidate networks' labels (``model.candidate_labels``; the first is the
        pre-disturbance network).
    """

    def __init__(self, model: ModelLike, *, switch_probability: float = DEFAULT_SWITCH_PROBABILITY,
                 **ekf_kwargs: Any):
        candidates = getattr(model, "candidates", None)
        if candidates is None:
            raise EstimatorError(
                f"IMM needs the candidate networks of a task without stage telemetry (model.candidates); this "
                f"{type(model).__name__} has none: use an UnknownSwitching task"
            )
        if not 0.0 <= float(switch_probability) < 1.0:
            raise EstimatorError(f"switch_probability must be in [0, 1), got {switch_probability!r}")
        super().__init__(model)
        b, k = model.batch_size, candidates.n_stages
        self.n_modes, self.switch_probability = k, float(switch_probability)
        self.labels = tuple(getattr(model, "candidate_labels", ())) or tuple(str(j) for j in range(k))
        stay = 1.0 - self.switch_probability
        move = self.switch_probability / (k - 1) if k > 1 else 0.0
        self.transition = np.full((k, k), move) + np.eye(k) * (stay - move)  # [from, to]
        self.bank = EKF(self._bank_model(), **ekf_kwargs)
        self._bank_started = False
        self.mode_probability = np.zeros((b, k))
        self.x = np.zeros((b, model.n_states))
        self.P = np.tile(np.eye(model.n_states), (b, 1, 1))

    def _bank_model(self) -> Any:
        """The candidates' model with each episode's row repeated K times (row ``b K + j``: mode j)."""
        return self.model.candidates.take(np.repeat(np.arange(self.model.batch_size), self.n_modes))

    # ------------------------------------------------------------ Estimator hooks
    def _initialize(self, rows: NDArray[np.bool_]) -> None:
        """Every episode starts in the pre-disturbance network (mode 0). New episodes (a reset, the
        vector env's autoreset) come with new candidates: the bank's model is taken again."""
        self.bank.model = self._bank_model()
        self.mode_probability[rows] = 0.0
        self.mode_probability[rows, 0] = 1.0
        self.x[rows] = self.model.prior_mean[rows]
        self.P[rows] = self.model.prior_cov[rows]

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        """The interaction step; each mode's EKF predicts inside `_update` (with its own network)."""
        self._mix(~restart)

    def _update(self, report: Report) -> None:
        """Every mode's EKF on the report (its own network), then the modes' probabilities."""
        k = self.n_modes
        bank_obs = {"z": np.repeat(report.z, k, axis=0), "mask": np.repeat(report.mask, k, axis=0),
                    "stage": np.tile(np.arange(k), self.model.batch_size), "t_s": np.repeat(report.t_s, k)}
        if self._bank_started:  # rows at t = 0 (a reset, an autoreset) restart inside the bank
            self.bank.estimate(bank_obs)
        else:
            self.bank.reset(bank_obs)
            self._bank_started = True
        self._weigh()

    def _state(self) -> NDArray[np.float64]:
        return self.x

    def _cov(self) -> NDArray[np.float64]:
        return self.P

    # ------------------------------------------------------------ IMM steps
    def _modes(self, a: NDArray) -> NDArray:
        """``(B K, ...)`` bank rows as ``(B, K, ...)``."""
        return a.reshape(self.model.batch_size, self.n_modes, *a.shape[1:])

    def _mix(self, rows: NDArray[np.bool_]) -> None:
        """The IMM's interaction: each mode's EKF starts the report from the mixture of all modes'
        estimates weighted by the probability of having come from them (rows not restarting)."""
        mu = self.mode_probability[rows]  # (b, K)
        predicted = mu @ self.transition  # c_j = sum_i Pi_ij mu_i, (b, K)
        weight = mu[:, :, None] * self.transition / np.maximum(predicted, 1e-300)[:, None, :]  # mu_{i|j}
        x, P = self._modes(self.bank.x)[rows], self._modes(self.bank.P)[rows]  # (b, K, N), (b, K, N, N)
        residual = self.model.residual_x
        ref = x[:, :1]  # differences taken against one mode's estimate: angles wrap once
        dx = residual(x, ref)  # (b, K_i, N)
        mixed = ref + np.einsum("bij,bin->bjn", weight, dx)  # (b, K_j, N)
        d = residual(x[:, :, None, :], mixed[:, None, :, :])  # x_i - x0_j, (b, K_i, K_j, N)
        d = np.swapaxes(d, 1, 2)  # (b, K_j, K_i, N)
        spread = np.swapaxes(d * np.swapaxes(weight, 1, 2)[..., None], -1, -2) @ d
        P_mixed = np.einsum("bij,bimn->bjmn", weight, P) + spread
        self.mode_probability[rows] = predicted
        index = np.flatnonzero(np.repeat(rows, self.n_modes))
        n = self.model.n_states
        self.bank.x[index] = mixed.reshape(-1, n)
        if not self.bank.P.flags.writeable:  # a bank of information-form EKFs: P is replaced, not edited
            self.bank.P = self.bank.P.copy()
        self.bank.P[index] = symmetrize(P_mixed).reshape(-1, n, n)

    def _weigh(self) -> None:
        """Mode probabilities times each mode's innovation likelihood, then the combined estimate."""
        bank = self.bank
        chol, _, _ = cholesky_pd(bank.S)
        white = np.linalg.solve(chol, bank.y[..., None])[..., 0]
        log_like = -0.5 * np.sum(white**2, axis=-1) - np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=-1)
        log_post = np.log(np.maximum(self.mode_probability, 1e-300)) + self._modes(log_like)
        log_post -= log_post.max(axis=1, keepdims=True)
        mu = np.exp(log_post)
        self.mode_probability = mu / mu.sum(axis=1, keepdims=True)
        x, P = self._modes(bank.x), self._modes(bank.P)
        best = np.argmax(self.mode_probability, axis=1)
        ref = x[np.arange(len(best)), best][:, None]
        dx = self.model.residual_x(x, ref)
        mean = np.einsum("bj,bjn->bn", self.mode_probability, dx)
        self.x = ref[:, 0] + mean
        d = dx - mean[:, None]
        self.P = symmetrize(np.einsum("bj,bjmn->bmn", self.mode_probability, P)
                            + np.einsum("bj,bjm,bjn->bmn", self.mode_probability, d, d))
