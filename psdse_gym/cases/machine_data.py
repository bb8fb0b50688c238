"""Classical machine data for a case: the default rule, machine-data CSV files, and the
classical summary (H, x'_d, D) of PSS/E machine records.

Every `Machines` table is on the system base: H in s (``H S_r / S_base``), x'_d and R_a in
pu (``x S_base / S_r``), D in pu power per rad/s (``D S_r / S_base / omega_s`` from pu power
per pu speed), where ``S_r`` is the unit's rating.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from psdse_gym.cases.case import Case, Generators, Machines
from psdse_gym.cases.psse.dyr import DyrRecord
from psdse_gym.errors import CaseError
from psdse_gym.validation import bus_number, real

#: Default classical-machine parameters on the machine's own rating (see `default_machines`).
DEFAULT_H_S = 4.0
DEFAULT_XD_PRIME_PU = 0.25
DEFAULT_D_PU_PER_PU_SPEED = 2.0
#: The default rule in words (a case's ``source`` and the warning that it is used say it).
DEFAULT_RULE = (
    f"H = {DEFAULT_H_S:g} s, x'_d = {DEFAULT_XD_PRIME_PU:g} pu, R_a = 0, D = {DEFAULT_D_PU_PER_PU_SPEED:g} pu "
    "per pu speed on each generator's own rating"
)

def default_machines(generators: Generators, base_mva: float, f_hz: float = 60.0) -> Machines:
    """Classical machine data for generators that come with none.

    Each generator is given H = 4 s, x'_d = 0.25 pu, R_a = 0 and D = 2 pu power per pu
    speed on its own rating S_r, then converted to the system base:
    ``H_sys = H S_r / S_base``, ``x'_d,sys = x'_d S_base / S_r``,
    ``D_sys = D S_r / S_base / omega_s`` (per rad/s). The rating is
    ``S_r = max(Pmax, |Pg + j Qg|)`` (a non-finite Pmax counts as 0) where that is positive, else MATPOWER's ``mbase``
    (MATPOWER cases mostly leave ``mbase`` at 100 for every unit, so it says little).
    """
    base_mva = real("base_mva (system MVA base)", base_mva, CaseError, low=0.0, low_open=True)
    f_hz = real("f_hz", f_hz, CaseError, low=0.0, low_open=True)
    s_gen = np.hypot(generators.pg_mw, generators.qg_mvar)
    pmax = np.where(np.isfinite(generators.pmax_mw), generators.pmax_mw, 0.0)  # Inf: no rating given
    rating = np.maximum(pmax, s_gen)
    rating = np.where(rating > 0, rating, generators.mbase_mva)
    rating = np.where(rating > 0, rating, base_mva)
    scale = rating / base_mva
    omega_s = 2 * np.pi * f_hz
    return Machines(
        h_s=DEFAULT_H_S * scale,
        xd_prime_pu=DEFAULT_XD_PRIME_PU / scale,
        ra_pu=np.zeros(len(generators)),
        d_pu=DEFAULT_D_PU_PER_PU_SPEED * scale / omega_s,
    )


def read_machine_sidecar(path: str | Path, generators: Generators) -> Machines:
    """Read ``bus,h_s,xd_prime_pu,ra_pu,d_pu`` rows and align them with the generator rows.

    The file is UTF-8, with or without a byte-order mark (Excel writes one). Every row must
    have the five columns, each a finite number, the bus an integer; an error names the
    file, the line and the column.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            if reader.fieldnames is None:
                raise CaseError(f"{path}: machine file is empty; it needs the header {','.join(MACHINE_COLUMNS)}")
            missing = [c for c in MACHINE_COLUMNS if c not in reader.fieldnames]
            if missing:
                raise CaseError(
                    f"{path}: machine file needs the columns {', '.join(MACHINE_COLUMNS)}; "
                    f"missing {', '.join(missing)} (header: {','.join(reader.fieldnames)})"
                )
            rows = [(reader.line_num, _machine_row(record, path, reader.line_num)) for record in reader]
    except CaseError:
        raise  # CaseError is a ValueError: keep it from being reworded below
    except OSError as exc:
        raise CaseError(f"cannot read machine file {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise CaseError(f"{path}: machine file is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise CaseError(f"{path}: machine file is not valid CSV: {exc}") from None
    by_bus: dict[int, list[dict[str, float]]] = {}
    for _, row in rows:
        by_bus.setdefault(int(row["bus"]), []).append(row)
    ordered = []
    for bus in generators.bus_id:
        queue = by_bus.get(int(bus), [])
        if not queue:
            raise CaseError(f"{path}: no machine row left for the generator at bus {int(bus)}")
        ordered.append(queue.pop(0))
    extra = sorted(b for b, q in by_bus.items() if q)
    if extra:
        lines = [line for line, row in rows if int(row["bus"]) in extra]
        raise CaseError(f"{path}: machine rows for bus {extra} match no generator (lines {lines})")
    return Machines(**{k: [r[k] for r in ordered] for k in MACHINE_COLUMNS[1:]})


#: Columns of a machine-data CSV (see `read_machine_sidecar`).
MACHINE_COLUMNS = ("bus", "h_s", "xd_prime_pu", "ra_pu", "d_pu")


def _machine_row(record: dict, path: Path, line: int) -> dict[str, float]:
    """One CSV record as numbers; `CaseError` naming the file, line and column otherwise."""
    if None in record:  # DictReader files the fields beyond the header under the key None
        raise CaseError(f"{path}, line {line}: more fields than the {len(record) - 1} columns of the header")
    short = [c for c in MACHINE_COLUMNS if record.get(c) is None]
    if short:
        raise CaseError(
            f"{path}, line {line}: short row, no value for {', '.join(short)} "
            f"(every row needs {', '.join(MACHINE_COLUMNS)})"
        )
    row = {}
    for column in MACHINE_COLUMNS:
        text = record[column].strip()
        where = f"{path}, line {line}, column {column}"
        if not text:
            raise CaseError(f"{where}: the cell is empty")
        try:
            value = float(text)
        except ValueError:
            raise CaseError(f"{where}: {text!r} is not a number") from None
        if not np.isfinite(value):
            raise CaseError(f"{where}: {text!r} is not a finite number")
        row[column] = value
    row["bus"] = bus_number(f"{path}, line {line}, column bus", row["bus"], CaseError)
    return row


# Machine models whose records carry H and D (and X'_d) for the classical summary of a unit:
# positions in `DyrRecord.values` of (H, D, X'_d); GENCLS's X'_d is the generator's ZSORCE.
CLASSICAL_FIELDS = {
    "GENCLS": (0, 1, None),
    "GENROU": (4, 5, 8),
    "GENSAL": (3, 4, 7),
}

# Positions in `DyrRecord.values` of every reactance of a machine model (Xd, Xq, X'd, X'q, X''d,
# Xl for GENROU; Xd, Xq, X'd, X''d, Xl for GENSAL): scaling them together keeps the record's
# orderings (Xd >= X'd >= X''d > Xl, ...) valid. GENCLS has none (its X'd is the ZSORCE).
REACTANCE_FIELDS = {
    "GENCLS": (),
    "GENROU": (6, 7, 8, 9, 10, 11),
    "GENSAL": (5, 6, 7, 8, 9),
}


def classical_machines(case: Case, records: tuple[DyrRecord, ...]) -> Machines:
    """``case.machines`` made consistent with the machine records among ``records``.

    For each unit with a GENCLS, GENROU or GENSAL record: H and D from the record (machine
    base ``MBASE``) converted to the system base (H S_r / S_base; D S_r / S_base / omega_s,
    per rad/s), and for GENROU / GENSAL x'_d = the record's X'_d S_base / S_r. GENCLS keeps
    the case's x'_d (a ``.raw`` case's ZSORCE) and every unit keeps its R_a; units without a
    machine record keep their row.

    Raises
    ------
    CaseError
        A unit with two machine records, or a record too short for its model.
    """
    gens, m = case.generators, case.machines
    h, xd, d = m.h_s.copy(), m.xd_prime_pu.copy(), m.d_pu.copy()
    seen: dict[int, DyrRecord] = {}
    for record in records:
        if record.model not in CLASSICAL_FIELDS:
            continue
        row = case.generator_row(record.bus, record.unit_id)
        if row in seen:
            raise CaseError(
                f"{record.source}: unit {record.unit_id!r} at bus {record.bus} has a second machine record "
                f"({record.model}; the first is {seen[row].model} at {seen[row].source})"
            )
        seen[row] = record
        i_h, i_d, i_xd = CLASSICAL_FIELDS[record.model]
        needed = max(i for i in (i_h, i_d, i_xd) if i is not None) + 1
        if len(record.values) < needed:
            raise CaseError(
                f"{record.source}: {record.model} record at bus {record.bus} has {len(record.values)} values, "
                f"needs at least {needed}"
            )
        scale = gens.mbase_mva[row] / case.base_mva
        h[row] = record.values[i_h] * scale
        d[row] = record.values[i_d] * scale / case.omega_s_rad_s
        if i_xd is not None:
            xd[row] = record.values[i_xd] / scale
    return Machines(h_s=h, xd_prime_pu=xd, ra_pu=m.ra_pu, d_pu=d)
