"""Extended Kalman filter over a batch of episodes (numpy, no loop over episodes).

Model (per episode, one report interval)::

    x_k = f(x_{k-1}, stage_{k-1}) + w_k,   w_k ~ N(0, Q)
    z_k = h(x_k, stage_k) + v_k,           v_k ~ N(0, R), R diagonal

f is the model's RK4 transition over the report interval and F its exact Jacobian through
the RK4 sub-steps (`SystemModel.f_jacobian`), so the filter linearizes the map it predicts
with. The process noise enters the state additively, ``L = d f / d w = I``, so the
``L Q L^T`` of the textbook time update is Q itself (the paper's print drops L^T).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from baselines.base import KalmanEstimator, ModelLike, Report
from baselines.linalg import cho_solve, cholesky_pd, mT, symmetrize



class EKF(KalmanEstimator):
    """Extended Kalman filter, batched over the model's episodes.

    Parameters
    ----------
    model
        The `SystemModel` (``EKF.from_env(env)`` reads ``env.unwrapped.model``).
    process_noise_cov, measurement_noise_cov, initial_cov
        Overrides of Q, R and the initial covariance (see `KalmanEstimator`).

    Attributes
    ----------
    x, P, x_prior, P_prior, x_post, P_post, K, y
        As in `KalmanEstimator` (filterpy's names).
    F
        Transition Jacobian of the last prediction, ``(B, 2n, 2n)``.
    H
        Measurement Jacobian of the last update with the rows of channels that did not
        arrive zeroed, ``(B, m, 2n)``.

    Notes
    -----
    Time update: ``x^- = f(x^+)``, ``P^- = F P^+ F^T + Q`` (symmetrized).

    Measurement update, textbook form (Simon 2006, eq. 13.48)::

        y = z - h(x^-)          (angle channels wrapped to (-pi, pi], `SystemModel.residual_z`)
        S = H P^- H^T + R,   K = P^- H^T S^-1,   x^+ = x^- + K y
        P^+ = (I - K H) P^- (I - K H)^T + K R K^T          (Joseph form: stays symmetric PSD
                                                            for any K, unlike (I - K H) P^-)

    Missing channels. Only the channels in the observation mask may enter. Dropping them
    changes the measurement dimension per episode, which would break the batch; instead the
    rows of H and entries of y of the missing channels are set to zero. A zero row of H
    with zero residual carries no information: the missing channel's column of K is then
    zero, whatever its R entry, so the update is exactly the one with the sub-vector of
    delivered channels (tests hold it to the filterpy version that passes the sub-vector).

    How K is computed. S is m x m (98 on the 39-bus system) while the state has 2n = 20
    entries; factoring S dominates the cost of a batched step. With ``P^- = C C^T``
    (Cholesky) and ``D = R^(1/2)`` (diagonal), ``G = D^-1 H C`` gives ``S = D (I + G G^T) D``,
    and the push-through identity ``G^T (I + G G^T)^-1 = (I + G^T G)^-1 G^T`` gives::

        K = C M^-1 G^T D^-1,     M = I + G^T G   (2n x 2n, eigenvalues >= 1)

    so the only factorizations are the Cholesky factors of P^- and of M, and M is always
    well conditioned. ``S`` is available as a property for inspection.
    """

    def __init__(
        self,
        model: ModelLike,
        *,
        process_noise_cov: NDArray | None = None,
        measurement_noise_cov: NDArray | None = None,
        initial_cov: NDArray | None = None,
    ):
        super().__init__(
            model, process_noise_cov=process_noise_cov, measurement_noise_cov=measurement_noise_cov,
            initial_cov=initial_cov,
        )
        b, n, m = model.batch_size, model.n_states, model.n_channels
        self.F = np.tile(np.eye(n), (b, 1, 1))
        self.H = np.zeros((b, m, n))

    @property
    def S(self) -> NDArray[np.float64]:
        """Innovation covariance of the last update, ``H P^- H^T + R``, ``(B, m, m)``.

        Missing channels have zero rows and columns except their R entry on the diagonal.
        """
        return symmetrize(self.H @ self.P_prior @ mT(self.H) + np.diag(self.r_var))

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        x_prior, F = self.model.f_jacobian(self.x, stage)
        self.F = F
        self.x_prior = x_prior
        self.P_prior = symmetrize(F @ self.P @ mT(F) + self.Q)  # L Q L^T = Q: additive noise
        self._keep_restarted(restart)

    def _update(self, report: Report) -> None:
        model, mask = self.model, report.mask
        x = self.x_prior
        chol_p, P, repaired = cholesky_pd(self.P_prior)
        self.P_prior = P
        self.diagnostics["pd_recoveries"] += int(repaired.sum())

        # Missing channels: zero rows of H and zero residuals (see Notes).
        H = model.h_jacobian(x, report.stage) * mask[..., None]
        y = np.where(mask, model.residual_z(report.z, model.h(x, report.stage)), 0.0)
        r = self.r_var
        sigma_inv = 1.0 / np.sqrt(r)

        G = (H @ chol_p) * sigma_inv[:, None]  # D^-1 H C, (B, m, 2n)
        M = np.eye(model.n_states) + mT(G) @ G  # I + G^T G >= I, always PD
        chol_m = np.linalg.cholesky(M)
        m_inv_ct = cho_solve(chol_m, mT(chol_p))  # M^-1 C^T
        K = mT(G @ m_inv_ct) * sigma_inv  # (C M^-1 G^T) D^-1, (B, 2n, m)

        i_kh = np.eye(model.n_states) - K @ H
        self.x = x + (K @ y[..., None])[..., 0]
        self.P = symmetrize(i_kh @ P @ mT(i_kh) + (K * r) @ mT(K))  # Joseph form
        self.H, self.K, self.y = H, K, y
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
