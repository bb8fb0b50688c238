"""Case data: networks (MATPOWER, PSS/E ``.raw``), classical machine data, PSS/E dynamic data, and `load_case`."""

from psdse_gym.cases.case import ISOLATED, PQ, PV, REF, Branches, Buses, Case, Generators, Machines
from psdse_gym.cases.library import available_cases, detailed_cases, load_case, with_dynamics
from psdse_gym.cases.machine_data import default_machines
from psdse_gym.cases.matpower import parse_matpower, read_matpower
from psdse_gym.cases.sidecar import sidecar_path, write_machine_sidecar
from psdse_gym.cases.variants import perturb_parameters, scale_loading

__all__ = [
    "ISOLATED",
    "PQ",
    "PV",
    "REF",
    "Branches",
    "Buses",
    "Case",
    "Generators",
    "Machines",
    "available_cases",
    "default_machines",
    "detailed_cases",
    "load_case",
    "parse_matpower",
    "perturb_parameters",
    "read_matpower",
    "scale_loading",
    "sidecar_path",
    "write_machine_sidecar",
    "with_dynamics",
]
