"""Ray's token authentication stays on for the clusters our commands start: a client with a wrong token is
refused. (Default bind addresses of the MLflow UI, the Optuna dashboard and the Ray dashboard of the cluster
scripts are checked in test_ui.py and test_cluster_scripts.py.)"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

PROBE = "import ray; ray.init(address={addr!r}); print('CONNECTED')"


@pytest.mark.integration
@pytest.mark.slow
def test_local_cluster_keeps_token_authentication():
    import ray

    from rma3c_ray.runs.ray_utils import init_ray

    assert not ray.is_initialized()
    init_ray(num_cpus=1)
    try:
        assert os.environ.get("RAY_AUTH_MODE") == "token"  # Ray 2.60's default; nothing of ours turns it off
        addr = ray.get_runtime_context().gcs_address
        # the probe is refused on every try (InvalidAuthToken, checked below); Ray's driver retries 20 times a
        # second apart before it gives up: 2 tries show the refusal without 18 s of sleeping
        env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": "0123456789abcdef" * 2,
               "RAY_NUM_REDIS_GET_RETRIES": "2"}
        r = subprocess.run([sys.executable, "-c", PROBE.format(addr=addr)], env=env, capture_output=True, text=True,
                           timeout=120)
        assert r.returncode != 0 and "CONNECTED" not in r.stdout
        assert "InvalidAuthToken" in r.stderr or "Unauthenticated" in r.stderr, r.stderr[-1000:]
    finally:
        ray.shutdown()


# Every way a file of ours could turn Ray's token authentication off. Ray 2.60 reads RAY_AUTH_MODE: any value but
# "token" (any case) is off, and unset, `ray start` turns it on only if a token file already exists. So: a value
# other than token given to it (VAR=x, export VAR="x", os.environ["VAR"] = x, {"VAR": x}, setdefault("VAR", x),
# dict(VAR=x), - {name: VAR, value: x}, a YAML env entry whose next line is value: x / valueFrom:), unsetting it
# (unset, env -u, del os.environ[...], os.environ.pop), and KubeRay's authOptions mode set to anything but token.
AUTH_VALUE = re.compile(r"""RAY_AUTH_MODE(?:["']?\]?\s*(?:=(?!=)|:)|["']\s*,|\s*,(?=\s*value:))\s*(?:value:\s*)?["']?"""
                        r"""([^\s"'},)\]#]*)""")
AUTH_YAML_ENTRY = re.compile(r"""name:\s*["']?RAY_AUTH_MODE["']?\s*\n\s*value(?:From)?:\s*["']?([^\s"'}#]*)""")
AUTH_UNSET = re.compile(r"""\bunset\s+(?:-v\s+)?(?:\w+\s+)*RAY_AUTH_MODE\b|\benv\s+(?:-\S+\s+)*-u\s*RAY_AUTH_MODE\b"""
                        r"""|\bdel\s+os\.environ\[\s*["']RAY_AUTH_MODE|environ\.pop\(\s*["']RAY_AUTH_MODE""")
KUBERAY_MODE = re.compile(r"""authOptions:\s*(?:\{[^}]*?\bmode:\s*["']?(\w*)"""  # {mode: x}, or a block:
                          r"""|(?:#.*)?\n(?:[ \t]+.*\n){0,6}?[ \t]+mode:\s*["']?(\w*))""")
SCANNED = (".py", ".sh", ".yaml", ".yml")


def auth_turned_off(text: str) -> list[int]:
    """The line numbers (1-based) of ``text`` that turn Ray's token authentication off."""
    hits = [m.start() for rx in (AUTH_VALUE, AUTH_YAML_ENTRY) for m in rx.finditer(text) if m[1].lower() != "token"]
    hits += [m.start() for m in AUTH_UNSET.finditer(text)]
    hits += [m.start() for m in KUBERAY_MODE.finditer(text) if (m[1] if m[1] is not None else m[2]).lower() != "token"]
    return sorted({text.count("\n", 0, i) + 1 for i in hits})


def our_files(root, names) -> list:
    """The files of ``names`` (paths relative to ``root``) the scan reads: Python, shell and YAML, and the CI
    scripts (``.ci/``, no suffix), everywhere but in tests/ (tests spell out the forms they refuse)."""
    from pathlib import Path

    code = [n for n in names if (n.endswith(SCANNED) or n.startswith(".ci/")) and not n.startswith("tests/")]
    files = [Path(root) / n for n in code]
    return [f for f in files if f.is_file()]


def scan(files) -> list[tuple]:
    """(path, line number, line) for every line of ``files`` that turns Ray's token authentication off."""
    out = []
    for f in files:
        text = f.read_text(errors="replace")
        lines = text.splitlines()
        out += [(f, n, lines[n - 1].strip()) for n in auth_turned_off(text)]
    return out


# planted in a tmp tree by the test below: (file, text, whether it turns auth off)
PLANTED = [
    ("rma3c_ray/a.py", 'os.environ["RAY_AUTH_MODE"] = "disabled"', True),
    ("rma3c_ray/a.py", "env = {'RAY_AUTH_MODE': 'disabled'}", True),
    ("rma3c_ray/a.py", 'os.environ.setdefault("RAY_AUTH_MODE", "none")', True),
    ("rma3c_ray/a.py", 'subprocess.run(cmd, env=dict(os.environ, RAY_AUTH_MODE=""))', True),
    ("rma3c_ray/a.py", 'os.environ["RAY_AUTH_MODE"] = mode', True),
    ("rma3c_ray/a.py", 'os.environ.pop("RAY_AUTH_MODE", None)', True),
    ("rma3c_ray/a.py", 'del os.environ["RAY_AUTH_MODE"]', True),
    ("rma3c_ray/a.py", 'os.environ["RAY_AUTH_MODE"] = "token"', False),
    ("rma3c_ray/a.py", 'assert os.environ.get("RAY_AUTH_MODE") == "token"', False),
    ("rma3c_ray/a.py", 'assert cenv["RAY_AUTH_MODE"] == "token"', False),
    ("rma3c_ray/a.py", 'AUTH_MODE_ENV_VAR = "RAY_AUTH_MODE"', False),
    ("benchmarks/b.py", 'ENV = dict(RAY_AUTH_MODE="disabled")', True),
    ("benchmarks/b.py", 'ENV = dict(RAY_AUTH_MODE="TOKEN")', False),
    ("cluster/c.sh", "export RAY_AUTH_MODE=disabled", True),
    ("cluster/c.sh", 'RAY_AUTH_MODE="${MODE:-token}" ray start --head', True),
    ("cluster/c.sh", "unset RAY_AUTH_MODE", True),
    ("cluster/c.sh", "env -u RAY_AUTH_MODE ray start --head", True),
    ("cluster/c.sh", "export RAY_AUTH_MODE=token", False),
    ("cluster/c.sh", "unset RAY_AUTH_TOKEN_PATH", False),
    ("cluster/c.sh", "# RAY_AUTH_MODE=token on every node", False),
    ("cluster/k/ray.yaml", "- {name: RAY_AUTH_MODE, value: disabled}", True),
    ("cluster/k/ray.yaml", '- name: RAY_AUTH_MODE\n  value: "off"', True),
    ("cluster/k/ray.yaml", "authOptions:\n    mode: disabled", True),
    ("cluster/k/ray.yaml", "spec: {authOptions: {mode: disabled}}", True),
    ("cluster/k/ray.yaml", "- {name: RAY_AUTH_MODE, value: token}", False),
    ("cluster/k/ray.yaml", "authOptions:\n    mode: token", False),
    ("sweeps/s.yml", "command: RAY_AUTH_MODE=disabled rma3c-ray sweep s.yml", True),
    ("sweeps/s.yml", "command: RAY_AUTH_MODE=token rma3c-ray sweep s.yml", False),
    (".ci/run", "RAY_AUTH_MODE=disabled pytest", True),
    ("cluster/c.sh", "# writes DIR/cluster.env (RAY_ADDRESS, RAY_AUTH_MODE, RAY_AUTH_TOKEN_PATH)", False),
    ("docs/notes.md", "RAY_AUTH_MODE=disabled", False),  # not code: not scanned
    ("tests/test_x.py", 'os.environ["RAY_AUTH_MODE"] = "disabled"', False),  # tests: not scanned
]


@pytest.mark.unit
def test_the_auth_scan_finds_planted_lines(tmp_path):
    """The scan of the test below, run over a tree of planted files: it finds exactly the lines that turn
    authentication off, in every kind of file it reads, and nothing else."""
    want, lines_of = set(), {}
    for name, text, bad in PLANTED:
        lines = lines_of.setdefault(name, [])
        if bad:
            want.add((tmp_path / name, len(lines) + 1))
        lines += text.split("\n")
    for name, lines in lines_of.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("\n".join(lines) + "\n")
    names = [str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file()]
    files = our_files(tmp_path, names)
    assert len(files) == len(lines_of) - 2  # all but the .md and the test
    found = {(f, n) for f, n, _ in scan(files)}
    assert found == want, (f"missed: {sorted(want - found)}", f"wrongly flagged: {sorted(found - want)}")


@pytest.mark.integration
def test_no_code_of_ours_disables_ray_auth():
    """Every Python file of the repository but the tests (the package, benchmarks, tools), the CI scripts and the
    cluster scripts and manifests."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    tracked = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=root,
                             capture_output=True, text=True)
    names = tracked.stdout.split() if tracked.returncode == 0 else [str(p.relative_to(root)) for p in root.rglob("*")
                                                                  if ".venv" not in p.parts]
    files = our_files(root, names)
    assert len(files) > 60
    for top in ("rma3c_ray", "cluster", "sweeps", ".ci", "benchmarks"):
        assert any(f.relative_to(root).parts[0] == top for f in files), f"nothing of {top}/ is scanned"
    hits = scan(files)
    assert not hits, "lines turning Ray's token authentication off:\n" + "\n".join(f"{f}:{n}: {t}" for f, n, t in hits)
