"""The PSS/E cases: built-in Kundur and New England data, load_case with .raw / .dyr, ANDES's files,
and each case's power flow against ANDES (same files) and PYPOWER (same converted network).

The ANDES references in ``reference/`` were written by (ANDES 2.0.0, Newton-Raphson at 1e-12)::

    python scripts/make_andes_reference.py --what pf

and the slow test below re-runs ANDES to check them. The reference trajectories in
``tests/dynamics/detailed/reference/`` (compared against by the detailed-dynamics tests) are
checked here for what this package owes them: made from the shipped files, starting from our
power flow, machines in our order, ANDES converged in its step where no limit is reached. They
were written by ``python scripts/make_andes_reference.py --what dynamics``. ANDES adds 1e-8 pu to every branch's
r and x (its ``Line.yhk``), which moves its voltages by a few 1e-7: the agreement asked of
both is 1e-6 pu / 1e-6 rad.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from psse_tiny_raw import tiny_raw
from pypower.api import ppoption, runpf

from psdse_gym.cases import available_cases, detailed_cases, load_case, with_dynamics
from psdse_gym.cases.library import DATA_DIR
from psdse_gym.cases.psse import parse_dyr, parse_raw, read_dyr
from psdse_gym.errors import CaseError
from psdse_gym.grid import solve_power_flow
from psdse_gym.grid.ybus import build_ybus
from script_helpers import load_script

REFERENCE_DIR = Path(__file__).parent / "reference"
DYNAMICS_REFERENCE_DIR = Path(__file__).resolve().parents[2] / "dynamics" / "detailed" / "reference"

#: Power-flow agreement with ANDES on the same files: |V| (pu) and angle (rad).
ANDES_VM_ATOL_PU = 1e-6
ANDES_VA_ATOL_RAD = 1e-6
#: Agreement with PYPOWER on the same converted network (both solve exactly).
PYPOWER_ATOL = 1e-9
#: Newton tolerance used for the comparisons, pu.
PF_TOL_PU = 1e-12
#: Numbers typed into the files hold to rounding.
DATA_ATOL = 1e-12
#: Kundur's Example 12.6 prints MW / Mvar to the unit and angles to 0.1 degree.
BOOK_MVAR_ATOL, BOOK_DEG_ATOL = 1.0, 0.1


def _andes_file(relative: str) -> Path | None:
    """A file of the installed ANDES package, found without importing ANDES; None if absent."""
    spec = importlib.util.find_spec("andes")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "cases" / relative
    return path if path.is_file() else None


def _need(relative: str) -> Path:
    path = _andes_file(relative)
    if path is None:
        pytest.skip(f"ANDES's {relative} is not installed")
    return path


#: Case name in ``reference/`` -> how to load it (built-in name, or an ANDES file with its .dyr).
PF_CASES = {
    "kundur": lambda: load_case("kundur"),
    "ieee39_detailed": lambda: load_case("ieee39_detailed"),
    "npcc": lambda: load_case(_need("npcc/npcc.raw"), dyr=_need("npcc/npcc_full.dyr")),
    "andes_kundur": lambda: load_case(_need("kundur/kundur.raw")),
    "andes_ieee39": lambda: load_case(_need("ieee39/ieee39.raw")),
}


# ------------------------------------------------------------------------------ built-ins
def test_detailed_cases_are_listed_apart_from_the_classical_ones():
    assert detailed_cases() == ["ieee39_detailed", "kundur"]
    assert not set(detailed_cases()) & set(available_cases())


def test_kundur_network_is_example_12_6():
    case = load_case("kundur")
    assert (case.n_bus, len(case.generators), len(case.branches)) == (11, 4, 12)
    assert case.f_hz == 60.0 and case.base_mva == 100.0
    br = case.branches
    per_km = np.array([0.0001, 0.001, 0.00175])
    lengths = {(5, 6): 25, (6, 7): 10, (7, 8): 110, (8, 9): 110, (9, 10): 10, (10, 11): 25}
    for (f, t), km in lengths.items():
        rows = np.flatnonzero((br.from_bus == f) & (br.to_bus == t))
        assert len(rows) == (2 if km == 110 else 1), f"circuits {f}-{t}"
        for row in rows:
            np.testing.assert_allclose([br.r_pu[row], br.x_pu[row], br.b_pu[row]], per_km * km, atol=DATA_ATOL)
    step_up = np.isin(br.from_bus, [1, 2, 3, 4])  # generator terminal to 230 kV
    np.testing.assert_array_equal(br.to_bus[step_up], [5, 6, 11, 10])
    np.testing.assert_allclose(br.x_pu[step_up], 0.15 * 100 / 900, atol=DATA_ATOL)  # j0.15 on 900 MVA
    np.testing.assert_allclose(br.r_pu[step_up], 0.0, atol=DATA_ATOL)
    loads = {
        int(b): (p, q, s)
        for b, p, q, s in zip(case.buses.bus_id, case.buses.pd_mw, case.buses.qd_mvar, case.buses.bs_mvar)
    }
    np.testing.assert_allclose(loads[7], (967.0, 100.0, 200.0), atol=DATA_ATOL)
    np.testing.assert_allclose(loads[9], (1767.0, 100.0, 350.0), atol=DATA_ATOL)


def test_kundur_power_flow_reproduces_the_example():
    """G1, G2, G4 at 700 MW; G3 the swing: Kundur's 719 MW, 185/235/176/202 Mvar, 20.2/10.5/-6.8/-17.0 deg."""
    case = load_case("kundur")
    result = solve_power_flow(case, tol=PF_TOL_PU)
    np.testing.assert_allclose(result.pg_pu * 100, [700.0, 700.0, 719.0, 700.0], atol=BOOK_MVAR_ATOL)
    np.testing.assert_allclose(result.qg_pu * 100, [185.0, 235.0, 176.0, 202.0], atol=BOOK_MVAR_ATOL)
    va_deg = np.rad2deg(result.va_rad[case.bus_index([1, 2, 3, 4])])
    np.testing.assert_allclose(va_deg, [20.2, 10.5, -6.8, -17.0], atol=BOOK_DEG_ATOL)


