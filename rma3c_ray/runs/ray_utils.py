"""Connecting to Ray: a local cluster by default, or an existing one, with a one-line error when unreachable."""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading

from rma3c_ray.errors import UserError


def _host_port(address: str) -> tuple[str, int] | None:
    addr = address.removeprefix("ray://")
    host, sep, port = addr.rpartition(":")
    if not sep or not host:
        raise UserError(f"Ray address must be auto, host:port or ray://host:port, got {address!r}")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        raise UserError(f"Ray address {address!r}: port {port!r} is not a number") from None


def init_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """``ray.init`` unless already connected. A host:port that does not accept connections is refused within
    seconds (Ray itself would retry for minutes)."""
    import ray  # here, not at the top: the CLI imports this module to build its parsers (seconds of start-up)

    if ray.is_initialized():
        return
    if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
        raise UserError(f"--num-cpus must be a positive integer, got {num_cpus!r}")
    if address and num_cpus is not None:  # it would be dropped without a word
        raise UserError("--num-cpus sizes the local cluster this command starts; with --address the cluster's "
                        "own CPUs count (set them where the cluster starts: ray start --num-cpus)")
    if address and address != "auto":
        host, port = _host_port(address)
        try:
            socket.create_connection((host, port), timeout=5).close()
        except OSError as e:
            raise UserError(f"cannot reach Ray at {address!r}: {e.strerror or e}") from None
    for name in ("ray", "ray._private"):  # Ray's own notices (e.g. "token authentication is enabled") stay quiet
        logging.getLogger(name).setLevel(logging.ERROR)
    # ray.init replaces the SIGTERM handler with sys.exit (and its core worker prints a C++ stack on the signal):
    # a CLI command that set one (SIGTERM = Ctrl-C: run marked KILLED, one line) gets it back
    main = threading.current_thread() is threading.main_thread()
    term = signal.getsignal(signal.SIGTERM) if main else None
    # A local cluster's GCS and raylet are this process's children and share its process group, so a SIGTERM to
    # the group (kill -TERM -PGID, a scheduler's stop) used to kill them with the driver, whose core worker then
    # ended the process (exit 1, a Ray line) while it was still closing its MLflow runs. Ray starts them with
    # SIGINT blocked (Ctrl-C to the group reaches the driver alone); SIGTERM is blocked the same way here, in the
    # thread that forks them: both signals stop the command, and the command stops its cluster (``leave_ray``).
    # The mask is inherited through exec (the raylet's workers too); it dies with this process (PR_SET_PDEATHSIG).
    local = not address or address == "local"  # None, "" (an unset $RAY_ADDRESS-style flag) or "local"
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM}) if local and main else None
    # Without an address, a cluster of its own: a plain ray.init() joins whatever `ray start` (or a
    # ray.cluster_utils.Cluster) registered on the machine, someone else's or a dead one; "auto" joins on purpose.
    # Its own temp dir too, so nothing of it (sessions, sockets) mixes with another cluster's.
    own = {"_temp_dir": _private_temp_dir()} if local else {}
    try:
        ray.init(address="local" if local else address, num_cpus=num_cpus if local else None,
                 include_dashboard=False, log_to_driver=False, configure_logging=False, **own)
    except (ConnectionError, ValueError, RuntimeError) as e:
        raise UserError(f"cannot reach Ray at {address!r}: {str(e).strip().splitlines()[0][:200]}") from None
    finally:
        if callable(term):
            signal.signal(signal.SIGTERM, term)
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a SIGTERM that came meanwhile is delivered now
    if local and main:
        _stop_without_sigterm()
    for name in ("ray", "ray.rllib", "ray.tune", "ray.train"):  # after init: Ray configures its loggers
        logging.getLogger(name).setLevel(logging.ERROR)


def _private_temp_dir() -> str:
    """A fresh directory for this process's local cluster, removed when the process exits, after the cluster is
    stopped (this exit hook runs before Ray's own, registered when ray was imported: atexit runs the last first)."""
    d = tempfile.mkdtemp(prefix="rma3c-local-", dir=os.environ.get("RAY_TMPDIR") or None)  # Ray's own root var

    def remove():
        leave_ray()
        shutil.rmtree(d, ignore_errors=True)

    atexit.register(remove)
    return d


def _stop_without_sigterm() -> None:
    """The processes of a cluster started with SIGTERM blocked (``init_ray``) ignore the SIGTERM that Ray's
    shutdown sends first and would cost its 1 s grace per process: they get SIGKILL at once, after the driver
    has disconnected (``ray.shutdown`` disconnects first; the raylet's workers exit when it is gone)."""
    from ray._private import worker  # deferred: Ray is slow to import

    node = worker._global_node
    if node is None or not node.head:  # joined an existing cluster: nothing of ours to stop
        return
    kill_all = node.kill_all_processes

    def kill_all_processes(check_alive=True, allow_graceful=False, wait=False):
        return kill_all(check_alive=check_alive, allow_graceful=False, wait=wait)

    node.kill_all_processes = kill_all_processes


def leave_ray() -> None:
    """Disconnect from Ray if connected (a local cluster this process started stops with it); never raises.
    Used after an interrupt: Tune's exit hook would otherwise ask a GCS that the signal may have killed too to
    forget its registrations (60 s of retries, then a C++ error line and exit 1)."""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        try:
            ray.shutdown()
        except Exception:  # noqa: BLE001 - leaving anyway
            pass
