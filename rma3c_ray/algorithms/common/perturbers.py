"""Policy export/import and the baselines' fixed training perturbations ("w/ N", "w/ chi*"), built from a
config. The same FixedPerturber perturbs observations in the env runners (what the actor acts on) and in
the learner (target actions and policy-gradient input, as the authors do for w/ N)."""

from __future__ import annotations

from pathlib import Path

import torch

from rma3c_ray.algorithms.core import FixedPerturber
from rma3c_ray.errors import UserError

POLICY_FILE = "policy.pt"
ADVERSARY_PREFIX = "nets.adversaries."


def save_policy(path: Path, state_dict: dict, meta: dict) -> None:
    """Export a checkpoint's inference part (actors, and for RMA3C the adversaries) with what is needed to
    rebuild it (``meta``: algo, task, obs_dims, settings). Read by evaluation and by baselines w/ chi*.
    Temp file + rename: a kill mid-write leaves no half file."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"state_dict": {k: torch.as_tensor(v).detach().cpu() for k, v in state_dict.items()},
                "meta": meta}, tmp)
    tmp.replace(path)


def load_policy(source: str) -> dict:
    """The exported policy of a checkpoint directory (or the policy.pt file itself)."""
    p = Path(source)
    if p.is_dir():
        from rma3c_ray.checkpoints import verify

        verify(p)  # refuse a corrupted or half-written checkpoint before torch.load
    f = p / POLICY_FILE if p.is_dir() else p
    if not f.is_file():
        raise UserError(f"no exported policy at {source!r} (expected a checkpoint directory with {POLICY_FILE})")
    try:
        return torch.load(f, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is bad input
        raise UserError(f"cannot read policy from {f}: {type(e).__name__}") from None


def load_adversaries(source: str, expect: dict | None) -> dict:
    """chi* of an RMA3C checkpoint: {"state_dict": StackedMLP state, "meta": ...}. ``expect["obs_dims"]`` is
    the task's observation sizes (None: not checked); a checkpoint from another task (or without adversaries)
    is a UserError."""
    blob = load_policy(source)
    meta = blob.get("meta", {})
    adv = {k[len(ADVERSARY_PREFIX):]: v for k, v in blob["state_dict"].items() if k.startswith(ADVERSARY_PREFIX)}
    if not adv:
        raise UserError(f"checkpoint {source!r} ({meta.get('algo')}) has no adversaries: chi* comes from an RMA3C run")
    if expect is not None and list(meta.get("obs_dims", [])) != list(expect["obs_dims"]):
        raise UserError(f"adversaries at {source!r} were trained on task {meta.get('task')!r} with observation "
                        f"sizes {meta.get('obs_dims')}; this run's task needs {list(expect['obs_dims'])}")
    return {"state_dict": adv, "meta": meta}


def resolve_perturb(perturb: str, tracking_uri: str | None, obs_dims=None) -> str:
    """``adversary:<source>`` with the source made a checkpoint directory, once, here in the driver: a run
    directory of ``rma3c-ray train`` means its latest complete checkpoint, a 32-hex MLflow run id the final
    checkpoint that run recorded. The adversaries are then loaded and checked, so a bad source is one line
    before any Ray task starts. Other (valid) perturbations are returned as they are."""
    from rma3c_ray.envs import parse_perturb

    spec = parse_perturb(perturb)  # a malformed spec: one-line UserError
    if spec.mode != "adversary":
        return perturb
    src = spec.source
    p = Path(src)
    if p.is_dir() and (p / "run.json").is_file():
        from rma3c_ray.train import RunDir

        ckpt = RunDir(p.resolve()).latest()
        if ckpt is None:
            raise UserError(f"run directory {src} has no complete checkpoint yet")
        src = str(ckpt)
    elif not p.exists() and _looks_like_run_id(src):
        from rma3c_ray.tracking import checkpoint_of_run

        src = checkpoint_of_run(src, tracking_uri)
    load_adversaries(src, None if obs_dims is None else {"obs_dims": obs_dims})  # complete, right task
    return f"adversary:{src}"


def _looks_like_run_id(text: str) -> bool:
    return len(text) == 32 and all(c in "0123456789abcdef" for c in text)


def build_perturber(config, nets, device="cpu") -> FixedPerturber | None:
    """The training perturbation a config asks for (``train_perturb``), or None (none / RMA3C's own chi)."""
    from rma3c_ray.algorithms.core import StackedMLP
    from rma3c_ray.envs import parse_perturb

    spec = parse_perturb(config.train_perturb)
    if spec.mode == "none":
        return None
    mask = nets.obs_mask.detach().to(device)
    if spec.mode == "noise":
        return FixedPerturber("noise", config.d, mask, noise_std=config.noise_std, noise_low=config.noise_low,
                              noise_high=config.noise_high).to(device)
    info = config.task_info()
    blob = load_adversaries(spec.source, {"obs_dims": info["obs_dims"]})
    meta = blob["meta"]
    obs_max = max(info["obs_dims"])
    adv = StackedMLP(len(info["obs_dims"]), obs_max, obs_max, tuple(meta["settings"]["hidden"]), in_dims=info["obs_dims"],
                     out_dims=info["obs_dims"])
    adv.load_state_dict(blob["state_dict"])
    return FixedPerturber("adversary", config.d, mask, adversary=adv).to(device)