def test_kundur_dynamic_records_are_the_documented_parameters():
    case = load_case("kundur")
    models = [(r.bus, r.model) for r in case.dynamics]
    assert models == [(b, m) for b in (1, 2, 3, 4) for m in ("GENROU", "EXDC2", "TGOV1")]
    genrou = {r.bus: r.values for r in case.dynamics if r.model == "GENROU"}
    for bus, h_s in ((1, 6.5), (2, 6.5), (3, 6.175), (4, 6.175)):
        # T'd0 T''d0 T'q0 T''q0 H D Xd Xq X'd X'q X''d Xl S(1.0) S(1.2)
        expected = (8.0, 0.03, 0.4, 0.05, h_s, 0.0, 1.8, 1.7, 0.3, 0.55, 0.25, 0.2, 0.0392, 0.2227)
        np.testing.assert_allclose(genrou[bus], expected, atol=DATA_ATOL)
    # Kundur's saturation A_sat = 0.015, B_sat = 9.6, psi_T1 = 0.9 as psi_I / psi at 1.0 and 1.2 pu.
    s10, s12 = (0.015 * np.exp(9.6 * (psi - 0.9)) / psi for psi in (1.0, 1.2))
    np.testing.assert_allclose(genrou[1][12:], [s10, s12], atol=5e-5)
    exdc2 = next(r.values for r in case.dynamics if r.model == "EXDC2")
    # K_A, T_A, K_E, T_E, K_F, T_F1 of the example's DC exciter
    np.testing.assert_allclose([exdc2[i] for i in (1, 2, 7, 8, 9, 10)], [20.0, 0.055, 1.0, 0.36, 0.125, 1.8])
    se = [0.0056 * np.exp(1.075 * e) for e in (exdc2[12], exdc2[14])]  # S_E(E) = A_ex exp(B_ex E)
    np.testing.assert_allclose([exdc2[13], exdc2[15]], se, atol=5e-5)


def test_kundur_classical_machines_follow_the_records():
    case = load_case("kundur")
    np.testing.assert_allclose(case.machines.h_s, np.array([6.5, 6.5, 6.175, 6.175]) * 900 / 100, rtol=1e-12)
    np.testing.assert_allclose(case.machines.xd_prime_pu, 0.3 * 100 / 900, rtol=1e-12)
    np.testing.assert_allclose(case.machines.ra_pu, 0.0025 * 100 / 900, rtol=1e-12)  # ZSORCE R
    np.testing.assert_array_equal(case.machines.d_pu, 0.0)
    np.testing.assert_allclose(case.generators.mbase_mva, 900.0, atol=DATA_ATOL)


def test_ieee39_detailed_network_is_matpowers_case39():
    detailed, classical = load_case("ieee39_detailed"), load_case("ieee39")
    order = classical.bus_index(detailed.buses.bus_id)
    y_d, y_c = build_ybus(detailed, dense=True), build_ybus(classical, dense=True)
    np.testing.assert_allclose(y_d, y_c[np.ix_(order, order)], rtol=0, atol=1e-12)
    pf_d, pf_c = solve_power_flow(detailed, tol=PF_TOL_PU), solve_power_flow(classical, tol=PF_TOL_PU)
    np.testing.assert_allclose(pf_d.vm_pu, pf_c.vm_pu[order], atol=1e-10)
    np.testing.assert_allclose(pf_d.va_rad, pf_c.va_rad[order], atol=1e-10)


