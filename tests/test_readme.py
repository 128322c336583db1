"""The README's two commands stay true: CI runs the README's test command."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEST_CMD = "bash .ci/setup && .venv/bin/python -m pytest -q"


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert TEST_CMD in readme
    ci = [line.strip() for line in (ROOT / ".ci/run").read_text().splitlines()]
    assert TEST_CMD in ci


def test_readme_main_job_uses_the_console_script():
    readme = (ROOT / "README.md").read_text()
    assert "bash .ci/setup && .venv/bin/rma3c-ray " in readme
