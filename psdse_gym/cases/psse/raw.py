"""Reader for PSS/E power-flow files (``.raw``), versions 32 and 33, into a `Case`.

Layout read
-----------
Line 1 is the case identification ``IC, SBASE, REV, XFRRAT, NXFRAT, BASFRQ`` (only base
cases, ``IC = 0``; ``REV`` must be 32 or 33); lines 2 and 3 are titles. Then come the data
sections in PSS/E's order, each closed by a record whose first field is ``0``: buses, loads,
fixed shunts, generators, branches, transformers, areas, two-terminal dc lines, VSC dc lines,
impedance-correction tables, multi-terminal dc lines, multi-section lines, zones, inter-area
transfers, owners, FACTS devices, switched shunts. Sections not used here are skipped by their
terminators; reading stops after the switched shunts (anything later, GNE devices and
induction machines, is ignored), or earlier at a ``Q`` record. Fields are separated by commas
or blanks, text after a ``/`` outside quotes is a comment, an empty field between commas or
a field left off the end of a record takes PSS/E's default.

What each record becomes
------------------------
============================  ==================================================================
buses (``IDE`` 1, 2, 3)       bus table rows: type, ``VM``, ``VA``, ``BASKV``
buses (``IDE`` 4, isolated)   left out, with everything at them (which must be out of service
                              where it is a branch); the power flow solves one island
loads (in service)            constant-power part ``PL + j QL`` plus the constant-current part
                              ``IP + j IQ`` (MW / Mvar at 1 pu) taken at the bus voltage the
                              file holds, ``(IP + j IQ) |V_file|``, into the bus demand; the
                              constant-admittance part is exactly a shunt: ``YP`` into ``G_s``,
                              ``YQ`` (capacitive positive) into ``B_s``. For a file that holds
                              its solved power flow (what PSS/E writes) the current part then
                              draws what it draws in PSS/E; elsewhere it is the power flow's one
                              approximation. `parse_raw_tables` keeps the three parts apart.
fixed shunts (in service)     ``GL``, ``BL`` into ``G_s``, ``B_s``
switched shunts (in service)   ``BINIT`` into ``B_s`` (the initial value; no switching)
generators                    generator rows: ``PG``, ``QG``, ``QT``/``QB`` (Q limits), ``VS``
                              (regulated voltage, at the terminal: a remote ``IREG`` is logged
                              and regulated locally, as ANDES does), ``MBASE``, ``STAT``,
                              ``PT`` (Pmax), ``ID`` as ``unit_id``; ``ZR + j ZX`` (ZSORCE, on
                              ``MBASE``) as the classical R_a and x'_d on the system base
branches                      lines with ``R``, ``X``, total charging ``B``, ``ST``; the line
                              shunts ``GI + j BI`` / ``GJ + j BJ`` (pu) go into the bus shunts
                              at their ends while the branch is in service
two-winding transformers      one branch: tap ``t1 / t2`` and phase ``ANG1`` at bus I, series
                              impedance ``Z t2^2`` (``t1``, ``t2``: winding ratios in pu of the
                              bus base voltage from ``WINDV`` by ``CW``; ``Z`` on the system base
                              by ``CZ``), magnetizing admittance (``CM``) as a shunt at bus I
three-winding transformers    a star bus (numbered after the file's highest bus number, in file
                              order, at ``VMSTAR``, ``ANSTAR``) and one branch per winding from
                              its bus: tap ``t_n``, phase ``ANG_n``, the star impedance
                              ``Z_n = (Z_nm + Z_kn - Z_mk) / 2``; ``STAT`` 2 / 3 / 4 takes
                              winding 2 / 3 / 1 out; magnetizing admittance at the winding-1 bus
============================  ==================================================================

A generator's step-up transformer inside its record (``RT``, ``XT`` nonzero) is refused: give
it as a transformer branch. Shunts folded into the bus table stay when their branch is tripped
in a dynamic event (line shunts and magnetizing admittances are rare and small).

Errors are `CaseError` naming the file, the line and the field (``kundur.raw:12: generator
record, field 9 (MBASE): expected a number, got 'abc'``), like the MATPOWER reader's.

Why one long module: PSS/E's record layouts are spelled out here field by field, section by
section, next to the code that reads them; split, a reader would chase one format across files.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psdse_gym.cases.case import ISOLATED, PQ, PV, REF, Branches, Buses, Case, Generators
from psdse_gym.errors import CaseError

logger = logging.getLogger(__name__)

#: The ``.raw`` versions this reader understands.
SUPPORTED_VERSIONS = (32, 33)

#: Data sections of versions 32 and 33, in file order, up to the last one read.
SECTIONS = (
    "bus",
    "load",
    "fixed shunt",
    "generator",
    "branch",
    "transformer",
    "area",
    "two-terminal dc",
    "vsc dc",
    "impedance correction",
    "multi-terminal dc",
    "multi-section line",
    "zone",
    "inter-area transfer",
    "owner",
    "facts",
    "switched shunt",
)

#: Sections whose records are read (the others are skipped by their terminators).
READ_SECTIONS = ("bus", "load", "fixed shunt", "generator", "branch", "transformer", "switched shunt")

_REQUIRED = object()  # marks a field without a PSS/E default

# Field specs: (name, kind, default); kind "i" integer, "f" number, "s" text, "q" quoted text.
_BUS_V32 = (
    ("I", "i", _REQUIRED),
    ("NAME", "s", ""),
    ("BASKV", "f", 0.0),
    ("IDE", "i", 1),
    ("AREA", "i", 1),
    ("ZONE", "i", 1),
    ("OWNER", "i", 1),
    ("VM", "f", 1.0),
    ("VA", "f", 0.0),
)
_BUS_V33 = _BUS_V32 + (("NVHI", "f", 1.1), ("NVLO", "f", 0.9), ("EVHI", "f", 1.1), ("EVLO", "f", 0.9))
_LOAD = (
    ("I", "i", _REQUIRED),
    ("ID", "s", "1"),
    ("STATUS", "i", 1),
    ("AREA", "i", 1),
    ("ZONE", "i", 1),
    ("PL", "f", 0.0),
    ("QL", "f", 0.0),
    ("IP", "f", 0.0),
    ("IQ", "f", 0.0),
    ("YP", "f", 0.0),
    ("YQ", "f", 0.0),
)
_FIXED_SHUNT = (("I", "i", _REQUIRED), ("ID", "s", "1"), ("STATUS", "i", 1), ("GL", "f", 0.0), ("BL", "f", 0.0))
_GENERATOR = (
    ("I", "i", _REQUIRED),
    ("ID", "s", "1"),
    ("PG", "f", 0.0),
    ("QG", "f", 0.0),
    ("QT", "f", 9999.0),
    ("QB", "f", -9999.0),
    ("VS", "f", 1.0),
    ("IREG", "i", 0),
    ("MBASE", "f", 0.0),  # 0: the system base (PSS/E's default)
    ("ZR", "f", 0.0),
    ("ZX", "f", 1.0),
    ("RT", "f", 0.0),
    ("XT", "f", 0.0),
    ("GTAP", "f", 1.0),
    ("STAT", "i", 1),
    ("RMPCT", "f", 100.0),
    ("PT", "f", 9999.0),
    ("PB", "f", -9999.0),
)
_BRANCH = (
    ("I", "i", _REQUIRED),
    ("J", "i", _REQUIRED),
    ("CKT", "s", "1"),
    ("R", "f", 0.0),
    ("X", "f", _REQUIRED),
    ("B", "f", 0.0),
    ("RATEA", "f", 0.0),
    ("RATEB", "f", 0.0),
    ("RATEC", "f", 0.0),
    ("GI", "f", 0.0),
    ("BI", "f", 0.0),
    ("GJ", "f", 0.0),
    ("BJ", "f", 0.0),
    ("ST", "i", 1),
)
_XF_LINE1 = (
    ("I", "i", _REQUIRED),
    ("J", "i", _REQUIRED),
    ("K", "i", 0),
    ("CKT", "s", "1"),
    ("CW", "i", 1),
    ("CZ", "i", 1),
    ("CM", "i", 1),
    ("MAG1", "f", 0.0),
    ("MAG2", "f", 0.0),
    ("NMETR", "i", 2),
    ("NAME", "s", ""),
    ("STAT", "i", 1),
)
_XF_LINE2_2W = (("R1-2", "f", 0.0), ("X1-2", "f", _REQUIRED), ("SBASE1-2", "f", 0.0))
_XF_LINE2_3W = _XF_LINE2_2W + (
    ("R2-3", "f", 0.0),
    ("X2-3", "f", _REQUIRED),
    ("SBASE2-3", "f", 0.0),
    ("R3-1", "f", 0.0),
    ("X3-1", "f", _REQUIRED),
    ("SBASE3-1", "f", 0.0),
    ("VMSTAR", "f", 1.0),
    ("ANSTAR", "f", 0.0),
)


def _winding(n: int) -> tuple[tuple[str, str, object], ...]:
    # WINDV's default depends on CW (1.0 pu, or the bus base kV): None, resolved later.
    return ((f"WINDV{n}", "f", None), (f"NOMV{n}", "f", 0.0), (f"ANG{n}", "f", 0.0))


_SWITCHED_SHUNT = (
    ("I", "i", _REQUIRED),
    ("MODSW", "i", 1),
    ("ADJM", "i", 0),
    ("STAT", "i", 1),
    ("VSWHI", "f", 1.0),
    ("VSWLO", "f", 1.0),
    ("SWREM", "i", 0),
    ("RMPCT", "f", 100.0),
    ("RMIDNT", "q", ""),
    ("BINIT", "f", 0.0),
)


# ---------------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class RawRecord:
    """One data record: the line it starts on and its fields by PSS/E name (defaults filled)."""

    line: int
    fields: Mapping[str, object]

    def __getitem__(self, name: str) -> object:
        return self.fields[name]


@dataclass(frozen=True)
class RawTables:
    """The records of a ``.raw`` file that `read_raw` uses, before any conversion.

    Transformer records hold the fields of all their lines (``I, J, K, ..., R1-2, ...,
    WINDV1, ...``). Loads keep their constant-power, -current and -admittance parts apart.
    """

    source: str
    version: int
    base_mva: float
    f_hz: float
    title: tuple[str, str]
    bus: tuple[RawRecord, ...]
    load: tuple[RawRecord, ...]
    fixed_shunt: tuple[RawRecord, ...]
    generator: tuple[RawRecord, ...]
    branch: tuple[RawRecord, ...]
    transformer: tuple[RawRecord, ...]
    switched_shunt: tuple[RawRecord, ...] = field(default=())


# ------------------------------------------------------------------------------- tokenizer
@dataclass(frozen=True)
class _Token:
    text: str
    quoted: bool


def _split(line: str, source: str, line_no: int) -> list[_Token | None]:
    """Fields of one line up to a ``/`` comment; ``None`` for an empty field between commas."""
    fields: list[_Token | None] = []
    pos, n = 0, len(line)
    expect = True  # a new field may start (start of line or after a comma)
    while pos < n:
        ch = line[pos]
        if ch in " \t\r":
            pos += 1
        elif ch == "/":
            break
        elif ch == ",":
            if expect:
                fields.append(None)
            expect = True
            pos += 1
        elif ch in "'\"":
            end = line.find(ch, pos + 1)
            if end < 0:
                raise CaseError(f"{source}:{line_no}: quoted text {line[pos:].strip()!r} has no closing {ch}")
            fields.append(_Token(line[pos + 1 : end], True))
            expect = False
            pos = end + 1
        else:
            end = pos
            while end < n and line[end] not in " \t\r,/'\"":
                end += 1
            fields.append(_Token(line[pos:end], False))
            expect = False
            pos = end
    return fields


def _convert(token: _Token | None, spec: tuple[str, str, object], where: str, k: int) -> object:
    name, kind, default = spec
    if token is None:
        if default is _REQUIRED:
            raise CaseError(f"{where}, field {k} ({name}): missing, and it has no default")
        return default
    text = token.text
    if kind in "sq":
        if kind == "q" and not token.quoted and text:
            raise CaseError(
                f"{where}, field {k} ({name}): expected a quoted name, got {text!r} "
                "(a record laid out for another version?)"
            )
        return text.strip() or default  # a blank identifier is PSS/E's default one
    if token.quoted:
        raise CaseError(f"{where}, field {k} ({name}): expected a number, got the text {text!r}")
    if kind == "i":
        try:
            return int(text)
        except ValueError:
            raise CaseError(f"{where}, field {k} ({name}): expected an integer, got {text!r}") from None
    try:
        value = float(text.replace("D", "E").replace("d", "e"))
    except ValueError:
        raise CaseError(f"{where}, field {k} ({name}): expected a number, got {text!r}") from None
    if not np.isfinite(value):
        raise CaseError(f"{where}, field {k} ({name}): expected a finite number, got {text!r}")
    return value


def _fields(
    tokens: list[_Token | None], specs: tuple[tuple[str, str, object], ...], where: str
) -> dict[str, object]:
    padded = tokens + [None] * max(0, len(specs) - len(tokens))
    return {spec[0]: _convert(tok, spec, where, k) for k, (tok, spec) in enumerate(zip(padded, specs), start=1)}


class _Lines:
    """The data lines after the titles, with their numbers (``@!`` annotation lines dropped)."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.items = [(k, ln) for k, ln in enumerate(text.splitlines(), start=1) if not ln.lstrip().startswith("@!")]
        self.pos = 3  # past the identification line and the two titles

    def next(self, section: str, start: int | None = None) -> tuple[int, list[_Token | None]]:
        while self.pos < len(self.items):
            line_no, text = self.items[self.pos]
            self.pos += 1
            if text.strip():
                return line_no, _split(text, self.source, line_no)
            raise CaseError(
                f"{self.source}:{line_no}: blank line in the {section} data, where a record or the "
                "section's terminating '0' record was expected"
            )
        last = self.items[-1][0] if self.items else 0
        inside = f"the {section} record starting at line {start}" if start is not None else f"the {section} data"
        raise CaseError(
            f"{self.source}: the file ends (line {last}) inside {inside}; every section ends with a record '0' "
            "(or the data with 'Q')"
        )


