"""Torch (float64) versions of the model's transition f and measurement function h.

`TorchSystemModel` holds the same per-episode quantities as `psdse_gym.model.SystemModel`
(reduced admittance and measurement matrices of every stage, machine constants) as real
float64 tensors with a leading batch axis, and evaluates::

    f(x, stage) = substeps_per_report classical RK4 steps of the swing equations over one report
    h(x, stage) = the PMU measurement vector of the rotor angles, blocks in the layout's order

with the arithmetic of `psdse_gym.dynamics.integrators.rk4_step`, `psdse_gym.dynamics.swing.swing_rhs`
and `psdse_gym.measurements.phasors.measure` (equal to them to round-off), batched and
differentiable with autograd. Complex quantities are carried as (real, imaginary) pairs of
real tensors: every operation then has an ordinary real derivative, and no complex autograd
convention is involved. In f the reduced admittance is the real block matrix
``[[G, -B], [B, G]]`` acting on ``[Re E', Im E']``: one batched product per right-hand side
instead of four (f dominates the cost of a training step).

Phasors that are exactly zero (the bus of a bolted fault) have magnitude 0 and angle 0 as in
numpy; their derivatives are defined as 0 there (``torch.where`` on safe inputs), so a
gradient through h never becomes NaN.

Shapes: ``x (B, 2n)`` or ``(B, K, 2n)``; ``stage (B,)`` integer tensor; ``z (B, [K,] m)``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import torch

from baselines.base import EstimatorError
from psdse_gym.model import ModelStructure, SystemModel

#: The tensor type of every model quantity.
DTYPE = torch.float64

_MATRICES = ("v_pmu", "v_term", "y_term", "i_branch")
#: The machine constants f and h read, ``(B, n)`` each (fields of `SwingSystem`).
_CONSTANTS = ("e_mag_pu", "p_mech_pu", "m_inertia", "d_pu")


def wrap_angle(angle_rad: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (-pi, pi] (as `psdse_gym.dynamics.state.wrap_angle`); derivative 1."""
    return math.pi - torch.remainder(math.pi - angle_rad, 2 * math.pi)


