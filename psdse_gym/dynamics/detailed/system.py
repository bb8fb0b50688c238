"""Assembly of the detailed system: machines and their controls from dynamic records, the state layout, f(x).

Units and blocks
----------------
Every in-service generator is one machine with exactly one machine record (GENCLS, GENROU,
GENSAL, TWOAXIS), matched by ``(bus, unit_id)``; an exciter, governor and stabilizer record each
attach to one machine. The units of one model form a *block*: its parameters are arrays
``(U,)`` and its states the contiguous slice ``x[:, offset : offset + U k]``, state-major
(unit u's state j at ``offset + j U + u``, so that each state of all units is one contiguous
row). Machines are held internally sorted by model (so every machine block is a contiguous
range of machines); `StateLayout` maps everything back to the generator order.

The same code serves the truth and an estimator's model: build the system from other records
(e.g. `TWOAXIS.records_from`) or change a block's parameters (`DetailedSystem.with_params`).

State layout (`StateLayout`)
----------------------------
The blocks in order: machine models (in registry order), then stabilizers, exciters,
governors. ``layout.names[i]`` is ``"<MODEL>@<bus>:<id>.<state>"`` (e.g.
``"GENROU@1:1.e_q1_pu"``), units as each model's docstring gives them (angles rad, speeds pu,
voltages and fluxes pu on the machine base). ``layout.machine_states(g)`` lists the indices of
generator g's states (its machine's and its controls'), ``layout.angle_index`` /
``layout.speed_index`` the rotor angle and speed of each machine in generator order.

One derivative evaluation (`DetailedSystem.derivative`)
-------------------------------------------------------
machine sources -> network (terminal V, I) -> machine outputs -> stabilizer, exciter, governor
outputs, each with its own derivative -> the machines' derivatives; a loop over blocks only (model types),
every block batched over episodes and units. Without an exciter a machine's E_fd, without a
governor its P_m, stays at its initial value; without a stabilizer ``v_s = 0``. After an
integration step the models with non-windup limits project their states back inside them
(`DetailedSystem.project`).

Initialization: the power flow fixes each machine's terminal V and S; the machine's
`initialize` fixes its states, E_fd and P_m exactly; then stabilizers, exciters and governors
initialize from those signals (fixing ``v_ref_pu``, ``p_ref_pu``).

Why one long module: the state layout, the attachment of controls to machines and f(x) are one
contract (the layout's offsets are what f slices by); split, each half would be unreadable alone.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.dynamics.detailed.component import KINDS, Component, unit_label
from psdse_gym.dynamics.detailed.loads import ZIPShares, impedance_share_admittance, zip_load_set
from psdse_gym.dynamics.detailed.network import (
    PortNetwork,
    build_port_network,
    machine_currents,
    port_voltages,
    stator_admittances,
    terminal_voltages_linear,
)
from psdse_gym.dynamics.detailed.registry import MODELS, model_class
from psdse_gym.dynamics.events import Scenario
from psdse_gym.dynamics.stages import PHASES, stage_configs
from psdse_gym.dynamics.system import EVENT_TIME_TOL_S
from psdse_gym.errors import CaseError, ScenarioError
from psdse_gym.grid.powerflow import PowerFlowResult, solve_power_flow
from psdse_gym.grid.reduction import NetworkConfig

logger = logging.getLogger(__name__)

#: `build_detailed_system` warns when some |dx/dt| at the initial state exceeds this (per s).
INIT_RESIDUAL_WARN = 1e-8

#: Time step (s) of `DetailedSystem.state_rates`'s central difference for d2x/dt2: small against
#: the fastest time constant kept (about 10 ms), large enough that rounding stays near 1e-11 of f.
RATE_STEP_S = 1e-5

#: The kinds of state (`StateLayout.kinds`): every machine model's first two states are its rotor
#: angle and speed, its others ``"machine"``; a control's states are of its kind.
STATE_KINDS = ("angle", "speed", "machine", "stabilizer", "exciter", "governor")


@dataclass(frozen=True, eq=False)
class Block:
    """The units of one model.

    Attributes
    ----------
    model
        The `Component` class.
    params
        Its parameters, fields ``(U,)``.
    machine
        Internal machine index of each unit, ``(U,)``.
    offset
        Start of the block's states in the state vector.
    refs
        References and fixed outputs from initialization, each ``(U,)``.
    labels
        ``"<MODEL>@<bus>:<id>"`` per unit.
    """

    model: type[Component]
    params: object
    machine: NDArray[np.int64]
    offset: int
    refs: Mapping[str, NDArray[np.float64]]
    labels: tuple[str, ...]
    # Derived once (the derivative reads them several times per evaluation).
    n_units: int = field(init=False)
    n_states: int = field(init=False)
    kind: str = field(init=False)
    _k: int = field(init=False, repr=False)
    _span: slice = field(init=False, repr=False)
    _machines: slice | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k = self.model.n_states()
        u = len(self.machine)
        contiguous = u > 0 and np.array_equal(self.machine, np.arange(self.machine[0], self.machine[0] + u))
        for name, value in (
            ("n_units", u), ("n_states", u * k), ("kind", self.model.kind), ("_k", k),
            ("_span", slice(self.offset, self.offset + u * k)),
            ("_machines", slice(int(self.machine[0]), int(self.machine[0]) + u) if contiguous else None),
        ):
            object.__setattr__(self, name, value)

    def states(self, x: NDArray) -> NDArray:
        """The block's states ``(B, U, k)`` (a view) of ``x (B, N)``.

        The block is stored state-major (``offset + j U + u``), so ``states(x)[..., j]`` is
        contiguous over the units: the models' elementwise arithmetic runs on contiguous rows.
        """
        return x[:, self._span].reshape(x.shape[0], self._k, self.n_units).transpose(0, 2, 1)

    def write(self, out: NDArray, dx: NDArray) -> None:
        """Store a block derivative ``dx (B, U, k)`` into its place in ``out (B, N)``."""
        view = out[:, self._span].reshape(out.shape[0], self._k, self.n_units)
        view[...] = dx.transpose(0, 2, 1)

    def machine_range(self) -> slice:
        """The machines of a machine block, a contiguous range."""
        if self._machines is None:
            raise ValueError(f"the {self.model.name} block's machines are not a contiguous range")
        return self._machines


@dataclass(frozen=True, eq=False)
class StateLayout:
    """Names and positions of the state vector (see the module docstring).

    Attributes
    ----------
    names
        ``(N,)`` state names ``"<MODEL>@<bus>:<id>.<state>"``.
    owner
        ``(N,)`` generator row (case order) each state belongs to.
    angle_index, speed_index
        Index of each in-service machine's rotor angle / speed, ``(n,)`` in generator order.
    kinds
        ``(N,)`` the kind of each state, one of `STATE_KINDS`: ``"angle"``, ``"speed"``, ``"machine"``
        (a machine's other states: EMFs and fluxes), ``"stabilizer"``, ``"exciter"``, ``"governor"``.
    """

    names: tuple[str, ...]
    owner: NDArray[np.int64]
    angle_index: NDArray[np.int64]
    speed_index: NDArray[np.int64]
    kinds: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of the state called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no state {name!r}; states look like {self.names[0]!r}") from None

    def machine_states(self, generator_row: int) -> NDArray[np.int64]:
        """Indices of the states of one generator (its machine and its controls)."""
        return np.flatnonzero(self.owner == generator_row)

    def shared_keys(self) -> tuple[str, ...]:
        """``"<kind>|<bus>:<id>.<state>"`` per state: the name without the model, what two models of
        one unit share (a GENROU's and a TWOAXIS's ``e_q1_pu``; the same exciter's states), with the
        kind (an exciter's and a governor's lead-lag states are both ``x_ll_pu``)."""
        return tuple(f"{kind}|{name.split('@', 1)[1]}" for kind, name in zip(self.kinds, self.names))


@dataclass(frozen=True, eq=False)
class DetailedSystem:
    """A batch of B scenarios of one case with detailed dynamics, ready to integrate.

    Attributes
    ----------
    blocks
        Model blocks in layout order.
    layout
        The state layout.
    network
        The port network with every episode's stages.
    mbase_ratio
        ``MBASE / S_base`` per internal machine, ``(n,)`` (machine-base currents are system-base
        currents divided by it).
    machine_order
        Generator-order position of each internal machine, ``(n,)``.
    generator_rows
        Case generator row of each internal machine, ``(n,)``.
    efd0, pm0
        Initial field voltage and mechanical power per internal machine, ``(n,)``, machine base.
    h_s
        Inertia per internal machine on the system base (centre-of-inertia weights), ``(n,)``.
    x0
        Initial state ``(B, N)``.
    t_switch_s, phase
        Stage switch times ``(B, S-1)`` (``inf`` pads) and phases ``(B, S)`` as in `SwingSystem`.
    omega_s_rad_s
        Synchronous speed.
    """

    blocks: tuple[Block, ...]
    layout: StateLayout
    network: PortNetwork
    mbase_ratio: NDArray[np.float64]
    machine_order: NDArray[np.int64]
    generator_rows: NDArray[np.int64]
    efd0: NDArray[np.float64]
    pm0: NDArray[np.float64]
    h_s: NDArray[np.float64]
    x0: NDArray[np.float64]
    t_switch_s: NDArray[np.float64]
    phase: NDArray[np.int64]
    omega_s_rad_s: float
    _alpha_machine: tuple[NDArray, NDArray] = field(init=False, repr=False)
    _generator_order: NDArray[np.int64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # alpha / (MBASE / S_base): machine-base current per volt of E - V, real and imaginary parts.
        a = self.network.alpha / self.mbase_ratio
        object.__setattr__(self, "_alpha_machine", (a.real.copy(), a.imag.copy()))
        # Internal machine of each generator-order position.
        object.__setattr__(self, "_generator_order", np.argsort(self.machine_order))

    @property
    def batch_size(self) -> int:
        return self.x0.shape[0]


    @property
    def n_machines(self) -> int:
        return len(self.machine_order)

    @property
    def n_stages(self) -> int:
        return self.phase.shape[1]

    def stage_at(self, t_s: float) -> NDArray[np.int64]:
        """Stage in force at ``t_s`` (right-continuous, `EVENT_TIME_TOL_S`), ``(B,)``."""
        return np.sum(self.t_switch_s <= t_s + EVENT_TIME_TOL_S, axis=1)

    def stages_at(self, times_s: NDArray) -> NDArray[np.int64]:
        """`stage_at` for every time of ``times_s (T,)``, ``(B, T)``."""
        t = np.asarray(times_s, dtype=float)
        return np.sum(self.t_switch_s[:, None, :] <= t[None, :, None] + EVENT_TIME_TOL_S, axis=2)

    def with_params(self, model: str, change) -> DetailedSystem:
        """The same system with ``change(params)`` as the parameters of model ``model``'s block.

        E.g. another parameter set for an estimator's model, or a model's alternative forms.
        """
        if not any(b.model.name == model for b in self.blocks):
            raise KeyError(f"no {model} block; blocks are {[b.model.name for b in self.blocks]}")
        blocks = tuple(
            dataclasses.replace(b, params=change(b.params)) if b.model.name == model else b for b in self.blocks
        )
        return dataclasses.replace(self, blocks=blocks)

    def take(self, index: NDArray[np.int64]) -> DetailedSystem:
        """The sub-batch ``index`` of episodes."""
        return DetailedSystem(
            blocks=self.blocks, layout=self.layout, network=self.network.take(index), mbase_ratio=self.mbase_ratio,
            machine_order=self.machine_order, generator_rows=self.generator_rows, efd0=self.efd0, pm0=self.pm0,
            h_s=self.h_s, x0=self.x0[index], t_switch_s=self.t_switch_s[index], phase=self.phase[index],
            omega_s_rad_s=self.omega_s_rad_s,
        )

    # ------------------------------------------------------------------ physics
    def _machine_dq(self, x: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(delta, e_d, e_q, omega)`` per internal machine, ``(B, n)`` each: the rotor angle and
        speed states and the source `source_dq` of each machine's states in ``x``."""
        parts: list[list[NDArray]] = [[], [], [], []]
        for block in self.blocks:
            if block.kind != "machine":
                continue
            xb = block.states(x)
            e_d, e_q = block.model.source_dq(block.params, xb, block.refs)
            for part, value in zip(parts, (xb[..., 0], e_d, e_q, xb[..., 1])):
                part.append(value)
        delta, e_d, e_q, omega = (np.concatenate(p, axis=1) for p in parts)
        return delta, e_d, e_q, omega

    def _sources(self, x: NDArray) -> tuple[NDArray, ...]:
        """``(e_re, e_im, sin delta, cos delta, omega)`` per internal machine, ``(B, n)`` each."""
        delta, e_d, e_q, omega = self._machine_dq(x)
        s, c = np.sin(delta), np.cos(delta)
        return (*_rotated(e_d, e_q, s, c), s, c, omega)

    def source_motion(self, x: NDArray, x_dot: NDArray, x_ddot: NDArray | None = None) -> tuple[NDArray, ...]:
        """The sources E of `source_phasors` and their time derivatives along the motion ``x_dot``
        (and ``x_ddot``): ``(E_re, E_im, dE_re/dt, dE_im/dt[, d2E_re/dt2, d2E_im/dt2])``, ``(B, n)``
        each, generator order.

        ``E = u exp(j (delta - pi/2))`` with ``u = e_d + j e_q`` affine in the machine's states
        (every machine's `source_dq` is), so ``du/dt`` is the linear part of `source_dq` applied
        to ``x_dot``, and ``dE/dt = (du/dt) r + j (d delta/dt) E``, ``d2E/dt2 = (d2u/dt2) r +
        2 j (d delta/dt)(du/dt) r + (j d2delta/dt2 - (d delta/dt)^2) E`` with ``r = exp(j (delta
        - pi/2))``. Real arithmetic only, so a complex step passes through (as `source_phasors`).
        """
        delta, e_d, e_q, _ = self._machine_dq(x)
        _, base_d, base_q, _ = self._machine_dq(np.zeros_like(x))  # the affine sources' constant part

        def rate(v: NDArray) -> tuple[NDArray, NDArray, NDArray]:  # d delta/dt and du/dt along v
            d_rate, v_d, v_q, _ = self._machine_dq(v)
            return d_rate, v_d - base_d, v_q - base_q

        s, c = np.sin(delta), np.cos(delta)
        e_re, e_im = _rotated(e_d, e_q, s, c)
        delta_dot, ed_dot, eq_dot = rate(x_dot)
        u_re, u_im = _rotated(ed_dot, eq_dot, s, c)
        out = [e_re, e_im, u_re - delta_dot * e_im, u_im + delta_dot * e_re]
        if x_ddot is not None:
            delta_ddot, ed_ddot, eq_ddot = rate(x_ddot)
            a_re, a_im = _rotated(ed_ddot, eq_ddot, s, c)
            w2 = delta_dot**2
            out += [a_re - 2.0 * delta_dot * u_im - delta_ddot * e_im - w2 * e_re,
                    a_im + 2.0 * delta_dot * u_re + delta_ddot * e_re - w2 * e_im]
        order = self._generator_order
        return tuple(v[:, order] for v in out)

    def state_rates(
        self, x: NDArray, factors: tuple[NDArray, NDArray], p_mech_offset_pu: NDArray | None = None,
        second: bool = False,
    ) -> tuple[NDArray, NDArray | None]:
        """``(dx/dt, d2x/dt2)`` at ``x (B, N)``; the second only with ``second`` (else None).

        ``d2x/dt2 = (df/dx) dx/dt`` is the central difference of the derivative along the motion,
        ``(f(x + eps dx/dt) - f(x - eps dx/dt)) / (2 eps)`` with ``eps`` = `RATE_STEP_S`: the
        states eps seconds ahead and behind on the tangent (an error of order eps^2 times the
        third derivative). A central difference, not a complex step, so that a complex step
        (the measurement Jacobian) still passes through it.
        """
        x_dot = self.derivative(x, factors, p_mech_offset_pu)
        if not second:
            return x_dot, None
        step = RATE_STEP_S * x_dot
        ahead = self.derivative(x + step, factors, p_mech_offset_pu)
        behind = self.derivative(x - step, factors, p_mech_offset_pu)
        return x_dot, (ahead - behind) / (2.0 * RATE_STEP_S)

    def source_phasors(self, x: NDArray) -> tuple[NDArray, NDArray]:
        """Real and imaginary parts of each machine's source ``E = (e_d + j e_q) exp(j (delta - pi/2))``
        in the network frame (system base voltage), ``(B, n)`` each, in generator order.

        What the network sees of the machines: the terminal voltages and every bus voltage are
        linear in E (with constant-impedance loads and no saliency), so the measurement
        function reads it (`psdse_gym.dynamics.detailed.measurement`). Two real arrays, not one
        complex one, so that a complex-step derivative passes through.
        """
        e_re, e_im, *_ = self._sources(x)
        order = self._generator_order
        return e_re[:, order], e_im[:, order]

    def signals(self, x: NDArray, factors: tuple[NDArray, NDArray]) -> dict[str, NDArray]:
        """Every shared signal per internal machine, ``(B, n)`` each, at states ``x (B, N)``.

        ``factors`` are the episodes' stage factors (`PortNetwork.stage_factors`). Holds the
        machine-frame signals too, and ``v_re_pu``, ``v_im_pu`` (terminal voltage, network frame).
        """
        e_re, e_im, s, c, omega = self._sources(x)
        net = self.network
        if net.linear:
            n = self.n_machines
            v2 = terminal_voltages_linear(net, np.concatenate([e_re, e_im], axis=1), *factors)
            v_re, v_im = v2[:, :n], v2[:, n:]
            # I = alpha (E - V), to the machine base
            d_re, d_im = e_re - v_re, e_im - v_im
            a_re, a_im = self._alpha_machine
            i_re, i_im = a_re * d_re - a_im * d_im, a_re * d_im + a_im * d_re
        else:
            e = e_re + 1j * e_im
            phase = -(c + 1j * s) ** 2  # exp(2 j (delta - pi/2))
            v_t = port_voltages(net, e, phase, *factors)[:, net.machine_port]
            current = machine_currents(net, e, v_t, phase) / self.mbase_ratio
            v_re, v_im = v_t.real, v_t.imag
            i_re, i_im = current.real, current.imag
        v_d, v_q = v_re * s - v_im * c, v_re * c + v_im * s
        i_d, i_q = i_re * s - i_im * c, i_re * c + i_im * s
        return {
            "omega_pu": omega, "v_t_pu": np.sqrt(v_re * v_re + v_im * v_im), "p_e_pu": v_d * i_d + v_q * i_q,
            "q_e_pu": v_q * i_d - v_d * i_q, "v_d_pu": v_d, "v_q_pu": v_q, "i_d_pu": i_d, "i_q_pu": i_q,
            "v_re_pu": v_re, "v_im_pu": v_im,
        }

    def all_signals(
        self, x: NDArray, factors: tuple[NDArray, NDArray], p_mech_offset_pu: NDArray | None = None,
        control_rates: dict[int, NDArray] | None = None,
    ) -> dict[str, NDArray]:
        """`signals` plus the machines' and controls' outputs (``i_fd_pu``, ``v_s_pu``, ``efd_pu``, ``pm_pu``).

        The evaluation order of the module docstring up to the derivatives; ``(B, n)`` each.
        ``p_mech_offset_pu`` ``(B, n)`` (internal machine order, machine base) is added to every
        machine's mechanical power after the governors: a disturbance of the prime movers.
        ``control_rates``: a dict to receive each control block's dx/dt ``(B, U, k)``, keyed by its
        position in `blocks`, evaluated with its output (`Component.output_and_derivative`).
        """
        sig = self.signals(x, factors)
        b = x.shape[0]
        n = self.n_machines
        i_fd = np.empty((b, n), dtype=x.dtype)  # x complex: a complex-step derivative (`derivative`)
        for block in self.blocks:
            if block.kind == "machine":
                out = block.model.output(block.params, block.states(x), _Slice(sig, block.machine_range()), block.refs)
                i_fd[:, block.machine_range()] = out["i_fd_pu"]
        sig["i_fd_pu"] = i_fd
        sig["efd_pu"] = np.broadcast_to(self.efd0, (b, n)).astype(x.dtype)
        sig["pm_pu"] = np.broadcast_to(self.pm0, (b, n)).astype(x.dtype)
        sig["v_s_pu"] = np.zeros((b, n), dtype=x.dtype)
        target = {"stabilizer": "v_s_pu", "exciter": "efd_pu", "governor": "pm_pu"}
        for kind in ("stabilizer", "exciter", "governor"):
            for j, block in enumerate(self.blocks):
                if block.kind != kind:
                    continue
                view = _Gather(sig, block.machine)
                if control_rates is None:
                    out = block.model.output(block.params, block.states(x), view, block.refs)
                else:
                    out, control_rates[j] = block.model.output_and_derivative(
                        block.params, block.states(x), view, block.refs
                    )
                sig[target[kind]][:, block.machine] = out[target[kind]]
        if p_mech_offset_pu is not None:
            sig["pm_pu"] = sig["pm_pu"] + p_mech_offset_pu
        return sig

    def _view(self, block: Block, sig: dict[str, NDArray]) -> Mapping[str, NDArray]:
        return _Slice(sig, block.machine_range()) if block.kind == "machine" else _Gather(sig, block.machine)

    def derivative(
        self, x: NDArray, factors: tuple[NDArray, NDArray], p_mech_offset_pu: NDArray | None = None
    ) -> NDArray[np.float64]:
        """dx/dt ``(B, N)`` at states ``x (B, N)`` with the episodes' stage factors.

        ``p_mech_offset_pu``: see `all_signals`. ``x`` may be complex (a complex-step
        derivative, ``x + i h e_k``): every operation on the way is then complex-analytic, so
        ``Im f(x + i h e_k) / h`` is column k of the Jacobian to rounding (the linear network
        only: the Newton solve of saliency and ZIP loads is not).
        """
        control_rates: dict[int, NDArray] = {}
        sig = self.all_signals(x, factors, p_mech_offset_pu, control_rates)
        out = np.empty_like(x)
        for j, block in enumerate(self.blocks):
            rate = control_rates.get(j)
            if rate is None:  # a machine: its derivative reads E_fd and P_m, known only now
                rate = block.model.derivative(block.params, block.states(x), self._view(block, sig), block.refs)
            block.write(out, rate)
        return out

    @property
    def projects(self) -> bool:
        """Whether some model brings its states back inside their limits after a step (`project`)."""
        return any(_defines_project(block.model) for block in self.blocks)

    def project(self, x: NDArray, factors: tuple[NDArray, NDArray]) -> NDArray[np.float64]:
        """``x (B, N)`` with every model's limited states brought back inside their limits.

        Each model that defines `Component.project` sees the network's signals at ``x`` (what
        the limits read, e.g. ``v_t_pu``); the others' states are unchanged. The integrator calls
        this after every step.
        """
        sig = self.signals(x, factors)
        out = x.copy()
        for block in self.blocks:
            if not _defines_project(block.model):
                continue
            projected = block.model.project(block.params, block.states(x), self._view(block, sig))
            block.write(out, projected)
        return out


def _rotated(a_d: NDArray, a_q: NDArray, s: NDArray, c: NDArray) -> tuple[NDArray, NDArray]:
    """Real and imaginary parts of ``(a_d + j a_q) exp(j (delta - pi/2))`` with ``s, c = sin, cos delta``:
    a machine-frame quantity in the network frame."""
    return a_d * s + a_q * c, a_q * s - a_d * c


def _defines_project(model: type[Component]) -> bool:
    return model.project.__func__ is not Component.project.__func__


class _Slice(Mapping):
    """Signals of a contiguous range of machines, sliced on access."""

    def __init__(self, signals: dict[str, NDArray], index: slice):
        self._signals, self._index = signals, index

    def __getitem__(self, key: str) -> NDArray:
        return self._signals[key][:, self._index]

    def __iter__(self):
        return iter(self._signals)

    def __len__(self) -> int:
        return len(self._signals)


class _Gather(_Slice):
    """Signals of some machines, gathered (and cached) on access."""

    def __init__(self, signals: dict[str, NDArray], index: NDArray[np.int64]):
        super().__init__(signals, index)
        self._cache: dict[str, NDArray] = {}

    def __getitem__(self, key: str) -> NDArray:
        if key not in self._cache:
            self._cache[key] = self._signals[key][:, self._index]
        return self._cache[key]


# ---------------------------------------------------------------------- assembly


def _unit_ids(case: Case) -> NDArray[np.str_]:
    ids = getattr(case.generators, "unit_id", None)
    if ids is None:
        return np.array(["1"] * len(case.generators))
    return np.asarray(ids, dtype=str)


def _attach(case: Case, records: Sequence) -> tuple[dict[int, object], dict[str, dict[int, object]]]:
    """Map records to generator rows: ``(machine record per row, {kind: {row: record}})``."""
    on = case.generators.in_service
    ids = _unit_ids(case)
    row_of: dict[tuple[int, str], int] = {}
    for row in np.flatnonzero(on):
        key = (int(case.generators.bus_id[row]), str(ids[row]).strip())
        if key in row_of:
            raise CaseError(
                f"case {case.name!r}: two in-service generators at bus {key[0]} share the id {key[1]!r}; "
                "dynamic records cannot tell them apart"
            )
        row_of[key] = int(row)
    off_rows = {
        (int(case.generators.bus_id[r]), str(ids[r]).strip()) for r in np.flatnonzero(~on)
    }
    machine: dict[int, object] = {}
    controls: dict[str, dict[int, object]] = {k: {} for k in KINDS if k != "machine"}
    for record in records:
        cls = model_class(record.model, record.source)
        key = (int(record.bus), str(record.unit_id).strip())
        if key not in row_of:
            if key in off_rows:
                continue  # the generator is out of service: so is its model
            raise CaseError(
                f"{unit_label(record)}: no generator at bus {key[0]} with id {key[1]!r} in case {case.name!r}"
            )
        row = row_of[key]
        table = machine if cls.kind == "machine" else controls[cls.kind]
        if row in table:
            raise CaseError(f"{unit_label(record)}: generator already has a {cls.kind} ({table[row].source})")
        table[row] = record
    missing = sorted(set(row_of.values()) - set(machine))
    if missing:
        r = missing[0]
        raise CaseError(
            f"case {case.name!r}: the generator at bus {case.generators.bus_id[r]} (id {ids[r]!r}) has no machine "
            f"record ({', '.join(m for m in MODELS if MODELS[m].kind == 'machine')})"
        )
    return machine, controls


def _label(record) -> str:
    return f"{record.model}@{record.bus}:{str(record.unit_id).strip()}"


def build_detailed_system(
    case: Case,
    scenarios: Sequence[Scenario],
    power_flow: PowerFlowResult | None = None,
    *,
    records: Sequence | None = None,
    loads: ZIPShares | None = None,
) -> DetailedSystem:
    """The `DetailedSystem` of ``scenarios`` (a batch) on ``case`` at one operating point.

    Parameters
    ----------
    case
        The network; its generators' MBASE, and ``machines.ra_pu`` (and, for GENCLS,
        ``machines.xd_prime_pu``), on the system base, give each machine's source impedance.
    scenarios
        One per episode.
    power_flow
        The operating point (solved if None).
    records
        Dynamic records (`DyrRecord`-like: ``model, bus, unit_id, values, source``); default
        ``case.dynamics``. An estimator passes its own (other models or parameters).
    loads
        ZIP shares of every load (default: constant impedance, ANDES's default in simulation).

    Raises
    ------
    CaseError
        A record for no generator, a generator without a machine record, bad parameters.
    SimulationError
        A limit violated at initialization (naming the unit), a singular network.
    """
    records = tuple(getattr(case, "dynamics", ()) if records is None else records)
    if not records:
        raise CaseError(f"case {case.name!r} has no dynamic records")
    if not scenarios:
        raise ScenarioError("build_detailed_system needs at least one scenario")
    power_flow = solve_power_flow(case) if power_flow is None else power_flow
    machine_rec, control_rec = _attach(case, records)
    base = case.base_mva
    gen = case.generators
    mbase = np.asarray(gen.mbase_mva, dtype=float)
    bad = np.flatnonzero((mbase <= 0) & gen.in_service)
    if bad.size:
        raise CaseError(f"case {case.name!r}: generator at bus {gen.bus_id[bad[0]]} has MBASE {mbase[bad[0]]} <= 0")

    # Internal machine order: by machine model (registry order), then generator row.
    model_rank = {name: k for k, name in enumerate(MODELS)}
    rows = sorted(machine_rec, key=lambda r: (model_rank[machine_rec[r].model.upper()], r))
    rows_arr = np.array(rows, dtype=np.int64)
    on_rows = np.flatnonzero(gen.in_service)
    generator_position = {int(r): k for k, r in enumerate(on_rows)}  # generator order among in-service
    machine_order = np.array([generator_position[r] for r in rows], dtype=np.int64)
    internal_of_row = {r: i for i, r in enumerate(rows)}
    ratio = mbase[rows_arr] / base
    bus_pos = case.bus_index(gen.bus_id[rows_arr])
    ra_m = case.machines.ra_pu[rows_arr] * ratio
    xs_m = case.machines.xd_prime_pu[rows_arr] * ratio

    # Known from the power flow, per internal machine (machine base).
    v = power_flow.v[bus_pos]
    known_machine = {
        "v_re_pu": v.real,
        "v_im_pu": v.imag,
        "p_e_pu": power_flow.pg_pu[rows_arr] / ratio,
        "q_e_pu": power_flow.qg_pu[rows_arr] / ratio,
        "v_t_pu": np.abs(v),
        "omega_pu": np.ones(len(rows)),
        "v_s_pu": np.zeros(len(rows)),
    }

    blocks: list[Block] = []
    x0_parts: list[NDArray] = []
    n = len(rows)
    efd0, pm0, i_fd0 = np.zeros(n), np.zeros(n), np.zeros(n)
    alpha, beta = np.zeros(n, dtype=complex), np.zeros(n, dtype=complex)
    offset = 0
    for name, cls in MODELS.items():
        if cls.kind != "machine":
            continue
        idx = np.array([i for i, r in enumerate(rows) if machine_rec[r].model.upper() == name], dtype=np.int64)
        if not idx.size:
            continue
        recs = [machine_rec[rows[i]] for i in idx]
        params = cls.params_from_dyr(recs, mbase[rows_arr[idx]], base, ra_pu=ra_m[idx], xs_pu=xs_m[idx], f_hz=case.f_hz)
        x0, fixed = cls.initialize(params, {k: val[idx] for k, val in known_machine.items()})
        efd0[idx], pm0[idx], i_fd0[idx] = fixed["efd_pu"], fixed["pm_pu"], fixed["i_fd_pu"]
        ra, xd2, xq2 = cls.stator_impedance(params)
        a, bt = stator_admittances(ra, xd2, xq2)
        alpha[idx], beta[idx] = a * ratio[idx], bt * ratio[idx]
        blocks.append(
            Block(
                cls, params, idx, offset, {k: np.asarray(v_) for k, v_ in fixed.items()}, tuple(_label(r) for r in recs)
            )
        )
        offset += blocks[-1].n_states
        x0_parts.append(np.asarray(x0, dtype=float).T.reshape(-1))  # state-major, as Block.states reads it

    known_all = dict(known_machine, efd_pu=efd0, pm_pu=pm0, i_fd_pu=i_fd0)
    for kind in ("stabilizer", "exciter", "governor"):
        for name, cls in MODELS.items():
            if cls.kind != kind:
                continue
            units = sorted(internal_of_row[r] for r, rec in control_rec[kind].items() if rec.model.upper() == name)
            if not units:
                continue
            idx = np.array(units, dtype=np.int64)
            recs = [control_rec[kind][rows[i]] for i in idx]
            params = cls.params_from_dyr(recs, mbase[rows_arr[idx]], base)
            x0, fixed = cls.initialize(params, {k: val[idx] for k, val in known_all.items()})
            block = Block(
                cls, params, idx, offset, {k: np.asarray(v_) for k, v_ in fixed.items()}, tuple(_label(r) for r in recs)
            )
            offset += block.n_states
            blocks.append(block)
            x0_parts.append(np.asarray(x0, dtype=float).T.reshape(-1))  # state-major, as Block.states reads it

    # The state vector and its layout.
    x0 = np.concatenate(x0_parts)
    names, owner, kinds = [], [], []
    for block in blocks:
        for j, state in enumerate(block.model.state_names):
            kind = ("angle", "speed")[j] if block.kind == "machine" and j < 2 else block.kind
            for u, label in enumerate(block.labels):
                names.append(f"{label}.{state}")
                owner.append(int(rows_arr[block.machine[u]]))
                kinds.append(kind)
    angle = np.empty(n, dtype=np.int64)
    speed = np.empty(n, dtype=np.int64)
    for block in blocks:
        if block.kind == "machine":
            start = block.offset + np.arange(block.n_units)
            angle[machine_order[block.machine]] = start
            speed[machine_order[block.machine]] = start + block.n_units
    layout = StateLayout(tuple(names), np.array(owner, dtype=np.int64), angle, speed, tuple(kinds))

    # Stages and the network.
    schedules = [stage_configs(case, s, power_flow) for s in scenarios]
    s_max = max(len(c) for _, c, _ in schedules)
    z_shift = None
    zip_set = None
    if loads is not None and not loads.constant_impedance:
        z_shift = impedance_share_admittance(case, power_flow.vm_pu, loads)
        zip_set = zip_load_set(case, power_flow.vm_pu, loads)
    configs: list[list[NetworkConfig]] = []
    t_switch = np.full((len(scenarios), s_max - 1), np.inf)
    phase = np.zeros((len(scenarios), s_max), dtype=np.int64)
    for bi, (times, cfgs, phases) in enumerate(schedules):
        cfgs = list(cfgs)
        if z_shift is not None:
            cfgs = [
                NetworkConfig(c.branch_in_service, c.load_admittance_pu - z_shift, c.fault_admittance_pu) for c in cfgs
            ]
        t_switch[bi, : len(times)] = times
        ph = [PHASES.index(p) for p in phases]
        phase[bi] = ph + [ph[-1]] * (s_max - len(ph))
        configs.append(cfgs + [cfgs[-1]] * (s_max - len(cfgs)))
    network = build_port_network(case, configs, bus_pos, alpha, beta, zip_set, power_flow.v)

    h_sys = np.zeros(n)
    for block in blocks:
        if block.kind == "machine":
            h_sys[block.machine] = block.model.h_s(block.params) * ratio[block.machine]
    system = DetailedSystem(
        blocks=tuple(blocks),
        layout=layout,
        network=network,
        mbase_ratio=ratio,
        machine_order=machine_order,
        generator_rows=rows_arr,
        efd0=efd0,
        pm0=pm0,
        h_s=h_sys,
        x0=np.broadcast_to(x0, (len(scenarios), len(x0))).copy(),
        t_switch_s=t_switch,
        phase=phase,
        omega_s_rad_s=case.omega_s_rad_s,
    )
    _check_equilibrium(system)
    return system


def _check_equilibrium(system: DetailedSystem) -> None:
    """Log a warning when the initial state is not an equilibrium of the pre-disturbance network."""
    first = system.take(np.array([0]))
    factors = first.network.stage_factors(np.zeros(1, dtype=np.int64))
    residual = first.derivative(first.x0, factors)[0]
    worst = int(np.argmax(np.abs(residual)))
    if abs(residual[worst]) > INIT_RESIDUAL_WARN:
        logger.warning(
            "initial state is not an equilibrium: d(%s)/dt = %.3g", system.layout.names[worst], residual[worst]
        )
