"""A ``--perturb adversary:<source>`` made a checkpoint directory, once, in the driver: the source may be a
checkpoint, a run directory of ``rma3c-ray train`` or an MLflow run id, and only this layer knows the last two."""

from __future__ import annotations

from pathlib import Path

from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.chi_star import load_adversaries
from rma3c_ray.perturbation.spec import parse_perturb
from rma3c_ray.runs.tracking import checkpoint_of_run
from rma3c_ray.runs.rundir import RunDir


def resolve_perturb(perturb: str, tracking_uri: str | None, obs_dims=None) -> str:
    """``adversary:<source>`` with the source made a checkpoint directory, once, here in the driver: a run
    directory of ``rma3c-ray train`` means its latest complete checkpoint, a 32-hex MLflow run id the final
    checkpoint that run recorded. The adversaries are then loaded and checked, so a bad source is one line
    before any Ray task starts. Other (valid) perturbations are returned as they are."""
    spec = parse_perturb(perturb)  # a malformed spec: one-line UserError
    if not spec.uses_adversary or spec.random_seed is not None:
        return perturb
    src = spec.source
    p = Path(src)
    if p.is_dir() and (p / "run.json").is_file():
        ckpt = RunDir(p.resolve()).latest()
        if ckpt is None:
            raise UserError(f"run directory {src} has no complete checkpoint yet")
        src = str(ckpt)
    elif not p.exists() and _looks_like_run_id(src):
        src = checkpoint_of_run(src, tracking_uri)
    load_adversaries(src, None if obs_dims is None else {"obs_dims": obs_dims})  # complete, right task
    return f"{spec.mode}:{src}"


def _looks_like_run_id(text: str) -> bool:
    return len(text) == 32 and all(c in "0123456789abcdef" for c in text)
