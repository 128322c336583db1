"""Checkpoint integrity: a sha256 manifest written at save and checked before anything is unpickled.

A checkpoint is restored only if its directory holds exactly the files its manifest lists, each with its
recorded hash: an unlisted file (a planted pickle), a missing one, an empty manifest or a listed path that leaves
the directory is refused in one line. Restoring hands the directory to RLlib, which unpickles its learner state,
so whoever can write into a run directory could otherwise make the next ``--resume`` run code.

A plain manifest detects accidents (a cut-off save, a corrupted file), not an attacker who rewrites the manifest
too. For that, sign: with a key in ``RMA3C_RAY_CHECKPOINT_KEY`` (the key itself) or ``RMA3C_RAY_CHECKPOINT_KEY_FILE``
(a file outside the run directory), every manifest written is HMAC-SHA256 signed and every manifest read must
carry a valid signature. Use it wherever others can write to the run directories (a cluster's shared
filesystem, copied runs); keep the key where they cannot.

A run's checkpoints are bound to it: ``RunDir.save`` writes the run's MLflow run id and the iteration into the
manifest (signed with it), and a resume accepts a checkpoint only at its own iteration of its own run (another
run's signed checkpoint copied in is refused, not resumed from). Nothing is loaded from the run directory
itself: ``verified_copy`` copies the checkpoint into a private directory, verifies the copy and restores from
it, so a file swapped after the check is never read.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path

from rma3c_ray.errors import CheckpointError

MANIFEST = "MANIFEST.json"
KEY_ENV, KEY_FILE_ENV = "RMA3C_RAY_CHECKPOINT_KEY", "RMA3C_RAY_CHECKPOINT_KEY_FILE"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def signing_key(ckpt: Path | None = None) -> bytes | None:
    """The manifest signing key from the environment (None: signing off). A key file inside the checkpoint's
    run directory would be writable by whoever can plant a checkpoint: refused."""
    key = os.environ.get(KEY_ENV)
    if key:
        return key.encode()
    path = os.environ.get(KEY_FILE_ENV)
    if not path:
        return None
    f = Path(path).resolve()
    if ckpt is not None:
        run_dir = Path(ckpt).resolve().parent.parent
        if f.is_relative_to(run_dir):
            raise CheckpointError(f"{KEY_FILE_ENV} {f} lies inside the run directory {run_dir}: keep the key "
                                  f"where checkpoints cannot be written")
    try:
        data = f.read_bytes().strip()
    except OSError as e:
        raise CheckpointError(f"cannot read the checkpoint signing key {f}: {e.strerror}") from None
    if not data:
        raise CheckpointError(f"the checkpoint signing key file {f} is empty")
    return data


def _signature(key: bytes, files: dict, bind: dict | None = None) -> str:
    signed = files if bind is None else {"files": files, "bind": bind}
    return hmac.new(key, json.dumps(signed, sort_keys=True).encode(), hashlib.sha256).hexdigest()


def _listed(root: Path) -> dict:
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != MANIFEST and not p.name.endswith(".tmp")}


def write_manifest(ckpt: str | os.PathLike, bind: dict | None = None) -> None:
    """Hash every file of the checkpoint directory into MANIFEST.json (signed when a key is set; written last,
    atomically). ``bind``: what the checkpoint belongs to ({"run": MLflow run id, "iteration": n}), signed with
    the hashes."""
    root = Path(ckpt)
    files = _listed(root)
    manifest = {"files": files, **({"bind": bind} if bind is not None else {})}
    key = signing_key(root)
    if key is not None:
        manifest["hmac_sha256"] = _signature(key, files, bind)
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, root / MANIFEST)


def verify(ckpt: str | os.PathLike, bind: dict | None = None, shown: str | os.PathLike | None = None,
           key_for: str | os.PathLike | None = None) -> None:
    """Raise CheckpointError unless the directory holds exactly the files its manifest lists, with their hashes
    (and, when a signing key is set, the manifest's signature is valid). ``bind``: the run and iteration the
    manifest must name (a resume's own). ``shown``: the name errors give (a private copy's original);
    ``key_for``: the checkpoint whose run directory the key file must lie outside (default ``ckpt``)."""
    root = Path(ckpt)
    name = Path(shown) if shown is not None else root
    try:
        _verify(root, bind, Path(key_for) if key_for is not None else root)
    except CheckpointError as e:
        raise CheckpointError(str(e).replace(str(root), str(name))) from None


def _verify(root: Path, bind: dict | None, key_for: Path) -> None:
    if not root.is_dir() or root.is_symlink():
        raise CheckpointError(f"checkpoint {root} does not exist or is not a directory")
    man = root / MANIFEST
    if not man.is_file():
        raise CheckpointError(f"checkpoint {root} has no {MANIFEST}: incomplete (interrupted save?) or not ours")
    try:
        manifest = json.loads(man.read_text())
        files = manifest["files"]
        if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
            raise ValueError
    except (ValueError, KeyError, TypeError):
        raise CheckpointError(f"checkpoint {root}: {MANIFEST} is corrupted") from None
    if not files:
        raise CheckpointError(f"checkpoint {root}: {MANIFEST} lists no files")
    bound = manifest.get("bind")
    key = signing_key(key_for)
    if key is not None:
        sig = manifest.get("hmac_sha256")
        if not isinstance(sig, str) or not hmac.compare_digest(sig, _signature(key, files, bound)):
            raise CheckpointError(
                f"checkpoint {root}: {MANIFEST} is {'not signed' if sig is None else 'wrongly signed'}"
                f" with the key of {KEY_ENV}/{KEY_FILE_ENV}: refused"
            )
    # a manifest from before runs were bound (no "bind") passes unsigned: without a key anyone could rewrite it
    if bind is not None and bound != bind and (bound is not None or key is not None):
        got = (f"run {bound.get('run')} at iteration {bound.get('iteration')}" if isinstance(bound, dict)
               else "no run")
        raise CheckpointError(f"checkpoint {root} belongs to {got}, not to this run ({bind.get('run')}) at "
                              f"iteration {bind.get('iteration')}: refused (a checkpoint copied in from elsewhere)")
    real = root.resolve()
    for rel in files:
        p = root / rel
        if Path(rel).is_absolute() or not p.resolve().is_relative_to(real) or p.is_symlink():
            raise CheckpointError(f"checkpoint {root}: {MANIFEST} lists {rel!r}, which is not a file inside it")
    present = {str(p.relative_to(root)) for p in root.rglob("*") if (p.is_file() or p.is_symlink())
               and p.name != MANIFEST}
    extra = sorted(present - set(files))
    if extra:
        raise CheckpointError(f"checkpoint {root} holds {extra[0]!r}, which its {MANIFEST} does not list: refused "
                              f"(a file added after the save)")
    for rel, digest in files.items():
        p = root / rel
        if not p.is_file():
            raise CheckpointError(f"checkpoint {root} is incomplete: {rel} is missing")
        if sha256_file(p) != digest:
            raise CheckpointError(f"checkpoint {root} is corrupted: {rel} does not match its sha256 in {MANIFEST}")


AFTER_VERIFY = None  # a test's hook: called with the original checkpoint between the check and the load


@contextlib.contextmanager
def verified_copy(ckpt: str | os.PathLike, bind: dict | None = None):
    """A private copy of checkpoint ``ckpt`` (a fresh 0700 directory), verified (``verify``); yields its path
    and removes it after. Whatever is loaded from it is what was checked: the original may change after the
    copy (a file swapped in by whoever can write the run directory) without effect. Only plain files are
    copied (no links followed, no FIFO opened): anything else is refused."""
    src = Path(ckpt)
    if src.is_symlink() or not src.is_dir():
        raise CheckpointError(f"checkpoint {src} does not exist or is not a directory")
    d = Path(tempfile.mkdtemp(prefix="rma3c-ckpt-"))
    try:
        dst = d / src.name
        _copy_plain(src, dst, src)
        verify(dst, bind, shown=src, key_for=src)
        if AFTER_VERIFY is not None:
            AFTER_VERIFY(src)
        yield dst
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _copy_plain(src: Path, dst: Path, top: Path) -> None:
    dst.mkdir()
    for entry in os.scandir(src):
        s, t = Path(entry.path), dst / entry.name
        st = os.lstat(s)
        if stat.S_ISDIR(st.st_mode):
            _copy_plain(s, t, top)
        elif stat.S_ISREG(st.st_mode):
            fd = os.open(s, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
            with os.fdopen(fd, "rb") as f, open(t, "wb") as g:
                if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                    raise CheckpointError(f"checkpoint {top}: {s.relative_to(top)} is not a plain file: refused")
                shutil.copyfileobj(f, g, 1 << 20)
        else:
            raise CheckpointError(f"checkpoint {top}: {s.relative_to(top)} is not a plain file: refused")
