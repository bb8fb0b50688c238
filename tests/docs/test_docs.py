"""The documentation site: every page in the nav, every API target importable, every Python example runs.

Each ```python block of a page runs, in page order, in one namespace per page, in a fresh
working directory; a block preceded by an ``<!-- skip-test: reason -->`` line does not. The
estimator example also runs from the command line, as the page tells a reader to run it.
``mkdocs build --strict`` itself is a CI step (and the slow test below).
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import pytest
from script_helpers import load_script

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
BLOCK = re.compile(r"(?P<before>[^\n]*)\n```python\n(?P<code>.*?)\n```", re.DOTALL)
SKIP = "<!-- skip-test"
#: Pages whose examples need torch.
TORCH_PAGES = ("training.md",)
#: What gymnasium's check_env says when given a wrapper.
CHECK_ENV_WRAPPER_NOTE = r".*is different from the unwrapped version.*"


def python_blocks(page: Path) -> list[tuple[bool, str]]:
    """``(runs, code)`` of each ```python block of ``page``."""
    text = "\n" + page.read_text(encoding="utf-8")
    return [(not m["before"].startswith(SKIP), m["code"]) for m in BLOCK.finditer(text)]


def nav_pages(nav) -> list[str]:
    out = []
    for entry in nav:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        out.extend(nav_pages(value) if isinstance(value, list) else [value])
    return out


PAGES = sorted(p.name for p in DOCS.glob("*.md") if any(runs for runs, _ in python_blocks(p)))


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    listed = nav_pages(config["nav"])
    on_disk = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md"))
    assert sorted(listed) == on_disk


def test_every_api_target_imports():
    targets = [
        line.removeprefix("::: ").strip()
        for page in (DOCS / "api").glob("*.md")
        for line in page.read_text(encoding="utf-8").splitlines()
        if line.startswith("::: ")
    ]
    assert targets
    for target in targets:
        if ".learned" in target or target in ("psdse_harness.torch_data", "psdse_harness.training"):
            if importlib.util.find_spec("torch") is None:
                continue
        importlib.import_module(target)


@pytest.mark.parametrize("page", PAGES)
def test_the_examples_of_a_page_run(page, tmp_path, monkeypatch):
    if page in TORCH_PAGES:
        pytest.importorskip("torch")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": f"docs_{page.removesuffix('.md').replace('-', '_')}"}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=CHECK_ENV_WRAPPER_NOTE)  # the RL page checks a wrapper on purpose
        for runs, code in python_blocks(DOCS / page):
            if runs:
                exec(compile(code, f"docs/{page}", "exec"), namespace)  # noqa: S102  (the page's own example)


def test_the_estimator_example_runs_from_the_command_line(tmp_path, capsys):
    (code,) = [code for _, code in python_blocks(DOCS / "estimators.md") if code.startswith("# my_estimator.py")]
    (tmp_path / "my_estimator.py").write_text(code + "\n", encoding="utf-8")
    script = load_script("evaluate", "evaluate_script_for_docs")
    argv = ["--env", "psdse_gym/WSCC9-v1", "--estimators", "ekf", f"{tmp_path / 'my_estimator.py'}:Predictor",
            "--episodes", "2", "--env-kwargs", '{"episode_length_s": 0.5}', "--out-dir", str(tmp_path), "--name", "r"]
    assert script.main(argv) == 0
    assert "Predictor" in capsys.readouterr().out


def test_the_readme_shows_the_estimator_example_the_docs_test_runs():
    (block,) = [code for _, code in python_blocks(DOCS / "estimators.md") if code.startswith("# my_estimator.py")]
    readme = [code for _, code in python_blocks(ROOT / "README.md")]
    assert block in readme


@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path):
    mkdocs = shutil.which("mkdocs")
    if mkdocs is None:
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]')")
    done = subprocess.run([mkdocs, "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT,
                          capture_output=True, text=True, timeout=600, env={"NO_MKDOCS_2_WARNING": "1",
                                                                          "PATH": str(Path(mkdocs).parent)})
    assert done.returncode == 0, done.stderr[-4000:]
