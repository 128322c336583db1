"""User-facing errors: the CLI prints them as one line and exits with code 2."""

import logging
import os
import re
import signal
import threading
from urllib.parse import quote, quote_plus, unquote, unquote_plus

REDACTED = "***"
SECRET_ENVS = ("MLFLOW_TRACKING_URI", "OPTUNA_STORAGE")  # where a URL with a password is given (runs.tracking)
_MIN_SECRET = 4  # a shorter password is masked inside its URL only: masking "ab" in every text would garble it

# A URL inside a text (an error message, a traceback) ends where the text does not say: the password runs from
# the user's ':' to the '@' that the host follows (any characters but a newline and '/'; '@' too, as urllib
# takes the last '@' of the authority). A URL given whole (the store URLs this process was handed) is parsed
# instead, and its password, in every spelling, is masked wherever it appears: see remember_secrets.
_TEXT_URL_PASSWORD = re.compile(
    r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*://[^\s/:@]*):(?P<pw>[^\n/]{1,200}?)@(?=[^\s@/]*(?:[\s/'\"?#),;]|$))")
_QUERY_PASSWORD = re.compile(r"(?i)(?P<key>[?&;](?:password|passwd|pwd)=)[^&;\s]+")
_QUERY_KEYS = ("password", "passwd", "pwd")
_WHOLE_URL = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://(?P<rest>[^\n]*)", re.S)
_secrets: set[str] = set()
_env_seen: dict = {}


def url_password_spans(url: str) -> list[tuple[int, int]]:
    """Where the passwords of ``url`` (one whole URL) lie in it, as the libraries that read such URLs parse it:
    SQLAlchemy for a database URL (user ``[^:/]*``, password up to the first '@', '/' included), urllib (the
    authority's last '@', so '@' and spaces included) and query parameters password / passwd / pwd (to the next
    '&' or ';')."""
    m = _WHOLE_URL.fullmatch(url)
    if not m:
        return []
    start, rest, spans = m.start("rest"), m["rest"], []
    user = re.match(r"[^:/@]*:", rest)
    if user:
        web = m["scheme"].lower() in ("http", "https")
        ends = [-1 if web else rest.find("@", user.end())]  # SQLAlchemy (a database URL): the first '@'
        netloc = re.split(r"[/?#]", rest, maxsplit=1)[0]
        if "@" in netloc and ":" in netloc.rpartition("@")[0]:
            ends.append(netloc.rindex("@"))  # urllib: the authority's last '@'
        end = max(ends)
        if end >= user.end():
            spans.append((start + user.end(), start + end))
    q = rest.find("?", spans[-1][1] - start if spans else 0)
    if q >= 0:
        pos = start + q + 1
        for part in re.split(r"([&;])", url[pos:]):
            key, eq, _ = part.partition("=")
            if eq and key.lower() in _QUERY_KEYS and len(part) > len(key) + 1:
                spans.append((pos + len(key) + 1, pos + len(part)))
            pos += len(part)
    return spans


def _mask_whole(url: str) -> str:
    for a, b in sorted(url_password_spans(url), reverse=True):
        url = url[:a] + REDACTED + url[b:]
    return url


def remember_secrets(*texts) -> None:
    """The passwords of these URLs are masked from now on in every text this process redacts, in each spelling
    they may be quoted in (as given, %-decoded, %-encoded): a password with spaces or '@' that a library prints
    inside a longer message cannot be told from the text around it. Called for the command line and the
    store variables (and by ``redact`` for those variables, so Ray workers, which inherit them, mask too)."""
    for text in texts:
        if not isinstance(text, str):
            continue
        for a, b in url_password_spans(text):
            raw = text[a:b]
            for form in (raw, unquote(raw), unquote_plus(raw), quote(unquote(raw), safe=""),
                         quote_plus(unquote(raw))):
                if len(form) >= _MIN_SECRET and form != REDACTED:
                    _secrets.add(form)


def _remember_env() -> None:
    for env in SECRET_ENVS:
        v = os.environ.get(env)
        if v and _env_seen.get(env) != v:
            _env_seen[env] = v
            remember_secrets(v)


def redact(text):
    """``text`` with every password in it replaced by ``***``: of a URL given whole, parsed (postgresql://u:a
    b@h/db -> postgresql://u:***@h/db; ...?password=pw -> ...?password=***); of URLs inside a longer text, by
    pattern; and every password this process was handed (``remember_secrets``), wherever it appears. For
    everything written down (run.json, sweep.json, tags, summaries) or printed (progress, errors, log records).
    Anything but a string is returned as it is."""
    if not isinstance(text, str):
        return text
    _remember_env()
    if _WHOLE_URL.fullmatch(text):
        text = _mask_whole(text)
    for s in sorted(_secrets, key=len, reverse=True):
        if s in text:
            text = text.replace(s, REDACTED)
    text = _TEXT_URL_PASSWORD.sub(rf"\g<head>:{REDACTED}@", text)
    return _QUERY_PASSWORD.sub(rf"\g<key>{REDACTED}", text)


def redact_log_records() -> None:
    """Every log record made in this process from now on carries redacted text (library messages quote URLs:
    MLflow's REST errors, Tune's trial tracebacks). Called by the CLI and by the Ray tasks that train."""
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
    n = _deferrals.get(signum, 0)
    if n < _MAX_DEFERRALS and _in_database_code(frame):
        _deferrals[signum] = n + 1
        t = threading.Timer(_RETRY_S, signal.pthread_kill, (threading.main_thread().ident, signum))
        t.daemon = True
        t.start()
        return
    _deferrals.pop(signum, None)
    raise KeyboardInterrupt
