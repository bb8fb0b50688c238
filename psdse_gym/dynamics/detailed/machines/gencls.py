"""GENCLS: the classical machine, a constant voltage |E'| behind the transient impedance.

States
======  ============  =====  ==========================================
k       name          unit   meaning
======  ============  =====  ==========================================
0       delta_rad     rad    rotor angle (synchronous frame)
1       omega_pu      pu     rotor speed, 1.0 = synchronous
======  ============  =====  ==========================================

Parameters (machine MVA base)
================  ======  ===========================================================
field             unit    meaning (``.dyr`` record: H, D)
================  ======  ===========================================================
h_s               s       inertia constant H
d_pu              pu      damping D, pu torque per pu speed
ra_pu             pu      armature resistance R_a (the ``.raw`` generator's ZSORCE R)
xd_prime_pu       pu      transient reactance x'_d (the ``.raw`` generator's ZSORCE X)
omega_s_rad_s     rad/s   synchronous speed 2 pi f
================  ======  ===========================================================

Equations: the shaft of `psdse_gym.dynamics.detailed.machines.common`; the stator
``v = E - (R_a + j x'_d) i`` with ``E = |E'| exp(j delta)`` (``e_d = 0``, ``e_q = |E'|``).
|E'| is fixed at initialization (reference ``e_mag_pu``); the field voltage input is ignored.

Initialization (terminal V and S from the power flow)::

    I      = conj(S / V)
    E'     = V + (R_a + j x'_d) I          -> |E'| and delta_0 = angle(E')
    P_m    = Re(E' conj(I))                (air-gap power: an equilibrium)
    omega  = 1
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases.machine_data import CLASSICAL_FIELDS
from psdse_gym.cases.psse.dyr import DyrRecord
from psdse_gym.dynamics.detailed.component import (
    MachineComponent,
    record_fields,
    require,
)
from psdse_gym.dynamics.detailed.machines.common import shaft_derivative, terminal_phasors


@dataclass(frozen=True, eq=False)
class GENCLSParams:
    """GENCLS parameters, each ``(U,)`` (table in the module docstring)."""

    h_s: NDArray[np.float64]
    d_pu: NDArray[np.float64]
    ra_pu: NDArray[np.float64]
    xd_prime_pu: NDArray[np.float64]
    omega_s_rad_s: NDArray[np.float64]


class GENCLS(MachineComponent):
    """The classical machine (see the module docstring)."""

    name: ClassVar[str] = "GENCLS"
    state_names: ClassVar[tuple[str, ...]] = ("delta_rad", "omega_pu")
    Params: ClassVar[type] = GENCLSParams

    @classmethod
    def params_from_dyr(cls, records, mbase_mva, base_mva, *, ra_pu=None, xs_pu=None, f_hz: float = 60.0):
        """Parameters from the records; ``ra_pu``, ``xs_pu`` (``(U,)``, machine base) are the ZSORCE."""
        f = record_fields(cls.name, records, ("H", "D"))
        require(cls.name, records, "H", f["H"], f["H"] > 0, "must be positive (s)")
        require(cls.name, records, "D", f["D"], f["D"] >= 0, "must be non-negative (pu)")
        u = len(records)
        ra = np.zeros(u) if ra_pu is None else np.asarray(ra_pu, dtype=float)
        xs = np.asarray(xs_pu, dtype=float) if xs_pu is not None else np.full(u, np.nan)
        require(cls.name, records, "x'_d (ZSORCE X)", xs, xs > 0, "must be positive (pu)")
        return GENCLSParams(
            h_s=f["H"], d_pu=f["D"], ra_pu=ra, xd_prime_pu=xs, omega_s_rad_s=np.full(u, 2.0 * np.pi * f_hz)
        )

    @classmethod
    def records_from(cls, records: Sequence[DyrRecord]) -> tuple[DyrRecord, ...]:
        """The classical estimator model of a case: every machine record as a GENCLS (its H and D),
        and no controls (a classical machine holds its |E'| and P_m; it has no field winding for an
        exciter to drive). Its x'_d is the generator's (`psdse_gym.cases.machine_data.classical_machines`
        sets the case's x'_d from each record's X'_d)."""
        out = []
        for r in records:
            fields = CLASSICAL_FIELDS.get(r.model.upper())
            if fields is None:
                continue
            h, d, _ = fields
            out.append(DyrRecord(model=cls.name, bus=r.bus, unit_id=r.unit_id, values=(r.values[h], r.values[d]),
                                 source=f"{r.source} (as {cls.name})"))
        return tuple(out)

    @classmethod
    def stator_impedance(cls, p: GENCLSParams):
        return p.ra_pu, p.xd_prime_pu, p.xd_prime_pu

    @classmethod
    def source_dq(cls, p: GENCLSParams, x: NDArray, refs: Mapping[str, NDArray]):
        e_q = np.broadcast_to(refs["e_mag_pu"], x.shape[:-1])
        return np.zeros_like(e_q), e_q

    @classmethod
    def initialize(cls, p: GENCLSParams, known: Mapping[str, NDArray]):
        v, i = terminal_phasors(known)
        e = v + (p.ra_pu + 1j * p.xd_prime_pu) * i
        pm = (e * np.conj(i)).real
        x0 = np.stack([np.angle(e), np.ones_like(pm)], axis=-1)
        e_mag = np.abs(e)
        return x0, {"pm_pu": pm, "efd_pu": e_mag, "i_fd_pu": e_mag, "e_mag_pu": e_mag}

    @classmethod
    def derivative(cls, p: GENCLSParams, x, signals, refs):
        te = refs["e_mag_pu"] * signals["i_q_pu"]  # e_d i_d + e_q i_q with e_d = 0: the air-gap torque
        d_delta, d_omega = shaft_derivative(x[..., 1], signals["pm_pu"], te, p.h_s, p.d_pu, p.omega_s_rad_s)
        return np.stack([d_delta, d_omega], axis=-1)

    @classmethod
    def output(cls, p: GENCLSParams, x, signals, refs):
        return {"omega_pu": x[..., 1], "i_fd_pu": np.broadcast_to(refs["e_mag_pu"], x.shape[:-1])}
