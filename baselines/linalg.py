"""Batched dense linear algebra for the filters: symmetrizing, Cholesky with recovery, solves.

Every function takes arrays with a leading batch axis (episodes) and works on the trailing
two. Covariances are factored, never inverted: solves go through Cholesky factors
(`cho_solve`), and a covariance that is no longer positive definite is repaired by
`nearest_pd` (eigenvalue clipping) instead of crashing the run.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Smallest eigenvalue `nearest_pd` leaves, relative to the largest |eigenvalue| of the matrix.
#: 1e-12 keeps the repaired matrix's condition number near 1e12, far from where Cholesky in
#: double precision fails (~1e16), while moving a healthy spectrum by a negligible amount.
PD_FLOOR_REL = 1e-12
#: Absolute eigenvalue floor (units of the matrix) for matrices with no positive scale at all.
PD_FLOOR_ABS = 1e-18


def mT(a: NDArray) -> NDArray:
    """Transpose of the last two axes (a stack of matrices), as numpy 2's ``a.mT``."""
    return np.swapaxes(a, -1, -2)


def symmetrize(a: NDArray) -> NDArray[np.float64]:
    """``(A + A^T) / 2`` over the last two axes (removes round-off asymmetry of a covariance)."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def nearest_pd(a: NDArray, floor_rel: float = PD_FLOOR_REL) -> NDArray[np.float64]:
    """Nearest positive-definite matrix by eigenvalue clipping, ``(..., n, n)``.

    Notes
    -----
    The symmetric part ``A_s`` is diagonalized, ``A_s = V diag(w) V^T``, and its eigenvalues are
    clipped from below at ``floor_rel * max|w| + PD_FLOOR_ABS``. Clipping at 0 is Higham's
    (1988) nearest symmetric positive *semi*-definite matrix in the Frobenius norm; the small
    positive floor makes it definite, so it has a Cholesky factor.
    """
    w, v = np.linalg.eigh(symmetrize(a))
    floor = floor_rel * np.max(np.abs(w), axis=-1, keepdims=True) + PD_FLOOR_ABS
    w_clipped = np.maximum(w, floor)
    return symmetrize((v * w_clipped[..., None, :]) @ np.swapaxes(v, -1, -2))


def cholesky_pd(a: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Lower Cholesky factors of a batch of covariances, repairing those that are not PD.

    Parameters
    ----------
    a
        Symmetric matrices ``(B, n, n)``.

    Returns
    -------
    chol
        Lower-triangular ``L`` with ``L L^T = a_fixed``, ``(B, n, n)``.
    a_fixed
        ``a`` with the rows that failed replaced by their `nearest_pd` (the others are ``a``
        itself), ``(B, n, n)``: callers carry this matrix on so that P and its factor agree.
    repaired
        Which rows were repaired, ``(B,)``.

    Notes
    -----
    The whole batch is factored at once; only if that fails are the eigenvalues looked at,
    and only the rows whose smallest eigenvalue is below the `nearest_pd` floor are
    replaced. If round-off still defeats Cholesky, those rows are clipped to the floor.
    """
    try:
        return np.linalg.cholesky(a), a, np.zeros(a.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    w = np.linalg.eigvalsh(symmetrize(a))
    floor = PD_FLOOR_REL * np.max(np.abs(w), axis=-1) + PD_FLOOR_ABS
    repaired = w[:, 0] < floor
    fixed = a.copy()
    fixed[repaired] = nearest_pd(a[repaired])
    try:
        chol = np.linalg.cholesky(fixed)
    except np.linalg.LinAlgError:  # eigenvalues just above the floor that Cholesky still rejects
        failing = np.array([_fails_cholesky(m) for m in fixed])
        repaired |= failing
        fixed[failing] = nearest_pd(fixed[failing], floor_rel=1e3 * PD_FLOOR_REL)
        chol = np.linalg.cholesky(fixed)
    return chol, fixed, repaired


def _fails_cholesky(a: NDArray) -> bool:
    try:
        np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        return True
    return False


def solve_lower(chol: NDArray, b: NDArray) -> NDArray[np.float64]:
    """``L^-1 b`` for lower-triangular ``chol (B, n, n)`` and ``b (B, n, k)``, batched.

    Notes
    -----
    `numpy.linalg.solve` loops over the batch in C; ``scipy.linalg.solve_triangular``
    would exploit the triangle but batches with a Python-level loop (about 10 us per
    matrix, several times slower for the 20x20 factors of a 39-bus filter at B = 256).
    LU with partial pivoting on a triangular matrix is backward stable, so the answer is
    the triangular solve's to round-off.
    """
    return np.linalg.solve(chol, b)


def cho_solve(chol: NDArray, b: NDArray) -> NDArray[np.float64]:
    """Solve ``A X = b`` given the lower Cholesky factor of A, batched.

    Parameters
    ----------
    chol
        Lower-triangular ``L`` with ``L L^T = A``, ``(B, n, n)``.
    b
        Right-hand sides ``(B, n, k)``.

    Returns
    -------
    NDArray
        ``X = L^-T (L^-1 b)``, ``(B, n, k)``: ``scipy.linalg.cho_solve`` over the batch, by two
        triangular solves (see `solve_lower` for why numpy does them).
    """
    return np.linalg.solve(np.swapaxes(chol, -1, -2), solve_lower(chol, b))


def square_root_gain(d_x: NDArray, d_z: NDArray, w: NDArray, r: NDArray) -> NDArray[np.float64]:
    """Kalman gain of a weighted sample (sigma points, ensemble members) without forming S.

    Parameters
    ----------
    d_x
        State deviations of the K samples from their mean, ``(B, K, n)``.
    d_z
        Measurement deviations ``(B, K, m)``; zero in channels that did not arrive.
    w
        Non-negative sample weights ``(K,)``.
    r
        Measurement noise variances (R is diagonal), ``(m,)`` or ``(B, m)``, positive.

    Returns
    -------
    NDArray
        ``K = Pxz S^-1``, ``(B, n, m)``, with ``Pxz = sum w_i dX_i dZ_i^T`` and
        ``S = sum w_i dZ_i dZ_i^T + diag(r)``. A channel whose ``d_z`` entries are all zero
        gets a zero column: it adds nothing, as if it were left out.

    Notes
    -----
    With ``A = [sqrt(w_i) dZ_i]`` (m x K), ``D = diag(r)^(1/2)`` and ``G = D^-1 A``,
    ``S = D (I + G G^T) D``, and the push-through identity
    ``G^T (I + G G^T)^-1 = (I + G^T G)^-1 G^T`` gives::

        K = Xs (I + G^T G)^-1 G^T D^-1,     Xs = [sqrt(w_i) dX_i]   (n x K)

    The matrix factored has eigenvalues >= 1 whichever side is used, so it is always
    positive definite and well conditioned. The smaller side is factored: K x K for sigma
    points (K = 2n + 1 < m), m x m for an ensemble larger than the channel count.
    """
    sqrt_w = np.sqrt(w)[:, None]
    sigma_inv = 1.0 / np.sqrt(r)
    if sigma_inv.ndim == 2:
        sigma_inv = sigma_inv[:, None, :]  # (B, 1, m): broadcasts over samples and states
    G = np.swapaxes(d_z * sqrt_w * sigma_inv, -1, -2)  # D^-1 A, (B, m, K)
    xs = np.swapaxes(d_x * sqrt_w, -1, -2)  # Xs, (B, n, K)
    g_t = np.swapaxes(G, -1, -2)
    n_channels, n_samples = G.shape[-2:]
    if n_samples <= n_channels:
        M = np.eye(n_samples) + g_t @ G  # I + G^T G
        m_inv_xst = cho_solve(np.linalg.cholesky(M), np.swapaxes(xs, -1, -2))  # M^-1 Xs^T, (B, K, n)
        return np.swapaxes(G @ m_inv_xst, -1, -2) * sigma_inv  # Xs M^-1 G^T D^-1
    M = np.eye(n_channels) + G @ g_t  # I + G G^T
    m_inv_gxst = cho_solve(np.linalg.cholesky(M), G @ np.swapaxes(xs, -1, -2))  # M^-1 G Xs^T, (B, m, n)
    return np.swapaxes(m_inv_gxst, -1, -2) * sigma_inv  # Xs G^T M^-1 D^-1
