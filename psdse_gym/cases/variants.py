"""Variants of a case: the same network at another loading, or with perturbed parameters.

Both are pure: they return a new, re-validated `Case` and leave the given one as it is.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases.case import Case
from psdse_gym.cases.machine_data import CLASSICAL_FIELDS, REACTANCE_FIELDS
from psdse_gym.cases.psse.dyr import DyrRecord


def scale_loading(case: Case, load_scale: float) -> Case:
    """``case`` with every load and every generator's scheduled P multiplied by ``load_scale``."""
    if load_scale == 1.0:
        return case
    buses = dataclasses.replace(
        case.buses, pd_mw=case.buses.pd_mw * load_scale, qd_mvar=case.buses.qd_mvar * load_scale
    )
    gens = dataclasses.replace(case.generators, pg_mw=case.generators.pg_mw * load_scale)
    return case.replace(buses=buses, generators=gens)


def perturb_parameters(
    case: Case,
    rng: np.random.Generator,
    h_rel: float = 0.0,
    xd_prime_rel: float = 0.0,
    d_rel: float = 0.0,
    load_rel: float = 0.0,
) -> Case:
    """``case`` with each machine's H, x'_d and D and each bus load scaled by ``1 + U(-rel, rel)``.

    The draws come from ``rng`` in a fixed order (H of every generator row, then x'_d, then D,
    then one factor per bus applied to its P and Q), so the same generator state gives the
    same case. A case with dynamic records gets the same factors in its machine records
    (`CLASSICAL_FIELDS` models): H and D by their own, and every reactance of the record by
    the x'_d factor (`REACTANCE_FIELDS`: the ratios between them kept, so the record stays
    valid); the classical summary of the perturbed records is the perturbed ``case.machines``.
    """
    n_gen, n_bus = len(case.generators), case.n_bus
    machines = case.machines
    h_factor = 1.0 + rng.uniform(-h_rel, h_rel, n_gen)
    xd_factor = 1.0 + rng.uniform(-xd_prime_rel, xd_prime_rel, n_gen)
    d_factor = 1.0 + rng.uniform(-d_rel, d_rel, n_gen)
    load = 1.0 + rng.uniform(-load_rel, load_rel, n_bus)
    machines = dataclasses.replace(
        machines, h_s=machines.h_s * h_factor, xd_prime_pu=machines.xd_prime_pu * xd_factor,
        d_pu=machines.d_pu * d_factor,
    )
    buses = dataclasses.replace(case.buses, pd_mw=case.buses.pd_mw * load, qd_mvar=case.buses.qd_mvar * load)
    dynamics = tuple(_perturbed_record(case, r, h_factor, xd_factor, d_factor) for r in case.dynamics)
    return case.replace(machines=machines, buses=buses, dynamics=dynamics)


def _perturbed_record(
    case: Case, record: DyrRecord, h_factor: NDArray, xd_factor: NDArray, d_factor: NDArray
) -> DyrRecord:
    """A machine record with its generator row's factors applied; any other record as it is."""
    model = record.model.upper()
    if model not in CLASSICAL_FIELDS:
        return record
    row = case.generator_row(record.bus, record.unit_id)
    i_h, i_d, _ = CLASSICAL_FIELDS[model]
    factors = {i_h: h_factor[row], i_d: d_factor[row], **{i: xd_factor[row] for i in REACTANCE_FIELDS[model]}}
    values = tuple(v * factors.get(i, 1.0) for i, v in enumerate(record.values))
    return dataclasses.replace(record, values=values)
