"""User-facing errors: the CLI prints them as one line and exits with code 2."""

import re

# scheme://user:password@host...: the password part, wherever such a URL appears in a text
_URL_PASSWORD = re.compile(r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*://[^\s/:@]*):(?P<pw>[^\s/@]+)@")
REDACTED = "***"


def redact(text):
    """``text`` with the password of every URL in it replaced by ``***`` (postgresql://u:pw@h/db ->
    postgresql://u:***@h/db): for everything written down (run.json, sweep.json, tags, summaries) or printed
    (progress, errors). Anything but a string is returned as it is."""
    return _URL_PASSWORD.sub(rf"\g<head>:{REDACTED}@", text) if isinstance(text, str) else text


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
