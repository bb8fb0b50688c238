"""`PMUConfig`: where the PMUs are, what they report, how often, and how badly.

Defaults follow the paper (Bhusal & Gautam 2020): a PMU at every bus reporting the bus
voltage magnitude and angle, plus the terminal P and Q of every generator, 60 reports/s,
Gaussian noise with sigma = 1e-2 on every channel (pu for magnitudes and powers, rad for
angles). `PMUConfig.from_tve` derives the sigmas from an IEEE C37.118.1 total-vector-error
budget instead. `FrequencyChannels` adds each PMU's frequency and ROCOF (the detailed envs).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal, Union

import numpy as np

from psdse_gym.errors import MeasurementError
from psdse_gym.validation import bus_number, choice, describe, known_names, real

#: Channel kinds, in the order they appear in the measurement vector.
CHANNEL_KINDS = ("p_gen", "q_gen", "vm", "va", "i_mag", "i_ang")
#: Kinds whose residuals are angles (wrapped to (-pi, pi]).
ANGLE_KINDS = ("va", "i_ang")
#: Each PMU's frequency deviation from nominal (Hz) and its rate of change (Hz/s): after the
#: `CHANNEL_KINDS` blocks, where `FrequencyChannels` asks for them (the detailed envs only).
FREQUENCY_KINDS = ("freq", "rocof")
#: Reporting rates allowed by IEEE C37.118.1 for 50/60 Hz systems that we support, and 2000: not
#: a PMU rate, but the 0.5 ms step at which the seed paper's code "measured" (its setting is
#: reproduced by ``scripts/reproduce_paper.py --settings paper-code``).
ALLOWED_RATES_HZ = (10, 25, 30, 50, 60, 100, 120, 2000)
#: The paper's default: generator P, Q and every bus voltage phasor.
DEFAULT_CHANNELS = ("p_gen", "q_gen", "vm", "va")

Placement = Union[Literal["all", "generators"], tuple[int, ...]]
NoiseDistribution = Literal["gaussian", "laplace", "student_t"]


@dataclass(frozen=True)
class NoiseStd:
    """Measurement noise standard deviation per channel kind (physical units)."""

    p_gen_pu: float = 1e-2
    q_gen_pu: float = 1e-2
    vm_pu: float = 1e-2
    va_rad: float = 1e-2
    i_mag_pu: float = 1e-2
    i_ang_rad: float = 1e-2

    def __post_init__(self) -> None:
        # Types only: the value of a sigma is checked by PMUConfig for the kinds it reports.
        for name in _NOISE_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise MeasurementError(f"NoiseStd.{name} must be a number, got {describe(value)}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> NoiseStd:
        """A `NoiseStd` from a dict of its fields; `MeasurementError` names an unknown one."""
        _check_keys("NoiseStd", values, _NOISE_FIELDS)
        return cls(**values)

    def of(self, kind: str) -> float:
        """Sigma of channel kind ``kind`` (one of `CHANNEL_KINDS`)."""
        return {
            "p_gen": self.p_gen_pu, "q_gen": self.q_gen_pu, "vm": self.vm_pu,
            "va": self.va_rad, "i_mag": self.i_mag_pu, "i_ang": self.i_ang_rad,
        }[kind]


@dataclass(frozen=True)
class PMUConfig:
    """PMU placement, channels, reporting rate and data-quality model.

    Parameters
    ----------
    placement
        ``"all"`` (a PMU at every bus, default), ``"generators"`` (generator terminal buses
        only) or a tuple of bus numbers.
    channels
        Channel kinds to report, a subset of `CHANNEL_KINDS`: ``p_gen``/``q_gen`` are the
        terminal P and Q of each generator whose bus has a PMU; ``vm``/``va`` the voltage
        phasor at each PMU bus; ``i_mag``/``i_ang`` the current phasor leaving each PMU bus
        on each of its branches.
    rate_hz
        Reports per second, one of `ALLOWED_RATES_HZ`.
    noise_std
        Per-kind noise sigma.
    noise_distribution
        ``"gaussian"``, ``"laplace"`` or ``"student_t"`` (heavy tails, scaled to the same sigma).
    student_t_dof
        Degrees of freedom for ``"student_t"`` (> 2 so the variance exists).
    dropout_prob
        Long-run share of reports lost per channel.
    dropout_burst_reports
        None for independent losses; else the mean length of a loss burst in reports. Losses
        then follow a two-state (Gilbert) Markov chain per channel whose stationary loss
        share is ``dropout_prob`` and whose mean down-time is this many reports.
    bad_data_prob
        Probability that a delivered value is a gross error.
    bad_data_sigmas
        Size of a gross error in multiples of the channel sigma (sign random).
    """

    placement: Placement = "all"
    channels: tuple[str, ...] = DEFAULT_CHANNELS
    rate_hz: int = 60
    noise_std: NoiseStd = field(default_factory=NoiseStd)
    noise_distribution: NoiseDistribution = "gaussian"
    student_t_dof: float = 3.0
    dropout_prob: float = 0.0
    dropout_burst_reports: float | None = None
    bad_data_prob: float = 0.0
    bad_data_sigmas: float = 20.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "placement", _placement(self.placement))
        object.__setattr__(self, "channels", _channels(self.channels))
        rate = self.rate_hz
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)) or (
            rate not in ALLOWED_RATES_HZ
        ):
            raise MeasurementError(f"rate_hz must be one of {ALLOWED_RATES_HZ} reports/s, got {describe(rate)}")
        object.__setattr__(self, "rate_hz", int(rate))
        noise = self.noise_std
        if isinstance(noise, dict):
            noise = NoiseStd.from_dict(noise)
        elif not isinstance(noise, NoiseStd):
            raise MeasurementError(
                f"noise_std must be a NoiseStd or a dict of its fields ({', '.join(_NOISE_FIELDS)}), "
                f"got {describe(noise)}"
            )
        object.__setattr__(self, "noise_std", noise)
        for kind in self.channels:
            real(f"noise sigma of {kind} ({_NOISE_FIELDS[CHANNEL_KINDS.index(kind)]})", noise.of(kind),
                 MeasurementError, low=0.0, low_open=True)
        choice("noise_distribution", self.noise_distribution, ("gaussian", "laplace", "student_t"), MeasurementError)
        # Finite values only: an infinite dof or gross-error size gives NaN noise (inf * 0).
        dof = real("student_t_dof", self.student_t_dof, MeasurementError, low=2.0, low_open=True)
        object.__setattr__(self, "student_t_dof", dof)
        for name in ("dropout_prob", "bad_data_prob"):
            p = real(name, getattr(self, name), MeasurementError, low=0.0, high=1.0, high_open=True)
            object.__setattr__(self, name, p)
        burst = self.dropout_burst_reports
        if burst is not None:
            burst = real("dropout_burst_reports (mean loss burst, reports)", burst, MeasurementError, low=1.0)
            object.__setattr__(self, "dropout_burst_reports", burst)
            if self.dropout_prob > burst * (1.0 - self.dropout_prob):
                raise MeasurementError(
                    f"dropout_prob {self.dropout_prob} needs bursts of at least "
                    f"{self.dropout_prob / (1 - self.dropout_prob):.3g} reports, got {burst}"
                )
        sigmas = real("bad_data_sigmas", self.bad_data_sigmas, MeasurementError, low=0.0, low_open=True)
        object.__setattr__(self, "bad_data_sigmas", sigmas)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> PMUConfig:
        """A `PMUConfig` from a dict of its fields (``noise_std`` may be a dict too), as JSON gives it.

        Raises
        ------
        MeasurementError
            Not a dict, or an unknown field (the message lists the fields), or a bad value.
        """
        if not isinstance(values, Mapping):
            raise MeasurementError(f"a PMU configuration must be a dict of PMUConfig fields, got {describe(values)}")
        _check_keys("PMUConfig", values, _PMU_FIELDS)
        return cls(**values)

    @property
    def report_interval_s(self) -> float:
        return 1.0 / self.rate_hz

    @classmethod
    def from_tve(cls, tve: float = 0.01, **kwargs: object) -> PMUConfig:
        """Sigmas from a total-vector-error budget (IEEE C37.118.1: 1 % TVE in steady state).

        The budget is read as a 3-sigma bound on the phasor error split evenly between
        magnitude and angle: ``sigma_mag = tve/3`` (pu, at nominal 1 pu), ``sigma_ang =
        tve/3`` (rad, since a small angle error e gives a TVE of e). P and Q come from V and
        I phasors each with that error, so ``sigma_P = sigma_Q = sqrt(2) tve/3`` pu of 1 pu.
        """
        real("tve", tve, MeasurementError, low=0.0, high=1.0, low_open=True, high_open=True)
        s = tve / 3.0
        noise = NoiseStd(p_gen_pu=np.sqrt(2) * s, q_gen_pu=np.sqrt(2) * s, vm_pu=s, va_rad=s, i_mag_pu=s, i_ang_rad=s)
        return cls(noise_std=noise, **kwargs)  # type: ignore[arg-type]

    def with_(self, **changes: object) -> PMUConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)


@dataclass(frozen=True)
class FrequencyChannels:
    """Each PMU bus's frequency and ROCOF channels, as a PMU computes them from its voltage phasor.

    The frequency channel is the bus voltage angle's rate of change, ``(1 / 2 pi) d theta / dt``
    (Hz, the deviation from nominal), the ROCOF channel its derivative (Hz/s): what a PMU's
    frequency and ROCOF estimate (IEEE C37.118.1-2011, 4.2: the derivatives of the phasor's
    angle). The truth's values are the exact derivatives along the plant's motion at the
    report's instant, between the network's switchings (at a switching a real PMU's estimate
    spikes over its window; these channels hold the post-switching value); the estimator's h
    computes them from its own model the same way.

    Attributes
    ----------
    freq_sigma_hz, rocof_sigma_hz_s
        Noise standard deviations. Defaults: IEEE C37.118.1-2011's limits under a frequency
        ramp (the dynamic test nearest to an electromechanical swing), FE 0.01 Hz and RFE
        0.1 Hz/s, read as 3-sigma bounds as `PMUConfig.from_tve` reads the TVE.
    rocof
        Report the ROCOF channels too (default True); False: the frequency channels only.
    """

    freq_sigma_hz: float = 0.01 / 3.0
    rocof_sigma_hz_s: float = 0.1 / 3.0
    rocof: bool = True

    def __post_init__(self) -> None:
        for name in ("freq_sigma_hz", "rocof_sigma_hz_s"):
            real(f"FrequencyChannels.{name}", getattr(self, name), MeasurementError, low=0.0, low_open=True)
        if not isinstance(self.rocof, (bool, np.bool_)):
            raise MeasurementError(f"FrequencyChannels.rocof must be True or False, got {describe(self.rocof)}")

    @property
    def kinds(self) -> tuple[str, ...]:
        """The channel kinds reported, in order (`FREQUENCY_KINDS`)."""
        return FREQUENCY_KINDS if self.rocof else FREQUENCY_KINDS[:1]

    def sigma(self, kind: str) -> float:
        return {"freq": self.freq_sigma_hz, "rocof": self.rocof_sigma_hz_s}[kind]

    @classmethod
    def parse(cls, value: Any) -> FrequencyChannels | None:
        """``value`` as a `FrequencyChannels` or None: True gives the defaults, a dict its fields,
        False or None no frequency channels; `MeasurementError` names anything else."""
        if value is None or value is False:
            return None
        if value is True:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            _check_keys("FrequencyChannels", value, tuple(f.name for f in fields(cls)))
            return cls(**value)
        raise MeasurementError(
            f"frequency must be a FrequencyChannels, a dict of its fields, True/False or None, got {describe(value)}"
        )


_NOISE_FIELDS = tuple(f.name for f in fields(NoiseStd))
_PMU_FIELDS = tuple(f.name for f in fields(PMUConfig))


def _check_keys(what: str, given: Mapping[str, Any], known: tuple[str, ...]) -> None:
    known_names(given, known, MeasurementError, f"{what} field", "the fields are")


def _placement(placement: Any) -> Placement:
    """``"all"``, ``"generators"`` or a non-empty tuple of distinct bus numbers (ints)."""
    if isinstance(placement, str):
        if placement not in ("all", "generators"):
            raise MeasurementError(
                f"placement must be 'all', 'generators' or a tuple of bus numbers, got {placement!r}"
            )
        return placement  # type: ignore[return-value]
    if isinstance(placement, np.ndarray) and placement.ndim == 1:
        placement = placement.tolist()
    if not isinstance(placement, (tuple, list)):
        raise MeasurementError(
            f"placement must be 'all', 'generators' or a tuple of bus numbers, got {describe(placement)}"
        )
    buses = tuple(bus_number(f"placement entry {k}", b, MeasurementError) for k, b in enumerate(placement))
    if not buses:
        raise MeasurementError("placement lists no bus")
    if len(set(buses)) != len(buses):
        raise MeasurementError(f"placement lists a bus twice: {buses}")
    return buses


def _channels(channels: Any) -> tuple[str, ...]:
    """The channel kinds, a non-empty subset of `CHANNEL_KINDS`, in `CHANNEL_KINDS` order."""
    if isinstance(channels, str):
        # tuple("vm") would be ('v', 'm'): a lone string is a mistake for a one-kind tuple.
        raise MeasurementError(
            f"channels must be a tuple of channel kinds, e.g. ({channels!r},), not the string {channels!r}; "
            f"kinds are {CHANNEL_KINDS}"
        )
    if not isinstance(channels, (tuple, list)):
        raise MeasurementError(
            f"channels must be a tuple of channel kinds from {CHANNEL_KINDS}, got {describe(channels)}"
        )
    unknown = [c for c in channels if not isinstance(c, str) or c not in CHANNEL_KINDS]
    if unknown or not channels:
        raise MeasurementError(f"unknown channel kinds {unknown}; choose from {CHANNEL_KINDS}")
    return tuple(c for c in CHANNEL_KINDS if c in channels)
