"""Machine-data sidecars: the ``<stem>.machines.csv`` file that gives a MATPOWER case its machines.

MATPOWER files carry no dynamic data, so `psdse_gym.cases.load_case` reads a case file's
classical machine data from a sidecar beside it, ``case.m`` -> ``case.machines.csv``::

    bus,h_s,xd_prime_pu,ra_pu,d_pu
    1,5.0,0.25,0.0,0.0053
    2,3.5,0.3,0.0,0.0
    ...

one row per generator row of the case, on the system base (H in s, x'_d and R_a in pu, D in
pu power per rad/s); several generators at one bus in file order. Without a sidecar the
default rule (`psdse_gym.cases.default_machines`) gives every generator the same
machine on its own rating, and `warn_default_machines` says so in a logging warning, naming
the built-in case whose network the file is, if it is one (a copied ``case14.m`` with one
load changed is still the IEEE 14-bus network, but it does not get the IEEE 14 machines).

`write_machine_sidecar` writes any case's machine data in this format, atomically, as a file
to start from: ``write_machine_sidecar(load_case("ieee14"), "mycase.machines.csv")``.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np

from psdse_gym.atomic import write_atomic
from psdse_gym.cases.case import Branches, Buses, Case, Generators
from psdse_gym.errors import CaseError

logger = logging.getLogger(__name__)

#: How a sidecar's name ends (it replaces the case file's suffix).
SIDECAR_SUFFIX = ".machines.csv"
#: The columns of a sidecar, in order.
SIDECAR_COLUMNS = ("bus", "h_s", "xd_prime_pu", "ra_pu", "d_pu")
#: Built-in cases whose machines are their own data, not the default rule: the networks a
#: user's copy is compared with (`builtin_twin`).
MACHINE_DATA_CASES = ("wscc9", "ieee14", "ieee39")


def sidecar_path(case_file: str | Path) -> Path:
    """Where `load_case` looks for the machine data of ``case_file``: ``<stem>.machines.csv`` beside it."""
    return Path(case_file).with_suffix(SIDECAR_SUFFIX)


def sidecar_text(case: Case) -> str:
    """The sidecar of ``case``'s machine data (see the module docstring), numbers written exactly."""
    buffer = io.StringIO()
    buffer.write(",".join(SIDECAR_COLUMNS) + "\n")
    machines = case.machines
    for row, bus in enumerate(case.generators.bus_id):
        values = (machines.h_s[row], machines.xd_prime_pu[row], machines.ra_pu[row], machines.d_pu[row])
        buffer.write(",".join([str(int(bus)), *(repr(float(v)) for v in values)]) + "\n")
    return buffer.getvalue()


def write_machine_sidecar(case: Case | str | Path, path: str | Path, overwrite: bool = False) -> Path:
    """Write the machine data of ``case`` to the sidecar ``path``, atomically.

    Parameters
    ----------
    case
        A `Case`, or a built-in name / case file for `psdse_gym.cases.load_case`.
    path
        The file to write; name it `sidecar_path` of a case file (``mycase.m`` ->
        ``mycase.machines.csv``) for `load_case` to find it there.
    overwrite
        Replace an existing file (by default a sidecar one may have edited is kept).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    CaseError
        If ``path`` exists and ``overwrite`` is false.
    """
    from psdse_gym.cases.library import load_case

    path = Path(path)
    if path.exists() and not overwrite:
        raise CaseError(f"machine file {str(path)!r} exists; pass overwrite=True to replace it")
    if not isinstance(case, Case):
        case = load_case(case)
    write_atomic(path, sidecar_text(case))
    return path


def _topology(buses: Buses, generators: Generators, branches: Branches) -> tuple:
    """Bus numbers, generator buses in order and branch ends (unordered, as a sorted list)."""
    ends = np.sort(np.stack([branches.from_bus, branches.to_bus], axis=1), axis=1)
    return (
        tuple(np.sort(buses.bus_id).tolist()),
        tuple(generators.bus_id.tolist()),
        tuple(sorted(map(tuple, ends.tolist()))),
    )


def builtin_twin(buses: Buses, generators: Generators, branches: Branches) -> str | None:
    """The built-in case of `MACHINE_DATA_CASES` with the same buses, generator buses (in order)
    and branch ends, or ``None``: the network a case file was copied from, whatever its loads,
    parameters or service states."""
    from psdse_gym.cases.library import BUILTIN_CASES

    mine = _topology(buses, generators, branches)
    for name in MACHINE_DATA_CASES:
        builtin = BUILTIN_CASES[name]()
        if _topology(builtin.buses, builtin.generators, builtin.branches) == mine:
            return name
    return None


def warn_default_machines(
    name: str, case_file: Path, buses: Buses, generators: Generators, branches: Branches, rule: str
) -> None:
    """Log a warning that the case file ``case_file`` gets the default machine rule (``rule``, in
    words), and how to give it machine data instead."""
    sidecar = sidecar_path(case_file)
    twin = builtin_twin(buses, generators, branches)
    if twin is not None:
        hint = (
            f" Its network is the built-in {twin!r}'s: write_machine_sidecar(load_case({twin!r}), {str(sidecar)!r}) "
            f"copies the {twin} machine data beside it (psdse_gym.cases)."
        )
    else:
        hint = f" Write its machine data to {str(sidecar)!r} (write_machine_sidecar gives a file to start from)."
    logger.warning(
        "case %r (%s) has no machine data: no %s beside it, so every generator gets the default machine rule "
        "(%s).%s Pass machines='default' to choose the rule without this warning.",
        name, case_file, sidecar.name, rule, hint,
    )
