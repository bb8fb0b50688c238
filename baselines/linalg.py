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