def test_ieee39_detailed_machines_convert_back_to_the_classical_table():
    """GENROU H and X'_d on MBASE = 1000 MVA come back to Pai's 100 MVA values of ``"ieee39"``."""
    detailed, classical = load_case("ieee39_detailed"), load_case("ieee39")
    np.testing.assert_array_equal(detailed.generators.bus_id, classical.generators.bus_id)
    np.testing.assert_allclose(detailed.machines.h_s, classical.machines.h_s, rtol=1e-12)
    np.testing.assert_allclose(detailed.machines.xd_prime_pu, classical.machines.xd_prime_pu, rtol=1e-12)
    kinds = {(r.bus, r.model) for r in detailed.dynamics}
    assert {b for b, m in kinds if m == "GENROU"} == set(range(30, 40))
    assert {b for b, m in kinds if m == "IEEEX1"} == {b for b, m in kinds if m == "TGOV1"} == set(range(30, 39))


# ------------------------------------------------------------------------- load_case paths
@pytest.fixture
def tiny_files(tmp_path):
    raw = tmp_path / "tiny.raw"
    raw.write_text(tiny_raw(33), encoding="utf-8")
    return raw


def test_raw_without_dyr_has_no_dynamics(tiny_files):
    case = load_case(tiny_files)
    assert case.dynamics == ()
    assert "tiny.raw" in case.source


def test_raw_takes_its_dyr_sidecar_and_dyr_overrides_it(tiny_files):
    tiny_files.with_suffix(".dyr").write_text("1 'GENCLS' 1 5.0 2.0 /\n", encoding="utf-8")
    case = load_case(tiny_files)
    assert [(r.model, r.bus, r.unit_id) for r in case.dynamics] == [("GENCLS", 1, "1")]
    np.testing.assert_allclose(case.machines.h_s[0], 5.0 * 600 / 100, rtol=1e-12)  # on MBASE = 600 MVA
    np.testing.assert_allclose(case.machines.d_pu[0], 2.0 * 600 / 100 / (2 * np.pi * 50.0), rtol=1e-12)
    other = tiny_files.parent / "other.dyr"
    other.write_text("2 'GENCLS' 'G1' 3.0 0.0 /\n", encoding="utf-8")
    assert [r.unit_id for r in load_case(tiny_files, dyr=other).dynamics] == ["G1"]


def test_record_for_no_generator_is_named_with_its_line(tiny_files):
    dyr = tiny_files.parent / "bad.dyr"
    dyr.write_text("1 'GENCLS' 1 5.0 0.0 /\n/ comment\n3 'GENCLS' 1 5.0 0.0 /\n", encoding="utf-8")
    with pytest.raises(
        CaseError, match=r"bad\.dyr:3: GENCLS record for unit '1' at bus 3 matches no in-service generator"
    ):
        load_case(tiny_files, dyr=dyr)


def test_record_for_an_out_of_service_unit_is_refused(tiny_files):
    dyr = tiny_files.parent / "off.dyr"
    dyr.write_text("2 'GENCLS' G2 5.0 0.0 /\n", encoding="utf-8")
    with pytest.raises(CaseError, match=r"off\.dyr:1: .* unit 'G2' at bus 2 matches no in-service generator"):
        load_case(tiny_files, dyr=dyr)


def test_two_machine_records_for_one_unit_are_refused(tiny_files):
    records = parse_dyr("1 'GENCLS' 1 5.0 0.0 /\n1 'GENCLS' 1 4.0 0.0 /\n", source="two.dyr")
    with pytest.raises(CaseError, match=r"two\.dyr:2: unit '1' at bus 1 has a second machine record"):
        with_dynamics(load_case(tiny_files), records)


def test_matpower_case_with_a_dyr():
    """MATPOWER units are ``"1"`` at their bus; H on case39's MBASE of 100 MVA."""
    case = load_case(DATA_DIR / "case39.m", dyr=DATA_DIR / "ieee39_detailed.dyr")
    np.testing.assert_array_equal(case.generators.unit_id, "1")
    assert len(case.dynamics) == 28
    h_on_mbase = {r.bus: r.values[4] for r in case.dynamics if r.model == "GENROU"}
    np.testing.assert_allclose(case.machines.h_s, [h_on_mbase[int(b)] for b in case.generators.bus_id], rtol=1e-12)


