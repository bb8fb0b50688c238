"""Machine-data sidecars: the warning when a case file falls back to the default rule, and the writer."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from psdse_gym.cases import load_case, sidecar_path, write_machine_sidecar
from psdse_gym.cases import default_machines
from psdse_gym.cases.library import BUILTIN_CASES
from psdse_gym.cases.sidecar import MACHINE_DATA_CASES, builtin_twin
from psdse_gym.errors import CaseError
from script_helpers import load_script

SIDECAR_LOGGER = "psdse_gym.cases.sidecar"
#: Numbers go through the file as repr(float): exactly.
EXACT = 0.0


@pytest.fixture
def copied_case14(tmp_path, pypower_case, write_matpower):
    """A user's copy of case14 with the load at bus 4 changed (PYPOWER's case14 is the built-in's network)."""
    ppc = pypower_case("case14")
    row = int(np.flatnonzero(ppc["bus"][:, 0] == 4)[0])
    ppc["bus"][row, 2] += 10.0
    return write_matpower(ppc, tmp_path / "case14.m")


def default_rule_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == SIDECAR_LOGGER and r.levelno == logging.WARNING]


def test_a_copied_builtin_case_warns_that_it_gets_the_default_rule_and_names_its_twin(copied_case14, caplog):
    with caplog.at_level(logging.WARNING, logger=SIDECAR_LOGGER):
        case = load_case(copied_case14)
    (message,) = default_rule_warnings(caplog)
    assert "case 'case14'" in message and "H = 4 s" in message and "no case14.machines.csv" in message
    assert "built-in 'ieee14'" in message and "write_machine_sidecar(load_case('ieee14')" in message
    np.testing.assert_allclose(case.machines.h_s, default_machines(case.generators, case.base_mva).h_s, rtol=EXACT)


def test_the_written_sidecar_gives_the_copy_the_builtin_machines(copied_case14, caplog):
    builtin = load_case("ieee14")
    path = write_machine_sidecar(builtin, sidecar_path(copied_case14))
    assert path == copied_case14.with_suffix(".machines.csv")
    assert sorted(p.name for p in path.parent.iterdir()) == ["case14.m", "case14.machines.csv"]  # no temporaries
    with caplog.at_level(logging.WARNING, logger=SIDECAR_LOGGER):
        case = load_case(copied_case14)
    assert not default_rule_warnings(caplog) and "case14.machines.csv" in case.source
    for name in ("h_s", "xd_prime_pu", "ra_pu", "d_pu"):
        np.testing.assert_allclose(getattr(case.machines, name), getattr(builtin.machines, name), rtol=EXACT)


def test_an_existing_sidecar_is_kept_unless_overwrite(copied_case14):
    path = write_machine_sidecar("ieee14", sidecar_path(copied_case14))
    with pytest.raises(CaseError, match="exists; pass overwrite=True"):
        write_machine_sidecar("ieee14", path)
    path.write_text("edited", encoding="utf-8")
    write_machine_sidecar("ieee14", path, overwrite=True)
    assert path.read_text(encoding="utf-8").startswith("bus,h_s,xd_prime_pu,ra_pu,d_pu\n")


def test_choosing_the_default_rule_and_builtin_cases_do_not_warn(copied_case14, caplog):
    with caplog.at_level(logging.WARNING, logger=SIDECAR_LOGGER):
        load_case(copied_case14, machines="default")
        load_case("ieee118")  # documented to use the rule
    assert not default_rule_warnings(caplog)


def test_a_network_of_other_numbering_is_no_twin(tmp_path, pypower_case, write_matpower, caplog):
    # PYPOWER's case9 has wscc9's bus and generator numbers, but MATPOWER's branches (loads at 5, 7, 9)
    path = write_matpower(pypower_case("case9"), tmp_path / "case9.m")
    with caplog.at_level(logging.WARNING, logger=SIDECAR_LOGGER):
        case = load_case(path)
    (message,) = default_rule_warnings(caplog)
    assert "built-in" not in message and "write_machine_sidecar gives a file to start from" in message
    assert builtin_twin(case.buses, case.generators, case.branches) is None
    wscc9 = load_case("wscc9")
    assert builtin_twin(wscc9.buses, wscc9.generators, wscc9.branches) == "wscc9"


def test_the_twin_candidates_are_the_builtins_with_machine_data_of_their_own():
    own = [name for name, make in BUILTIN_CASES.items() if "default rule" not in make().source]
    assert sorted(own) == sorted(MACHINE_DATA_CASES)


def test_the_script_writes_a_sidecar(tmp_path, capsys):
    script = load_script("write_machines")
    out = tmp_path / "mine.machines.csv"
    assert script.main(["ieee39", str(out)]) == 0
    assert len(out.read_text(encoding="utf-8").splitlines()) == 1 + len(load_case("ieee39").generators)
    assert script.main(["ieee39", str(out)]) == 2
    assert "exists; pass overwrite=True" in capsys.readouterr().err
