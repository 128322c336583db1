"""``rma3c-ray ui``: the MLflow UI (or, with ``--optuna``, optuna-dashboard) on this project's stores.

Bound to 127.0.0.1 by default. Neither UI has authentication: binding any other address needs ``--expose``,
and then belongs behind a reverse proxy with authentication (see dashboards/README.md).

From Python (tests, other commands)::

    proc, url = start_ui("sqlite:///mlflow.db")            # free port on 127.0.0.1, waits until it answers
    print(mlflow_runs_url(url, experiment_id, parent_run_id))
    stop_ui(proc)

``python -m rma3c_ray.orchestration.ui ...`` is the same command as ``rma3c-ray ui ...``.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from rma3c_ray.argtypes import positive_int
from rma3c_ray.errors import UserError
from rma3c_ray.orchestration.dashboard_server import STORE_ENV, host_patterns
from rma3c_ray.orchestration.ui_checks import (DEFAULT_HOST, check_port, first_error_line, free_port, is_loopback,
                                               is_wildcard, resolve_store, url_host)
from rma3c_ray.runs.tracking import (DEFAULT_TRACKING_URI, OPTUNA_ENV, TRACKING_ENV, default_tracking_uri, redact,
                                     reveal)

DEFAULT_OPTUNA_STORAGE = "sqlite:///optuna.db"
DEFAULT_PORTS = {"mlflow": 5000, "optuna": 8080}
KINDS = ("mlflow", "optuna")
_NAMES = {"mlflow": "MLflow UI", "optuna": "Optuna dashboard"}
READY_TIMEOUT_S = 120.0


# ---------------------------------------------------------------------------------------------- start / stop

def _server_command(kind: str, uri: str, db: Path | None, host: str, port: int, *, allowed_hosts: list[str],
                    artifacts_destination: str | None, workers: int) -> tuple[list[str], dict]:
    """(command, environment it adds): the store's URL goes through the environment, never the command line,
    where ``ps`` shows it with any password it holds."""
    if kind == "mlflow":
        cmd = [sys.executable, "-m", "mlflow", "server", "--host", host, "--port", str(port), "--workers",
               str(workers)]
        if db is not None:
            # Runs logged straight to a sqlite store (rma3c-ray train/sweep) record the absolute artifact
            # location they wrote to (./mlruns of where they ran); the server serves those files from there.
            # This root is for experiments created through the server; proxied uploads go to mlartifacts.
            cmd += ["--default-artifact-root", str(db.parent / "mlruns")]
        root = db.parent if db is not None else Path.cwd()
        cmd += ["--artifacts-destination", artifacts_destination or str(root / "mlartifacts")]
        if allowed_hosts:
            cmd += ["--allowed-hosts", ",".join(allowed_hosts)]
        return cmd, {"MLFLOW_BACKEND_STORE_URI": uri}
    # optuna-dashboard itself has no Host check: this wrapper applies the same list (host_patterns)
    cmd = [sys.executable, "-m", "rma3c_ray.orchestration.dashboard_server", "--host", host, "--port", str(port),
           "--allowed-hosts", ",".join(allowed_hosts)]
    return cmd, {STORE_ENV: uri}


def _die_with_parent() -> None:  # preexec_fn: SIGTERM to the server if the process that started it dies
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux: the caller's stop_ui is the only stop
        pass


def _http(url: str, *, data: bytes | None = None, timeout: float = 3.0) -> tuple[int, bytes]:
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"} if data else {})
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # never through an HTTP proxy
    try:
        with opener.open(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


class _NotReady(UserError):
    pass


def _wait_ready(proc: subprocess.Popen, kind: str, url: str, timeout: float) -> None:
    name = _NAMES[kind]
    deadline = time.monotonic() + timeout
    probe = url + ("health" if kind == "mlflow" else "api/studies")
    while True:
        if proc.poll() is not None:
            raise UserError(f"the {name} exited before it was ready: {first_error_line(_read_log(proc))}")
        try:
            status, body = _http(probe, timeout=2.0)
            break
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            raise _NotReady(f"the {name} did not answer on {url} within {timeout:.0f} s (log: {proc.ui_log})")
        time.sleep(0.25)
    # It answers HTTP: now ask it to read the store (MLflow opens its database lazily, on the first request).
    if kind == "mlflow":
        try:
            status, body = _http(url + "ajax-api/2.0/mlflow/experiments/search",
                                 data=json.dumps({"max_results": 1}).encode(), timeout=60.0)
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise _NotReady(f"the {name} answers but did not list the experiments of {proc.ui_store}: {reason} "
                            f"(log: {proc.ui_log})") from None
    if status == 403:
        return  # the Host check (--allowed-hosts) refused our probe's Host: it answers, that is all we can see
    if status != 200:
        try:
            msg = json.loads(body).get("message") or json.loads(body).get("detail") or ""
        except (ValueError, AttributeError):
            msg = body.decode(errors="replace")
        msg = first_error_line(msg) if msg.strip() else f"HTTP {status}"
        raise UserError(f"the {name} cannot use the store {proc.ui_store}: {msg}")


def _read_log(proc: subprocess.Popen) -> str:
    try:
        return Path(proc.ui_log).read_text(errors="replace")
    except OSError:
        return ""


def _refusal(name: str, host: str) -> str:
    return (f"refusing to bind the {name} to {host}: it has no authentication and would be reachable from other "
            f"machines; use --expose (and put it behind an authenticating reverse proxy) or keep {DEFAULT_HOST}")


def start_ui(tracking_uri: str | None = None, host: str = DEFAULT_HOST, port: int = 0, kind: str = "mlflow", *,
             expose: bool = False, allowed_hosts: list[str] | str | None = None,
             artifacts_destination: str | None = None, workers: int = 1, log: str | os.PathLike | None = None,
             timeout: float = READY_TIMEOUT_S, env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """Start the MLflow UI (``kind="mlflow"``, on the tracking store ``tracking_uri``) or optuna-dashboard
    (``kind="optuna"``, on the Optuna storage ``tracking_uri``) and wait until it answers HTTP and has read the
    store. Returns (process, base URL ending in "/"); stop it with :func:`stop_ui`.

    ``port=0`` picks a free port. A non-loopback ``host`` needs ``expose=True``. Both UIs check the Host header
    against ``host_patterns(allowed_hosts)`` (``dashboard_server``: loopback names and addresses and private IP
    addresses, on any port, plus ``allowed_hosts``): MLflow's server gets that list as its ``--allowed-hosts``,
    the Optuna wrapper applies it itself. The server's output goes
    to ``log`` (default: a new temp file; its path is ``proc.ui_log``). The server runs in its own process
    group and gets SIGTERM if the thread that started it dies. UserError (one line) when it cannot start.
    """
    name, host, allowed_hosts = _check_request(kind, host, port, expose, allowed_hosts, workers)
    uri, db, _ = resolve_store(tracking_uri or (DEFAULT_TRACKING_URI if kind == "mlflow" else DEFAULT_OPTUNA_STORAGE),
                               kind)
    if port == 0:
        port = free_port(host if not is_wildcard(host) else ("::" if ":" in host else "0.0.0.0"))
    else:
        check_port(host, port)
    url = f"http://{url_host(host)}:{port}/"
    allowed_hosts = host_patterns(allowed_hosts)  # always: MLflow's own default list differs (e.g. 0.0.0.0)
    cmd, store_env = _server_command(kind, uri, db, host, port, allowed_hosts=allowed_hosts,
                                     artifacts_destination=artifacts_destination, workers=workers)
    proc, log_path = _spawn(cmd, {**(os.environ if env is None else env), **store_env}, log, kind, name)
    proc.ui_kind, proc.ui_url, proc.ui_log, proc.ui_store = kind, url, log_path, uri
    proc.ui_log_is_temp = log is None
    try:
        _wait_ready(proc, kind, url, timeout)
    except _NotReady:
        stop_ui(proc, keep_log=True)  # the message points to the log
        raise
    except BaseException:
        stop_ui(proc)
        raise
    return proc, url


def _check_request(kind: str, host: str, port: int, expose: bool, allowed_hosts, workers: int):
    """``start_ui``'s arguments checked (one-line UserErrors); returns (UI name, bare host, allowed hosts)."""
    if kind not in KINDS:
        raise UserError(f"unknown UI kind {kind!r} (choose from {', '.join(KINDS)})")
    name = _NAMES[kind]
    host = (host or DEFAULT_HOST).strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not is_loopback(host) and not expose:
        raise UserError(_refusal(name, host))
    if isinstance(allowed_hosts, str):
        allowed_hosts = [h.strip() for h in allowed_hosts.split(",") if h.strip()]
    allowed_hosts = list(allowed_hosts or [])
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise UserError(f"port must be in 0..65535, got {port!r}")
    if workers < 1:
        raise UserError(f"--workers must be positive, got {workers}")
    if kind == "optuna" and importlib.util.find_spec("optuna_dashboard") is None:
        raise UserError("optuna-dashboard is not installed (pip install optuna-dashboard)")
    return name, host, allowed_hosts