def _split(a: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    a = np.asarray(a)
    return torch.as_tensor(a.real.copy(), dtype=DTYPE), torch.as_tensor(a.imag.copy(), dtype=DTYPE)


class TorchSystemModel:
    """f and h of B episodes in torch; see the module docstring.

    Parameters
    ----------
    structure
        Sizes, layout and step (`ModelStructure`).
    arrays
        Per-episode numpy arrays named as `psdse_gym.model.SystemModel.episode_arrays` names
        them (``"system.y_red"``, ``"mats.v_pmu"``, ...; a dataset stores exactly these).

    Attributes
    ----------
    structure
        As given.
    batch_size
        B.
    y_block
        ``(B, S, 2n, 2n)`` the reduced admittance per stage as ``[[G, -B], [B, G]]``.
    mats
        Name -> (real, imag) ``(B, S, r, n)`` of each measurement matrix.
    e_mag_pu, p_mech_pu, m_inertia, d_pu
        ``(B, n)`` machine constants.
    is_angle
        ``(m,)`` bool tensor.
    """

    def __init__(self, structure: ModelStructure, arrays: Mapping[str, np.ndarray]):
        self.structure = structure
        self.y_block = _block(arrays["system.y_red"])
        self.mats = {name: _split(arrays[f"mats.{name}"]) for name in _MATRICES}
        for name in _CONSTANTS:
            setattr(self, name, torch.as_tensor(np.asarray(arrays[f"system.{name}"], dtype=np.float64), dtype=DTYPE))
        self.batch_size = int(self.e_mag_pu.shape[0])
        self.is_angle = torch.tensor(structure.is_angle, dtype=torch.bool)
        #: ``(B,)`` the stages of a live numpy model this snapshot holds (None: made from arrays).
        self.revealed_stages: np.ndarray | None = None

    @classmethod
    def from_system_model(cls, model: SystemModel) -> TorchSystemModel:
        """A snapshot of the current rows of a numpy `SystemModel` (keep it current with `sync`)."""
        if not isinstance(model, SystemModel):
            raise EstimatorError(
                f"the torch model mirrors the classical envs' SystemModel; got a {type(model).__name__} (a "
                "detailed-dynamics env's), which it does not take (`baselines.learned.numpy_model.NumpyModel` runs "
                "those)"
            )
        out = cls(model.structure, model.episode_arrays())
        out.revealed_stages = np.array(model.revealed_stages)
        return out

    def index(self, rows: torch.Tensor | np.ndarray | slice) -> TorchSystemModel:
        """The episodes ``rows`` as a new model (tensors indexed, not shared)."""
        out = object.__new__(TorchSystemModel)
        out.structure = self.structure
        out.y_block = self.y_block[rows]
        out.mats = {name: (re[rows], im[rows]) for name, (re, im) in self.mats.items()}
        for name in _CONSTANTS:
            setattr(out, name, getattr(self, name)[rows])
        out.batch_size = int(out.e_mag_pu.shape[0])
        out.is_angle = self.is_angle
        out.revealed_stages = None
        return out

    def refresh(self, model: Any, rows: np.ndarray) -> None:
        """Copy rows ``rows`` of the (live) numpy model in again (after the env reset them)."""
        rows = np.asarray(rows)
        fresh = model.take(rows)
        index = torch.as_tensor(rows, dtype=torch.long)
        self.y_block[index] = _block(fresh.system.y_red)
        for name in _MATRICES:
            re, im = _split(getattr(fresh.mats, name))
            self.mats[name][0][index], self.mats[name][1][index] = re, im
        for name in _CONSTANTS:
            getattr(self, name)[index] = torch.as_tensor(getattr(fresh.system, name), dtype=DTYPE)
        if self.revealed_stages is not None:
            self.revealed_stages[rows] = fresh.revealed_stages

    def sync(self, model: SystemModel) -> None:
        """Copy in the rows of a live numpy model whose telemetry has shown a new stage since."""
        changed = np.flatnonzero(np.asarray(model.revealed_stages) != self.revealed_stages)
        if changed.size:
            self.refresh(model, changed)

    # ------------------------------------------------------------ helpers
    def _select(self, stage: torch.Tensor, ndim: int) -> tuple:
        """Stage-selected quantities, shaped to broadcast against ``x (B, [K,] 2n)``."""
        stage = torch.as_tensor(stage, dtype=torch.long).reshape(-1)
        if stage.shape[0] != self.batch_size:
            raise ValueError(f"stage has {stage.shape[0]} entries for a batch of {self.batch_size} episodes")
        rows = torch.arange(self.batch_size)
        y = self.y_block[rows, stage]
        mats = {name: (re[rows, stage], im[rows, stage]) for name, (re, im) in self.mats.items()}
        params = (self.e_mag_pu, self.p_mech_pu, self.m_inertia, self.d_pu)
        if ndim == 3:
            y = y[:, None]
            mats = {name: (re[:, None], im[:, None]) for name, (re, im) in mats.items()}
            params = tuple(p[:, None] for p in params)
        return y, mats, params

    # ------------------------------------------------------------ transition
    def f(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """State after one report interval with the network of ``stage``, ``(B, [K,] 2n)``."""
        y, _, (e, pm, m, d) = self._select(stage, x.dim())
        h = self.structure.dt_s
        for _ in range(self.structure.substeps_per_report):
            x = rk4_step(x, h, y, e, pm, m, d)
        return x

    # ------------------------------------------------------------ measurement
    def h(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """Noise-free measurements ``(B, [K,] m)`` of the states ``x`` in ``stage``."""
        _, mats, (e, *_) = self._select(stage, x.dim())
        n = self.structure.n_machines
        return measure(x[..., :n], e, mats, self.structure.kinds)

    def residual_z(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``a - b`` for measurement vectors, angle channels wrapped to (-pi, pi]."""
        r = a - b
        return torch.where(self.is_angle, wrap_angle(r), r)

    def residual_x(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``a - b`` for states, rotor-angle entries wrapped to (-pi, pi]."""
        n = self.structure.n_machines
        r = a - b
        return torch.cat([wrap_angle(r[..., :n]), r[..., n:]], dim=-1)


# ---------------------------------------------------------------- pure functions
def _apply(a_re: torch.Tensor, a_im: torch.Tensor, e_re: torch.Tensor, e_im: torch.Tensor) -> tuple:
    """``u = A e`` for complex A ``(..., r, n)`` and e ``(..., n)``, as (real, imag) ``(..., r)``."""
    er, ei = e_re.unsqueeze(-1), e_im.unsqueeze(-1)
    u_re = (a_re @ er - a_im @ ei).squeeze(-1)
    u_im = (a_re @ ei + a_im @ er).squeeze(-1)
    return u_re, u_im


def _block(y_red: np.ndarray) -> torch.Tensor:
    """``[[G, -B], [B, G]]`` of a complex ``(..., n, n)`` admittance, ``(..., 2n, 2n)``."""
    g, b = _split(y_red)
    return torch.cat([torch.cat([g, -b], dim=-1), torch.cat([b, g], dim=-1)], dim=-2)


def swing_rhs(
    x: torch.Tensor, y_block: torch.Tensor, e_mag: torch.Tensor, p_mech: torch.Tensor, m: torch.Tensor,
    d: torch.Tensor,
) -> torch.Tensor:
    """d x / d t of the swing equations (`psdse_gym.dynamics.swing.swing_rhs`), ``(..., 2n)``.

    ``P_e = Re(E' conj(Y E'))`` with ``E' = |E'| (cos delta + j sin delta)``; ``y_block`` is
    ``Y = G + jB`` as ``[[G, -B], [B, G]]`` (so ``[Re I, Im I] = y_block [Re E', Im E']``).
    """
    n = x.shape[-1] // 2
    delta, omega = x[..., :n], x[..., n:]
    e = torch.cat([e_mag * torch.cos(delta), e_mag * torch.sin(delta)], dim=-1)
    i = (y_block @ e.unsqueeze(-1)).squeeze(-1)
    e_times_i = e * i
    p_e = e_times_i[..., :n] + e_times_i[..., n:]  # Re E' Re I + Im E' Im I
    return torch.cat([omega, (p_mech - p_e - d * omega) / m], dim=-1)


def rk4_step(
    x: torch.Tensor, h: float, y_block: torch.Tensor, e_mag: torch.Tensor, p_mech: torch.Tensor,
    m: torch.Tensor, d: torch.Tensor,
) -> torch.Tensor:
    """One classical RK4 step of ``h`` seconds (`psdse_gym.dynamics.integrators.rk4_step`)."""
    k1 = swing_rhs(x, y_block, e_mag, p_mech, m, d)
    k2 = swing_rhs(x + (0.5 * h) * k1, y_block, e_mag, p_mech, m, d)
    k3 = swing_rhs(x + (0.5 * h) * k2, y_block, e_mag, p_mech, m, d)
    k4 = swing_rhs(x + h * k3, y_block, e_mag, p_mech, m, d)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _magnitude_and_angle(u_re: torch.Tensor, u_im: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """|u| and angle(u), both 0 (with derivative 0) where u is exactly zero, as numpy gives."""
    r2 = u_re * u_re + u_im * u_im
    live = r2 > 0.0
    safe_re = torch.where(live, u_re, torch.ones_like(u_re))
    safe_im = torch.where(live, u_im, torch.zeros_like(u_im))
    magnitude = torch.where(live, torch.sqrt(safe_re * safe_re + safe_im * safe_im), torch.zeros_like(u_re))
    angle = torch.where(live, torch.atan2(safe_im, safe_re), torch.zeros_like(u_re))
    return magnitude, angle


def measure(
    delta_rad: torch.Tensor, e_mag_pu: torch.Tensor, mats: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
    kinds: tuple[str, ...],
) -> torch.Tensor:
    """Noise-free measurement vector ``(..., m)`` (`psdse_gym.measurements.phasors.measure`).

    ``mats`` maps ``v_pmu``, ``v_term``, ``y_term``, ``i_branch`` to (real, imag) matrices of
    the stage in force, broadcasting against ``delta_rad[..., None, :]``.
    """
    e_re, e_im = e_mag_pu * torch.cos(delta_rad), e_mag_pu * torch.sin(delta_rad)
    parts = []
    if "p_gen" in kinds or "q_gen" in kinds:
        v_re, v_im = _apply(*mats["v_term"], e_re, e_im)
        i_re, i_im = _apply(*mats["y_term"], e_re, e_im)
        # S = V conj(I)
        if "p_gen" in kinds:
            parts.append(v_re * i_re + v_im * i_im)
        if "q_gen" in kinds:
            parts.append(v_im * i_re - v_re * i_im)
    for mag, ang, name in (("vm", "va", "v_pmu"), ("i_mag", "i_ang", "i_branch")):
        if mag in kinds or ang in kinds:
            magnitude, angle = _magnitude_and_angle(*_apply(*mats[name], e_re, e_im))
            if mag in kinds:
                parts.append(magnitude)
            if ang in kinds:
                parts.append(angle)
    return torch.cat(parts, dim=-1)
