"""MLflow helpers shared by the commands: the store's URI, its experiment, the owner of a run.

Runs whose process died: a run records the host and pid that drive it; any later command on that host
that opens the experiment marks the RUNNING runs of dead processes FAILED, so no run stays RUNNING forever.
(``--resume`` reopens such a run: FAILED -> RUNNING -> FINISHED.)

MLflow itself is imported where it is used: the CLI imports this module to build its parsers, and importing
MLflow takes seconds.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import subprocess
from pathlib import Path
from urllib.parse import urlparse

from rma3c_ray.errors import REDACTED, UserError, redact

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"
DEFAULT_EXPERIMENT = "rma3c-ray"
HOST_TAG, PID_TAG = "rma3c.host", "rma3c.pid"


TRACKING_ENV, OPTUNA_ENV = "MLFLOW_TRACKING_URI", "OPTUNA_STORAGE"  # where a URL with a password is given


def reveal(shown: str, env: str = TRACKING_ENV, what: str = "the MLflow store") -> str:
    """The real URL behind ``shown`` as it was written down: ``shown`` itself when nothing was redacted, else
    the value of the environment variable ``env`` (which must redact to ``shown``). Secrets travel to processes
    through the environment, never through arguments or files."""
    if REDACTED not in shown:  # nothing was masked (user:***@ or ?password=***)
        return shown
    real = os.environ.get(env, "")
    if real and redact(real) == shown:
        return real
    raise UserError(f"{what} is {shown}: its password is not stored; set {env} to that URL (with its password)")


def default_tracking_uri() -> str:
    """``$MLFLOW_TRACKING_URI`` (MLflow's own variable; the way to give a store with a password without it
    showing in ``ps``), else sqlite:///mlflow.db."""
    return os.environ.get(TRACKING_ENV) or DEFAULT_TRACKING_URI


def export_secret(uri: str, env: str = TRACKING_ENV) -> None:
    """A URL with a password, given as an argument: put it in this process's environment too, so that the Ray
    workers it starts (they inherit it) can ``reveal`` the redacted form they are handed."""
    if redact(uri) != uri:
        os.environ[env] = uri