def _is_terminator(tokens: list[_Token | None]) -> bool:
    first = tokens[0] if tokens else None
    return first is not None and not first.quoted and first.text == "0"


def _is_quit(tokens: list[_Token | None]) -> bool:
    first = tokens[0] if tokens else None
    return first is not None and not first.quoted and first.text.upper() == "Q"


def _header(text: str, source: str) -> tuple[int, float, float, tuple[str, str]]:
    lines = text.splitlines()
    if len(lines) < 3:
        raise CaseError(
            f"{source}: a .raw file starts with an identification line and two title lines; "
            f"this one has {len(lines)} line(s)"
        )
    where = f"{source}:1: case identification"
    specs = (
        ("IC", "i", 0),
        ("SBASE", "f", 100.0),
        ("REV", "i", None),
        ("XFRRAT", "f", 0.0),
        ("NXFRAT", "f", 0.0),
        ("BASFRQ", "f", 60.0),
    )
    values = _fields(_split(lines[0], source, 1), specs, where)
    if values["REV"] is None:
        raise CaseError(
            f"{where}: field 3 (REV) is missing; the file must say its version, and versions "
            f"{list(SUPPORTED_VERSIONS)} are read"
        )
    if values["REV"] not in SUPPORTED_VERSIONS:
        raise CaseError(
            f"{where}, field 3 (REV): version {values['REV']} is not supported; versions "
            f"{list(SUPPORTED_VERSIONS)} are read"
        )
    if values["IC"] != 0:
        raise CaseError(
            f"{where}, field 1 (IC): {values['IC']} marks a change case to add to another one; "
            "only base cases (IC = 0) are read"
        )
    base_mva = float(values["SBASE"])  # type: ignore[arg-type]
    if base_mva <= 0:
        raise CaseError(f"{where}, field 2 (SBASE): the system base must be positive, got {base_mva}")
    f_hz = float(values["BASFRQ"]) or 60.0  # type: ignore[arg-type]
    if f_hz < 0:
        raise CaseError(f"{where}, field 6 (BASFRQ): the frequency must be positive, got {f_hz}")
    return int(values["REV"]), base_mva, f_hz, (lines[1].strip(), lines[2].strip())  # type: ignore[arg-type]


