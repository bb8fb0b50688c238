"""Layout of the state vector, defined once.

For a system of n classical machines the state is ``x`` of shape ``(..., 2n)``:

========== ============ =========== ===========================================
index      symbol       unit        meaning
========== ============ =========== ===========================================
0 .. n-1   delta_i      rad         rotor angle in the synchronous reference frame
n .. 2n-1  Delta omega  rad/s       rotor speed deviation omega_i - omega_s
========== ============ =========== ===========================================

Any leading axes are batch axes (episodes, sigma points, ...). Use these helpers instead of
indexing by hand.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def n_machines_of(x: NDArray) -> int:
    """Number of machines n of a state array of shape ``(..., 2n)``."""
    size = x.shape[-1]
    if size % 2:
        raise ValueError(f"state has odd length {size}; expected 2n = [delta (n), omega (n)]")
    return size // 2


def delta_of(x: NDArray) -> NDArray:
    """Rotor angles, rad, shape ``(..., n)`` (a view)."""
    return x[..., : n_machines_of(x)]


def omega_of(x: NDArray) -> NDArray:
    """Speed deviations, rad/s, shape ``(..., n)`` (a view)."""
    return x[..., n_machines_of(x) :]


def join_state(delta_rad: NDArray, omega_rad_s: NDArray) -> NDArray[np.float64]:
    """Stack ``delta (..., n)`` and ``omega (..., n)`` into ``x (..., 2n)``."""
    return np.concatenate([delta_rad, omega_rad_s], axis=-1)


def angle_slice(n: int) -> slice:
    """Slice of the angle entries in a state of n machines."""
    return slice(0, n)


def speed_slice(n: int) -> slice:
    """Slice of the speed entries in a state of n machines."""
    return slice(n, 2 * n)


def wrap_angle(angle_rad: NDArray) -> NDArray:
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle_rad, 2 * np.pi)


def state_error(
    estimate: NDArray, truth: NDArray, angle_index: NDArray[np.int64] | slice | None = None
) -> NDArray[np.float64]:
    """``estimate - truth`` of states ``(..., N)``, rotor-angle entries wrapped to (-pi, pi].

    The one definition of a state error: the reward, the metrics and the filters' residuals
    all use it, so an angle estimate off by a whole turn is never counted as wrong.
    ``angle_index`` gives the angle entries of another layout (a detailed model's
    ``StateLayout.angle_index``); by default the state is the classical ``[delta (n), omega (n)]``.
    """
    err = np.array(estimate, dtype=float) - truth
    angles = angle_slice(n_machines_of(err)) if angle_index is None else angle_index
    err[..., angles] = wrap_angle(err[..., angles])
    return err