def absolute_uri(uri: str) -> str:
    """``sqlite:///rel.db`` -> ``sqlite:////abs/rel.db``: runs and their evaluations may use other working dirs."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri[len(prefix):].startswith("/"):
        return prefix + str(Path(uri[len(prefix):]).resolve())
    return uri


PROBE_S = 5  # a store that does not answer within this is refused (MLflow's clients retry for minutes)
_CONNECT_TIMEOUT = {"postgresql": "connect_timeout", "mysql": "connect_timeout", "mariadb": "connect_timeout"}


def check_tracking_server(uri: str) -> None:
    """A tracking store that does not accept connections is refused within seconds, in one line: an http(s)
    server by a TCP connect, a database (PostgreSQL, MySQL) by a real connect with a short timeout (MLflow's
    store would retry with backoff for about 100 s, printing a warning each time, even for a wrong password)."""
    u = urlparse(uri)
    if u.scheme in ("http", "https"):
        port = u.port or (443 if u.scheme == "https" else 80)
        try:
            socket.create_connection((u.hostname or "", port), timeout=PROBE_S).close()
        except OSError as e:
            raise UserError(f"MLflow tracking URI {uri!r} is not usable: {e.strerror or e}") from None
    elif u.scheme.split("+")[0] in _CONNECT_TIMEOUT:
        probe_database(uri, "MLflow tracking URI")


def probe_database(uri: str, what: str) -> None:
    """Connect to the database ``uri`` names, once, within ``PROBE_S`` seconds: a closed port, a wrong password,
    a missing database or driver is a one-line UserError (``what`` names the store)."""
    import sqlalchemy  # deferred: SQLAlchemy is slow to import

    try:
        url = sqlalchemy.engine.make_url(uri)
        dialect = url.get_backend_name()
        if url.host and url.host != "localhost" or url.port:  # a socket path needs no TCP probe
            socket.create_connection((url.host or "127.0.0.1", url.port or _DEFAULT_PORT.get(dialect, 0)),
                                     timeout=PROBE_S).close()
        arg = _CONNECT_TIMEOUT.get(dialect)
        engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool,
                                          connect_args={arg: PROBE_S} if arg else {})
        try:
            with engine.connect():
                pass
        finally:
            engine.dispose()
    except OSError as e:
        raise UserError(f"{what} {uri!r} is not usable: {e.strerror or e}") from None
    except Exception as e:  # noqa: BLE001 - a driver's error: bad password, no such database, no driver
        msg = str(getattr(e, "orig", None) or e).strip().splitlines()
        raise UserError(f"{what} {uri!r} is not usable: {(msg[0] if msg else type(e).__name__)[:200]}") from None


_DEFAULT_PORT = {"postgresql": 5432, "mysql": 3306, "mariadb": 3306}


# MLflow 3's UI opens an experiment without this tag in its GenAI view ("send your first trace"); with it, on
# its runs (the UI's own tag and value for a model-training experiment)
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


@contextlib.contextmanager
def store_init_lock(uri: str):
    """Held while a process opens an sqlite store for the first time: MLflow creates and migrates a new file's
    tables on first use, and two processes doing that at once break it (seen: two ``train`` started together on
    a fresh ``mlflow.db``: ``duplicate column name: step``). A lock file beside the database; other stores
    guard themselves."""
    prefix = "sqlite:///"
    if not uri.startswith(prefix) or uri[len(prefix):] in ("", ":memory:"):
        yield
        return
    lock = Path(uri[len(prefix):].split("?")[0] + ".init-lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def get_or_create_experiment(client, name: str) -> str:
    """The id of experiment ``name``, made (as a model-training experiment) when missing."""
    from mlflow.exceptions import MlflowException  # deferred: MLflow is slow to import

    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return client.create_experiment(name, tags=EXPERIMENT_KIND)
    except MlflowException:  # made by another process in between (drivers started together)
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def open_experiment(uri: str, name: str):
    """(client, experiment id) of experiment ``name`` in the store ``uri``, made when missing; an unreachable
    or invalid store is a one-line UserError."""
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    check_tracking_server(uri)
    try:
        with store_init_lock(uri):
            client = MlflowClient(uri)
            return client, get_or_create_experiment(client, name)
    except Exception as e:  # noqa: BLE001 - an unreachable or invalid store is bad input
        raise UserError(f"MLflow tracking URI {uri!r} is not usable: "
                        f"{str(e).strip().splitlines()[0][:200]}") from None


def owner_tags() -> dict:
    return {HOST_TAG: socket.gethostname(), PID_TAG: str(os.getpid())}


GIT_COMMIT_TAG, GIT_DIRTY_TAG = "git_commit", "git_dirty"


def code_version(package_dir: str | Path | None = None, prefix: str = "") -> dict:
    """MLflow tags of the code a run trains with: {git_commit: full sha of the checkout holding the package,
    git_dirty: "true" / "false" (uncommitted changes, ``git status --porcelain``)}; "unknown" for both without
    git or outside a checkout (an installed wheel). Never raises: a result without a version says so, a run
    does not fail for it. ``prefix``: another pair of tags (a resume by other code)."""
    where = Path(package_dir) if package_dir is not None else Path(__file__).resolve().parents[1]
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0", "LC_ALL": "C"}  # status takes no index lock

    def git(*args, ok=(0,)):
        try:
            r = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True, timeout=10,
                               env=env, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout if r.returncode in ok else None

    unknown = {prefix + GIT_COMMIT_TAG: "unknown", prefix + GIT_DIRTY_TAG: "unknown"}
    sha = (git("rev-parse", "HEAD") or "").strip()
    if len(sha) < 40 or any(c not in "0123456789abcdef" for c in sha):
        return unknown
    if git("check-ignore", "-q", str(where)) is not None:  # an install in a venv inside some checkout: not its code
        return unknown
    status = git("status", "--porcelain")
    dirty = "unknown" if status is None else ("true" if status.strip() else "false")
    return {prefix + GIT_COMMIT_TAG: sha, prefix + GIT_DIRTY_TAG: dirty}


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def close_dead_runs(client, experiment_id: str, keep: str | None = None) -> list[str]:
    """Mark FAILED the RUNNING runs of ``experiment_id`` driven by a process of this host that no longer exists."""
    host = socket.gethostname()
    closed = []
    runs = client.search_runs([experiment_id], "attributes.status = 'RUNNING'", max_results=50000)
    for r in runs:
        tags = r.data.tags
        if r.info.run_id == keep or tags.get(HOST_TAG) != host or not tags.get(PID_TAG, "").isdigit():
            continue
        pid = int(tags[PID_TAG])
        if not pid_alive(pid):
            client.set_tag(
                r.info.run_id,
                "failure_reason",
                f"its process {pid} on {host} ended without closing the run (killed?); resume it with --resume",
            )
            client.set_terminated(r.info.run_id, "FAILED")
            closed.append(r.info.run_id)
    return closed


def checkpoint_of_run(run_id: str, tracking_uri: str | None) -> str:
    """The final checkpoint a finished ``rma3c-ray train`` run recorded in its ``checkpoint_path`` tag."""
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    uri = absolute_uri(tracking_uri or default_tracking_uri())
    try:
        run = MlflowClient(uri).get_run(run_id)
    except Exception as e:  # noqa: BLE001 - unknown id, unusable store
        raise UserError(f"no MLflow run {run_id!r} in {uri}: {str(e).strip().splitlines()[0][:160]}") from None
    path = run.data.tags.get("checkpoint_path")
    if not path:
        raise UserError(f"MLflow run {run_id} has no final checkpoint (status {run.info.status}); "
                        "evaluate a finished training, or use --run-dir for its latest checkpoint")
    return path