def _transformer(lines: _Lines, line_no: int, tokens: list[_Token | None]) -> RawRecord:
    where = f"{lines.source}:{line_no}: transformer record"
    first = _fields(tokens, _XF_LINE1, where)
    three = first["K"] != 0
    specs = [_XF_LINE2_3W if three else _XF_LINE2_2W, _winding(1), _winding(2)] + ([_winding(3)] if three else [])
    values = dict(first)
    for k, spec in enumerate(specs, start=2):
        sub_no, sub_tokens = lines.next("transformer", start=line_no)
        values.update(_fields(sub_tokens, spec, f"{lines.source}:{sub_no}: transformer record, line {k}"))
    return RawRecord(line_no, values)


def parse_raw_tables(text: str, source: str = "<string>") -> RawTables:
    """Parse the records of a ``.raw`` file that `read_raw` uses (see the module docstring).

    Raises
    ------
    CaseError
        Unknown version, a change case, a truncated file, a bad or missing field, naming the
        line and the field.
    """
    version, base_mva, f_hz, title = _header(text, source)
    lines = _Lines(text, source)
    bus_spec = _BUS_V33 if version >= 33 else _BUS_V32
    specs = {
        "bus": bus_spec,
        "load": _LOAD,
        "fixed shunt": _FIXED_SHUNT,
        "generator": _GENERATOR,
        "branch": _BRANCH,
        "switched shunt": _SWITCHED_SHUNT,
    }
    records: dict[str, list[RawRecord]] = {name: [] for name in READ_SECTIONS}
    for section in SECTIONS:
        quit_data = False
        while True:
            line_no, tokens = lines.next(section)
            if _is_terminator(tokens):
                break
            if _is_quit(tokens):
                quit_data = True
                break
            if section == "transformer":
                records[section].append(_transformer(lines, line_no, tokens))
            elif section in specs:
                where = f"{source}:{line_no}: {section} record"
                records[section].append(RawRecord(line_no, _fields(tokens, specs[section], where)))
        if quit_data:
            break
    return RawTables(
        source=source,
        version=version,
        base_mva=base_mva,
        f_hz=f_hz,
        title=title,
        bus=tuple(records["bus"]),
        load=tuple(records["load"]),
        fixed_shunt=tuple(records["fixed shunt"]),
        generator=tuple(records["generator"]),
        branch=tuple(records["branch"]),
        transformer=tuple(records["transformer"]),
        switched_shunt=tuple(records["switched shunt"]),
    )


