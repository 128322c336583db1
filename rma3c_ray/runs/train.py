"""``rma3c-ray train``: one training run on a local Ray cluster, tracked in MLflow, checkpointed, resumable.

Run directory (``--out``/<name>): ``run.json`` (arguments + MLflow run id), ``checkpoints/ckpt_<iter>/``
(RLlib checkpoint + replay buffer + counters), ``latest`` (name of the newest complete checkpoint,
replaced atomically after the checkpoint is fully written).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from rma3c_ray.errors import UserError


class CheckpointWriteError(UserError):
    """A checkpoint could not be written (disk full, read-only); the previous one is untouched."""

DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"
DEFAULT_EXPERIMENT = "rma3c-ray"
WINDOW = 1000  # the paper's training figure: mean return of the last 1000 episodes
WINDOW_FILE = "train_window.json"
PENDING_FILE = "pending_metrics.json"  # the metrics of the iterations a checkpoint holds, until MLflow has them
# RMA3C: the adversary counts as collapsed to a constant +-d shift when its perturbation barely varies over the
# batch while nearly every coordinate sits in the flat part of the tanh (see core.update.adversary_diagnostics)
COLLAPSE_SPREAD, COLLAPSE_SATURATION = 0.05, 0.95
CKPT_NAME = re.compile(r"ckpt_\d{6}")  # RunDir.save's checkpoint directories
CHI_STAR_DIR = "chi_star"  # a "w/ chi*" run's copy of the adversaries it trains against


@dataclass
class TrainArgs:
    algo: str
    env: str
    episodes: int
    seed: int | None = 0         # None (and perturb None): not given; a new run takes 0 / "none", a resume the run's
    perturb: str | None = "none"
    config_file: str | None = None
    overrides: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)  # programmatic settings (sweeps), below --set overrides
    tracking_uri: str | None = DEFAULT_TRACKING_URI  # None: the default, or on resume the run's own
    experiment: str | None = DEFAULT_EXPERIMENT
    out: str = "runs"
    name: str | None = None
    checkpoint_every: int = 10
    resume: bool = False
    num_cpus: int | None = None
    address: str | None = None
    quiet: bool = False
    tags: dict = field(default_factory=dict)
    parent_run_id: str | None = None
    on_iteration: object = None  # callable(family_metrics) after every iteration (sweeps report progress)

    def run_name(self) -> str:
        tag = (self.perturb or "none").split(":")[0]
        return self.name or f"{self.algo}-{self.env}-s{0 if self.seed is None else self.seed}-{tag}"


def absolute_uri(uri: str) -> str:
    """``sqlite:///rel.db`` -> ``sqlite:////abs/rel.db``: runs and their evaluations may use other working dirs."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri[len(prefix):].startswith("/"):
        return prefix + str(Path(uri[len(prefix):]).resolve())
    return uri


