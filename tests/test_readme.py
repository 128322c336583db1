"""The README's two commands stay true: CI runs the README's test command."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEST_CMD = "bash .ci/setup && .venv/bin/python -m pytest -q"


@pytest.mark.unit
def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert TEST_CMD in readme
    ci = [line.strip() for line in (ROOT / ".ci/run").read_text().splitlines()]
    assert TEST_CMD in ci


@pytest.mark.unit
def test_readme_main_job_uses_the_console_script():
    readme = (ROOT / "README.md").read_text()
    assert "bash .ci/setup && .venv/bin/rma3c-ray " in readme


@pytest.mark.integration
def test_readme_result_tables_are_the_committed_scripts_output():
    """The result tables (docs/results/README.md, the index of studies) are printed by scripts from the committed
    reports (no figure typed in by hand): each line a script prints is in that file."""
    import os
    import subprocess
    import sys

    readme = (ROOT / "docs" / "results" / "README.md").read_text()
    for script in ("docs/results/robust/readme_table.py", "docs/results/authors/paper_table.py"):
        r = subprocess.run([sys.executable, script], cwd=ROOT, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert r.returncode == 0, r.stderr[-2000:]
        lines = [line for line in r.stdout.splitlines() if line.strip()]
        assert len(lines) >= 4
        missing = [line for line in lines if line not in readme]
        assert not missing, (script, missing[:2])


@pytest.mark.unit
def test_the_settings_table_is_made_from_the_declarations(capsys):
    """docs/settings.md is `rma3c-ray settings --markdown`, made from each algorithm's settings dataclass: a
    setting declared (or changed) without regenerating the file fails here. An unknown algorithm is one line."""
    from rma3c_ray.cli import main

    assert main(["settings", "--markdown"]) == 0
    made = capsys.readouterr().out
    regenerate = "regenerate it: rma3c-ray settings --markdown > docs/settings.md"
    assert (ROOT / "docs" / "settings.md").read_text() == made, regenerate
    for name in ("gda_steps", "clean_anchor", "adv_eps", "vf_clip_param", "gamma"):
        assert f"| `{name}` |" in made
    assert main(["settings", "zz"]) == 2
    err = capsys.readouterr().err
    assert "unknown algorithm 'zz'" in err and err.count("\n") == 1
