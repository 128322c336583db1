"""User-facing errors: the CLI prints them as one line and exits with code 2."""

import re

# scheme://user:password@host...: the password part, wherever such a URL appears in a text (SQLAlchemy takes any
# password without '@', '/' included); and a password given as a query parameter (?password=...)
_URL_PASSWORD = re.compile(r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*://[^\s/:@]*):(?P<pw>[^\s@]+)@")
_QUERY_PASSWORD = re.compile(r"(?i)(?P<key>[?&;](?:password|passwd|pwd)=)[^&\s]+")
REDACTED = "***"


def redact(text):
    """``text`` with the password of every URL in it replaced by ``***`` (postgresql://u:pw@h/db ->
    postgresql://u:***@h/db; ...?password=pw -> ...?password=***): for everything written down (run.json,
    sweep.json, tags, summaries) or printed (progress, errors, log records). Anything but a string is returned
    as it is."""
    if not isinstance(text, str):
        return text
    return _QUERY_PASSWORD.sub(rf"\g<key>{REDACTED}", _URL_PASSWORD.sub(rf"\g<head>:{REDACTED}@", text))


def redact_log_records() -> None:
    """Every log record made in this process from now on carries redacted text (library messages quote URLs:
    MLflow's REST errors, Tune's trial tracebacks). Called by the CLI and by the Ray tasks that train."""
    import logging

    make = logging.getLogRecordFactory()
    if getattr(make, "redacts", False):
        return

    def factory(*args, **kwargs):
        record = make(*args, **kwargs)
        msg = record.getMessage()
        if redact(msg) != msg:
            record.msg, record.args = redact(msg), None
        return record

    factory.redacts = True
    logging.setLogRecordFactory(factory)


class UserError(ValueError):
    """Bad input from the user (unknown name, bad budget, malformed file...).

    The message is always one line: control characters that came in with the user's input (a newline in a
    --set key, a value of "\x1f") are shown escaped, as repr() would; a URL's password is shown as ***."""

    def __init__(self, message="", *args):
        message = redact(message)
        if isinstance(message, str) and any(ord(c) < 32 or c == "\x7f" for c in message):
            message = "".join(c if ord(c) >= 32 and c != "\x7f" else repr(c)[1:-1] for c in message)
        super().__init__(message, *args)


class NumericalFault(RuntimeError):
    """A loss or an observation became NaN or inf: the run stops, its last good checkpoint stays."""


class CheckpointError(UserError):
    """A checkpoint that is incomplete, corrupted or fails its integrity manifest; refused before loading."""


# A KeyboardInterrupt raised inside a database client's Python code (MLflow's and Optuna's SQLAlchemy stores)
# can leave that connection holding the database's write lock: the run's own end_run(KILLED) in the finally
# block then fails on "database is locked" with a traceback, and the MLflow run stays RUNNING (seen once with
# SIGTERM mid-training on sqlite). So the interrupt waits until the main thread is out of such code.
_DATABASE_CODE = ("sqlalchemy", "sqlite3", "alembic", "mlflow.store", "optuna.storages", "psycopg", "pymysql")
_RETRY_S, _MAX_DEFERRALS = 0.02, 250  # at most 5 s: a database call that hangs must not make the process unkillable
_deferrals = {}


def _in_database_code(frame) -> bool:
    while frame is not None:
        if frame.f_globals.get("__name__", "").startswith(_DATABASE_CODE):
            return True
        frame = frame.f_back
    return False


def raise_interrupt(signum, frame) -> None:
    """Signal handler (SIGINT / SIGTERM in the main thread): KeyboardInterrupt, except while database client
    code runs there (see above): then the same signal comes again ``_RETRY_S`` later, until it is out."""
    import signal
    import threading

    n = _deferrals.get(signum, 0)
    if n < _MAX_DEFERRALS and _in_database_code(frame):
        _deferrals[signum] = n + 1
        t = threading.Timer(_RETRY_S, signal.pthread_kill, (threading.main_thread().ident, signum))
        t.daemon = True
        t.start()
        return
    _deferrals.pop(signum, None)
    raise KeyboardInterrupt