def ensure_writable(path: Path, what: str) -> None:
    """Create ``path`` and prove it takes a file, or a one-line UserError (read-only, no permission, full)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise UserError(f"cannot write to {what} {path}: {e.strerror}") from None


def check_tracking_server(uri: str) -> None:
    """An http(s) tracking server that does not accept connections is refused within seconds (MLflow's client
    would retry with backoff for minutes)."""
    import socket
    from urllib.parse import urlparse

    u = urlparse(uri)
    if u.scheme in ("http", "https"):
        port = u.port or (443 if u.scheme == "https" else 80)
        try:
            socket.create_connection((u.hostname or "", port), timeout=5).close()
        except OSError as e:
            raise UserError(f"MLflow tracking URI {uri!r} is not usable: {e.strerror or e}") from None


# ------------------------------------------------------------------------------------------ config
def _parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set expects key=value, got {item!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            raise UserError(f"--set {key}: cannot parse value {value!r}") from None
        if isinstance(parsed, str):  # YAML 1.1 reads "1e30" as a string: numbers as Python reads them
            for conv in (int, float):
                try:
                    parsed = conv(parsed)
                    break
                except ValueError:
                    pass
        out[key.strip()] = parsed
    return out


def _load_config_file(path: str | None) -> dict:
    if not path:
        return {}
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise UserError(f"cannot read config file {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise UserError(f"config file {path} is not valid YAML: {str(e).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"config file {path} must hold a mapping of setting: value")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:  # YAML reads `1:` as an int and `yes:` as True
        raise UserError(f"config file {path}: setting names must be text, got {bad[0]!r}")
    return data


def build_config(algo: str, task: str, seed: int, perturb: str = "none", settings: dict | None = None):
    from rma3c_ray.algorithms import get_algorithm
    from rma3c_ray.envs import get_task, parse_perturb

    spec = get_algorithm(algo)
    get_task(task)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise UserError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    parse_perturb(perturb)
    cfg = spec.make_config()
    cfg.task = task
    cfg.train_perturb = perturb
    cfg.seed = seed
    for key in settings or {}:
        if key in ("task", "seed", "train_perturb"):
            raise UserError(f"set {key} with its own flag, not as a setting")
    cfg.settings(**(settings or {}))  # the config's declared user settings; anything else is refused
    if spec.cooperative_only and not cfg.task_info()["cooperative"]:
        raise UserError(f"{algo} supports cooperative tasks only (cn, cn4, cn6, et), as in the paper; got {task!r}")
    try:
        cfg.validate()
    except UserError:
        raise
    except (ValueError, TypeError) as e:  # RLlib's own validation
        raise UserError(f"invalid {algo} config: {str(e).strip().splitlines()[0]}") from None
    return cfg


def adversary_collapse_note(metrics: dict) -> str | None:
    """A warning when an RMA3C iteration's adversary diagnostics say its perturbation is a constant +-d shift."""
    spread, sat = metrics.get("adversary_spread"), metrics.get("adversary_saturation")
    if spread is None or sat is None or not (spread < COLLAPSE_SPREAD and sat > COLLAPSE_SATURATION):
        return None
    return (f"the adversary has collapsed to a constant shift of +-d ({sat:.0%} of coordinates saturated, spread "
            f"{spread:.3f}); the actor can undo a constant shift, so the training return under it says nothing "
            f"about robustness: test the policy with rma3c-ray evaluate (none, noise, best-response)")


def config_params(cfg) -> dict:
    """The run's hyperparameters for MLflow (flat, strings): its flags and every user setting it declares
    (plus MAPPO's derived batch size)."""
    keys = ["task", "train_perturb", "seed", *cfg.user_settings(), "train_batch_size_per_learner"]
    return {"algo": cfg.algo_name, **{k: str(getattr(cfg, k)) for k in dict.fromkeys(keys)}}


# ------------------------------------------------------------------------------------------ run dir
def lock_dir(path: Path, in_use: str) -> "_DirLock":
    """An exclusive flock on the directory itself (nothing is written). The OS drops it when the process ends,
    however it ends (SIGKILL included), so it never goes stale. ``in_use``: the one-line error when held."""
    import fcntl

    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise UserError(in_use) from None
    return _DirLock(fd)


