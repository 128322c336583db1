"""The exported policy file (``policy.pt``: actors, and for RMA3C the adversaries chi) and the chi* loader.

A chi* source here is a checkpoint directory or a policy file. Other references (a run directory of
``rma3c-ray train``, an MLflow run id) are the business of the layers above: they either resolve the source
before calling (``rma3c_ray.runs.resolve``) or pass a ``resolve`` callable (reference -> checkpoint directory or
policy file), which this module calls and knows nothing else about."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Callable

import torch

from rma3c_ray.checkpoints import verify
from rma3c_ray.errors import UserError

POLICY_FILE = "policy.pt"
ADVERSARY_PREFIX = "nets.adversaries."
Resolver = Callable[[str], str]  # a source reference -> a checkpoint directory or a policy file


def save_policy(path: Path, state_dict: dict, meta: dict) -> None:
    """Export a checkpoint's inference part (actors, and for RMA3C the adversaries) with what is needed to
    rebuild it (``meta``: algo, task, obs_dims, settings). Read by evaluation and by baselines w/ chi*.
    Temp file + rename: a kill mid-write leaves no half file. Serialised in memory first, so that a full disk
    is an OSError (ENOSPC) of the write, as for every other file of a checkpoint (torch's own file writer says
    only "basic_ios::clear: iostream error")."""
    buf = io.BytesIO()
    torch.save({"state_dict": {k: torch.as_tensor(v).detach().cpu() for k, v in state_dict.items()},
                "meta": meta}, buf)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getbuffer())
    tmp.replace(path)


def load_policy(source: str, resolve: Resolver | None = None) -> dict:
    """The exported policy of a checkpoint directory (or the policy.pt file itself); ``resolve`` first maps
    ``source`` to one of those (None: it already is one)."""
    if resolve is not None:
        source = resolve(source)
    p = Path(source)
    if p.is_dir():
        verify(p)  # refuse a corrupted or half-written checkpoint before torch.load
    f = p / POLICY_FILE if p.is_dir() else p
    if not f.is_file():
        raise UserError(f"no exported policy at {source!r} (expected a checkpoint directory with {POLICY_FILE})")
    try:
        return torch.load(f, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is bad input
        raise UserError(f"cannot read policy from {f}: {type(e).__name__}") from None


def load_adversaries(source: str, expect: dict | None, resolve: Resolver | None = None) -> dict:
    """chi* of an RMA3C checkpoint: {"state_dict": StackedMLP state, "meta": ...}. ``expect["obs_dims"]`` is
    the task's observation sizes (None: not checked); a checkpoint from another task (or without adversaries)
    is a UserError. ``resolve``: as in ``load_policy``."""
    blob = load_policy(source, resolve)
    meta = blob.get("meta", {})
    adv = {k[len(ADVERSARY_PREFIX):]: v for k, v in blob["state_dict"].items() if k.startswith(ADVERSARY_PREFIX)}
    if not adv:
        raise UserError(f"checkpoint {source!r} ({meta.get('algo')}) has no adversaries: chi* comes from an RMA3C run")
    if expect is not None and list(meta.get("obs_dims", [])) != list(expect["obs_dims"]):
        raise UserError(f"adversaries at {source!r} were trained on task {meta.get('task')!r} with observation "
                        f"sizes {meta.get('obs_dims')}; this run's task needs {list(expect['obs_dims'])}")
    return {"state_dict": adv, "meta": meta}
