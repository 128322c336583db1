"""cluster/: the local multi-process Ray cluster scripts for real (head + 1 worker, 1 CPU each, a private temp
dir and private ports, token authentication on), and the structure of the cluster manifests.

The cluster runs under its own temp dir: a plain ``ray.init()`` elsewhere on the machine does not join it
(Ray looks for a cluster to join in /tmp/ray only).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from tests.browser import is_loopback_only, listen_addresses

REPO = Path(__file__).resolve().parent.parent
CLUSTER = REPO / "cluster"


def _free_port(lo: int = 20000) -> int:
    """A free port above Ray's default worker-port range (10002-19999), which Ray refuses for other uses."""
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port >= lo:
            return port


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _processes_in(tmp: str) -> list[int]:
    """Running processes with an argument pointing inside ``tmp`` (Ray passes its session dir to each)."""
    out = []
    for d in Path("/proc").glob("[0-9]*"):
        pid = int(d.name)
        try:
            state = (d / "stat").read_text().rsplit(")", 1)[-1].split()[0]
        except OSError:
            continue
        if state == "Z":
            continue
        args = _cmdline(pid)
        if any(a.endswith(("start-local.sh", "stop-local.sh")) for a in args):
            continue
        if any(a.startswith(tmp + "/") or ("=" + tmp + "/") in a for a in args):
            out.append(pid)
    return out


def _env_file(path: Path) -> dict:
    env = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^(?:export\s+)?([A-Z_][A-Z0-9_]*)=(.*)$", line.strip())
        if m:
            env[m.group(1)] = m.group(2)
    return env


@pytest.fixture
def ray_tmp():
    # short (Ray's unix socket paths must fit in ~107 bytes), private, removed afterwards
    tmp = tempfile.mkdtemp(prefix="rma3c-t", dir="/tmp")
    try:
        yield tmp
    finally:
        # whatever happened in the test: stop the cluster, and kill anything left pointing into tmp
        subprocess.run(["bash", str(CLUSTER / "stop-local.sh"), "--temp-dir", tmp], capture_output=True,
                       timeout=60)
        for pid in _processes_in(tmp):
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.integration
def test_local_cluster_head_and_worker(ray_tmp):
    gcs_port, dash_port = _free_port(), _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # no inherited address/token
    env["RMA3C_RAY_TMP"] = ray_tmp
    r = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--workers", "1", "--num-cpus", "1",
                        "--port", str(gcs_port), "--dashboard-port", str(dash_port)],
                       capture_output=True, text=True, timeout=120, env=env, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "rma3c-ray sweep sweeps/smoke.yaml --address " in r.stdout
    cenv = _env_file(Path(ray_tmp) / "cluster.env")
    addr = cenv["RAY_ADDRESS"]
    assert addr.endswith(f":{gcs_port}")
    assert f"--address {addr}" in r.stdout
    assert cenv["RAY_AUTH_MODE"] == "token"  # token authentication stays on
    token = Path(cenv["RAY_AUTH_TOKEN_PATH"])
    assert token.is_file() and oct(token.stat().st_mode & 0o777) == "0o600"
    assert len(token.read_text().strip()) >= 32
    assert _processes_in(ray_tmp), "no Ray process runs under the private temp dir"

    # a driver with the cluster's environment sees 2 alive nodes and runs a task on each
    drv_env = dict(env, **cenv)
    code = ("import json, ray\n"
            "ray.init(log_to_driver=False, configure_logging=False)\n"  # RAY_ADDRESS from cluster.env
            "nodes = [n for n in ray.nodes() if n['Alive']]\n"
            "@ray.remote(num_cpus=1)\n"
            "def where():\n"
            "    import time; time.sleep(0.5); return ray.get_runtime_context().get_node_id()\n"
            "ran_on = set(ray.get([where.remote() for _ in range(4)]))\n"
            "print(json.dumps({'alive': len(nodes), 'cpus': ray.cluster_resources().get('CPU'),\n"
            "                  'ran_on': len(ran_on), 'temp': ray._private.worker._global_node.get_temp_dir_path()}))\n"
            "ray.shutdown()\n")
    d = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=90, env=drv_env,
                       cwd=ray_tmp)
    assert d.returncode == 0, d.stderr[-3000:]
    info = json.loads(d.stdout.strip().splitlines()[-1])
    assert info["alive"] == 2 and info["cpus"] == 2.0, info
    assert info["ran_on"] == 2, info
    assert info["temp"].startswith(ray_tmp), info

    # the Ray dashboard (ray[default] is a dependency) listens on 127.0.0.1 only
    assert "Ray dashboard: http://127.0.0.1:" in r.stdout, r.stdout
    assert listen_addresses(dash_port) and is_loopback_only(listen_addresses(dash_port)), listen_addresses(dash_port)

    # a second start on the same temp dir is refused while the cluster runs
    again = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--temp-dir", ray_tmp, "--port",
                            str(_free_port())], capture_output=True, text=True, timeout=30, env=env)
    assert again.returncode == 2 and "already running" in again.stderr

    s = subprocess.run(["bash", str(CLUSTER / "stop-local.sh"), "--temp-dir", ray_tmp], capture_output=True,
                       text=True, timeout=60, env=env)
    assert s.returncode == 0, s.stdout + s.stderr
    deadline = time.monotonic() + 10
    while (left := _processes_in(ray_tmp)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"Ray processes left: {[' '.join(_cmdline(p))[:120] for p in left]}"
    assert not listen_addresses(gcs_port)
    assert not (Path(ray_tmp) / "cluster.env").exists()


@pytest.mark.integration
def test_scripts_refuse_shared_temp_dirs():
    for script in ("start-local.sh", "stop-local.sh"):
        for bad in ("/tmp/ray", "/tmp"):
            r = subprocess.run(["bash", str(CLUSTER / script), "--temp-dir", bad], capture_output=True, text=True,
                               timeout=30)
            assert r.returncode == 2 and "refusing" in r.stderr, (script, bad, r.stderr)
    r = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--workers", "x"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "--workers" in r.stderr


@pytest.mark.integration
def test_stop_refuses_a_directory_start_did_not_make(tmp_path):
    """``--temp-dir /usr --purge`` used to kill every process with an argument under /usr, then rm -rf it."""
    victim = tmp_path / "data"
    victim.mkdir()
    (victim / "keep.txt").write_text("mine")
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)", str(victim / "keep.txt")])
    try:
        for target in (victim, tmp_path / "missing"):
            r = subprocess.run(["bash", str(CLUSTER / "stop-local.sh"), "--temp-dir", str(target), "--purge"],
                               capture_output=True, text=True, timeout=30)
            assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
            assert "cluster/start-local.sh did not make it" in r.stderr
        assert (victim / "keep.txt").read_text() == "mine" and sleeper.poll() is None
    finally:
        sleeper.kill()


