"""Loading ``scripts/<name>.py`` as a module, as the tests of the command lines do."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str, module_name: str | None = None) -> ModuleType:
    """``scripts/<name>.py`` executed as module ``module_name`` (default ``<name>_script``).

    The module is registered in `sys.modules` before it runs: dataclasses defined in it look
    their module up there. Tests that load one script in two ways pass distinct module names.
    """
    module_name = module_name or f"{name}_script"
    spec = importlib.util.spec_from_file_location(module_name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


@contextmanager
def scripts_on_path() -> Iterator[None]:
    """``scripts/`` first on `sys.path`, as ``python scripts/<name>.py`` has it, for a script
    that imports its sibling package (``benchmarks``)."""
    sys.path.insert(0, str(SCRIPTS))
    try:
        yield
    finally:
        sys.path.remove(str(SCRIPTS))
