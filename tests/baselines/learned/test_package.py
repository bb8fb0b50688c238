"""Tests of the `baselines.learned` package boundary: torch stays where it belongs.

torch is imported only under ``baselines/learned`` (and by scripts): importing
`psdse_gym`, `baselines`, `psdse_harness.evaluate` or `psdse_harness.datasets` must not pull it
in; the harness resolves ``"gru"`` and ``"kalmannet"`` lazily.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


#: Imported one after the other in one fresh interpreter, torch checked after each: the first
#: that pulls torch in is the one named (the ones before it did not).
TORCH_FREE_MODULES = (
    "psdse_gym", "psdse_gym.wrappers", "baselines", "baselines.learned", "psdse_harness.progress",
    "psdse_harness.datasets", "psdse_harness.estimators", "psdse_harness.evaluate",
)


def test_importing_does_not_import_torch():
    code = (
        "import importlib, sys\n"
        f"for name in {TORCH_FREE_MODULES!r}:\n"
        "    importlib.import_module(name)\n"
        "    if 'torch' in sys.modules:\n"
        "        sys.exit(f'importing {name} imported torch')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_the_harness_knows_the_learned_estimators():
    from psdse_harness.estimators import ESTIMATORS

    assert ESTIMATORS["gru"][0] == "baselines.learned.gru:GRUEstimator"
    assert ESTIMATORS["kalmannet"][0] == "baselines.learned.kalmannet:KalmanNetEstimator"


def test_lazy_names_resolve():
    pytest.importorskip("torch")
    import baselines.learned as learned
    from baselines.learned.kalmannet import KalmanNetEstimator

    assert learned.KalmanNetEstimator is KalmanNetEstimator
    with pytest.raises(AttributeError, match="no attribute"):
        learned.LSTMEstimator  # noqa: B018
