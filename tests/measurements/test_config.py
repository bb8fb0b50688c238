"""Tests of `psdse_gym.measurements.config`: PMUConfig validation and the TVE budget."""

from __future__ import annotations

import numpy as np
import pytest

from psdse_gym.errors import MeasurementError
from psdse_gym.measurements import ALLOWED_RATES_HZ, DEFAULT_CHANNELS, NoiseStd, PMUConfig

#: Derived sigmas are exact arithmetic.
EXACT_RTOL = 1e-15


def test_defaults_are_the_papers():
    config = PMUConfig()
    assert config.placement == "all"
    assert config.channels == DEFAULT_CHANNELS == ("p_gen", "q_gen", "vm", "va")
    assert config.rate_hz == 60
    assert config.report_interval_s == 1.0 / 60.0
    for kind in ("p_gen", "q_gen", "vm", "va", "i_mag", "i_ang"):
        assert config.noise_std.of(kind) == 1e-2
    assert config.dropout_prob == 0.0 and config.bad_data_prob == 0.0


def test_from_tve_splits_the_budget():
    tve = 0.01
    config = PMUConfig.from_tve(tve, rate_hz=30)
    s = tve / 3.0
    np.testing.assert_allclose(
        [config.noise_std.of(k) for k in ("vm", "va", "i_mag", "i_ang", "p_gen", "q_gen")],
        [s, s, s, s, np.sqrt(2) * s, np.sqrt(2) * s],
        rtol=EXACT_RTOL,
    )
    assert config.rate_hz == 30


@pytest.mark.parametrize("rate", ALLOWED_RATES_HZ)
def test_allowed_rates(rate):
    assert PMUConfig(rate_hz=rate).report_interval_s == 1.0 / rate


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"rate_hz": 45}, r"rate_hz must be one of .*60.* got 45"),
        ({"placement": "some"}, "placement must be"),
        ({"placement": ()}, "no bus"),
        ({"placement": (1, 2, 1)}, "twice"),
        ({"channels": ("vm", "frequency")}, "frequency"),
        ({"channels": ()}, "unknown channel kinds"),
        ({"noise_std": NoiseStd(vm_pu=0.0)}, "sigma of vm"),
        ({"noise_std": NoiseStd(va_rad=np.nan)}, "sigma of va"),
        ({"noise_distribution": "cauchy"}, "cauchy"),
        ({"noise_distribution": "student_t", "student_t_dof": 2.0}, "student_t_dof"),
        ({"dropout_prob": 1.0}, "dropout_prob"),
        ({"bad_data_prob": -0.1}, "bad_data_prob"),
        ({"dropout_prob": 0.1, "dropout_burst_reports": 0.5}, "dropout_burst_reports"),
        ({"dropout_prob": 0.8, "dropout_burst_reports": 2.0}, "bursts of at least"),
        ({"bad_data_sigmas": 0.0}, "bad_data_sigmas"),
    ],
)
def test_bad_config_names_the_problem(changes, match):
    with pytest.raises(MeasurementError, match=match):
        PMUConfig(**changes)


@pytest.mark.parametrize("tve", [0.0, 1.0, -0.01])
def test_from_tve_rejects_a_budget_outside_0_1(tve):
    with pytest.raises(MeasurementError, match="tve"):
        PMUConfig.from_tve(tve)


def test_placement_list_is_normalized_to_a_tuple_of_ints():
    config = PMUConfig(placement=[np.int64(3), 1])
    assert config.placement == (3, 1)
    assert all(type(b) is int for b in config.placement)


def test_unused_channel_sigma_is_not_checked():
    # A zero sigma for a kind that is not reported is not an error.
    assert PMUConfig(noise_std=NoiseStd(i_mag_pu=0.0)).channels == DEFAULT_CHANNELS


def test_with_returns_a_validated_copy():
    config = PMUConfig()
    assert config.with_(rate_hz=120).rate_hz == 120
    assert config.rate_hz == 60
    with pytest.raises(MeasurementError, match="45"):
        config.with_(rate_hz=45)