@pytest.mark.integration
def test_start_makes_its_own_directory_and_its_cleanup_stops_only_what_it_started():
    """Issue #34 item 3: given an existing directory, start-local.sh took it over (mode 700, its marker); when Ray
    failed to start, its cleanup killed the unrelated processes using that directory, and stop-local.sh --purge
    then deleted the files that were there before."""
    import shutil

    tmp_path = Path(tempfile.mkdtemp(prefix="rma3c-s", dir="/tmp"))  # short: the scripts refuse long paths
    victim = tmp_path / "data"
    victim.mkdir()
    (victim / "keep.txt").write_text("mine")
    empty = tmp_path / "empty"
    empty.mkdir()
    sleepers = [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", str(d / "x")])
                for d in (victim, empty)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY")}
    try:
        r = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--temp-dir", str(victim), "--no-dashboard"],
                           capture_output=True, text=True, timeout=60, env={**env, "RAY": "/bin/false"})
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert "exists, is not empty and was not made by start-local.sh" in r.stderr
        assert sorted(p.name for p in victim.iterdir()) == ["keep.txt"] and oct(victim.stat().st_mode)[-3:] != "000"
        # an empty directory is adopted; Ray fails to start there (RAY=/bin/false): the cleanup stops what the
        # script started, which is nothing, not the process that was using the directory
        r = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--temp-dir", str(empty), "--no-dashboard"],
                           capture_output=True, text=True, timeout=60, env={**env, "RAY": "/bin/false"})
        assert r.returncode == 2 and "ray start --head failed" in r.stderr, r.stderr
        assert all(p.poll() is None for p in sleepers)
        (empty / "theirs-later.txt").write_text("x")  # written there by start-local's own run, as far as it knows
        s = subprocess.run(["bash", str(CLUSTER / "stop-local.sh"), "--temp-dir", str(empty), "--purge"],
                           capture_output=True, text=True, timeout=60, env=env)
        assert s.returncode == 0 and "emptied" in s.stdout, s.stdout + s.stderr
        assert empty.is_dir() and not list(empty.iterdir())  # it existed before: emptied, kept
        assert all(p.poll() is None for p in sleepers)
        fresh = tmp_path / "fresh"  # made by the script: removed by --purge
        r = subprocess.run(["bash", str(CLUSTER / "start-local.sh"), "--temp-dir", str(fresh), "--no-dashboard"],
                           capture_output=True, text=True, timeout=60, env={**env, "RAY": "/bin/false"})
        assert r.returncode == 2 and oct(fresh.stat().st_mode & 0o777) == "0o700"
        s = subprocess.run(["bash", str(CLUSTER / "stop-local.sh"), "--temp-dir", str(fresh), "--purge"],
                           capture_output=True, text=True, timeout=60, env=env)
        assert s.returncode == 0 and not fresh.exists(), s.stdout + s.stderr
    finally:
        for p in sleepers:
            p.kill()
        shutil.rmtree(tmp_path, ignore_errors=True)