# ------------------------------------------------------------------------------ conversion
@dataclass
class _Network:
    """Mutable scratch tables while records are turned into a network."""

    base_mva: float
    bus_row: dict[int, int]
    base_kv: list[float]
    gs_mw: np.ndarray
    bs_mvar: np.ndarray
    pd_mw: np.ndarray
    qd_mvar: np.ndarray
    branches: list[tuple[int, int, float, float, float, float, float, bool]] = field(default_factory=list)


def _known_bus(net: _Network, isolated: set[int], bus: int, where: str, what: str) -> bool:
    """True if ``bus`` is a live bus; False if it is isolated; `CaseError` if it is unknown."""
    if bus in net.bus_row:
        return True
    if bus in isolated:
        return False
    raise CaseError(f"{where}: {what} {bus} is not in the bus data")


def _winding_ratio(record: RawRecord, n: int, bus_kv: float, where: str) -> float:
    """Off-nominal ratio t_n of winding n in pu of its bus base voltage, by the record's CW."""
    cw = record["CW"]
    windv, nomv = record[f"WINDV{n}"], float(record[f"NOMV{n}"])  # type: ignore[arg-type]
    if cw == 1:
        return 1.0 if windv is None else float(windv)  # type: ignore[arg-type]
    if bus_kv <= 0:
        raise CaseError(f"{where}: CW = {cw} needs the winding {n} bus's base voltage (BASKV), which is 0")
    if cw == 2:
        return 1.0 if windv is None else float(windv) / bus_kv  # type: ignore[arg-type]
    if cw == 3:
        nominal = nomv if nomv > 0 else bus_kv
        return (1.0 if windv is None else float(windv)) * nominal / bus_kv  # type: ignore[arg-type]
    raise CaseError(f"{where}, field 5 (CW): winding code must be 1, 2 or 3, got {cw}")


