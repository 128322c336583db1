"""optuna-dashboard behind a Host-header check, with its storage URL taken from the environment.

``rma3c-ray ui --optuna`` runs this module as the server process (``python -m
rma3c_ray.orchestration.dashboard_server --host H --port P [--allowed-hosts ...]``) instead of the plain
``optuna-dashboard`` command, for two reasons:

- optuna-dashboard answers any Host header, so a web page on a rebinding DNS name could reach a dashboard on
  127.0.0.1 and delete studies. This wrapper applies the Host-header rule of both UIs (``host_patterns``, which
  ``rma3c-ray ui`` also hands to the MLflow server as its ``--allowed-hosts``); any other Host gets 403.
- the storage URL may hold a database password: it comes from ``$RMA3C_RAY_UI_STORE``, never from the command
  line, where ``ps`` would show it.
"""

from __future__ import annotations

import argparse
import fnmatch
import ipaddress
import os
import re
import socket
import sys
from socketserver import ThreadingMixIn
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

STORE_ENV = "RMA3C_RAY_UI_STORE"

# ---- the Host-header rule of both UIs (against DNS rebinding), as one list of patterns
# Loopback names and addresses and private IP addresses pass on any port: localhost (and the other loopback names
# of /etc/hosts), 127.0.0.0/8 and [::1]; the RFC 1918 ranges 10/8, 172.16/12, 192.168/16 and the RFC 4193 range
# fc00::/7 (as Host headers write IPv6 addresses: in brackets, e.g. [fd12::1]:8080). Nothing else does
# (0.0.0.0, link-local and public addresses, other names), unless it matches a pattern of --allowed-hosts.
LOOPBACK_NAMES = ("localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback", "[::1]")
IP_PATTERNS = ("127.*", "10.*", "192.168.*", *(f"172.{i}.*" for i in range(16, 32)),  # any port: * takes it
               "[[]f[cd][0-9a-f][0-9a-f]:*")
# a pattern shaped like an IPv4 prefix ("10.*", "192.168.*:5000") matches IPv4 addresses only, not the host
# name 10.example.org: MLflow's own rule (mlflow.server.security_utils), which the MLflow UI applies to this list
_IPV4_PREFIX_GLOB = re.compile(r"(?:[0-9]+\.)+\*(?:\.(?:[0-9]+|\*))*(?::[0-9*]+)?")


def _any_port(pattern: str) -> str:
    """``pattern`` on any port: a literal name is escaped for fnmatch first (``[::1]`` -> ``[[]::1]:*``)."""
    return (pattern if "*" in pattern else re.sub(r"([\[?])", r"[\1]", pattern)) + ":*"


def _has_port(pattern: str) -> bool:
    return "]:" in pattern if pattern.startswith("[") else ":" in pattern


def host_patterns(allowed=()) -> list[str]:
    """The Host-header allow list of both UIs: the loopback names and addresses and the private IP ranges above,
    on any port, then the ``allowed`` patterns (``--allowed-hosts``, lower-cased; a pattern without a port also
    passes on any port). A pattern with ``*`` is an ``fnmatch`` wildcard, any other is compared whole (name or
    name:port). The Optuna wrapper matches Host headers against this list (``host_allowed``); ``rma3c-ray ui``
    passes it to the MLflow server as ``--allowed-hosts``, whose matcher is the same."""
    out = [p for name in LOOPBACK_NAMES for p in (name, _any_port(name))] + list(IP_PATTERNS)
    for p in allowed or ():
        p = p.strip().lower()
        if p:
            out += [p] if _has_port(p) else [p, _any_port(p)]
    return list(dict.fromkeys(out))


def _is_ipv4(text: str) -> bool:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return True


def _matches(host: str, pattern: str) -> bool:
    """MLflow's matcher (``mlflow.server.security_utils.is_allowed_host_header``): whole-string comparison, or
    fnmatch for a pattern with ``*``, an IPv4-prefix pattern matching IPv4 addresses only."""
    if "*" not in pattern:
        return host == pattern
    if not fnmatch.fnmatchcase(host, pattern):
        return False
    return _is_ipv4(host.partition(":")[0]) if _IPV4_PREFIX_GLOB.fullmatch(pattern) else True


def host_allowed(header: str | None, allowed=()) -> bool:
    """Whether a request with this Host header passes the rule of both UIs (``host_patterns``). The header is
    compared as sent (browsers send host names in lower case), as the MLflow server compares it."""
    if not header:
        return False
    header = header.strip()
    return any(_matches(header, p) for p in host_patterns(allowed))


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
