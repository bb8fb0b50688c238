"""Compiled RK4 steps of the swing equations (`psdse_gym.dynamics.swing`), for the hot paths.

The truth's simulator, the envs and the classical estimator model advance the swing equations
millions of times per run; in numpy each RK4 evaluation is a dozen array calls, and on this
kind of machine the cos and sin of every angle cost more than the rest (numpy's float64 sine
and cosine are scalar libm calls). This module takes whole RK4 steps in one numba kernel:

- rows are processed in blocks of `BLOCK_ROWS` with the row index innermost, so every loop
  runs over contiguous lanes of independent scenarios and compiles to SIMD code; the
  arithmetic of a row does not depend on its block or its neighbours (no reassociation, no
  fused multiply-add), so a batch of one gives the numbers of the same row in a batch of a
  thousand, bit for bit; a block of a few rows (a scenario alone) is stepped row by row with
  scalar accumulators instead (`ROW_BY_ROW_BELOW`), the same operations in the same order;
- the cos and sin of each angle come from one polynomial kernel (`sincos`: fdlibm's
  range reduction and minimax polynomials, within 2^-53 of libm's), which vectorizes where
  libm's calls do not;
- ``n_steps`` steps run inside the kernel, so a report's sub-steps cost one Python call.

The equations are those of `psdse_gym.dynamics.swing.swing_rhs` and the step that of
`psdse_gym.dynamics.event_grid.rk4`, written out once more for the compiler, in the same
order of operations; ``tests/dynamics/test_swing_kernel.py`` holds the two equal to round-off.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# The public kernels' signatures (C-contiguous float64 arrays, read-only where they are inputs,
# int64 rows and step count): given up front, they are compiled (or loaded from numba's cache)
# when this module is imported, not inside the first timed step of an estimator.
def _input(ndim: int, dtype=numba.float64):
    return numba.types.Array(dtype, ndim, "C", readonly=True)


_OUT = numba.float64[:, ::1]
_ROWS_SIGNATURE = numba.void(
    _input(2), _input(1), numba.int64, _input(3), _input(3), _input(1, numba.int64), *(_input(2),) * 4, _OUT
)
_BLOCKED_SIGNATURE = numba.void(_input(2), _input(1), numba.int64, _input(4), _input(4), *(_input(2),) * 4, _OUT)
_JACOBIAN_SIGNATURE = numba.void(
    _input(2), _input(1), numba.int64, _input(3), _input(3), _input(1, numba.int64), *(_input(2),) * 4, _OUT,
    numba.float64[:, :, ::1],
)

#: Rows a kernel block holds: a multiple of the SIMD width (8 doubles with AVX-512), small
#: enough that a block's reduced networks stay in the first-level cache.
BLOCK_ROWS = 32
#: A block of fewer rows than this (a scenario alone, the last rows of a batch) is stepped row
#: by row with scalar accumulators: its row-innermost loops would fill no SIMD register and pay
#: a loop per entry of the network. The numbers are the same either way.
ROW_BY_ROW_BELOW = 5

# fdlibm's pi/2 in three parts for Cody-Waite range reduction (e_rem_pio2.c), exact for
# |x| < 2^20 pi/2; beyond it `sincos` falls back to libm.
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
#: Largest angle (rad) `sincos_reduced` reduces exactly.
REDUCTION_LIMIT_RAD = 1.6e6
# fdlibm's minimax polynomials of sin and cos on [-pi/4, pi/4] (k_sin.c, k_cos.c).
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@numba.njit(inline="always", cache=True)
def sincos_reduced(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` for ``|x| < 1.6e6`` (`REDUCTION_LIMIT_RAD`), branch-free so that a loop of
    it compiles to SIMD code; `sincos` is the whole-range version.

    Reduces ``x = q pi/2 + r`` with ``|r| <= pi/4`` (pi/2 in three parts), evaluates fdlibm's
    polynomials for sin r and cos r, and picks and signs them by the quadrant ``q mod 4``.
    Within 2^-53 of libm's values (one ulp of the result on ``[-pi, pi]``; the reduction's
    error grows with ``|x|``).
    """
    q = np.rint(x * _INV_PIO2)
    r = ((x - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
    z = r * r
    sin_r = r + z * r * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    tail = z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    half_z = 0.5 * z
    w = 1.0 - half_z
    cos_r = w + (((1.0 - w) - half_z) + tail)
    # The quadrant q mod 4 in floating point (exact for |q| < 2^52), which keeps the loop in
    # SIMD registers and is defined for any q.
    quadrant = q - 4.0 * np.floor(0.25 * q)
    odd = quadrant == 1.0 or quadrant == 3.0
    sin_x = cos_r if odd else sin_r
    cos_x = sin_r if odd else cos_r
    sin_x = -sin_x if quadrant >= 2.0 else sin_x
    cos_x = -cos_x if (quadrant == 1.0 or quadrant == 2.0) else cos_x
    return sin_x, cos_x


@numba.njit(inline="always", cache=True)
def sincos(x: float) -> tuple[float, float]:
    """``(sin x, cos x)`` of any float64: `sincos_reduced` where it holds, libm's beyond it
    (and for non-finite angles)."""
    if abs(x) < REDUCTION_LIMIT_RAD:
        return sincos_reduced(x)
    return math.sin(x), math.cos(x)


@numba.njit(cache=True)
def _swing_rhs_block(z, k, w, y_re, y_im, e_mag, p_mech, m_inertia, d, e_re, e_im, i_re, i_im):
    """``k = swing_rhs(z)`` for the ``w`` rows of a block; arrays are row-innermost ``(..., BLOCK_ROWS)``."""
    n = e_mag.shape[0]
    for j in range(n):
        for b in range(w):
            sin_d, cos_d = sincos_reduced(z[j, b])
            # E' = |E'| exp(j delta), as numpy forms it from a real magnitude.
            e_re[j, b] = e_mag[j, b] * cos_d
            e_im[j, b] = e_mag[j, b] * sin_d
        for b in range(w):  # the rare angle beyond the reduction's range, or not finite
            if not abs(z[j, b]) < REDUCTION_LIMIT_RAD:
                e_re[j, b] = e_mag[j, b] * math.cos(z[j, b])
                e_im[j, b] = e_mag[j, b] * math.sin(z[j, b])
    for i in range(n):
        for b in range(w):
            i_re[b] = 0.0
            i_im[b] = 0.0
        for j in range(n):  # I = Y_red E'
            for b in range(w):
                i_re[b] += y_re[i, j, b] * e_re[j, b] - y_im[i, j, b] * e_im[j, b]
                i_im[b] += y_re[i, j, b] * e_im[j, b] + y_im[i, j, b] * e_re[j, b]
        for b in range(w):
            p_e = e_re[i, b] * i_re[b] + e_im[i, b] * i_im[b]  # Re(E' conj(I))
            omega = z[n + i, b]
            k[i, b] = omega
            k[n + i, b] = (p_mech[i, b] - p_e - d[i, b] * omega) / m_inertia[i, b]


@numba.njit(cache=True)
def _rk4_swing_row(x, h, n_steps, y_re, y_im, e_mag, p_mech, m_inertia, d, out, x0, z, k, e_re, e_im):
    """`_rk4_swing`'s steps of one row ``x (2n,)`` into ``out (2n,)``, network ``y_re, y_im (n, n)``,
    parameters ``(n,)``; ``x0, z (2n,)``, ``k (4, 2n)``, ``e_re, e_im (n,)`` are scratch. Every
    operation is the block loops' own, in their order, so the numbers are theirs bit for bit."""
    n_states = x.shape[0]
    n = n_states // 2
    for q in range(n_states):
        x0[q] = x[q]
    for _ in range(n_steps):
        for stage in range(4):
            if stage > 0:
                c = h if stage == 3 else 0.5 * h
                for q in range(n_states):
                    z[q] = x0[q] + c * k[stage - 1, q]
            at = x0 if stage == 0 else z
            for j in range(n):  # `_swing_rhs_block` for one row
                if abs(at[j]) < REDUCTION_LIMIT_RAD:
                    sin_d, cos_d = sincos_reduced(at[j])
                    e_re[j] = e_mag[j] * cos_d
                    e_im[j] = e_mag[j] * sin_d
                else:
                    e_re[j] = e_mag[j] * math.cos(at[j])
                    e_im[j] = e_mag[j] * math.sin(at[j])
            for i in range(n):
                i_re = 0.0
                i_im = 0.0
                for j in range(n):
                    i_re += y_re[i, j] * e_re[j] - y_im[i, j] * e_im[j]
                    i_im += y_re[i, j] * e_im[j] + y_im[i, j] * e_re[j]
                p_e = e_re[i] * i_re + e_im[i] * i_im
                omega = at[n + i]
                k[stage, i] = omega
                k[stage, n + i] = (p_mech[i] - p_e - d[i] * omega) / m_inertia[i]
        for q in range(n_states):
            slope = k[0, q] + 2.0 * k[1, q] + 2.0 * k[2, q] + k[3, q]
            x0[q] = x0[q] + (h / 6.0) * slope
    for q in range(n_states):
        out[q] = x0[q]


@numba.njit(cache=True)
def _angle_jacobian_block(w, y_re, y_im, e_re, e_im, m_inertia, jd, row_sum):
    """``jd = -M^-1 dP_e/d delta (n, n, BLOCK_ROWS)`` at the E' of the last `_swing_rhs_block` call.

    With ``a_ij = Im(E'_i conj(Y_ij E'_j))``: ``dP_e,i/d delta_j = a_ij - [i = j] sum_k a_ik``
    (`psdse_gym.dynamics.swing.electrical_power_jacobian`).
    """
    n = e_re.shape[0]
    for i in range(n):
        for b in range(w):
            row_sum[b] = 0.0
        for j in range(n):
            for b in range(w):
                u = y_re[i, j, b] * e_re[j, b] - y_im[i, j, b] * e_im[j, b]  # Y_ij E'_j
                v = y_re[i, j, b] * e_im[j, b] + y_im[i, j, b] * e_re[j, b]
                a = e_im[i, b] * u - e_re[i, b] * v
                row_sum[b] += a
                jd[i, j, b] = -a / m_inertia[i, b]
        for b in range(w):
            jd[i, i, b] += row_sum[b] / m_inertia[i, b]


@numba.njit(cache=True)
def _tangent_stage(w, jd, c, zt, kt):
    """``kt = A zt`` for the swing Jacobian ``A = [[0, I], [jd, diag(c)]]`` and a tangent
    ``zt (2n, 2n, BLOCK_ROWS)``: ``2 n^3`` products a row instead of the dense ``8 n^3``."""
    n = c.shape[0]
    for q in range(2 * n):
        for i in range(n):
            for b in range(w):
                kt[i, q, b] = zt[n + i, q, b]
        for i in range(n):
            for b in range(w):
                kt[n + i, q, b] = c[i, b] * zt[n + i, q, b]
            for j in range(n):
                for b in range(w):
                    kt[n + i, q, b] += jd[i, j, b] * zt[j, q, b]


@numba.njit(cache=True)
def _rk4_swing(x, h, n_steps, y_re, y_im, episode, blocked_re, blocked_im, e_mag, p_mech, m_inertia, d, out, out_jac,
               tangent):
    """`rk4_swing_rows`, and with ``tangent`` the tangent ``d x_end / d x`` into ``out_jac``; the
    networks from ``y_re, y_im`` and ``episode``, or, if ``blocked_re`` has blocks, from there
    (`block_networks`)."""
    blocked = blocked_re.shape[0] > 0
    n_rows, n_states = x.shape
    n = n_states // 2
    bw = BLOCK_ROWS
    x0 = np.empty((n_states, bw))
    z = np.empty((n_states, bw))
    k = np.empty((4, n_states, bw))
    yb_re = np.empty((n, n, bw))
    yb_im = np.empty((n, n, bw))
    eb, pb, mb, db = np.empty((n, bw)), np.empty((n, bw)), np.empty((n, bw)), np.empty((n, bw))
    e_re, e_im = np.empty((n, bw)), np.empty((n, bw))
    i_re, i_im = np.empty(bw), np.empty(bw)
    hb = np.empty(bw)
    nt = n_states if tangent else 0  # the tangent's arrays, empty without one
    big_x, zt = np.empty((nt, nt, bw)), np.empty((nt, nt, bw))
    kt = np.empty((4, nt, nt, bw))
    jd, cb = np.empty((nt // 2, nt // 2, bw)), np.empty((nt // 2, bw))
    row_x0, row_z, row_k = np.empty(n_states), np.empty(n_states), np.empty((4, n_states))
    row_e_re, row_e_im = np.empty(n), np.empty(n)
    for start in range(0, n_rows, bw):
        w = min(bw, n_rows - start)
        if w < ROW_BY_ROW_BELOW and not tangent:
            for b in range(w):
                r = start + b
                if blocked:
                    net_re, net_im = blocked_re[start // bw, :, :, b], blocked_im[start // bw, :, :, b]
                else:
                    net_re, net_im = y_re[episode[r]], y_im[episode[r]]
                _rk4_swing_row(x[r], h[r], n_steps, net_re, net_im, e_mag[r], p_mech[r], m_inertia[r], d[r], out[r],
                               row_x0, row_z, row_k, row_e_re, row_e_im)
            continue
        for b in range(w):  # gather the block, row index innermost
            r = start + b
            hb[b] = h[r]
            for q in range(n_states):
                x0[q, b] = x[r, q]
            for i in range(n):
                eb[i, b], pb[i, b], mb[i, b], db[i, b] = e_mag[r, i], p_mech[r, i], m_inertia[r, i], d[r, i]
                if not blocked:
                    for j in range(n):
                        yb_re[i, j, b] = y_re[episode[r], i, j]
                        yb_im[i, j, b] = y_im[episode[r], i, j]
        net_re = blocked_re[start // bw] if blocked else yb_re
        net_im = blocked_im[start // bw] if blocked else yb_im
        if tangent:
            for i in range(n):
                for b in range(w):
                    cb[i, b] = -db[i, b] / mb[i, b]  # c = -D / M
            for q in range(n_states):
                for p in range(n_states):
                    for b in range(w):
                        big_x[q, p, b] = 1.0 if q == p else 0.0
        for _ in range(n_steps):
            # The stages of `event_grid.rk4`: x + (h/2) k1, x + (h/2) k2, x + h k3; the tangent
            # X follows the same stages (K_s = A(x_s) (X + c K_{s-1}), the variational equation).
            for stage in range(4):
                if stage > 0:
                    for q in range(n_states):
                        for b in range(w):
                            c = hb[b] if stage == 3 else 0.5 * hb[b]
                            z[q, b] = x0[q, b] + c * k[stage - 1, q, b]
                at = x0 if stage == 0 else z
                _swing_rhs_block(at, k[stage], w, net_re, net_im, eb, pb, mb, db, e_re, e_im, i_re, i_im)
                if tangent:
                    _angle_jacobian_block(w, net_re, net_im, e_re, e_im, mb, jd, i_re)
                    if stage == 0:
                        zt[:, :, :w] = big_x[:, :, :w]
                    else:
                        for q in range(n_states):
                            for p in range(n_states):
                                for b in range(w):
                                    c = hb[b] if stage == 3 else 0.5 * hb[b]
                                    zt[q, p, b] = big_x[q, p, b] + c * kt[stage - 1, q, p, b]
                    _tangent_stage(w, jd, cb, zt, kt[stage])
            for q in range(n_states):
                for b in range(w):
                    slope = k[0, q, b] + 2.0 * k[1, q, b] + 2.0 * k[2, q, b] + k[3, q, b]
                    x0[q, b] = x0[q, b] + (hb[b] / 6.0) * slope
            if tangent:
                for q in range(n_states):
                    for p in range(n_states):
                        for b in range(w):
                            slope = kt[0, q, p, b] + 2.0 * kt[1, q, p, b] + 2.0 * kt[2, q, p, b] + kt[3, q, p, b]
                            big_x[q, p, b] = big_x[q, p, b] + (hb[b] / 6.0) * slope
        for b in range(w):
            for q in range(n_states):
                out[start + b, q] = x0[q, b]
                for p in range(nt):
                    out_jac[start + b, q, p] = big_x[q, p, b]


@numba.njit(_ROWS_SIGNATURE, cache=True)
def rk4_swing_rows(x, h, n_steps, y_re, y_im, episode, e_mag, p_mech, m_inertia, d, out):
    """``n_steps`` RK4 steps of the swing equations for every row, written into ``out``.

    Parameters
    ----------
    x, out
        States ``(R, 2n)``: angles (rad), speed deviations (rad/s); ``out`` may be ``x``.
    h
        Step per row ``(R,)``, s.
    n_steps
        Steps to take.
    y_re, y_im
        Real and imaginary parts of the reduced admittances ``(E, n, n)``, pu.
    episode
        Which of the E networks each row uses ``(R,)`` (sigma points of one episode share one).
    e_mag, p_mech, m_inertia, d
        |E'| (pu), P_m (pu), M = 2H/omega_s (pu s^2/rad), D (pu per rad/s), each ``(R, n)``.
    """
    no_jac, no_blocks = np.empty((0, 0, 0)), np.empty((0, 0, 0, 0))
    _rk4_swing(x, h, n_steps, y_re, y_im, episode, no_blocks, no_blocks, e_mag, p_mech, m_inertia, d, out, no_jac,
               False)


@numba.njit(_BLOCKED_SIGNATURE, cache=True)
def rk4_swing_blocked_rows(x, h, n_steps, blocked_re, blocked_im, e_mag, p_mech, m_inertia, d, out):
    """`rk4_swing_rows` with row r's network already in lane ``r % BLOCK_ROWS`` of block
    ``r // BLOCK_ROWS`` of ``blocked_re, blocked_im`` (`block_networks`): what an integrator
    that keeps its networks between calls passes, so that no call gathers them."""
    no_jac, no_networks, no_episode = np.empty((0, 0, 0)), np.empty((0, 0, 0)), np.empty(0, dtype=np.int64)
    _rk4_swing(x, h, n_steps, no_networks, no_networks, no_episode, blocked_re, blocked_im, e_mag, p_mech, m_inertia,
               d, out, no_jac, False)


@numba.njit(_JACOBIAN_SIGNATURE, cache=True)
def rk4_swing_jacobian_rows(x, h, n_steps, y_re, y_im, episode, e_mag, p_mech, m_inertia, d, out, out_jac):
    """`rk4_swing_rows` (the same numbers in ``out``) and the exact Jacobian of its map,
    ``d x_end / d x (R, 2n, 2n)`` into ``out_jac``: the tangent carried through every RK4
    stage (``K_s = A(x_s) (X + c_s h K_{s-1})``, ``A = d swing_rhs / dx``), which equals the
    chain rule of `psdse_gym.dynamics.integrators.rk4_step_jacobian` step by step."""
    no_blocks = np.empty((0, 0, 0, 0))
    _rk4_swing(x, h, n_steps, y_re, y_im, episode, no_blocks, no_blocks, e_mag, p_mech, m_inertia, d, out, out_jac,
               True)


def block_networks(y_red: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Networks ``y_red (B, n, n)`` complex in the kernel's block layout: real and imaginary
    parts ``(ceil(B / BLOCK_ROWS), n, n, BLOCK_ROWS)``, row r in lane ``r % BLOCK_ROWS`` of block
    ``r // BLOCK_ROWS`` (the last block's spare lanes zero)."""
    n_rows, n = y_red.shape[0], y_red.shape[-1]
    n_blocks = -(-n_rows // BLOCK_ROWS)
    blocked = np.zeros((2, n_blocks * BLOCK_ROWS, n, n))
    blocked[0, :n_rows], blocked[1, :n_rows] = y_red.real, y_red.imag
    blocked = np.ascontiguousarray(blocked.reshape(2, n_blocks, BLOCK_ROWS, n, n).transpose(0, 1, 3, 4, 2))
    return blocked[0], blocked[1]


def set_blocked_networks(blocked_re: np.ndarray, blocked_im: np.ndarray, rows: np.ndarray, y_red: np.ndarray) -> None:
    """Write the networks ``y_red (len(rows), n, n)`` of ``rows`` into a `block_networks` layout, in place."""
    blocks, lanes = rows // BLOCK_ROWS, rows % BLOCK_ROWS
    blocked_re[blocks, :, :, lanes] = y_red.real
    blocked_im[blocks, :, :, lanes] = y_red.imag
