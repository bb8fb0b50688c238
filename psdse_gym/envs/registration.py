"""Registered environment ids (importing `psdse_gym` registers them).

=================================  ===========  ===============================================
id                                 case         episodes
=================================  ===========  ===============================================
psdse_gym/WSCC9-v1                 wscc9        random fault-and-trip, 5 s
psdse_gym/IEEE14-v1                ieee14       random fault-and-trip, 5 s
psdse_gym/NewEngland39-v1          ieee39       random fault-and-trip, 5 s
psdse_gym/IEEE118-v1               ieee118      random fault-and-trip, 5 s (54 machines)
psdse_gym/Case300-v1               case300      random fault-and-trip, 5 s (69 machines);
                                                PMUs at generator terminals
psdse_gym/ACTIVSg2000-v1           activsg2000  random fault-and-trip, 5 s (432 machines);
                                                PMUs at generator terminals
psdse_gym/WSCC9-Paper-v1           wscc9        the paper's: bolted fault at bus 8 at 1 s, line
                                                8-9 tripped 2 cycles later; 10 s
psdse_gym/NewEngland39-Paper-v1    ieee39       the paper's: fault at bus 4 at 1 s, line 4-14
                                                tripped 2 cycles later; 10 s
=================================  ===========  ===============================================

The small systems and IEEE118-v1 use the paper's PMU set (every bus voltage phasor plus
generator P and Q, sigma 1e-2, 60 reports/s) unless overridden with ``pmu=``. The two big
grids have PMUs at the generator terminal buses only (``PMUConfig(placement="generators")``:
the voltage phasor there and each unit's P and Q; 276 channels on case300 instead of 738 with
every bus, 1 648 on ACTIVSg2000 instead of 4 864). A PMU at every one of 2000 buses is
unrealistic, and it would make the benchmark about the measurement dimension rather than the
machines; terminal PMUs still observe every rotor angle. Faults may hit any bus
(a fault far from every machine is a realistic, mild episode); the sampler only trips a
branch whose loss keeps one island, and redraws episodes that lose synchronism (the engine
stops such a run at the report where the loss is seen, so a rejection costs part of a
simulation, not a whole one). The benchmark suite's task variants
(``psdse_gym/<System>-<Task>-v1``, see `psdse_gym.envs.tasks`) are registered too.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import register, registry

from psdse_gym.dynamics.events import Scenario
from psdse_gym.envs.tasks import DETAILED_SYSTEMS, DETAILED_TASK_NAMES, SYSTEMS, TASKS, detailed_task_kwargs
from psdse_gym.measurements.config import PMUConfig

ENTRY_POINT = "psdse_gym.envs.dse_env:DSEEnv"
VECTOR_ENTRY_POINT = "psdse_gym.envs.vector_env:DSEVectorEnv"
DETAILED_ENTRY_POINT = "psdse_gym.envs.detailed.env:DetailedDSEEnv"
DETAILED_VECTOR_ENTRY_POINT = "psdse_gym.envs.detailed.env:DetailedDSEVectorEnv"

ENV_IDS: dict[str, dict] = {
    "psdse_gym/WSCC9-v1": {"case": "wscc9"},
    "psdse_gym/IEEE14-v1": {"case": "ieee14"},
    "psdse_gym/NewEngland39-v1": {"case": "ieee39"},
    "psdse_gym/IEEE118-v1": {"case": "ieee118"},
    "psdse_gym/Case300-v1": {"case": "case300", "pmu": PMUConfig(placement="generators")},
    "psdse_gym/ACTIVSg2000-v1": {"case": "activsg2000", "pmu": PMUConfig(placement="generators")},
    "psdse_gym/WSCC9-Paper-v1": {"case": "wscc9", "scenario": Scenario.paper_wscc9(), "episode_length_s": 10.0},
    "psdse_gym/NewEngland39-Paper-v1": {
        "case": "ieee39",
        "scenario": Scenario.paper_ieee39(),
        "episode_length_s": 10.0,
    },
}


TASK_IDS: dict[str, dict] = {
    task.env_id(system): {"case": case, **task.kwargs} for system, case in SYSTEMS.items() for task in TASKS.values()
}

#: The detailed-dynamics tasks (`DetailedDSEEnv`), ``psdse_gym/<System>-<Task>-v1`` for `DETAILED_SYSTEMS`.
DETAILED_TASK_IDS: dict[str, dict] = {
    TASKS[name].env_id(system): {"case": case, **detailed_task_kwargs(TASKS[name])}
    for system, case in DETAILED_SYSTEMS.items()
    for name in DETAILED_TASK_NAMES
}


def register_envs() -> None:
    """Register every id in `ENV_IDS`, `TASK_IDS` and `DETAILED_TASK_IDS` (idempotent)."""
    entries = {
        **{env_id: (kwargs, ENTRY_POINT, VECTOR_ENTRY_POINT) for env_id, kwargs in {**ENV_IDS, **TASK_IDS}.items()},
        **{env_id: (kwargs, DETAILED_ENTRY_POINT, DETAILED_VECTOR_ENTRY_POINT)
           for env_id, kwargs in DETAILED_TASK_IDS.items()},
    }
    for env_id, (kwargs, entry, vector_entry) in entries.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, vector_entry_point=vector_entry, kwargs=dict(kwargs))


def is_detailed(env_id: str) -> bool:
    """Whether ``env_id`` is registered as a detailed-dynamics env (`DetailedDSEEnv`)."""
    spec = registry.get(env_id)
    return spec is not None and spec.entry_point == DETAILED_ENTRY_POINT


# ---------------------------------------------------------------------- env identity
#: Spec keys of a vector env that are not env arguments.
NON_ENV_KWARGS = frozenset({"num_envs", "vectorization_mode", "render_mode", "max_episode_steps"})


def canonical_kwargs(kwargs: Mapping[str, Any]) -> dict[str, str]:
    """``{name: repr(value)}`` sorted by name: the env arguments' types (numbers, strings,
    frozen dataclasses) have deterministic reprs, so equal arguments give equal dicts. A whole
    float reads as the int it equals (``2.0`` and ``2`` make the same env: ``'2'``)."""
    return {k: _canonical_value(kwargs[k]) for k in sorted(kwargs)}


def _canonical_value(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return repr(int(value))
    return repr(value)


#: Arguments of the detailed envs whose default makes the same env as leaving them out (the
#: classical envs take neither), with the values that are that default: canonical env kwargs
#: leave them out there, so an env made with ``estimator_model="exact"`` (as the detailed board
#: names every column's model) is the configuration of one made without it.
DEFAULT_ENV_ARGUMENTS = {"estimator_model": ("exact",), "frequency": (None, False)}


def canonical_env_kwargs(env_kwargs: Mapping[str, Any]) -> dict[str, str]:
    """`canonical_kwargs` of env arguments, without the vector-env-only keys (`NON_ENV_KWARGS`)
    and the arguments at their default (`DEFAULT_ENV_ARGUMENTS`)."""
    return canonical_kwargs({
        k: v for k, v in env_kwargs.items()
        if k not in NON_ENV_KWARGS and not _is_default_argument(k, v)
    })


def _is_default_argument(name: str, value: Any) -> bool:
    """Whether ``value`` is `DEFAULT_ENV_ARGUMENTS`'s default of ``name`` (same type: ``0`` is not ``False``)."""
    return any(type(value) is type(d) and value == d for d in DEFAULT_ENV_ARGUMENTS.get(name, ()))


def env_identity(env: Any) -> tuple[str | None, dict[str, str]]:
    """``(env id, canonical kwargs)`` of a Gymnasium env or vector env (from its spec).

    The kwargs are the registered ones plus any given to ``gym.make`` / ``gym.make_vec``.
    An env built without the registry has no spec: ``(None, {})``.
    """
    spec = getattr(env, "spec", None) or getattr(getattr(env, "unwrapped", None), "spec", None)
    if spec is None:
        return None, {}
    return spec.id, canonical_env_kwargs(spec.kwargs or {})


def registered_kwargs(env_id: str) -> dict[str, Any]:
    """The kwargs an id is registered with (what ``gym.make(env_id)`` passes)."""
    return dict(gym.spec(env_id).kwargs or {})
