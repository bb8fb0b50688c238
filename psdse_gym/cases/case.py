"""The `Case` dataclass: a power network plus classical-machine data, validated on creation.

All arrays are 1-D numpy arrays, one entry per bus, generator or branch, in the order of the
source file. Bus numbers are the file's external numbers (``bus_id``); `Case.bus_index`
maps them to positions. Electrical quantities follow MATPOWER's conventions: powers in MW /
MVAr, impedances in per unit on the system base ``base_mva``, angles in degrees at this I/O
layer (radians everywhere inside the physics).

Machine data are per generator row, on the **system** base:

============  =========================================================  =====================
field         meaning                                                    unit
============  =========================================================  =====================
h_s           inertia constant H                                         s (on ``base_mva``)
xd_prime_pu   transient reactance x'_d                                   pu (on ``base_mva``)
ra_pu         armature resistance R_a                                    pu (on ``base_mva``)
d_pu          damping D in  M dΔω/dt = P_m - P_e - D Δω                  pu power per rad/s
============  =========================================================  =====================
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from psdse_gym.errors import CaseError
from psdse_gym.validation import boolean, real

if TYPE_CHECKING:  # the PSS/E reader imports this module; the record type is only a hint here
    from psdse_gym.cases.psse.dyr import DyrRecord

#: MATPOWER bus types.
PQ, PV, REF, ISOLATED = 1, 2, 3, 4


def _float_array(name: str, values: ArrayLike, allow_inf: bool = False) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64, copy=True).reshape(-1)
    ok = ~np.isnan(array) if allow_inf else np.isfinite(array)
    if not np.all(ok):
        bad = np.flatnonzero(~ok)
        raise CaseError(f"{name} has {'NaN' if allow_inf else 'non-finite'} values at rows {bad.tolist()}")
    array.flags.writeable = False
    return array


def _int_array(name: str, values: ArrayLike) -> NDArray[np.int64]:
    try:
        array = np.array(values, dtype=np.float64, copy=True).reshape(-1)
    except (TypeError, ValueError):
        raise CaseError(f"{name} must hold integers, got {values!r:.200}") from None
    bad = ~np.isfinite(array) | (array != np.round(array))
    if np.any(bad):
        rows = np.flatnonzero(bad)
        # A bus number such as 2.7 is refused, never truncated to 2.
        raise CaseError(
            f"{name} must hold integers; rows {rows[:10].tolist()}{' ...' if len(rows) > 10 else ''} "
            f"have {array[rows[:10]].tolist()}"
        )
    out = array.astype(np.int64)
    out.flags.writeable = False
    return out


def _bool_array(values: ArrayLike) -> NDArray[np.bool_]:
    out = np.array(values, dtype=np.float64, copy=True).reshape(-1) > 0
    out.flags.writeable = False
    return out


def _unit_ids(values: Sequence[str] | NDArray[np.str_], n_gen: int) -> NDArray[np.str_]:
    ids = [str(v).strip() for v in np.asarray(values, dtype=object).reshape(-1)]
    if len(ids) != n_gen:
        raise CaseError(f"gen.unit_id has {len(ids)} entries for {n_gen} generators")
    if any(not i for i in ids):
        raise CaseError(f"gen.unit_id has empty identifiers at rows {[k for k, i in enumerate(ids) if not i]}")
    out = np.array(ids, dtype=np.str_)
    out.flags.writeable = False
    return out


def _numbered_at_bus(bus_id: NDArray[np.int64]) -> NDArray[np.str_]:
    """``"1"``, ``"2"``, ... for the generators at each bus, in row order."""
    counts: dict[int, int] = {}
    ids = []
    for bus in bus_id.tolist():
        counts[bus] = counts.get(bus, 0) + 1
        ids.append(str(counts[bus]))
    out = np.array(ids, dtype=np.str_)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Buses:
    """Bus table (MATPOWER ``bus`` columns 1-10). Shapes ``(n_bus,)``."""

    bus_id: NDArray[np.int64]
    bus_type: NDArray[np.int64]
    pd_mw: NDArray[np.float64]
    qd_mvar: NDArray[np.float64]
    gs_mw: NDArray[np.float64]
    bs_mvar: NDArray[np.float64]
    vm_pu: NDArray[np.float64]
    va_deg: NDArray[np.float64]
    base_kv: NDArray[np.float64]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            cast = _int_array if f.name in ("bus_id", "bus_type") else _float_array
            object.__setattr__(self, f.name, cast(f"bus.{f.name}", getattr(self, f.name)))

    def __len__(self) -> int:
        return len(self.bus_id)


@dataclass(frozen=True, eq=False)
class Generators:
    """Generator table (MATPOWER ``gen`` columns 1-10). Shapes ``(n_gen,)``.

    ``unit_id`` is the machine identifier at its bus (PSS/E's generator ``ID``, stripped), by
    which dynamic data attach to a row; left out, the units at each bus are numbered ``"1"``,
    ``"2"``, ... in row order (a MATPOWER case's single unit at a bus is ``"1"``).
    """

    bus_id: NDArray[np.int64]
    pg_mw: NDArray[np.float64]
    qg_mvar: NDArray[np.float64]
    qmax_mvar: NDArray[np.float64]
    qmin_mvar: NDArray[np.float64]
    vg_pu: NDArray[np.float64]
    mbase_mva: NDArray[np.float64]
    in_service: NDArray[np.bool_]
    pmax_mw: NDArray[np.float64]
    unit_id: NDArray[np.str_] | Sequence[str] | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "bus_id":
                value = _int_array("gen.bus_id", value)
            elif f.name == "unit_id":
                value = _numbered_at_bus(self.bus_id) if value is None else _unit_ids(value, len(self.bus_id))
            elif f.name == "in_service":
                value = _bool_array(value)
            else:
                # MATPOWER files may write Inf for unbounded limits.
                limit = f.name in ("qmax_mvar", "qmin_mvar", "pmax_mw")
                value = _float_array(f"gen.{f.name}", value, allow_inf=limit)
            object.__setattr__(self, f.name, value)

    def __len__(self) -> int:
        return len(self.bus_id)


@dataclass(frozen=True, eq=False)
class Branches:
    """Branch table (MATPOWER ``branch`` columns 1-5, 9-11). Shapes ``(n_branch,)``.

    ``tap_ratio`` is the off-nominal turns ratio at the from end; MATPOWER's 0 ("a line")
    is stored as 1.0. ``shift_deg`` is the phase shift, from-end voltage leading.
    """

    from_bus: NDArray[np.int64]
    to_bus: NDArray[np.int64]
    r_pu: NDArray[np.float64]
    x_pu: NDArray[np.float64]
    b_pu: NDArray[np.float64]
    tap_ratio: NDArray[np.float64]
    shift_deg: NDArray[np.float64]
    in_service: NDArray[np.bool_]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("from_bus", "to_bus"):
                value = _int_array(f"branch.{f.name}", value)
            elif f.name == "in_service":
                value = _bool_array(value)
            else:
                value = _float_array(f"branch.{f.name}", value)
            object.__setattr__(self, f.name, value)
        tap = np.where(self.tap_ratio == 0.0, 1.0, self.tap_ratio)
        tap.flags.writeable = False
        object.__setattr__(self, "tap_ratio", tap)

    def __len__(self) -> int:
        return len(self.from_bus)


@dataclass(frozen=True, eq=False)
class Machines:
    """Classical machine data, one row per generator, on the system base (see module doc)."""

    h_s: NDArray[np.float64]
    xd_prime_pu: NDArray[np.float64]
    ra_pu: NDArray[np.float64]
    d_pu: NDArray[np.float64]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _float_array(f"machine.{f.name}", getattr(self, f.name)))

    def __len__(self) -> int:
        return len(self.h_s)


@dataclass(frozen=True, eq=False)
class Case:
    """A power network with classical machine data.

    Parameters
    ----------
    name
        Short name (``"wscc9"``, ``"ieee39"``, a file stem, ...).
    base_mva
        System MVA base.
    buses, generators, branches, machines
        The tables; ``machines`` is aligned with ``generators`` row by row.
    f_hz
        Nominal frequency; the synchronous speed is ``omega_s = 2 pi f_hz`` rad/s.
    source
        Where the numbers came from (provenance, recorded in results).
    enforce_q_limits
        Whether the power flow of this case holds generators at their Q limits (MATPOWER's
        ``ENFORCE_Q_LIMS = 1``, see `psdse_gym.grid.solve_power_flow`). Off by default: a
        case is solved as given, as PYPOWER's ``runpf`` does.
    dynamics
        PSS/E dynamic-data records (`psdse_gym.cases.psse.DyrRecord`) of the case's units, in
        file order; each names an in-service generator by ``(bus, unit_id)``. Empty for a case
        with classical machines only. Which models are supported is the dynamics layer's call.

    Raises
    ------
    CaseError
        On any inconsistency, naming the bad rows.
    """

    name: str
    base_mva: float
    buses: Buses
    generators: Generators
    branches: Branches
    machines: Machines
    f_hz: float = 60.0
    source: str = ""
    enforce_q_limits: bool = False
    dynamics: tuple[DyrRecord, ...] = ()
    _index: dict[int, int] = field(init=False, repr=False, compare=False)
    _bus_order: NDArray[np.int64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {int(b): i for i, b in enumerate(self.buses.bus_id)})
        # The bus table's positions in ascending bus number, for `bus_index`'s one search.
        object.__setattr__(self, "_bus_order", np.argsort(self.buses.bus_id, kind="stable"))
        object.__setattr__(self, "dynamics", tuple(self.dynamics))
        _validate(self)

    # ------------------------------------------------------------------ sizes
    @property
    def n_bus(self) -> int:
        return len(self.buses)

    @property
    def n_machines(self) -> int:
        """Number of in-service generators (each is one classical machine)."""
        return int(np.count_nonzero(self.generators.in_service))

    @property
    def omega_s_rad_s(self) -> float:
        """Synchronous speed, rad/s."""
        return 2.0 * np.pi * self.f_hz

    # --------------------------------------------------------------- indexing
    def bus_index(self, bus_ids: ArrayLike) -> NDArray[np.int64]:
        """Positions of external bus numbers; raises `CaseError` naming an unknown bus."""
        ids = np.atleast_1d(np.asarray(bus_ids))
        # Fast path, one search for all (called for thousands of branch ends on big cases).
        if ids.dtype.kind in "iu" or (ids.dtype.kind == "f" and np.all(np.isfinite(ids))):
            as_int = ids.astype(np.int64)
            k, found = self._search_sorted(as_int)
            if np.all(found & (as_int == ids)):
                return self._bus_order[k]
        out = np.empty(ids.shape, dtype=np.int64)
        for k, b in enumerate(ids.reshape(-1)):
            try:
                out.reshape(-1)[k] = self._index[int(b)]
            except (KeyError, ValueError, TypeError):
                raise CaseError(
                    f"unknown bus {b.item()!r} in case {self.name!r}; buses are "
                    f"{_summarize(self.buses.bus_id)}"
                ) from None
        return out

    def _search_sorted(self, ids: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """``(k, found)``: where integer bus numbers ``ids`` fall in the ascending bus order
        (`_bus_order`), and which of them are buses of the case."""
        sorted_ids = self.buses.bus_id[self._bus_order]
        k = np.minimum(np.searchsorted(sorted_ids, ids), len(sorted_ids) - 1)
        return k, sorted_ids[k] == ids

    def has_bus(self, bus_id: int) -> bool:
        return int(bus_id) in self._index

    def generator_row(self, bus: int, unit_id: str) -> int:
        """Row of the generator ``unit_id`` at external bus ``bus``; `CaseError` if none."""
        gens = self.generators
        rows = np.flatnonzero((gens.bus_id == int(bus)) & (gens.unit_id == str(unit_id).strip()))
        if len(rows) == 0:
            at_bus = gens.unit_id[gens.bus_id == int(bus)].tolist()
            raise CaseError(
                f"case {self.name!r} has no generator {str(unit_id).strip()!r} at bus {int(bus)}; "
                f"units there: {at_bus}"
            )
        return int(rows[0])

    def machine_bus_index(self) -> NDArray[np.int64]:
        """Bus position of each in-service machine, shape ``(n_machines,)``."""
        return self.bus_index(self.generators.bus_id[self.generators.in_service])

    def replace(self, **changes: object) -> Case:
        """A copy with some fields replaced (re-validated)."""
        return dataclasses.replace(self, **changes)


def _summarize(ids: NDArray[np.int64], limit: int = 12) -> str:
    listed = ", ".join(str(int(i)) for i in ids[:limit])
    return f"[{listed}{', ...' if len(ids) > limit else ''}] ({len(ids)} buses)"


def _validate(case: Case) -> None:
    """Raise `CaseError` for the first inconsistency found, naming it."""
    name = case.name
    real(f"case {name!r}: base_mva", case.base_mva, CaseError, low=0.0, low_open=True)
    real(f"case {name!r}: f_hz", case.f_hz, CaseError, low=0.0, low_open=True)
    boolean(f"case {name!r}: enforce_q_limits", case.enforce_q_limits, CaseError)
    buses, gens, branches, machines = case.buses, case.generators, case.branches, case.machines
    if len(buses) == 0:
        raise CaseError(f"case {name!r} has no buses")
    sorted_ids = buses.bus_id[case._bus_order]
    repeated = sorted_ids[1:] == sorted_ids[:-1]
    if np.any(repeated):
        raise CaseError(f"case {name!r}: bus numbers not unique: {np.unique(sorted_ids[1:][repeated]).tolist()}")
    bad_type = ~np.isin(buses.bus_type, (PQ, PV, REF, ISOLATED))
    if np.any(bad_type):
        raise CaseError(
            f"case {name!r}: bus type must be 1 (PQ), 2 (PV), 3 (slack) or 4 (isolated); "
            f"bus {buses.bus_id[bad_type].tolist()} has {buses.bus_type[bad_type].tolist()}"
        )
    if np.count_nonzero(buses.bus_type == REF) == 0:
        raise CaseError(f"case {name!r} has no slack bus (bus type 3)")
    if np.any(buses.vm_pu <= 0):
        raise CaseError(f"case {name!r}: bus {buses.bus_id[buses.vm_pu <= 0].tolist()} has Vm <= 0")
    for label, ends in (("from", branches.from_bus), ("to", branches.to_bus)):
        missing = ~case._search_sorted(ends)[1]
        if np.any(missing):
            rows = np.flatnonzero(missing)
            raise CaseError(
                f"case {name!r}: branch rows {rows.tolist()} have {label}-bus "
                f"{ends[missing].tolist()}, which is not in the bus table"
            )
    zero_z = branches.in_service & (branches.r_pu == 0) & (branches.x_pu == 0)
    if np.any(zero_z):
        rows = np.flatnonzero(zero_z)
        raise CaseError(f"case {name!r}: branch rows {rows.tolist()} have zero impedance (r = x = 0)")
    if np.any(branches.tap_ratio <= 0):
        raise CaseError(f"case {name!r}: branch tap ratios must be positive")
    missing = ~case._search_sorted(gens.bus_id)[1]
    if np.any(missing):
        raise CaseError(
            f"case {name!r}: generators at bus {gens.bus_id[missing].tolist()}, which is not in the bus table"
        )
    if len(gens) == 0 or not np.any(gens.in_service):
        raise CaseError(f"case {name!r} has no in-service generator")
    ref_bus = buses.bus_id[buses.bus_type == REF]
    if not np.any(np.isin(gens.bus_id[gens.in_service], ref_bus)):
        raise CaseError(f"case {name!r}: slack bus {ref_bus.tolist()} has no in-service generator")
    if len(machines) != len(gens):
        raise CaseError(
            f"case {name!r}: {len(machines)} machine rows for {len(gens)} generators; "
            "machine data are given per generator row"
        )
    checks = (
        ("H", machines.h_s, machines.h_s <= 0, "must be positive (s)"),
        ("x'_d", machines.xd_prime_pu, machines.xd_prime_pu <= 0, "must be positive (pu)"),
        ("R_a", machines.ra_pu, machines.ra_pu < 0, "must be non-negative (pu)"),
        ("D", machines.d_pu, machines.d_pu < 0, "must be non-negative (pu per rad/s)"),
    )
    for label, values, bad, rule in checks:
        bad = bad & gens.in_service
        if np.any(bad):
            raise CaseError(
                f"case {name!r}: {label} {rule}; generators at bus {gens.bus_id[bad].tolist()} "
                f"have {values[bad].tolist()}"
            )
    _validate_unit_ids(case)
    _validate_dynamics(case)


def _validate_unit_ids(case: Case) -> None:
    gens = case.generators
    keys = [(int(b), str(u)) for b, u in zip(gens.bus_id, gens.unit_id)]
    seen: dict[tuple[int, str], int] = {}
    for row, key in enumerate(keys):
        if key in seen:
            raise CaseError(
                f"case {case.name!r}: generator rows {seen[key]} and {row} are both unit {key[1]!r} at bus "
                f"{key[0]}; a unit id must be unique at its bus"
            )
        seen[key] = row


def _validate_dynamics(case: Case) -> None:
    """Every dynamic record names an in-service generator by (bus, unit id)."""
    gens = case.generators
    on = {(int(b), str(u)) for b, u, s in zip(gens.bus_id, gens.unit_id, gens.in_service) if s}
    for record in case.dynamics:
        if (int(record.bus), record.unit_id) not in on:
            raise CaseError(
                f"{record.source}: {record.model} record for unit {record.unit_id!r} at bus {record.bus} "
                f"matches no in-service generator of case {case.name!r}"
            )
