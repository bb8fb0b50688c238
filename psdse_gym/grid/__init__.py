"""Static grid core: admittance matrices, Newton-Raphson power flow, Kron reduction."""

from psdse_gym.grid.powerflow import PowerFlowResult, bus_types, check_connected, solve_power_flow
from psdse_gym.grid.ybus import BranchAdmittances, branch_admittances, build_branch_matrices, build_ybus

__all__ = [
    "BranchAdmittances",
    "PowerFlowResult",
    "branch_admittances",
    "build_branch_matrices",
    "build_ybus",
    "bus_types",
    "check_connected",
    "solve_power_flow",
]
