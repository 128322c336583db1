"""``--resume``: a resumed run keeps what it started with, and says so when asked for something else."""

from __future__ import annotations

import json
from pathlib import Path

from rma3c_ray.envs import parse_perturb
from rma3c_ray.errors import UserError
from rma3c_ray.runs.resolve import resolve_perturb
from rma3c_ray.runs.settings import TrainArgs, given_settings
from rma3c_ray.runs.tracking import absolute_uri, redact


def refuse_changes_on_resume(args: TrainArgs, meta: dict, name: str) -> None:
    """A resumed run keeps what it started with (its networks, buffer and MLflow params depend on it): another
    --algo / --env / --seed / --perturb / MLflow store or experiment, a lower --episodes, or a --set / --config
    value that differs from the run's is an error, not silently dropped. Restating the run's own values is fine
    (a sweep resumes its trials that way)."""
    changed = [f"--{flag} {mine} (the run: {theirs})" for flag, mine, theirs in
               (("algo", args.algo, meta["algo"]), ("env", args.env, meta["env"]))
               if mine is not None and mine != theirs]  # None: not given (--from-run takes the run's)
    if args.seed is not None and args.seed != meta["seed"]:
        changed.append(f"--seed {args.seed} (the run: {meta['seed']})")
    own = [meta["perturb"]] + ([f"adversary:{meta['perturb_source']}"] if meta.get("perturb_source") else [])
    if args.perturb is not None and not any(same_perturbation(args.perturb, p, args.tracking_uri) for p in own):
        changed.append(f"--perturb {args.perturb} (the run: {meta['perturb']})")
    if args.episodes is not None and args.episodes < meta["episodes"]:
        changed.append(f"--episodes {args.episodes} (the run: {meta['episodes']}; a resume may raise the budget)")
    given_uri = redact(absolute_uri(args.tracking_uri)) if args.tracking_uri is not None else None  # run.json: redacted
    changed += [f"--{flag} {mine} (the run: {theirs})" for flag, mine, theirs in
                (("tracking-uri", given_uri, meta.get("tracking_uri")), ("experiment", args.experiment,
                                                                         meta.get("experiment")))
                if mine is not None and theirs is not None and mine != theirs]
    stored = meta["settings"]
    norm = lambda v: json.loads(json.dumps(v, default=str))  # noqa: E731 - lists and tuples alike
    changed += [f"{k}={v!r} (the run: {stored[k]!r})" if k in stored else f"{k}={v!r} (the run: its default)"
                for k, v in given_settings(args).items() if k not in stored or norm(v) != norm(stored[k])]
    if changed:
        raise UserError(f"--resume continues run {name} as it started; it cannot "
                        f"change {', '.join(changed)}: start a new run (another --name) for that")


def same_perturbation(given: str, stored: str, tracking_uri: str | None) -> bool:
    """Whether ``--perturb given`` names the run's own training perturbation ``stored`` (for chi*: the checkpoint
    fixed when the run started; its source run directory, or the same checkpoint by another name, also match)."""
    g, s = parse_perturb(given), parse_perturb(stored)
    if g.mode != s.mode:
        return False
    if g.mode != "adversary" or g.source == s.source:
        return True
    src, fixed = Path(g.source).resolve(), Path(s.source).resolve()
    if (src / "run.json").is_file() and fixed.is_relative_to(src):
        return True
    return Path(resolve_perturb(given, tracking_uri).split(":", 1)[1]).resolve() == fixed
