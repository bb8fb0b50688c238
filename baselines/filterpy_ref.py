"""Reference EKF and UKF driven through filterpy, one filterpy object per episode.

`FilterpyEKF` and `FilterpyUKF` follow the same `Estimator` protocol as `EKF` and `UKF`
and call the same `SystemModel` functions, but loop over the episodes in Python and let
``filterpy.kalman.ExtendedKalmanFilter`` / ``UnscentedKalmanFilter`` do the algebra
(``inv`` of S, per-sigma-point ``fx``/``hx`` calls). They are the independent check of the
batched filters (tests hold the two to 1e-9) and the baseline of ``scripts/bench.py``;
use the native ones for work.

Per-episode model. Each filterpy object sees episode b through `episode_view`, a
batch-of-one `SystemModel` whose arrays are views of row b of the live model, rebuilt at
every call so that it follows the env's in-place refreshes.

Missing channels are left out of z: both filterpy filters accept a measurement of any
length per call when ``hx``/``HJacobian`` and ``R`` of that length are passed (filterpy's
UKF rebuilds ``sigmas_h`` on every update), so each update gets the sub-vector of
delivered channels, its rows of h and H, its block of R, and a ``residual_z`` that wraps
its angle channels. A report with no delivered channel is ``update(None)``.
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Literal

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, JulierSigmaPoints, MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import NDArray

from baselines.base import Estimator, EstimatorError, ModelLike, NoiseSettings, Report
from psdse_gym.model import SystemModel

#: Per-episode arrays of a `SystemModel` (leading axis B); everything else is shared.
_ROW_ARRAYS = (
    "y_red", "available", "e_mag_pu", "p_mech_pu", "m", "d_pu", "x_equilibrium",
    "prior_mean", "prior_cov", "process_noise_cov",
)


def episode_view(model: ModelLike, b: int) -> ModelLike:
    """A batch-of-one model of episode ``b`` sharing memory with ``model``.

    Uses ``model.episode(b)`` if the model has one (test fakes do); for a `SystemModel`, a
    shallow copy whose per-episode arrays are the views ``[b:b+1]``.
    """
    if hasattr(model, "episode"):
        return model.episode(b)
    if not isinstance(model, SystemModel):
        raise EstimatorError(f"cannot take one episode of a {type(model).__name__}: give it an episode(b) method")
    view = copy.copy(model)
    rows = slice(b, b + 1)
    for name in _ROW_ARRAYS:
        setattr(view, name, getattr(model, name)[rows])
    view.mats = model.mats.take((rows,))
    view.batch_size = 1
    return view


def _sub_residual(model: ModelLike, idx: NDArray[np.int64]) -> Callable[[NDArray, NDArray], NDArray]:
    """``residual_z`` restricted to channels ``idx``: scatter into m, use the model's, gather."""
    m = model.n_channels

    def residual(a: NDArray, b: NDArray) -> NDArray[np.float64]:
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        shape = np.broadcast_shapes(a.shape, b.shape)[:-1]
        full_a, full_b = np.zeros((*shape, m)), np.zeros((*shape, m))
        full_a[..., idx], full_b[..., idx] = a, b
        return model.residual_z(full_a, full_b)[..., idx]

    return residual


class _ReferenceFilter(Estimator):
    """Shared plumbing: one filterpy object per episode, noise settings as the native filters."""

    def __init__(self, model: ModelLike, **noise: Any):
        super().__init__(model)
        self.noise = NoiseSettings(model, **noise)
        self.filters: list[Any] = [None] * model.batch_size

    def _make(self) -> Any:
        raise NotImplementedError

    def _initialize(self, rows: NDArray[np.bool_]) -> None:
        p0 = self.noise.initial_cov
        for b in np.flatnonzero(rows):
            kf = self._make()
            kf.x = np.array(self.model.prior_mean[b], dtype=float)
            kf.P = np.array(p0[b], dtype=float)
            self._started(kf)
            self.filters[b] = kf

    def _started(self, kf: Any) -> None:
        """Hook after a filter's x and P are set."""

    def _delivered(self, report: Report, b: int) -> NDArray[np.int64]:
        return np.flatnonzero(report.mask[b])

    def _state(self) -> NDArray[np.float64]:
        return np.stack([np.asarray(kf.x, dtype=float).reshape(-1) for kf in self.filters])

    def _cov(self) -> NDArray[np.float64]:
        return np.stack([np.asarray(kf.P, dtype=float) for kf in self.filters])


