"""The layer contract of pyproject.toml ([tool.importlinter]) holds: a back edge between layers fails CI; and so
does a finding of ruff ([tool.ruff]) anywhere in the repository's Python."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.integration
def test_import_contracts_hold():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe, "import-linter is a dev dependency (pip install -e .[dev])"
    out = subprocess.run([exe, "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


@pytest.mark.integration
def test_ruff_is_clean():
    exe = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert exe, "ruff is a dev dependency (pip install -e .[dev])"
    out = subprocess.run([exe, "check", "--no-cache", "--output-format", "concise", "."], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def in_function_imports_without_a_reason(root: Path = ROOT / "rma3c_ray") -> list[str]:
    """docs/architecture.md: an import inside a function defers a slow library and says so in a comment (on its
    line, or on the line above its group of import lines). ``cli.py`` defers every command's module by design."""
    import ast
    import re

    bad = []
    for f in sorted(root.rglob("*.py")):
        if f.name == "cli.py":
            continue
        src = f.read_text()
        lines = src.split("\n")
        for fn in ast.walk(ast.parse(src)):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    k = node.lineno - 1
                    while k > 0 and re.match(r"\s*(from \S+ )?import ", lines[k - 1]):
                        k -= 1
                    said = any("#" in line for line in lines[k:node.end_lineno]) or lines[k - 1].strip().startswith("#")
                    if not said:
                        bad.append(f"{f.relative_to(root.parent)}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    return sorted(set(bad))


@pytest.mark.unit
def test_in_function_imports_say_why(tmp_path):
    assert in_function_imports_without_a_reason() == []
    # the check itself: it finds an import without a comment, and accepts one with a comment on either line
    pkg = tmp_path / "rma3c_ray"
    pkg.mkdir()
    (pkg / "m.py").write_text("def f():\n    import json\n    return json\n\n\ndef g():\n    # deferred: slow\n"
                              "    import json\n    import os\n    return json, os\n\n\n"
                              "def h():\n    import json  # deferred: slow\n    return json\n")
    assert in_function_imports_without_a_reason(pkg) == ["rma3c_ray/m.py:2: import json"]


@pytest.mark.integration
def test_a_test_without_exactly_one_tier_is_refused(tmp_path):
    """tests/conftest.py refuses a collection where a test has no tier marker or two, so ``-m unit`` (the quick
    loop) and CI's full run select what they say."""
    shutil.copy(ROOT / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_x.py").write_text("import pytest\n\n\ndef test_none():\n    pass\n\n\n"
                                        "@pytest.mark.unit\n@pytest.mark.learning\ndef test_two():\n    pass\n\n\n"
                                        "@pytest.mark.unit\ndef test_one():\n    pass\n")
    ini = tmp_path / "pytest.ini"
    ini.write_text("[pytest]\nmarkers =\n    unit: u\n    integration: i\n    learning: l\n")
    run = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                          "-c", str(ini), str(tmp_path)], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode != 0
    assert "2 test(s) without exactly one tier marker" in run.stdout + run.stderr
    assert "test_none (none)" in run.stdout + run.stderr and "test_two (learning, unit)" in run.stdout + run.stderr


@pytest.mark.unit
def test_no_code_cites_files_outside_the_repository():
    """GUIDE.md and the paper's folder lie outside the repository: a reader of the code does not have them."""
    hits = [f"{f.relative_to(ROOT)}:{i}" for f in sorted([*ROOT.glob("rma3c_ray/**/*.py"), *ROOT.glob("tests/**/*.py")])
            for i, line in enumerate(f.read_text().splitlines(), 1)
            if "GUIDE" in line and f.name != "test_architecture.py"]
    assert hits == []


@pytest.mark.unit
def test_package_data_globs_match_files():
    """A wheel ships only what [tool.setuptools.package-data] matches: a moved data file (the demo's sweep)
    must not fall out of it silently."""
    import tomllib

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package, globs in data.items():
        for pattern in globs:
            assert list((ROOT / package.replace(".", "/")).glob(pattern)), f"{package}: {pattern} matches nothing"
