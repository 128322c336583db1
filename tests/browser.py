"""Test helpers for web UIs: a real headless Chromium that runs the page's JavaScript, and the listening
addresses of a port (from /proc/net, no psutil needed).

    dom = render(mlflow_runs_url(url, exp_id), tmp_path / "runs.png", expect=["trial-a", "trial-b"])

The MLflow UI (3.18) is a React single-page app: the HTML the server sends holds no run names; they appear
once its scripts fetched them. ``render`` lets Chromium run them for ``wait_ms`` of *virtual* time (Chromium
fast-forwards timers, and waits for network fetches, within that budget), then dumps the DOM and takes a
screenshot, in one Chromium run. Use :func:`rma3c_ray.orchestration.ui.mlflow_runs_url` for the page:
``#/experiments/<id>``
alone opens MLflow 3.18's GenAI "Overview" page, which lists no runs, and the default order folds child runs
(a sweep's trials) under their parent, out of the DOM.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable

CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


class BrowserError(RuntimeError):
    """Chromium is missing, failed, or timed out."""


def find_chromium() -> str:
    """The headless-capable browser: $CHROMIUM if set, else the first of CHROMIUM_CANDIDATES on PATH."""
    env = os.environ.get("CHROMIUM")
    if env:
        if shutil.which(env):
            return shutil.which(env)
        raise BrowserError(f"CHROMIUM={env!r} is not an executable")
    for name in CHROMIUM_CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    raise BrowserError("no Chromium found (looked for " + ", ".join(CHROMIUM_CANDIDATES) + " on PATH, and "
                       "$CHROMIUM): install it, e.g. `apt-get install chromium` as .ci/setup does when run as root")


_NOISE = re.compile(r"dbus|Fontconfig|unexpected operator|GPU|gpu_|viz_main|sandbox|Gtk|ALSA|"
                    r"libva|Floss|bluez|MESA|egl|object_proxy|bus\.cc|bytes written to file|"
                    r"DevTools listening|Trying to load the allocator", re.I)


def _diagnostic(stderr: str) -> str:
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip() and not _NOISE.search(ln)]
    return " | ".join(lines[-3:])[:500] if lines else "(no diagnostic output)"


def _run_chromium(args: list[str], timeout_s: float) -> tuple[int, str, str]:
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # its renderer/zygote children share the group
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise BrowserError(f"Chromium did not finish within {timeout_s:.0f} s on {args[-1]}") from None
    finally:
        try:  # renderer processes that outlive the browser process
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    return proc.returncode, out.decode(errors="replace"), err.decode(errors="replace")


def render(url: str, screenshot: Path | str, wait_ms: int = 15000, window: str = "1400,1000", *,
           timeout_s: float | None = None, expect: Iterable[str] = (), retries: int = 1) -> str:
    """Load ``url`` in headless Chromium, let its JavaScript run for ``wait_ms`` ms of virtual time, save a PNG
    screenshot (``window`` = "WIDTH,HEIGHT") to ``screenshot`` and return the DOM as HTML.

    A fresh browser profile each call (no localStorage carried over between pages or tests). With ``expect``,
    a DOM that lacks one of those strings is rendered again (up to ``retries`` times, doubling ``wait_ms``): on a
    loaded machine the app can still be fetching when the budget runs out. The caller asserts on the result.
    BrowserError if Chromium is missing, fails, times out or writes no screenshot.
    """
    chromium = find_chromium()
    shot = Path(screenshot).resolve()
    shot.parent.mkdir(parents=True, exist_ok=True)
    expect = list(expect)
    dom = ""
    for attempt in range(retries + 1):
        budget = int(wait_ms * (2 ** attempt))
        limit = timeout_s if timeout_s is not None else budget / 1000 * 4 + 60
        if shot.exists():
            shot.unlink()
        with tempfile.TemporaryDirectory(prefix="rma3c-chromium-") as profile:
            args = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--hide-scrollbars", "--mute-audio", f"--user-data-dir={profile}",
                    f"--virtual-time-budget={budget}", f"--window-size={window}", f"--screenshot={shot}",
                    "--dump-dom", url]
            rc, dom, err = _run_chromium(args, limit)
        if rc != 0:
            raise BrowserError(f"Chromium exited with code {rc} on {url}: {_diagnostic(err)}")
        if not shot.is_file() or shot.stat().st_size == 0:
            raise BrowserError(f"Chromium wrote no screenshot to {shot}: {_diagnostic(err)}")
        if not dom.strip():
            raise BrowserError(f"Chromium dumped an empty DOM for {url}: {_diagnostic(err)}")
        if all(s in dom for s in expect):
            break
    return dom


def visible_text(dom: str) -> str:
    """The DOM's text without scripts, styles and tags (whitespace collapsed)."""
    t = re.sub(r"<(script|style|noscript)\b.*?</\1>", " ", dom, flags=re.S | re.I)
    t = re.sub(r"<[^>]+>", " ", t)
    t = t.replace("&nbsp;", " ").replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">")
    return re.sub(r"\s+", " ", t).strip()


# ------------------------------------------------------------------------------------ listening sockets

def _decode(hex_addr: str) -> str:
    if len(hex_addr) == 8:
        return socket.inet_ntop(socket.AF_INET, struct.pack("<I", int(hex_addr, 16)))
    raw = b"".join(struct.pack("<I", int(hex_addr[i:i + 8], 16)) for i in range(0, 32, 8))
    return socket.inet_ntop(socket.AF_INET6, raw)


def listen_addresses(port: int) -> set[str]:
    """The local addresses with a TCP socket LISTENing on ``port`` (IPv4 and IPv6), e.g. {"127.0.0.1"};
    "0.0.0.0" / "::" mean every interface. Linux only (reads /proc/net/tcp and /proc/net/tcp6)."""
    out = set()
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) < 4 or parts[3] != "0A":  # 0A = LISTEN
                continue
            addr, p = parts[1].rsplit(":", 1)
            if int(p, 16) == port:
                out.add(_decode(addr))
    return out


def is_loopback_only(addresses: Iterable[str]) -> bool:
    import ipaddress

    addrs = list(addresses)
    return bool(addrs) and all(ipaddress.ip_address(a).is_loopback or
                               (a.startswith("::ffff:") and ipaddress.ip_address(a[7:]).is_loopback)
                               for a in addrs)
