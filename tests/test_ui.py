"""`rma3c-ray ui`: real servers on real stores, checked from outside (bind address, HTTP, a real browser).

The command runs as ``python -c "...rma3c_ray.orchestration.ui.main(...)"`` in a subprocess, exactly what ``rma3c-ray
ui``
runs. Set RMA3C_TEST_ARTIFACTS=DIR to keep the browser screenshots there (they always land in tmp_path).
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.ui import mlflow_runs_url, start_ui, stop_ui
from rma3c_ray.orchestration.ui_checks import first_error_line, free_port, is_loopback
from tests.browser import BrowserError, find_chromium, is_loopback_only, listen_addresses, render, visible_text

REPO = Path(__file__).resolve().parent.parent
# SIGINT's default handler even when the test runner was started with SIGINT ignored (a background job)
LAUNCH = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
          "from rma3c_ray.orchestration.ui import main; sys.exit(main(sys.argv[1:]))")
CHILDREN = ["trial-maddpg-cn-s0", "trial-maddpg-cn-s1", "trial-rma3c-cn-s0"]
PARENT = "sweep-uitest"


def _ui(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-c", LAUNCH, *args], cwd=kw.get("cwd", REPO), env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _ui_run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LAUNCH, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


class _Lines:
    """Lines of a pipe, read by a thread, so the test can wait for one with a timeout."""

    def __init__(self, pipe):
        self.q: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(pipe,), daemon=True).start()

    def _pump(self, pipe):
        for line in pipe:
            self.q.put(line.rstrip("\n"))
        self.q.put(None)

    def wait_for(self, needle: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if needle in line:
                return line
        raise AssertionError(f"no line with {needle!r} within {timeout} s; output so far: {self.seen}")


def _descendants(pid: int) -> set[int]:
    parent = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[-1].split()
        except OSError:
            continue
        parent[int(d.name)] = int(fields[1])
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parent.items() if p in frontier and c not in out}
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids: set[int], timeout: float = 20) -> set[int]:
    deadline = time.monotonic() + timeout
    while (left := {p for p in pids if _alive(p)}) and time.monotonic() < deadline:
        time.sleep(0.2)
    return left


def _get(url: str, data: bytes | None = None, timeout: float = 30, host: str | None = None) -> tuple[int, bytes]:
    headers = {"Content-Type": "application/json"} if data else {}
    if host is not None:  # a browser sends the name it resolved: a rebinding DNS name, say
        headers["Host"] = host
    req = urllib.request.Request(url, data=data, headers=headers)
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _keep(png: Path) -> None:
    dest = os.environ.get("RMA3C_TEST_ARTIFACTS")
    if dest:
        Path(dest).mkdir(parents=True, exist_ok=True)
        shutil.copy2(png, Path(dest) / png.name)


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got: {stderr!r}"
    assert "Traceback" not in stderr
    assert lines[0].startswith("rma3c-ray: error: ")
    return lines[0]


@pytest.fixture(scope="module")
def mlflow_store(tmp_path_factory):
    """A sweep as rma3c-ray sweep logs it: a parent run, child runs with tags and metrics, a report artifact."""
    from mlflow.tracking import MlflowClient

    root = tmp_path_factory.mktemp("mlstore")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp_id = client.create_experiment("ui-test", artifact_location=(root / "mlruns" / "ui-test").as_uri())
    parent = client.create_run(exp_id, run_name=PARENT, tags={"rma3c.role": "sweep", "sweep": "uitest"})
    pid = parent.info.run_id
    for name in CHILDREN:
        algo, task, seed = name.split("-")[1:]
        r = client.create_run(exp_id, run_name=name, tags={
            "mlflow.parentRunId": pid, "rma3c.role": "trial", "algo": algo, "task": task, "seed": seed[1:],
            "train_mode": "none", "d": "1", "sweep": "uitest"})
        for step in range(3):
            client.log_metric(r.info.run_id, "episode_return_mean", -700.0 + 40 * step, step=step)
        client.log_metric(r.info.run_id, "test/none/mean", -560.0)
        client.set_terminated(r.info.run_id)
    summary = root / "summary.md"
    summary.write_text("# uitest\n")
    client.log_artifact(pid, str(summary), artifact_path="report")
    client.set_terminated(pid)
    return {"uri": uri, "root": root, "experiment_id": exp_id, "parent_id": pid}


@pytest.fixture(scope="module")
def optuna_storage(tmp_path_factory):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    root = tmp_path_factory.mktemp("optstore")
    url = f"sqlite:///{root / 'optuna.db'}"
    study = optuna.create_study(study_name="maddpg-cn-uitest", storage=url, direction="maximize")
    study.optimize(lambda t: -(t.suggest_float("lr", 1e-4, 1e-2, log=True) - 1e-3) ** 2, n_trials=3)
    return {"url": url, "study": "maddpg-cn-uitest"}


@pytest.mark.integration
def test_mlflow_ui_shows_sweep_runs_in_a_browser(mlflow_store, tmp_path):
    port = free_port()
    proc = _ui("--tracking-uri", mlflow_store["uri"], "--port", str(port), "--log", str(tmp_path / "server.log"))
    out = _Lines(proc.stdout)
    servers: set[int] = set()
    try:
        ready = out.wait_for("ready:", timeout=150)
        url = ready.split("ready:", 1)[1].split()[0]
        assert url == f"http://127.0.0.1:{port}/"
        addrs = listen_addresses(port)
        assert is_loopback_only(addrs), f"MLflow UI listens on {addrs}, not only on 127.0.0.1"

        # artifacts logged straight to the sqlite store (report/ under the parent run) are served
        status, body = _get(f"{url}ajax-api/2.0/mlflow/artifacts/list?run_uuid={mlflow_store['parent_id']}"
                            f"&path=report")
        assert status == 200 and "report/summary.md" in body.decode(), body

        # every run of the experiment, children as their own rows, after the React app ran
        try:
            find_chromium()
        except BrowserError as e:  # .ci/setup installs it where it can; a machine without one says so
            pytest.skip(f"the page itself needs a browser: {e}")
        shot = tmp_path / "mlflow_runs.png"
        dom = render(mlflow_runs_url(url, mlflow_store["experiment_id"]), shot, expect=[PARENT, *CHILDREN])
        text = visible_text(dom)
        for name in [PARENT, *CHILDREN]:
            assert name in text, f"run {name} not in the rendered runs table: {text[:2000]}"
        assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        _keep(shot)

        # one sweep's trials only
        shot2 = tmp_path / "mlflow_sweep_trials.png"
        dom = render(mlflow_runs_url(url, mlflow_store["experiment_id"], mlflow_store["parent_id"]), shot2,
                     expect=CHILDREN)
        text = visible_text(dom)
        assert all(name in text for name in CHILDREN), text[:2000]
        assert PARENT not in text
        _keep(shot2)

        servers = _descendants(proc.pid)
        assert servers, "the command started no server process"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # Ctrl-C
    rc = proc.wait(30)
    assert rc == 130, proc.stderr.read()
    assert not _wait_gone(servers), "server processes left running after Ctrl-C"
    assert not listen_addresses(port)


@pytest.mark.integration
def test_optuna_dashboard(optuna_storage, tmp_path):
    port = free_port()
    proc = _ui("--optuna", "--storage", optuna_storage["url"], "--port", str(port))
    out = _Lines(proc.stdout)
    servers: set[int] = set()
    try:
        ready = out.wait_for("ready:", timeout=90)
        url = ready.split("ready:", 1)[1].split()[0]
        assert url == f"http://127.0.0.1:{port}/"
        addrs = listen_addresses(port)
        assert is_loopback_only(addrs), f"optuna-dashboard listens on {addrs}"
        status, body = _get(url + "api/studies")
        assert status == 200
        assert optuna_storage["study"] in [s["study_name"] for s in json.loads(body)["study_summaries"]]
        status, body = _get(url + "dashboard")
        assert status == 200 and b"<html" in body.lower()
        # DNS rebinding: a page on attacker.example whose name now resolves to 127.0.0.1 is refused (it could
        # delete studies); the loopback names pass, as in the MLflow UI
        for host, want in ((f"attacker.example:{port}", 403), ("attacker.example", 403), (f"localhost:{port}", 200),
                           (f"[::1]:{port}", 200)):
            status, _ = _get(url + "api/studies", host=host)
            assert status == want, (host, status)
        servers = _descendants(proc.pid)
    finally:
        if proc.poll() is None:
            proc.terminate()  # SIGTERM: a clean stop, exit 0
    assert proc.wait(30) == 0, proc.stderr.read()
    assert not _wait_gone(servers)
    assert not listen_addresses(port)


@pytest.mark.integration
def test_start_ui_and_stop_ui(optuna_storage):
    proc, url = start_ui(optuna_storage["url"], kind="optuna")
    try:
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        assert is_loopback_only(listen_addresses(port))
        assert _get(url + "api/studies")[0] == 200
        group = _descendants(proc.pid) | {proc.pid}
    finally:
        stop_ui(proc)
    assert proc.returncode is not None
    assert not _wait_gone(group, timeout=5)


@pytest.mark.unit
@pytest.mark.parametrize("args", [
    ["--host", "0.0.0.0"],
    ["--host", "192.0.2.10"],
    ["--host", "::"],
    ["--optuna", "--host", "0.0.0.0"],
])
def test_non_loopback_host_needs_expose(args, mlflow_store, optuna_storage):
    port = free_port()
    store = ["--storage", optuna_storage["url"]] if "--optuna" in args else ["--tracking-uri", mlflow_store["uri"]]
    r = _ui_run(*args, *store, "--port", str(port), timeout=30)
    assert r.returncode == 2
    line = _one_error_line(r.stderr)
    assert "refusing to bind" in line and "--expose" in line
    assert "ready" not in r.stdout and not listen_addresses(port)


@pytest.mark.unit
def test_port_in_use(mlflow_store):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = _ui_run("--tracking-uri", mlflow_store["uri"], "--port", str(port), timeout=30)
    assert r.returncode != 0
    line = _one_error_line(r.stderr)
    assert f"port {port}" in line and "in use" in line


@pytest.mark.integration
def test_unusable_stores(tmp_path, mlflow_store, optuna_storage):
    not_db = tmp_path / "notes.db"
    not_db.write_text("hello, not a database\n")
    cases = [
        (["--tracking-uri", f"sqlite:///{tmp_path}/no/such/dir/mlflow.db"], "does not exist"),
        (["--tracking-uri", f"sqlite:///{not_db}"], "not an SQLite database"),
        (["--tracking-uri", "sqlite:///:memory:"], "in-memory"),
        (["--tracking-uri", "http://127.0.0.1:5000"], "already an MLflow server"),
        (["--optuna", "--storage", f"sqlite:///{tmp_path}/absent.db"], "no Optuna storage"),
        (["--tracking-uri", optuna_storage["url"]], "is not an MLflow store"),  # MLflow would add its tables
        (["--optuna", "--storage", mlflow_store["uri"]], "is not an Optuna storage"),
        (["--storage", f"sqlite:///{tmp_path}/absent.db"], "add --optuna"),
        (["--port", "70000"], "0..65535"),
    ]
    for args, needle in cases:
        r = _ui_run(*args, timeout=30)
        assert r.returncode == 2, (args, r.stderr)
        assert needle in _one_error_line(r.stderr), (args, r.stderr)
    with pytest.raises(UserError, match="does not exist"):
        start_ui(f"sqlite:///{tmp_path}/missing/m.db")


@pytest.mark.integration
def test_server_that_exits_early_reports_its_error(tmp_path):
    """MLflow refuses the store scheme and exits: its exception, one line, no traceback."""
    r = _ui_run("--tracking-uri", "nosuchscheme://db", "--port", str(free_port()), timeout=120)
    assert r.returncode == 2
    line = _one_error_line(r.stderr)
    assert "exited before it was ready" in line and "nosuchscheme" in line, line


@pytest.mark.unit
def test_first_error_line():
    tb = ("[MLflow] Security middleware enabled with default settings (localhost-only).\n"
          "Traceback (most recent call last):\n  File \"x.py\", line 1, in <module>\n"
          "mlflow.exceptions.MlflowException: Could not connect to database\n")
    assert first_error_line(tb) == "MlflowException: Could not connect to database"
    assert first_error_line("Usage: x\nError: Invalid value for '--port': 'x'\n") == "Invalid value for '--port': 'x'"
    gunicorn = ("[2026-01-01 10:00:00 +0000] [1] [INFO] Starting gunicorn 26.2.0\n"
                "[2026-01-01 10:00:00 +0000] [1] [ERROR] Connection in use: ('127.0.0.1', 8080)\n")
    assert first_error_line(gunicorn) == "Connection in use: ('127.0.0.1', 8080)"


@pytest.mark.unit
def test_loopback_rule():
    for h in ("127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost"):
        assert is_loopback(h), h
    for h in ("0.0.0.0", "::", "192.168.1.5", "10.0.0.1", "example.org", "my-host"):
        assert not is_loopback(h), h
    url = mlflow_runs_url("http://127.0.0.1:5000/", "3", "abc")
    assert url.startswith("http://127.0.0.1:5000/#/experiments/3/runs?")
    assert "orderByKey=tags.%60mlflow.runName%60" in url and "searchFilter=" in url


@pytest.mark.unit
def test_add_ui_parser_and_exposed_command():
    import argparse

    from rma3c_ray.orchestration.ui import _cmd_ui, _server_command, add_ui_parser

    p = argparse.ArgumentParser(prog="rma3c-ray")
    add_ui_parser(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["ui", "--expose", "--host", "0.0.0.0", "--allowed-hosts", "mlflow.example.org"])
    assert a.func is _cmd_ui and a.expose and a.port is None and a.tracking_uri is None
    cmd, env = _server_command("mlflow", "sqlite:////data/mlflow.db", Path("/data/mlflow.db"), "0.0.0.0", 5000,
                               allowed_hosts=["mlflow.example.org", "localhost:5000"], artifacts_destination=None,
                               workers=1)
    assert cmd[:4] == [sys.executable, "-m", "mlflow", "server"]
    # the store travels in the environment: a password in it would show in ps on the command line
    assert env == {"MLFLOW_BACKEND_STORE_URI": "sqlite:////data/mlflow.db"} and "sqlite:////data/mlflow.db" not in cmd
    assert cmd[cmd.index("--allowed-hosts") + 1] == "mlflow.example.org,localhost:5000"
    assert cmd[cmd.index("--default-artifact-root") + 1] == "/data/mlruns"
    assert cmd[cmd.index("--host") + 1] == "0.0.0.0"


@pytest.mark.unit
def test_cli_wiring():
    """cli.py registers the subcommand: `rma3c-ray ui` parses to the same command."""
    from rma3c_ray import cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert "ui" in sub.choices
    from rma3c_ray.orchestration.ui import _cmd_ui

    a = parser.parse_args(["ui", "--optuna", "--port", "0"])
    assert a.func is _cmd_ui and a.optuna and a.port == 0 and a.host == "127.0.0.1"
    assert cli.main(["ui", "--host", "0.0.0.0"]) == 2


@pytest.mark.unit
def test_saved_views_are_valid_mlflow_searches(mlflow_store):
    """dashboards/mlflow_views.json: every filter and sort key is one MLflow's search accepts, with the tags
    and metrics rma3c-ray sweep logs."""
    from mlflow.tracking import MlflowClient

    views = {v["name"]: v for v in json.loads((REPO / "dashboards" / "mlflow_views.json").read_text())["views"]}
    fill = {"parent_run_id": mlflow_store["parent_id"], "task": "cn", "algo": "maddpg", "train_mode": "none",
            "sweep": "uitest", "study": "maddpg-cn"}
    client = MlflowClient(mlflow_store["uri"])
    found = {}
    for name, v in views.items():
        flt = v["searchFilter"].format(**fill)
        order = f"{v['orderByKey']} {'ASC' if v['orderByAsc'] else 'DESC'}"
        runs = client.search_runs([mlflow_store["experiment_id"]], flt, order_by=[order], max_results=100)
        found[name] = [r.info.run_name for r in runs]
        url = mlflow_runs_url("http://127.0.0.1:5000/", mlflow_store["experiment_id"], search_filter=flt,
                              order_by=v["orderByKey"], ascending=v["orderByAsc"])
        assert "searchFilter=" in url
    assert found["sweeps"] == [PARENT]
    assert sorted(found["sweep-trials"]) == sorted(CHILDREN)
    assert found["seeds-of-one-configuration"] == ["trial-maddpg-cn-s0", "trial-maddpg-cn-s1"]
    assert found["failed-or-interrupted"] == [] and found["running"] == []


# the Host-header rule of both UIs (dashboard_server.host_patterns): (Host header, --allowed-hosts, passes)
HOST_RULE = [
    ("localhost", [], True), ("localhost:5000", [], True), ("127.0.0.1", [], True), ("127.0.0.1:8080", [], True),
    ("127.1.2.3:80", [], True), ("[::1]", [], True), ("[::1]:5000", [], True),
    ("10.1.2.3", [], True), ("10.1.2.3:5000", [], True), ("192.168.0.7:8080", [], True), ("172.16.0.1", [], True),
    ("172.31.255.255:1", [], True), ("[fd12:3456::1]:8080", [], True), ("[fc00::1]", [], True),
    ("172.15.0.1", [], False), ("172.32.0.1:5000", [], False), ("8.8.8.8", [], False), ("8.8.8.8:5000", [], False),
    ("0.0.0.0:5000", [], False), ("169.254.1.1", [], False), ("[2001:db8::1]:80", [], False), ("[fe80::1]", [], False),
    ("attacker.example", [], False), ("attacker.example:5000", [], False), ("10.evil.example", [], False),
    ("10.0.0.1.evil.example:80", [], False), ("localhost.evil.example", [], False), ("", [], False), (None, [], False),
    ("mlflow.example.org", ["mlflow.example.org"], True), ("mlflow.example.org:443", ["Mlflow.Example.org"], True),
    ("other.example.org", ["mlflow.example.org"], False), ("a.example.org:5000", ["*.example.org"], True),
    ("example.org", ["*.example.org"], False), ("ui.example.org:8443", ["ui.example.org:8443"], True),
    ("ui.example.org:80", ["ui.example.org:8443"], False), ("ui.example.org", ["ui.example.org:8443"], False),
    ("203.0.113.9:5000", ["203.0.113.9"], True), ("203.0.113.10", ["203.0.113.9"], False),
]


@pytest.fixture(scope="module")
def mlflow_host_check():
    """MLflow's own Host-header matcher (the MLflow server applies it to its --allowed-hosts)."""
    return pytest.importorskip("mlflow.server.security_utils").is_allowed_host_header


