"""Sigma-point sets for the unscented transform, batched over episodes.

Each set is a small object in filterpy's shape: weights ``Wm`` (mean) and ``Wc``
(covariance), both ``(K,)``, and ``sigma_points(x, P)`` returning ``(B, K, n)``. The UKF
factors P itself (so that it can repair a P that lost definiteness) and calls
``from_cholesky(x, chol)``.

Both sets place points at ``x +- sqrt(c) L e_i`` for the columns of the lower Cholesky
factor ``L`` of P (``L L^T = P``); these are the rows of the upper factor filterpy uses, so
the points are filterpy's, in filterpy's order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


def _spread(x: NDArray, chol: NDArray, scale: float) -> NDArray[np.float64]:
    """``[x + s L e_1 .. x + s L e_n, x - s L e_1 .. x - s L e_n]``, ``(B, 2n, n)``."""
    offsets = scale * np.swapaxes(chol, -1, -2)  # row i = column i of L
    return np.concatenate([x[:, None, :] + offsets, x[:, None, :] - offsets], axis=1)


@dataclass(frozen=True)
class MerweSigmaPoints:
    """Van der Merwe's scaled sigma points: 2n + 1 points.

    Parameters
    ----------
    n
        State dimension (2 x machines).
    alpha, beta, kappa
        Spread ``lambda = alpha^2 (n + kappa) - n``, points at ``x +- sqrt(n + lambda) L e_i``;
        ``beta`` adds prior knowledge of the distribution to the centre's covariance weight
        (2 is optimal for a Gaussian).

    Notes
    -----
    Weights (Van der Merwe 2004, eq. 3.171; filterpy's ``MerweScaledSigmaPoints``)::

        Wm_0 = lambda / (n + lambda)       Wc_0 = Wm_0 + 1 - alpha^2 + beta
        Wm_i = Wc_i = 1 / (2 (n + lambda)),   i = 1 .. 2n

    Defaults ``alpha = 1, beta = 2, kappa = 0`` (so lambda = 0): ``Wm_0 = 0``, ``Wc_0 = 2`` and
    every other weight ``1 / 2n``, points at ``sqrt(n)`` standard deviations. They are chosen
    because *no weight is negative*: every covariance the transform builds is then a sum of
    positive semi-definite terms plus Q or R, positive definite by construction. The
    textbook alternatives fail that test for our n = 6 .. 20: ``alpha = 1e-3`` gives
    ``Wm_0 = Wc_0 ~ -1e6`` (a covariance formed as the difference of numbers a million times
    larger than itself), ``kappa = 3 - n`` (Julier's fourth-moment choice) gives
    ``Wm_0 = (3 - n) / 3``, -5.7 at n = 20, and ``alpha = 0.5`` gives ``Wc_0 = -0.25``: each can
    return an indefinite covariance on a strongly nonlinear step. The cost of the wide
    spread is that f and h are sampled ``sqrt(n)`` sigma out, which at the filter's small
    posterior covariances (10^-3 rad) is still in the locally smooth range of the swing
    and phasor functions. No set of points with non-negative weights does better: weights
    summing to one that give the covariance have, in whitened coordinates, ``sum_i w_i
    |d_i|^2 = n`` (the trace), so some point lies at least ``sqrt(n)`` standard deviations
    out. With hundreds of states and a wide prior that is far out: on NPCC's 382 states at the
    detailed envs' default prior the first reports' points reach about 1 rad in the angles
    and 0.2 pu in the other states, far from where the phasors and the controls are near
    linear, and the filter leaves the NEES band there (``docs/detailed.md``).
    """

    n: int
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    Wm: NDArray[np.float64] = field(init=False, repr=False)
    Wc: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"state dimension n must be positive, got {self.n}")
        if not self.n + self.lambda_ > 0:
            raise ValueError(
                f"alpha = {self.alpha}, kappa = {self.kappa} give n + lambda = {self.n + self.lambda_:g} <= 0 "
                f"for n = {self.n}; choose alpha^2 (n + kappa) > 0"
            )
        c = 0.5 / (self.n + self.lambda_)
        wm = np.full(2 * self.n + 1, c)
        wc = wm.copy()
        wm[0] = self.lambda_ / (self.n + self.lambda_)
        wc[0] = wm[0] + 1.0 - self.alpha**2 + self.beta
        object.__setattr__(self, "Wm", wm)
        object.__setattr__(self, "Wc", wc)

    @property
    def lambda_(self) -> float:
        """``alpha^2 (n + kappa) - n``."""
        return self.alpha**2 * (self.n + self.kappa) - self.n

    @property
    def num_sigmas(self) -> int:
        return 2 * self.n + 1

    def from_cholesky(self, x: NDArray, chol: NDArray) -> NDArray[np.float64]:
        """Sigma points ``(B, 2n+1, n)`` of means ``x (B, n)`` and lower factors ``chol (B, n, n)``."""
        spread = _spread(x, chol, np.sqrt(self.n + self.lambda_))
        return np.concatenate([x[:, None, :], spread], axis=1)

    def sigma_points(self, x: NDArray, P: NDArray) -> NDArray[np.float64]:
        """Sigma points ``(B, 2n+1, n)`` of ``x (B, n)``, ``P (B, n, n)`` (P must be PD)."""
        return self.from_cholesky(x, np.linalg.cholesky(P))


@dataclass(frozen=True)
class SymmetricSigmaPoints:
    """The paper's set: 2n points ``x +- sqrt(n) L e_i`` with equal weights ``1 / 2n``.

    The set of the paper's Section III (after Simon 2006, sec. 14.3): ``x +- (sqrt(n P))_i^T``,
    the rows of the upper Cholesky factor of ``n P``, and mean and covariance weights of
    ``1 / 2n`` on every point. It is Julier's symmetric set with kappa = 0, i.e. filterpy's
    ``JulierSigmaPoints(n, kappa=0)`` less that set's zero-weight centre point. All weights
    are positive, so its covariances are PSD by construction.

    It is also the third-degree spherical-radial cubature rule of Arasaratnam & Haykin
    (2009), points ``sqrt(n) (+-e_i)`` mapped through ``L``: the UKF on this set is the
    cubature Kalman filter (`baselines.ckf.CKF`).
    """

    n: int
    Wm: NDArray[np.float64] = field(init=False, repr=False)
    Wc: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"state dimension n must be positive, got {self.n}")
        w = np.full(2 * self.n, 0.5 / self.n)
        object.__setattr__(self, "Wm", w)
        object.__setattr__(self, "Wc", w.copy())

    @property
    def num_sigmas(self) -> int:
        return 2 * self.n

    def from_cholesky(self, x: NDArray, chol: NDArray) -> NDArray[np.float64]:
        """Sigma points ``(B, 2n, n)`` of means ``x (B, n)`` and lower factors ``chol (B, n, n)``."""
        return _spread(x, chol, np.sqrt(self.n))

    def sigma_points(self, x: NDArray, P: NDArray) -> NDArray[np.float64]:
        """Sigma points ``(B, 2n, n)`` of ``x (B, n)``, ``P (B, n, n)`` (P must be PD)."""
        return self.from_cholesky(x, np.linalg.cholesky(P))
