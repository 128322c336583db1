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
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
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


def _signature(key: bytes, files: dict) -> str:
    return hmac.new(key, json.dumps(files, sort_keys=True).encode(), hashlib.sha256).hexdigest()


def _listed(root: Path) -> dict:
    return {str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != MANIFEST and not p.name.endswith(".tmp")}


def write_manifest(ckpt: str | os.PathLike) -> None:
    """Hash every file of the checkpoint directory into MANIFEST.json (signed when a key is set; written last,
    atomically)."""
    root = Path(ckpt)
    files = _listed(root)
    manifest = {"files": files}
    key = signing_key(root)
    if key is not None:
        manifest["hmac_sha256"] = _signature(key, files)
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, root / MANIFEST)


def verify(ckpt: str | os.PathLike) -> None:
    """Raise CheckpointError unless the directory holds exactly the files its manifest lists, with their hashes
    (and, when a signing key is set, the manifest's signature is valid)."""
    root = Path(ckpt)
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
    key = signing_key(root)
    if key is not None:
        sig = manifest.get("hmac_sha256")
        if not isinstance(sig, str) or not hmac.compare_digest(sig, _signature(key, files)):
            raise CheckpointError(f"checkpoint {root}: {MANIFEST} is {'not signed' if sig is None else 'wrongly signed'}"
                                  f" with the key of {KEY_ENV}/{KEY_FILE_ENV}: refused")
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