class _ModelEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear state prediction ``x = f(x)`` (filterpy's is ``F x``)."""

    x_next: NDArray[np.float64]

    def predict_x(self, u: Any = 0) -> None:
        self.x = self.x_next


class FilterpyEKF(_ReferenceFilter):
    """The `EKF` through ``filterpy.kalman.ExtendedKalmanFilter``, one per episode.

    Parameters as `EKF`. Per step and episode: ``F`` and ``f(x)`` from
    ``model.f_jacobian``, filterpy's ``predict()`` (``P = F P F^T + Q``), then
    ``update(z_sub, HJacobian, Hx, R=R_sub, residual=...)`` (filterpy's Joseph form).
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

    def _make(self) -> _ModelEKF:
        return _ModelEKF(dim_x=self.model.n_states, dim_z=self.model.n_channels)

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        q = self.noise.Q
        for b in np.flatnonzero(~restart):
            kf, view = self.filters[b], episode_view(self.model, b)
            x_next, F = view.f_jacobian(kf.x[None], stage[b : b + 1])
            kf.x_next, kf.F, kf.Q = x_next[0], F[0], q[b]
            kf.predict()

    def _update(self, report: Report) -> None:
        r = self.noise.r_var
        for b, kf in enumerate(self.filters):
            idx = self._delivered(report, b)
            if idx.size == 0:
                kf.update(None, HJacobian=None, Hx=None)
                continue
            view, stage = episode_view(self.model, b), report.stage[b : b + 1]
            kf.update(
                report.z[b, idx],
                HJacobian=lambda x, view=view, stage=stage, idx=idx: view.h_jacobian(x[None], stage)[0][idx],
                Hx=lambda x, view=view, stage=stage, idx=idx: view.h(x[None], stage)[0][idx],
                R=np.diag(r[idx]),
                residual=_sub_residual(view, idx),
            )


class FilterpyUKF(_ReferenceFilter):
    """The `UKF` through ``filterpy.kalman.UnscentedKalmanFilter``, one per episode.

    Parameters as `UKF`. ``"merwe"`` uses ``MerweScaledSigmaPoints(2n, alpha, beta, kappa)``;
    ``"symmetric"`` uses ``JulierSigmaPoints(2n, kappa=0)``, the same 2n points and weights
    plus a centre point of weight zero. ``fx`` and ``hx`` call the model one sigma point at
    a time (filterpy's design); ``residual_x`` is the model's, and the measurement mean is
    taken relative to the first sigma point as in `UKF` (``z_mean_fn``).
    """

    def __init__(
        self,
        model: ModelLike,
        *,
        sigma_points: Literal["merwe", "symmetric"] = "merwe",
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        process_noise_cov: NDArray | None = None,
        measurement_noise_cov: NDArray | None = None,
        initial_cov: NDArray | None = None,
    ):
        super().__init__(
            model, process_noise_cov=process_noise_cov, measurement_noise_cov=measurement_noise_cov,
            initial_cov=initial_cov,
        )
        if sigma_points not in ("merwe", "symmetric"):
            raise EstimatorError(f"sigma_points must be 'merwe' or 'symmetric', got {sigma_points!r}")
        self.sigma_points, self.alpha, self.beta, self.kappa = sigma_points, alpha, beta, kappa

    def _make(self) -> UnscentedKalmanFilter:
        n = self.model.n_states
        if self.sigma_points == "merwe":
            points = MerweScaledSigmaPoints(n, self.alpha, self.beta, self.kappa)
        else:
            points = JulierSigmaPoints(n, kappa=0.0)
        return UnscentedKalmanFilter(
            dim_x=n, dim_z=self.model.n_channels, dt=None, hx=None, fx=None, points=points,
            residual_x=lambda a, b: self.model.residual_x(a, b),
        )

    def _started(self, kf: UnscentedKalmanFilter) -> None:
        # filterpy's update() uses the sigma points of the last predict(); before the first
        # update there was none, so draw them from the prior (as predict() would have).
        kf.sigmas_f = kf.points_fn.sigma_points(kf.x, kf.P)

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        q = self.noise.Q
        for b in np.flatnonzero(~restart):
            kf, view, st = self.filters[b], episode_view(self.model, b), stage[b : b + 1]
            kf.Q = q[b]
            kf.predict(fx=lambda x, dt, view=view, st=st: view.f(x[None], st)[0])

    def _update(self, report: Report) -> None:
        r = self.noise.r_var
        for b, kf in enumerate(self.filters):
            idx = self._delivered(report, b)
            if idx.size == 0:
                kf.update(None)
                continue
            view, stage = episode_view(self.model, b), report.stage[b : b + 1]
            residual = _sub_residual(view, idx)

            def z_mean(sigmas: NDArray, wm: NDArray, residual: Callable = residual) -> NDArray[np.float64]:
                ref = sigmas[0]
                return ref + wm @ residual(sigmas, ref)

            kf.residual_z, kf.z_mean = residual, z_mean
            kf.update(
                report.z[b, idx], R=np.diag(r[idx]),
                hx=lambda x, view=view, stage=stage, idx=idx: view.h(x[None], stage)[0][idx],
            )