# ----------------------------------------------------------------------------------- manifests

def _walk(node, path=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, f"{path}[{i}]")
    yield path, node


def _no_plaintext_secrets(doc) -> None:
    for path, node in _walk(doc):
        if isinstance(node, dict) and "name" in node and "value" in node:  # a container env entry
            if re.search(r"PASS|SECRET|TOKEN|KEY", str(node["name"]), re.I):
                raise AssertionError(f"{path}: {node['name']} has a plaintext value (use valueFrom.secretKeyRef)")
        if isinstance(node, str):
            assert not re.search(r"postgres(ql)?(\+\w+)?://[^/\s:@]+:[^@\s$]+@", node), f"{path}: password in URL"
        if isinstance(node, dict):
            for k, v in node.items():
                if re.fullmatch(r"(?i).*(password|passwd|secret_?key)", str(k)) and isinstance(v, str):
                    raise AssertionError(f"{path}.{k}: plaintext secret")


def _containers(spec) -> list[dict]:
    out = []
    for path, node in _walk(spec):
        if isinstance(node, dict) and isinstance(node.get("containers"), list):
            out += node["containers"]
    return out


@pytest.mark.unit
def test_kuberay_manifests():
    sweep = "sweeps/paper.yaml"
    assert (REPO / sweep).is_file()
    rc = yaml.safe_load((CLUSTER / "kuberay" / "raycluster.yaml").read_text())
    assert rc["apiVersion"] == "ray.io/v1" and rc["kind"] == "RayCluster"
    spec = rc["spec"]
    assert spec["authOptions"]["mode"] == "token"  # Ray token authentication, token in a generated Secret
    assert spec["headGroupSpec"]["rayStartParams"]["dashboard-host"] == "127.0.0.1"
    assert spec["workerGroupSpecs"] and all(g["rayStartParams"].get("num-cpus") for g in spec["workerGroupSpecs"])
    _no_plaintext_secrets(rc)

    jobs = list(yaml.safe_load_all((CLUSTER / "kuberay" / "rayjob.yaml").read_text()))
    job = next(d for d in jobs if d and d.get("kind") == "RayJob")
    assert job["apiVersion"] == "ray.io/v1"
    entry = job["spec"]["entrypoint"]
    assert f"rma3c-ray sweep {sweep}" in entry and "--address auto" in entry
    assert "--tracking-uri http://mlflow.rma3c-mlflow:5000" in entry
    assert job["spec"]["rayClusterSpec"]["authOptions"]["mode"] == "token"
    # the submitter reaches a loopback-bound dashboard only from inside the head pod
    assert job["spec"]["submissionMode"] == "SidecarMode"
    assert job["spec"]["rayClusterSpec"]["headGroupSpec"]["rayStartParams"]["dashboard-host"] == "127.0.0.1"
    env = [e for c in _containers(job["spec"]["rayClusterSpec"]) for e in c.get("env", [])]
    refs = {e["name"]: e["valueFrom"]["secretKeyRef"] for e in env if "secretKeyRef" in e.get("valueFrom", {})}
    assert any("OPTUNA" in n or "POSTGRES" in n for n in refs), refs
    for doc in jobs:
        _no_plaintext_secrets(doc)
    assert rc["metadata"]["namespace"] == job["metadata"]["namespace"] == "rma3c"
    policies = {}
    for doc in yaml.safe_load_all((CLUSTER / "kuberay" / "mlflow.yaml").read_text()):
        _no_plaintext_secrets(doc)
        assert doc["metadata"]["namespace"] == "rma3c-mlflow"
        if doc["kind"] == "Deployment":
            c = doc["spec"]["template"]["spec"]["containers"][0]
            assert not any("postgres" in a for a in c.get("args", [])), "backend URI (password) in the args"
            hosts = next(a for a in c["args"] if a.startswith("--allowed-hosts")).split("=", 1)[1].split(",")
            assert "mlflow.rma3c-mlflow:5000" in hosts  # the name the Ray pods use
        if doc["kind"] == "NetworkPolicy":
            policies[doc["metadata"]["name"]] = doc
    # MLflow admits the Ray pods by their namespace's name label (set by the API server), not by a pod label
    # alone, which anyone who may create a pod can put on it
    (src,) = policies["mlflow-from-ray"]["spec"]["ingress"][0]["from"]
    assert src["namespaceSelector"] == {"matchLabels": {"kubernetes.io/metadata.name": "rma3c"}}
    assert "podSelector" in src
    ns = list(yaml.safe_load_all((CLUSTER / "kuberay" / "namespaces.yaml").read_text()))
    assert {d["metadata"]["name"] for d in ns if d["kind"] == "Namespace"} == {"rma3c", "rma3c-mlflow"}
    (ray_pol,) = [d for d in ns if d["kind"] == "NetworkPolicy"]
    ray_pods = {"matchExpressions": [{"key": "ray.io/cluster", "operator": "Exists"}]}
    assert ray_pol["metadata"]["namespace"] == "rma3c" and ray_pol["spec"]["podSelector"] == ray_pods
    assert ray_pol["spec"]["policyTypes"] == ["Ingress"]
    assert ray_pol["spec"]["ingress"] == [{"from": [{"podSelector": ray_pods}]}]  # only Ray pods of rma3c


