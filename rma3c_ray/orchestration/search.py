"""``rma3c-ray tune``: Optuna hyperparameter search, trials run as Ray tasks, every trial an MLflow child run.

- Storage: any Optuna RDB URL (``sqlite:///optuna.db`` by default, PostgreSQL/MySQL for a cluster). Rerunning
  the same ``--study`` continues it (trials are added, never rerun). Several drivers may share one study (e.g.
  one per machine on a PostgreSQL storage): each records its host and pid on its trials and a heartbeat (a user
  attribute with the time) every ``HEARTBEAT_S`` while they run. A trial left RUNNING by a killed driver is marked
  FAIL by the next driver: at once when its driver was on the same host and is gone, else once its heartbeat is
  ``GRACE_S`` old. A live driver's trials are never touched.
- Only Optuna's public API: the driver asks and tells (``Study.ask`` / ``Study.tell``, a trial number for trials
  of other drivers); a trial's intermediate returns travel from its Ray task to the driver through a small actor
  (``_Board``), and the driver reports them to its own ``Trial`` and sends the pruner's decision back.
- Fairness: a study records its algorithm, task and budget (episodes) and refuses another; the default budget is
  the same for every algorithm. The search space of each algorithm is declared once, in the registry.
- Objective: the mean training return of the last fifth of the trial's episodes (paper units), maximised.
  Pruning: each trial reports the mean of its latest episodes after every iteration (step = episodes so far);
  Optuna's MedianPruner stops trials that fall below the median of earlier trials at the same step.
  ``--objective worst-case``: per-state attacks' worst case over seeds instead, unpruned (``robust_objective``).
- ``--export FILE`` writes the best configuration as a sweep file (validated like any sweep file).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
import zlib
from collections import deque
from pathlib import Path


from rma3c_ray.algorithms import get_algorithm
from rma3c_ray.argtypes import safe_name
from rma3c_ray.envs import get_task
from rma3c_ray.errors import UserError, raise_interrupt, redact_log_records
from rma3c_ray.orchestration.robust_objective import LEGACY, objective_record, pinned, worst_case_score
from rma3c_ray.orchestration.tune_export import export_sweep
from rma3c_ray.runs.ray_utils import init_ray
from rma3c_ray.runs.settings import TrainArgs, build_config
from rma3c_ray.runs.tracking import (HOST_TAG, OPTUNA_ENV, PID_TAG, absolute_uri, default_tracking_uri, export_secret,
                                    open_experiment, owner_tags, pid_alive, redact, reveal)

# Optuna, Ray and the training module (MLflow, torch) are imported inside the functions that use them: the
# CLI imports this module to build its parser.

DEFAULT_STORAGE = "sqlite:///optuna.db"
DEFAULT_EPISODES = 2000
HEARTBEAT_S = 10   # a driver records a heartbeat for each of its running trials this often
POLL_S = 1.0       # the driver's loop wakes this often (finished trials, interrupts)
GRACE_S = 60       # a RUNNING trial whose heartbeat is this old lost its driver
DRIVER_ATTR = "rma3c_driver"  # "host:pid" of the driver that asked the trial
BEAT_ATTR = "rma3c_heartbeat"  # unix time of the driver's latest heartbeat for the trial


def suggest(trial, space) -> dict:
    """Optuna suggestions for a registry search space."""
    out = {}
    for name, kind, lo, hi in space:
        if kind == "log":
            out[name] = trial.suggest_float(name, lo, hi, log=True)
        elif kind == "float":
            out[name] = trial.suggest_float(name, lo, hi)
        elif kind == "int":
            out[name] = trial.suggest_int(name, lo, hi)
        elif kind == "choice":
            out[name] = trial.suggest_categorical(name, list(lo))
        else:
            raise ValueError(f"unknown search-space kind {kind!r} for {name}")
    return out


def open_study(name: str, storage, seed: int, episodes: int):
    """Create or continue the study. A new study's sampler is seeded with ``seed`` (reproducible); a continued
    one (made by an earlier run or another driver) gets a seed drawn from seed, trial count, host and pid: the
    same seed again would propose the very same first points again (TPE's random start)."""
    return _open_study(name, storage, seed, episodes)[0]


def _open_study(name: str, storage, seed: int, episodes: int):
    """(study, whether this driver made it). Drivers started together all find the study without trials: the
    storage's unique study name elects one creator (create_study(load_if_exists=True) hid who won, and every
    driver then sampled with ``seed``: the same points, each trial run twice)."""
    import optuna  # deferred: Optuna is slow to import

    pruner = optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=episodes // 4)
    try:
        return optuna.create_study(study_name=name, storage=storage, direction="maximize", pruner=pruner,
                                   sampler=optuna.samplers.TPESampler(seed=seed)), True
    except optuna.exceptions.DuplicatedStudyError:
        pass
    st = optuna.load_study(study_name=name, storage=storage, pruner=pruner)
    n = len(st.get_trials(deepcopy=False))
    st.sampler = optuna.samplers.TPESampler(
        seed=zlib.crc32(f"{seed}:{n}:{socket.gethostname()}:{os.getpid()}".encode()))
    return st, False


def _creators_record(st) -> dict:
    """The study's attributes once its creator recorded them, the parent run last (a few database writes after
    it made the study): a driver that read them before would pin its own settings and make a second parent run.
    A creator killed in between is waited for ``GRACE_S``."""
    deadline = time.time() + GRACE_S
    attrs = st.user_attrs
    while "mlflow_parent_run_id" not in attrs and time.time() < deadline:
        time.sleep(POLL_S / 4)
        attrs = st.user_attrs
    return attrs


def _objective(ctx: dict, number: int, params: dict, board) -> dict:
    """One trial (a Ray task): train with ``params``; after every iteration the mean of the latest returns goes
    to the driver (``board``), which answers whether the pruner stops the trial."""
    redact_log_records()  # this Ray worker's log records, as the driver's
    # deferred for start-up time: the training loop brings torch, RLlib and MLflow (this runs in the Ray task)
    import optuna
    import ray

    from rma3c_ray.runs.train import train  # deferred: torch, RLlib and MLflow are slow to import

    tail: deque = deque(maxlen=max(1, ctx["episodes"] // 5))

    def report(fam):
        tail.extend(fam.get("episode_returns", ()))
        if tail and ray.get(board.report.remote(number, int(fam["episodes_lifetime"]), sum(tail) / len(tail))):
            raise optuna.TrialPruned(f"pruned at {fam['episodes_lifetime']} episodes")

    rec = ctx["objective"]

    def train_seed(seed: int, on_iteration=None) -> dict:
        name = f"trial{number:04d}" + (f"-s{seed}" if rec["objective"] != "train" else "")
        return train(TrainArgs(algo=ctx["algo"], env=ctx["env"], episodes=ctx["episodes"], seed=seed,
                               perturb=rec["perturb"], settings={**ctx["settings"], **params},
                               tracking_uri=reveal(ctx["tracking_uri"]), experiment=ctx["experiment"], out=ctx["out"],
                               name=name, checkpoint_every=10_000, quiet=True, parent_run_id=ctx["parent_run_id"],
                               tags={"rma3c.role": "optuna-trial", "optuna_study": ctx["study"],
                                     "optuna_trial": str(number)}, on_iteration=on_iteration))

    if rec["objective"] != "train":  # no pruning: see robust_objective
        return {"state": "complete", **worst_case_score(rec, train_seed, reveal(ctx["tracking_uri"]))}
    try:
        train_seed(ctx["seed"], report)
    except optuna.TrialPruned as e:
        return {"state": "pruned", "message": str(e)}
    return {"state": "complete", "value": sum(tail) / len(tail)}


class _Board:
    """A Ray actor between the trials' tasks and the driver: intermediate values in, prune decisions out."""

    def __init__(self):
        self.values: dict = {}
        self.pruned: set = set()

    def report(self, number: int, step: int, value: float) -> bool:
        self.values.setdefault(number, []).append((step, value))
        return number in self.pruned

    def take(self) -> dict:
        out, self.values = self.values, {}
        return out

    def prune(self, number: int) -> None:
        self.pruned.add(number)


def _storage(url: str):
    import optuna  # deferred: Optuna is slow to import
    from sqlalchemy.exc import IntegrityError, ProgrammingError  # Optuna's RDB storage is SQLAlchemy's

    url = absolute_uri(url)
    for attempt in range(3):
        try:
            return url, optuna.storages.RDBStorage(url)
        except (IntegrityError, ProgrammingError) as e:
            # drivers started together on an empty database all create Optuna's tables: PostgreSQL refuses all
            # but one (a duplicate key in its catalogue), and the next try finds the tables made
            err = e
            time.sleep(0.5 * (attempt + 1))
        except Exception as e:  # noqa: BLE001 - bad URL, unreachable server, unwritable path
            err = e
            break
    raise UserError(f"Optuna storage {url!r} is not usable: {str(err).strip().splitlines()[0][:200]}") from None


def _driver_id() -> str:
    """"host:pid" of this process, from the same owner record MLflow runs carry (``tracking.owner_tags``)."""
    tags = owner_tags()
    return f"{tags[HOST_TAG]}:{tags[PID_TAG]}"


class _Interrupts:
    """SIGINT / SIGTERM raise KeyboardInterrupt as the CLI's handler does (``errors.raise_interrupt``: not inside
    database code) and are also remembered. A KeyboardInterrupt raised while the main thread runs inside a
    library or C callback can be swallowed there (seen once in CI: a Ctrl-C mid-trial left the driver running);
    the search loop polls this flag, so the interrupt still stops it within ``POLL_S``."""

    def __init__(self):
        self.hit = False
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self.hit = True
        raise_interrupt(signum, frame)

    def __call__(self) -> bool:
        return self.hit

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        self._old = {}


def fail_abandoned_trials(st, now: float | None = None) -> list[int]:
    """Mark FAIL the RUNNING trials of ``st`` whose driver is gone (see the module doc); returns their numbers.
    Same host: the recorded pid no longer exists. Any host: the heartbeat is ``GRACE_S`` old, or (a driver
    killed between asking a trial and recording its owner) no owner was recorded ``GRACE_S`` after the start."""
    import optuna  # deferred: Optuna is slow to import

    me = _driver_id()
    host = me.rsplit(":", 1)[0]
    now = time.time() if now is None else now
    gone = []
    for t in st.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        owner, beat = t.user_attrs.get(DRIVER_ATTR), t.user_attrs.get(BEAT_ATTR)
        if owner is None:
            dead = t.datetime_start is not None and now - t.datetime_start.timestamp() > GRACE_S
        else:
            h, _, pid = str(owner).rpartition(":")
            dead = h == host and pid.isdigit() and owner != me and not pid_alive(int(pid))
        dead = dead or (isinstance(beat, (int, float)) and now - beat > GRACE_S and owner != me)
        if dead:
            try:
                st.tell(t.number, state=optuna.trial.TrialState.FAIL)
                gone.append(t.number)
            except (ValueError, RuntimeError):  # another driver got there first
                pass
    return sorted(gone)


def run_search(algo: str, env: str, trials: int, *, episodes: int = DEFAULT_EPISODES, storage: str | None = None,
               study: str | None = None, seed: int = 0, parallel: int | None = None, settings: dict | None = None,
               tracking_uri: str | None = None, out: str = "tune_out", address: str | None = None,
               num_cpus: int | None = None, export: str | None = None, quiet: bool = False,
               objective: str = "train", perturb: str = "none", seeds: list | None = None,
               attacks: list | None = None, test_episodes: int | None = None) -> dict:
    """Run ``trials`` new trials of the study (default ALGO-ENV), then report it; see the module doc.
    ``storage`` / ``tracking_uri`` default to $OPTUNA_STORAGE / $MLFLOW_TRACKING_URI, else the local sqlite files;
    what is printed or recorded carries them without their passwords. The objective's arguments:
    ``robust_objective.objective_record``."""
    import optuna  # deferred: Optuna, Ray are slow to import
    import ray

    spec = get_algorithm(algo)
    env = get_task(env).name
    settings = dict(settings or {})
    rec = objective_record(spec, objective, perturb, seed, seeds, attacks, test_episodes)
    _check_request(spec, algo, env, trials, episodes, seed, parallel, settings, rec["perturb"])
    study_name = study or f"{algo}-{env}"
    if safe_name(study_name) is None:  # it names the trials' directory under --out and the MLflow experiment
        raise UserError(f"--study must be letters, digits, '_', '-' or '.' (not first), at most 128, got {study!r}")
    url, rdb = _storage(storage or os.environ.get(OPTUNA_ENV) or DEFAULT_STORAGE)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    tracking_uri = absolute_uri(tracking_uri or default_tracking_uri())
    export_secret(tracking_uri)  # the trials (Ray tasks) get it redacted and reveal it from their environment
    experiment = f"tune-{study_name}"
    # MLflow before the study: an unusable store refuses the command before it makes a study that others would
    # then wait for (_creators_record)
    client, exp_id = open_experiment(tracking_uri, experiment)
    st, created = _open_study(study_name, rdb, seed, episodes)
    attrs = st.user_attrs if created else _creators_record(st)
    _pin_study(st, study_name, attrs, {"algo": algo, "env": env, "episodes": episodes, "seed": seed,
                                       "settings": json.dumps(settings, sort_keys=True), "objective": pinned(rec)})
    reap = _reaper(st, study_name, quiet)
    reap()
    parent_id = _parent_run(client, exp_id, st, attrs, study_name, url, tracking_uri)
    if trials:
        init_ray(address, num_cpus)
    ctx = {"study": study_name, "algo": algo, "env": env, "episodes": episodes, "seed": seed,
           "settings": settings, "objective": rec, "tracking_uri": redact(tracking_uri), "experiment": experiment,
           "out": str(Path(out).resolve() / study_name), "parent_run_id": parent_id}
    width = parallel or max(1, int(ray.cluster_resources().get("CPU", 1))) if trials else 1
    t0 = time.time()
    status = "FAILED"
    interrupted = _Interrupts()
    try:
        if trials:
            _run_trials(st, spec.search_space, ctx, trials, width, reap, interrupted, quiet)
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        interrupted.restore()
        client.set_terminated(parent_id, status)
    summary = _study_summary(st, client, parent_id, url, time.time() - t0)
    if export:
        if "best_params" not in summary:
            raise UserError(f"study {study_name!r} has no complete trial to export yet")
        summary["exported"] = export_sweep(export, algo, env, episodes, {**settings, **st.best_params}, study_name,
                                           train_mode=rec["perturb"], attacks=rec.get("attacks"))
    return summary


def _check_request(spec, algo: str, env: str, trials, episodes, seed, parallel, settings: dict, perturb: str) -> None:
    if not isinstance(trials, int) or trials < 0:
        raise UserError(f"--trials must be a non-negative integer, got {trials!r}")
    if not isinstance(episodes, int) or episodes < 1:
        raise UserError(f"--episodes must be a positive integer, got {episodes!r}")
    if not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise UserError(f"--seed must be an integer in [0, 2**32), got {seed!r}")
    if parallel is not None and parallel < 1:
        raise UserError(f"--parallel must be >= 1, got {parallel}")
    clash = sorted(set(settings) & {n for n, *_ in spec.search_space})
    if clash:
        raise UserError(f"--set {clash[0]} is searched by tune; fix it only outside the search")
    cfg = build_config(algo, env, seed, perturb, settings)  # validates the fixed settings and the perturbation
    reason = cfg.no_update_reason(episodes)
    if reason:  # every trial would score the random policy's return: a search over nothing
        raise UserError(f"--episodes: {reason}")


def _pin_study(st, study_name: str, attrs: dict, want: dict) -> None:
    """A new study records its algorithm, task, budget, seed, fixed settings and objective; a continued one must
    match (a study made before objectives were recorded has the training-return objective)."""
    if attrs:
        for k, v in want.items():
            had = attrs.get(k, LEGACY if k == "objective" else None)
            if had != v:
                raise UserError(f"study {study_name!r} was made with {k}={had!r}, not {v!r}: the same "
                                "budget and settings keep its trials comparable; use another --study")
    else:
        for k, v in want.items():
            st.set_user_attr(k, v)


def _reaper(st, study_name: str, quiet: bool):
    """A callable that marks FAIL the trials whose driver is gone (``fail_abandoned_trials``) and says so."""
    def reap():
        gone = fail_abandoned_trials(st)
        if gone and not quiet:
            print(f"[tune {study_name}] trial(s) {', '.join(map(str, gone))} lost their driver (killed?): "
                  "marked FAIL", flush=True)
    return reap


def _parent_run(client, exp_id: str, st, attrs: dict, study_name: str, url: str, tracking_uri: str) -> str:
    """The study's MLflow parent run (its trials are child runs): made with the study, reopened as RUNNING when
    the study continues."""
    parent_id = attrs.get("mlflow_parent_run_id")
    if parent_id is None:
        parent_id = client.create_run(exp_id, run_name=f"study-{study_name}",
                                      tags={"rma3c.role": "optuna-study", "optuna_study": study_name,
                                            "optuna_storage": redact(url)}).info.run_id
        st.set_user_attr("mlflow_parent_run_id", parent_id)
        return parent_id
    try:
        client.update_run(parent_id, status="RUNNING")
    except Exception as e:  # noqa: BLE001 - e.g. each machine on its own store for one shared study
        raise UserError(f"study {study_name!r} is tracked in MLflow run {parent_id}, which {tracking_uri} does "
                        f"not hold: pass the study's --tracking-uri "
                        f"({str(e).strip().splitlines()[0][:120]})") from None
    return parent_id


def _run_trials(st, space, ctx: dict, trials: int, width: int, reap, interrupted, quiet: bool) -> None:
    """Ask ``trials`` new trials, run them as Ray tasks ``width`` at once and tell Optuna each result: their
    intermediate values reach the pruner through the board, and a heartbeat is recorded on each running trial
    every ``HEARTBEAT_S`` (others' trials are reaped then). On an interrupt the running ones are told FAIL (their
    Ray tasks end with this driver)."""
    import optuna  # deferred: Optuna, Ray are slow to import
    import ray

    task = ray.remote(num_cpus=1, max_retries=0)(_objective)
    board = ray.remote(num_cpus=0)(_Board).remote()
    running: dict = {}
    asked = 0
    last_beat = time.time()
    try:
        while asked < trials or running:
            if interrupted():
                raise KeyboardInterrupt
            while asked < trials and len(running) < width:
                tr, params = _ask(st, space, ctx["study"], quiet)
                running[task.remote(ctx, tr.number, params, board)] = tr
                asked += 1
            ready, _ = ray.wait(list(running), num_returns=1, timeout=POLL_S)
            if interrupted():
                raise KeyboardInterrupt
            _to_pruner(board, {t.number: t for t in running.values()})
            if time.time() - last_beat >= HEARTBEAT_S:  # our trials are alive; others' may not be
                for t in running.values():
                    t.set_user_attr(BEAT_ATTR, time.time())
                last_beat = time.time()
                reap()
            if ready:
                _tell(st, running.pop(ready[0]), ready[0], ctx["study"], quiet)
    except KeyboardInterrupt:
        for t in running.values():  # ours, and their Ray tasks end with this driver
            try:
                st.tell(t, state=optuna.trial.TrialState.FAIL)
            except Exception:  # noqa: BLE001 - already finished elsewhere; the interrupt matters more
                pass
        raise


def _to_pruner(board, trials: dict) -> None:
    """The running trials' new intermediate values to Optuna (step = episodes so far); the pruner's stops back."""
    import ray  # deferred: Ray is slow to import

    for number, values in ray.get(board.take.remote()).items():
        tr = trials.get(number)
        if tr is None:
            continue
        for step, value in values:
            tr.report(value, step=step)
        if tr.should_prune():
            board.prune.remote(number)


def _ask(st, space, study_name: str, quiet: bool):
    """A new trial, owned by this driver (its record and a first heartbeat), and its suggested parameters."""
    tr = st.ask()
    tr.set_user_attr(DRIVER_ATTR, _driver_id())
    tr.set_user_attr(BEAT_ATTR, time.time())
    params = suggest(tr, space)
    if not quiet:
        print(f"[tune {study_name}] trial {tr.number} started: "
              + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items()),
              flush=True)
    return tr, params


def _tell(st, tr, ref, study_name: str, quiet: bool) -> None:
    """Optuna learns how the finished trial ``tr`` (Ray task ``ref``) ended: a value, pruned, or FAIL."""
    import optuna  # deferred: Optuna, Ray are slow to import
    import ray

    try:
        res = ray.get(ref)
    except Exception as e:  # noqa: BLE001 - a crashed trial is recorded, the search goes on
        st.tell(tr, state=optuna.trial.TrialState.FAIL)
        print(redact(f"[tune {study_name}] trial {tr.number} FAILED: {str(e).strip().splitlines()[-1][:200]}"),
              flush=True)
        return
    if res["state"] == "pruned":
        st.tell(tr, state=optuna.trial.TrialState.PRUNED)
        msg = res["message"]
    else:
        for k in ("clean", "worst_case", "per_seed") if "per_seed" in res else ():  # the worst-case objective's
            tr.set_user_attr(k, res[k])
        st.tell(tr, res["value"])
        msg = f"value {res['value']:.2f}" + (f" (clean {res['clean']:.2f})" if "clean" in res else "")
    if not quiet:
        print(f"[tune {study_name}] trial {tr.number} {res['state']}: {msg}", flush=True)


def _study_summary(st, client, parent_id: str, url: str, seconds: float) -> dict:
    """The study's counts and best trial (also recorded on the parent MLflow run)."""
    import optuna  # deferred: Optuna is slow to import

    done = [t for t in st.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
    summary = {"study": st.study_name, "storage": redact(url), "trials": len(st.trials), "complete": len(done),
               "pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in st.trials),
               "failed": sum(t.state == optuna.trial.TrialState.FAIL for t in st.trials),
               "seconds": seconds, "parent_run_id": parent_id}
    if done:
        best = st.best_trial
        summary.update({"best_value": best.value, "best_params": best.params, "best_trial": best.number,
                        **({"best_clean": best.user_attrs["clean"]} if "clean" in best.user_attrs else {})})
        client.set_tag(parent_id, "best_params", json.dumps(best.params))
        client.log_metric(parent_id, "best_value", best.value)
    return summary
