"""The run directory of ``rma3c-ray train`` and the directory lock that sweeps share.

Layout (``--out``/<name>): ``run.json`` (arguments + MLflow run id), ``checkpoints/ckpt_<iter>/`` (RLlib
checkpoint + replay buffer + counters), ``latest`` (name of the newest complete checkpoint, replaced atomically
after the checkpoint is fully written), ``chi_star/`` (a "w/ chi*" run's copy of the adversaries it trains
against).
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import stat
from pathlib import Path

from rma3c_ray.checkpoints import write_manifest
from rma3c_ray.errors import CheckpointError, UserError

CKPT_NAME = re.compile(r"ckpt_\d{6}")  # RunDir.save's checkpoint directories
CHI_STAR_DIR = "chi_star"  # a "w/ chi*" run's copy of the adversaries it trains against


class CheckpointWriteError(UserError):
    """A checkpoint could not be written (disk full, read-only); the previous one is untouched."""


def ensure_writable(path: Path, what: str) -> None:
    """Create ``path`` and prove it takes a file, or a one-line UserError (read-only, no permission, full)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write to {what} {path}: {e.strerror}") from None


def lock_dir(path: Path, in_use: str) -> "DirLock":
    """An exclusive flock on the directory itself (nothing is written). The OS drops it when the process ends,
    however it ends (SIGKILL included), so it never goes stale. ``in_use``: the one-line error when held."""
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise UserError(in_use) from None
    return DirLock(fd)


class DirLock:
    """Held from ``lock_dir`` until ``release()`` (or the end of a ``with`` block)."""

    def __init__(self, fd: int):
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None

    def __enter__(self) -> "DirLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class RunDir:
    def __init__(self, root: Path):
        self.root = root
        self.ckpts = root / "checkpoints"

    @property
    def meta_file(self) -> Path:
        return self.root / "run.json"

    def read_meta(self) -> dict:
        return json.loads(self.meta_file.read_text())

    def write_meta(self, meta: dict) -> None:
        tmp = self.meta_file.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, self.meta_file)

    def lock(self) -> DirLock:
        """Held while this process trains in the run directory: a second ``train`` or ``--resume`` of a live
        run is refused instead of writing the same checkpoints and MLflow run twice."""
        return lock_dir(self.root, f"run directory {self.root} is in use: another rma3c-ray process is training "
                                   f"this run; wait for it to end or stop it, then --resume")

    def checkpoints_dir(self, create: bool = False) -> Path:
        """``checkpoints/``, which must be a real directory of this run: a link (to another run's, whose
        checkpoints this run would then read, write and rotate) is refused."""
        if create:
            try:
                self.ckpts.mkdir(parents=True, exist_ok=True)
            except FileExistsError:
                pass
        if self.ckpts.is_symlink() or (self.ckpts.exists() and not self.ckpts.is_dir()):
            raise CheckpointError(f"{self.ckpts} is not a directory of this run (a link or a file): refused")
        return self.ckpts

    def binding(self, ckpt: Path) -> dict | None:
        """What checkpoint ``ckpt`` of this run must be bound to (``checkpoints.verify``): this run's MLflow run
        and the iteration its name says; None for a run without run.json (no run to bind to)."""
        try:
            run = self.read_meta().get("mlflow_run_id")
        except (OSError, ValueError):
            return None
        return {"run": run, "iteration": int(ckpt.name.split("_")[1].split(".")[0])} if run else None

    def latest(self) -> Path | None:
        """The newest complete checkpoint, as ``latest`` names it: one of this run's own checkpoint directories
        (``ckpt_NNNNNN`` directly under a real checkpoints/, not a link); ``latest`` itself must be a regular
        file (a link or a FIFO is refused, never opened to block). A pointer to anything else is refused."""
        f = self.root / "latest"
        try:
            fd = os.open(f, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except FileNotFoundError:
            return None
        except OSError as e:  # a symlink (ELOOP)
            raise CheckpointError(f"{f} is not a regular file of this run ({e.strerror}): refused") from None
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise CheckpointError(f"{f} is not a regular file of this run: refused")
            name = fh.read(64).decode(errors="replace").strip()
        ckpts = self.checkpoints_dir()
        p = ckpts / name
        if not CKPT_NAME.fullmatch(name) or p.is_symlink() or (p.exists() and not p.is_dir()):
            raise CheckpointError(f"{f} names {name!r}, which is not a checkpoint directory of this run: refused")
        if p.is_dir():
            return p
        old = p.with_name(p.name + ".old")  # a re-save of the same iteration was cut off before its rename
        return old if old.is_dir() and not old.is_symlink() else None

    def save(self, algo, keep: int = 2, extra: dict | None = None) -> Path:
        """Checkpoint into a temp dir, rename it into place, then point ``latest`` at it (atomic). Its manifest
        is bound to this run and iteration (``binding``)."""
        self.checkpoints_dir(create=True)
        name = f"ckpt_{algo.iteration:06d}"
        final = self.ckpts / name
        tmp = self.ckpts / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            algo.save_to_path(str(tmp))
            for fname, obj in (extra or {}).items():  # driver-side state (e.g. the training-return window)
                (tmp / fname).write_text(json.dumps(obj))
            write_manifest(tmp, self.binding(final))  # lists exactly the files (these too), names run and iteration
            old = final.with_name(name + ".old")
            if final.exists():  # the same iteration again: set the complete one aside (``latest`` finds it)
                shutil.rmtree(old, ignore_errors=True)
                os.replace(final, old)
            os.replace(tmp, final)
            ptr = self.root / "latest.tmp"
            ptr.write_text(name)
            os.replace(ptr, self.root / "latest")
            shutil.rmtree(old, ignore_errors=True)
        except OSError as e:  # disk full, read-only, quota: the previous complete checkpoint stays in place
            shutil.rmtree(tmp, ignore_errors=True)
            (self.root / "latest.tmp").unlink(missing_ok=True)
            prev = self.latest()
            raise CheckpointWriteError(
                f"cannot write checkpoint {final}: {e.strerror or e}; "
                f"{'the last complete checkpoint ' + prev.name + ' stays' if prev else 'no checkpoint yet'}"
            ) from None
        # only this run's own checkpoints rotate (e.g. a best_response_ckpt_* written by evaluate stays)
        done = sorted(p for p in self.ckpts.iterdir() if p.is_dir() and CKPT_NAME.fullmatch(p.name))
        for old in done[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
        return final
