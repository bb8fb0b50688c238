"""Configuration of the baseline tests (helpers live in `filter_helpers`).

This directory is named like the package it tests. pytest puts ``tests/`` on ``sys.path``
(for the top-level conftest), where ``tests/baselines`` would be found as a namespace
package *before* the editable install's finder supplies the real ``baselines``. Putting the
repository root first makes ``import baselines`` the package. (``pythonpath = ["."]`` in the
pytest configuration would do the same for every test directory.)
"""

from __future__ import annotations

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[2])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
