"""Episode draws: operating point and disturbance (`ScenarioSampler`), and the truth's
parameter errors (`ModelError`).

A sampler turns the env's seeded generator into ``(Scenario, load_scale)``. Randomness comes
only from the generator passed in, so episodes are reproducible from the env seed. A sampler
also names its draw space as network changes (`candidate_events`): what a model may offer as
candidate networks when the topology is not telemetered.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from psdse_gym.cases import Case, perturb_parameters
from psdse_gym.dynamics.events import BusFault, FaultClear, LineTrip, Scenario
from psdse_gym.dynamics.stages import check_not_islanded
from psdse_gym.errors import ConfigError, ScenarioError
from psdse_gym.validation import real


class Sampler(Protocol):
    """Anything that draws an episode's disturbance and loading."""

    def sample(self, rng: np.random.Generator, case: Case, report_interval_s: float) -> tuple[Scenario, float]:
        """Return ``(scenario, load_scale)``."""
        ...

    @property
    def rejects_unstable(self) -> bool:
        """Whether draws that lose synchronism are redrawn."""
        ...


def candidate_events(
    case: Case, fault_buses: tuple[int, ...] | None = None, trip_line: bool = True
) -> list[tuple[str, tuple[LineTrip | BusFault, ...]]]:
    """The single network changes of a fault-and-trip draw space, as ``(label, events)``.

    A bolted fault at each of ``fault_buses`` (every bus for None), then, if ``trip_line``,
    each branch at those buses whose loss keeps one island (`tripable_branches`), out. Faults
    through a reactance are represented by the bolted fault at their bus (their reactance is
    drawn from a continuum, so no finite set holds them). Events are at t = 0; only the
    network they leave matters.
    """
    buses = case.buses.bus_id if fault_buses is None else np.array(fault_buses)
    out: list[tuple[str, tuple[LineTrip | BusFault, ...]]] = [
        (f"bolted fault at bus {int(b)}", (BusFault(int(b), 0.0),)) for b in buses
    ]
    if trip_line:
        seen = set()
        for b in buses:
            for from_bus, to_bus, circuit in tripable_branches(case, int(b)):
                if (from_bus, to_bus, circuit) not in seen:
                    seen.add((from_bus, to_bus, circuit))
                    label = f"line {from_bus}-{to_bus}" + (f" (circuit {circuit})" if circuit else "") + " out"
                    out.append((label, (LineTrip(from_bus, to_bus, 0.0, circuit),)))
    return out


@dataclass(frozen=True)
class FixedScenario:
    """Always the same scenario and loading (the ``-Paper-v1`` tasks)."""

    scenario: Scenario
    load_scale: float = 1.0

    def sample(self, rng: np.random.Generator, case: Case, report_interval_s: float) -> tuple[Scenario, float]:
        return self.scenario, self.load_scale

    @property
    def rejects_unstable(self) -> bool:
        return False

    def candidate_events(self, case: Case) -> list[tuple[str, tuple[LineTrip | BusFault, ...]]]:
        """Every bus fault and every branch trip of the case (the generic set: offering the
        fixed scenario's own stages would tell the episode)."""
        return candidate_events(case)


