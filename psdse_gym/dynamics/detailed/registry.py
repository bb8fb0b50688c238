"""The table of detailed models: PSS/E model name -> `Component` class, one line per model.

Adding a model means adding its module and one line here.
"""

from __future__ import annotations

from collections.abc import Sequence

from psdse_gym.dynamics.detailed.component import Component
from psdse_gym.dynamics.detailed.exciters.exdc2 import EXDC2
from psdse_gym.dynamics.detailed.exciters.exst1 import EXST1
from psdse_gym.dynamics.detailed.exciters.ieeex1 import IEEEX1
from psdse_gym.dynamics.detailed.exciters.sexs import SEXS
from psdse_gym.dynamics.detailed.governors.ieeeg1 import IEEEG1
from psdse_gym.dynamics.detailed.governors.tgov1 import TGOV1
from psdse_gym.dynamics.detailed.inputs import EFDIN, PMIN
from psdse_gym.dynamics.detailed.machines.gencls import GENCLS
from psdse_gym.dynamics.detailed.machines.genrou import GENROU
from psdse_gym.dynamics.detailed.machines.gensal import GENSAL
from psdse_gym.dynamics.detailed.machines.twoaxis import TWOAXIS
from psdse_gym.dynamics.detailed.stabilizers.ieeest import IEEEST
from psdse_gym.errors import CaseError

MODELS: dict[str, type[Component]] = {
    GENCLS.name: GENCLS,
    GENROU.name: GENROU,
    GENSAL.name: GENSAL,
    TWOAXIS.name: TWOAXIS,
    SEXS.name: SEXS,
    IEEEX1.name: IEEEX1,
    EXDC2.name: EXDC2,
    EXST1.name: EXST1,
    TGOV1.name: TGOV1,
    IEEEG1.name: IEEEG1,
    IEEEST.name: IEEEST,
    EFDIN.name: EFDIN,  # estimator models' unknown inputs, not PSS/E models
    PMIN.name: PMIN,
}


def model_class(name: str, source: str = "") -> type[Component]:
    """The class of model ``name``; `CaseError` naming ``source`` and the known models otherwise."""
    try:
        return MODELS[name.upper()]
    except KeyError:
        where = f"{source}: " if source else ""
        raise CaseError(f"{where}unknown dynamic model {name!r}; known models are {sorted(MODELS)}") from None


def models_of_kind(kind: str) -> Sequence[str]:
    """Names of the registered models of one kind (``"machine"``, ``"exciter"``, ...)."""
    return sorted(name for name, cls in MODELS.items() if cls.kind == kind)
