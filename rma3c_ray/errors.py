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