def _pair_impedance(record: RawRecord, pair: str, base_mva: float, where: str) -> complex:
    """Series impedance of a winding pair (``"1-2"``, ...) in pu on the system base, by CZ."""
    cz = record["CZ"]
    r, x = float(record[f"R{pair}"]), float(record[f"X{pair}"])  # type: ignore[arg-type]
    sbase = float(record[f"SBASE{pair}"]) or base_mva  # type: ignore[arg-type]
    if cz == 1:
        return complex(r, x)
    if cz not in (2, 3):
        raise CaseError(f"{where}, field 6 (CZ): impedance code must be 1, 2 or 3, got {cz}")
    if sbase <= 0:
        raise CaseError(f"{where}: SBASE{pair} must be positive for CZ = {cz}, got {sbase}")
    if cz == 3:
        # R is the load loss in W at rated current; X the impedance magnitude, both on SBASE.
        z_mag = x
        r = r / (1e6 * sbase)
        if z_mag < r:
            raise CaseError(f"{where}: CZ = 3 impedance magnitude {z_mag} is below its resistance {r:.6g} pu")
        x = float(np.sqrt(z_mag**2 - r**2))
    return complex(r, x) * base_mva / sbase


def _magnetizing(record: RawRecord, base_mva: float, bus_kv: float, where: str) -> complex:
    """Magnetizing admittance in pu on the system base at the winding-1 bus, by CM."""
    cm = record["CM"]
    g, b = float(record["MAG1"]), float(record["MAG2"])  # type: ignore[arg-type]
    if cm == 1:
        return complex(g, b)
    if cm != 2:
        raise CaseError(f"{where}, field 7 (CM): admittance code must be 1 or 2, got {cm}")
    # MAG1: no-load loss in W; MAG2: exciting current in pu on SBASE1-2 and winding-1 nominal kV.
    sbase = float(record["SBASE1-2"]) or base_mva  # type: ignore[arg-type]
    nomv = float(record["NOMV1"])  # type: ignore[arg-type]
    to_bus_base = (bus_kv / nomv) ** 2 if nomv > 0 and bus_kv > 0 else 1.0
    g_pu = g / (1e6 * base_mva)
    y_pu = abs(b) * sbase / base_mva
    if y_pu < g_pu:
        raise CaseError(f"{where}: CM = 2 exciting current {y_pu:.6g} pu is below the loss conductance {g_pu:.6g}")
    return complex(g_pu, -np.sqrt(y_pu**2 - g_pu**2)) * to_bus_base


