"""A ``--perturb adversary:<source>`` made a checkpoint directory (or policy file), once, in the driver: the
source may be a checkpoint, a run directory of ``rma3c-ray train``, an MLflow run id or an MLflow model
(``models:/name@alias``), and only this layer knows the last three."""

from __future__ import annotations

from pathlib import Path

from rma3c_ray.errors import UserError
from rma3c_ray.perturbation.chi_star import load_adversaries
from rma3c_ray.perturbation.spec import parse_perturb
from rma3c_ray.runs.models import MODEL_TAG, fetch_policy, is_model_uri
from rma3c_ray.runs.tracking import absolute_uri, checkpoint_of_run, default_tracking_uri, redact
from rma3c_ray.runs.rundir import RunDir


def resolve_perturb(perturb: str, tracking_uri: str | None, obs_dims=None) -> str:
    """``adversary:<source>`` with the source made a checkpoint directory, once, here in the driver: a run
    directory of ``rma3c-ray train`` means its latest complete checkpoint, a 32-hex MLflow run id the final
    checkpoint that run recorded, a ``models:/`` URI the policy file of that model (``runs.models``). The
    adversaries are then loaded and checked, so a bad source is one line before any Ray task starts. Other (valid)
    perturbations are returned as they are."""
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
    elif is_model_uri(src):
        src = fetch_policy(src, absolute_uri(tracking_uri or default_tracking_uri()))
    elif not p.exists() and _looks_like_run_id(src):
        src = run_checkpoint(src, tracking_uri)
    load_adversaries(src, None if obs_dims is None else {"obs_dims": obs_dims})  # complete, right task
    return f"{spec.mode}:{src}"


def _looks_like_run_id(text: str) -> bool:
    return len(text) == 32 and all(c in "0123456789abcdef" for c in text)


def run_checkpoint(run_id: str, tracking_uri: str | None) -> str:
    """The final checkpoint of MLflow run ``run_id``: the ``checkpoint_path`` it recorded when that exists on
    this machine, else the policy file of the model it logged (``model/policy``), fetched from the store: a run
    trained on another node without a shared filesystem recorded a path that only that node had."""
    path = checkpoint_of_run(run_id, tracking_uri)
    if Path(path).exists():
        return path
    from mlflow.tracking import MlflowClient  # deferred: MLflow is slow to import

    uri = absolute_uri(tracking_uri or default_tracking_uri())
    model = MlflowClient(uri).get_run(run_id).data.tags.get(MODEL_TAG.format("policy"))
    if not model:
        raise UserError(f"MLflow run {run_id}'s checkpoint {path} is not on this machine and the run logged no "
                        f"model to fetch from {redact(uri)}")
    return fetch_policy(model, uri)


def source_as_given(given: str | None, resolved: str | None) -> str | None:
    """The adversary source of ``given`` (a ``--perturb``) when ``resolve_perturb`` replaced it by a local file
    (a ``models:/`` URI, an MLflow run id): what lineage tags record, as it names the same adversaries on any
    machine. None otherwise."""
    if not given or not resolved or given == resolved:
        return None
    g, r = parse_perturb(given), parse_perturb(resolved)
    if not g.source or g.source == r.source or not (is_model_uri(g.source) or _looks_like_run_id(g.source)):
        return None  # a run directory: the checkpoint it resolved to says more (its latest moves on)
    return g.source