def test_builtin_refuses_a_dyr_and_raw_refuses_a_machine_file(tiny_files):
    with pytest.raises(CaseError, match=r"built-in case 'kundur' has its own dynamic data"):
        load_case("kundur", dyr="x.dyr")
    with pytest.raises(CaseError, match=r"tiny\.raw: 'machines' is for MATPOWER files"):
        load_case(tiny_files, machines="default")


def test_unknown_name_lists_the_cases_with_dynamics_too():
    with pytest.raises(CaseError, match=r"cases with dynamic data \['ieee39_detailed', 'kundur'\]"):
        load_case("kundurr")


def test_matpower_units_are_numbered_at_their_bus(tmp_path, pypower_case, write_matpower):
    ppc = pypower_case("case9")
    ppc["gen"] = np.vstack([ppc["gen"], ppc["gen"][1]])  # a second unit at bus 2
    case = load_case(write_matpower(ppc, tmp_path / "two_at_2.m"))
    np.testing.assert_array_equal(case.generators.unit_id, ["1", "1", "1", "2"])


# ------------------------------------------------------------------------ ANDES's files
def test_andes_npcc_files_load():
    case = load_case(_need("npcc/npcc.raw"), dyr=_need("npcc/npcc_full.dyr"))
    assert (case.n_bus, len(case.generators), len(case.branches)) == (140, 48, 233)
    counts = {m: sum(r.model == m for r in case.dynamics) for m in ("GENCLS", "GENROU", "IEEEX1", "TGOV1")}
    assert counts == {"GENCLS": 21, "GENROU": 27, "IEEEX1": 24, "TGOV1": 29}
    assert case.generator_row(23, "2") == 3  # two units at bus 23


def test_andes_kundur_dyr_has_a_record_that_is_not_psse(tmp_path):
    """ANDES's kundur_full.dyr ends with its own ``Line 'Toggle'`` record; without it, it loads."""
    raw, dyr = _need("kundur/kundur.raw"), _need("kundur/kundur_full.dyr")
    with pytest.raises(CaseError, match=r"kundur_full\.dyr:37: field 1 \(bus number\) must be an integer, got 'Line'"):
        read_dyr(dyr)
    lines = dyr.read_text(encoding="utf-8").splitlines()
    clean = tmp_path / "kundur_full.dyr"
    clean.write_text("\n".join(line for line in lines if "Toggle" not in line) + "\n", encoding="utf-8")
    case = load_case(raw, dyr=clean)
    assert len(case.dynamics) == 12


# ----------------------------------------------------------------------- power flows
@pytest.mark.parametrize("name", sorted(PF_CASES))
def test_power_flow_matches_andes_on_the_same_files(name):
    case = PF_CASES[name]()
    reference = np.load(REFERENCE_DIR / f"{name}_pf.npz")
    result = solve_power_flow(case, tol=PF_TOL_PU)
    rows = case.bus_index(reference["bus_id"])
    np.testing.assert_allclose(result.vm_pu[rows], reference["vm_pu"], rtol=0, atol=ANDES_VM_ATOL_PU)
    np.testing.assert_allclose(result.va_rad[rows], reference["va_rad"], rtol=0, atol=ANDES_VA_ATOL_RAD)


def _ppc(case) -> dict:
    """The case's network as a PYPOWER case dict (MATPOWER columns)."""
    b, g, br = case.buses, case.generators, case.branches
    n_bus, n_gen, n_br = case.n_bus, len(g), len(br)
    bus = np.column_stack(
        [
            b.bus_id,
            b.bus_type,
            b.pd_mw,
            b.qd_mvar,
            b.gs_mw,
            b.bs_mvar,
            np.ones(n_bus),
            b.vm_pu,
            b.va_deg,
            b.base_kv,
            np.ones(n_bus),
            np.full(n_bus, 1.1),
            np.full(n_bus, 0.9),
        ]
    ).astype(float)
    gen = np.column_stack(
        [
            g.bus_id,
            g.pg_mw,
            g.qg_mvar,
            g.qmax_mvar,
            g.qmin_mvar,
            g.vg_pu,
            g.mbase_mva,
            g.in_service,
            g.pmax_mw,
            np.zeros(n_gen),
        ]
    ).astype(float)
    branch = np.column_stack(
        [
            br.from_bus,
            br.to_bus,
            br.r_pu,
            br.x_pu,
            br.b_pu,
            np.zeros((n_br, 3)),
            br.tap_ratio,
            br.shift_deg,
            br.in_service,
            np.full(n_br, -360.0),
            np.full(n_br, 360.0),
        ]
    ).astype(float)
    return {"version": "2", "baseMVA": case.base_mva, "bus": bus, "gen": gen, "branch": branch}