def _add_shunt(net: _Network, bus: int, y_pu: complex) -> None:
    row = net.bus_row[bus]
    net.gs_mw[row] += y_pu.real * net.base_mva
    net.bs_mvar[row] += y_pu.imag * net.base_mva


def _two_winding(net: _Network, isolated: set[int], rec: RawRecord, source: str) -> None:
    where = f"{source}:{rec.line}: transformer record"
    i, j = abs(int(rec["I"])), abs(int(rec["J"]))  # type: ignore[arg-type]
    on = rec["STAT"] == 1
    if rec["STAT"] not in (0, 1):
        raise CaseError(f"{where}, field 12 (STAT): a two-winding transformer's status is 0 or 1, got {rec['STAT']}")
    live = [_known_bus(net, isolated, b, where, name) for b, name in ((i, "bus I"), (j, "bus J"))]
    if not all(live):
        if on:
            raise CaseError(f"{where}: in service but connected to an isolated bus (type 4)")
        return
    t1 = _winding_ratio(rec, 1, net.base_kv[net.bus_row[i]], where)
    t2 = _winding_ratio(rec, 2, net.base_kv[net.bus_row[j]], where)
    if t1 <= 0 or t2 <= 0:
        raise CaseError(f"{where}: winding ratios must be positive, got t1 = {t1}, t2 = {t2}")
    z = _pair_impedance(rec, "1-2", net.base_mva, where) * t2**2
    if z == 0:
        raise CaseError(f"{where}: zero series impedance (R1-2 = X1-2 = 0)")
    net.branches.append((i, j, z.real, z.imag, 0.0, t1 / t2, float(rec["ANG1"]), on))  # type: ignore[arg-type]
    if on:
        _add_shunt(net, i, _magnetizing(rec, net.base_mva, net.base_kv[net.bus_row[i]], where))


def _three_winding(net: _Network, isolated: set[int], rec: RawRecord, source: str, star: int) -> tuple | None:
    """Add the star branches of a 3-winding transformer; the star bus row to add, or None."""
    where = f"{source}:{rec.line}: transformer record"
    buses = [abs(int(rec[k])) for k in ("I", "J", "K")]  # type: ignore[arg-type]
    stat = rec["STAT"]
    if stat not in (0, 1, 2, 3, 4):
        raise CaseError(f"{where}, field 12 (STAT): a three-winding transformer's status is 0 to 4, got {stat}")
    winding_on = [stat in (1, 2, 3), stat in (1, 3, 4), stat in (1, 2, 4)]
    live = [_known_bus(net, isolated, b, where, f"winding {n + 1} bus") for n, b in enumerate(buses)]
    for n in range(3):
        if winding_on[n] and not live[n]:
            raise CaseError(f"{where}: winding {n + 1} is in service but its bus {buses[n]} is isolated (type 4)")
    if not any(winding_on):
        return None
    z12, z23, z31 = (_pair_impedance(rec, p, net.base_mva, where) for p in ("1-2", "2-3", "3-1"))
    z_star = ((z12 + z31 - z23) / 2, (z12 + z23 - z31) / 2, (z23 + z31 - z12) / 2)
    for n in range(3):
        if not live[n]:
            continue
        t = _winding_ratio(rec, n + 1, net.base_kv[net.bus_row[buses[n]]], where)
        if t <= 0:
            raise CaseError(f"{where}: winding {n + 1} ratio must be positive, got {t}")
        if z_star[n] == 0:
            raise CaseError(f"{where}: winding {n + 1}'s star impedance is zero")
        shift = float(rec[f"ANG{n + 1}"])  # type: ignore[arg-type]
        net.branches.append((buses[n], star, z_star[n].real, z_star[n].imag, 0.0, t, shift, winding_on[n]))
    if winding_on[0]:
        _add_shunt(net, buses[0], _magnetizing(rec, net.base_mva, net.base_kv[net.bus_row[buses[0]]], where))
    kv = net.base_kv[net.bus_row[buses[0]]]
    return (star, PQ, float(rec["VMSTAR"]), float(rec["ANSTAR"]), kv)  # type: ignore[arg-type]


