"""SEXS: PSS/E's simplified excitation system, a lead-lag and a limited first-order exciter.

Block diagram::

    v_err = V_ref + V_S - v_t
    v_err -> (1+sT_A)/(1+sT_B) -> K/(1+sT_E) [non-windup E_MIN..E_MAX] -> E_fd

with ``T_A = (T_A/T_B) T_B`` from the record's ratio. T_B = 0 makes the lead-lag a
pass-through, T_E = 0 the exciter algebraic (its limit a clip).

States
======  ==========  =====  ===============================================
k       name        unit   meaning
======  ==========  =====  ===============================================
0       x_ll_pu     pu     lead-lag state (unused when T_B = 0)
1       efd_pu      pu     field voltage E_fd, the exciter lag's state
======  ==========  =====  ===============================================

Parameters (``.dyr`` record, PSS/E order: TA/TB, TB, K, TE, EMIN, EMAX; machine base)
=============  ======  =================================================
field          unit    meaning
=============  ======  =================================================
t_a_s          s       lead time constant T_A = (T_A/T_B) T_B
t_b_s          s       lag time constant T_B (0: no lead-lag)
k              pu      gain K (> 0)
t_e_s          s       exciter time constant T_E (0: algebraic)
e_min_pu       pu      E_MIN, lower limit of E_fd
e_max_pu       pu      E_MAX, upper limit of E_fd (> E_MIN)
=============  ======  =================================================

Initialization from E_fd0, V_T0, V_S0: ``E_MIN <= E_fd0 <= E_MAX`` (else SimulationError),
``V_ref = V_T0 + E_fd0 / K - V_S0``, ``x_ll = E_fd0 / K``, ``efd = E_fd0`` (the last two
evaluated forward from V_ref, so the derivative vanishes to rounding).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.detailed import blocks
from psdse_gym.dynamics.detailed.component import (
    Component,
    record_fields,
    require,
    unit_label,
)

FIELDS = ("TA/TB", "TB", "K", "TE", "EMIN", "EMAX")


@dataclass(frozen=True, eq=False)
class SEXSParams:
    """SEXS parameters, each ``(U,)`` (table in the module docstring); ``labels`` name the units."""

    labels: tuple[str, ...]
    t_a_s: NDArray[np.float64]
    t_b_s: NDArray[np.float64]
    k: NDArray[np.float64]
    t_e_s: NDArray[np.float64]
    e_min_pu: NDArray[np.float64]
    e_max_pu: NDArray[np.float64]


class SEXS(Component):
    """Simplified excitation system (see the module docstring)."""

    name: ClassVar[str] = "SEXS"
    kind: ClassVar[str] = "exciter"
    state_names: ClassVar[tuple[str, ...]] = ("x_ll_pu", "efd_pu")
    Params: ClassVar[type] = SEXSParams

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> SEXSParams:
        """Parameters from the records (machine base already: no conversion)."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        for name in ("TA/TB", "TB", "TE"):
            require(m, records, name, f[name], f[name] >= 0, "must be non-negative")
        require(m, records, "K", f["K"], f["K"] > 0, "must be positive")
        require(m, records, "EMAX", f["EMAX"], f["EMAX"] > f["EMIN"], "must exceed EMIN")
        return SEXSParams(
            labels=tuple(unit_label(r) for r in records),
            t_a_s=f["TA/TB"] * f["TB"], t_b_s=f["TB"], k=f["K"], t_e_s=f["TE"],
            e_min_pu=f["EMIN"], e_max_pu=f["EMAX"],
        )

    @classmethod
    def initialize(cls, p: SEXSParams, known: Mapping[str, NDArray]):
        efd0 = np.asarray(known["efd_pu"], dtype=float)
        v_t0 = np.asarray(known["v_t_pu"], dtype=float)
        v_s0 = np.asarray(known.get("v_s_pu", np.zeros_like(efd0)), dtype=float)
        blocks.check_within_limits(
            p.labels, "E_fd", efd0, p.e_min_pu, p.e_max_pu, "E_fd from the machine's initialization"
        )
        v_ref = v_t0 + efd0 / p.k - v_s0
        v_err = v_ref + v_s0 - v_t0
        y_ll, _ = blocks.lead_lag(v_err, v_err, p.t_a_s, p.t_b_s)
        return np.stack([v_err, p.k * y_ll], axis=-1), {"v_ref_pu": v_ref}

    @classmethod
    def _chain(cls, p: SEXSParams, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]):
        """E_fd and the state derivatives."""
        v_err = refs["v_ref_pu"] + signals.get("v_s_pu", 0.0) - signals["v_t_pu"]
        y_ll, d_ll = blocks.lead_lag(x[..., 0], v_err, p.t_a_s, p.t_b_s)
        efd, d_efd = blocks.lag_nonwindup(x[..., 1], y_ll, p.k, p.t_e_s, p.e_min_pu, p.e_max_pu)
        return efd, np.stack(np.broadcast_arrays(d_ll, d_efd), axis=-1)

    @classmethod
    def derivative(cls, p: SEXSParams, x, signals, refs):
        return cls._chain(p, x, signals, refs)[1]

    @classmethod
    def output(cls, p: SEXSParams, x, signals, refs):
        return {"efd_pu": cls._chain(p, x, signals, refs)[0]}

    @classmethod
    def output_and_derivative(cls, p: SEXSParams, x, signals, refs):
        y, dx = cls._chain(p, x, signals, refs)
        return {"efd_pu": y}, dx

    @classmethod
    def project(cls, p: SEXSParams, x: NDArray, signals: Mapping[str, NDArray]) -> NDArray[np.float64]:
        """States ``(B, U, k)`` with E_fd put back inside its non-windup limits (after an integration step)."""
        out = np.array(x, copy=True)
        out[..., 1] = blocks.project_nonwindup(out[..., 1], p.e_min_pu, p.e_max_pu)
        return out