@pytest.mark.parametrize("name", ["kundur", "ieee39_detailed", "npcc", "tiny"])
def test_power_flow_matches_pypower_on_the_converted_network(name):
    case = parse_raw(tiny_raw(33), "tiny.raw") if name == "tiny" else PF_CASES[name]()
    reference, success = runpf(_ppc(case), ppoption(VERBOSE=0, OUT_ALL=0, PF_ALG=1, PF_TOL=PF_TOL_PU))
    assert success == 1
    result = solve_power_flow(case, tol=PF_TOL_PU)
    np.testing.assert_allclose(result.vm_pu, reference["bus"][:, 7], rtol=0, atol=PYPOWER_ATOL)
    np.testing.assert_allclose(result.va_rad, np.deg2rad(reference["bus"][:, 8]), rtol=0, atol=PYPOWER_ATOL)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PF_CASES))
def test_stored_andes_power_flows_are_what_andes_gives(name):
    """Re-runs ANDES on the same file (``make_andes_reference.power_flow``) against the stored file."""
    pytest.importorskip("andes")
    if name in ("npcc", "andes_kundur", "andes_ieee39"):
        PF_CASES[name]()  # skips when ANDES ships no such file
    fresh = load_script("make_andes_reference").power_flow(name)
    stored = np.load(REFERENCE_DIR / f"{name}_pf.npz")
    np.testing.assert_array_equal(fresh["bus_id"], stored["bus_id"])
    np.testing.assert_allclose(fresh["vm_pu"], stored["vm_pu"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fresh["va_rad"], stored["va_rad"], rtol=0, atol=1e-10)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("name", ["kundur", "ieee39_detailed"])
def test_reference_files_were_made_from_the_shipped_case_files(name):
    """Editing a shipped .raw / .dyr without regenerating its ANDES references fails here."""
    pf = json.loads((REFERENCE_DIR / f"{name}_pf.json").read_text(encoding="utf-8"))
    assert pf["raw_sha256"] == _sha256(DATA_DIR / f"{name}.raw")
    for sidecar in sorted(DYNAMICS_REFERENCE_DIR.glob(f"{name}_*.json")):
        meta = json.loads(sidecar.read_text(encoding="utf-8"))
        assert meta["raw_sha256"] == _sha256(DATA_DIR / f"{name}.raw"), sidecar.name
        assert meta["dyr_sha256"] == _sha256(DATA_DIR / f"{name}.dyr"), sidecar.name


#: ANDES's own discretization error in the stored trajectories must sit well below the
#: 1e-3 rad / 1e-4 pu asked of the simulator against them.
HALVING_MAX_DELTA_RAD, HALVING_MAX_OMEGA_PU = 1e-4, 1e-5
#: Event runs in which no control limit is reached, and ANDES's result converges in its step.
CONVERGED_RUNS = {"kundur_fault", "ieee39_detailed_mild", "npcc_mild"}


@pytest.mark.parametrize("name", ["kundur", "ieee39_detailed", "npcc"])
def test_reference_trajectories_start_from_our_power_flow_and_are_converged_in_step(name):
    files = sorted(DYNAMICS_REFERENCE_DIR.glob(f"{name}_*.npz"))
    if not files:
        pytest.skip(f"no reference trajectories for {name} yet")
    case = PF_CASES[name]()
    result = solve_power_flow(case, tol=PF_TOL_PU)
    for path in files:
        stored = np.load(path)
        rows = case.bus_index(stored["bus_id"])
        np.testing.assert_allclose(result.vm_pu[rows], stored["pf_vm_pu"], atol=ANDES_VM_ATOL_PU, err_msg=path.name)
        np.testing.assert_allclose(result.va_rad[rows], stored["pf_va_rad"], atol=ANDES_VA_ATOL_RAD, err_msg=path.name)
        on = case.generators.in_service
        np.testing.assert_array_equal(stored["machine_bus"], case.generators.bus_id[on])
        np.testing.assert_array_equal(stored["machine_id"], case.generators.unit_id[on])
        meta = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
        if path.stem.endswith("_flat"):
            continue
        check = meta["halving_check"]
        if path.stem in CONVERGED_RUNS:
            assert check["converged"], path.name
            assert check["delta_rel_rad"] < HALVING_MAX_DELTA_RAD, path.name
            assert check["omega_pu"] < HALVING_MAX_OMEGA_PU, path.name
        else:  # limits reached: the file says that ANDES's own result moves with its step
            assert not check["converged"] and "note" in meta, path.name
