"""Fixed-step integration on a uniform time grid with exact stops at events, for any batched system.

`EventGridIntegrator` advances all B episodes of a system on one grid ``t_k = t_0 + k dt``.
No step straddles an event: an episode with an event inside ``(t_k, t_k + dt)`` takes a
partial step to the event, switches stage and finishes the step, so the output grid stays
uniform and every episode's trajectory is that of an integrator that stopped at its events.
The common step (no event anywhere) is one vectorized step over the whole batch.

The system needs ``x0 (B, N)``, ``t_switch_s (B, S-1)`` (the stage switch times, inf where
none), ``batch_size`` and ``stage_at(t_s) -> (B,)``; the subclass gives the one-step
function (an ``Advance``, to `EventGridIntegrator._steps`) and what it caches per stage
(`_switch_stages`). `rk4` is the classical Runge-Kutta step both integrators take. The classical swing
system (`psdse_gym.dynamics.integrators.RK4Integrator`) and the detailed one
(`psdse_gym.dynamics.detailed.integrate.DetailedIntegrator`) both step this way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.system import EVENT_TIME_TOL_S
from psdse_gym.errors import SimulationError

#: ``advance(x, h, rows, stage) -> x_new``: one step of length ``h`` (scalar, or ``(R, 1)``)
#: from ``x``; ``rows=None`` is the whole batch in the stages in force, otherwise ``x`` holds the
#: rows ``rows (R,)`` of the batch and ``stage (R,)`` their stages.
Advance = Callable[[NDArray, Any, "NDArray[np.int64] | None", "NDArray[np.int64] | None"], NDArray]


def rk4(f: Callable[[NDArray], NDArray], x: NDArray, h: float | NDArray) -> NDArray[np.float64]:
    """One classical RK4 step of ``dx/dt = f(x)``, ``x (B, N)``, ``h`` scalar or ``(B, 1)``."""
    k1 = f(x)
    k2 = f(x + (0.5 * h) * k1)
    k3 = f(x + (0.5 * h) * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def steps_with_interval_nodes(
    step: Callable[[NDArray], NDArray], x: NDArray, n_steps: int
) -> tuple[NDArray, NDArray, NDArray]:
    """``n_steps`` applications of ``step`` from ``x``, and the states at the interval's start,
    middle and end, ``(x_0, x_mid, x_T)`` (the nodes of Simpson's rule; the last is the result).

    ``x_mid`` is the state after ``n_steps / 2`` steps; for an odd count, the mean of the two
    states around the middle. The interval-averaged Jacobians (`simpson_average`) are taken there.
    """
    x_start = x_mid = x
    for k in range(n_steps):
        if 2 * k == n_steps:
            x_mid = x
        x_next = step(x)
        if 2 * k + 1 == n_steps:
            x_mid = 0.5 * (x + x_next)
        x = x_next
    return x_start, x_mid, x


def simpson_average(a_start: NDArray, a_mid: NDArray, a_end: NDArray) -> NDArray:
    """Simpson's rule for the mean of a quantity over an interval from its values at the three nodes."""
    return (a_start + 4.0 * a_mid + a_end) / 6.0


def next_switch_time(t_switch_s: NDArray[np.float64], stage: NDArray[np.int64]) -> NDArray[np.float64]:
    """Time of the next stage change after ``stage`` for each episode (inf if none).

    ``t_switch_s (B, S-1)``, ``stage (B,)``; returns ``(B,)`` in s.
    """
    padded = np.concatenate([t_switch_s, np.full((len(stage), 1), np.inf)], axis=1)
    return padded[np.arange(len(stage)), stage]


class EventGridIntegrator:
    """Stateful stepping of a batched system on a uniform grid; see the module docstring.

    Parameters
    ----------
    system
        The batch to integrate.
    dt_s
        Grid step, s.
    x, t_s
        Initial state ``(B, N)`` (default ``system.x0``) and time (default 0).
    """

    def __init__(self, system: Any, dt_s: float, x: NDArray | None = None, t_s: float = 0.0):
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise SimulationError(f"dt_s must be positive and finite, got {dt_s!r}")
        self.system = system
        self.dt_s = float(dt_s)
        self.t0_s = float(t_s)
        self.steps_taken = 0
        self.x = np.array(system.x0 if x is None else x, dtype=float, copy=True)
        self._set_stage(system.stage_at(self.t_s))

    def _set_stage(self, stage: NDArray[np.int64]) -> None:
        """Enter ``stage (B,)`` and note each episode's next switch and the earliest of them."""
        self._stage = stage
        self._t_event_s = next_switch_time(self.system.t_switch_s, stage)
        self._t_event_min_s = float(self._t_event_s.min(initial=np.inf))

    @property
    def t_s(self) -> float:
        """Current time (grid time, no accumulated round-off)."""
        return self.t0_s + self.steps_taken * self.dt_s

    @property
    def stage(self) -> NDArray[np.int64]:
        """Stage in force at the current time, ``(B,)``."""
        return self._stage

    def _switch_stages(self, changed: NDArray[np.int64], stage: NDArray[np.int64]) -> None:
        """Refresh what the subclass caches per stage for episodes ``changed``, now in ``stage[changed]``."""

    def _steps(
        self, n_steps: int, advance: Advance, advance_plain: Callable[[NDArray, int], NDArray] | None = None
    ) -> NDArray[np.float64]:
        """Advance ``n_steps`` grid steps with ``advance``; return the new state ``(B, N)``.

        ``advance_plain(x, k)``, if given, takes ``k`` whole-batch steps of ``dt`` at once (the
        same numbers as ``k`` calls of ``advance(x, dt, None, None)``): it runs the steps up to
        the next event of any episode, or to ``n_steps``, in one call.
        """
        sys = self.system
        remaining = n_steps
        while remaining > 0:
            t = self.t_s
            t_next = t + self.dt_s
            if self._t_event_min_s >= t_next - EVENT_TIME_TOL_S:  # no episode has an event inside
                if advance_plain is not None:
                    k = self._steps_before(self._t_event_min_s, remaining)
                    self.x = advance_plain(self.x, k)
                else:
                    k = 1
                    self.x = advance(self.x, self.dt_s, None, None)
            else:
                k = 1
                self._step_across_events(t, t_next, self._t_event_s < t_next - EVENT_TIME_TOL_S, advance)
            self.steps_taken += k
            remaining -= k
            if self.t_s + EVENT_TIME_TOL_S >= self._t_event_min_s:  # some episode may have switched
                stage = sys.stage_at(self.t_s)
                changed = np.flatnonzero(stage != self._stage)
                if changed.size:
                    self._switch_stages(changed, stage)
                    self._set_stage(stage)
        return self.x

    def _steps_before(self, t_event_s: float, most: int) -> int:
        """How many whole-batch steps from now, one to ``most``, to take before the next stage
        check: step ``k + 1`` joins them if it starts and ends clear of ``t_event_s`` (the
        earliest switch of any episode) by more than `EVENT_TIME_TOL_S`."""
        k = 1
        while k < most and self.t0_s + (self.steps_taken + k + 1) * self.dt_s < t_event_s - EVENT_TIME_TOL_S:
            k += 1
        return k

    def _step_across_events(self, t: float, t_next: float, inside: NDArray[np.bool_], advance: Advance) -> None:
        sys = self.system
        idx = np.flatnonzero(inside)
        x_start = self.x[idx]
        # The whole batch takes the plain step (cheaper than gathering the episodes without an
        # event: rows are independent, so theirs are the same numbers); the few with an event
        # inside the step are then redone from their start, in sub-steps that stop at each event.
        self.x = advance(self.x, self.dt_s, None, None)
        self.x[idx] = x_start
        t_here = np.full(idx.size, t)
        stage = self._stage[idx].copy()
        while idx.size:
            t_stop = np.minimum(next_switch_time(sys.t_switch_s[idx], stage), t_next)
            self.x[idx] = advance(self.x[idx], (t_stop - t_here)[:, None], idx, stage)
            t_here = t_stop
            stage = np.sum(sys.t_switch_s[idx] <= t_here[:, None] + EVENT_TIME_TOL_S, axis=1)
            going = t_here < t_next - EVENT_TIME_TOL_S
            idx, t_here, stage = idx[going], t_here[going], stage[going]