def _spawn(cmd: list[str], env: dict | None, log, kind: str, name: str) -> tuple[subprocess.Popen, str]:
    """The server process, in its own session, its output to ``log`` (default: a new temp file)."""
    child_env = dict(os.environ if env is None else env)
    child_env.setdefault("PYTHONUNBUFFERED", "1")
    # MLflow's job runner (huey consumers for GenAI jobs: online scoring, ...) is 9 more processes this
    # project never uses.
    child_env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")
    if log is None:
        fd, log_path = tempfile.mkstemp(prefix=f"rma3c-ray-ui-{kind}-", suffix=".log")
        logf = os.fdopen(fd, "wb")
    else:
        log_path = str(log)
        logf = open(log_path, "wb")
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT,
                                env=child_env, start_new_session=True, preexec_fn=_die_with_parent)
    except OSError as e:
        logf.close()
        raise UserError(f"cannot start the {name}: {e.strerror}") from None
    finally:
        if not logf.closed:
            logf.close()  # the child holds its own copy
    return proc, log_path


def _group_members(pgid: int) -> list[int]:
    out = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[-1].split()
        if len(fields) > 2 and fields[2] == str(pgid) and fields[0] != "Z":
            out.append(int(d.name))
    return out


def stop_ui(proc: subprocess.Popen, timeout: float = 15.0, *, keep_log: bool = False) -> int | None:
    """Stop a server started by :func:`start_ui`: SIGTERM to its process group (the server and its workers),
    SIGKILL after ``timeout`` s. Returns the server's exit code. A log file that start_ui created itself (no
    ``log=``) is deleted unless ``keep_log``."""
    pgid = proc.pid  # start_new_session: the server leads its own group
    if proc.poll() is None:
        try:
            os.killpg(pgid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(5)
    # workers the leader left behind (only processes still in its group: the pgid itself may be gone)
    for sig, wait_s in ((signal.SIGTERM, timeout / 2), (signal.SIGKILL, 5.0)):
        left = _group_members(pgid)
        for pid in left:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while left and time.monotonic() < deadline:
            time.sleep(0.2)
            left = _group_members(pgid)
        if not left:
            break
    if getattr(proc, "ui_log_is_temp", False) and not keep_log:
        try:
            os.unlink(proc.ui_log)
        except OSError:
            pass
    return proc.returncode


def mlflow_runs_url(base_url: str, experiment_id: str, parent_run_id: str | None = None, *,
                    search_filter: str | None = None, order_by: str = "tags.`mlflow.runName`",
                    ascending: bool = True) -> str:
    """The MLflow (3.x) UI page that lists an experiment's runs as a table, child runs as their own rows.

    ``#/experiments/<id>`` alone opens the GenAI "Overview" page in MLflow 3.18 (no runs), and ordering by
    start time (the UI's default) folds child runs under their parent, out of the page. The runs view ordered
    by anything else (default: run name) lists every run flat. ``parent_run_id`` narrows it to one sweep's
    trials; ``search_filter`` is any MLflow search expression (ANDed with it), e.g. a view of
    dashboards/mlflow_views.json; ``order_by`` a sort key such as "metrics.`test/none/mean`".
    """
    filters = []
    if parent_run_id:
        filters.append(f"tags.`mlflow.parentRunId` = '{parent_run_id}'")
    if search_filter:
        filters.append(search_filter)
    q = {"workflowType": "machine_learning", "orderByKey": order_by, "orderByAsc": "true" if ascending else "false"}
    if filters:
        q["searchFilter"] = " and ".join(filters)
    return (f"{base_url.rstrip('/')}/#/experiments/{experiment_id}/runs?"
            f"{urllib.parse.urlencode(q, quote_via=urllib.parse.quote)}")


# ---------------------------------------------------------------------------------------------- command line

_EPILOG = """\
Both UIs have no authentication of their own and let anyone who reaches them read everything (the MLflow UI
also edits runs and serves artifacts; optuna-dashboard can delete studies). They bind 127.0.0.1 unless you
pass --expose with another --host; for access from another machine prefer an SSH tunnel
(ssh -L 5000:127.0.0.1:5000 host), and otherwise put them behind a reverse proxy with authentication and TLS.
Both UIs check the Host header (against DNS rebinding): loopback names and addresses (localhost, 127.x, [::1])
and private IP addresses (10.x, 172.16-31.x, 192.168.x, fc00::/7) pass on any port; --allowed-hosts adds the
names clients use (a name without a port passes on any port; * is a wildcard); any other Host gets 403.
"""


def add_ui_parser(sub) -> None:
    p = sub.add_parser("ui", help="MLflow UI on the tracking store (or --optuna: Optuna dashboard), on 127.0.0.1",
                       description="Start the MLflow UI (default) or optuna-dashboard (--optuna) in the foreground; "
                                   "Ctrl-C stops it.", epilog=_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_ui_arguments(p)
    p.set_defaults(func=_cmd_ui)


def _add_ui_arguments(p) -> None:
    p.add_argument("--optuna", action="store_true", help="start optuna-dashboard on --storage instead")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow backend store (default ${TRACKING_ENV}, else {DEFAULT_TRACKING_URI})")
    p.add_argument("--storage", default=None,
                   help=f"Optuna storage, with --optuna (default ${OPTUNA_ENV}, else {DEFAULT_OPTUNA_STORAGE})")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help="address to bind (default 127.0.0.1; any other address needs --expose)")
    p.add_argument("--port", type=_port, default=None, help="port (default 5000; 8080 with --optuna; 0: any free)")
    p.add_argument("--expose", action="store_true",
                   help="allow a non-loopback --host (no authentication: put it behind an authenticating proxy)")
    p.add_argument("--allowed-hosts", default=None, metavar="H[:PORT],...",
                   help="Host-header allow list (names clients use to reach the UI; * wildcards; without a port: "
                        "any port); loopback names and addresses and private IP addresses always pass, on any port")
    p.add_argument("--artifacts-destination", default=None, metavar="URI",
                   help="where the MLflow server stores proxied artifacts (default <store dir>/mlartifacts)")
    p.add_argument("--workers", type=positive_int, default=1, help="MLflow server worker processes (default 1)")
    p.add_argument("--log", default=None, help="server log file (default: a new temp file)")


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected 0..65535, got {v}")
    return v


class _Terminated(Exception):
    pass


def _on_sigterm(signum, frame):
    raise _Terminated()


def _cmd_ui(a) -> int:
    kind = "optuna" if a.optuna else "mlflow"
    if a.optuna and a.tracking_uri is not None:
        raise UserError("--tracking-uri is for the MLflow UI; with --optuna give the Optuna storage as --storage")
    if not a.optuna and a.storage is not None:
        raise UserError("--storage is the Optuna storage: add --optuna (the MLflow store is --tracking-uri)")
    if a.optuna and a.artifacts_destination is not None:
        raise UserError("--artifacts-destination applies to the MLflow UI only")
    store = a.storage if a.optuna else a.tracking_uri
    store = store or (os.environ.get(OPTUNA_ENV) or DEFAULT_OPTUNA_STORAGE if a.optuna else default_tracking_uri())
    store = reveal(store, OPTUNA_ENV if a.optuna else TRACKING_ENV)  # as printed by demo / summaries: user:***@
    port = DEFAULT_PORTS[kind] if a.port is None else a.port
    name = _NAMES[kind]
    if not is_loopback(a.host) and not a.expose:
        raise UserError(_refusal(name, a.host))
    uri, _, note = resolve_store(store, kind)  # fail fast, before anything starts
    if note:
        print(f"note: {note}", flush=True)
    if not is_loopback(a.host):
        print(f"WARNING: the {name} will listen on {a.host}:{port} WITHOUT authentication; anyone who can reach "
              f"it can read (and change) everything in {redact(uri)}. Put it behind a reverse proxy with "
              f"authentication.",
              file=sys.stderr, flush=True)
        if kind == "mlflow" and not a.allowed_hosts:
            print("WARNING: no --allowed-hosts: the MLflow UI accepts only loopback and private-IP Host headers",
                  file=sys.stderr, flush=True)
    print(f"starting the {name} on {redact(uri)} ...", flush=True)
    old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    proc = None
    try:
        proc, url = start_ui(uri, host=a.host, port=port, kind=kind, expose=a.expose,
                             allowed_hosts=a.allowed_hosts, artifacts_destination=a.artifacts_destination,
                             workers=a.workers, log=a.log)
        where = " (listening on all interfaces of this machine)" if is_wildcard(a.host) else ""
        print(f"{name} ready: {url}{where}", flush=True)
        print(f"server log: {proc.ui_log}{' (deleted on a clean stop)' if proc.ui_log_is_temp else ''}; "
              f"Ctrl-C to stop", flush=True)
        while True:
            try:
                code = proc.wait(timeout=1.0)
                break
            except subprocess.TimeoutExpired:
                continue
        print(redact(f"rma3c-ray: error: the {name} stopped on its own (exit code {code}): "
                     f"{first_error_line(_read_log(proc))} (log: {proc.ui_log})"), file=sys.stderr)
        proc.ui_log_is_temp = False  # keep it
        return 1
    except KeyboardInterrupt:
        print(f"stopping the {name} ...", flush=True)
        return 130
    except _Terminated:
        print(f"stopping the {name} ...", flush=True)
        return 0
    finally:
        if proc is not None:
            old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C / SIGTERM must not
            signal.signal(signal.SIGTERM, signal.SIG_IGN)              # leave the server half-stopped
            try:
                stop_ui(proc)
            finally:
                signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)


def main(argv: list[str] | None = None) -> int:
    """``python -m rma3c_ray.orchestration.ui [options]``: the same as ``rma3c-ray ui [options]``."""

    class _Parser(argparse.ArgumentParser):
        def error(self, message):
            raise UserError(message)

    p = _Parser(prog="rma3c-ray ui", description="Start the MLflow UI (default) or optuna-dashboard (--optuna).",
                epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_ui_arguments(p)
    try:
        return _cmd_ui(p.parse_args(argv))
    except UserError as e:
        print(f"rma3c-ray: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rma3c-ray: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
