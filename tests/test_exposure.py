"""Ray's token authentication stays on for the clusters our commands start: a client with a wrong token is
refused. (Default bind addresses of the MLflow UI, the Optuna dashboard and the Ray dashboard of the cluster
scripts are checked in test_ui.py and test_cluster_scripts.py.)"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import ray; ray.init(address={addr!r}); print('CONNECTED')"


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


# an assignment of "disabled" to RAY_AUTH_MODE in any form a file of ours could write it: VAR=disabled,
# os.environ["VAR"] = "disabled", {"VAR": "disabled"}, setdefault("VAR", "disabled"), dict(VAR="disabled")
TURN_OFF = r"RAY_AUTH_MODE[\"']?\]?\s*(?:=|:|,)\s*(?:value:\s*)?[\"']?disabled"


def test_the_auth_scan_catches_every_way_of_turning_it_off():
    import re

    for text in ('RAY_AUTH_MODE=disabled', 'export RAY_AUTH_MODE="disabled"', 'os.environ["RAY_AUTH_MODE"] = "disabled"',
                 "env = {'RAY_AUTH_MODE': 'disabled'}", 'os.environ.setdefault("RAY_AUTH_MODE", "disabled")',
                 'dict(RAY_AUTH_MODE="disabled")', '- {name: RAY_AUTH_MODE, value: disabled}'):
        assert re.search(TURN_OFF, text), text
    assert not re.search(TURN_OFF, 'os.environ["RAY_AUTH_MODE"] = "token"')


def test_no_code_of_ours_disables_ray_auth():
    """Every Python file of the repository (the package, tests, benchmarks, tools), the CI scripts and the cluster
    scripts and manifests."""
    import re
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    tracked = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=root,
                             capture_output=True, text=True)
    names = tracked.stdout.split() if tracked.returncode == 0 else [str(p.relative_to(root)) for p in root.rglob("*")
                                                                  if ".venv" not in p.parts]
    files = [root / n for n in names if n.endswith((".py", ".sh", ".yaml", ".yml")) or n.startswith(".ci/")]
    files = [f for f in files if f != Path(__file__).resolve()]  # this file holds the forms it looks for
    assert sum(f.suffix == ".py" and f.parts[-2] == "tests" for f in files) > 10 and len(files) > 60
    assert any("benchmarks" in f.parts for f in files)
    for f in files:
        if f.is_file():
            assert not re.search(TURN_OFF, f.read_text(errors="replace")), f"{f} turns Ray's token authentication off"