@pytest.mark.integration
@pytest.mark.parametrize("host,allowed,want", HOST_RULE)
def test_host_rule_of_both_uis(host, allowed, want, mlflow_host_check):
    """One rule: the Optuna wrapper's check (``host_allowed``) and the MLflow server's, given the list
    ``start_ui`` passes it (``host_patterns``), answer alike: loopback names and addresses and private IPs pass on
    any port, other hosts only by --allowed-hosts (a name without a port on any port)."""
    from rma3c_ray.orchestration.dashboard_server import host_allowed, host_patterns

    assert host_allowed(host, allowed) is want
    assert mlflow_host_check(host_patterns(allowed), host) is want


@pytest.mark.integration
def test_start_ui_passes_the_host_rule_to_both_servers(tmp_path, monkeypatch):
    """The command start_ui builds hands each server ``host_patterns`` of the --allowed-hosts given (no server
    starts: the spawn is replaced)."""
    from rma3c_ray.orchestration import ui
    from rma3c_ray.orchestration.dashboard_server import host_patterns

    class Spawned(Exception):
        pass

    def spawn(cmd, env, log, kind, name):
        raise Spawned(cmd)

    monkeypatch.setattr(ui, "_spawn", spawn)
    for allowed in ("mlflow.example.org", None):
        with pytest.raises(Spawned) as e:
            start_ui(f"sqlite:///{tmp_path / 'mlflow.db'}", allowed_hosts=allowed)
        cmd = e.value.args[0]
        assert cmd[cmd.index("--allowed-hosts") + 1] == ",".join(host_patterns([allowed] if allowed else []))
    cmd, _ = ui._server_command("optuna", "sqlite:///o.db", None, "127.0.0.1", 8080,
                                allowed_hosts=host_patterns(["o.example.org"]), artifacts_destination=None, workers=1)
    assert cmd[cmd.index("--allowed-hosts") + 1].split(",") == host_patterns(["o.example.org"])