def _buses(tables: RawTables) -> tuple[list[tuple], set[int]]:
    rows: list[tuple] = []
    isolated: set[int] = set()
    seen: dict[int, int] = {}
    for rec in tables.bus:
        where = f"{tables.source}:{rec.line}: bus record"
        bus, ide = int(rec["I"]), int(rec["IDE"])  # type: ignore[arg-type]
        if bus <= 0:
            raise CaseError(f"{where}, field 1 (I): bus numbers are positive, got {bus}")
        if bus in seen:
            raise CaseError(f"{where}: bus {bus} is given twice (first at line {seen[bus]})")
        seen[bus] = rec.line
        if ide not in (PQ, PV, REF, ISOLATED):
            raise CaseError(f"{where}, field 4 (IDE): bus type must be 1, 2, 3 or 4, got {ide}")
        if ide == ISOLATED:
            isolated.add(bus)
            continue
        rows.append((bus, ide, float(rec["VM"]), float(rec["VA"]), float(rec["BASKV"])))  # type: ignore[arg-type]
    if not rows:
        raise CaseError(f"{tables.source}: no bus that is not isolated")
    return rows, isolated


def raw_to_case(tables: RawTables, name: str) -> Case:
    """The `Case` of parsed ``.raw`` records (conversions in the module docstring).

    Machine data are classical until dynamic data are attached (`psdse_gym.cases.load_case`):
    the default rule (`psdse_gym.cases.default_machines`) with R_a and x'_d from each unit's
    ZSORCE ``ZR + j ZX`` (on ``MBASE``) converted to the system base, where ``ZX > 0``.
    """
    from psdse_gym.cases.machine_data import default_machines  # it imports this package: a cycle at import time

    source, base = tables.source, tables.base_mva
    bus_rows, isolated = _buses(tables)
    n = len(bus_rows)
    net = _Network(
        base_mva=base,
        bus_row={row[0]: k for k, row in enumerate(bus_rows)},
        base_kv=[row[4] for row in bus_rows],
        gs_mw=np.zeros(n),
        bs_mvar=np.zeros(n),
        pd_mw=np.zeros(n),
        qd_mvar=np.zeros(n),
    )
    vm_file = np.array([row[2] for row in bus_rows])
    dropped = []

    for rec in tables.load:
        where = f"{source}:{rec.line}: load record"
        bus = int(rec["I"])  # type: ignore[arg-type]
        if not _known_bus(net, isolated, bus, where, "bus"):
            dropped.append(f"load at bus {bus}")
            continue
        if rec["STATUS"] != 1:
            continue
        row = net.bus_row[bus]
        p = float(rec["PL"]) + float(rec["IP"]) * vm_file[row]  # type: ignore[arg-type]
        q = float(rec["QL"]) + float(rec["IQ"]) * vm_file[row]  # type: ignore[arg-type]
        net.pd_mw[row] += p
        net.qd_mvar[row] += q
        net.gs_mw[row] += float(rec["YP"])  # type: ignore[arg-type]
        net.bs_mvar[row] += float(rec["YQ"])  # type: ignore[arg-type]

    for rec in tables.fixed_shunt:
        where = f"{source}:{rec.line}: fixed shunt record"
        bus = int(rec["I"])  # type: ignore[arg-type]
        if _known_bus(net, isolated, bus, where, "bus") and rec["STATUS"] == 1:
            net.gs_mw[net.bus_row[bus]] += float(rec["GL"])  # type: ignore[arg-type]
            net.bs_mvar[net.bus_row[bus]] += float(rec["BL"])  # type: ignore[arg-type]

    for rec in tables.switched_shunt:
        where = f"{source}:{rec.line}: switched shunt record"
        bus = int(rec["I"])  # type: ignore[arg-type]
        if _known_bus(net, isolated, bus, where, "bus") and rec["STAT"] == 1:
            net.bs_mvar[net.bus_row[bus]] += float(rec["BINIT"])  # type: ignore[arg-type]

    gen_rows = []
    for rec in tables.generator:
        where = f"{source}:{rec.line}: generator record"
        bus = int(rec["I"])  # type: ignore[arg-type]
        if not _known_bus(net, isolated, bus, where, "bus"):
            dropped.append(f"generator {rec['ID']!r} at bus {bus}")
            continue
        if float(rec["RT"]) != 0 or float(rec["XT"]) != 0:  # type: ignore[arg-type]
            raise CaseError(
                f"{where}, fields 12-13 (RT, XT): a step-up transformer inside the generator record is not "
                "supported; give it as a transformer branch"
            )
        mbase = float(rec["MBASE"]) or base  # type: ignore[arg-type]
        if mbase <= 0:
            raise CaseError(f"{where}, field 9 (MBASE): the machine base must be positive, got {mbase}")
        ireg = int(rec["IREG"])  # type: ignore[arg-type]
        if ireg not in (0, bus):
            logger.warning("%s: unit at bus %d regulates bus %d; regulated at its terminal instead", where, bus, ireg)
        gen_rows.append((bus, rec, mbase))
    if not gen_rows:
        raise CaseError(f"{source}: no generator record at a bus that is not isolated")

    for rec in tables.branch:
        where = f"{source}:{rec.line}: branch record"
        i, j = int(rec["I"]), abs(int(rec["J"]))  # type: ignore[arg-type]
        on = rec["ST"] == 1
        live = [_known_bus(net, isolated, b, where, name) for b, name in ((i, "bus I"), (j, "bus J"))]
        if not all(live):
            if on:
                raise CaseError(f"{where}: in service but connected to an isolated bus (type 4)")
            continue
        r, x, b = (float(rec[k]) for k in ("R", "X", "B"))  # type: ignore[arg-type]
        if r == 0 and x == 0:
            raise CaseError(f"{where}: zero impedance (R = X = 0)")
        net.branches.append((i, j, r, x, b, 1.0, 0.0, on))
        if on:
            _add_shunt(net, i, complex(float(rec["GI"]), float(rec["BI"])))  # type: ignore[arg-type]
            _add_shunt(net, j, complex(float(rec["GJ"]), float(rec["BJ"])))  # type: ignore[arg-type]

    star_rows = []
    next_star = max([row[0] for row in bus_rows] + list(isolated)) + 1
    for rec in tables.transformer:
        if rec["K"] == 0:
            _two_winding(net, isolated, rec, source)
            continue
        star_row = _three_winding(net, isolated, rec, source, next_star)
        if star_row is not None:
            star_rows.append(star_row)
            next_star += 1
    if dropped:
        logger.info("%s: left out with their isolated buses: %s", source, ", ".join(dropped))

    n_star = len(star_rows)
    zeros = np.zeros(n_star)
    rows = bus_rows + star_rows
    buses = Buses(
        bus_id=[row[0] for row in rows],
        bus_type=[row[1] for row in rows],
        pd_mw=np.concatenate([net.pd_mw, zeros]),
        qd_mvar=np.concatenate([net.qd_mvar, zeros]),
        gs_mw=np.concatenate([net.gs_mw, zeros]),
        bs_mvar=np.concatenate([net.bs_mvar, zeros]),
        vm_pu=[row[2] for row in rows],
        va_deg=[row[3] for row in rows],
        base_kv=[row[4] for row in rows],
    )
    generators = Generators(
        bus_id=[g[0] for g in gen_rows],
        pg_mw=[g[1]["PG"] for g in gen_rows],
        qg_mvar=[g[1]["QG"] for g in gen_rows],
        qmax_mvar=[g[1]["QT"] for g in gen_rows],
        qmin_mvar=[g[1]["QB"] for g in gen_rows],
        vg_pu=[g[1]["VS"] for g in gen_rows],
        mbase_mva=[g[2] for g in gen_rows],
        in_service=[g[1]["STAT"] == 1 for g in gen_rows],
        pmax_mw=[g[1]["PT"] for g in gen_rows],
        unit_id=[str(g[1]["ID"]) for g in gen_rows],
    )
    br = net.branches
    branches = Branches(
        from_bus=[b[0] for b in br],
        to_bus=[b[1] for b in br],
        r_pu=[b[2] for b in br],
        x_pu=[b[3] for b in br],
        b_pu=[b[4] for b in br],
        tap_ratio=[b[5] for b in br],
        shift_deg=[b[6] for b in br],
        in_service=[b[7] for b in br],
    )
    machines = default_machines(generators, base, tables.f_hz)
    to_system = base / generators.mbase_mva
    zr = np.array([float(g[1]["ZR"]) for g in gen_rows]) * to_system
    zx = np.array([float(g[1]["ZX"]) for g in gen_rows]) * to_system
    machines = type(machines)(
        h_s=machines.h_s,
        xd_prime_pu=np.where(zx > 0, zx, machines.xd_prime_pu),
        ra_pu=zr,
        d_pu=machines.d_pu,
    )
    return Case(
        name=name,
        base_mva=base,
        buses=buses,
        generators=generators,
        branches=branches,
        machines=machines,
        f_hz=tables.f_hz,
        source=f"PSS/E raw v{tables.version} file {Path(source).name}",
    )


def parse_raw(text: str, source: str = "<string>", name: str | None = None) -> Case:
    """The `Case` of the text of a ``.raw`` file (`parse_raw_tables` then `raw_to_case`)."""
    return raw_to_case(parse_raw_tables(text, source), name or Path(source).stem)


def read_raw(path: str | Path, name: str | None = None) -> Case:
    """Read a PSS/E ``.raw`` file (version 32 or 33) as a `Case` named after its stem.

    Raises
    ------
    CaseError
        The file cannot be read, or is malformed (naming the file, line and field), or its
        data are inconsistent.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CaseError(f"cannot read case file {str(path)!r}: {exc.strerror}") from None
    return parse_raw(text, source=path.name, name=name or path.stem)
