"""What ``rma3c-ray ui`` checks before it starts a server: the host and port it binds, the store it opens (an
MLflow or Optuna store that exists and is one), and the first line worth showing of a server that failed."""

from __future__ import annotations

import ipaddress
import os
import re
import socket
import sqlite3
import urllib.parse
from pathlib import Path

from rma3c_ray.errors import UserError


DEFAULT_HOST = "127.0.0.1"


_SQLITE_MAGIC = b"SQLite format 3\x00"


_LOOPBACK_NAMES = {"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"}


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and the localhost names; anything else (0.0.0.0, ::, other IPs, host names)
    is reachable from other machines."""
    h = host.strip().strip("[]").lower()
    if h in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    try:
        return ipaddress.ip_address(host.strip("[]")).is_unspecified
    except ValueError:
        return False


def url_host(host: str) -> str:
    """The host to put in a URL that reaches a server bound to ``host`` from this machine."""
    h = host.strip("[]")
    if is_wildcard(h):
        return "127.0.0.1" if ":" not in h else "[::1]"
    return f"[{h}]" if ":" in h else h


def _family(host: str) -> int:
    return socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET


def check_port(host: str, port: int) -> None:
    """UserError if something already listens on host:port (SO_REUSEADDR: TIME_WAIT sockets don't count, as
    for the servers themselves)."""
    h = host.strip("[]")
    try:
        infos = socket.getaddrinfo(h, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise UserError(f"cannot resolve host {host!r}: {e.strerror}") from None
    fam, _, _, _, addr = infos[0]
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as e:
            if e.errno in (98, 48):  # EADDRINUSE (Linux, macOS)
                raise UserError(f"port {port} on {host} is already in use (choose another with --port)") from None
            raise UserError(f"cannot bind {host}:{port}: {e.strerror}") from None


def free_port(host: str = DEFAULT_HOST) -> int:
    """A port nothing listens on right now (the OS's pick)."""
    with socket.socket(_family(host), socket.SOCK_STREAM) as s:
        s.bind((host.strip("[]"), 0))
        return s.getsockname()[1]


def sqlite_path(uri: str) -> Path | None:
    """The file of a sqlite:/// URI (relative paths as SQLAlchemy reads them: from the current directory)."""
    if not uri.startswith("sqlite:"):
        return None
    rest = uri[len("sqlite:"):]
    if not rest.startswith("///"):
        raise UserError(f"malformed SQLite URI {uri!r}: expected sqlite:///relative.db or sqlite:////abs/path.db")
    path = rest[3:].split("?", 1)[0]
    if path in ("", ":memory:"):
        raise UserError(f"{uri!r} is an in-memory database: the UI needs a store on disk")
    return Path(path).expanduser().resolve()


def sqlite_tables(db: Path, uri: str) -> set[str]:
    try:
        con = sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True)
        try:
            return {r[0] for r in con.execute("select name from sqlite_master where type = 'table'")}
        finally:
            con.close()
    except sqlite3.Error as e:
        raise UserError(f"unusable store {uri}: {e}") from None


def resolve_store(uri: str, kind: str = "mlflow") -> tuple[str, Path | None, str | None]:
    """Check a tracking URI / Optuna storage URL before starting a server on it.

    Returns (uri to pass to the server, sqlite file or None, note or None); relative sqlite paths become
    absolute. UserError with one line for a store that cannot work (missing directory, not a database, ...).
    """
    uri = (uri or "").strip()
    if not uri:
        raise UserError("empty store URI")
    scheme = urllib.parse.urlsplit(uri).scheme.lower() if "://" in uri or uri.startswith("sqlite:") else ""
    if kind == "mlflow" and scheme in ("http", "https"):
        raise UserError(f"{uri} is already an MLflow server: open it in a browser (the UI needs the backend store "
                        f"itself, e.g. sqlite:///mlflow.db or postgresql://...)")
    db = sqlite_path(uri)
    note = None
    if db is not None:
        if not db.parent.is_dir():
            raise UserError(f"unusable store {uri}: directory {db.parent} does not exist")
        if db.exists():
            if not db.is_file():
                raise UserError(f"unusable store {uri}: {db} is not a file")
            try:
                with open(db, "rb") as f:
                    head = f.read(16)
            except OSError as e:
                raise UserError(f"unusable store {uri}: cannot read {db}: {e.strerror}") from None
            if head and head != _SQLITE_MAGIC:
                raise UserError(f"unusable store {uri}: {db} is not an SQLite database")
            tables = sqlite_tables(db, uri)
            want, what = ("experiments", "an MLflow store") if kind == "mlflow" else ("studies", "an Optuna storage")
            if (tables or kind == "optuna") and want not in tables:
                # e.g. the Optuna file given as the MLflow store: MLflow would add its tables to it
                found = ", ".join(sorted(tables)[:5]) or "no tables"
                raise UserError(f"{db} is not {what} (it holds {found})")
        elif kind == "optuna":
            raise UserError(f"no Optuna storage at {db} (run rma3c-ray tune first, or pass --storage)")
        else:
            note = f"{db} does not exist yet: MLflow creates an empty store there"
        if not os.access(db.parent, os.W_OK):
            note = f"{db.parent} is not writable: the UI can read, but not change, the store"
        return f"sqlite:///{db}", db, note
    if kind == "mlflow" and scheme in ("", "file"):
        path = Path(urllib.parse.urlsplit(uri).path if scheme == "file" else uri).expanduser().resolve()
        if not path.is_dir():
            raise UserError(f"unusable store {uri}: directory {path} does not exist")
        return path.as_uri(), None, None
    return uri, None, None


_CLICK_ERROR = re.compile(r"^Error:\s*(.+)$")


_EXC_LINE = re.compile(r"^([A-Za-z_][\w.]*(?:Error|Exception|Exit|Interrupt|Fault))(?::\s*(.*))?$")


_LOG_PREFIX = re.compile(r"^(\[[^\]]*\]\s*|\d{4}[-/]\d\d[-/]\d\d[ T][\d:.,]+\s*(\+\d{4}\s*)?)+")


_NOISE = re.compile(r"security middleware|deprecat|warning|^\s*(from|import)\s|^\s*\^+\s*$", re.I)


def first_error_line(text: str) -> str:
    """The line of a server's output that says why it stopped: click's ``Error: ...``, else a traceback's
    exception (short class name + message), else the first line that says error/failed/cannot, else the last."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in lines:
        m = _CLICK_ERROR.match(ln)
        if m:
            return m.group(1)[:300]
    if any(ln.startswith("Traceback (most recent call last)") for ln in lines):
        for ln in reversed(lines):
            m = _EXC_LINE.match(ln)
            if m:
                name = m.group(1).rsplit(".", 1)[-1]
                msg = (m.group(2) or "").strip()
                return (f"{name}: {msg}" if msg else name)[:300]
    for ln in lines:
        bare = _LOG_PREFIX.sub("", ln)
        if _NOISE.search(bare):
            continue
        if re.search(r"\b(error|failed|cannot|can't|unable|refused|in use|errno)\b", bare, re.I):
            return bare[:300]
    return _LOG_PREFIX.sub("", lines[-1])[:300] if lines else "no output"
