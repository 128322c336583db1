"""optuna-dashboard behind a Host-header check, with its storage URL taken from the environment.

``rma3c-ray ui --optuna`` runs this module as the server process (``python -m
rma3c_ray.orchestration.dashboard_server --host H --port P [--allowed-hosts ...]``) instead of the plain
``optuna-dashboard`` command, for two reasons:

- optuna-dashboard answers any Host header, so a web page on a rebinding DNS name could reach a dashboard on
  127.0.0.1 and delete studies. This wrapper applies the MLflow UI's rule: loopback names and private IP
  addresses (with any port) pass, plus the patterns of ``--allowed-hosts`` (``fnmatch`` wildcards); any other
  Host gets 403.
- the storage URL may hold a database password: it comes from ``$RMA3C_RAY_UI_STORE``, never from the command
  line, where ``ps`` would show it.
"""

from __future__ import annotations

import argparse
import fnmatch
import ipaddress
import os
import socket
import sys
from socketserver import ThreadingMixIn
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

STORE_ENV = "RMA3C_RAY_UI_STORE"
_LOOPBACK = {"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"}


def split_host(header: str) -> str:
    """The host name of a Host header, without port or IPv6 brackets, lower case."""
    h = header.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def host_allowed(header: str | None, allowed: list[str]) -> bool:
    """The MLflow UI's rule: loopback names and private IP literals pass; then the ``allowed`` patterns,
    matched against the whole header (name:port) and the bare name."""
    if not header:
        return False
    name = split_host(header)
    if name in _LOOPBACK:
        return True
    try:
        ip = ipaddress.ip_address(name)
        if ip.is_loopback or ip.is_private:
            return True
    except ValueError:
        pass
    h = header.strip().lower()
    return any(fnmatch.fnmatchcase(h, p.lower()) or fnmatch.fnmatchcase(name, p.lower()) for p in allowed)


class HostCheck:
    """WSGI middleware: 403 for a request whose Host header ``host_allowed`` refuses."""

    def __init__(self, app, allowed: list[str]):
        self.app, self.allowed = app, list(allowed)

    def __call__(self, environ, start_response):
        if not host_allowed(environ.get("HTTP_HOST"), self.allowed):
            body = b"Invalid Host header (rma3c-ray ui --allowed-hosts)\n"
            start_response("403 Forbidden", [("Content-Type", "text/plain"), ("Content-Length", str(len(body)))])
            return [body]
        return self.app(environ, start_response)


class _Server(ThreadingMixIn, WSGIServer):
    daemon_threads = True


class _Server6(_Server):
    address_family = socket.AF_INET6


class _QuietHandler(WSGIRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        sys.stderr.write("%s - %s\n" % (self.address_string(), format % args))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dashboard_server")
    p.add_argument("--host", required=True)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--allowed-hosts", default="")
    a = p.parse_args(argv)
    storage = os.environ.get(STORE_ENV)
    if not storage:
        print(f"error: ${STORE_ENV} names no Optuna storage", file=sys.stderr)
        return 2
    from optuna_dashboard import wsgi  # deferred: only the server process needs it

    app = HostCheck(wsgi(storage), [h for h in a.allowed_hosts.split(",") if h])
    server_class = _Server6 if ":" in a.host else _Server
    httpd = make_server(a.host, a.port, app, server_class=server_class, handler_class=_QuietHandler)
    print(f"optuna-dashboard listening on {a.host}:{a.port}", file=sys.stderr, flush=True)
    httpd.serve_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
