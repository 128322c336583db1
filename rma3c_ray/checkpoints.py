"""Checkpoint integrity: a sha256 manifest written at save and checked before anything is unpickled."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from rma3c_ray.errors import CheckpointError

MANIFEST = "MANIFEST.json"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(ckpt: str | os.PathLike) -> None:
    """Hash every file of the checkpoint directory into MANIFEST.json (written last, atomically)."""
    root = Path(ckpt)
    files = {str(p.relative_to(root)): _sha256(p) for p in sorted(root.rglob("*"))
             if p.is_file() and p.name != MANIFEST and not p.name.endswith(".tmp")}
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps({"files": files}, indent=1))
    os.replace(tmp, root / MANIFEST)


def verify(ckpt: str | os.PathLike) -> None:
    """Raise CheckpointError unless every file listed in the manifest exists with its recorded hash."""
    root = Path(ckpt)
    if not root.is_dir():
        raise CheckpointError(f"checkpoint {root} does not exist or is not a directory")
    man = root / MANIFEST
    if not man.is_file():
        raise CheckpointError(f"checkpoint {root} has no {MANIFEST}: incomplete (interrupted save?) or not ours")
    try:
        files = json.loads(man.read_text())["files"]
    except (ValueError, KeyError):
        raise CheckpointError(f"checkpoint {root}: {MANIFEST} is corrupted") from None
    for rel, digest in files.items():
        p = root / rel
        if not p.is_file():
            raise CheckpointError(f"checkpoint {root} is incomplete: {rel} is missing")
        if _sha256(p) != digest:
            raise CheckpointError(f"checkpoint {root} is corrupted: {rel} does not match its sha256 in {MANIFEST}")
