"""The component interface of the detailed dynamics: one class per PSS/E model, all pure classmethods.

A generator is a composition of components that talk through a small fixed set of shared
signals (PowerSimulationsDynamics.jl's decomposition): a machine, and optionally an exciter,
a governor and a stabilizer. Each model is one module holding one `Component` subclass
(registered in `psdse_gym.dynamics.detailed.registry`) with

- ``name``: the PSS/E model name (upper case), ``kind``: ``"machine"``, ``"exciter"``,
  ``"governor"`` or ``"stabilizer"``;
- ``state_names``: the order of its k states (units in the model's module docstring);
- ``Params``: a frozen dataclass whose fields are arrays ``(U,)`` over the U units of the model;
- ``params_from_dyr``, ``initialize``, ``derivative``, ``output`` (signatures below).

Shared signals (per machine unit, arrays ``(B, U)``; machine MVA base where a base applies)
=============  ============================================================================
``omega_pu``   rotor speed, 1.0 = synchronous (a machine state)
``v_t_pu``     terminal voltage magnitude (network result)
``p_e_pu``     electrical active power output at the terminal (machine base)
``q_e_pu``     electrical reactive power output at the terminal (machine base)
``i_fd_pu``    field current in PSS/E's LadIfd convention where the machine defines it;
               machines without one give the value at which LadIfd = E_fd in steady state
``efd_pu``     field voltage: exciter output, machine input (GENCLS ignores it)
``pm_pu``      mechanical power: governor output, machine input (no governor: held at its
               initial value)
``v_s_pu``     stabilizer output, exciter input (0 when the unit has no stabilizer)
=============  ============================================================================

References fixed at initialization: ``v_ref_pu`` (exciter), ``p_ref_pu`` (governor).

Machines additionally see their terminal quantities in their own rotor (d, q) frame,
``v_d_pu``, ``v_q_pu``, ``i_d_pu``, ``i_q_pu`` (current out of the machine, machine base), and
expose to the network a source behind a stator impedance (`MachineComponent`).

Evaluation order in one derivative call: machines' internal voltages from states, network
solution (terminal V, I), machine outputs, stabilizer outputs, exciter outputs, governor
outputs, all derivatives. A control output may feed through directly along this order but
never loops algebraically with another control. A control's derivative reads only the
machine's signals and the outputs of the kinds before its own (an exciter's reads ``v_s_pu``,
never ``efd_pu`` or ``pm_pu``), so each control's output and derivative are evaluated together
(`Component.output_and_derivative`) when its output is due.

Limits: windup limits clip an output only; non-windup (anti-windup) limits hold the state
inside [min, max] (its derivative zeroed when it sits at a limit and pushes outward), as
PSS/E defines them for each model; `psdse_gym.dynamics.detailed.blocks` holds one
implementation of each.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from psdse_gym.errors import CaseError

if TYPE_CHECKING:  # the reader is only needed for type hints here
    from psdse_gym.cases.psse.dyr import DyrRecord

#: Kinds of component, in the order their outputs are evaluated after the network solution.
KINDS = ("machine", "stabilizer", "exciter", "governor")

#: The shared per-unit signals (see the module docstring).
SIGNALS = ("omega_pu", "v_t_pu", "p_e_pu", "q_e_pu", "i_fd_pu", "efd_pu", "pm_pu", "v_s_pu")

#: Terminal quantities a machine sees in its own (d, q) frame.
MACHINE_FRAME_SIGNALS = ("v_d_pu", "v_q_pu", "i_d_pu", "i_q_pu")

#: References fixed at initialization.
REFERENCES = ("v_ref_pu", "p_ref_pu")


class Component:
    """Base class of every detailed model; all methods are pure classmethods.

    Subclasses set the class variables and implement the four methods; arrays of parameters
    are ``(U,)``, states ``(B, U, k)``, signals ``(B, U)``, references ``(B, U)`` or ``(U,)``.
    """

    name: ClassVar[str]
    kind: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    Params: ClassVar[type]

    @classmethod
    def params_from_dyr(cls, records: Sequence[DyrRecord], mbase_mva: NDArray, base_mva: float):
        """Parameters of the U units of this model from their ``.dyr`` records.

        Parameters
        ----------
        records
            This model's records, one per unit, in the order of the units.
        mbase_mva
            Machine MVA base of each unit's generator, ``(U,)``.
        base_mva
            System MVA base.

        Returns
        -------
        Params
            Fields ``(U,)``, in the units the model's docstring states.

        Raises
        ------
        CaseError
            A record with the wrong number of values or a bad value, naming ``record.source``.
        """
        raise NotImplementedError

    @classmethod
    def initialize(cls, p, known: Mapping[str, NDArray]) -> tuple[NDArray[np.float64], dict[str, NDArray]]:
        """Initial states from the signals the power flow (and the machine) fix.

        Parameters
        ----------
        p
            Parameters, fields ``(U,)``.
        known
            Signals fixed by the power flow and the machine's initialization, each ``(U,)``.

        Returns
        -------
        x0, fixed
            States ``(U, k)`` and the outputs/references this unit fixes (``(U,)`` each), e.g.
            ``{"v_ref_pu": ...}``.

        Raises
        ------
        SimulationError
            A limit violated at initialization, naming the unit (see `unit_label`).
        """
        raise NotImplementedError

    @classmethod
    def derivative(
        cls, p, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]
    ) -> NDArray[np.float64]:
        """dx/dt, ``(B, U, k)``, time in s, for states ``x (B, U, k)`` and signals ``(B, U)``."""
        raise NotImplementedError

    @classmethod
    def output(
        cls, p, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]
    ) -> dict[str, NDArray]:
        """The signals this unit outputs, each ``(B, U)``."""
        raise NotImplementedError

    @classmethod
    def output_and_derivative(
        cls, p, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]
    ) -> tuple[dict[str, NDArray], NDArray[np.float64]]:
        """`output` and `derivative` together, ``(signals out, dx/dt (B, U, k))``: how a control is evaluated.

        A control's derivative reads only signals that are final when its output is evaluated (the
        machine's, and the outputs of the kinds before its own; see the evaluation order), so
        `DetailedSystem.derivative` evaluates both there, once. The base class calls the two
        methods; a model whose output and derivative come out of one pass through its block
        diagram returns both from that pass.
        """
        return cls.output(p, x, signals, refs), cls.derivative(p, x, signals, refs)

    @classmethod
    def project(cls, p, x: NDArray, signals: Mapping[str, NDArray]) -> NDArray:
        """States ``(B, U, k)`` brought back inside their non-windup limits after an integration step.

        Optional: a model with non-windup limits defines it (an explicit step may carry a limited
        state past its limit); the integrator calls it after every step. The base class has none.
        """
        raise NotImplementedError

    @classmethod
    def n_states(cls) -> int:
        """Number of states k of one unit."""
        return len(cls.state_names)


class MachineComponent(Component):
    """A machine: a source behind a stator impedance in its rotor (d, q) frame.

    The rotor frame is PSS/E's and ANDES's: the q axis leads the d axis, and a phasor in the
    network frame maps to ``(d + j q) = V exp(-j (delta - pi/2))``. The stator equations
    (no stator transients) are::

        v_d = e_d - R_a i_d + x_q'' i_q
        v_q = e_q - R_a i_q - x_d'' i_d

    with the source ``(e_d, e_q)`` a function of the states (`source_dq`) and the impedance of
    `stator_impedance`, both machine base. With ``x_d'' = x_q''`` this is a voltage source
    ``E = (e_d + j e_q) exp(j (delta - pi/2))`` behind ``R_a + j x''`` in the network frame.

    The first two states of every machine are ``delta_rad`` (rotor angle, rad, synchronous
    frame) and ``omega_pu`` (speed, 1.0 = synchronous).
    """

    kind: ClassVar[str] = "machine"

    @classmethod
    def stator_impedance(cls, p) -> tuple[NDArray, NDArray, NDArray]:
        """``(R_a, x_d'', x_q'')``, each ``(U,)``, pu on the machine base (the source's impedance)."""
        raise NotImplementedError

    @classmethod
    def source_dq(cls, p, x: NDArray, refs: Mapping[str, NDArray]) -> tuple[NDArray, NDArray]:
        """The source ``(e_d, e_q)`` behind the stator impedance, each ``(B, U)``, pu.

        Affine in the states (a fixed combination of fluxes or EMFs, or a constant): the rates of
        the sources along the motion (`DetailedSystem.source_motion`, the PMU's frequency) are its
        linear part applied to dx/dt.
        """
        raise NotImplementedError

    @classmethod
    def h_s(cls, p) -> NDArray[np.float64]:
        """Inertia constant H on the machine base, s, ``(U,)`` (centre-of-inertia weights)."""
        return p.h_s


def unit_label(record: DyrRecord) -> str:
    """How errors name a unit: ``"EXDC2 at bus 1, id '1' (kundur.dyr:5)"``."""
    return f"{record.model} at bus {record.bus}, id {record.unit_id!r} ({record.source})"


def record_fields(
    model: str, records: Sequence[DyrRecord], names: Sequence[str], n_optional: int = 0
) -> dict[str, NDArray[np.float64]]:
    """The numeric fields of a model's records as arrays ``(U,)``, by name, in PSS/E order.

    Parameters
    ----------
    model
        The model name, for messages.
    records
        One record per unit.
    names
        Field names in the record's order (after bus, model and id).
    n_optional
        How many trailing fields may be missing (they read as 0).

    Raises
    ------
    CaseError
        A record with too few or too many values, or a non-finite value, naming its source.
    """
    n = len(names)
    out = np.zeros((len(records), n))
    for u, record in enumerate(records):
        values = tuple(record.values)
        if not (n - n_optional <= len(values) <= n):
            expected = str(n) if n_optional == 0 else f"{n - n_optional} to {n}"
            raise CaseError(
                f"{unit_label(record)}: {model} takes {expected} values ({', '.join(names)}), got {len(values)}"
            )
        row = np.array(values, dtype=float)
        if not np.all(np.isfinite(row)):
            bad = names[int(np.flatnonzero(~np.isfinite(row))[0])]
            raise CaseError(f"{unit_label(record)}: {model} value {bad} is not finite")
        out[u, : len(values)] = row
    return {name: out[:, k].copy() for k, name in enumerate(names)}


def require(
    model: str, records: Sequence[DyrRecord], name: str, values: NDArray, ok: NDArray, rule: str
) -> None:
    """Raise `CaseError` naming the first unit whose ``values`` fail ``ok`` (``rule`` says what is valid)."""
    bad = np.flatnonzero(~np.asarray(ok, dtype=bool))
    if bad.size:
        u = int(bad[0])
        raise CaseError(f"{unit_label(records[u])}: {model} {name} = {float(values[u]):g} {rule}")