@pytest.mark.unit
def test_cluster_launcher_config():
    cfg = yaml.safe_load((CLUSTER / "cluster.yaml").read_text())
    assert cfg["cluster_name"] and cfg["provider"]["type"] in ("aws", "gcp", "azure")
    assert "head_node_type" in cfg and len(cfg["available_node_types"]) >= 2
    setup = "\n".join(cfg.get("setup_commands", []))
    torch = re.search(r"pip install [^\n]*torch==2\.13\.0[^\n]*download\.pytorch\.org/whl/cpu", setup)
    project = re.search(r"pip install [^\n]*-e \.(\s|$)", setup)
    assert torch and project, setup
    assert torch.start() < project.start()  # torch (the CPU wheel) before the project
    head = " ".join(cfg["head_start_ray_commands"])
    assert "--dashboard-host 127.0.0.1" in head or "--dashboard-host=127.0.0.1" in head
    assert "RAY_AUTH_MODE=" + "disabled" not in yaml.safe_dump(cfg)  # split: the repository-wide scan finds literals
    _no_plaintext_secrets(cfg)
    # no public IPs, and every node in the pre-made group (the launcher's own group opens SSH to 0.0.0.0/0)
    assert cfg["provider"]["use_internal_ips"] is True
    for name, nt in cfg["available_node_types"].items():
        assert nt["node_config"]["SecurityGroupIds"] and nt["node_config"]["SubnetIds"], name
    assert "0.0.0.0/0" not in yaml.safe_dump(cfg)


@pytest.mark.integration
def test_security_group_script_admits_ssh_from_one_network_only():
    script = CLUSTER / "aws-security-group.sh"
    text = script.read_text()
    assert "FromPort=22,ToPort=22,IpRanges=[{CidrIp=$cidr" in text and "UserIdGroupPairs=[{GroupId=$sg" in text
    assert text.count("authorize-security-group-ingress") == 2  # SSH from the CIDR, all ports within the group
    for args, needle in ((["vpc-0abc1234", "0.0.0.0/0"], "whole internet"), (["vpc-0abc1234", "10.0.0.0/33"], "0..32"),
                         (["vpc-0abc1234", "10.0.0.300/16"], "above 255"), (["vpcx", "10.0.0.0/16"], "VPC_ID"),
                         (["vpc-0abc1234", "10.0.0.0"], "IPv4 CIDR"), (["vpc-0abc1234"], "usage")):
        r = subprocess.run(["bash", str(script), *args], capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, (args, r.stderr)