class _DirLock:
    """Held from ``lock_dir`` until ``release()`` (or the end of a ``with`` block)."""

    def __init__(self, fd: int):
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None

    def __enter__(self) -> "_DirLock":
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

    def lock(self) -> "_DirLock":
        """Held while this process trains in the run directory: a second ``train`` or ``--resume`` of a live
        run is refused instead of writing the same checkpoints and MLflow run twice."""
        return lock_dir(self.root, f"run directory {self.root} is in use: another rma3c-ray process is training "
                                   f"this run; wait for it to end or stop it, then --resume")

    def latest(self) -> Path | None:
        f = self.root / "latest"
        if not f.exists():
            return None
        p = self.ckpts / f.read_text().strip()
        if p.is_dir():
            return p
        old = p.with_name(p.name + ".old")  # a re-save of the same iteration was cut off before its rename
        return old if old.is_dir() else None

    def save(self, algo, keep: int = 2, extra: dict | None = None) -> Path:
        """Checkpoint into a temp dir, rename it into place, then point ``latest`` at it (atomic)."""
        self.ckpts.mkdir(parents=True, exist_ok=True)
        name = f"ckpt_{algo.iteration:06d}"
        final = self.ckpts / name
        tmp = self.ckpts / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            algo.save_to_path(str(tmp))
            for fname, obj in (extra or {}).items():  # driver-side state (e.g. the training-return window)
                (tmp / fname).write_text(json.dumps(obj))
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
            raise CheckpointWriteError(f"cannot write checkpoint {final}: {e.strerror or e}; "
                                       f"{'the last complete checkpoint ' + prev.name + ' stays' if prev else 'no checkpoint yet'}"
                                       ) from None
        # only this run's own checkpoints rotate (e.g. a best_response_ckpt_* written by evaluate stays)
        done = sorted(p for p in self.ckpts.iterdir() if p.is_dir() and CKPT_NAME.fullmatch(p.name))
        for old in done[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
        return final


# ------------------------------------------------------------------------------------------ training
def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _refuse_changes_on_resume(args: TrainArgs, meta: dict, name: str) -> None:
    """A resumed run keeps what it started with (its networks, buffer and MLflow params depend on it): another
    --algo / --env / --seed / --perturb / MLflow store or experiment, a lower --episodes, or a --set / --config
    value that differs from the run's is an error, not silently dropped. Restating the run's own values is fine
    (a sweep resumes its trials that way)."""
    changed = [f"--{flag} {mine} (the run: {theirs})" for flag, mine, theirs in
               (("algo", args.algo, meta["algo"]), ("env", args.env, meta["env"])) if mine != theirs]
    if args.seed is not None and args.seed != meta["seed"]:
        changed.append(f"--seed {args.seed} (the run: {meta['seed']})")
    own = [meta["perturb"]] + ([f"adversary:{meta['perturb_source']}"] if meta.get("perturb_source") else [])
    if args.perturb is not None and not any(_same_perturbation(args.perturb, p, args.tracking_uri) for p in own):
        changed.append(f"--perturb {args.perturb} (the run: {meta['perturb']})")
    if args.episodes < meta["episodes"]:
        changed.append(f"--episodes {args.episodes} (the run: {meta['episodes']}; a resume may raise the budget)")
    given_uri = absolute_uri(args.tracking_uri) if args.tracking_uri is not None else None
    changed += [f"--{flag} {mine} (the run: {theirs})" for flag, mine, theirs in
                (("tracking-uri", given_uri, meta.get("tracking_uri")), ("experiment", args.experiment,
                                                                         meta.get("experiment")))
                if mine is not None and theirs is not None and mine != theirs]
    given = {**_load_config_file(args.config_file), **args.settings, **_parse_overrides(args.overrides)}
    stored = meta["settings"]
    norm = lambda v: json.loads(json.dumps(v, default=str))  # noqa: E731 - lists and tuples alike
    changed += [f"{k}={v!r} (the run: {stored[k]!r})" if k in stored else f"{k}={v!r} (the run: its default)"
                for k, v in given.items() if k not in stored or norm(v) != norm(stored[k])]
    if changed:
        raise UserError(f"--resume continues run {name} as it started; it cannot "
                        f"change {', '.join(changed)}: start a new run (another --name) for that")


def _same_perturbation(given: str, stored: str, tracking_uri: str | None) -> bool:
    """Whether ``--perturb given`` names the run's own training perturbation ``stored`` (for chi*: the checkpoint
    fixed when the run started; its source run directory, or the same checkpoint by another name, also match)."""
    from rma3c_ray.envs import parse_perturb

    g, s = parse_perturb(given), parse_perturb(stored)
    if g.mode != s.mode:
        return False
    if g.mode != "adversary" or g.source == s.source:
        return True
    src, fixed = Path(g.source).resolve(), Path(s.source).resolve()
    if (src / "run.json").is_file() and fixed.is_relative_to(src):
        return True
    from rma3c_ray.runs.resolve import resolve_perturb

    return Path(resolve_perturb(given, tracking_uri).split(":", 1)[1]).resolve() == fixed


def train(args: TrainArgs) -> dict:
    """Run (or resume) one training; returns a summary dict."""
    if not isinstance(args.episodes, int) or args.episodes < 1:
        raise UserError(f"--episodes must be a positive integer, got {args.episodes!r}")
    if args.checkpoint_every < 1:
        raise UserError(f"--checkpoint-every must be >= 1, got {args.checkpoint_every}")
    run_dir = RunDir(Path(args.out).resolve() / args.run_name())
    meta = None
    if args.resume:
        if not run_dir.meta_file.exists():
            raise UserError(f"nothing to resume at {run_dir.root} (no run.json); start without --resume")
        meta = run_dir.read_meta()
        _refuse_changes_on_resume(args, meta, run_dir.root.name)
        args.algo, args.env, args.seed, args.perturb = meta["algo"], meta["env"], meta["seed"], meta["perturb"]
        # the run's own MLflow store and experiment (a resume from elsewhere used to open ./mlflow.db)
        args.tracking_uri = meta.get("tracking_uri") or args.tracking_uri
        args.experiment = meta.get("experiment") or args.experiment
        settings = meta["settings"]
        args.episodes = max(args.episodes, meta["episodes"]) if args.episodes else meta["episodes"]
    else:
        if run_dir.meta_file.exists():
            raise UserError(f"run directory {run_dir.root} already holds a run; use --resume or another --name")
        args.seed = 0 if args.seed is None else args.seed
        args.perturb = args.perturb or "none"
        settings = {**_load_config_file(args.config_file), **args.settings, **_parse_overrides(args.overrides)}
    args.tracking_uri = absolute_uri(args.tracking_uri or DEFAULT_TRACKING_URI)
    args.experiment = args.experiment or DEFAULT_EXPERIMENT
    cfg = build_config(args.algo, args.env, args.seed, args.perturb, settings)

    ensure_writable(run_dir.root, "run directory")
    with run_dir.lock():
        return _train_locked(args, run_dir, meta, settings, cfg)


def _keep_chi_star(source: str, dst: Path) -> Path:
    """Copy the frozen chi* a baseline trains against into its own run directory (policy.pt + manifest, written
    aside and renamed into place). The source checkpoint may go later (its run rotates its checkpoints when it
    trains on): restarted env runners and ``--resume`` still find the same adversaries."""
    from rma3c_ray.perturbation.chi_star import POLICY_FILE
    from rma3c_ray.checkpoints import write_manifest

    src = Path(source)
    src = src / POLICY_FILE if src.is_dir() else src
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copy2(src, tmp / POLICY_FILE)
    write_manifest(tmp)
    shutil.rmtree(dst, ignore_errors=True)
    os.replace(tmp, dst)
    return dst


def _train_locked(args: TrainArgs, run_dir: RunDir, meta: dict | None, settings: dict, cfg) -> dict:
    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(args.tracking_uri)
    check_tracking_server(args.tracking_uri)
    try:
        client = MlflowClient(args.tracking_uri)
        exp = client.get_experiment_by_name(args.experiment)
        exp_id = exp.experiment_id if exp else client.create_experiment(args.experiment)
    except Exception as e:  # noqa: BLE001 - an unreachable or invalid store is bad input
        raise UserError(f"MLflow tracking URI {args.tracking_uri!r} is not usable: "
                        f"{str(e).strip().splitlines()[0][:200]}") from None

    from rma3c_ray.runs.ray_utils import init_ray

    init_ray(args.address, args.num_cpus)

    from rma3c_ray.runs.tracking import close_dead_runs, owner_tags

    close_dead_runs(client, exp_id, keep=meta["mlflow_run_id"] if meta else None)
    source = None
    if meta is None and args.perturb.startswith("adversary:"):  # "w/ chi*": train against a copy of its own
        source = args.perturb.split(":", 1)[1]
        args.perturb = cfg.train_perturb = f"adversary:{_keep_chi_star(source, run_dir.root / CHI_STAR_DIR)}"
    algo = cfg.build_algo()
    resumed_from = None
    window: deque = deque(maxlen=WINDOW)  # returns of the last WINDOW training episodes
    unsent: list = []  # metrics a checkpoint holds that a killed process may not have logged yet
    if meta is not None:
        ckpt = run_dir.latest()
        if ckpt is not None:
            algo.restore_from_path(str(ckpt))
            resumed_from = str(ckpt)
            if (ckpt / WINDOW_FILE).is_file():
                window.extend(json.loads((ckpt / WINDOW_FILE).read_text()))
            if (ckpt / PENDING_FILE).is_file():
                unsent = json.loads((ckpt / PENDING_FILE).read_text())
        run_id = meta["mlflow_run_id"]
        try:
            run = client.get_run(run_id)
        except Exception as e:  # noqa: BLE001 - deleted run, store replaced
            raise UserError(f"MLflow run {run_id} of {run_dir.root.name} is not in {args.tracking_uri}: "
                            f"{str(e).strip().splitlines()[0][:160]}") from None
        mlflow.start_run(run_id=run_id)
        mlflow.set_tags({"resumed_from": resumed_from or "scratch", **owner_tags()})
        if args.episodes != meta["episodes"]:  # the raised budget is the run's from now on
            run_dir.write_meta({**meta, "episodes": args.episodes})
        if "failure_reason" in run.data.tags:  # set by a command that found the killed process gone
            mlflow.delete_tag("failure_reason")
    else:
        tags = {"algo": args.algo, "task": args.env, "seed": str(args.seed), "train_mode": args.perturb,
                **({"chi_star_source": source} if source else {}),
                **{k: str(v) for k, v in args.tags.items()}, **owner_tags()}
        if args.parent_run_id:
            tags["mlflow.parentRunId"] = args.parent_run_id
        run = mlflow.start_run(experiment_id=exp_id, run_name=args.run_name(), tags=tags)
        mlflow.log_params(config_params(cfg))
        run_dir.write_meta({"algo": args.algo, "env": args.env, "seed": args.seed, "perturb": args.perturb,
                            **({"perturb_source": source} if source else {}),
                            "episodes": args.episodes, "settings": settings,
                            "mlflow_run_id": run.info.run_id, "tracking_uri": args.tracking_uri,
                            "experiment": args.experiment})
    run_id = mlflow.active_run().info.run_id
    summary = {"run_id": run_id, "run_dir": str(run_dir.root), "resumed_from": resumed_from}
    status = "FAILED"
    last = {}
    # Metrics reach MLflow after the checkpoint that holds their iteration is written, and that checkpoint
    # keeps them too: a run killed anywhere and resumed logs each iteration exactly once (no duplicate: the
    # iterations after the checkpoint were never logged; no gap: what the kill left unlogged is sent on resume).
    pending: list = []  # [step, {metric: value}]

    def flush():
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        ms = [Metric(k, v, ts, step) for step, m in pending for k, v in m.items()]
        for i in range(0, len(ms), 1000):  # MLflow's batch limit
            client.log_batch(run_id, metrics=ms[i:i + 1000])
        pending.clear()

    if unsent:
        logged = {k: max((h.step for h in client.get_metric_history(run_id, k)), default=0)
                  for k in {k for _, m in unsent for k in m}}
        pending.extend([step, {k: v for k, v in m.items() if step > logged[k]}] for step, m in unsent)
        flush()

    collapsed = "adversary_collapsed" in client.get_run(run_id).data.tags  # a resumed run keeps the first one
    try:
        t_start = time.time()
        while algo.counters["episodes"] < args.episodes:
            result = algo.train()
            fam = result["family"]
            it = algo.iteration
            metrics = {k: float(v) for k, v in fam.items() if isinstance(v, (int, float))}
            pending.append([it, metrics])
            window.extend(fam.get("episode_returns", ()))
            last = fam
            if args.on_iteration is not None:
                args.on_iteration(fam)
            if not args.quiet:
                ret = fam.get("episode_return_mean")
                losses = " ".join(f"{k.split('/')[-1]} {_fmt(v)}" for k, v in fam.items() if k.startswith("loss/"))
                print(f"[{args.run_name()}] iter {it} | episodes {fam['episodes_lifetime']}/{args.episodes} | "
                      f"return {_fmt(ret) if ret is not None else '-'} | {fam['env_steps_per_s']:.0f} steps/s"
                      f"{' | ' + losses if losses else ''}", flush=True)
            note = None if collapsed else adversary_collapse_note(fam)
            if note:
                collapsed = True
                mlflow.set_tag("adversary_collapsed", f"iteration {it}")
                print(f"[{args.run_name()}] note: {note}", file=sys.stderr, flush=True)
            if it % args.checkpoint_every == 0:
                run_dir.save(algo, extra={WINDOW_FILE: list(window), PENDING_FILE: pending})
                flush()
        final = run_dir.latest()
        if final is None or final.name != f"ckpt_{algo.iteration:06d}":  # else just saved: not twice
            final = run_dir.save(algo, extra={WINDOW_FILE: list(window), PENDING_FILE: pending})
        flush()
        if window:
            mlflow.log_metrics({f"train/return_last{WINDOW}": float(sum(window) / len(window)),
                                f"train/episodes_last{WINDOW}": float(len(window))}, step=algo.iteration)
        _log_checkpoint(final)
        _log_curve(client, run_id, args.run_name())
        mlflow.set_tag("checkpoint_path", str(final.resolve()))
        status = "FINISHED"
        summary.update({"iterations": algo.iteration, "episodes": algo.counters["episodes"],
                        "final_return": last.get("episode_return_mean"), "checkpoint": str(final),
                        "seconds": time.time() - t_start})
        return summary
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    except Exception as e:
        # the iterations since the last checkpoint are not logged (a resume recomputes them: logging them now
        # would duplicate their steps); the last one's numbers go into a tag for diagnosis
        if pending:
            mlflow.set_tag("failure_last_metrics", json.dumps({"iteration": pending[-1][0], **pending[-1][1]})[:4900])
        if type(e).__name__ == "TrialPruned":  # stopped by Optuna's pruner: not a failure
            mlflow.set_tag("optuna_pruned", str(e)[:200] or "true")
            status = "KILLED"
            raise
        mlflow.set_tag("failure_reason", f"{type(e).__name__}: {str(e).strip()[:400]}")
        raise
    finally:
        mlflow.end_run(status=status)
        algo.stop()


def _log_checkpoint(path: Path) -> None:
    """The checkpoint as an MLflow artifact, without the replay buffer (it stays in the run directory)."""
    import mlflow

    for f in sorted(path.rglob("*")):
        if f.is_file() and f.name != "replay_buffer.npz":
            rel = f.parent.relative_to(path)
            mlflow.log_artifact(str(f), artifact_path=str(Path("checkpoint") / rel) if str(rel) != "." else "checkpoint")


def _log_curve(client, run_id: str, title: str) -> None:
    """Training curve (return vs episodes, read back from the run's metric history) as a PNG artifact."""
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mlflow

    ret = {m.step: m.value for m in client.get_metric_history(run_id, "episode_return_mean")}
    eps = {m.step: m.value for m in client.get_metric_history(run_id, "episodes_lifetime")}
    steps = sorted(set(ret) & set(eps))
    if not steps:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([eps[s] for s in steps], [ret[s] for s in steps], lw=1)
    ax.set(xlabel="training episodes", ylabel="episode return (sum over agents)", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "training_curve.png"
        fig.savefig(path, dpi=90)
        mlflow.log_artifact(str(path), artifact_path="plots")
    plt.close(fig)


def add_train_parser(sub) -> None:
    from rma3c_ray.algorithms import ALGORITHMS
    from rma3c_ray.argtypes import seed_type
    from rma3c_ray.envs import TASKS

    p = sub.add_parser("train", help="train one algorithm on one task (local Ray, MLflow tracking)")
    p.add_argument("--algo", required=True, help=f"one of {', '.join(ALGORITHMS)}")
    p.add_argument("--env", required=True, help=f"task: one of {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, required=True, help="training budget in episodes")
    p.add_argument("--seed", type=seed_type, default=None, help="default 0; --resume: the run's own")
    p.add_argument("--perturb", default=None, help="training perturbation: none (default) | noise | "
                   "adversary:<RMA3C checkpoint, run directory or MLflow run id>; --resume: the run's own")
    p.add_argument("--config", dest="config_file", help="YAML file of settings (see the algorithm's config)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting (repeatable), e.g. --set warmup_steps=5000")
    p.add_argument("--tracking-uri", default=None,
                   help=f"MLflow store (default {DEFAULT_TRACKING_URI}; --resume: the run's own)")
    p.add_argument("--experiment", default=None,
                   help=f"MLflow experiment (default {DEFAULT_EXPERIMENT}; --resume: the run's own)")
    p.add_argument("--out", default="runs", help="parent of the run directory (checkpoints, run.json)")
    p.add_argument("--name", help="run directory name (default algo-task-sSEED-mode)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="iterations between checkpoints")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in the run directory (its seed, perturbation and settings come from "
                        "run.json; --episodes may raise its budget)")
    p.add_argument("--num-cpus", type=int, default=None)
    p.add_argument("--address", default=None, help="Ray address (default: start a local cluster)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train)


def _cmd_train(a) -> int:
    from rma3c_ray.runs.resolve import resolve_perturb
    from rma3c_ray.envs import parse_perturb

    if a.resume:  # seed and perturbation: the run's own (a different one given is refused); a malformed one errs
        seed, perturb = a.seed, (None if a.perturb is None else str(parse_perturb(a.perturb)))
    else:  # a run directory or MLflow run id as chi*'s source: its checkpoint, fixed once for every env runner
        seed, perturb = (0 if a.seed is None else a.seed), resolve_perturb(a.perturb or "none", a.tracking_uri)
    args = TrainArgs(algo=a.algo, env=a.env, episodes=a.episodes, seed=seed, perturb=perturb,
                     config_file=a.config_file, overrides=a.overrides, tracking_uri=a.tracking_uri,
                     experiment=a.experiment, out=a.out, name=a.name, checkpoint_every=a.checkpoint_every,
                     resume=a.resume, num_cpus=a.num_cpus, address=a.address, quiet=a.quiet)
    from rma3c_ray.errors import NumericalFault

    try:
        summary = train(args)
    except NumericalFault as e:
        print(f"rma3c-ray: error: numerical fault, run stopped (marked FAILED in MLflow; last good checkpoint "
              f"kept): {e}", file=sys.stderr)
        return 1
    print(json.dumps(summary), file=sys.stdout)
    return 0