@dataclass(frozen=True)
class ScenarioSampler:
    """Random fault-and-trip episodes.

    Parameters
    ----------
    load_scale_range
        Uniform range of the factor applied to every load and to every generator's
        scheduled P (the slack takes the rest).
    fault_buses
        Bus numbers a fault may hit; None = every bus.
    bolted_prob
        Probability of a bolted fault; otherwise the fault has reactance drawn uniformly
        from ``fault_reactance_pu_range`` (pu, on the system base).
    fault_time_s_range
        Uniform range of the fault time, rounded to the report grid.
    clearing_cycles_range
        Inclusive range of the clearing delay in whole cycles of the case frequency.
    trip_line
        Clear by tripping a random in-service branch at the fault bus whose loss does not
        split the network (if the bus has none, the fault clears without a trip).
    reject_unstable
        Redraw episodes that lose synchronism.
    clear_on_report_grid
        Delay the clearing to the next report time. Below 60 reports/s a clearing after an
        odd number of cycles would fall between two reports, where a filter that switches
        networks at reports mis-predicts one interval; this keeps a low-rate task about
        longer prediction steps only.
    """

    load_scale_range: tuple[float, float] = (0.9, 1.1)
    fault_buses: tuple[int, ...] | None = None
    bolted_prob: float = 0.5
    fault_reactance_pu_range: tuple[float, float] = (0.005, 0.05)
    fault_time_s_range: tuple[float, float] = (0.5, 1.5)
    clearing_cycles_range: tuple[int, int] = (2, 6)
    trip_line: bool = True
    reject_unstable: bool = True
    clear_on_report_grid: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.load_scale_range
        if not 0 < lo <= hi:
            raise ScenarioError(f"load_scale_range must satisfy 0 < low <= high, got {self.load_scale_range}")
        if not 0.0 <= self.bolted_prob <= 1.0:
            raise ScenarioError(f"bolted_prob must be in [0, 1], got {self.bolted_prob}")
        c_lo, c_hi = self.clearing_cycles_range
        if not 1 <= c_lo <= c_hi:
            raise ScenarioError(
                f"clearing_cycles_range must satisfy 1 <= low <= high, got {self.clearing_cycles_range}"
            )
        x_lo, x_hi = self.fault_reactance_pu_range
        if not 0 < x_lo <= x_hi:
            raise ScenarioError(f"fault_reactance_pu_range must be positive, got {self.fault_reactance_pu_range}")
        t_lo, t_hi = self.fault_time_s_range
        if not 0 < t_lo <= t_hi:
            raise ScenarioError(f"fault_time_s_range must satisfy 0 < low <= high, got {self.fault_time_s_range}")

    @property
    def rejects_unstable(self) -> bool:
        return self.reject_unstable

    def candidate_events(self, case: Case) -> list[tuple[str, tuple[LineTrip | BusFault, ...]]]:
        """The network changes this sampler can draw (`candidate_events` of its fault buses)."""
        return candidate_events(case, self.fault_buses, self.trip_line)

    def sample(self, rng: np.random.Generator, case: Case, report_interval_s: float) -> tuple[Scenario, float]:
        """Draw ``(scenario, load_scale)`` from ``rng`` (a fixed number of draws per call)."""
        buses = case.buses.bus_id if self.fault_buses is None else np.array(self.fault_buses)
        for b in buses:
            if not case.has_bus(int(b)):
                raise ScenarioError(f"fault_buses: unknown bus {int(b)} in case {case.name!r}")
        load_scale = float(rng.uniform(*self.load_scale_range))
        bus = int(rng.choice(buses))
        bolted = bool(rng.random() < self.bolted_prob)
        x_fault = float(rng.uniform(*self.fault_reactance_pu_range))
        t_fault_s = float(np.round(rng.uniform(*self.fault_time_s_range) / report_interval_s) * report_interval_s)
        cycles = int(rng.integers(self.clearing_cycles_range[0], self.clearing_cycles_range[1] + 1))
        choice = float(rng.random())
        t_clear_s = t_fault_s + cycles / case.f_hz
        if self.clear_on_report_grid:  # the first report at or after the clearing time
            t_clear_s = float(np.ceil(t_clear_s / report_interval_s - 1e-9) * report_interval_s)
        events: list = [BusFault(bus, t_fault_s, 0.0 if bolted else 1j * x_fault), FaultClear(t_clear_s)]
        kind = "bolted" if bolted else f"x={x_fault:.3f} pu"
        name = f"fault at bus {bus} ({kind}) at {t_fault_s:.3f} s, {cycles} cycles"
        if self.trip_line:
            candidates = tripable_branches(case, bus)
            if candidates:
                from_bus, to_bus, circuit = candidates[int(choice * len(candidates))]
                events.append(LineTrip(from_bus, to_bus, t_clear_s, circuit))
                name += f", line {from_bus}-{to_bus} tripped"
        return Scenario(tuple(events), name=name), load_scale


#: `tripable_branches` of each case seen, by bus (a case's topology does not change; every
#: draw of a sampler asks the same case about one bus, and each answer costs island searches).
_TRIPABLE: weakref.WeakKeyDictionary[Case, dict[int, list[tuple[int, int, int]]]] = weakref.WeakKeyDictionary()


def tripable_branches(case: Case, bus: int) -> list[tuple[int, int, int]]:
    """``(from, to, circuit)`` of in-service branches at ``bus`` whose loss keeps one island."""
    by_bus = _TRIPABLE.setdefault(case, {})
    if int(bus) not in by_bus:
        by_bus[int(bus)] = _tripable_branches(case, int(bus))
    return list(by_bus[int(bus)])


def _tripable_branches(case: Case, bus: int) -> list[tuple[int, int, int]]:
    br = case.branches
    out = []
    seen: dict[tuple[int, int], int] = {}
    for row in np.flatnonzero(br.in_service):
        f, t = int(br.from_bus[row]), int(br.to_bus[row])
        key = (min(f, t), max(f, t))
        circuit = seen.get(key, 0)
        seen[key] = circuit + 1
        if bus not in (f, t):
            continue
        mask = br.in_service.copy()
        mask[row] = False
        try:
            check_not_islanded(case, mask, "trip")
        except ScenarioError:
            continue
        out.append((f, t, circuit))
    return out


@dataclass(frozen=True)
class ModelError:
    """How far the truth's parameters are from the nominal ones an estimator is given.

    Per episode, drawn from the env's generator, each machine's H, x'_d and D and each bus's
    load (P and Q, hence its admittance) are scaled by ``1 + U(-rel, rel)`` in the *truth*;
    the `SystemModel` keeps the nominal values, as an operator's model is nominal while the
    plant is not. Every estimator, model-based or learned, meets the same mismatch.

    Default spreads: 10 % on H and x'_d (the accuracy of manufacturer and planning data for
    these), 25 % on D (the least known classical parameter: it lumps damper windings, the
    loads' frequency dependence and unmodelled controls), 5 % on each load (the error of a
    load forecast or a SCADA snapshot).
    """

    h_rel: float = 0.10
    xd_prime_rel: float = 0.10
    d_rel: float = 0.25
    load_rel: float = 0.05

    def __post_init__(self) -> None:
        for name in ("h_rel", "xd_prime_rel", "d_rel", "load_rel"):
            real(f"ModelError.{name}", getattr(self, name), ConfigError, low=0.0, high=1.0, high_open=True)

    def perturb(self, case: Case, rng: np.random.Generator) -> Case:
        """The truth's version of ``case`` (`psdse_gym.cases.perturb_parameters`)."""
        return perturb_parameters(
            case, rng, h_rel=self.h_rel, xd_prime_rel=self.xd_prime_rel, d_rel=self.d_rel, load_rel=self.load_rel
        )
