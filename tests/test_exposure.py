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


def test_no_code_of_ours_disables_ray_auth():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    turn_off = re.compile(r"RAY_AUTH_MODE[\"']?\s*[=:]\s*[\"']?disabled")
    files = [f for f in (root / "rma3c_ray").rglob("*.py")] + [root / ".ci" / "run", root / ".ci" / "setup"]
    files += [f for f in (root / "cluster").rglob("*") if f.suffix in (".sh", ".yaml", ".yml")]
    assert len(files) > 10
    for f in files:
        assert not turn_off.search(f.read_text()), f"{f} turns Ray's token authentication off"
