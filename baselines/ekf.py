"""Extended Kalman filter over a batch of episodes (numpy, no loop over episodes).

Model (per episode, one report interval)::

    x_k = f(x_{k-1}, stage_{k-1}) + w_k,   w_k ~ N(0, Q)
    z_k = h(x_k, stage_k) + v_k,           v_k ~ N(0, R), R diagonal

f is the model's RK4 transition over the report interval and F, by default, its exact
Jacobian through the RK4 sub-steps (`SystemModel.f_jacobian`), so the filter linearizes the
map it predicts with; ``jacobian="averaged"`` linearizes once per report instead
(``f_jacobian_averaged``: the exponential of the Jacobian averaged over the report, for large
systems and the detailed models' real-time budget). The
process noise enters the state additively, ``L = d f / d w = I``, so the ``L Q L^T`` of the
textbook time update is Q itself (the paper's print drops L^T).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from baselines.base import EstimatorError, KalmanEstimator, ModelLike, Report
from baselines.linalg import cho_solve, cholesky_pd, information_update, mT, symmetrize

UPDATES = ("standard", "information", "auto")
JACOBIANS = ("exact", "averaged")


class EKF(KalmanEstimator):
    """Extended Kalman filter, batched over the model's episodes.

    Parameters
    ----------
    model
        The `SystemModel` (``EKF.from_env(env)`` reads ``env.unwrapped.model``).
    update
        Measurement-update form: ``"standard"`` (gain and Joseph form, below), ``"information"``
        (`baselines.linalg.information_update`: no product of H with K, cost ``O(m n^2 + n^3)``
        with a small constant) or ``"auto"`` (information whenever the channels are at least as
        many as the state columns H depends on, which every PMU layout gives).
        The two agree to round-off.
    jacobian
        ``"exact"`` (RK4 Jacobian through every sub-step, `SystemModel.f_jacobian`) or
        ``"averaged"`` (`SystemModel.f_jacobian_averaged`: one block exponential of the
        interval-averaged swing Jacobian; it errs by O(T^3) against the exact one, and costs
        ``O(n^3)`` once per report instead of once per sub-step; the tests bound the error at
        60 and 30 reports/s and ``scripts/bench.py --scaling`` times both. On the detailed
        models `DetailedSystemModel.f_jacobian_averaged`: three complex-step derivative
        evaluations and one N x N exponential a report in place of ``4 x substeps`` evaluations;
        ``scripts/bench.py --only detailed-dse`` times both).
    process_noise_cov, measurement_noise_cov, initial_cov, process_noise_std
        Overrides of Q, R and the initial covariance (see `KalmanEstimator`).
    adaptive_process_noise
        Forgetting factor of the innovation-based Q estimate, or None (see `KalmanEstimator`).

    Attributes
    ----------
    x, P, x_prior, P_prior, x_post, P_post, K, y
        As in `KalmanEstimator` (filterpy's names).
    F
        Transition Jacobian of the last prediction, ``(B, 2n, 2n)``.
    H
        Measurement Jacobian of the last update with the rows of channels that did not
        arrive zeroed, ``(B, m, 2n)``.
    K
        Gain of the last update ``(B, 2n, m)``; after an information-form update it is formed
        from its factors on first access.

    Notes
    -----
    Time update: ``x^- = f(x^+)``, ``P^- = F P^+ F^T + Q`` (symmetrized). After an
    information-form update the posterior is held as ``P^+ = W W^T`` too, and the time update
    is ``(F W)(F W)^T + Q``: one product with F (W has a zero block) and a symmetric rank
    update, about 1.25 dense ``N x N`` products where ``F P F^T`` takes 2. ``P`` is then
    read-only, so that it cannot drift from its root: to change it, assign a new array
    (``ekf.P = ekf.P * 2``, which the next time update uses as it is).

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

    Information form (``update="information"``). The same M gives ``P^+ = C M^-1 C^T``
    (= ``(P^-1 + H^T R^-1 H)^-1``) and ``K y = C M^-1 G^T D^-1 y`` directly; since H's speed
    columns are zero and C is lower triangular, only M's leading n x n block differs from
    the identity. Neither K nor the Joseph product is formed; P^+ is a product ``W W^T``,
    symmetric PSD by construction (details in `baselines.linalg.information_update`).
    """

    def __init__(
        self,
        model: ModelLike,
        *,
        process_noise_cov: NDArray | None = None,
        measurement_noise_cov: NDArray | None = None,
        initial_cov: NDArray | None = None,
        process_noise_std: tuple[float, float] | None = None,
        adaptive_process_noise: float | None = None,
        update: Literal["standard", "information", "auto"] = "standard",
        jacobian: Literal["exact", "averaged"] = "exact",
    ):
        if update not in UPDATES:
            raise EstimatorError(f"update must be one of {UPDATES}, got {update!r}")
        if jacobian not in JACOBIANS:
            raise EstimatorError(f"jacobian must be one of {JACOBIANS}, got {jacobian!r}")
        if jacobian == "averaged" and not hasattr(model, "f_jacobian_averaged"):
            raise EstimatorError(
                f"jacobian='averaged' needs a model with f_jacobian_averaged (the swing and detailed models have it); "
                f"{type(model).__name__} has none: use jacobian='exact'"
            )
        super().__init__(
            model, process_noise_cov=process_noise_cov, measurement_noise_cov=measurement_noise_cov,
            initial_cov=initial_cov, process_noise_std=process_noise_std,
        adaptive_process_noise=adaptive_process_noise,
        )
        self.update, self.jacobian = update, jacobian
        b, n, m = model.batch_size, model.n_states, model.n_channels
        self.F = np.tile(np.eye(n), (b, 1, 1))
        self.H = np.zeros((b, m, n))
        # A square root W of the posterior P = W W^T where the information form left one, as
        # its blocks ``(A (B, N, k), C_22 (B, N-k, N-k))`` (or None), and the rows it holds for.
        self._p_root: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._p_root_of: NDArray[np.float64] | None = None  # the P it is the root of (P replaced: stale)
        self._p_root_rows = np.zeros(b, dtype=bool)

    @property
    def S(self) -> NDArray[np.float64]:
        """Innovation covariance of the last update, ``H P^- H^T + R``, ``(B, m, m)``.

        Missing channels have zero rows and columns except their R entry on the diagonal.
        """
        return symmetrize(self.H @ self.P_prior @ mT(self.H) + np.diag(self.r_var))

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        linearize = self.model.f_jacobian if self.jacobian == "exact" else self.model.f_jacobian_averaged
        x_prior, F = linearize(self.x, stage)
        self.F = F
        self.x_prior = x_prior
        if self._p_root is not None and self.P is self._p_root_of and np.all(self._p_root_rows | restart):
            # P = W W^T: F P F^T = (F W)(F W)^T, one product and a symmetric rank update (exactly
            # symmetric) in place of two products; restarted rows are overwritten below.
            left, c22 = self._p_root
            k = left.shape[-1]
            fw = np.concatenate([F @ left, F[..., k:] @ c22], axis=-1)  # F W, W = [A, [0; C_22]]
            self.P_prior = fw @ mT(fw) + self.Q
        else:
            self.P_prior = symmetrize(F @ self.P @ mT(F) + self.Q)  # L Q L^T = Q: additive noise
        self._keep_restarted(restart)

    def _initialize(self, rows: NDArray[np.bool_]) -> None:
        if not self.P.flags.writeable:  # held with its root after an information-form update
            self.P = self.P.copy()
        super()._initialize(rows)
        self._p_root_rows[rows] = False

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
        n_lead = _leading_columns(H)
        if self.update == "information" or (self.update == "auto" and model.n_channels >= n_lead):
            dx, P_post, gain = information_update(chol_p, H[..., :n_lead], y, r)
            # A row with nothing delivered keeps its prediction exactly (as the standard form does).
            delivered = mask.any(axis=1)[:, None, None]
            self.P = np.where(delivered, P_post, P)
            self.x = x + dx
            self.set_factored_gain(gain)
            # The posterior's square root: P^+ = A A^T + C_2 C_2^T (`information_update`), so
            # W = [A, C_2] with C_2 = [0; C_22]. A row with nothing delivered has G = 0, M = I and
            # A = C_1: W is its prior's factor C, as its kept P^- asks.
            self._p_root = (gain.a, chol_p[..., n_lead:, n_lead:])
            self._p_root_of, self._p_root_rows[:] = self.P, True
            self.P.flags.writeable = False
        else:
            self.x, self.P, self.K = self._standard_update(x, chol_p, P, H, y, r)
            self._p_root_rows[:] = False
        self.H, self.y = H, y
        self.x_post, self.P_post = self.x.copy(), self.P.copy()

    def _standard_update(
        self, x: NDArray, chol_p: NDArray, P: NDArray, H: NDArray, y: NDArray, r: NDArray
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(x^+, P^+, K)`` of the gain-and-Joseph-form update (see Notes)."""
        sigma_inv = 1.0 / np.sqrt(r)
        G = (H @ chol_p) * sigma_inv[:, None]  # D^-1 H C, (B, m, 2n)
        M = np.eye(self.model.n_states) + mT(G) @ G  # I + G^T G >= I, always PD
        chol_m = np.linalg.cholesky(M)
        m_inv_ct = cho_solve(chol_m, mT(chol_p))  # M^-1 C^T
        K = mT(G @ m_inv_ct) * sigma_inv  # (C M^-1 G^T) D^-1, (B, 2n, m)
        i_kh = np.eye(self.model.n_states) - K @ H
        x_post = x + (K @ y[..., None])[..., 0]
        P_post = symmetrize(i_kh @ P @ mT(i_kh) + (K * r) @ mT(K))  # Joseph form
        return x_post, P_post, K


def _leading_columns(H: NDArray) -> int:
    """How many leading state columns H depends on (the rest are zero in every row), at least 1."""
    used = np.flatnonzero(np.any(H != 0.0, axis=tuple(range(H.ndim - 1))))
    return int(used[-1]) + 1 if used.size else 1
