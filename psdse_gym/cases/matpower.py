"""Reader for MATPOWER case files (``.m``, version 2 format).

A small, strict parser of the subset of MATLAB that MATPOWER case files use:
``mpc.baseMVA = <number>;`` and ``mpc.<table> = [ rows ];`` with rows separated by ``;``
or newlines and ``%`` comments. Other statements (``gencost``, ``areas``, ``bus_name``,
function headers) are skipped. Only ``bus``, ``gen``, ``branch`` and ``baseMVA`` are needed.

We parse ourselves rather than depend on ``matpowercaseframes``: that package pulls in
pandas for what is ~60 lines here, and its errors do not name the offending line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from psdse_gym.errors import CaseError

#: Minimum column counts MATPOWER requires of each table.
MIN_COLUMNS = {"bus": 13, "gen": 10, "branch": 11}

_ASSIGN = re.compile(r"mpc\.(\w+)\s*=\s*", re.MULTILINE)
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?Inf|NaN"


@dataclass(frozen=True)
class MatpowerTables:
    """Raw numeric tables of a MATPOWER case (columns as in MATPOWER's ``caseformat``)."""

    base_mva: float
    bus: NDArray[np.float64]
    gen: NDArray[np.float64]
    branch: NDArray[np.float64]


def _strip_comments(text: str) -> str:
    # '%' starts a comment except inside a quoted string (bus_name cells use quotes).
    out = []
    for line in text.splitlines():
        quoted = False
        for i, ch in enumerate(line):
            if ch == "'":
                quoted = not quoted
            elif ch == "%" and not quoted:
                line = line[:i]
                break
        out.append(line)
    return "\n".join(out)


def _parse_matrix(body: str, table: str, source: str, line_no: int) -> NDArray[np.float64]:
    rows = []
    for line_offset, line in enumerate(body.split("\n")):
        for raw in line.split(";"):
            tokens = raw.replace(",", " ").split()
            if not tokens:
                continue
            try:
                rows.append([float(t) for t in tokens])
            except ValueError:
                raise CaseError(
                    f"{source}: mpc.{table} near line {line_no + line_offset}: "
                    f"cannot read {raw.strip()!r} as numbers"
                ) from None
    if not rows:
        raise CaseError(f"{source}: mpc.{table} is empty")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise CaseError(f"{source}: mpc.{table} has rows of different lengths {sorted(widths)}")
    return np.array(rows, dtype=np.float64)


def parse_matpower(text: str, source: str = "<string>") -> MatpowerTables:
    """Parse the text of a MATPOWER case file.

    Raises
    ------
    CaseError
        If ``baseMVA``, ``bus``, ``gen`` or ``branch`` is missing or malformed.
    """
    text = _strip_comments(text)
    found: dict[str, object] = {}
    for match in _ASSIGN.finditer(text):
        key, start = match.group(1), match.end()
        line_no = text.count("\n", 0, start) + 1
        if key == "baseMVA":
            number = re.match(rf"\s*({_NUMBER})\s*;", text[start:])
            if number is None:
                raise CaseError(f"{source}: line {line_no}: mpc.baseMVA is not a number")
            found[key] = float(number.group(1))
        elif key in MIN_COLUMNS:
            if not text[start:].lstrip().startswith("["):
                raise CaseError(f"{source}: line {line_no}: mpc.{key} is not a [ ... ] matrix")
            open_at = text.index("[", start)
            close_at = text.find("]", open_at)
            if close_at < 0:
                raise CaseError(f"{source}: line {line_no}: mpc.{key} has no closing ']'")
            found[key] = _parse_matrix(text[open_at + 1 : close_at], key, source, line_no)
    missing = [k for k in ("baseMVA", *MIN_COLUMNS) if k not in found]
    if missing:
        raise CaseError(
            f"{source}: not a MATPOWER case: missing {', '.join('mpc.' + m for m in missing)}"
        )
    for table, width in MIN_COLUMNS.items():
        array = found[table]
        assert isinstance(array, np.ndarray)
        if array.shape[1] < width:
            raise CaseError(
                f"{source}: mpc.{table} has {array.shape[1]} columns, MATPOWER needs at least {width}"
            )
    return MatpowerTables(
        base_mva=float(found["baseMVA"]),  # type: ignore[arg-type]
        bus=found["bus"],  # type: ignore[arg-type]
        gen=found["gen"],  # type: ignore[arg-type]
        branch=found["branch"],  # type: ignore[arg-type]
    )


def read_matpower(path: str | Path) -> MatpowerTables:
    """Read a MATPOWER ``.m`` case file; `CaseError` if it cannot be read or parsed."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CaseError(f"cannot read case file {str(path)!r}: {exc.strerror}") from None
    return parse_matpower(text, source=str(path))
