"""EKF with unknown inputs (EKF-UI): states and unknown inputs, the inputs re-estimated every report.

A model with unknown inputs (the detailed envs' ``estimator_model="unknown-input"``: each unit's
field voltage E_fd and mechanical power P_m, with no exciter or governor model) lets a filter
treat them in two ways. The plain filters carry them as states that random-walk, so the walk's
variance decides how fast they may move. The EKF-UI assumes nothing about them: every report,
the input that acted over the interval just ended is estimated by weighted least squares from
the innovation, and the states are corrected with it. This is the EKF with unknown inputs
Ghahremani & Kamwa applied to PMU-based DSE ("Dynamic state estimation in power system by
applying the extended Kalman filter with unknown inputs to phasor measurements", IEEE Trans.
Power Systems 26(4), 2011); the recursion here is the unbiased minimum-variance input and state
estimator of Gillijns & De Moor ("Unbiased minimum-variance input and state estimation for
linear discrete-time systems", Automatica 43(1), 2007), linearized about the prediction as an
EKF is, with a direct feedthrough of the input into the channels allowed where h has one (the
frequency and ROCOF channels depend on the sources' rates, which E_fd and P_m move).

Model (per episode; ``s`` the state entries, ``u`` the model's ``input_index``)::

    x_s,k = f_s(x_s,k-1, d_k-1) + w_k,    w ~ N(0, Q_ss)
    z_k   = h(x_s,k, d_k-1) + v_k,        v ~ N(0, R)

with d held over the report. The price of assuming nothing: one report must identify the
inputs (the input sensitivity below needs full column rank), and the input estimate carries
the whole measurement noise of that report, unfiltered.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from baselines.base import EstimatorError, KalmanEstimator, ModelLike, Report
from baselines.linalg import cho_solve, cholesky_pd, information_update, mT, symmetrize

#: Smallest eigenvalue of the input information ``Fd^T S^-1 Fd``, relative to its largest, for a
#: report to count as identifying the inputs. Below it the report's update is the augmented
#: EKF's (the inputs as the model's random-walk states) and ``diagnostics["input_fallbacks"]``
#: counts the row.
INPUT_RANK_RTOL = 1e-10


class EKFUI(KalmanEstimator):
    """Extended Kalman filter with unknown inputs, batched over episodes; see the module docstring.

    Parameters
    ----------
    model
        A model with unknown inputs: ``model.input_index`` (the positions of the input states in
        the state vector) not empty, e.g. a detailed env made with ``estimator_model="unknown-input"``.
    process_noise_cov, measurement_noise_cov, initial_cov
        Overrides of Q, R and the initial covariance (`KalmanEstimator`). Only Q's state block
        ``Q_ss`` is used after the first report: the inputs are not modelled, so their walk
        variance plays no part.

    Attributes
    ----------
    x, P
        The estimate ``(B, N)``: the states, and in the input entries the estimate of the inputs
        over the last interval; its covariance ``(B, N, N)`` (state block, input block
        ``(F_d^T S^-1 F_d)^-1`` and their cross-covariance).
    x_prior
        The prediction for the last report, the inputs held at their previous estimate.
    input_index, state_index
        Positions of the inputs (p) and of the other states (N - p).
    input_sensitivity
        ``F_d (B, m, p)`` of the last update: how the report's channels move with the inputs over
        the interval (``H_s G + H_d``).
    diagnostics
        `baselines.base.new_diagnostics` plus ``input_fallbacks``: row updates whose report did
        not identify the inputs (too few channels), done as the augmented EKF's.

    Notes
    -----
    Prediction (rows past their first report), ``d0`` the inputs' previous estimate::

        x^- = f(x^+)          (the inputs held at d0),   F = df/dx
        A = F_ss, G = F_sd,   P^- = A P_ss A^T + Q_ss

    Update, ``y = z - h(x^-)`` (missing channels' rows and residuals zero), ``H = dh/dx``::

        C = H_s, F_d = C G + H_d, S = C P^- C^T + R
        P_d = (F_d^T S^-1 F_d)^-1,   M = P_d F_d^T S^-1            (M F_d = I)
        d = d0 + M y,                x* = x^-_s + G M y
        K = P^- C^T S^-1,            x_s = x* + K (z - h(x*, d))
        L = G M + K (I - F_d M)      (the total gain on y: x_s - x^-_s = L y to first order)
        P_ss = P^- - L C P^- - (L C P^-)^T + L S L^T
        P_sd = (L - K) S M^T,        P_dd = P_d

    Whatever the input, the errors depend on the prior error and the noise only (``M F_d = I``
    removes the input), so the estimate is unbiased to first order; K is the minimum-variance
    gain under that constraint, and the three blocks are the exact error covariance of the
    linearized filter (derived from the errors ``e = e^- - L r``, ``e_d = -M r`` with
    ``r = C e^- + v``), not approximations. The first report of an episode has no interval
    before it: it is the augmented EKF's update with the model's prior on the inputs.
    """

    def __init__(
        self,
        model: ModelLike,
        *,
        process_noise_cov: NDArray | None = None,
        measurement_noise_cov: NDArray | None = None,
        initial_cov: NDArray | None = None,
    ):
        inputs = np.asarray(getattr(model, "input_index", ()), dtype=np.int64)
        if inputs.size == 0:
            raise EstimatorError(
                f"EKFUI needs a model with unknown inputs (model.input_index not empty); {type(model).__name__} "
                "has none. On the detailed envs make the env with estimator_model='unknown-input'"
            )
        super().__init__(
            model, process_noise_cov=process_noise_cov, measurement_noise_cov=measurement_noise_cov,
            initial_cov=initial_cov,
        )
        b, m = model.batch_size, model.n_channels
        self.input_index = inputs
        self.state_index = np.setdiff1d(np.arange(model.n_states), inputs)
        self.input_sensitivity = np.zeros((b, m, inputs.size))
        self._first = np.ones(b, dtype=bool)
        self._G = self._P_states = None

    def _new_diagnostics(self) -> dict:
        return {**super()._new_diagnostics(), "input_fallbacks": 0}

    def _initialize(self, rows: NDArray[np.bool_]) -> None:
        super()._initialize(rows)
        self._first[rows] = True

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        s, u = self.state_index, self.input_index
        x_prior, F = self.model.f_jacobian(self.x, stage)
        self.x_prior = x_prior
        A, self._G = F[:, s][:, :, s], F[:, s][:, :, u]
        Q = self.Q
        self._P_states = symmetrize(A @ self.P[:, s][:, :, s] @ mT(A) + Q[:, s][:, :, s])
        # The augmented prediction, for the rows whose report does not identify the inputs.
        self.P_prior = symmetrize(F @ self.P @ mT(F) + Q)
        self._keep_restarted(restart)

    def _update(self, report: Report) -> None:
        model, mask, r = self.model, report.mask, self.r_var
        x = self.x_prior
        H = model.h_jacobian(x, report.stage) * mask[..., None]
        y = np.where(mask, model.residual_z(report.z, model.h(x, report.stage)), 0.0)
        # A row whose prediction is not finite (a diverged estimate run through f) is left to the
        # base class's divergence recovery: its estimate becomes NaN and it restarts from the prior.
        broken = ~(np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(self.P_prior), axis=(1, 2))
                   & np.all(np.isfinite(H), axis=(1, 2)) & np.all(np.isfinite(y), axis=1))
        self.x[broken] = np.nan
        umv = ~self._first & ~broken
        if umv.any():
            umv &= self._guarded(lambda rows: self._input_update(report, H, y, rows), umv)
        plain = ~umv & ~broken
        self.diagnostics["input_fallbacks"] += int(np.sum(plain & ~self._first))
        if plain.any():
            self._guarded(lambda rows: self._augmented_update(rows, H, y, r), plain)
        self._first[:] = False
        self.H, self.y = H, y
        self.x_post, self.P_post = self.x.copy(), self.P.copy()

    def _guarded(self, update, rows: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """``update(rows)`` (it returns the rows it did, or None for all); if a factorization fails
        (a far-diverged row), row by row, and a row whose own update fails gets a NaN estimate (the
        base class's divergence recovery restarts it) and counts as done."""
        try:
            done = update(rows)
            return rows.copy() if done is None else done
        except np.linalg.LinAlgError:
            done = np.zeros_like(rows)
            for i in np.flatnonzero(rows):
                one = np.zeros_like(rows)
                one[i] = True
                try:
                    result = update(one)
                    done[i] = True if result is None else bool(result[i])
                except np.linalg.LinAlgError:
                    self.x[i] = np.nan
                    done[i] = True
            return done

    def _augmented_update(self, rows: NDArray[np.bool_], H: NDArray, y: NDArray, r: NDArray) -> None:
        """The EKF's update of ``rows`` on the whole state, inputs as states (the model's prior or walk)."""
        chol_p, P, repaired = cholesky_pd(self.P_prior[rows])
        self.diagnostics["pd_recoveries"] += int(repaired.sum())
        dx, P_post, _ = information_update(chol_p, H[rows], y[rows], r)
        delivered = np.any(H[rows] != 0.0, axis=(1, 2))
        self.x[rows] = self.x_prior[rows] + dx
        self.P[rows] = np.where(delivered[:, None, None], P_post, P)

    def _input_update(self, report: Report, H: NDArray, y: NDArray, rows: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """The unknown-input update of ``rows`` (Notes); returns which of them it could do."""
        s, u = self.state_index, self.input_index
        idx = np.flatnonzero(rows)
        C, Hd = H[idx][:, :, s], H[idx][:, :, u]
        G, P = self._G[idx], self._P_states[idx]
        Fd = C @ G + Hd
        self.input_sensitivity[idx] = Fd
        S = symmetrize(C @ P @ mT(C)) + np.eye(C.shape[1]) * self.r_var
        chol_s, S, repaired = cholesky_pd(S)
        self.diagnostics["pd_recoveries"] += int(repaired.sum())
        s_inv_fd = cho_solve(chol_s, Fd)
        info = symmetrize(mT(Fd) @ s_inv_fd)
        finite = np.all(np.isfinite(info), axis=(1, 2))
        eig = np.zeros(info.shape[:2])
        eig[finite] = np.linalg.eigvalsh(info[finite])
        ok = finite & (eig[:, 0] > INPUT_RANK_RTOL * np.maximum(eig[:, -1], 0.0))
        done = np.zeros_like(rows)
        if not ok.any():
            return done
        idx, C, G, P, Fd, S, chol_s = idx[ok], C[ok], G[ok], P[ok], Fd[ok], S[ok], chol_s[ok]
        P_d = symmetrize(np.linalg.inv(info[ok]))
        M = P_d @ mT(s_inv_fd[ok])  # (F_d^T S^-1 F_d)^-1 F_d^T S^-1, (b, p, m)
        K = mT(cho_solve(chol_s, C @ P))  # P C^T S^-1 (S, P symmetric), (b, N - p, m)
        dd = (M @ y[idx][..., None])[..., 0]
        x_star = self.x_prior[idx].copy()
        x_star[:, u] += dd
        x_star[:, s] += (G @ dd[..., None])[..., 0]
        keep = report.mask[idx]
        full = self.x_prior.copy()  # h runs over the model's whole batch
        full[idx] = x_star
        h_star = self.model.h(full, report.stage)[idx]
        y_star = np.where(keep, self.model.residual_z(report.z[idx], h_star), 0.0)
        x_post = x_star
        x_post[:, s] += (K @ y_star[..., None])[..., 0]
        L = G @ M + K - K @ Fd @ M
        lcp = L @ C @ P
        P_ss = symmetrize(P - lcp - mT(lcp) + L @ S @ mT(L))
        P_sd = (L - K) @ S @ mT(M)
        P_post = np.empty((idx.size, self.model.n_states, self.model.n_states))
        P_post[:, s[:, None], s] = P_ss
        P_post[:, s[:, None], u] = P_sd
        P_post[:, u[:, None], s] = mT(P_sd)
        P_post[:, u[:, None], u] = P_d
        self.x[idx], self.P[idx] = x_post, P_post
        self.P_prior[idx] = 0.0
        self.P_prior[np.ix_(idx, s, s)] = P  # the prediction's covariance: the states only
        done[idx] = True
        return done
